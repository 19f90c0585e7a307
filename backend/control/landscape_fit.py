"""Fit of the orientation landscape J(theta) from revolution means (the landscape probe's maths).

Model, theta in rad on the period-pi circle of an ellipse orientation, t in s::

    J(theta, t) = c0 + sum_{h=1,2} (a_h cos 2h theta + b_h sin 2h theta) + drift * (t - t_ref)

fitted by (weighted) least squares to per-revolution means ``(theta_i, t_i, J_i)``; ``t_ref`` is
the (weighted) mean time, so ``c0`` is the level at the middle of the measurement and the
evaluated curve is the landscape "now-averaged", free of the linear drift (fatigue, warm-up).

What is reported (see :class:`LandscapeFit`):

* ``optimum`` theta* — the global maximum of the fitted curve (MyoSeek maximises J), on
  (-pi/2, pi/2].
* ``ci`` — a 95 % interval for theta* from a parametric bootstrap: coefficient vectors are drawn
  from a multivariate t with ``n - p`` degrees of freedom (the residual variance is estimated,
  so a normal would under-cover with few points) around the estimate with the estimated
  covariance, theta* is recomputed for each draw, and the interval is theta*-hat plus the
  2.5/97.5 % quantiles of the wrapped differences. This stays honest where the delta method does
  not: on a shallow landscape the maximum can jump between two local maxima, and the bootstrap
  sees it. When the differences fill the half-turn the interval is the whole circle
  (``ci_full``).  The draws use a fixed seed, so a fit is a deterministic function of its data.
* ``peak_to_peak_pct`` — (max - min) of the fitted orientation terms over theta, in % of c0,
  with its bootstrap standard deviation. On a flat landscape this is positive (noise has a
  peak-to-peak too); ``p_value`` is what says whether it is real.
* ``p_value`` — the F-test of the four orientation terms against constant + drift;
  ``significant`` is ``p_value < alpha`` (0.05).
* ``curvature`` — J''(theta*) in J's units per rad^2 (negative at a maximum).
* :meth:`LandscapeFit.suggested_k` — the classic ESC gain for a local time constant ``tau_s``
  with dither amplitude ``a`` (rad): the averaged classic scheme has tau = 2 / (k a |J''|)
  (see :mod:`backend.control.esc`), so k = 2 / (a |J''| tau).

Pure numpy/scipy, no I/O; a fit of a few hundred points with the default 2000 draws takes a few
milliseconds. Not for the tick.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import numpy.typing as npt

from core.errors import InputError

__all__ = [
    "LandscapeFit",
    "LandscapeFitError",
    "design_matrix",
    "f_sf",
    "fit_landscape",
    "gain_between",
    "probe_orientations",
    "wrap_half_pi_deg",
]

def f_sf(f: float, dfn: int, dfd: int) -> float:
    """Survival function of the F distribution with ``(dfn, dfd)`` degrees of freedom at ``f``:
    ``scipy.stats.f.sf(f, dfn, dfd)`` to the bit (the same ``scipy.special.fdtrc`` inside its
    support, its values outside: 1 at or below 0, 0 at +inf, NaN for NaN or non-positive
    degrees of freedom), without importing ``scipy.stats`` (0.9-1.5 s at the end of a fresh
    process's first trial); ``scipy.special`` (~0.1 s) is imported on the first call."""
    if math.isnan(f) or not (dfn > 0 and dfd > 0):
        return math.nan
    if f <= 0.0:
        return 1.0
    if math.isinf(f):
        return 0.0
    from scipy import special

    return float(special.fdtrc(dfn, dfd, f))


_HALF_PI = 0.5 * math.pi
#: Number of orientation coefficients (a1, b1, a2, b2); the full model has these + c0 + drift.
N_ORIENT = 4
#: Grid used to locate the maxima of the fitted curve before Newton refinement (0.5 deg step).
_GRID = np.linspace(-_HALF_PI, _HALF_PI, 361)[1:]
_GRID_FEATURES = np.stack(
    [np.cos(2 * _GRID), np.sin(2 * _GRID), np.cos(4 * _GRID), np.sin(4 * _GRID)], axis=0
)  # (4, G)


class LandscapeFitError(InputError, ValueError):
    """Unusable probe data; the message names the field and what is needed."""


def wrap_half_pi(x: npt.ArrayLike) -> np.ndarray:
    """Wrap angles (rad) onto (-pi/2, pi/2]."""
    x = np.asarray(x, dtype=float)
    w = _HALF_PI - np.mod(_HALF_PI - x, math.pi)
    return np.where(w <= -_HALF_PI, _HALF_PI, w)


def wrap_half_pi_deg(x_deg: float) -> float:
    """Wrap an angle in degrees onto (-90, 90]."""
    return float(np.degrees(wrap_half_pi(math.radians(x_deg))))


def design_matrix(theta: npt.ArrayLike, t: npt.ArrayLike | None, t_ref: float = 0.0) -> np.ndarray:
    """Columns [1, cos 2θ, sin 2θ, cos 4θ, sin 4θ] (+ [t - t_ref] when ``t`` is given)."""
    th = np.asarray(theta, dtype=float)
    cols = [np.ones_like(th), np.cos(2 * th), np.sin(2 * th), np.cos(4 * th), np.sin(4 * th)]
    if t is not None:
        cols.append(np.asarray(t, dtype=float) - t_ref)
    return np.stack(cols, axis=1)


def _orient_curve(coef4: np.ndarray) -> np.ndarray:
    """Orientation part of the curve on the grid: (..., 4) -> (..., G)."""
    return coef4 @ _GRID_FEATURES


def _derivs(coef4: np.ndarray, th: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """First and second derivative of the orientation terms at ``th`` (broadcast over rows)."""
    a1, b1, a2, b2 = coef4[..., 0], coef4[..., 1], coef4[..., 2], coef4[..., 3]
    c2, s2, c4, s4 = np.cos(2 * th), np.sin(2 * th), np.cos(4 * th), np.sin(4 * th)
    d1 = 2 * (-a1 * s2 + b1 * c2) + 4 * (-a2 * s4 + b2 * c4)
    d2 = -4 * (a1 * c2 + b1 * s2) - 16 * (a2 * c4 + b2 * s4)
    return d1, d2


def _argmax_theta(coef4: np.ndarray) -> np.ndarray:
    """Global maximiser of the orientation terms, for each row of ``coef4`` ((..., 4) -> (...))."""
    coef4 = np.atleast_2d(coef4)
    curve = _orient_curve(coef4)
    th = _GRID[np.argmax(curve, axis=-1)]
    for _ in range(4):  # Newton from the 0.5-degree grid point: converges to ~1e-12 rad
        d1, d2 = _derivs(coef4, th)
        step = np.where(d2 < 0, d1 / np.where(d2 < 0, d2, -1.0), 0.0)
        th = th - np.clip(step, -0.01, 0.01)
    return wrap_half_pi(th)


@dataclass(frozen=True)
class LandscapeFit:
    """Result of :func:`fit_landscape`. Angles in rad unless the name says deg; J in its units."""

    coef: np.ndarray  # [c0, a1, b1, a2, b2(, drift)]
    cov: np.ndarray  # covariance of coef
    dof: int  # residual degrees of freedom n - p
    n: int  # number of points
    residual_sd: float  # sd of one unit-weight point about the fit
    t_ref: float  # the time c0 refers to (s)
    has_drift: bool
    optimum: float  # theta* (rad), (-pi/2, pi/2]
    ci: tuple[float, float]  # 95 % interval (low, high), rad; low > high means it wraps
    ci_full: bool  # the interval is the whole half-turn: no preferred orientation
    peak_to_peak_pct: float
    peak_to_peak_sd_pct: float
    p_value: float
    significant: bool
    alpha: float
    curvature: float  # J''(theta*) per rad^2
    f_stat: float
    _draws: np.ndarray = field(repr=False, compare=False)  # bootstrap coefficient draws (B, p)

    # -- derived ----------------------------------------------------------------------------
    @property
    def c0(self) -> float:
        return float(self.coef[0])

    @property
    def drift(self) -> float:
        """Linear drift of J in its units per second (0 when fitted without time)."""
        return float(self.coef[5]) if self.has_drift else 0.0

    @property
    def optimum_deg(self) -> float:
        return math.degrees(self.optimum)

    @property
    def ci_deg(self) -> tuple[float, float]:
        return (math.degrees(self.ci[0]), math.degrees(self.ci[1]))

    @property
    def ci_halfwidth_deg(self) -> float:
        """Half of the interval's length in degrees (90 when it is the whole circle)."""
        lo, hi = self.ci
        length = (hi - lo) % math.pi if not self.ci_full else math.pi
        return math.degrees(length) / 2.0

    def ci_contains(self, theta: float) -> bool:
        """Whether ``theta`` (rad, any period-pi representative) lies in the 95 % interval."""
        if self.ci_full:
            return True
        lo, hi = self.ci
        return float((theta - lo) % math.pi) <= float((hi - lo) % math.pi) + 1e-12

    def suggested_k(self, a: float, tau_s: float) -> float:
        """Classic ESC gain giving the local time constant ``tau_s`` with dither ``a`` rad.

        ``inf`` when the curvature is zero (nothing to climb); callers should check
        ``significant`` before using it.
        """
        if not (a > 0 and tau_s > 0):
            raise LandscapeFitError(f"suggested_k: a={a!r} and tau_s={tau_s!r} must both be > 0")
        curv = abs(self.curvature)
        return math.inf if curv == 0 else 2.0 / (a * curv * tau_s)

    def evaluate(
        self, theta: npt.ArrayLike, t: float | None = None
    ) -> tuple[np.ndarray, np.ndarray]:
        """Fitted J at ``theta`` (rad) and its standard error; at ``t_ref`` unless ``t`` is given."""
        x = self._features(theta, t)
        mean = x @ self.coef
        se = np.sqrt(np.maximum(np.einsum("ij,jk,ik->i", x, self.cov, x), 0.0))
        return mean, se

    def _features(self, theta: npt.ArrayLike, t: float | None) -> np.ndarray:
        th = np.atleast_1d(np.asarray(theta, dtype=float))
        x = design_matrix(
            th,
            np.full_like(th, self.t_ref if t is None else t) if self.has_drift else None,
            self.t_ref,
        )
        return x

    def summary(self) -> str:
        """One line for a therapist, e.g. 'orientation changes J by 1.2 % ± 0.9 %: no significant preference'."""
        head = f"orientation changes J by {self.peak_to_peak_pct:.1f} % ± {self.peak_to_peak_sd_pct:.1f} %"
        if not self.significant:
            return f"{head}: no significant preference (p = {self.p_value:.2f})"
        if self.ci_full:
            where = f"best near {self.optimum_deg:.0f}° but its interval spans the half-turn"
        else:
            lo, hi = self.ci_deg
            where = f"best at {self.optimum_deg:.0f}° (95 % interval {lo:.0f}° to {hi:.0f}°)"
        return f"{head} (p = {self.p_value:.3g}): {where}"

    def to_dict(self, *, a: float | None = None, tau_s: float | None = None) -> dict[str, Any]:
        """JSON-ready fields (degrees); ``suggested_k`` when ``a`` and ``tau_s`` are given."""
        out: dict[str, Any] = {
            "optimum_deg": self.optimum_deg,
            "ci_deg": list(self.ci_deg),
            "ci_full": self.ci_full,
            "peak_to_peak_pct": self.peak_to_peak_pct,
            "peak_to_peak_sd_pct": self.peak_to_peak_sd_pct,
            "p_value": self.p_value,
            "significant": self.significant,
            "curvature_per_rad2": self.curvature,
            "residual_sd": self.residual_sd,
            "drift_per_s": self.drift,
            "coefficients": {
                k: float(v)
                for k, v in zip(("c0", "a1", "b1", "a2", "b2", "drift"), self.coef, strict=False)
            },
            "summary": self.summary(),
        }
        if a is not None and tau_s is not None:
            k = self.suggested_k(a, tau_s)
            out["suggested_k"] = k if math.isfinite(k) else None
        return out


def _circular_interval(
    center: float, draws_theta: np.ndarray, level: float
) -> tuple[float, float, bool]:
    """theta-hat + quantiles of the wrapped bootstrap differences; full when they fill the circle."""
    d = wrap_half_pi(draws_theta - center)
    lo_q, hi_q = np.quantile(d, [(1 - level) / 2, (1 + level) / 2])
    # An interval of (nearly) the whole half-turn: no information on where the maximum is.
    if hi_q - lo_q >= math.pi * 0.95:
        return -_HALF_PI, _HALF_PI, True
    return float(wrap_half_pi(center + lo_q)), float(wrap_half_pi(center + hi_q)), False


def fit_landscape(
    theta: npt.ArrayLike,
    J: npt.ArrayLike,
    t: npt.ArrayLike | None = None,
    weights: npt.ArrayLike | None = None,
    *,
    alpha: float = 0.05,
    level: float = 0.95,
    n_boot: int = 2000,
    seed: int = 0,
) -> LandscapeFit:
    """Fit the 2θ/4θ landscape (+ linear drift when ``t`` is given) to revolution means.

    ``theta`` in rad (any representative; the model is period-pi), ``J`` the revolution means,
    ``t`` their times (s), ``weights`` relative inverse variances (e.g. samples per revolution);
    the residual variance is estimated from the data, so only ratios of weights matter.
    """
    th = np.asarray(theta, dtype=float).ravel()
    y = np.asarray(J, dtype=float).ravel()
    if th.shape != y.shape:
        raise LandscapeFitError(f"theta has {th.size} values but J has {y.size}")
    has_drift = t is not None
    tt = np.asarray(t, dtype=float).ravel() if has_drift else None
    if tt is not None and tt.shape != y.shape:
        raise LandscapeFitError(f"t has {tt.size} values but J has {y.size}")
    w = np.ones_like(y) if weights is None else np.asarray(weights, dtype=float).ravel()
    if w.shape != y.shape:
        raise LandscapeFitError(f"weights has {w.size} values but J has {y.size}")
    finite = np.isfinite(th) & np.isfinite(y) & np.isfinite(w) & (w > 0)
    if tt is not None:
        finite &= np.isfinite(tt)
    th, y, w = th[finite], y[finite], w[finite]
    tt = tt[finite] if tt is not None else None
    p = 1 + N_ORIENT + (1 if has_drift else 0)
    n = y.size
    if n < p + 2:
        raise LandscapeFitError(
            f"J: {n} usable revolution means, need at least {p + 2} for this model"
        )
    if not (0 < alpha < 1 and 0 < level < 1):
        raise LandscapeFitError(f"alpha={alpha!r} and level={level!r} must lie in (0, 1)")
    # Distinct orientations: the 4 harmonic terms need >= 5 distinct theta (mod pi).
    distinct = np.unique(np.round(np.degrees(wrap_half_pi(th)), 3)).size
    if distinct < 5:
        raise LandscapeFitError(
            f"theta: {distinct} distinct orientations, need at least 5 for the 2θ/4θ model"
        )

    t_ref = float(np.sum(w * tt) / np.sum(w)) if tt is not None else 0.0
    X = design_matrix(th, tt, t_ref)
    sw = np.sqrt(w)
    Xw, yw = X * sw[:, None], y * sw
    coef, *_ = np.linalg.lstsq(Xw, yw, rcond=None)
    resid = yw - Xw @ coef
    rss = float(resid @ resid)
    dof = n - p
    s2 = rss / dof
    xtx_inv = np.linalg.pinv(Xw.T @ Xw)
    cov = s2 * xtx_inv

    # F-test of the orientation terms: reduced model = constant (+ drift).
    red_cols = [0] + ([5] if has_drift else [])
    Xr = Xw[:, red_cols]
    cr, *_ = np.linalg.lstsq(Xr, yw, rcond=None)
    rr = yw - Xr @ cr
    rss_r = float(rr @ rr)
    if rss <= 0.0:
        f_stat = math.inf if rss_r > 0 else 0.0
        p_value = 0.0 if rss_r > 0 else 1.0
    else:
        f_stat = ((rss_r - rss) / N_ORIENT) / s2
        p_value = f_sf(f_stat, N_ORIENT, dof)

    orient = coef[1:5]
    optimum = float(_argmax_theta(orient)[0])
    _, d2 = _derivs(orient, np.array(optimum))
    curvature = float(d2)
    curve = _orient_curve(orient)
    c0 = float(coef[0])
    scale = abs(c0) if c0 != 0 else 1.0
    ptp = float(np.ptp(curve)) / scale * 100.0

    # Parametric bootstrap: multivariate t (dof n - p) around coef with covariance cov.
    rng = np.random.default_rng(seed)
    chol = _safe_cholesky(cov)
    z = rng.standard_normal((n_boot, p)) @ chol.T
    chi = rng.chisquare(dof, size=(n_boot, 1)) / dof
    draws = coef + z / np.sqrt(chi)
    th_b = _argmax_theta(draws[:, 1:5])
    lo, hi, full = _circular_interval(optimum, th_b, level)
    ptp_b = (
        np.ptp(_orient_curve(draws[:, 1:5]), axis=-1)
        / np.maximum(np.abs(draws[:, 0]), 1e-300)
        * 100.0
    )
    ptp_sd = float(np.std(ptp_b))

    return LandscapeFit(
        coef=coef,
        cov=cov,
        dof=dof,
        n=n,
        residual_sd=math.sqrt(s2),
        t_ref=t_ref,
        has_drift=has_drift,
        optimum=optimum,
        ci=(lo, hi),
        ci_full=full,
        peak_to_peak_pct=ptp,
        peak_to_peak_sd_pct=ptp_sd,
        p_value=p_value,
        significant=bool(p_value < alpha),
        alpha=alpha,
        curvature=curvature,
        f_stat=float(f_stat),
        _draws=draws,
    )


def _safe_cholesky(cov: np.ndarray) -> np.ndarray:
    sym = 0.5 * (cov + cov.T)
    try:
        return np.linalg.cholesky(sym)
    except np.linalg.LinAlgError:
        vals, vecs = np.linalg.eigh(sym)
        return vecs * np.sqrt(np.maximum(vals, 0.0))


@dataclass(frozen=True)
class Gain:
    """Fitted J gain of orientation ``to`` over ``frm``: percent of J(frm), with a 95 % interval."""

    gain_pct: float
    ci_pct: tuple[float, float]
    j_from: float
    j_to: float
    significant: bool  # the interval excludes 0

    def to_dict(self) -> dict[str, Any]:
        return {
            "gain_pct": self.gain_pct,
            "gain_ci_pct": list(self.ci_pct),
            "j_from": self.j_from,
            "j_to": self.j_to,
            "gain_significant": self.significant,
        }


def gain_between(
    fit: LandscapeFit, theta_from: float, theta_to: float, level: float = 0.95
) -> Gain:
    """Gain of the fitted curve from ``theta_from`` to ``theta_to`` (rad), % of J(theta_from).

    The interval is the bootstrap percentile interval of the ratio over the fit's coefficient
    draws (the drift cancels: both orientations are evaluated at ``t_ref``).
    """
    x = design_matrix(
        np.array([theta_from, theta_to]),
        np.full(2, fit.t_ref) if fit.has_drift else None,
        fit.t_ref,
    )
    j_from, j_to = (x @ fit.coef).tolist()
    denom = j_from if j_from != 0 else math.copysign(1e-300, 1.0)
    g = 100.0 * (j_to - j_from) / abs(denom)
    jb = fit._draws @ x.T  # (B, 2)
    gb = 100.0 * (jb[:, 1] - jb[:, 0]) / np.maximum(np.abs(jb[:, 0]), 1e-300)
    lo, hi = np.quantile(gb, [(1 - level) / 2, (1 + level) / 2])
    return Gain(g, (float(lo), float(hi)), j_from, j_to, bool(lo > 0 or hi < 0))


def probe_orientations(
    n: int, revolutions: int, *, offset_deg: float = 0.0, seed: int = 0
) -> np.ndarray:
    """The probe's ``n`` orientations (rad, spread over the half-turn) in their visiting order.

    The orientations are ``offset + (i + 1/2) * 180/n`` degrees, wrapped. Each is held for
    ``revolutions`` measured revolutions in one block, so a slow drift (fatigue, warm-up) is
    confounded with the orientation effect unless the order separates them: the order returned
    minimises the summed variance of the four orientation coefficients of the drift model
    (:func:`design_matrix` with time) over all permutations (n <= 7) or 5000 random ones (seeded).
    """
    if n < 5:
        raise LandscapeFitError(f"orientations={n}: need at least 5 for the 2θ/4θ model")
    if revolutions < 1:
        raise LandscapeFitError(f"revolutions={revolutions}: need at least 1")
    base = wrap_half_pi(np.radians(offset_deg + (np.arange(n) + 0.5) * 180.0 / n))
    rows = np.arange(n * revolutions)
    t = (rows // revolutions) * (revolutions + 1.0) + rows % revolutions  # one settle gap per block

    def cost(order: np.ndarray) -> float:
        th = np.repeat(base[order], revolutions)
        x = design_matrix(th, t, float(t.mean()))
        g = x.T @ x
        try:
            inv = np.linalg.inv(g)
        except np.linalg.LinAlgError:
            return math.inf
        return float(np.trace(inv[1:5, 1:5]))

    if n <= 7:
        from itertools import permutations

        candidates = (
            np.array((0, *p)) for p in permutations(range(1, n))
        )  # rotations are equivalent
    else:
        rng = np.random.default_rng(seed)
        candidates = (rng.permutation(n) for _ in range(5000))
    best, best_cost = np.arange(n), math.inf
    for order in candidates:
        c = cost(order)
        if c < best_cost - 1e-12:
            best, best_cost = order, c
    return base[best]
