"""Absolute-deadline pacing of the real-time loop, and its timing statistics.

Tick ``n`` (0-based) has loop time ``n · period_s`` and is due at the wall-clock deadline

    deadline_n = t_start + n · period_s / time_scale

computed by multiplication (never by accumulating periods), so a late tick, compute time or
sleep overshoot never shifts later deadlines: there is no drift. :meth:`Pacer.wait` sleeps
until ``deadline_n − busy_wait_s`` and then spins on the clock until the deadline. When the
loop is behind (a stall, or compute slower than the period at ``time_scale`` > 1), the deadline
has already passed and ``wait()`` returns at once: the loop then runs ticks back to back until
it has caught up, i.e. a tick runs as soon as ``n · period_s <= (now − t_start) · time_scale``.

Per tick the pacer measures

* lateness = wake-up time − deadline (wall seconds, >= 0 by construction),
* compute = time between one wake-up and the next call of ``wait()`` (the loop body),
* a deadline miss = lateness greater than one wall period (``period_s / time_scale``), and the
  run of consecutive misses.

Statistics live in fixed-size log-spaced histograms (2 % wide bins from 1 µs to 10 s), so
memory stays constant however long the loop runs. Nothing here allocates per tick.
"""

from __future__ import annotations

import ctypes
import ctypes.util
import math
import os
import time
from collections.abc import Callable
from typing import Any

from core.errors import ConfigurationError

__all__ = ["LatencyHistogram", "Pacer", "PacingError", "try_realtime"]


class PacingError(ConfigurationError, ValueError):
    """Bad pacing parameters."""


class LatencyHistogram:
    """Histogram of durations in µs with log-spaced bins; O(1) memory and O(1) ``record``.

    Bin 0 holds values below ``lo_us``; bin ``i`` >= 1 holds ``[lo·r^(i−1), lo·r^i)``; the last
    bin also takes everything above ``hi_us``. Quantiles return the upper edge of the bin the
    quantile falls in (so they overestimate by less than one bin width, ``ratio − 1``), capped
    at the exact maximum seen.
    """

    def __init__(self, lo_us: float = 1.0, hi_us: float = 1e7, ratio: float = 1.02) -> None:
        if not (lo_us > 0 and hi_us > lo_us and ratio > 1):
            raise PacingError(
                f"histogram needs 0 < lo_us < hi_us and ratio > 1, got lo_us={lo_us}, "
                f"hi_us={hi_us}, ratio={ratio}"
            )
        self.lo_us = lo_us
        self.ratio = ratio
        self._inv_log_r = 1.0 / math.log(ratio)
        self._log_lo = math.log(lo_us)
        self.n_bins = int(math.ceil(math.log(hi_us / lo_us) / math.log(ratio))) + 2
        self._counts = [0] * self.n_bins
        self.count = 0
        self.max_us = 0.0
        self.sum_us = 0.0

    def record(self, x_us: float) -> None:
        """Add one value (µs)."""
        self.count += 1
        self.sum_us += x_us
        if x_us > self.max_us:
            self.max_us = x_us
        if x_us < self.lo_us:
            self._counts[0] += 1
            return
        i = 1 + int((math.log(x_us) - self._log_lo) * self._inv_log_r)
        if i >= self.n_bins:
            i = self.n_bins - 1
        self._counts[i] += 1

    def quantile(self, q: float) -> float:
        """Value (µs) below which a fraction ``q`` of the recorded values lie; 0 when empty."""
        if not 0.0 <= q <= 1.0:
            raise PacingError(f"quantile q must be in [0, 1], got {q}")
        if self.count == 0:
            return 0.0
        target = max(1, math.ceil(q * self.count))
        acc = 0
        for i, c in enumerate(self._counts):
            acc += c
            if acc >= target:
                edge = self.lo_us * self.ratio**i
                return min(edge, self.max_us)
        return self.max_us

    @property
    def mean_us(self) -> float:
        return self.sum_us / self.count if self.count else 0.0

    def reset(self) -> None:
        for i in range(self.n_bins):
            self._counts[i] = 0
        self.count = 0
        self.max_us = 0.0
        self.sum_us = 0.0


class _Window:
    """The figures of one statistics window (lifetime or recent)."""

    def __init__(self) -> None:
        self.lateness = LatencyHistogram()
        self.compute = LatencyHistogram()
        self.misses = 0
        self.max_consecutive = 0

    def reset(self) -> None:
        self.lateness.reset()
        self.compute.reset()
        self.misses = 0
        self.max_consecutive = 0

    def summary(self) -> dict[str, float | int]:
        ticks = self.lateness.count
        return {
            "ticks": ticks,
            "misses": self.misses,
            "miss_rate": self.misses / ticks if ticks else 0.0,
            "lateness_p50_us": self.lateness.quantile(0.5),
            "lateness_p99_us": self.lateness.quantile(0.99),
            "lateness_max_us": self.lateness.max_us,
            "compute_p50_us": self.compute.quantile(0.5),
            "compute_p99_us": self.compute.quantile(0.99),
            "compute_max_us": self.compute.max_us,
            "max_consecutive_misses": self.max_consecutive,
        }


class Pacer:
    """Paces a loop on absolute deadlines (see the module docstring for the exact rule).

    ``clock`` returns wall seconds (monotonic); ``sleep`` sleeps wall seconds; both are
    injectable so tests can script time. ``period_s`` is the loop-time period (e.g. 5e-4 s at the
    2 kHz EMG rate); ``time_scale`` > 1 runs loop time faster than wall time.

    Usage::

        pacer.start()
        while running:
            pacer.wait()     # returns when the next tick is due
            body()
    """

    def __init__(self, period_s: float, clock: Callable[[], float] = time.perf_counter,
                 busy_wait_s: float = 0.0003, time_scale: float = 1.0,
                 sleep: Callable[[float], Any] = time.sleep, max_lag_s: float | None = None) -> None:
        if not (isinstance(period_s, int | float) and math.isfinite(period_s) and period_s > 0):
            raise PacingError(f"period_s must be a finite number > 0 (seconds), got {period_s!r}")
        if not (isinstance(time_scale, int | float) and math.isfinite(time_scale)
                and time_scale > 0):
            raise PacingError(f"time_scale must be a finite number > 0, got {time_scale!r}")
        if not (isinstance(busy_wait_s, int | float) and math.isfinite(busy_wait_s)
                and busy_wait_s >= 0):
            raise PacingError(
                f"busy_wait_s must be a finite number >= 0 (seconds), got {busy_wait_s!r}"
            )
        self.period_s = float(period_s)
        self.time_scale = float(time_scale)
        self.wall_period_s = self.period_s / self.time_scale
        self.busy_wait_s = float(busy_wait_s)
        self._clock = clock
        self._sleep = sleep
        self._t0: float | None = None
        self._n = 0  # index of the next tick to run
        self._tick_start: float | None = None
        self.consecutive_misses = 0
        self._total = _Window()
        self._recent = _Window()
        #: Best effort (accelerated simulation): a loop later than this re-anchors its deadlines
        #: instead of trying to catch up, and counts it in ``reanchors``. None: always catch up.
        self.max_lag_s = max_lag_s
        self.reanchors = 0
        self.t_origin: float | None = None

    # ------------------------------------------------------------------ pacing
    def start(self, t0: float | None = None) -> None:
        """Anchor tick 0 at wall time ``t0`` (default: now)."""
        self._t0 = self._clock() if t0 is None else float(t0)
        self.t_origin = self._t0  # wall time of tick 0, never re-anchored
        self._n = 0
        self._tick_start = None
        self.consecutive_misses = 0

    @property
    def started(self) -> bool:
        return self._t0 is not None

    @property
    def ticks(self) -> int:
        """Ticks released by :meth:`wait` so far."""
        return self._n

    @property
    def t_start(self) -> float:
        if self._t0 is None:
            raise PacingError("the pacer has not been started; call start() first")
        return self._t0

    def deadline(self, n: int) -> float:
        """Wall-clock deadline of tick ``n`` (s, on ``clock``)."""
        return self.t_start + n * self.wall_period_s

    def wait(self) -> float:
        """Block until the next tick is due and return its lateness (wall seconds)."""
        clock = self._clock
        now = clock()
        if self._t0 is None:
            self._t0 = self.t_origin = now
        if self._tick_start is not None:
            compute_us = (now - self._tick_start) * 1e6
            self._total.compute.record(compute_us)
            self._recent.compute.record(compute_us)
        deadline = self._t0 + self._n * self.wall_period_s
        remaining = deadline - now
        if remaining > 0.0:
            if remaining > self.busy_wait_s:
                self._sleep(remaining - self.busy_wait_s)
                now = clock()
            while now < deadline:
                now = clock()
        lateness = now - deadline
        lateness_us = lateness * 1e6
        self._total.lateness.record(lateness_us)
        self._recent.lateness.record(lateness_us)
        if lateness > self.wall_period_s:
            self.consecutive_misses += 1
            self._total.misses += 1
            self._recent.misses += 1
            if self.consecutive_misses > self._total.max_consecutive:
                self._total.max_consecutive = self.consecutive_misses
            if self.consecutive_misses > self._recent.max_consecutive:
                self._recent.max_consecutive = self.consecutive_misses
        else:
            self.consecutive_misses = 0
        if self.max_lag_s is not None and lateness > self.max_lag_s:
            self._t0 += lateness
            self.reanchors += 1
        self._tick_start = now
        self._n += 1
        return lateness

    def behind_s(self) -> float:
        """How far (wall seconds) the next tick's deadline lies in the past (<= 0: not behind)."""
        return self._clock() - self.deadline(self._n)

    # ------------------------------------------------------------------ statistics
    def stats(self) -> dict[str, float | int]:
        """Lifetime figures: ticks, misses, miss_rate, lateness p50/p99/max (µs), compute
        p50/p99/max (µs), max_consecutive_misses, consecutive_misses (current run)."""
        out = self._total.summary()
        out["consecutive_misses"] = self.consecutive_misses
        return out

    def roll_window(self) -> dict[str, float | int]:
        """Figures since the previous call (or start), then start a new window."""
        out = self._recent.summary()
        self._recent.reset()
        return out


_PR_SET_TIMERSLACK = 29


def try_realtime(cpu: int | None = None, priority: int = 10,
                 timer_slack_ns: int | None = 1) -> dict[str, Any]:
    """Ask the OS for real-time treatment of the calling process; report what worked.

    Tries, independently: ``SCHED_FIFO`` at ``priority``, CPU affinity to ``cpu`` (when given),
    and a timer slack of ``timer_slack_ns`` (Linux ``prctl(PR_SET_TIMERSLACK)``; the default 50 µs
    slack is most of a sleep's overshoot). Returns ``{"sched_fifo": bool, "priority": int|None,
    "affinity": list[int]|None, "timer_slack_ns": int|None, "errors": {what: message}}``; the
    caller logs ``errors`` (typically "Operation not permitted" without CAP_SYS_NICE).
    """
    result: dict[str, Any] = {
        "sched_fifo": False,
        "priority": None,
        "affinity": None,
        "timer_slack_ns": None,
        "errors": {},
    }
    errors: dict[str, str] = result["errors"]
    if hasattr(os, "sched_setscheduler"):
        try:
            lo = os.sched_get_priority_min(os.SCHED_FIFO)
            hi = os.sched_get_priority_max(os.SCHED_FIFO)
            prio = min(max(int(priority), lo), hi)
            os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(prio))
            result["sched_fifo"] = True
            result["priority"] = prio
        except OSError as exc:
            errors["sched_fifo"] = f"SCHED_FIFO refused: {exc}"
    else:
        errors["sched_fifo"] = "SCHED_FIFO not available on this platform"
    if cpu is not None:
        if hasattr(os, "sched_setaffinity"):
            try:
                os.sched_setaffinity(0, {int(cpu)})
                result["affinity"] = sorted(os.sched_getaffinity(0))
            except (OSError, ValueError) as exc:
                errors["affinity"] = f"CPU affinity to {cpu} refused: {exc}"
        else:
            errors["affinity"] = "CPU affinity not available on this platform"
    if timer_slack_ns is not None:
        try:
            libc = ctypes.CDLL(ctypes.util.find_library("c") or None, use_errno=True)
            if libc.prctl(_PR_SET_TIMERSLACK, ctypes.c_ulong(int(timer_slack_ns)), 0, 0, 0) == 0:
                result["timer_slack_ns"] = int(timer_slack_ns)
            else:
                errors["timer_slack"] = f"prctl(PR_SET_TIMERSLACK) failed: errno {ctypes.get_errno()}"
        except (OSError, AttributeError) as exc:
            errors["timer_slack"] = f"timer slack not settable: {exc}"
    return result
