"""The muscle performance ``J = W_m · mean(M over one revolution)`` and its output filter.

Paper: ``J(t) = (t_s / t_rev) · Σ_{last t_rev/t_s samples} W_m·M``, the mean of the
weighted activations over one revolution of the cursor, then a 2nd-order filter before the ESC
(default here: Butterworth low-pass at 1 Hz, started at the steady state of the first J).

Implementation: a ring buffer of the last ``N = round(t_rev_s · fs_hz)`` activation vectors and
per-muscle running sums, so one sample costs O(1). The sums are recomputed from the buffer every
``N`` samples, so rounding errors cannot accumulate over a trial. Keeping activations (not weighted
sums) lets :meth:`Objective.set_weights` act at the very next sample: ``J = w · sums / count``.
Until ``N`` samples have been seen, J is the mean over the samples seen so far
(``window_full`` is False).

A sample whose activations are not all finite is not entered into the window; ``J`` and ``J_f``
are NaN for it (the ESC holds on NaN) and the state is unchanged.

Units: J has the units of the activations (volts, or fraction of MVC) times the weights.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence

import numpy as np

from backend.control.filters import SosFilter, butter_sos
from core import jit
from core.constants import MUSCLES, PRIORITY_GAINS
from core.errors import InputError

__all__ = [
    "Objective",
    "ObjectiveError",
    "WeightsError",
    "validate_weights",
    "weights_from_priorities",
]

_N_MUSCLES = len(MUSCLES)


class ObjectiveError(InputError, ValueError):
    """Bad objective parameters (rate, revolution time, output filter) or input shape."""


class WeightsError(ObjectiveError):
    """Bad muscle weights or priorities."""


def validate_weights(w: object) -> np.ndarray:
    """Return ``w`` as a float array of 4 weights, one per muscle in :data:`MUSCLES` order.

    Accepted: exactly 4 finite numbers >= 0, not all zero. Anything else raises :class:`WeightsError`.
    """
    if isinstance(w, str | bytes | Mapping):
        raise WeightsError(
            f"weights must be {_N_MUSCLES} numbers (order: {', '.join(MUSCLES)}), got {w!r}; "
            "use weights_from_priorities for names"
        )
    try:
        arr = np.array(w, dtype=np.float64)
    except (TypeError, ValueError):
        raise WeightsError(
            f"weights must be {_N_MUSCLES} numbers (order: {', '.join(MUSCLES)}), got {w!r}"
        ) from None
    if arr.shape != (_N_MUSCLES,):
        raise WeightsError(
            f"weights must be exactly {_N_MUSCLES} numbers (order: {', '.join(MUSCLES)}), "
            f"got shape {arr.shape}"
        )
    if not np.all(np.isfinite(arr)):
        raise WeightsError(f"weights must be finite, got {arr.tolist()}")
    if np.any(arr < 0.0):
        raise WeightsError(f"weights must be >= 0, got {arr.tolist()}")
    if not np.any(arr > 0.0):
        raise WeightsError("weights must not all be zero: at least one muscle needs a weight > 0")
    return arr


def _muscle_key(name: object) -> str:
    if not isinstance(name, str):
        raise WeightsError(
            f"muscle names must be strings, got {name!r}; accepted: {', '.join(MUSCLES)}"
        )
    key = name.strip().lower().replace(" ", "_").replace("-", "_")
    if key not in MUSCLES:
        raise WeightsError(f"unknown muscle {name!r}; accepted: {', '.join(MUSCLES)}")
    return key


def _priority_gain(value: object, where: str) -> float:
    if isinstance(value, str):
        key = value.strip().lower()
        if key not in PRIORITY_GAINS:
            accepted = ", ".join(f"{k} ({g:g})" for k, g in PRIORITY_GAINS.items())
            raise WeightsError(
                f"unknown priority {value!r} for {where}; accepted: {accepted} or a number >= 0"
            )
        return PRIORITY_GAINS[key]
    if isinstance(value, bool) or not isinstance(value, int | float | np.integer | np.floating):
        accepted = ", ".join(PRIORITY_GAINS)
        raise WeightsError(
            f"priority for {where} must be one of {accepted} or a number >= 0, got {value!r}"
        )
    return float(value)


def weights_from_priorities(p: Mapping[str, str | float] | Sequence[str | float]) -> np.ndarray:
    """Weights from therapist priorities: low / medium / high = 1 / 3 / 5 (:data:`PRIORITY_GAINS`).

    ``p`` is either a mapping ``muscle -> priority`` covering all four :data:`MUSCLES` (names are
    case-insensitive; spaces or hyphens may stand for underscores), or a sequence of four
    priorities in :data:`MUSCLES` order. A priority is a name or a number >= 0.
    """
    if isinstance(p, Mapping):
        gains: dict[str, float] = {}
        for name, value in p.items():
            key = _muscle_key(name)
            if key in gains:
                raise WeightsError(f"muscle {key!r} is given twice")
            gains[key] = _priority_gain(value, key)
        missing = [m for m in MUSCLES if m not in gains]
        if missing:
            raise WeightsError(
                f"priorities missing for {', '.join(missing)}; all of {', '.join(MUSCLES)} are needed"
            )
        return validate_weights([gains[m] for m in MUSCLES])
    if isinstance(p, str | bytes) or not isinstance(p, Sequence | np.ndarray):
        raise WeightsError(
            f"priorities must be a mapping muscle -> priority or a sequence of {_N_MUSCLES} priorities, got {p!r}"
        )
    items = list(p)
    if len(items) != _N_MUSCLES:
        raise WeightsError(
            f"priorities must be {_N_MUSCLES} values (order: {', '.join(MUSCLES)}), got {len(items)}"
        )
    return validate_weights([_priority_gain(v, m) for v, m in zip(items, MUSCLES, strict=True)])


class Objective:
    """Streaming ``J`` over one revolution plus the output filter.

    ``weights``: 4 values (see :func:`validate_weights`); ``fs_hz``: sample rate (Hz);
    ``t_rev_s``: revolution period (s), the window is ``N = round(t_rev_s · fs_hz)`` samples;
    ``output_cutoff_hz`` / ``output_order``: the Butterworth low-pass on J (``None`` cutoff: no
    filter, ``J_f = J``).
    """

    def __init__(
        self,
        weights: object,
        fs_hz: float = 2000.0,
        t_rev_s: float = 2.0,
        output_cutoff_hz: float | None = 1.0,
        output_order: int = 2,
    ) -> None:
        self._w = validate_weights(weights)
        self._wl: list[float] = self._w.tolist()
        for name, value in (("fs_hz", fs_hz), ("t_rev_s", t_rev_s)):
            if isinstance(value, bool) or not isinstance(
                value, int | float | np.integer | np.floating
            ):
                raise ObjectiveError(f"{name} must be a number > 0, got {value!r}")
            if not math.isfinite(float(value)) or float(value) <= 0.0:
                raise ObjectiveError(f"{name} must be finite and > 0, got {value!r}")
        self._fs = float(fs_hz)
        self._t_rev = float(t_rev_s)
        n = round(self._t_rev * self._fs)
        if n < 1:
            raise ObjectiveError(
                f"t_rev_s = {t_rev_s!r} s at fs_hz = {fs_hz!r} Hz gives a window of {n} samples; "
                "it must be at least 1 sample"
            )
        self._n = int(n)
        self._filter: SosFilter | None = None
        if output_cutoff_hz is not None:
            self._filter = SosFilter(
                butter_sos(output_order, output_cutoff_hz, "lowpass", self._fs), 1
            )
        self._buf = np.zeros((self._n, _N_MUSCLES))
        self._sums: list[float] = [0.0] * _N_MUSCLES
        self._count = 0
        self._pos = 0

    # ------------------------------------------------------------------ properties
    @property
    def weights(self) -> np.ndarray:
        """W_m in force (a copy)."""
        return self._w.copy()

    @property
    def window_samples(self) -> int:
        """N, the window length in samples."""
        return self._n

    @property
    def window_full(self) -> bool:
        """True once N samples have entered the window."""
        return self._count >= self._n

    @property
    def count(self) -> int:
        """Samples currently in the window (<= N)."""
        return self._count

    @property
    def mean_activations(self) -> np.ndarray:
        """mean(M) over the current window, per muscle (zeros before the first sample)."""
        if self._count == 0:
            return np.zeros(_N_MUSCLES)
        return np.array(self._sums) / self._count

    def set_weights(self, w: object) -> None:
        """Change W_m; the next J uses it over the whole current window."""
        arr = validate_weights(w)
        self._w = arr
        self._wl = arr.tolist()

    def reset(self) -> None:
        """Empty the window and re-arm the output filter's start-up at the next J."""
        self._buf.fill(0.0)
        self._sums = [0.0] * _N_MUSCLES
        self._count = 0
        self._pos = 0
        if self._filter is not None:
            self._filter.reset()

    def _refresh(self) -> None:
        # Exact recomputation from the stored activations removes the running sums' rounding.
        self._sums = self._buf.sum(axis=0).tolist()

    # ------------------------------------------------------------------ per sample
    def step(self, m: np.ndarray | Sequence[float]) -> tuple[float, float]:
        """Activations of the 4 muscles ``(4,)`` (an array or 4 floats) -> ``(J, J_filtered)``."""
        x0, x1, x2, x3 = m.tolist() if isinstance(m, np.ndarray) else m
        if not math.isfinite(x0 + x1 + x2 + x3):
            return math.nan, math.nan
        row = self._buf[self._pos]
        o0, o1, o2, o3 = row.tolist()
        row[0] = x0
        row[1] = x1
        row[2] = x2
        row[3] = x3
        s = self._sums
        s[0] += x0 - o0
        s[1] += x1 - o1
        s[2] += x2 - o2
        s[3] += x3 - o3
        if self._count < self._n:
            self._count += 1
        self._pos += 1
        if self._pos == self._n:
            # Once per window: recompute the sums from the buffer (no drift).
            self._pos = 0
            self._refresh()
            s = self._sums
        w = self._wl
        j = (w[0] * s[0] + w[1] * s[1] + w[2] * s[2] + w[3] * s[3]) / self._count
        jf = j if self._filter is None else self._filter.step_scalar(j)
        return j, jf

    # ------------------------------------------------------------------ blocks
    def _window_block(self, m: np.ndarray) -> np.ndarray:
        """J for finite rows ``m`` (L, 4), updating the window; vectorised with cumulative sums."""
        n = self._n
        out = np.empty(m.shape[0])
        done = 0
        while done < m.shape[0]:
            # Sub-blocks end where the ring wraps, which is where the per-sample path refreshes
            # the sums; so both paths refresh at the same samples.
            pos = self._pos
            length = min(m.shape[0] - done, n - pos)
            part = m[done : done + length]
            slot = self._buf[pos : pos + length]
            # Slots not yet written hold zeros, so "old" is right before the window has filled.
            sums = np.cumsum(part - slot, axis=0)
            slot[...] = part
            sums += self._sums
            weighted = sums @ self._w
            if self._count >= n:
                out[done : done + length] = weighted / n
            else:
                counts = np.minimum(np.arange(self._count + 1, self._count + length + 1), n)
                out[done : done + length] = weighted / counts
                self._count = int(counts[-1])
            self._sums = sums[-1].tolist()
            self._pos = pos + length
            if self._pos == n:
                self._pos = 0
                self._refresh()
                # The per-sample path returns J from the refreshed sums at a refresh sample.
                out[done + length - 1] = (np.array(self._sums) @ self._w) / self._count
            done += length
        return out

    def process(self, m: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Activations ``(n, 4)`` -> ``(J (n,), J_f (n,))``; same result as ``n`` calls of :meth:`step`."""
        arr = np.asarray(m, dtype=np.float64)
        if arr.ndim != 2 or arr.shape[1] != _N_MUSCLES:
            raise ObjectiveError(f"m must have shape (n, {_N_MUSCLES}), got {arr.shape}")
        if arr.shape[0] == 0:
            return np.empty(0), np.empty(0)
        if jit.ENABLED:
            return self._process_compiled(jit.kernel_array(arr))
        finite = np.isfinite(arr).all(axis=1)
        if finite.all():
            j = self._window_block(arr)
            jf = j if self._filter is None else self._filter.process(j)
            return j, jf
        j = np.full(arr.shape[0], math.nan)
        jf = np.full(arr.shape[0], math.nan)
        if finite.any():
            jv = self._window_block(arr[finite])
            j[finite] = jv
            jf[finite] = jv if self._filter is None else self._filter.process(jv)
        return j, jf

    def _process_compiled(self, arr: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """:meth:`process` through ``backend.control._block_kernels.objective_block``: the same
        operations as :meth:`step`, sample by sample, so bit-identical to ``n`` calls of it (the
        vectorised path above differs from both by rounding). The samples the kernel does not run
        (the one that closes the window and refreshes the sums; the output filter's first input,
        which sets its steady state) go through :meth:`step`."""
        global _KN
        kn = _KN
        if kn is None:
            from backend.control import _block_kernels as kn

            _KN = kn
        n = arr.shape[0]
        j = np.empty(n)
        jf = np.empty(n)
        flt = self._filter
        i = 0
        while i < n and flt is not None and not flt._initialised:
            j[i], jf[i] = self.step(arr[i])  # the filter starts at the first finite J's steady state
            i += 1
        if i == n:
            return j, jf
        nsec = flt._n_sections if flt is not None else 0
        if nsec > kn.O_MAX_SECTIONS:  # a longer output filter than the kernel's slots: the loop
            for k in range(i, n):
                j[k], jf[k] = self.step(arr[k])
            return j, jf
        if flt is not None and not flt._list_live:
            flt._sync_to_list()
        st = np.zeros(kn.O_SIZE)
        st[kn.O_NWIN] = self._n
        if flt is not None:
            st[kn.O_HAS_FILTER] = 1.0
            st[kn.O_NSEC] = nsec
            st[kn.O_COEF:kn.O_COEF + 5 * nsec] = [c for sec in flt._coefs for c in sec]
        z = slice(kn.O_Z, kn.O_Z + 2 * nsec)
        while True:
            st[kn.O_SUMS:kn.O_SUMS + 4] = self._sums
            st[kn.O_COUNT] = self._count
            st[kn.O_POS] = self._pos
            st[kn.O_W:kn.O_W + 4] = self._wl
            if flt is not None:
                st[z] = flt._z
            i = kn.objective_block(st, self._buf, arr, j, jf, i)
            self._sums = st[kn.O_SUMS:kn.O_SUMS + 4].tolist()
            self._count = int(st[kn.O_COUNT])
            self._pos = int(st[kn.O_POS])
            if flt is not None:
                flt._z[:] = st[z].tolist()
            if i == n:
                return j, jf
            j[i], jf[i] = self.step(arr[i])  # the window closes: the exact refresh of its sums
            i += 1
            if i == n:
                return j, jf


_KN = None  # backend.control._block_kernels, imported on the first compiled block
