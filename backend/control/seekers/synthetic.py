"""A synthetic plant for seekers (no rig): a known landscape, known noise, known drift.

Per EMG sample ``n`` the "activation" is ``x_n = scale · L(θ_n, t_n) + w_n`` with
``L(θ, t) = 1 + drift_per_min · t/60 + (depth/2) · cos 2(θ - θ*)`` (+ an optional 4θ term), ``θ_n``
the orientation applied (the command through a 30°/s rate limiter, as the tick does), and white
noise ``w_n`` whose mean over one revolution has SD ``noise · scale``. The objective is the
one-revolution moving mean of ``x`` (as :class:`backend.control.objective.Objective`), so a
seeker sees what it sees on the rig minus the muscle and tracking dynamics.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from backend.control.seekers import Seeker


@dataclass(frozen=True)
class Landscape:
    """``scale · (1 + drift·t/60 + (depth/2) cos 2(θ-θ*) + (depth4/2) cos 4(θ-θ4))``."""

    optimum_rad: float = math.radians(35.0)
    depth: float = 0.10
    depth4: float = 0.0
    phase4_rad: float = 0.0
    drift_per_min: float = 0.0
    scale: float = 1e-3
    #: the optimum moves at this rate (rad/min), for tracking tests
    optimum_drift_rad_min: float = 0.0

    def value(self, theta: float, t_s: float) -> float:
        opt = self.optimum_rad + self.optimum_drift_rad_min * t_s / 60.0
        return self.scale * (1.0 + self.drift_per_min * t_s / 60.0
                             + 0.5 * self.depth * math.cos(2.0 * (theta - opt))
                             + 0.5 * self.depth4 * math.cos(4.0 * (theta - self.phase4_rad)))

    def curvature_per_rad2(self) -> float:
        """|J''| at the optimum (pure 2θ part): 2·depth·scale."""
        return 2.0 * self.depth * self.scale


@dataclass
class SyntheticRun:
    t_s: np.ndarray
    theta_hat_rad: np.ndarray
    theta_rad: np.ndarray


def run_synthetic(seeker: Seeker, land: Landscape, *, duration_s: float, noise: float = 0.01,
                  seed: int = 0, dt_s: float = 5e-4, t_rev_s: float = 2.0, theta0_rad: float = 0.0,
                  rate_limit_rad_s: float = math.radians(30.0), start_after_revs: float = 1.0,
                  nan_between_s: tuple[float, float] | None = None, decimate: int = 20,
                  filtered_tau_s: float = 0.0) -> SyntheticRun:
    """Drive ``seeker`` on ``land`` for ``duration_s``; returns every ``decimate``-th sample.

    Like the tick: θ is rate-limited; the seeker starts once one revolution of J is in.
    """
    rng = np.random.default_rng(seed)
    n_rev = int(round(t_rev_s / dt_s))
    n = int(round(duration_s / dt_s))
    w = rng.standard_normal(n) * (noise * land.scale * math.sqrt(n_rev))
    w_l = w.tolist()
    ring = [0.0] * n_rev
    acc = 0.0
    filled = 0
    theta = theta0_rad
    cmd = theta0_rad
    theta_hat = theta0_rad
    lim = rate_limit_rad_s * dt_s
    start_n = int(round(start_after_revs * n_rev))
    a_f = dt_s / filtered_tau_s if filtered_tau_s > 0 else 1.0
    j_f = math.nan
    ts, ths, thc = [], [], []
    for i in range(n):
        t = (i + 1) * dt_s
        x = land.value(theta, t) + w_l[i]
        k = i % n_rev
        acc += x - ring[k]
        ring[k] = x
        filled = min(filled + 1, n_rev)
        j = acc / filled
        j_f = j if j_f != j_f else j_f + a_f * (j - j_f)
        if i + 1 >= start_n:
            jin = j_f if seeker.uses_filtered_j else j
            if nan_between_s is not None and nan_between_s[0] <= t < nan_between_s[1]:
                jin = math.nan
            cmd = seeker.step(jin, theta)
            theta_hat = seeker.theta_hat
        d = cmd - theta
        d -= math.pi * round(d / math.pi)
        d = max(-lim, min(lim, d))
        theta = theta + d
        if theta > 0.5 * math.pi:
            theta -= math.pi
        elif theta <= -0.5 * math.pi:
            theta += math.pi
        if i % decimate == 0:
            ts.append(t)
            ths.append(theta_hat)
            thc.append(theta)
    return SyntheticRun(np.asarray(ts), np.asarray(ths), np.asarray(thc))


def time_to_success(run: SyntheticRun, land: Landscape, frac: float = 0.8, hold_s: float = 10.0) -> float | None:
    """First time θ̂ enters the set where the landscape's orientation part is within the top
    ``1 - frac`` of its range, and stays ≥ ``hold_s``; None if never."""
    th = run.theta_hat_rad
    rel = np.array([land.value(x, 0.0) for x in th])
    grid = np.linspace(-0.5 * math.pi, 0.5 * math.pi, 721)
    vals = np.array([land.value(x, 0.0) for x in grid])
    lo, hi = float(vals.min()), float(vals.max())
    good = rel >= lo + frac * (hi - lo)
    return first_stay(run.t_s, good, hold_s)


def first_stay(t: np.ndarray, good: np.ndarray, hold_s: float) -> float | None:
    """First time ``good`` becomes True and then stays True for at least ``hold_s``; None if it
    never does (an entry less than ``hold_s`` before the end of the series does not count)."""
    start = None
    for ti, g in zip(t.tolist(), good.tolist(), strict=True):
        if g:
            if start is None:
                start = ti
            if ti - start >= hold_s:
                return start
        else:
            start = None
    return None
