"""The paper's convergence criterion: θ̂ stays within ±10° for at least 10 s.

Precise definition used here (``band_rad`` = 10°, ``hold_s`` = 10 s by default):

* The orientation estimate is first unwrapped with period ``wrap_period_rad`` (π: an ellipse at θ
  and at θ + π is the same curve, and the ESC wraps θ̂ on (−π/2, π/2]); consecutive samples are
  joined by their shortest difference modulo π, so 89° followed by −89° is a 2° step. With
  ``wrap_period_rad=None`` no unwrapping is done (a bounded seeker).
* At sample k (time t_k), the *settled stretch* is the longest run of samples j..k ending at k
  whose unwrapped values satisfy ``max − min <= 2·band_rad`` (they fit in a band of ±band_rad
  about its middle).
* Convergence is declared, and latched, at the first sample k whose settled stretch lasts
  ``t_k − t_j >= hold_s``. Then ``declared_at_s = t_k``, ``window_start_s = t_j`` and
  ``solution_rad`` = mean of the unwrapped θ̂ over samples j..k, wrapped back to (−π/2, π/2]
  (as given, with ``wrap_period_rad=None``). ``convergence_time_s = declared_at_s``: the time
  from the trial start (t = 0) to the declaration, as the paper reports it.

A non-finite θ̂ breaks the stretch: the next finite sample starts a new one.

The online :class:`ConvergenceDetector` costs O(1) amortised per sample (monotonic deques for
the running max and min); :func:`analyze` applies exactly the same procedure to a recorded
series. Times in seconds (nondecreasing), angles in radians.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass

import numpy as np

from core.errors import ConfigurationError

__all__ = [
    "ConvergenceDetector",
    "ConvergenceError",
    "ConvergenceResult",
    "analyze",
]

#: Slack on the hold-time comparison, so 20000 · 5e-4 s counts as 10 s despite rounding.
_HOLD_EPS_S = 1e-9


class ConvergenceError(ConfigurationError, ValueError):
    """Bad convergence-detector parameters or input series."""


@dataclass(frozen=True)
class ConvergenceResult:
    """Outcome of the convergence analysis (seconds, radians; ``None`` when not converged)."""

    converged: bool
    declared_at_s: float | None = None
    window_start_s: float | None = None
    solution_rad: float | None = None
    convergence_time_s: float | None = None

    @property
    def solution_deg(self) -> float | None:
        return None if self.solution_rad is None else math.degrees(self.solution_rad)


def _wrap(x: float, period: float) -> float:
    """x wrapped into (−period/2, period/2]."""
    half = 0.5 * period
    y = x - period * math.floor((x + half) / period)  # in [−half, half)
    return half if y == -half else y


def _validate(
    band_rad: float, hold_s: float, wrap_period_rad: float | None
) -> tuple[float, float, float | None]:
    values: dict[str, float] = {}
    for name, value in (("band_rad", band_rad), ("hold_s", hold_s)):
        if isinstance(value, bool) or not isinstance(value, int | float | np.integer | np.floating):
            raise ConvergenceError(f"{name} must be a number > 0, got {value!r}")
        if not math.isfinite(float(value)) or float(value) <= 0.0:
            raise ConvergenceError(f"{name} must be finite and > 0, got {value!r}")
        values[name] = float(value)
    period: float | None = None
    if wrap_period_rad is not None:
        if isinstance(wrap_period_rad, bool) or not isinstance(
            wrap_period_rad, int | float | np.integer | np.floating
        ):
            raise ConvergenceError(
                f"wrap_period_rad must be a number > 0 or None, got {wrap_period_rad!r}"
            )
        period = float(wrap_period_rad)
        if not math.isfinite(period) or period <= 0.0:
            raise ConvergenceError(
                f"wrap_period_rad must be finite and > 0 or None, got {wrap_period_rad!r}"
            )
        if 2.0 * values["band_rad"] >= 0.5 * period:
            raise ConvergenceError(
                f"band_rad = {band_rad!r} rad is too wide for wrap period {period:g} rad: "
                f"accepted 0 < band_rad < {period / 4:g} rad (the band must be under half the period)"
            )
    return values["band_rad"], values["hold_s"], period


class ConvergenceDetector:
    """Online convergence detector (see the module docstring for the exact criterion).

    ``band_rad``: half-width of the band (rad, default 10°); ``hold_s``: how long θ̂ must stay in
    it (s, default 10); ``wrap_period_rad``: unwrap period (π by default, ``None`` for none).
    """

    def __init__(
        self,
        band_rad: float = math.radians(10.0),
        hold_s: float = 10.0,
        wrap_period_rad: float | None = math.pi,
    ) -> None:
        self._band, self._hold, self._period = _validate(band_rad, hold_s, wrap_period_rad)
        self._limit = 2.0 * self._band
        # Samples of the current stretch: (index, t, unwrapped θ); max/min deques of (index, θ).
        self._win: deque[tuple[int, float, float]] = deque()
        self._maxq: deque[tuple[int, float]] = deque()
        self._minq: deque[tuple[int, float]] = deque()
        self.reset()

    @property
    def band_rad(self) -> float:
        return self._band

    @property
    def hold_s(self) -> float:
        return self._hold

    @property
    def wrap_period_rad(self) -> float | None:
        return self._period

    def reset(self) -> None:
        """Forget everything (a new trial)."""
        self._win.clear()
        self._maxq.clear()
        self._minq.clear()
        self._index = 0
        self._start = 0  # index of the first sample of the current stretch
        self._sum = 0.0
        self._last_raw: float | None = None
        self._last_unwrapped = 0.0
        self.converged = False
        self.declared_at_s: float | None = None
        self.window_start_s: float | None = None
        self.solution_rad: float | None = None

    @property
    def settled_since_s(self) -> float | None:
        """Start time of the current settled stretch (before declaration), or None."""
        return self._win[0][1] if self._win else None

    def result(self) -> ConvergenceResult:
        """The current outcome as a :class:`ConvergenceResult`."""
        return ConvergenceResult(
            converged=self.converged,
            declared_at_s=self.declared_at_s,
            window_start_s=self.window_start_s,
            solution_rad=self.solution_rad,
            convergence_time_s=self.declared_at_s,
        )

    def update(self, t_s: float, theta_hat_rad: float) -> bool:
        """Feed one sample (time s, estimate rad); True once converged (latched)."""
        if self.converged:
            return True
        if not math.isfinite(theta_hat_rad):
            self._win.clear()
            self._maxq.clear()
            self._minq.clear()
            self._sum = 0.0
            self._last_raw = None
            self._index += 1
            self._start = self._index
            return False
        period = self._period
        if self._last_raw is None or period is None:
            value = theta_hat_rad
        else:
            value = self._last_unwrapped + _wrap(theta_hat_rad - self._last_raw, period)
        self._last_raw = theta_hat_rad
        self._last_unwrapped = value
        k = self._index
        self._index = k + 1
        win = self._win
        maxq = self._maxq
        minq = self._minq
        win.append((k, t_s, value))
        self._sum += value
        while maxq and maxq[-1][1] <= value:
            maxq.pop()
        maxq.append((k, value))
        while minq and minq[-1][1] >= value:
            minq.pop()
        minq.append((k, value))
        while maxq[0][1] - minq[0][1] > self._limit:
            # The stretch must begin after whichever extreme came first.
            if maxq[0][0] < minq[0][0]:
                self._start = maxq.popleft()[0] + 1
            else:
                self._start = minq.popleft()[0] + 1
            while maxq[0][0] < self._start:
                maxq.popleft()
            while minq[0][0] < self._start:
                minq.popleft()
        while win[0][0] < self._start:
            self._sum -= win.popleft()[2]
        t_start = win[0][1]
        if t_s - t_start >= self._hold - _HOLD_EPS_S:
            mean = self._sum / len(win)
            self.converged = True
            self.declared_at_s = float(t_s)
            self.window_start_s = float(t_start)
            self.solution_rad = _wrap(mean, period) if period is not None else mean
            self._win.clear()
            self._maxq.clear()
            self._minq.clear()
        return self.converged


    def update_many(self, t_s: list[float], theta_hat_rad: list[float]) -> int:
        """:meth:`update` on each sample in turn (the same state and result, with the loop's
        lookups hoisted: the tick feeds the criterion a block at a time); returns the index of
        the sample at which convergence was declared, -1 when it was not (or was before)."""
        if self.converged:
            return -1
        period = self._period
        win = self._win
        maxq = self._maxq
        minq = self._minq
        limit = self._limit
        hold = self._hold - _HOLD_EPS_S
        isfinite = math.isfinite
        for i, theta in enumerate(theta_hat_rad):
            t = t_s[i]
            if not isfinite(theta):
                win.clear()
                maxq.clear()
                minq.clear()
                self._sum = 0.0
                self._last_raw = None
                self._index += 1
                self._start = self._index
                continue
            last_raw = self._last_raw
            if last_raw is None or period is None:
                value = theta
            else:
                value = self._last_unwrapped + _wrap(theta - last_raw, period)
            self._last_raw = theta
            self._last_unwrapped = value
            k = self._index
            self._index = k + 1
            win.append((k, t, value))
            self._sum += value
            while maxq and maxq[-1][1] <= value:
                maxq.pop()
            maxq.append((k, value))
            while minq and minq[-1][1] >= value:
                minq.pop()
            minq.append((k, value))
            while maxq[0][1] - minq[0][1] > limit:
                if maxq[0][0] < minq[0][0]:
                    self._start = maxq.popleft()[0] + 1
                else:
                    self._start = minq.popleft()[0] + 1
                while maxq[0][0] < self._start:
                    maxq.popleft()
                while minq[0][0] < self._start:
                    minq.popleft()
            start = self._start
            while win[0][0] < start:
                self._sum -= win.popleft()[2]
            t_start = win[0][1]
            if t - t_start >= hold:
                mean = self._sum / len(win)
                self.converged = True
                self.declared_at_s = float(t)
                self.window_start_s = float(t_start)
                self.solution_rad = _wrap(mean, period) if period is not None else mean
                win.clear()
                maxq.clear()
                minq.clear()
                return i
        return -1


def analyze(
    t_s: np.ndarray,
    theta_rad: np.ndarray,
    band_rad: float = math.radians(10.0),
    hold_s: float = 10.0,
    wrap_period_rad: float | None = math.pi,
) -> ConvergenceResult:
    """Apply the criterion offline to a recorded series (times s, nondecreasing; θ̂ rad).

    Gives the same result as feeding the samples one by one to a :class:`ConvergenceDetector`
    (it stops at the declaration).
    """
    t = np.asarray(t_s, dtype=np.float64)
    th = np.asarray(theta_rad, dtype=np.float64)
    if t.ndim != 1 or th.shape != t.shape:
        raise ConvergenceError(
            f"t_s and theta_rad must be 1-D of the same length, got shapes {t.shape} and {th.shape}"
        )
    if not np.all(np.isfinite(t)):
        raise ConvergenceError("t_s must be finite")
    if t.size > 1 and np.any(np.diff(t) < 0.0):
        raise ConvergenceError("t_s must be nondecreasing")
    det = ConvergenceDetector(band_rad, hold_s, wrap_period_rad)
    for tk, vk in zip(t.tolist(), th.tolist(), strict=True):
        if det.update(tk, vk):
            break
    return det.result()
