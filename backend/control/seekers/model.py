"""Model-based seeker: forgetting least squares of the landscape, probing scaled to its uncertainty.

Method (the default for new trials; name ``model``)
--------------------------------------------------
The objective is modelled, per revolution ``i``, as

    J_i / s = beta . phi_i,   phi_i = [1, <cos 2θ>_i, <sin 2θ>_i, <cos 4θ>_i, <sin 4θ>_i, t_i]

where ``<.>_i`` is the mean over the *same* samples as the revolution mean ``J_i`` (the applied,
rate-limited orientation of every sample of that revolution), so the averaging that makes J
meaningful adds no lag to the model; ``t_i`` is the middle of the revolution (minutes), a drift
term (fatigue, warm-up); ``s`` is the first revolution's |J|, so every number below is
dimensionless and the θ trajectory does not depend on J's units (volts, %MVC, any gain).

``beta`` is estimated by least squares with exponential forgetting, in information form::

    A_i = λ A_{i-1} + (1 - λ) A_0 + phi_i phi_iᵀ,   b_i = λ b_{i-1} + (1 - λ) b_0 + phi_i y_i

(λ = 1 - 1/horizon_revs; ``A_0``, ``b_0`` a weak Gaussian prior that keeps the 6×6 system
regular and is what forgetting decays toward, so the covariance cannot wind up). The noise
variance σ² is the forgetting mean of the normalised innovations ``e²/(1 + phiᵀA⁻¹phi)``.

From the fit, once per revolution: the optimum θ* = argmax of the harmonic part (a 0.5° grid
refined by a parabola), its standard deviation by the delta method
(``sd² = σ² gᵀA⁻¹g``, ``g = -∂J'(θ*)/∂beta / J''(θ*)``), and the local slope at θ̂ with its SD.

Decision: θ̂ slews (≤ ``max_rate_deg_s``) toward θ* when sd(θ*) < ``move_sd_deg``; otherwise, when
the slope at θ̂ is significant (|J'| > 2 SD), one ``step_deg`` uphill; otherwise it holds. The
commanded orientation is θ̂ + A·sin(2π t / (probe_period_revs · t_rev)), a probing excursion whose
amplitude A follows ``clip(probe_gain · sd(θ*), probe_min_deg, probe_max_deg)`` at a bounded rate,
so the subject sees a wide probe while the optimum is unknown and a small one once it is found.

A landscape probe run before the trial, when given, seeds the prior: a 2θ harmonic with its
optimum at the probe's θ* and its curvature, and the first excursion amplitude from its interval.

Opening sweep: before the first decision the ellipse turns once through ``sweep_deg`` (the
half-turn) at ``sweep_rate_deg_s`` with θ̂ held, so the first fit sees every orientation (a probe
in motion: the block-averaged features make a moving revolution as good a measurement as a held
one, attenuating the 2θ terms by sinc(2·Δθ_rev/2) ≈ 0.95 at 40° per revolution). This is what
keeps the method off a local bump near θ0; a probe run before the trial replaces it.

Convergence time, by analysis (:func:`predicted_time_s`): one warm-up revolution, then the
decision at the end of the first revolution after the sweep (``ceil(sweep_s / t_rev)``
revolutions) or, on a noisy landscape, once sd(θ*) < move_sd: the phase of a 2θ harmonic of
amplitude R = D/2 from n revolution means has SD σ / (R √(n/2)) (in 2θ), so n ≈ 2 (σ / (2 R ·
move_sd))²; then θ̂ slews at ``max_rate_deg_s`` to the edge of the top-20 % set (|θ - θ*| ≤ 26.6°
for a pure 2θ landscape). E.g. D = 10 %, σ = 1 %, Δ = 60°: 2 + 10 + 2.2 = 14.2 s.

Cost per sample: two trigonometric calls for the features, one for the excursion, a handful of
float operations. Once per revolution: a 6×6 solve and a 360-point grid (tens of microseconds).
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from typing import Any, ClassVar

import numpy as np

from backend.control.seekers import (
    SeekerContext,
    SeekerParamError,
    SeekerSpec,
    check_known,
    number_in,
    register,
    step_loop,
)
from core import jit

__all__ = ["DEFAULTS", "ModelSeeker", "predicted_time_s", "validate"]

_PI = math.pi
_HALF_PI = 0.5 * math.pi
_DEG = math.pi / 180.0

#: Settings (degrees, revolutions, seconds) with their accepted ranges.
DEFAULTS: dict[str, float] = {
    "horizon_revs": 40.0,
    "probe_min_deg": 8.0,
    "probe_max_deg": 25.0,
    "probe_gain": 1.0,
    "probe_period_revs": 3.0,
    "max_rate_deg_s": 15.0,
    "move_sd_deg": 12.0,
    "trust_deg": 30.0,
    "sweep_deg": 180.0,
    "sweep_rate_deg_s": 20.0,
    "step_deg": 15.0,
    "gain_z": 2.0,
    "slope_z": 2.0,
}
RANGES: dict[str, tuple[float, float, str]] = {
    "horizon_revs": (3.0, 10000.0, "revolutions"),
    "probe_min_deg": (0.0, 45.0, "deg"),
    "probe_max_deg": (1.0, 45.0, "deg"),
    "probe_gain": (0.0, 10.0, ""),
    "probe_period_revs": (2.0, 20.0, "revolutions"),
    "max_rate_deg_s": (0.5, 30.0, "deg/s"),
    "move_sd_deg": (1.0, 45.0, "deg"),
    "trust_deg": (1.0, 90.0, "deg"),
    "sweep_deg": (0.0, 180.0, "deg"),
    "sweep_rate_deg_s": (1.0, 30.0, "deg/s"),
    "step_deg": (0.0, 45.0, "deg"),
    "gain_z": (0.0, 10.0, "standard deviations"),
    "slope_z": (0.0, 10.0, "standard deviations"),
}

#: What each setting does (served with its default and range by the settings schema).
DESCRIPTIONS: dict[str, str] = {
    "horizon_revs": "forgetting horizon of the landscape fit",
    "probe_min_deg": "smallest probing excursion",
    "probe_max_deg": "largest probing excursion",
    "probe_gain": "excursion amplitude per SD of the optimum",
    "probe_period_revs": "period of the probing excursion",
    "max_rate_deg_s": "largest slew rate of θ̂ toward the optimum",
    "move_sd_deg": "SD of the optimum below which θ̂ moves to it",
    "trust_deg": "half-width of the window around θ̂ searched for a local target, and of the band where the probe shrinks",
    "sweep_deg": "opening sweep (the half-turn: 180°)",
    "sweep_rate_deg_s": "rate of the opening sweep",
    "step_deg": "uphill step when only the slope is significant",
    "gain_z": "significance (SDs) of the predicted gain before moving to the local target",
    "slope_z": "significance (SDs) of the slope before stepping",
}


def _settings() -> tuple[Any, ...]:
    from backend.control.settings import Setting

    return tuple(Setting(k, d, RANGES[k][2], DESCRIPTIONS[k], lo=RANGES[k][0], hi=RANGES[k][1])
                 for k, d in DEFAULTS.items())


#: Prior (dimensionless, J / s): mean and SD of [1, c2, s2, c4, s4, drift per minute].
_PRIOR_MEAN = (1.0, 0.0, 0.0, 0.0, 0.0, 0.0)
_PRIOR_SD = (1.0, 0.3, 0.3, 0.01, 0.01, 0.1)
#: Prior noise level per revolution (relative) and its weight in revolutions.
_SIGMA0 = 0.01
_SIGMA0_WEIGHT = 2.0
_GRID_N = 360


def validate(params: Mapping[str, Any]) -> dict[str, Any]:
    """Settings with defaults filled in; :class:`SeekerParamError` names a bad field."""
    check_known(params, DEFAULTS)
    out = {k: number_in(params, k, d, *RANGES[k]) for k, d in DEFAULTS.items()}
    if out["probe_min_deg"] > out["probe_max_deg"]:
        from backend.control.seekers import SeekerParamError

        raise SeekerParamError("seeker_params.probe_min_deg",
                               f"{out['probe_min_deg']!r} is above probe_max_deg = {out['probe_max_deg']!r}; "
                               "accepted: probe_min_deg <= probe_max_deg")
    return out


def _wrap(x: float) -> float:
    if -_HALF_PI < x <= _HALF_PI:
        return x
    y = _HALF_PI - (_HALF_PI - x) % _PI
    return _HALF_PI if y <= -_HALF_PI else y


def predicted_time_s(delta_deg: float, depth: float, noise: float, t_rev_s: float = 2.0,
                     params: Mapping[str, Any] | None = None, success_frac: float = 0.8) -> float:
    """Predicted time (s, from the trial start, the warm-up revolution included) until θ̂ enters
    the top-20 % set of a pure 2θ landscape ``1 + (depth/2) cos 2(θ - θ*)`` with relative
    revolution noise ``noise``, starting ``delta_deg`` from θ* (see the module doc)."""
    p = validate(params or {})
    edge = 0.5 * math.acos(2.0 * success_frac - 1.0)  # the set is |θ - θ*| <= edge
    delta = abs(delta_deg) * _DEG
    if delta <= edge:
        return 0.0
    sweep_s = p["sweep_deg"] / p["sweep_rate_deg_s"]
    # revolutions for sd(θ*) < move_sd: the phase of a harmonic of amplitude R = D/2 fitted to n
    # revolution means spread over the half-turn has SD σ / (R √(n/2)) in 2θ, half of it in θ
    n_need = 2.0 * (noise / (0.5 * depth) / (2.0 * p["move_sd_deg"] * _DEG)) ** 2
    revs = max(math.ceil(sweep_s / t_rev_s), math.ceil(n_need))
    decide_s = t_rev_s + revs * t_rev_s  # the end of the revolution that decides
    return decide_s + (delta - edge) / (p["max_rate_deg_s"] * _DEG)


class ModelSeeker:
    """See the module docstring. Angles in rad, times in s."""

    uses_filtered_j: ClassVar[bool] = False

    def __init__(self, ctx: SeekerContext, params: Mapping[str, Any]) -> None:
        p = validate(params)
        self.params = p
        self._dt = ctx.dt_s
        self._n_rev = max(1, int(round(ctx.t_rev_s / ctx.dt_s)))
        self._t_rev = self._n_rev * self._dt
        self._lam = 1.0 - 1.0 / p["horizon_revs"]
        self._a_min = p["probe_min_deg"] * _DEG
        self._a_max = p["probe_max_deg"] * _DEG
        self._gain = p["probe_gain"]
        self._max_step = p["max_rate_deg_s"] * _DEG * self._dt
        self._move_sd = p["move_sd_deg"] * _DEG
        self._trust = p["trust_deg"] * _DEG
        self._grad_step = p["step_deg"] * _DEG
        self._z = p["gain_z"]
        self._z_slope = p["slope_z"]
        self._dphase = 2.0 * _PI * self._dt / (p["probe_period_revs"] * self._t_rev)
        # the excursion amplitude changes by at most its full range over one probe period
        self._a_step = max(self._a_max - self._a_min, 1e-3) * self._dphase / (2.0 * _PI)

        sd = np.asarray(_PRIOR_SD)
        self._a0 = np.diag((_SIGMA0 / sd) ** 2)
        self._b0 = self._a0 @ np.asarray(_PRIOR_MEAN)
        self._a_info = self._a0.copy()
        self._b_info = self._b0.copy()
        self._beta = np.asarray(_PRIOR_MEAN, dtype=float)
        self._cov = np.linalg.inv(self._a_info)  # A^-1 (covariance / σ²)
        self._beta_l: list[float] = self._beta.tolist()
        self._cov_l: list[list[float]] = self._cov.tolist()
        self._s2_sum = _SIGMA0_WEIGHT * _SIGMA0**2
        self._s2_w = _SIGMA0_WEIGHT
        g = np.linspace(-_HALF_PI, _HALF_PI, _GRID_N, endpoint=False) + _PI / _GRID_N
        self._grid = g
        self._grid_f = np.stack([np.cos(2 * g), np.sin(2 * g), np.cos(4 * g), np.sin(4 * g)])
        self._grid_f_l: list[list[float]] = self._grid_f.T.tolist()
        w = int(p["trust_deg"] * _DEG / (_PI / _GRID_N))
        self._win = np.arange(-w, w + 1)

        self._sweep_total = p["sweep_deg"] * _DEG if not ctx.probe else 0.0
        self._sweep_step = p["sweep_rate_deg_s"] * _DEG * self._dt
        self._sweep = 0.0
        self._theta_hat = _wrap(float(ctx.theta0_rad))
        self._target = self._theta_hat
        self._amp = 0.0 if self._sweep_total > 0.0 else self._a_max
        self._amp_target = self._a_max
        self._phase = 0.0
        self._t = 0.0
        self._scale = 0.0
        self._holding = False
        self._revs = 0
        self._opt = math.nan
        self._opt_sd = math.inf
        self._slope = 0.0
        self._slope_sd = math.inf
        self._reset_block()
        if ctx.probe:
            self._seed(ctx.probe)

    # ------------------------------------------------------------------ per sample
    def _reset_block(self) -> None:
        self._bn = 0
        self._bc2 = self._bs2 = self._bc4 = self._bs4 = 0.0

    def step(self, j: float, theta_applied_rad: float) -> float:
        self._t += self._dt
        if j == j and j - j == 0.0:  # finite (NaN and ±inf fail)
            self._holding = False
            c = math.cos(2.0 * theta_applied_rad)
            s = math.sin(2.0 * theta_applied_rad)
            self._bc2 += c
            self._bs2 += s
            self._bc4 += 2.0 * c * c - 1.0
            self._bs4 += 2.0 * s * c
            self._bn += 1
            if self._bn >= self._n_rev:
                self._update(j)
            d = self._target - self._theta_hat
            if d > _HALF_PI or d <= -_HALF_PI:
                d = _wrap(d)
            m = self._max_step
            if d > m:
                d = m
            elif d < -m:
                d = -m
            th = self._theta_hat + d
            if th > _HALF_PI or th <= -_HALF_PI:
                th = _wrap(th)
            self._theta_hat = th
        else:
            # the revolution in progress is incomplete: drop it; no adaptation until J is back
            self._holding = True
            self._reset_block()
        if self._sweep < self._sweep_total:
            # the opening sweep: one slow turn through the half-turn (θ̂ held), so the first fit
            # sees every orientation once; then the model decides from global data
            if not self._holding:
                self._sweep += self._sweep_step
                if self._sweep >= self._sweep_total:
                    self._sweep = self._sweep_total
                    if self._revs:
                        self._decide()
            out = self._theta_hat + self._sweep
            if out > _HALF_PI or out <= -_HALF_PI:
                out = _wrap(out)
            return out
        da = self._amp_target - self._amp
        if da > self._a_step:
            da = self._a_step
        elif da < -self._a_step:
            da = -self._a_step
        self._amp += da
        self._phase += self._dphase
        if self._phase > 2.0 * _PI:
            self._phase -= 2.0 * _PI
        out = self._theta_hat + self._amp * math.sin(self._phase)
        if out > _HALF_PI or out <= -_HALF_PI:
            out = _wrap(out)
        return out

    def step_block(self, j: Any, theta_applied_rad: Any) -> np.ndarray:
        """:func:`backend.control.seekers.step_block`: :meth:`step` per value of ``j``. With the
        compiled kernels the per-sample part runs in ``backend.control._block_kernels.model_block``
        (the same operations: bit-identical to the loop), and the samples that end a revolution
        (the least-squares update) or the opening sweep (the first decision) through :meth:`step`."""
        if not jit.ENABLED:
            return step_loop(self, j, theta_applied_rad)
        jv = np.asarray(j, dtype=np.float64)
        if jv.ndim != 1:
            raise SeekerParamError("j", f"must be a 1-D block of samples, got shape {jv.shape}")
        n = jv.shape[0]
        closed = np.ndim(theta_applied_rad) == 0
        if closed:
            last = float(theta_applied_rad)
            applied = np.zeros(1)
        else:
            applied = np.asarray(theta_applied_rad, dtype=np.float64)
            if applied.shape != (n,):
                raise SeekerParamError("theta_applied_rad", f"needs one value per sample ({n}), got shape {applied.shape}")
            last = 0.0
        out = np.empty(n)
        from backend.control import _block_kernels as kn

        kp = self.__dict__.get("_kp")
        if kp is None:
            kp = self._kp = (self._sweep_total, self._sweep_step, self._a_step, self._dphase,
                             self._max_step, self._n_rev, self._dt)
        jv = jit.kernel_array(jv)
        applied = jit.kernel_array(applied)
        s = np.empty(kn.M_SIZE)
        i = 0
        while i < n:
            s[:] = (self._t, 1.0 if self._holding else 0.0, self._bn, self._bc2, self._bs2, self._bc4,
                    self._bs4, self._theta_hat, self._sweep, self._amp, self._phase, self._target,
                    self._amp_target, self._revs, *kp, last)
            i = kn.model_block(s, jv, applied, closed, out, i)
            (self._t, holding, bn, self._bc2, self._bs2, self._bc4, self._bs4, self._theta_hat,
             self._sweep, self._amp, self._phase) = s[:11].tolist()
            last = float(s[kn.M_LAST])
            self._holding = holding != 0.0
            self._bn = int(bn)
            if i < n:
                # a revolution's last sample, or the sweep's: the fit and the decision in Python
                last = out[i] = self.step(float(jv[i]), last if closed else float(applied[i]))
                i += 1
        return out

    # ------------------------------------------------------------------ per revolution
    def _update(self, j: float) -> None:
        n = self._bn
        if self._scale == 0.0:
            self._scale = abs(j) if j != 0.0 else 1.0
        y = j / self._scale
        t_mid = (self._t - 0.5 * n * self._dt) / 60.0
        phi = np.array([1.0, self._bc2 / n, self._bs2 / n, self._bc4 / n, self._bs4 / n, t_mid])
        self._reset_block()
        phi_l = phi.tolist()
        h = self._quad(phi_l)
        e = y - sum(a * b for a, b in zip(phi_l, self._beta_l, strict=True))
        lam = self._lam
        if self._revs > 0:  # the first innovation mostly measures the prior's guess of the level
            self._s2_sum = lam * self._s2_sum + e * e / (1.0 + h)
            self._s2_w = lam * self._s2_w + 1.0
        self._revs += 1
        self._a_info = lam * self._a_info + (1.0 - lam) * self._a0 + np.outer(phi, phi)
        self._b_info = lam * self._b_info + (1.0 - lam) * self._b0 + phi * y
        self._cov = np.linalg.inv(self._a_info)
        self._cov_l = cov_l = self._cov.tolist()
        b_l = self._b_info.tolist()
        self._beta_l = [sum(cij * bj for cij, bj in zip(row, b_l, strict=True)) for row in cov_l]
        self._beta = np.asarray(self._beta_l)
        if self._sweep >= self._sweep_total:
            self._decide()

    @property
    def sigma2(self) -> float:
        """Noise variance per revolution (relative to the first revolution's J, squared)."""
        return self._s2_sum / self._s2_w

    def _quad(self, g: list[float]) -> float:
        """gᵀ A⁻¹ g in plain floats (a BLAS call on a 6×6 costs more than it computes)."""
        cov = self._cov_l
        return sum(gi * sum(cij * gj for cij, gj in zip(row, g, strict=True))
                   for gi, row in zip(g, cov, strict=True) if gi != 0.0)

    def _optimum(self, f: np.ndarray) -> tuple[float, float]:
        """θ* of the fitted harmonics (``f``: their values on the grid) and its SD (rad; SD inf
        when the fit has no maximum)."""
        c = self._beta[1:5]
        n = _GRID_N
        k = int(np.argmax(f))
        fm, f0, fp = float(f[(k - 1) % n]), float(f[k]), float(f[(k + 1) % n])
        den = fm - 2.0 * f0 + fp
        off = 0.5 * (fm - fp) / den if den < 0.0 else 0.0
        th = _wrap(float(self._grid[k]) + off * (_PI / n))
        a1, b1, a2, b2 = (float(x) for x in c)
        c2, s2, c4, s4 = math.cos(2 * th), math.sin(2 * th), math.cos(4 * th), math.sin(4 * th)
        f2 = -4.0 * (a1 * c2 + b1 * s2) - 16.0 * (a2 * c4 + b2 * s4)
        if not f2 < 0.0:
            return th, math.inf
        inv = -1.0 / f2
        g = [0.0, -2.0 * s2 * inv, 2.0 * c2 * inv, -4.0 * s4 * inv, 4.0 * c4 * inv, 0.0]
        var = self.sigma2 * self._quad(g)
        return th, math.sqrt(max(var, 0.0))

    def _slope_at(self, th: float) -> tuple[float, float]:
        g = [0.0, -2.0 * math.sin(2 * th), 2.0 * math.cos(2 * th),
             -4.0 * math.sin(4 * th), 4.0 * math.cos(4 * th), 0.0]
        slope = sum(gi * bi for gi, bi in zip(g, self._beta_l, strict=True))
        return slope, math.sqrt(max(self.sigma2 * self._quad(g), 0.0))

    def _decide(self) -> None:
        c = self._beta_l
        gf = self._grid_f
        f = c[1] * gf[0] + c[2] * gf[1] + c[3] * gf[2] + c[4] * gf[3]  # no BLAS call
        opt, sd = self._optimum(f)
        self._opt, self._opt_sd = opt, sd
        th = self._theta_hat
        self._slope, self._slope_sd = self._slope_at(th)
        # Trust region: the best orientation of the model within trust_deg of θ̂, taken when
        # its predicted gain over θ̂ is significant (the data cover this neighbourhood).
        n = _GRID_N
        step = _PI / n
        k0 = int((th + _HALF_PI) / step)
        idx = (self._win + k0) % n
        k = int(idx[int(np.argmax(f[idx]))])
        tgt = float(self._grid[k])
        gk = self._grid_f_l[k]
        d = [0.0, gk[0] - math.cos(2 * th), gk[1] - math.sin(2 * th), gk[2] - math.cos(4 * th),
             gk[3] - math.sin(4 * th), 0.0]
        gain = sum(di * ci for di, ci in zip(d, c, strict=True))
        gain_sd = math.sqrt(max(self.sigma2 * self._quad(d), 0.0))
        to_opt = _wrap(opt - th)
        near = abs(to_opt) <= self._trust
        precise = sd < self._move_sd
        if precise:  # the fit places θ* well: go there (the sweep made the fit global)
            self._target = opt
        elif gain > self._z * gain_sd:
            self._target = tgt
        elif abs(self._slope) > self._z_slope * self._slope_sd:
            self._target = _wrap(th + math.copysign(self._grad_step, self._slope))
        else:
            self._target = th
        a = self._gain * sd if math.isfinite(sd) and near else self._a_max
        self._amp_target = min(self._a_max, max(self._a_min, a))

    def _seed(self, probe: Mapping[str, Any]) -> None:
        """Prior from a landscape probe: a 2θ harmonic peaking at its θ* with its curvature."""
        try:
            opt = math.radians(float(probe["optimum_deg"]))
            curv = abs(float(probe.get("curvature_per_rad2") or 0.0))
            j = probe.get("J")
            level = float(np.mean(np.asarray(j, dtype=float))) if j is not None else 0.0
            ci = probe.get("ci_deg")
        except (KeyError, TypeError, ValueError):
            return
        if not (math.isfinite(opt) and math.isfinite(curv) and level > 0.0):
            return
        r = min(0.3, curv / 4.0 / level)  # J = c0 + R cos 2(θ-θ*): |J''| = 4R
        mean = np.array([1.0, r * math.cos(2 * opt), r * math.sin(2 * opt), 0.0, 0.0, 0.0])
        self._b0 = self._a0 @ mean
        self._b_info = self._b0.copy()
        self._beta = mean
        self._beta_l = mean.tolist()
        if isinstance(ci, list | tuple) and len(ci) == 2:
            half = 0.5 * abs(_wrap(math.radians(float(ci[1]) - float(ci[0]))))
            self._amp = self._amp_target = min(self._a_max, max(self._a_min, self._gain * half / 1.96))

    # ------------------------------------------------------------------ diagnostics
    @property
    def theta_hat(self) -> float:
        return self._theta_hat

    @property
    def holding(self) -> bool:
        return self._holding

    @property
    def revolutions(self) -> int:
        """Revolutions fitted so far."""
        return self._revs

    @property
    def amplitude_rad(self) -> float:
        """Current probing excursion (rad)."""
        return self._amp

    def estimate(self) -> dict[str, Any] | None:
        if self._revs == 0:
            return None
        sd = self._opt_sd
        half = 1.96 * sd if math.isfinite(sd) else None
        opt_deg = math.degrees(self._opt)
        return {
            "optimum_deg": opt_deg,
            "sd_deg": math.degrees(sd) if math.isfinite(sd) else None,
            "ci_deg": None if half is None else [opt_deg - math.degrees(half), opt_deg + math.degrees(half)],
            "amplitude_deg": math.degrees(self._amp),
            "revolutions": self._revs,
            # J(θ) ≈ scale · (c0 + c2 cos2θ + s2 sin2θ + c4 cos4θ + s4 sin4θ) at the current time
            "scale": self._scale,
            "coef": [float(x) for x in self._beta[:5]],
            "drift_per_min": float(self._beta[5]),
        }


def _arm_delay_s(esc: Mapping[str, float], params: Mapping[str, Any]) -> float:
    """The criterion waits for the opening sweep: θ̂ is held while the ellipse turns."""
    p = validate(params)
    return p["sweep_deg"] / p["sweep_rate_deg_s"]


register(SeekerSpec("model", lambda ctx, p: ModelSeeker(ctx, p), validate, arm_delay_s=_arm_delay_s,
                    settings=_settings(), description=
                    "forgetting least squares of J's 2θ/4θ harmonics with drift; an opening "
                    "sweep, then probing scaled to the uncertainty of θ* (default)"))
