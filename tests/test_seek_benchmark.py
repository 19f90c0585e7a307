"""benchmarks/seek.py over a sampled population (issue 16 item 3) and with MyoArm in its subject
list (issue 15 item 3)."""

from __future__ import annotations

import importlib.util
import json
from pathlib import Path
from types import ModuleType

import pytest

from hardware.sim import population as pop
from hardware.sim.profiles import load_profile

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def seek() -> ModuleType:
    spec = importlib.util.spec_from_file_location("seek_benchmark", ROOT / "benchmarks" / "seek.py")
    assert spec is not None and spec.loader is not None
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def test_grid_carries_each_sampled_subjects_parameters(seek: ModuleType, tmp_path: Path) -> None:
    subjects, params = seek.population_subjects(3, 7, str(tmp_path / "seek.json"))
    cases = seek.build_cases(subjects, ((1.0, 5.0, 3.0, 5.0),), ["resist", "paper"], params)
    assert len(cases) == 3 * 2
    drawn = pop.sample_profiles(3, 7)  # the cohort `myoseek sweep --population 3 --population-seed 7` runs
    for i, data in enumerate(drawn):
        mine = [c for c in cases if Path(c["subject"]).stem == data["name"]]
        assert [c["preset"] for c in mine] == ["resist", "paper"]
        expected = {**pop.key_parameters(data), "age_band": pop.age_band(data["anthropometrics"]["age_y"])}
        for c in mine:
            assert c["subject_params"] == expected
            # the profile the trial loads is the sampled subject, not a built-in one
            prof = load_profile(c["subject"])
            assert prof.name == data["name"]
            assert prof.anthropometrics.height_cm == pytest.approx(expected["height_cm"])
        assert Path(mine[0]["subject"]).parent == tmp_path / "seek-subjects", i
    assert len({c["subject_params"]["height_cm"] for c in cases}) == 3


def test_tiny_population_run_reports_parameters_and_subgroups(seek: ModuleType, tmp_path: Path,
                                                              capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "pop.json"
    rc = seek.main(["--population", "2", "--population-seed", "3", "--presets", "paper",
                    "--weights", "1,5,3,5", "--methods", "model", "--theta0", "zero", "--seeds", "1",
                    "--ref-step-deg", "22.5", "--ref-revs", "1", "--duration-s", "12",
                    "--no-fatigue-pair", "--json", str(out)])
    assert rc == 0
    report = json.loads(out.read_text())
    assert report["population"] == {"n": 2, "seed": 3}
    drawn = pop.sample_profiles(2, 3)
    assert [Path(c["subject"]).stem for c in report["cases"]] == [d["name"] for d in drawn]
    for c, data in zip(report["cases"], drawn, strict=True):
        assert c["subject_params"]["height_cm"] == pytest.approx(data["anthropometrics"]["height_cm"])
        (trial,) = c["trials"]["model"]
        assert trial["subject_params"] == c["subject_params"]
        assert trial["status"] in ("completed", "aborted")
        assert 0.5 < trial["rms_tracking_error_cm"] < 10.0
    groups = report["subgroups"]["model"]
    for grouping in ("sex × age", "height tercile", "strength tercile"):
        rows = [g for g in groups if g["grouping"] == grouping]
        assert sum(g["trials"] for g in rows) == 2  # every trial in exactly one group
        n_ok = sum(1 for c in report["cases"] if c["trials"]["model"][0]["success"])
        assert sum(g["convergence_rate"] * g["trials"] for g in rows) == pytest.approx(n_ok)
    assert "success by subgroup, model" in capsys.readouterr().out


def test_population_and_subjects_are_exclusive(seek: ModuleType) -> None:
    with pytest.raises(SystemExit) as exc:
        seek.main(["--population", "2", "--subjects", "default"])
    assert exc.value.code == 2


def test_myoarm_in_the_default_subject_lists(seek: ModuleType) -> None:
    assert "myoarm" in seek.default_subjects(quick=True)
    assert "default" in seek.default_subjects(quick=True)
    assert {"myoarm", "myoarm_left", "default"} <= set(seek.default_subjects(quick=False))
    assert seek.unavailable_reason("default") is None


def test_myoarm_skipped_with_reason_without_its_extra(seek: ModuleType, monkeypatch: pytest.MonkeyPatch,
                                                      capsys: pytest.CaptureFixture[str]) -> None:
    from hardware.sim import myoarm

    def missing() -> None:
        raise myoarm.MyoArmUnavailable("the MyoArm subject needs MuJoCo and myo-sim: pip install 'myoseek[myoarm]'")

    monkeypatch.setattr(myoarm, "myoarm_model", missing)
    assert "myoseek[myoarm]" in (seek.unavailable_reason("myoarm") or "")
    assert seek.unavailable_reason("default") is None  # only MyoArm profiles need the extra
    assert seek.main(["--subjects", "myoarm", "--presets", "paper"]) == 0  # nothing left to run
    out = capsys.readouterr().out
    assert "skipped subject myoarm" in out and "myoseek[myoarm]" in out
