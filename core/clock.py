"""Clocks for the loop: a virtual clock that tests and headless runs step by hand, and a scaled
monotonic wall clock for real-time pacing. Both read in seconds."""

from __future__ import annotations

import math
import time
from typing import Protocol, runtime_checkable

from core.errors import ConfigurationError

__all__ = ["Clock", "ClockError", "MonotonicClock", "VirtualClock"]


_INF = math.inf


class ClockError(ConfigurationError, ValueError):
    """Bad clock parameter."""


@runtime_checkable
class Clock(Protocol):
    """Anything with ``now() -> float`` seconds."""

    def now(self) -> float: ...


def _finite(x: float, name: str) -> float:
    if not (isinstance(x, int | float) and math.isfinite(x)):
        raise ClockError(f"{name} must be a finite number of seconds, got {x!r}")
    return float(x)


class VirtualClock:
    """Time that moves only when told to (s). ``advance`` uses compensated (Kahan) summation,
    so a million steps of 0.5 ms land on 500 s to within rounding of the last step."""

    __slots__ = ("_comp", "_t")

    def __init__(self, t0: float = 0.0) -> None:
        self._t = _finite(t0, "t0")
        self._comp = 0.0

    def now(self) -> float:
        """Current time (s)."""
        return self._t

    def advance(self, dt: float) -> float:
        """Move forward by ``dt`` >= 0 seconds; returns the new time."""
        if not 0.0 <= dt < _INF:  # (NaN fails both; one chained test, no math.isfinite call)
            raise ClockError(f"dt must be a finite number of seconds >= 0, got {dt!r}")
        y = dt - self._comp
        t = self._t + y
        self._comp = (t - self._t) - y
        self._t = t
        return t

    def set(self, t: float) -> None:
        """Jump to time ``t`` (s), forwards or backwards."""
        self._t = _finite(t, "t")
        self._comp = 0.0


class MonotonicClock:
    """Scaled wall time since construction (s): ``now() = time_scale · (perf_counter − start)``.
    ``time_scale`` > 1 runs simulated time faster than the wall."""

    __slots__ = ("_start", "time_scale")

    def __init__(self, time_scale: float = 1.0) -> None:
        scale = _finite(time_scale, "time_scale")
        if scale <= 0.0:
            raise ClockError(f"time_scale must be > 0, got {time_scale!r}")
        self.time_scale = scale
        self._start = time.perf_counter()

    def now(self) -> float:
        """Scaled seconds since construction."""
        return (time.perf_counter() - self._start) * self.time_scale
