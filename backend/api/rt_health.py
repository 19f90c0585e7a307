"""RT health over a recent window, from the RT process's cumulative counters.

The RT process publishes ``ticks`` and ``misses`` counted since it started (and ``recent_*``
figures for its last ~0.5 s publication interval). Counted since start-up, the few deadline
misses of the first seconds (imports, first allocations) keep the miss rate above zero for
hours and the console's RT health red while the loop is healthy. :class:`MissWindow` keeps the
cumulative counters it is shown, with their time, and reports the differences over the last
``window_s`` seconds instead.
"""

from __future__ import annotations

import math
from collections import deque
from typing import Any

WINDOW_S = 60.0


class MissWindow:
    """Deadline misses and ticks over the last ``window_s`` seconds (monotonic time in s)."""

    def __init__(self, window_s: float = WINDOW_S) -> None:
        if not (math.isfinite(window_s) and window_s > 0):
            raise ValueError(f"window_s must be a finite time > 0 s, got {window_s!r}")
        self.window_s = float(window_s)
        # (t_s, ticks, misses, recent lateness p99 in µs or None)
        self._samples: deque[tuple[float, int, int, float | None]] = deque()

    def reset(self) -> None:
        self._samples.clear()

    def update(self, now_s: float, timing: dict[str, Any]) -> dict[str, Any]:
        """``timing`` with ``window_s``, ``window_ticks``, ``window_misses``, ``window_miss_rate``
        (misses per tick, None before two samples) and ``window_lateness_p99_us`` (the largest
        per-interval p99 seen in the window) added."""
        out = dict(timing)
        ticks, misses = timing.get("ticks"), timing.get("misses")
        if not isinstance(ticks, int | float) or not isinstance(misses, int | float):
            out.update(window_s=self.window_s, window_ticks=None, window_misses=None,
                       window_miss_rate=None, window_lateness_p99_us=None)
            return out
        if self._samples and ticks < self._samples[-1][1]:
            self._samples.clear()  # the RT process restarted: its counters began again
        p99 = timing.get("recent_lateness_p99_us")
        p99 = float(p99) if isinstance(p99, int | float) and math.isfinite(p99) else None
        self._samples.append((now_s, int(ticks), int(misses), p99))
        while len(self._samples) > 2 and self._samples[1][0] <= now_s - self.window_s:
            self._samples.popleft()
        t0, ticks0, misses0, _ = self._samples[0]
        d_ticks, d_misses = int(ticks) - ticks0, int(misses) - misses0
        lat = [s[3] for s in self._samples if s[3] is not None]
        out.update(
            window_s=min(self.window_s, now_s - t0) if len(self._samples) > 1 else 0.0,
            window_ticks=d_ticks, window_misses=d_misses,
            window_miss_rate=d_misses / d_ticks if d_ticks > 0 else None,
            window_lateness_p99_us=max(lat) if lat else None)
        return out
