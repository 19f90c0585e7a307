"""The virtual cohort: 1 000 draws valid for the schema, reproducible, marginals as cited.

Tolerances: a sample mean of n draws from a distribution with SD σ has a standard error σ/√n;
the checks allow about 4 standard errors (n ≈ 500 per sex: ±0.3 cm SE for height), so a correct
generator fails them with probability < 1e-4 and a generator off by one table step (1-2 cm, 10 %
of a strength) fails them.
"""

from __future__ import annotations

import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import yaml

from hardware.sim import population as pop
from hardware.sim.profiles import load_profile, profile_from_mapping

N = 1000


@pytest.fixture(scope="module")
def cohort() -> list[dict]:
    return pop.sample_profiles(N, 2024)


def _col(rows: list[dict], key: str, sex: str | None = None) -> np.ndarray:
    ks = [pop.key_parameters(r) for r in rows]
    return np.array([k[key] for k in ks if sex is None or k["sex"] == sex], dtype=float)


def test_every_draw_is_a_valid_profile(cohort: list[dict]) -> None:
    names = set()
    for data in cohort:
        prof = profile_from_mapping(data)  # raises on any field outside its range
        names.add(prof.name)
    assert len(names) == N


def test_reproducible_and_prefix_stable(cohort: list[dict]) -> None:
    assert pop.sample_profiles(N, 2024) == cohort
    assert pop.sample_profiles(20, 2024) == cohort[:20]  # subject i depends only on (seed, i)
    assert pop.sample_profiles(20, 2025) != cohort[:20]


def test_sex_and_handedness_fractions(cohort: list[dict]) -> None:
    males = sum(1 for r in cohort if r["anthropometrics"]["sex"] == "male")
    assert abs(males / N - 0.5) < 4 * math.sqrt(0.25 / N)
    left = sum(1 for r in cohort if r["anthropometrics"]["handedness"] == "left")
    p = pop.LEFT_HANDED_FRACTION
    assert abs(left / N - p) < 4 * math.sqrt(p * (1 - p) / N)


@pytest.mark.parametrize("sex", ["male", "female"])
def test_height_matches_the_table_by_age(cohort: list[dict], sex: str) -> None:
    tab = pop.HEIGHT_TABLE[sex]
    h = _col(cohort, "height_cm", sex)
    age = _col(cohort, "age_y", sex)
    # residual about the table's age-specific mean: mean 0, SD the ANSUR II SD
    resid = h - np.array([pop.mean_height_cm(sex, a) for a in age])
    se = tab.height_sd_cm / math.sqrt(len(h))
    assert abs(resid.mean()) < 4 * se
    assert resid.std() == pytest.approx(tab.height_sd_cm, rel=0.10)
    # and the young adults' mean is the ANSUR II mean (the table itself, not the model of it)
    young = h[age < 30.0]
    assert abs(young.mean() - tab.height_young_cm) < 4 * tab.height_sd_cm / math.sqrt(len(young))
    # older people are shorter by Sorkin et al.'s loss (men 3-5 cm, women 5-8 cm by 70-80 y)
    old = h[age >= 70.0]
    want = tab.height_young_cm - np.mean([pop.height_loss_cm(sex, a) for a in age[age >= 70.0]])
    assert abs(old.mean() - want) < 4 * tab.height_sd_cm / math.sqrt(len(old))


@pytest.mark.parametrize("sex", ["male", "female"])
def test_bmi_mass_and_their_correlation_with_height(cohort: list[dict], sex: str) -> None:
    tab = pop.HEIGHT_TABLE[sex]
    bmi = _col(cohort, "bmi", sex)
    assert abs(bmi.mean() - tab.bmi_mean) < 4 * tab.bmi_sd / math.sqrt(len(bmi))
    assert bmi.std() == pytest.approx(tab.bmi_sd, rel=0.15)
    h = _col(cohort, "height_cm", sex)
    m = _col(cohort, "mass_kg", sex)
    r = float(np.corrcoef(h, m)[0, 1])
    assert 0.25 < r < 0.6  # NHANES-like: mass rises with height (BMI independent of height)


def test_strength_by_sex_and_age(cohort: list[dict]) -> None:
    s_m = _col(cohort, "strength_scale", "male")
    s_f = _col(cohort, "strength_scale", "female")
    a_m = _col(cohort, "age_y", "male")
    a_f = _col(cohort, "age_y", "female")
    # young adults: the peak (1 for men, 31/51 of it for women, Dodds et al. 2014)
    ym, yf = s_m[a_m < 35], s_f[a_f < 35]
    assert abs(ym.mean() - 1.0) < 4 * 0.19 / math.sqrt(len(ym))
    assert abs(yf.mean() - 31 / 51) < 4 * 0.19 * 31 / 51 / math.sqrt(len(yf))
    assert (ym.std() / ym.mean()) == pytest.approx(pop.STRENGTH_CV, rel=0.2)
    # old adults: weaker, by the grip-centile decline
    om = s_m[a_m >= 70]
    want = float(np.mean([pop.strength_age_factor(a) for a in a_m[a_m >= 70]]))
    assert abs(om.mean() - want) < 4 * 0.19 * want / math.sqrt(len(om))
    assert om.mean() < 0.8 * ym.mean()


def test_delay_rises_with_age_and_placement_follows_stature(cohort: list[dict]) -> None:
    age = _col(cohort, "age_y")
    delay = _col(cohort, "delay_s")
    slope = float(np.polyfit(age, delay, 1)[0])
    assert slope == pytest.approx(pop.DELAY_PER_YEAR_S, abs=0.2e-3)  # 0.55 ms/year, Woods 2015
    h = _col(cohort, "height_cm") / 100.0
    above = _col(cohort, "shoulder_above_hand_m")
    inside = (above > -0.049) & (above < 0.299)  # away from the schema's bounds
    pred = pop.SHOULDER_HEIGHT_FRACTION * h - pop.HANDLE_HEIGHT_M
    assert np.abs(above[inside] - pred[inside]).mean() < 0.03
    assert float(np.corrcoef(h, above)[0, 1]) > 0.9


def test_cli_writes_loadable_yaml(tmp_path: Path) -> None:
    out = tmp_path / "cohort"
    cmd = [sys.executable, "-m", "backend.cli", "subjects", "sample", "--n", "4", "--seed", "7",
           "--out", str(out)]
    res = subprocess.run(cmd, capture_output=True, text=True, check=False)
    assert res.returncode == 0, res.stderr
    files = sorted(out.glob("*.yaml"))
    assert len(files) == 4
    first = yaml.safe_load(files[0].read_text())
    assert first == pop.sample_profiles(4, 7)[0]
    assert load_profile(str(files[0])).anthropometrics.height_cm == first["anthropometrics"]["height_cm"]
    bad = subprocess.run([sys.executable, "-m", "backend.cli", "subjects", "sample", "--n", "0"],
                         capture_output=True, text=True, check=False)
    assert bad.returncode == 2 and "--n" in bad.stderr and "[1, 100000]" in bad.stderr


def test_bad_parameters_are_refused() -> None:
    with pytest.raises(pop.PopulationError, match="n must be"):
        pop.sample_profiles(0, 1)
    with pytest.raises(pop.PopulationError, match="seed must be"):
        pop.sample_profiles(3, -1)


def test_sweep_over_a_population_carries_subject_parameters(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    import csv
    import json

    from backend.sweep import POPULATION_COLUMNS
    from backend.sweep import main as sweep_main

    out = tmp_path / "res.csv"
    rc = sweep_main(["--population", "2", "--population-seed", "5", "--theta0-deg", "-40,40",
                     "--max-duration-s", "1", "--out", str(out), "--no-progress", "--json"])
    assert rc == 0
    doc = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert doc["trials"] == 4 and doc["population"] == {"n": 2, "seed": 5}
    rows = list(csv.DictReader(out.open()))
    assert len(rows) == 4 and len({r["subject"] for r in rows}) == 2
    want = {pop.key_parameters(p)["height_cm"] for p in pop.sample_profiles(2, 5)}
    assert {float(r["height_cm"]) for r in rows} == want
    assert all(r[c] not in ("", None) for r in rows for c in POPULATION_COLUMNS)
    groups = {(g["grouping"], g["group"]) for g in doc["subgroups"]}
    assert any(g[0] == "sex × age" for g in groups)
    assert sum(g["trials"] for g in doc["subgroups"] if g["grouping"] == "height tercile") == 4
    bad = sweep_main(["--population", "0", "--out", str(tmp_path / "x.csv")])
    assert bad == 2
