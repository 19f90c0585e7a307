"""The joint-3 velocity abort under the resist presets (issue 16 item 1, docs/cohort.md).

Cause: the simulated subject's cubic extrapolation turned the kink in the dot's path when the
seeker takes over (θ still turning toward θ0 ≈ ±80° at the rate limit, then turning back) into a
~95 N push that tore the WAM's joint 3 out of its 15 N·m hold. The subject now caps what it
intends at what it has seen the dot do. These trials are the headless ones the cohort benchmark
runs; joint velocities come from the recorded rows.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from backend.columns import ROW_COLUMNS
from backend.rt.runner import HeadlessSession
from hardware.sim.population import sample_profiles, write_profiles

_DQ = [ROW_COLUMNS.index(f"dq{i}_rad_s") for i in range(1, 5)]
LIMIT = 4.0  # the safety supervisor's joint velocity limit (rad/s)


@pytest.fixture(scope="module")
def cohort(tmp_path_factory: pytest.TempPathFactory) -> list[Path]:
    # The cohort of docs/cohort.md: population seed 0 (subject i depends only on the seed and i).
    return write_profiles(sample_profiles(11, 0), tmp_path_factory.mktemp("cohort"), 0)


def _trial(path: Path, preset: str, theta0_deg: float, seed: int, seconds: float) -> tuple[str, str | None, float, dict]:
    sess = HeadlessSession(subject=str(path), seed=seed, settle_s=2.0)
    try:
        run = sess.run_trial({"weights": [3, 5, 1, 1], "theta0_rad": math.radians(theta0_deg),
                              "max_duration_s": seconds, "stop_on_convergence": False, "exercise": preset})
        reason = sess.tick.safety.reason if run.status == "aborted" else None
    finally:
        sess.close()
    assert run.rows is not None
    peak = float(np.abs(run.rows[:, _DQ]).max())
    return run.status, reason, peak, run.result


def test_cohort_0002_resist_at_minus_80_completes_well_inside_the_velocity_limit(cohort: list[Path]) -> None:
    # The reproduction of docs/cohort.md: before the fix, 2.59 s in, joint 3 at -4.09 rad/s (abort).
    assert cohort[2].stem == "cohort_0002"
    status, reason, peak, result = _trial(cohort[2], "resist", -80.0, 1, 3.2)
    assert status == "completed", reason
    assert peak < 0.5 * LIMIT  # 1.32 rad/s now; the abort at 4.09 rad/s before
    assert result["interaction_work_j"] <= 1e-9  # resist stayed passive


# The cohort's near misses before the fix (12 subjects × resist, resist-light, resist-strong ×
# θ0 ±80°, seed 1, 3-s trials: peak |q̇| 1.86-3.75 rad/s for these, 7 of the 72 above 3 rad/s,
# one abort); after it every one of the 72 stays below 1.35 rad/s (docs/cohort.md).
@pytest.mark.parametrize(
    ("subject", "preset", "theta0_deg"),
    [
        (2, "resist-strong", -80.0), (4, "resist", -80.0), (0, "resist", -80.0), (10, "resist", -80.0),
        (2, "resist-light", -80.0), (4, "resist-light", -80.0), (2, "resist-light", 80.0),
        (2, "resist-strong", 80.0),
    ],
)
def test_cohort_subjects_under_the_resist_presets_near_plus_minus_80_do_not_abort(
    cohort: list[Path], subject: int, preset: str, theta0_deg: float
) -> None:
    # Short trials over the seeker's take-over (2.4 s) and the subject's response to it.
    status, reason, peak, _ = _trial(cohort[subject], preset, theta0_deg, 1, 3.0)
    assert status == "completed", reason
    assert peak < 0.5 * LIMIT
