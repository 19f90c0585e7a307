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

The online :class:`ConvergenceDetector` costs O(1) amortised per sample (monotonic queues for
the running max and min, in arrays); :func:`analyze` applies exactly the same procedure to a recorded
series. Times in seconds (nondecreasing), angles in radians.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from backend.control._convergence_run import (
    S_CAP,
    S_CONV,
    S_DECL,
    S_HAS_PERIOD,
    S_HAS_RAW,
    S_HOLD,
    S_INDEX,
    S_LIMIT,
    S_NH,
    S_NT,
    S_PERIOD,
    S_RAW,
    S_SIZE,
    S_SOL,
    S_START,
    S_SUM,
    S_UNW,
    S_WH,
    S_WSTART,
    S_XH,
    S_XT,
    run_samples,
)
from core import jit
from core.errors import ConfigurationError
from core.jit import kernel_array

__all__ = [
    "ConvergenceDetector",
    "ConvergenceError",
    "ConvergenceResult",
    "analyze",
]

#: The rings' first capacity (samples; they double when a stretch outgrows them).
_CAP0 = 4096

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
    The state lives in arrays (:func:`run_samples`) so that the compiled kernel
    (``backend.control._kernels.convergence_run``, with :data:`core.jit.ENABLED`) runs
    :meth:`update_many` on it; :meth:`update` runs the Python function on the same state.
    """

    def __init__(
        self,
        band_rad: float = math.radians(10.0),
        hold_s: float = 10.0,
        wrap_period_rad: float | None = math.pi,
    ) -> None:
        self._band, self._hold, self._period = _validate(band_rad, hold_s, wrap_period_rad)
        self._limit = 2.0 * self._band
        # with the kernels off, plain lists: the Python step indexes them far faster than arrays
        self._lists = not jit.ENABLED
        self._st: Any = [0.0] * S_SIZE if self._lists else np.zeros(S_SIZE)
        self._alloc(_CAP0)
        self._kernel: Any = None
        self._one = np.zeros((1, 2))  # update's sample for the compiled step
        self.reset()

    def _alloc(self, cap: int, zeroed: bool = True) -> None:
        # the stretch's times, values; the max and min queues. The criterion reads only slots
        # it has written (the stretch's samples and the queues' live entries), so a ring need
        # not be zeroed: reserve's is not, because zeroing ~1 MB at a trial's start (when the
        # allocator serves it from the heap) touches every page in that one RT pass
        if self._lists:
            self._ring: Any = [[0.0] * cap for _ in range(4)]
        else:
            self._ring = np.zeros((4, cap)) if zeroed else np.empty((4, cap))
        self._st[S_CAP] = float(cap)

    def reserve(self, samples: int) -> None:
        """Make the rings hold a stretch of ``samples`` samples without growing. A caller that
        knows its sample period reserves ``hold_s / dt + 2``, the longest stretch before a
        declaration (the tick's trial: 20 002 at 2 kHz, 10 s), so that no sample pays a growth,
        which copies the rings (at 2 kHz, ~1 MB written at once: a burst of page faults in the RT
        loop). Declarations and results do not depend on the capacity."""
        n = int(samples)
        if n < 1:
            raise ConvergenceError(f"samples must be a whole number >= 1, got {samples!r}")
        cap = int(self._st[S_CAP])
        if cap >= n:
            return
        if self._st[S_INDEX] == 0.0:  # nothing stored yet: a new ring at once
            while cap < n:
                cap *= 2
            self._alloc(cap, zeroed=False)
            return
        while int(self._st[S_CAP]) < n:
            self._grow()

    def _grow(self) -> None:
        """Twice the rings' capacity, the state re-laid (a stretch longer than the rings)."""
        st = self._st
        old = int(st[S_CAP])
        src = self._ring
        self._alloc(2 * old)
        cap = 2 * old
        dst = self._ring
        wh, index = int(st[S_WH]), int(st[S_INDEX])
        if self._lists:
            for k in range(wh, index):
                dst[0][k % cap] = src[0][k % old]
                dst[1][k % cap] = src[1][k % old]
        else:
            # the same copies as the loop above, by index arrays (a ring of tens of thousands of
            # samples costs tens of ms in Python)
            ks = np.arange(wh, index)
            dst[0:2, ks % cap] = src[0:2, ks % old]
        for h, t, row in ((S_XH, S_XT, 2), (S_NH, S_NT, 3)):
            a, b = int(st[h]), int(st[t])
            if self._lists:
                for j in range(a, b):
                    dst[row][j - a] = src[row][j % old]
            else:
                dst[row, : b - a] = src[row, np.arange(a, b) % old]
            st[h] = 0.0
            st[t] = float(b - a)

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
        st = self._st
        cap = st[S_CAP]
        for i in range(S_SIZE):
            st[i] = 0.0
        st[S_CAP] = cap
        st[S_LIMIT] = self._limit
        st[S_HOLD] = self._hold - _HOLD_EPS_S
        st[S_HAS_PERIOD] = 0.0 if self._period is None else 1.0
        st[S_PERIOD] = 0.0 if self._period is None else self._period

    # the state as the deque-based implementation named it (tests, diagnostics)
    @property
    def _index(self) -> int:
        return int(self._st[S_INDEX])

    @property
    def _start(self) -> int:
        return int(self._st[S_START])

    @property
    def _sum(self) -> float:
        return float(self._st[S_SUM])

    @property
    def _last_raw(self) -> float | None:
        return float(self._st[S_RAW]) if self._st[S_HAS_RAW] != 0.0 else None

    @property
    def _last_unwrapped(self) -> float:
        return float(self._st[S_UNW])

    @property
    def _win(self) -> list[tuple[int, float, float]]:
        cap = int(self._st[S_CAP])
        return [(k, float(self._ring[0][k % cap]), float(self._ring[1][k % cap]))
                for k in range(int(self._st[S_WH]), int(self._st[S_INDEX]))]

    @property
    def _maxq(self) -> list[tuple[int, float]]:
        return self._queue(S_XH, S_XT, self._ring[2])

    @property
    def _minq(self) -> list[tuple[int, float]]:
        return self._queue(S_NH, S_NT, self._ring[3])

    def _queue(self, h: int, t: int, q: np.ndarray) -> list[tuple[int, float]]:
        cap = int(self._st[S_CAP])
        out = []
        for j in range(int(self._st[h]), int(self._st[t])):
            k = int(q[j % cap])
            out.append((k, float(self._ring[1][k % cap])))
        return out

    @property
    def converged(self) -> bool:
        return self._st[S_CONV] != 0.0

    @property
    def declared_at_s(self) -> float | None:
        return float(self._st[S_DECL]) if self._st[S_CONV] != 0.0 else None

    @property
    def window_start_s(self) -> float | None:
        return float(self._st[S_WSTART]) if self._st[S_CONV] != 0.0 else None

    @property
    def solution_rad(self) -> float | None:
        return float(self._st[S_SOL]) if self._st[S_CONV] != 0.0 else None

    @property
    def settled_since_s(self) -> float | None:
        """Start time of the current settled stretch (before declaration), or None."""
        st = self._st
        wh = int(st[S_WH])
        return float(self._ring[0][wh % int(st[S_CAP])]) if wh < int(st[S_INDEX]) else None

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
        if self._st[S_CONV] != 0.0:
            return True
        if jit.ENABLED and not self._lists:
            one = self._one
            one[0, 0] = t_s
            one[0, 1] = theta_hat_rad
            self.update_rows(one, 0, 1, 0, 1)
        else:
            while run_samples(self._st, self._ring, ((t_s, theta_hat_rad),), 0, 1, 0, 1) < -1:
                self._grow()
        return self._st[S_CONV] != 0.0

    def update_many(self, t_s: Any, theta_hat_rad: Any) -> int:
        """:meth:`update` on each sample in turn (the same state and result); returns the index
        of the sample at which convergence was declared, -1 when it was not (or was before).
        ``t_s`` and ``theta_hat_rad``: sequences of floats or 1-D arrays of the same length."""
        if self._st[S_CONV] != 0.0:
            return -1
        if jit.ENABLED and not self._lists:
            x: Any = np.empty((len(theta_hat_rad), 2))
            x[:, 0] = t_s
            x[:, 1] = theta_hat_rad
        else:
            x = list(zip(t_s, theta_hat_rad, strict=True))
        return self.update_rows(x, 0, len(x), 0, 1)

    def update_rows(self, rows: Any, i0: int, n: int, col_t: int, col_theta: int, owned: bool = False) -> int:
        """:meth:`update_many` on ``rows[i0:n, col_t]`` (times) and ``rows[i0:n, col_theta]``
        (θ̂), e.g. the tick's telemetry rows, without copying them; compiled with
        :data:`core.jit.ENABLED` (at construction and now; ``rows`` then a C-contiguous float64
        array; with the kernels off at construction the state is in lists and Python runs it). Returns the row
        index of the declaration, -1 when there was none (or one before). ``owned``: ``rows`` is
        known to be a C-contiguous writeable float64 array (the tick's), not checked again."""
        if self._st[S_CONV] != 0.0:
            return -1
        fn = run_samples
        if jit.ENABLED and not self._lists:
            fn = self._kernel
            if fn is None:
                from backend.control import _kernels

                fn = self._kernel = _kernels.convergence_run
            if not owned:
                rows = kernel_array(rows)
        st, ring = self._st, self._ring
        while True:
            r = fn(st, ring, rows, i0, n, col_t, col_theta)
            if r >= -1:
                return int(r)
            i0 = -2 - r
            self._grow()
            ring = self._ring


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
    det.update_many(np.ascontiguousarray(t), np.ascontiguousarray(th))  # stops at the declaration
    return det.result()
