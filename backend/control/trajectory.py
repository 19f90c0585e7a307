"""The ellipse the subject tracks and the moving cursor P_des (the display plane <-> world
mapping both sides of the rig need is :class:`core.geometry.DisplayPlane`).

Display coordinates ``(u, v)`` in metres (docs/INTERFACES.md): ``u`` to the subject's right
(world ``+y``), ``v`` up (world ``+z``), origin at the ellipse centre. The ellipse has semi-axes
``a`` (along its major axis) and ``b``; its orientation θ is the angle of the major axis from
``+u`` towards ``+v`` (counter-clockwise as the subject sees it). The cursor sits at phase φ:

    P_des = R(θ) · [a cos φ, b sin φ],   dφ/dt = direction · 2π / period_s

so ``direction = +1`` moves counter-clockwise as the subject sees it. The phase is the cursor's
own state: when θ changes, the ellipse turns about its centre and the cursor stays at the same
phase on the turned ellipse (it moves with the ellipse, it does not jump along it).

θ lives on the π-periodic circle (−π/2, π/2]: the ellipse at θ and at θ ± π is the same curve,
but the point at phase φ on it is the point at φ + π on the other. When the orientation a caller
passes wraps (e.g. from −89.9° to +89.9°, a 0.2° turn of the curve), the trajectory shifts its
phase by π so that P_des stays where it was. Without that shift the cursor jumps to the
diametrically opposite point of the ellipse (0.3 m for the 0.15 m semi-major axis) and the
subject lunges after it: on the simulated rig that drove J4 past its 4 rad/s velocity limit
whenever a trial dithered across ±90° (issue 16).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from core import jit
from core.geometry import TrajectoryError

__all__ = [
    "Ellipse",
    "EllipseTrajectory",
    "rms",
    "tracking_error_m",
]

_TWO_PI = 2.0 * math.pi


def _positive(value: object, name: str) -> float:
    if isinstance(value, bool) or not isinstance(value, int | float | np.integer | np.floating):
        raise TrajectoryError(f"{name} must be a number > 0, got {value!r}")
    out = float(value)
    if not math.isfinite(out) or out <= 0.0:
        raise TrajectoryError(f"{name} must be finite and > 0, got {value!r}")
    return out


@dataclass(frozen=True)
class Ellipse:
    """Ellipse shape and cursor motion: semi-axes (m), revolution period (s), direction (+1 CCW, −1 CW)."""

    semi_major_m: float = 0.15
    semi_minor_m: float = 0.06
    period_s: float = 2.0
    direction: int = +1

    def __post_init__(self) -> None:
        a = _positive(self.semi_major_m, "semi_major_m")
        b = _positive(self.semi_minor_m, "semi_minor_m")
        if b > a:
            raise TrajectoryError(
                f"semi_minor_m ({b:g} m) must not exceed semi_major_m ({a:g} m): θ is the "
                "orientation of the major axis; turn the ellipse with θ instead"
            )
        period = _positive(self.period_s, "period_s")
        if isinstance(self.direction, bool) or self.direction not in (1, -1):
            raise TrajectoryError(
                f"direction must be +1 (counter-clockwise as the subject sees it) or -1 (clockwise), "
                f"got {self.direction!r}"
            )
        object.__setattr__(self, "semi_major_m", a)
        object.__setattr__(self, "semi_minor_m", b)
        object.__setattr__(self, "period_s", period)
        object.__setattr__(self, "direction", int(self.direction))

    @property
    def omega_rad_s(self) -> float:
        """Signed phase rate dφ/dt (rad/s)."""
        return self.direction * _TWO_PI / self.period_s

    def point(self, phase_rad: float, theta_rad: float) -> np.ndarray:
        """The point at phase φ on the ellipse turned by θ, ``(u, v)`` metres."""
        ca = math.cos(phase_rad) * self.semi_major_m
        sb = math.sin(phase_rad) * self.semi_minor_m
        ct = math.cos(theta_rad)
        st = math.sin(theta_rad)
        return np.array([ct * ca - st * sb, st * ca + ct * sb])

    def points(self, phases_rad: np.ndarray, theta_rad: float) -> np.ndarray:
        """Points at an array of phases, ``(n, 2)`` metres."""
        ph = np.asarray(phases_rad, dtype=np.float64).reshape(-1)
        ca = np.cos(ph) * self.semi_major_m
        sb = np.sin(ph) * self.semi_minor_m
        ct = math.cos(theta_rad)
        st = math.sin(theta_rad)
        return np.column_stack([ct * ca - st * sb, st * ca + ct * sb])


class EllipseTrajectory:
    """The moving cursor P_des on an ellipse whose orientation θ may change at every step."""

    def __init__(self, ellipse: Ellipse | None = None, phase0_rad: float = 0.0) -> None:
        self._ellipse = Ellipse() if ellipse is None else ellipse
        if not isinstance(self._ellipse, Ellipse):
            raise TrajectoryError(f"ellipse must be an Ellipse, got {type(self._ellipse).__name__}")
        if isinstance(phase0_rad, bool) or not isinstance(
            phase0_rad, int | float | np.integer | np.floating
        ):
            raise TrajectoryError(f"phase0_rad must be a finite number (rad), got {phase0_rad!r}")
        if not math.isfinite(float(phase0_rad)):
            raise TrajectoryError(f"phase0_rad must be finite, got {phase0_rad!r}")
        self._phase0 = float(phase0_rad) % _TWO_PI
        self._a = self._ellipse.semi_major_m
        self._b = self._ellipse.semi_minor_m
        self._omega = self._ellipse.omega_rad_s
        self.phase_rad = self._phase0
        # The orientation of the last position()/step() (None: none yet), to see a wrap by π.
        self._theta_last: float | None = None
        self._morph_left = 0.0  # cursor time (s) left in a size change (start_morph)

    @property
    def ellipse(self) -> Ellipse:
        return self._ellipse

    def start_morph(self, semi_major_from_m: float, semi_minor_from_m: float, duration_s: float) -> None:
        """Grow or shrink the ellipse from the given semi-axes to its own over ``duration_s`` of
        cursor time (smoothstep), so that a new exercise's ellipse never makes the cursor jump."""
        self._morph_from = (float(semi_major_from_m), float(semi_minor_from_m))
        self._morph_total = float(duration_s)
        self._morph_left = float(duration_s) if duration_s > 0 else 0.0
        if self._morph_left:
            self._a, self._b = self._morph_from
        else:
            self._a, self._b = self._ellipse.semi_major_m, self._ellipse.semi_minor_m

    @property
    def current_axes_m(self) -> tuple[float, float]:
        """The semi-axes (m) the cursor is on now: the ellipse's own, or partway through a morph."""
        return self._a, self._b

    def continued(self, ellipse: Ellipse, morph_s: float) -> EllipseTrajectory:
        """A trajectory on ``ellipse`` that starts where this cursor is: the same phase and, when
        the size differs from the axes the cursor is on *now* (which may be partway through an
        unfinished morph), a morph from those axes over ``morph_s`` of cursor time. The cursor's
        position is therefore continuous across an exercise change, whatever the previous trial
        left behind (a trial stopped mid-morph freezes the cursor on intermediate axes)."""
        new = EllipseTrajectory(ellipse, self.phase_rad)
        new._theta_last = self._theta_last
        a, b = self.current_axes_m
        if (a, b) != (ellipse.semi_major_m, ellipse.semi_minor_m):
            new.start_morph(a, b, morph_s)
        return new

    def reset(self) -> None:
        """Back to the initial phase."""
        self.phase_rad = self._phase0
        self._theta_last = None

    def _follow(self, theta_rad: float) -> None:
        """Shift the phase by π when θ moved by more than π/2 on the 2π circle since the last
        call: the same curve, re-parameterised (see the module docstring)."""
        last = self._theta_last
        self._theta_last = theta_rad
        if last is None:
            return
        d = theta_rad - last
        if d > math.pi or d < -math.pi:
            d -= _TWO_PI * round(d / _TWO_PI)
        if d > 0.5 * math.pi or d < -0.5 * math.pi:
            phase = self.phase_rad + math.pi
            self.phase_rad = phase - _TWO_PI if phase >= _TWO_PI else phase

    def position(self, theta_rad: float) -> np.ndarray:
        """P_des ``(u, v)`` (m) at the current phase on the ellipse turned by θ (no advance; the
        phase shifts by π if θ wrapped since the last call)."""
        self._follow(theta_rad)
        ca = math.cos(self.phase_rad) * self._a
        sb = math.sin(self.phase_rad) * self._b
        ct = math.cos(theta_rad)
        st = math.sin(theta_rad)
        return np.array([ct * ca - st * sb, st * ca + ct * sb])

    def step(self, dt_s: float, theta_rad: float) -> np.ndarray:
        """Advance the cursor by ``dt_s`` seconds and return P_des ``(u, v)`` (m) on the ellipse at θ."""
        phase = self.phase_rad + self._omega * dt_s
        # Keep the phase in [0, 2π) so it never loses precision over a long session.
        if phase >= _TWO_PI or phase < 0.0:
            phase %= _TWO_PI
        self.phase_rad = phase
        if self._morph_left > 0.0:
            left = self._morph_left - abs(dt_s)
            if left <= 0.0:
                self._morph_left = 0.0
                self._a, self._b = self._ellipse.semi_major_m, self._ellipse.semi_minor_m
            else:
                self._morph_left = left
                x = 1.0 - left / self._morph_total
                w = x * x * (3.0 - 2.0 * x)
                a0, b0 = self._morph_from
                self._a = a0 + w * (self._ellipse.semi_major_m - a0)
                self._b = b0 + w * (self._ellipse.semi_minor_m - b0)
        return self.position(theta_rad)

    def process(self, dt_s: float, theta_rad: np.ndarray) -> np.ndarray:
        """:meth:`step` once per orientation of ``theta_rad`` (a block, in order, each step
        advancing by ``dt_s``); returns P_des ``(n, 2)`` (m). With the compiled kernels, one call
        of ``backend.control._block_kernels.trajectory_block``: the same operations,
        bit-identical to the loop of steps."""
        th = np.asarray(theta_rad, dtype=np.float64)
        if th.ndim != 1:
            raise TrajectoryError(f"theta_rad must be a 1-D block of orientations (rad), got shape {th.shape}")
        dt = float(dt_s)
        if not math.isfinite(dt):
            raise TrajectoryError(f"dt_s must be finite, got {dt_s!r}")
        if not jit.ENABLED:
            out = np.empty((th.shape[0], 2))
            for i, t in enumerate(th.tolist()):
                out[i] = self.step(dt, t)
            return out
        from backend.control import _block_kernels as kn

        last = self._theta_last
        morph = self._morph_left > 0.0
        a0, b0 = self._morph_from if morph else (0.0, 0.0)
        s = np.array((self.phase_rad, 0.0 if last is None else 1.0, 0.0 if last is None else last,
                      self._a, self._b, self._morph_left, self._morph_total if morph else 0.0, a0, b0,
                      self._ellipse.semi_major_m, self._ellipse.semi_minor_m, self._omega))
        out = np.empty((th.shape[0], 2))
        kn.trajectory_block(s, dt, jit.kernel_array(th), out)
        if th.shape[0]:
            phase, _, last_th, self._a, self._b, self._morph_left = s[:6].tolist()
            self.phase_rad = phase
            self._theta_last = last_th
        return out

    def polyline(self, theta_rad: float, n: int = 128, endpoint: bool = False) -> np.ndarray:
        """``(n, 2)`` points (m) around the ellipse at θ, evenly spaced in phase from φ = 0.

        The points are distinct and the curve closes from the last back to the first (draw it
        closed); with ``endpoint=True`` the last point repeats the first.
        """
        if isinstance(n, bool) or not isinstance(n, int | np.integer) or n < 3:
            raise TrajectoryError(f"n must be an integer >= 3, got {n!r}")
        phases = np.linspace(0.0, _TWO_PI, int(n), endpoint=bool(endpoint))
        pts = self._ellipse.points(phases, theta_rad)
        if endpoint:
            pts[-1] = pts[0]
        return pts


def tracking_error_m(p_uv: np.ndarray, p_des_uv: np.ndarray) -> np.ndarray:
    """Euclidean distance (m) between P and P_des per sample: ``(n, 2)`` pairs -> ``(n,)`` (``(2,)`` -> 0-d)."""
    p = np.asarray(p_uv, dtype=np.float64)
    q = np.asarray(p_des_uv, dtype=np.float64)
    if p.shape != q.shape or p.ndim not in (1, 2) or p.shape[-1] not in (2, 3):
        raise TrajectoryError(
            f"p_uv and p_des_uv must have the same shape (2,) or (n, 2) (or 3-D points), got {p.shape} and {q.shape}"
        )
    return np.sqrt(np.sum((p - q) ** 2, axis=-1))


def rms(x: np.ndarray) -> float:
    """Root mean square of the values of ``x`` (same units as ``x``); needs at least one value."""
    arr = np.asarray(x, dtype=np.float64)
    if arr.size == 0:
        raise TrajectoryError("rms needs at least one value")
    return float(np.sqrt(np.mean(arr * arr)))
