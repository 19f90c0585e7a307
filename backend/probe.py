"""The landscape probe: measure what the ellipse's orientation does to J for this subject.

A probe is one trial in mode ``probe`` (see :class:`backend.rt.trial.ProbeSchedule`): θ is held at ``N``
orientations spread over the half-turn, visited in the order that best separates a slow drift
(fatigue, warm-up) from the orientation effect (:func:`~backend.control.landscape_fit.probe_orientations`).
At each, the subject tracks ``settle_revolutions`` after θ has reached it through the rate
limiter, then ``revolutions`` whole revolutions are each recorded as the revolution's mean J.
:func:`analyse_probe` fits ``J(θ) = c0 + Σ_{h=1,2} (a_h cos 2hθ + b_h sin 2hθ) + drift·t`` to
those means (:mod:`backend.control.landscape_fit`) and reports the optimum with its interval,
the peak-to-peak change, the F-test of the orientation terms, the curvature and the classic ESC
gain for a chosen local time constant. Method and assumptions: docs/probe.md.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from backend.control.exercise import Exercise, resolve_exercise
from backend.control.landscape_fit import LandscapeFitError, fit_landscape, probe_orientations

__all__ = [
    "DEFAULT_ORIENTATIONS",
    "DEFAULT_REVOLUTIONS",
    "SUGGESTED_K_A_RAD",
    "SUGGESTED_K_TAU_S",
    "analyse_probe",
    "probe_trial_config",
    "run_probe",
]

#: The fit needs at least this many revolution means (6 parameters + 2 residual degrees of freedom).
MIN_REVOLUTION_MEANS = 8
DEFAULT_ORIENTATIONS = 6
DEFAULT_REVOLUTIONS = 3
#: The classic seeker's dither (the paper's a = 0.1 rad) and the local time constant the
#: suggested gain aims at (s): a few dither periods, well inside a 60-120 s trial.
SUGGESTED_K_A_RAD = 0.1
SUGGESTED_K_TAU_S = 8.0
#: Fitted-curve points returned for plotting (every 5°).
_CURVE_DEG = np.arange(-90.0, 90.01, 5.0)


def probe_trial_config(
    weights: list[float],
    exercise: Exercise | str | dict[str, Any] | None = None,
    orientations: int = DEFAULT_ORIENTATIONS,
    revolutions: int = DEFAULT_REVOLUTIONS,
    settle_revolutions: float = 1.0,
    offset_deg: float = 0.0,
) -> dict[str, Any]:
    """The trial configuration (a dict for :meth:`TrialConfig.from_dict`) of one probe."""
    ex = resolve_exercise(exercise)
    order = probe_orientations(orientations, revolutions, offset_deg=offset_deg)
    # Upper bound on the rig time: per orientation a transit of at most 90° at 30°/s, the settle
    # and the measured revolutions, plus the first revolution and a margin.
    per = 3.0 + (settle_revolutions + revolutions) * ex.period_s
    return {
        "weights": list(weights),
        "theta0_rad": float(order[0]),
        "max_duration_s": min(3600.0, orientations * per + 2 * ex.period_s + 10.0),
        "stop_on_convergence": False,
        "mode": "probe",
        "exercise": ex.to_dict(),
        "probe": {
            "orientations_rad": [float(x) for x in order],
            "revolutions": int(revolutions),
            "settle_revolutions": float(settle_revolutions),
        },
    }


def analyse_probe(
    result: dict[str, Any],
    *,
    a_rad: float = SUGGESTED_K_A_RAD,
    tau_s: float = SUGGESTED_K_TAU_S,
    units: str = "V",
) -> dict[str, Any]:
    """The probe's report from a trial result (``result["probe"]`` holds the revolution means).

    Raises :class:`LandscapeFitError` when the trial did not record enough revolutions.
    """
    p = result.get("probe") or {}
    theta = np.asarray(p.get("theta_rad", []), dtype=float)
    j = np.asarray(p.get("J", []), dtype=float)
    t = np.asarray(p.get("t_s", []), dtype=float)
    fit = fit_landscape(theta, j, t)
    out = fit.to_dict(a=a_rad, tau_s=tau_s)
    mean, se = fit.evaluate(np.radians(_CURVE_DEG))
    k = out.get("suggested_k")
    out.update({
        "suggested_k": k if fit.significant else None,
        "suggested_k_if_real": k,
        "suggested_k_a_rad": a_rad,
        "suggested_k_tau_s": tau_s,
        "duration_s": float(result.get("duration_s", math.nan)),
        "theta_deg": [math.degrees(x) for x in theta.tolist()],
        "t_s": t.tolist(),
        "J": j.tolist(),
        "J_units": units,
        "n_revolutions": int(j.size),
        "complete": bool(p.get("complete", False)),
        "curve": {"theta_deg": _CURVE_DEG.tolist(), "J": mean.tolist(), "J_se": se.tolist()},
    })
    return out


def run_probe(
    weights: list[float],
    subject: str = "default",
    seed: int = 0,
    exercise: Exercise | str | dict[str, Any] | None = None,
    orientations: int = DEFAULT_ORIENTATIONS,
    revolutions: int = DEFAULT_REVOLUTIONS,
    fatigue: bool = True,
    session: Any = None,
) -> dict[str, Any]:
    """Run one probe headless on the simulated rig and return :func:`analyse_probe`'s report
    (plus ``exercise``, ``status``, ``rms_tracking_error_cm``). ``session`` reuses a
    :class:`~backend.rt.runner.HeadlessSession` (its fatigue carries on)."""
    from backend.rt.runner import HeadlessSession

    ex = resolve_exercise(exercise)
    cfg = probe_trial_config(weights, ex, orientations, revolutions)
    own = session is None
    sess = HeadlessSession(subject=subject, seed=seed, fatigue=fatigue) if own else session
    try:
        run = sess.run_trial(cfg, record=False)
    finally:
        if own:
            sess.close()
    rms = run.result.get("rms_tracking_error_m")
    head = {
        "status": run.status,
        "weights": list(weights),
        "exercise": ex.to_dict(),
        "rms_tracking_error_cm": None if rms is None else 100.0 * rms,
    }
    try:
        report = analyse_probe(run.result)
    except LandscapeFitError as exc:
        return {**head, "error": str(exc), "duration_s": run.result.get("duration_s")}
    return {**head, **report}
