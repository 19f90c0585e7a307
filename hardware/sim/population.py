"""A virtual cohort: simulated-subject profiles drawn from documented population distributions.

:func:`sample_profiles` draws ``n`` profiles (nested mappings in the schema of
:mod:`hardware.sim.profiles`, each validated) from a seeded generator: the same ``(n, seed)``
gives the same cohort, and the first ``k`` subjects of a larger cohort are the cohort of ``k``
(subject ``i`` is drawn from its own stream, ``SeedSequence(seed).spawn``). :func:`write_profiles`
writes them as YAML. ``myoseek subjects sample --n N --seed S [--out DIR]`` is the command.

The distributions, their sources and the correlations are tabulated in ``docs/cohort.md``; in
short (per subject, in this order):

* **sex** male/female 1:1; **age** uniform on 20-80 y (a design choice: a cohort that covers
  the adult range evenly, not a census);
* **height**: normal by sex, young-adult mean and SD of ANSUR II (Gordon et al. 2014: men
  175.6 ± 6.9 cm, women 162.8 ± 6.4 cm), minus the longitudinal age-related loss of Sorkin,
  Muller & Andres 1999 (from 30 y: men 3 cm by 70 and 5 cm by 80, women 5 and 8 cm);
* **mass** = BMI × height², BMI log-normal by sex with the NHANES 2015-2018 adult means (men
  29.1, women 29.6 kg/m², CDC/NCHS, Fryar et al. 2021) and SD 6 kg/m²; drawn independently of
  height, so height and mass correlate as in the population (r ≈ 0.4-0.5) and segment lengths
  follow height exactly (the arm model scales Winter's proportions by height);
* **strength** (``strength_scale``, 1 = the MoBL male reference): sex factor (women's grip 31 /
  men's 51 kg at the peak, Dodds et al. 2014) × age factor (1 up to 35 y, then linear to 0.62
  of the peak at 80, the decline of Dodds et al.'s grip centiles) × a log-normal individual
  factor (CV 0.19, their peak SD: 51 − 2.5·SD = 27 kg men, 31 − 2.5·SD = 16 kg women) that
  correlates 0.35 with height (grip strength and stature);
* **handedness**: left with probability 0.106 (Papadatou-Pastou et al. 2020 meta-analysis);
* **placement**: the handle stays where the rig puts it (1.31 m above the floor); the shoulder
  (gleno-humeral centre ≈ 0.81·height standing, docs/subject-model.md) is then
  ``0.81·H − 1.31 m`` above it (+ N(0, 0.02) m posture), so tall subjects hold the handle
  well below the shoulder (the issue-16 case); reach fraction N(0.75, 0.04) (70-80 % of reach is
  the comfortable hold), lateral offset N(0, 0.03) m, swivel N(20°, 8°);
* **motor**: visuomotor delay 0.12 s + 0.55 ms per year over 23 y (simple reaction time slows
  by ~0.55 ms/year, Woods et al. 2015) + N(0, 0.012) s (Miall et al. 1993's 100-150 ms);
  hand stiffness log-normal, median 300 N/m × strength^0.5, σ_log 0.3 (200-800 N/m,
  Mussa-Ivaldi et al. 1985); damping 20 N·s/m × (K/300)^0.5 × log-normal σ 0.15 (constant
  damping ratio; 5-25 N·s/m, Tsuji et al. 1995); prediction fraction N(0.45, 0.06);
* **EMG gains**: 1 mV × exp(−0.03·(BMI − 25)) × log-normal σ 0.25 per channel (amplitude
  falls with subcutaneous fat, Nordander et al. 2003; electrode placement scatter);
* **fatigue**: F and R log-normal about the shoulder values (0.00825, 0.00076 s⁻¹), σ_log 0.3.

Every value is kept inside the schema's range by redrawing (at most a few per cent of draws are
redrawn, and only in the tails); the test suite checks 1 000 draws against the schema and the
marginals against the tables below.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import yaml

from core.errors import InputError
from hardware.sim.profiles import profile_from_mapping

__all__ = [
    "AGE_RANGE_Y",
    "HEIGHT_TABLE",
    "LEFT_HANDED_FRACTION",
    "PopulationError",
    "key_parameters",
    "sample_profiles",
    "write_profiles",
]


class PopulationError(InputError, ValueError):
    """Bad cohort parameters (n, seed, output folder)."""


@dataclass(frozen=True)
class _SexTable:
    height_young_cm: float  # ANSUR II mean (Gordon et al. 2014)
    height_sd_cm: float  # ANSUR II SD
    height_loss_cm: tuple[tuple[float, float], ...]  # (age, cumulative loss) knots, Sorkin 1999
    bmi_mean: float  # NHANES 2015-2018 adults (Fryar et al. 2021)
    bmi_sd: float
    strength_peak: float  # strength_scale at the peak (MoBL male reference = 1)


#: Per-sex tables (see the module docstring and docs/cohort.md for the sources).
HEIGHT_TABLE: dict[str, _SexTable] = {
    "male": _SexTable(175.6, 6.9, ((30.0, 0.0), (70.0, 3.0), (80.0, 5.0)), 29.1, 6.0, 1.0),
    "female": _SexTable(162.8, 6.4, ((30.0, 0.0), (70.0, 5.0), (80.0, 8.0)), 29.6, 6.0, 31.0 / 51.0),
}
AGE_RANGE_Y = (20.0, 80.0)
LEFT_HANDED_FRACTION = 0.106
#: Strength relative to the peak: 1 to 35 y, then linear to this at 80 y (Dodds et al. 2014).
STRENGTH_AT_80 = 0.62
STRENGTH_CV = 0.19
STRENGTH_HEIGHT_R = 0.35
#: The handle above the floor (m): WAM frame 0 is 1.30 m up, the centre 0.006 m above it.
HANDLE_HEIGHT_M = 1.31
SHOULDER_HEIGHT_FRACTION = 0.81
DELAY_BASE_S = 0.12
DELAY_PER_YEAR_S = 0.55e-3
DELAY_REF_AGE_Y = 23.0


def height_loss_cm(sex: str, age_y: float) -> float:
    """Mean cumulative loss of stature (cm) at ``age_y`` (0 before 30; linear between knots)."""
    knots = HEIGHT_TABLE[sex].height_loss_cm
    ages = [a for a, _ in knots]
    losses = [x for _, x in knots]
    return float(np.interp(age_y, ages, losses, left=0.0, right=losses[-1]))


def mean_height_cm(sex: str, age_y: float) -> float:
    """Mean stature (cm) of the table for ``sex`` at ``age_y``."""
    return HEIGHT_TABLE[sex].height_young_cm - height_loss_cm(sex, age_y)


def strength_age_factor(age_y: float) -> float:
    """Mean strength at ``age_y`` relative to the peak (1 up to 35 y, STRENGTH_AT_80 at 80 y)."""
    if age_y <= 35.0:
        return 1.0
    return 1.0 - (1.0 - STRENGTH_AT_80) * min(age_y - 35.0, 45.0) / 45.0


def mean_delay_s(age_y: float) -> float:
    """Mean visuomotor delay (s) at ``age_y``."""
    return DELAY_BASE_S + DELAY_PER_YEAR_S * (age_y - DELAY_REF_AGE_Y)


def _lognormal(rng: np.random.Generator, mean: float, sd: float) -> float:
    """A log-normal value with the given mean and SD (not of the log)."""
    s2 = math.log1p((sd / mean) ** 2)
    return float(mean * math.exp(rng.normal(-0.5 * s2, math.sqrt(s2))))


def _bounded(draw: Any, lo: float, hi: float, tries: int = 100) -> float:
    """Redraw ``draw()`` until it falls in [lo, hi] (then clip, which never happens in practice)."""
    x = draw()
    for _ in range(tries):
        if lo <= x <= hi:
            return float(x)
        x = draw()
    return float(min(max(x, lo), hi))


def _one(rng: np.random.Generator, index: int) -> dict[str, Any]:
    sex = "male" if rng.random() < 0.5 else "female"
    tab = HEIGHT_TABLE[sex]
    age = float(rng.uniform(*AGE_RANGE_Y))
    # height: z-score kept, it also drives strength
    mu_h = mean_height_cm(sex, age)
    z_h = _bounded(lambda: rng.standard_normal(), (140.0 - mu_h) / tab.height_sd_cm,
                   (210.0 - mu_h) / tab.height_sd_cm)
    height = mu_h + tab.height_sd_cm * z_h
    h_m = height / 100.0
    bmi = _bounded(lambda: _lognormal(rng, tab.bmi_mean, tab.bmi_sd), 40.0 / h_m**2, 160.0 / h_m**2)
    mass = bmi * h_m * h_m
    s_log = math.sqrt(math.log1p(STRENGTH_CV**2))
    z_s = STRENGTH_HEIGHT_R * z_h + math.sqrt(1.0 - STRENGTH_HEIGHT_R**2) * float(rng.standard_normal())
    mean_s = tab.strength_peak * strength_age_factor(age)
    def strength_of(z: float) -> float:
        return mean_s * math.exp(s_log * z - 0.5 * s_log * s_log)  # log-normal, mean mean_s

    strength = strength_of(z_s)
    if not 0.3 <= strength <= 2.0:  # the tails only: redraw the individual factor
        strength = _bounded(lambda: strength_of(float(rng.standard_normal())), 0.3, 2.0)
    left = bool(rng.random() < LEFT_HANDED_FRACTION)
    above = _bounded(lambda: SHOULDER_HEIGHT_FRACTION * h_m - HANDLE_HEIGHT_M + rng.normal(0.0, 0.02),
                     -0.05, 0.30)
    reach = _bounded(lambda: rng.normal(0.75, 0.04), 0.62, 0.88)
    lateral = _bounded(lambda: rng.normal(0.0, 0.03), -0.1, 0.1)
    swivel = _bounded(lambda: rng.normal(20.0, 8.0), -5.0, 50.0)
    delay = _bounded(lambda: mean_delay_s(age) + rng.normal(0.0, 0.012), 0.06, 0.24)
    pred = _bounded(lambda: rng.normal(0.45, 0.06), 0.2, 0.7)
    k_med = 300.0 * math.sqrt(strength)
    stiffness = _bounded(lambda: k_med * math.exp(rng.normal(0.0, 0.3)), 120.0, 950.0)
    damping = _bounded(lambda: 20.0 * math.sqrt(stiffness / 300.0) * math.exp(rng.normal(0.0, 0.15)),
                       4.0, 50.0)
    m_int = _bounded(lambda: rng.normal(3.0, 0.5), 1.5, 4.5)
    noise_frac = _bounded(lambda: rng.normal(0.05, 0.01), 0.02, 0.1)
    fat_gain = math.exp(-0.03 * (bmi - 25.0))
    gains = [_bounded(lambda: 1.0e-3 * fat_gain * math.exp(rng.normal(0.0, 0.25)), 1.0e-4, 4.0e-3)
             for _ in range(4)]
    f_rate = _bounded(lambda: 0.00825 * math.exp(rng.normal(0.0, 0.3)), 0.002, 0.04)
    r_rate = _bounded(lambda: 0.00076 * math.exp(rng.normal(0.0, 0.3)), 0.0002, 0.004)
    name = f"cohort_{index:04d}"
    return {
        "name": name,
        "description": (f"virtual cohort subject {index}: {sex}, {age:.0f} y, {height:.1f} cm, "
                        f"{mass:.1f} kg, strength {strength:.2f}, {'left' if left else 'right'}-handed"),
        "anthropometrics": {"sex": sex, "age_y": round(age, 2), "height_cm": round(height, 2),
                            "mass_kg": round(mass, 2), "handedness": "left" if left else "right"},
        "strength_scale": round(strength, 4),
        "placement": {"reach_fraction": round(reach, 4), "shoulder_above_hand_m": round(above, 4),
                      "shoulder_lateral_m": round(lateral, 4), "elbow_swivel_deg": round(swivel, 2)},
        "motor": {"delay_s": round(delay, 4), "prediction_fraction": round(pred, 4),
                  "stiffness_n_m": round(stiffness, 2), "damping_ns_m": round(damping, 3),
                  "internal_mass_kg": round(m_int, 3), "noise_fraction": round(noise_frac, 4),
                  "noise_floor_n": 0.3, "noise_bandwidth_hz": 3.0},
        "emg": {"gains_v": [float(f"{g:.4g}") for g in gains], "noise_floor_v": 3.0e-6},
        "fatigue": {"fatigue_rate_per_s": float(f"{f_rate:.4g}"),
                    "recovery_rate_per_s": float(f"{r_rate:.4g}")},
    }


def _check(n: object, seed: object) -> tuple[int, int]:
    if isinstance(n, bool) or not isinstance(n, int | np.integer) or not 1 <= int(n) <= 100_000:
        raise PopulationError(f"n must be an integer in [1, 100000], got {n!r}")
    if isinstance(seed, bool) or not isinstance(seed, int | np.integer) or not 0 <= int(seed) < 2**63:
        raise PopulationError(f"seed must be an integer in [0, 2**63), got {seed!r}")
    return int(n), int(seed)


def sample_profiles(n: int, seed: int = 0) -> list[dict[str, Any]]:
    """``n`` validated profile mappings (schema of :mod:`hardware.sim.profiles`), reproducible
    from ``seed``; subject ``i`` depends only on ``(seed, i)``."""
    n, seed = _check(n, seed)
    streams = np.random.SeedSequence(seed).spawn(n)
    out = []
    for i, ss in enumerate(streams):
        data = _one(np.random.default_rng(ss), i)
        profile_from_mapping(data)  # raises ProfileError if a value left the schema
        out.append(data)
    return out


def key_parameters(data: Mapping[str, Any]) -> dict[str, Any]:
    """The parameters results are grouped by: sex, age, height, mass, BMI, strength, handedness,
    shoulder above the hand, hand stiffness, delay."""
    an = data.get("anthropometrics", {})
    h = float(an.get("height_cm", 180.4))
    m = float(an.get("mass_kg", 93.2))
    return {
        "sex": an.get("sex", "male"),
        "age_y": float(an.get("age_y", 23.0)),
        "height_cm": h,
        "mass_kg": m,
        "bmi": round(m / (h / 100.0) ** 2, 2),
        "strength_scale": float(data.get("strength_scale", 1.0)),
        "handedness": an.get("handedness", "right"),
        "shoulder_above_hand_m": float(data.get("placement", {}).get("shoulder_above_hand_m", 0.15)),
        "stiffness_n_m": float(data.get("motor", {}).get("stiffness_n_m", 300.0)),
        "delay_s": float(data.get("motor", {}).get("delay_s", 0.12)),
    }


def age_band(age_y: float) -> str:
    """The subgroup label of an age: 20-39, 40-59, 60-80."""
    return "20-39" if age_y < 40.0 else "40-59" if age_y < 60.0 else "60-80"


def write_profiles(profiles: list[dict[str, Any]], out_dir: str | Path, seed: int | None = None) -> list[Path]:
    """Write each profile as ``<out_dir>/<name>.yaml`` (a header comment says how it was drawn);
    returns the paths."""
    d = Path(out_dir)
    try:
        d.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise PopulationError(f"cannot create the output folder {str(d)!r}: {exc}") from exc
    paths = []
    for data in profiles:
        p = d / f"{data['name']}.yaml"
        head = (f"# Drawn by `myoseek subjects sample`{'' if seed is None else f' (seed {seed})'}; "
                "distributions and sources: docs/cohort.md\n")
        try:
            p.write_text(head + yaml.safe_dump(data, sort_keys=False), encoding="utf-8")
        except OSError as exc:
            raise PopulationError(f"cannot write {str(p)!r}: {exc}") from exc
        paths.append(p)
    return paths
