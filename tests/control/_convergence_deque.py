"""The convergence detector as it was before its state moved into arrays (deques of tuples): the
reference the array-based :class:`backend.control.convergence.ConvergenceDetector` is held to
(tests/control/test_convergence_arrays.py). Kept verbatim apart from this docstring and imports."""

from __future__ import annotations

import math
from collections import deque

from backend.control.convergence import _HOLD_EPS_S, ConvergenceResult, _validate, _wrap


class DequeConvergenceDetector:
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


