"""Motion shaping: what keeps every change the subject sees or feels smooth.

Four pure blocks, each with explicit state, ``reset()`` and ``step()``; no clocks, no I/O:

* :class:`ThetaRateLimiter` — the orientation θ shown to the subject moves toward the seeker's
  command by at most ``max_step`` (rad) per EMG sample, the short way round on the π-periodic
  circle (θ and θ + π are the same ellipse), and stays in (−π/2, π/2].
* :class:`CursorRamp` — the cursor's speed ramps up when a trial starts and down when it ends,
  along :func:`smoothstep` of a ramp position that moves by ``dt / ramp_s`` per sample; a dot that
  starts or stops dead jerks the subject's hand (and the robot).
* :class:`EngageProfile` — after a reset the held posture is blended from where the arm is to
  ``q_des`` over ``n`` robot cycles along :func:`quintic` (zero velocity and acceleration at both
  ends) instead of snapping back under the full PD gains.
* :class:`InteractionFade` — the exercise's interaction force fades in and out: a fade value in
  [0, 1] moves by a signed step per robot cycle, and the force is scaled by its smoothstep.

The tick (:mod:`backend.rt.tick`) runs the limiter and the cursor ramp on every EMG sample with
the same arithmetic inlined (a call per sample would cost more than the maths); tests check that
the tick's numbers equal these blocks' bit for bit. The engagement and the fade run at the robot
rate and are called as they are.
"""

from __future__ import annotations

import math

__all__ = [
    "CursorRamp",
    "EngageProfile",
    "InteractionFade",
    "ThetaRateLimiter",
    "limit_theta",
    "quintic",
    "smoothstep",
]

PI = math.pi
HALF_PI = 0.5 * math.pi


def smoothstep(x: float) -> float:
    """``3x² − 2x³`` on [0, 1]: 0 → 0, 0.5 → 0.5, 1 → 1, zero slope at both ends."""
    return x * x * (3.0 - 2.0 * x)


def quintic(x: float) -> float:
    """``10x³ − 15x⁴ + 6x⁵`` on [0, 1]: 0 → 0, 0.5 → 0.5, 1 → 1, zero slope and zero curvature
    at both ends."""
    return x * x * x * (10.0 + x * (-15.0 + 6.0 * x))


def limit_theta(theta: float, theta_cmd: float, max_step: float) -> tuple[float, bool]:
    """One step of the π-periodic rate limiter: ``(new θ, whether the step was limited)``.

    The difference ``theta_cmd − theta`` is taken the short way round modulo π, clipped to
    ±``max_step`` and added; the result is wrapped back into (−π/2, π/2]."""
    diff = theta_cmd - theta
    diff -= PI * round(diff / PI)
    limited = True
    if diff > max_step:
        diff = max_step
    elif diff < -max_step:
        diff = -max_step
    else:
        limited = False
    th = theta + diff
    if th > HALF_PI:
        th -= PI
    elif th <= -HALF_PI:
        th += PI
    return th, limited


class ThetaRateLimiter:
    """θ shown to the subject, moved toward each command by at most ``max_step`` rad.

    ``max_step`` is the rate limit times the sample period (e.g. 30 °/s at 2 kHz). The state is
    :attr:`theta`; :attr:`limited` tells whether the last step was clipped."""

    def __init__(self, max_step: float, theta: float = 0.0) -> None:
        if not (math.isfinite(max_step) and max_step > 0.0):
            raise ValueError(f"max_step must be a finite angle > 0 (rad per sample), got {max_step!r}")
        self.max_step = float(max_step)
        self.reset(theta)

    def reset(self, theta: float = 0.0) -> None:
        self.theta = float(theta)
        self.limited = False

    def step(self, theta_cmd: float) -> tuple[float, bool]:
        """Move toward ``theta_cmd``; returns ``(θ, limited)``."""
        self.theta, self.limited = limit_theta(self.theta, theta_cmd, self.max_step)
        return self.theta, self.limited


class CursorRamp:
    """The cursor's speed: how far its trajectory time advances per sample of ``dt`` seconds.

    The ramp position :attr:`x` moves by ``dt / ramp_s`` per sample toward 1 while ``running`` and
    toward 0 otherwise (``ramp_s`` = 0: at once); :meth:`step` returns ``dt · smoothstep(x)``, the
    trajectory time for this sample (``dt`` exactly at full speed). When the ramp-down arrives
    at 0 the cursor stops (:attr:`stopped`, steps return 0) and :attr:`x` keeps its last positive
    value (a floating-point residue, e.g. 5e-14 after a full ramp-down of 2000 steps), from which
    the next ramp-up starts: that is what the tick has always done, kept so that its rows do not
    change."""

    def __init__(self, dt: float, ramp_s: float) -> None:
        if not (math.isfinite(dt) and dt > 0.0):
            raise ValueError(f"dt must be a finite time > 0 (s), got {dt!r}")
        if not (math.isfinite(ramp_s) and ramp_s >= 0.0):
            raise ValueError(f"ramp_s must be a finite time >= 0 (s, 0 = no ramp), got {ramp_s!r}")
        self.dt = float(dt)
        self.rate = self.dt / ramp_s if ramp_s > 0 else 1.0
        self.reset()

    def reset(self) -> None:
        """Cursor at rest."""
        self.x = 0.0
        self.stopped = True

    def step(self, running: bool) -> float:
        """Trajectory time (s) the cursor advances this sample; 0 when it rests."""
        x = self.x
        if running:
            if x < 1.0:
                x = min(1.0, x + self.rate)
        elif x > 0.0:
            x = max(0.0, x - self.rate)
        if x > 0.0:
            self.x = x
            self.stopped = False
            return self.dt * x * x * (3.0 - 2.0 * x)
        self.stopped = True
        return 0.0


class EngageProfile:
    """Fraction of the way from the engagement start to ``q_des`` per robot cycle, over ``n``
    cycles along :func:`quintic`: the k-th step after :meth:`start` gives ``quintic(k / n)`` for
    k < n, then 1 and the profile is done (:attr:`active` False)."""

    def __init__(self, n: int) -> None:
        if isinstance(n, bool) or not isinstance(n, int) or n < 1:
            raise ValueError(f"n must be an integer number of cycles >= 1, got {n!r}")
        self.n = n
        self.reset()

    def reset(self) -> None:
        """No engagement in progress."""
        self.k = 0
        self.active = False

    stop = reset

    def start(self) -> None:
        self.k = 1
        self.active = True

    def step(self) -> float:
        x = self.k / self.n
        if x >= 1.0:
            self.reset()
            return 1.0
        self.k += 1
        return quintic(x)


class InteractionFade:
    """Fade of the interaction force: :attr:`value` in [0, 1] moves by :attr:`rate` (signed, per
    robot cycle) and stops at either end; :meth:`step` returns the force scale, the smoothstep of
    the value. :attr:`active` while it moves or is above 0."""

    def __init__(self) -> None:
        self.reset()

    def reset(self) -> None:
        """No force, nothing fading."""
        self.value = 0.0
        self.rate = 0.0
        self.active = False

    def set_rate(self, rate: float) -> None:
        """Start moving by ``rate`` per cycle (> 0 in, < 0 out, 0 hold where it is)."""
        self.rate = rate
        self.active = bool(rate) or self.value > 0.0

    def step(self) -> float:
        """Advance one robot cycle; returns the force scale ``smoothstep(value)``."""
        f = self.value + self.rate
        if f >= 1.0:
            f, self.rate = 1.0, 0.0
        elif f <= 0.0:
            f, self.rate = 0.0, 0.0
            self.active = False
        self.value = f
        return f * f * (3.0 - 2.0 * f)
