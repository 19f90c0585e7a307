"""Evidence for a trial's solution: what the trial's own data say about the orientation effect.

The paper's criterion (θ̂ within ±10° for 10 s) says θ̂ stood still; it does not say θ̂ stood at an
optimum, nor that orientation matters at all for this subject (a seeker that never moves meets it).
Every ended trial therefore also reports, from its revolution means:

* ``travel_deg`` — the farthest θ̂ got from θ0 (deg);
* the landscape fit (:func:`backend.control.landscape_fit.fit_landscape`: 2θ/4θ harmonics + drift)
  of the revolution means against the mean orientation shown in each revolution: ``p_value`` of the
  orientation effect (F-test against constant + drift), ``significant`` (p < 0.05); the optimum
  of the fitted curve that the solution lies on (``optimum_deg``, reached by climbing the curve
  from the solution) with its 95 % interval ``ci_deg`` (delta method), and the fit's global
  optimum with its bootstrap interval (``global_optimum_deg``, ``global_ci_deg``; the trial's data
  cover only the orientations it visited, so the global one may be an extrapolation);
* ``gain_pct`` — the fitted J gain of the solution (the criterion's solution, else the final θ̂)
  over θ0, in % of J(θ0), with its 95 % interval ``gain_ci_pct``;
* ``verdict`` — ``converged`` (criterion met and the orientation effect significant),
  ``converged_not_significant`` (criterion met without significant evidence: an inert seeker, a
  flat landscape), ``not_converged_significant`` / ``not_converged``; ``label`` says it in words.

When the orientations shown do not spread enough to fit the model (fewer than 5 distinct mean
orientations, e.g. a seeker that never moved) the effect is not significant and ``reason`` says why.

:class:`RevolutionLog` collects the revolution means in the tick: one call per sample (two
trigonometric functions, a few additions), one small tuple per revolution.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

__all__ = ["DEFERRED_KEY", "RevolutionLog", "VERDICT_LABELS", "complete_evidence", "deferred_evidence",
           "trial_evidence"]

#: A trial result's ``evidence`` block that holds only this key carries the inputs of
#: :func:`trial_evidence` instead of its output: the RT process defers the fit (milliseconds of
#: numpy with its bootstrap, far more than a loop period) to the server, which completes the block
#: with :func:`complete_evidence` when the ``trial_ended`` event arrives. The fit is a deterministic
#: function of these inputs, so the stored result is the same as if the tick had computed it.
DEFERRED_KEY = "_deferred_evidence"

VERDICT_LABELS = {
    "converged": "converged: significant orientation effect",
    "converged_not_significant": "criterion met without significant evidence",
    "not_converged_significant": "not converged (orientation effect significant)",
    "not_converged": "not converged",
}

_HALF_PI = 0.5 * math.pi


def _wrap(x: float) -> float:
    y = _HALF_PI - (_HALF_PI - x) % math.pi
    return _HALF_PI if y <= -_HALF_PI else y


class RevolutionLog:
    """Revolution means of J with the mean orientation shown over the same samples."""

    __slots__ = ("_n_rev", "_n", "_c", "_s", "blocks", "max_travel", "_theta0")

    def __init__(self, n_rev: int, theta0_rad: float) -> None:
        self._n_rev = max(1, int(n_rev))
        self._theta0 = theta0_rad
        self._n = 0
        self._c = 0.0
        self._s = 0.0
        #: (t_s end of revolution, J, mean cos 2θ, mean sin 2θ, θ̂ at the end)
        self.blocks: list[tuple[float, float, float, float, float]] = []
        self.max_travel = 0.0

    def add(self, t_s: float, theta_rad: float, j: float, theta_hat_rad: float) -> None:
        """One valid sample: ``j`` is the revolution mean ending at this sample."""
        self._c += math.cos(2.0 * theta_rad)
        self._s += math.sin(2.0 * theta_rad)
        n = self._n + 1
        if n >= self._n_rev:
            self.blocks.append((t_s, j, self._c / n, self._s / n, theta_hat_rad))
            d = abs(_wrap(theta_hat_rad - self._theta0))
            if d > self.max_travel:
                self.max_travel = d
            n = 0
            self._c = self._s = 0.0
        self._n = n

    def drop_partial(self) -> None:
        """A missing sample: the revolution in progress no longer matches J's window."""
        self._n = 0
        self._c = self._s = 0.0


def _local_optimum(coef: np.ndarray, cov: np.ndarray, near_rad: float) -> tuple[float | None, float | None]:
    """The maximum of the fitted curve that θ̂ climbs to from ``near_rad`` and the half-width of
    its 95 % interval (delta method: ``sd² = gᵀ Σ g``, ``g = -∂J'/∂coef / J''``); None when the
    curve has no maximum within 45° (the half-width is None when the interval is the circle)."""
    a1, b1, a2, b2 = (float(x) for x in coef[1:5])
    th = near_rad
    step = math.radians(0.5)
    for _ in range(400):  # hill-climb on the fitted curve, then Newton
        d1 = 2 * (-a1 * math.sin(2 * th) + b1 * math.cos(2 * th)) + 4 * (-a2 * math.sin(4 * th) + b2 * math.cos(4 * th))
        if abs(d1) < 1e-15:
            break
        nxt = th + math.copysign(step, d1)
        d1n = 2 * (-a1 * math.sin(2 * nxt) + b1 * math.cos(2 * nxt)) + 4 * (-a2 * math.sin(4 * nxt) + b2 * math.cos(4 * nxt))
        th = nxt
        if d1n * d1 < 0:
            break
    for _ in range(6):
        c2, s2, c4, s4 = math.cos(2 * th), math.sin(2 * th), math.cos(4 * th), math.sin(4 * th)
        d1 = 2 * (-a1 * s2 + b1 * c2) + 4 * (-a2 * s4 + b2 * c4)
        d2 = -4 * (a1 * c2 + b1 * s2) - 16 * (a2 * c4 + b2 * s4)
        if not d2 < 0:
            return None, None
        th -= max(-0.01, min(0.01, d1 / d2))
    if abs(_wrap(th - near_rad)) > math.radians(45.0):
        return None, None
    c2, s2, c4, s4 = math.cos(2 * th), math.sin(2 * th), math.cos(4 * th), math.sin(4 * th)
    d2 = -4 * (a1 * c2 + b1 * s2) - 16 * (a2 * c4 + b2 * s4)
    g = np.zeros(len(coef))
    g[1:5] = np.array([-2 * s2, 2 * c2, -4 * s4, 4 * c4]) / (-d2)
    sd = math.sqrt(max(float(g @ cov @ g), 0.0))
    half = 1.96 * sd
    return _wrap(th), (half if half < 0.5 * math.pi * 0.95 else None)


def trial_evidence(log: RevolutionLog, theta0_rad: float, solution_rad: float | None,
                   final_theta_hat_rad: float, converged: bool, *, alpha: float = 0.05,
                   n_boot: int = 400) -> dict[str, Any]:
    """The ``evidence`` block of a trial result (degrees, percent; see the module doc)."""
    from backend.control.landscape_fit import LandscapeFitError, fit_landscape, gain_between

    travel = max(log.max_travel, abs(_wrap(final_theta_hat_rad - theta0_rad)))
    target = solution_rad if solution_rad is not None else final_theta_hat_rad
    out: dict[str, Any] = {
        "significant": False,
        "p_value": None,
        "gain_pct": None,
        "gain_ci_pct": None,
        "ci_deg": None,
        "optimum_deg": None,
        "global_optimum_deg": None,
        "global_ci_deg": None,
        "peak_to_peak_pct": None,
        "travel_deg": round(math.degrees(travel), 3),
        "revolutions": len(log.blocks),
        "solution_deg": round(math.degrees(target), 3),
        "reason": None,
    }
    if log.blocks:
        b = np.asarray(log.blocks, dtype=float)
        theta = 0.5 * np.arctan2(b[:, 3], b[:, 2])
        try:
            fit = fit_landscape(theta, b[:, 1], b[:, 0], alpha=alpha, n_boot=n_boot)
        except LandscapeFitError as exc:
            out["reason"] = f"no fit of the orientation effect: {exc}"
        else:
            g = gain_between(fit, theta0_rad, target)
            local, half = _local_optimum(fit.coef, fit.cov, target)
            out.update(
                significant=bool(fit.significant),
                p_value=float(fit.p_value),
                gain_pct=round(g.gain_pct, 3),
                gain_ci_pct=[round(g.ci_pct[0], 3), round(g.ci_pct[1], 3)],
                optimum_deg=None if local is None else round(math.degrees(local), 3),
                ci_deg=None if local is None or half is None else
                [round(math.degrees(_wrap(local - half)), 3), round(math.degrees(_wrap(local + half)), 3)],
                global_optimum_deg=round(fit.optimum_deg, 3),
                global_ci_deg=None if fit.ci_full else [round(x, 3) for x in fit.ci_deg],
                peak_to_peak_pct=round(fit.peak_to_peak_pct, 3),
            )
            if not fit.significant:
                out["reason"] = (f"orientation changes J by {fit.peak_to_peak_pct:.1f} % ± "
                                 f"{fit.peak_to_peak_sd_pct:.1f} % (p = {fit.p_value:.2g}): "
                                 "no significant preference")
    else:
        out["reason"] = "no complete revolution of J was recorded"
    sig = out["significant"]
    verdict = ("converged" if sig else "converged_not_significant") if converged else (
        "not_converged_significant" if sig else "not_converged")
    out["verdict"] = verdict
    out["label"] = VERDICT_LABELS[verdict]
    return out


class _Blocks:
    """What :func:`trial_evidence` reads of a :class:`RevolutionLog`: ``blocks``, ``max_travel``."""

    __slots__ = ("blocks", "max_travel")

    def __init__(self, blocks: list[tuple[float, ...]], max_travel: float) -> None:
        self.blocks = blocks
        self.max_travel = max_travel


def deferred_evidence(log: RevolutionLog, theta0_rad: float, solution_rad: float | None,
                      final_theta_hat_rad: float, converged: bool) -> dict[str, Any]:
    """The inputs of :func:`trial_evidence` as a placeholder ``evidence`` block (see
    :data:`DEFERRED_KEY`): a copy of the revolution means, a few floats; no fit."""
    return {DEFERRED_KEY: {
        "blocks": list(log.blocks), "max_travel": log.max_travel, "theta0_rad": theta0_rad,
        "solution_rad": solution_rad, "final_theta_hat_rad": final_theta_hat_rad,
        "converged": converged}}


def complete_evidence(result: Any) -> bool:
    """Replace a deferred ``evidence`` block of the trial ``result`` (a dict) by the evidence, in
    place (the key keeps its position). True when there was one to complete."""
    if not isinstance(result, dict):
        return False
    ev = result.get("evidence")
    if not (isinstance(ev, dict) and DEFERRED_KEY in ev):
        return False
    d = ev[DEFERRED_KEY]
    result["evidence"] = trial_evidence(
        _Blocks([tuple(b) for b in d["blocks"]], float(d["max_travel"])),  # type: ignore[arg-type]
        d["theta0_rad"], d["solution_rad"], d["final_theta_hat_rad"], bool(d["converged"]))
    return True
