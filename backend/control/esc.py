"""Extremum seeking controller: the classic sinusoidal-perturbation scheme, maximising.

Continuous-time scheme, per parameter ``i`` (all angles in rad, frequencies in rad/s)::

    theta_i(t) = theta_hat_i(t) + a_i * sin(omega_i * t)        # the orientation applied
    hp(t)      = [s / (s + omega_h)] J(t)                        # removes the DC level of J
    d_i(t)     = hp(t) * sin(omega_i * t - phase_i)              # demodulation
    xi_i(t)    = [omega_l / (s + omega_l)] d_i(t)                # gradient estimate
    d theta_hat_i / dt = +k_i * xi_i(t)                          # + : climbs J

Both filters are discretised with Tustin at the sample time ``dt``; the integrator is
forward Euler. Averaged, ``d theta_hat/dt ~ (k a / 2) |G_hp(j omega)| cos(...) J'(theta_hat)``,
so the local time constant is about ``2 / (k a |J''|)``: with the paper's k = 1000 and
a = 0.1 rad, ``J`` must be in volts (``|J''|`` ~ 1e-3 per rad^2), not in fractions of MVC.

Sample timing: ``step(J)`` takes the objective measured while the orientation returned by
the previous call was applied (the first call: ``theta0``), and returns the orientation to
apply until the next call. The dither in the returned value is the one at ``t_s`` (the time
after the call); the demodulation of that sample's ``J`` uses the same instant, so a static
map is demodulated without phase error.

Guards (the pitfalls of a discretised perturbation ESC): no start-up kick (the high-pass starts at the steady state of the
first ``J``, output 0; the low-pass at 0), an optional warm-up that dithers without adapting,
a hold on non-finite ``J`` that resumes without a kick, wrap-around of the orientation on
(-pi/2, pi/2] (an ellipse at theta and theta + pi is the same curve) or bounds with
anti-windup, and an optional rate limit on ``theta_hat``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from itertools import combinations, permutations
from typing import Any, TypeAlias

import numpy as np
import numpy.typing as npt

from core import jit
from core.errors import InputError

__all__ = ["EscParamError", "EscParams", "ExtremumSeeker", "ThetaOut", "wrap_half_pi"]

_PI = math.pi
_HALF_PI = 0.5 * math.pi

#: Largest accepted ``omega * dt`` (and ``omega_h * dt``): at least ~63 samples per dither period.
MAX_OMEGA_DT: float = 0.1
#: Relative tolerance when checking that dither frequencies avoid each other's harmonics.
FREQ_REL_TOL: float = 0.05


#: What ``step`` and the per-parameter properties return: a Python float for a 1-D seeker, an
#: ndarray (N,) otherwise. Typed ``Any`` because N is only known at run time; 1-D callers can
#: use the value as a float without casts.
ThetaOut: TypeAlias = Any


class EscParamError(InputError, ValueError):
    """Invalid extremum-seeking parameter; the message names the field, its value and what is accepted."""


def wrap_half_pi(theta_rad: float) -> float:
    """Wrap an angle (rad) onto (-pi/2, pi/2], the period-pi range of an ellipse orientation."""
    if -_HALF_PI < theta_rad <= _HALF_PI:
        return theta_rad  # unchanged to the last bit
    wrapped = _HALF_PI - (_HALF_PI - theta_rad) % _PI
    # (-tiny) % pi rounds to pi, which would give the excluded end -pi/2.
    return _HALF_PI if wrapped <= -_HALF_PI else wrapped


def _wrap_half_pi_array(theta_rad: np.ndarray) -> np.ndarray:
    wrapped = _HALF_PI - np.mod(_HALF_PI - theta_rad, _PI)
    wrapped = np.where(wrapped <= -_HALF_PI, _HALF_PI, wrapped)
    inside = (theta_rad > -_HALF_PI) & (theta_rad <= _HALF_PI)
    return np.where(inside, theta_rad, wrapped)


@dataclass
class EscParams:
    """Parameters of :class:`ExtremumSeeker` (radians, rad/s, seconds).

    ``a``, ``omega``, ``k``, ``theta0``, ``phase``, ``max_rate`` and each side of ``bounds`` may
    be vectors of length N (N parameters, one dither frequency each); a scalar is shared by all.
    ``omega`` decides N.

    - ``a``: dither amplitude (rad), > 0.
    - ``omega``: dither frequency (rad/s), > ``omega_l``, ``omega * dt <= 0.1``; for N > 1 the
      frequencies must avoid each other, their doubles and pairwise sums by 5 %.
    - ``omega_l``: corner of the low-pass ``omega_l / (s + omega_l)`` after demodulation (rad/s).
    - ``omega_h``: corner of the high-pass ``s / (s + omega_h)`` on J (rad/s).
    - ``k``: integrator gain (rad/s per unit of xi, i.e. per unit of J), > 0.
    - ``dt``: sample time (s), > 0.
    - ``theta0``: initial estimate (rad); wrapped onto (-pi/2, pi/2] without bounds, must lie
      inside them with bounds.
    - ``phase``: demodulation phase (rad): set it to the lag of the plant (objective pipeline)
      at ``omega``; the signal is demodulated by ``sin(omega t - phase)``.
    - ``warmup_s``: time (s) during which the seeker dithers and runs its filters but does not
      move ``theta_hat``.
    - ``bounds``: None -> wrap-around on (-pi/2, pi/2]; ``(lo, hi)`` (rad, lo < hi, +-inf allowed)
      -> ``theta_hat`` is clamped (the applied orientation adds the dither, up to ``a`` beyond).
    - ``max_rate``: None, or the largest ``|d theta_hat / dt|`` (rad/s), > 0.
    """

    a: npt.ArrayLike
    omega: npt.ArrayLike
    omega_l: float
    omega_h: float
    k: npt.ArrayLike
    dt: float
    theta0: npt.ArrayLike = 0.0
    phase: npt.ArrayLike = 0.0
    warmup_s: float = 0.0
    bounds: tuple[npt.ArrayLike, npt.ArrayLike] | None = None
    max_rate: npt.ArrayLike | None = None

    def __post_init__(self) -> None:
        _Resolved(self)


def _fail(field: str, value: object, problem: str) -> EscParamError:
    return EscParamError(f"EscParams.{field} = {value!r}: {problem}")


def _scalar(field: str, value: object, unit: str, *, positive: bool = True) -> float:
    """A finite real number (> 0 when ``positive``, otherwise >= 0)."""
    accepted = f"accepted: a finite number {'> 0' if positive else '>= 0'} ({unit})"
    if isinstance(value, bool):
        raise _fail(field, value, f"not a number; {accepted}")
    try:
        x = float(value)  # type: ignore[arg-type]
    except (TypeError, ValueError):
        raise _fail(field, value, f"not a number; {accepted}") from None
    if not math.isfinite(x) or (x <= 0.0 if positive else x < 0.0):
        raise _fail(field, value, accepted)
    return x


def _vector(field: str, value: object, n: int, unit: str) -> np.ndarray:
    """A scalar (broadcast to ``n``) or a 1-D sequence of length ``n`` of real numbers."""
    shape_msg = f"accepted: a number or a sequence of {n} numbers ({unit})"
    if np.asarray(value).dtype == np.bool_:
        raise _fail(field, value, f"a boolean, not a number; {shape_msg}")
    try:
        arr = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError):
        raise _fail(field, value, f"not numeric; {shape_msg}") from None
    if arr.ndim == 0:
        return np.full(n, float(arr))
    if arr.ndim != 1 or arr.shape[0] != n:
        raise _fail(field, value, f"wrong shape {arr.shape}; {shape_msg}")
    return arr.copy()


def _check_elements(
    field: str, arr: np.ndarray, unit: str, *, positive: bool, allow_inf: bool = False
) -> None:
    for i, x in enumerate(arr):
        name = field if arr.shape[0] == 1 else f"{field}[{i}]"
        if math.isnan(x) or (not allow_inf and math.isinf(x)):
            raise _fail(name, float(x), f"not finite; accepted: a finite number ({unit})")
        if positive and x <= 0.0:
            raise _fail(name, float(x), f"accepted: a finite number > 0 ({unit})")


class _Resolved:
    """Validated parameters as float64 arrays of length N (scalars broadcast)."""

    def __init__(self, p: EscParams) -> None:
        self.dt = _scalar("dt", p.dt, "s")
        self.omega_l = _scalar("omega_l", p.omega_l, "rad/s")
        self.omega_h = _scalar("omega_h", p.omega_h, "rad/s")
        self.warmup_s = _scalar("warmup_s", p.warmup_s, "s", positive=False)

        omega_arr = np.asarray(p.omega, dtype=object)
        if omega_arr.ndim > 1 or (omega_arr.ndim == 1 and omega_arr.shape[0] == 0):
            raise _fail(
                "omega",
                p.omega,
                "accepted: a dither frequency (rad/s) or a 1-D sequence of N >= 1 of them",
            )
        n = 1 if omega_arr.ndim == 0 else int(omega_arr.shape[0])
        self.n = n
        self.omega = _vector("omega", p.omega, n, "rad/s")
        _check_elements("omega", self.omega, "rad/s", positive=True)
        a_arr = np.asarray(p.a, dtype=object)
        if a_arr.ndim == 1 and a_arr.shape[0] > 1 and n == 1:
            raise _fail(
                "omega",
                p.omega,
                f"a scalar dither frequency with {a_arr.shape[0]} amplitudes; accepted: one "
                f"distinct frequency per parameter (a sequence of {a_arr.shape[0]} values)",
            )
        self.a = _vector("a", p.a, n, "rad")
        _check_elements("a", self.a, "rad", positive=True)
        self.k = _vector("k", p.k, n, "rad/s per unit of J")
        _check_elements("k", self.k, "rad/s per unit of J", positive=True)
        self.phase = _vector("phase", p.phase, n, "rad")
        _check_elements("phase", self.phase, "rad", positive=False)
        self.theta0 = _vector("theta0", p.theta0, n, "rad")
        _check_elements("theta0", self.theta0, "rad", positive=False)

        for i, w in enumerate(self.omega):
            name = "omega" if n == 1 else f"omega[{i}]"
            if w <= self.omega_l:
                raise _fail(
                    name,
                    float(w),
                    f"the dither frequency must be above the low-pass corner "
                    f"omega_l = {self.omega_l!r} rad/s; accepted: omega > omega_l",
                )
            if w * self.dt > MAX_OMEGA_DT:
                raise _fail(
                    "dt",
                    self.dt,
                    f"too coarse for the dither {name} = {float(w)!r} rad/s: omega*dt = "
                    f"{float(w) * self.dt:.4g}; accepted: omega*dt <= {MAX_OMEGA_DT} "
                    f"(dt <= {MAX_OMEGA_DT / float(w):.4g} s)",
                )
        if self.omega_h * self.dt > MAX_OMEGA_DT:
            raise _fail(
                "dt",
                self.dt,
                f"too coarse for the high-pass corner omega_h = {self.omega_h!r} rad/s: "
                f"omega_h*dt = {self.omega_h * self.dt:.4g}; accepted: omega_h*dt <= {MAX_OMEGA_DT}",
            )
        if n > 1:
            self._check_frequency_set()

        self.bounds: tuple[np.ndarray, np.ndarray] | None = None
        if p.bounds is not None:
            bounds_obj: object = p.bounds
            if not isinstance(bounds_obj, tuple | list) or len(bounds_obj) != 2:
                raise _fail(
                    "bounds",
                    p.bounds,
                    "accepted: None (wrap on (-pi/2, pi/2]) or a pair (lo, hi) in rad, lo < hi",
                )
            lo = _vector("bounds[0]", bounds_obj[0], n, "rad")
            hi = _vector("bounds[1]", bounds_obj[1], n, "rad")
            _check_elements("bounds[0]", lo, "rad", positive=False, allow_inf=True)
            _check_elements("bounds[1]", hi, "rad", positive=False, allow_inf=True)
            if np.any(lo >= hi):
                raise _fail("bounds", p.bounds, "accepted: lo < hi for every parameter")
            self.bounds = (lo, hi)
        self.theta0 = self.place_theta0(self.theta0, "theta0")

        self.max_rate: np.ndarray | None = None
        if p.max_rate is not None:
            self.max_rate = _vector("max_rate", p.max_rate, n, "rad/s")
            _check_elements("max_rate", self.max_rate, "rad/s", positive=True)

    def place_theta0(self, theta0: np.ndarray, field: str) -> np.ndarray:
        """Wrap ``theta0`` (no bounds) or check that it lies inside the bounds."""
        if self.bounds is None:
            return _wrap_half_pi_array(theta0)
        lo, hi = self.bounds
        for i in range(self.n):
            if not lo[i] <= theta0[i] <= hi[i]:
                name = field if self.n == 1 else f"{field}[{i}]"
                raise _fail(
                    name,
                    float(theta0[i]),
                    f"outside the bounds; accepted: {float(lo[i])!r} <= {field} <= {float(hi[i])!r} rad",
                )
        return theta0

    def _check_frequency_set(self) -> None:
        """Dithers must not alias onto each other through the quadratic part of J."""
        w = self.omega
        tol = FREQ_REL_TOL

        def close(x: float, y: float) -> bool:
            return abs(x - y) <= tol * max(abs(x), abs(y))

        for i, j in combinations(range(self.n), 2):
            if close(w[i], w[j]):
                raise _fail(
                    f"omega[{i}], omega[{j}]",
                    (float(w[i]), float(w[j])),
                    f"dither frequencies within {tol:.0%} of each other; accepted: distinct "
                    f"frequencies (omega_i != omega_j, 2*omega_i != omega_j, "
                    f"omega_i + omega_j != omega_k, each by more than {tol:.0%})",
                )
        for i, j in permutations(range(self.n), 2):
            if close(2.0 * w[i], w[j]):
                raise _fail(
                    f"omega[{i}], omega[{j}]",
                    (float(w[i]), float(w[j])),
                    f"2*omega[{i}] = {2.0 * float(w[i])!r} is within {tol:.0%} of omega[{j}]; "
                    f"accepted: 2*omega_i != omega_j by more than {tol:.0%}",
                )
        for i, j in combinations(range(self.n), 2):
            for m in range(self.n):
                if m in (i, j):
                    continue
                if close(w[i] + w[j], w[m]):
                    raise _fail(
                        f"omega[{i}], omega[{j}]",
                        (float(w[i]), float(w[j])),
                        f"omega[{i}] + omega[{j}] = {float(w[i] + w[j])!r} is within {tol:.0%} "
                        f"of omega[{m}] = {float(w[m])!r}; accepted: omega_i + omega_j != "
                        f"omega_k by more than {tol:.0%}",
                    )


class ExtremumSeeker:
    """Perturbation-based extremum seeker that maximises J over N parameters (see module doc).

    ``step(J)`` is the per-sample call (2 kHz in MyoSeek): a 1-D seeker works on Python floats
    and returns a float; an N-D one returns a new ndarray of shape (N,).
    """

    __slots__ = (
        "_params",
        "_r",
        "_vec",
        "_n_par",
        "_dt",
        "_hp_c",
        "_hp_g",
        "_lp_c",
        "_lp_g",
        "_n_warm",
        "_wrap",
        "_a",
        "_w",
        "_phi",
        "_kdt",
        "_max_step",
        "_lo",
        "_hi",
        "_av",
        "_wv",
        "_phiv",
        "_kdtv",
        "_max_stepv",
        "_lov",
        "_hiv",
        "_n",
        "_fresh",
        "_holding",
        "_hp",
        "_y_prev",
        "_th",
        "_xi",
        "_d_prev",
        "_theta",
        "_thv",
        "_xiv",
        "_d_prevv",
        "_thetav",
        "_kp",
    )

    def __init__(self, params: EscParams) -> None:
        r = _Resolved(params)
        self._params = params
        self._r = r
        self._n_par = r.n
        self._vec = r.n > 1
        dt = r.dt
        self._dt = dt
        # Tustin: hp[n] = c*hp[n-1] + g*(y[n] - y[n-1]); xi[n] = c*xi[n-1] + g*(d[n] + d[n-1]).
        self._hp_c = (2.0 - r.omega_h * dt) / (2.0 + r.omega_h * dt)
        self._hp_g = 2.0 / (2.0 + r.omega_h * dt)
        self._lp_c = (2.0 - r.omega_l * dt) / (2.0 + r.omega_l * dt)
        self._lp_g = r.omega_l * dt / (2.0 + r.omega_l * dt)
        # The small epsilon keeps warmup_s = m*dt from spilling one sample over by rounding.
        self._n_warm = math.ceil(r.warmup_s / dt - 1e-9) if r.warmup_s > 0.0 else 0
        self._wrap = r.bounds is None
        max_step = r.max_rate * dt if r.max_rate is not None else np.full(r.n, math.inf)
        lo, hi = (
            r.bounds if r.bounds is not None else (np.full(r.n, -math.inf), np.full(r.n, math.inf))
        )
        # Scalar copies for the 1-D fast path, arrays for the N-D path.
        self._a = float(r.a[0])
        self._w = float(r.omega[0])
        self._phi = float(r.phase[0])
        self._kdt = float(r.k[0]) * dt
        self._max_step = float(max_step[0])
        self._lo = float(lo[0])
        self._hi = float(hi[0])
        self._av = r.a.copy()
        self._wv = r.omega.copy()
        self._phiv = r.phase.copy()
        self._kdtv = r.k * dt
        self._max_stepv = np.asarray(max_step, dtype=np.float64).copy()
        self._lov = lo.copy()
        self._hiv = hi.copy()
        self.reset()

    # ------------------------------------------------------------------ state
    def reset(self, theta0: npt.ArrayLike | None = None) -> None:
        """Back to the initial state: time 0, filters uninitialised (next J sets them).

        ``theta0`` (rad; scalar or (N,)) replaces the initial estimate if given; it is wrapped
        onto (-pi/2, pi/2] without bounds and must lie inside them with bounds.
        """
        r = self._r
        if theta0 is None:
            th0 = r.theta0.copy()
        else:
            th0 = _vector("theta0", theta0, r.n, "rad")
            _check_elements("theta0", th0, "rad", positive=False)
            th0 = r.place_theta0(th0, "theta0")
        self._n = 0
        self._fresh = True
        self._holding = False
        self._hp = 0.0
        self._y_prev = 0.0
        self._th = float(th0[0])
        self._xi = 0.0
        self._d_prev = 0.0
        self._theta = self._th
        self._thv = th0
        self._xiv = np.zeros(r.n)
        self._d_prevv = np.zeros(r.n)
        self._thetav = th0.copy()

    # --------------------------------------------------------------- per sample
    def step(self, J: float) -> ThetaOut:  # noqa: N803 - J is the paper's symbol
        """Take one sample of the objective J and return the orientation(s) to apply (rad).

        J is the objective measured under the previously returned orientation (any unit;
        the gain ``k`` is per unit of J). A non-finite J holds: no adaptation, filters
        frozen, the dither goes on. Returns ``theta_hat + a*sin(omega*t_s)`` after the step.
        """
        if self._vec:
            return self._step_vector(J)
        J = float(J)  # noqa: N806 - a numpy scalar would turn every state into numpy scalars
        n = self._n
        if math.isfinite(J):
            if self._fresh:
                # Steady state of the high-pass for this J: no step is seen, at start-up
                # or after a hold (the gap between the last good J and this one is unknown).
                self._y_prev = J
                self._hp = 0.0
                self._fresh = False
                self._holding = False
            hp = self._hp_c * self._hp + self._hp_g * (J - self._y_prev)
            self._hp = hp
            self._y_prev = J
            d = hp * math.sin(self._w * (n * self._dt) - self._phi)
            xi = self._lp_c * self._xi + self._lp_g * (d + self._d_prev)
            self._d_prev = d
            self._xi = xi
            if n >= self._n_warm:
                dth = self._kdt * xi
                max_step = self._max_step
                if dth > max_step:
                    dth = max_step
                elif dth < -max_step:
                    dth = -max_step
                th = self._th + dth
                if self._wrap:
                    if th > _HALF_PI or th <= -_HALF_PI:
                        th = wrap_half_pi(th)
                elif th > self._hi:
                    # Clamping the integrator itself is the anti-windup: nothing accumulates
                    # beyond the bound, so it leaves as soon as xi changes sign.
                    th = self._hi
                elif th < self._lo:
                    th = self._lo
                self._th = th
        else:
            self._holding = True
            self._fresh = True
        n += 1
        self._n = n
        theta = self._th + self._a * math.sin(self._w * (n * self._dt))
        self._theta = theta
        return theta

    def process(self, J: npt.ArrayLike) -> np.ndarray:  # noqa: N803
        """:meth:`step` for every value of ``J`` (a block, in order); returns the orientations it
        returned: ``(n,)`` for one parameter, ``(n, N)`` for N. With the compiled kernels (one
        parameter), one call of ``backend.control._block_kernels.esc_block``: the same
        operations, bit-identical to the loop of steps."""
        arr = np.asarray(J, dtype=np.float64)
        if arr.ndim != 1:
            raise EscParamError(f"J must be a 1-D block of samples, got shape {arr.shape}")
        if self._vec:
            out = np.empty((arr.shape[0], self._n_par))
            for i, v in enumerate(arr.tolist()):
                out[i] = self._step_vector(v)
            return out
        if not jit.ENABLED:
            return np.array([self.step(v) for v in arr.tolist()], dtype=np.float64)
        from backend.control import _block_kernels as kn

        try:
            kp = self._kp
        except AttributeError:
            kp = self._kp = (self._hp_c, self._hp_g, self._lp_c, self._lp_g, self._n_warm,
                             1.0 if self._wrap else 0.0, self._a, self._w, self._phi, self._kdt,
                             self._max_step, self._lo, self._hi, self._dt)
        s = np.array((self._n, 1.0 if self._fresh else 0.0, 1.0 if self._holding else 0.0, self._hp,
                      self._y_prev, self._th, self._xi, self._d_prev, self._theta, *kp))
        out = np.empty(arr.shape[0])
        kn.esc_block(s, jit.kernel_array(arr), out)
        n, fresh, holding, self._hp, self._y_prev, self._th, self._xi, self._d_prev, self._theta = s[:9].tolist()
        self._n = int(n)
        self._fresh = fresh != 0.0
        self._holding = holding != 0.0
        return out

    def _step_vector(self, J: float) -> np.ndarray:  # noqa: N803
        n = self._n
        J = float(J)  # noqa: N806
        if math.isfinite(J):
            if self._fresh:
                self._y_prev = J
                self._hp = 0.0
                self._fresh = False
                self._holding = False
            hp = self._hp_c * self._hp + self._hp_g * (J - self._y_prev)
            self._hp = hp
            self._y_prev = J
            d = hp * np.sin(self._wv * (n * self._dt) - self._phiv)
            xi = self._lp_c * self._xiv + self._lp_g * (d + self._d_prevv)
            self._d_prevv = d
            self._xiv = xi
            if n >= self._n_warm:
                dth = np.clip(self._kdtv * xi, -self._max_stepv, self._max_stepv)
                th = self._thv + dth
                if self._wrap:
                    if np.any((th > _HALF_PI) | (th <= -_HALF_PI)):
                        th = _wrap_half_pi_array(th)
                else:
                    th = np.clip(th, self._lov, self._hiv)
                self._thv = th
        else:
            self._holding = True
            self._fresh = True
        n += 1
        self._n = n
        theta = self._thv + self._av * np.sin(self._wv * (n * self._dt))
        self._thetav = theta
        return theta.copy()

    # ------------------------------------------------------------ diagnostics
    @property
    def params(self) -> EscParams:
        """The parameters this seeker was built from."""
        return self._params

    @property
    def n_params(self) -> int:
        """Number of optimised parameters N."""
        return self._n_par

    @property
    def theta_hat(self) -> ThetaOut:
        """Current estimate (rad): a float for N = 1, a copy (N,) otherwise."""
        return self._thv.copy() if self._vec else self._th

    @property
    def theta(self) -> ThetaOut:
        """Orientation returned by the last ``step`` (``theta0`` before the first), rad."""
        return self._thetav.copy() if self._vec else self._theta

    @property
    def xi(self) -> ThetaOut:
        """Gradient estimate: low-passed demodulated J (units of J), float or (N,)."""
        return self._xiv.copy() if self._vec else self._xi

    @property
    def t_s(self) -> float:
        """Internal time (s): samples processed since the start or the last reset times dt."""
        return self._n * self._dt

    @property
    def warming_up(self) -> bool:
        """True while the next sample still falls inside the warm-up (no adaptation)."""
        return self._n < self._n_warm

    @property
    def holding(self) -> bool:
        """True after a non-finite J until the next finite one (adaptation frozen)."""
        return self._holding
