"""Streaming Butterworth filters in second-order sections (SOS), per-channel state.

Design: :func:`butter_sos` is ``scipy.signal.butter(..., output='sos', fs=...)`` (computed by
:func:`core.butterworth.butter_sos`, bit-identical and without importing ``scipy.signal``, whose
import costs more than a second of start-up) with band-edge validation (an edge at or above fs/2 is a :class:`FilterDesignError` naming the limit; an edge
above 0.45·fs gives a :class:`FilterWarning`, because the bilinear transform squeezes the response
there and the filter no longer does what its nominal cutoff says).

Running: :class:`SosFilter` holds the state of one SOS cascade for ``n_channels`` independent
channels and filters either blocks (:meth:`SosFilter.process`, ``(n,)`` or ``(n, n_channels)``)
or single samples (:meth:`SosFilter.step`, the real-time path). Both keep the same state, so any
mix of blocks and samples, in chunks of any size, gives the whole-signal output (to rounding).
Each section is a transposed direct form II biquad, the form ``scipy.signal.sosfilt`` uses, so the
state means the same thing on both paths.

Start-up: unless :meth:`SosFilter.reset` was given ``x0``, the first input sample initialises the
state at the steady state of a constant input equal to that sample (``sosfilt_zi`` scaled per
channel, :func:`core.butterworth.sosfilt_zi`), so a signal that starts at a non-zero level
produces no start-up transient.

Units are whatever the input is in; frequencies in Hz. Non-finite input propagates into the
state (and stays there until :meth:`SosFilter.reset`); screen it upstream.
"""

from __future__ import annotations

import math
import warnings
from collections import OrderedDict
from collections.abc import Sequence

import numpy as np

from core import butterworth
from core.errors import ConfigurationError

__all__ = [
    "FilterDesignError",
    "FilterWarning",
    "NYQUIST_WARN_FRACTION",
    "SosFilter",
    "butter_sos",
]

#: Band edges above this fraction of the sample rate draw a :class:`FilterWarning`.
NYQUIST_WARN_FRACTION: float = 0.45

#: Blocks up to this many samples run through precomputed state-space matrices (a few small
#: matrix products, ~20x cheaper than a ``sosfilt`` call on a Trigno frame of 27 samples);
#: longer blocks go to ``scipy.signal.sosfilt`` (imported then, on the first such block).
_MATRIX_MAX_N = 64
#: How many block lengths keep their matrices (the stream normally uses one or two).
_MATRIX_CACHE_SIZE = 8

_BTYPES: dict[str, str] = {
    "lowpass": "lowpass",
    "low": "lowpass",
    "highpass": "highpass",
    "high": "highpass",
    "bandpass": "bandpass",
    "band": "bandpass",
    "bandstop": "bandstop",
    "stop": "bandstop",
}


class FilterDesignError(ConfigurationError, ValueError):
    """Bad filter parameters (order, band edges, sample rate, SOS array) or input shape."""


class FilterWarning(UserWarning):
    """A filter was designed with an edge close to the Nyquist limit (above 0.45·fs)."""


def _finite_float(value: object, name: str) -> float:
    try:
        out = float(value)  # type: ignore[arg-type]
    except (TypeError, ValueError):
        raise FilterDesignError(f"{name} must be a finite number, got {value!r}") from None
    if not math.isfinite(out):
        raise FilterDesignError(f"{name} must be a finite number, got {value!r}")
    return out


def butter_sos(
    order: int,
    cutoff_hz: float | tuple[float, float],
    btype: str,
    fs_hz: float,
) -> np.ndarray:
    """Design a digital Butterworth filter as second-order sections.

    ``order`` is the prototype order (a band-pass/-stop of order n has 2n poles, i.e. n sections);
    ``cutoff_hz`` a scalar for ``"lowpass"``/``"highpass"`` or ``(low, high)`` for
    ``"bandpass"``/``"bandstop"`` (the -3 dB edges, Hz); ``fs_hz`` the sample rate (Hz).
    Returns the ``(n_sections, 6)`` SOS array ``[b0, b1, b2, 1, a1, a2]`` per row.

    Raises :class:`FilterDesignError` for a bad order, rate or type, an edge <= 0, an edge at or
    above fs/2 (the message names fs/2), or band edges not increasing; warns with
    :class:`FilterWarning` for an edge above ``NYQUIST_WARN_FRACTION``·fs.
    """
    if isinstance(order, bool) or not isinstance(order, int | np.integer) or not 1 <= order <= 20:
        raise FilterDesignError(f"order must be an integer from 1 to 20, got {order!r}")
    fs = _finite_float(fs_hz, "fs_hz")
    if fs <= 0.0:
        raise FilterDesignError(f"fs_hz must be > 0 Hz, got {fs_hz!r}")
    if not isinstance(btype, str) or btype.lower() not in _BTYPES:
        raise FilterDesignError(
            f"btype must be one of {sorted(set(_BTYPES.values()))}, got {btype!r}"
        )
    kind = _BTYPES[btype.lower()]
    nyquist = fs / 2.0
    if kind in ("lowpass", "highpass"):
        if isinstance(cutoff_hz, str) or np.ndim(cutoff_hz) != 0:
            raise FilterDesignError(
                f"cutoff_hz for a {kind} must be one frequency in Hz, got {cutoff_hz!r}"
            )
        edges = [_finite_float(cutoff_hz, "cutoff_hz")]
    else:
        if isinstance(cutoff_hz, str) or np.ndim(cutoff_hz) != 1 or len(cutoff_hz) != 2:  # type: ignore[arg-type]
            raise FilterDesignError(
                f"cutoff_hz for a {kind} must be (low_hz, high_hz), got {cutoff_hz!r}"
            )
        edges = [_finite_float(e, "cutoff_hz") for e in cutoff_hz]  # type: ignore[union-attr]
    for edge in edges:
        if edge <= 0.0:
            raise FilterDesignError(
                f"cutoff_hz edge {edge:g} Hz must be > 0; accepted: 0 < edge < fs/2 = {nyquist:g} Hz"
            )
        if edge >= nyquist:
            raise FilterDesignError(
                f"cutoff_hz edge {edge:g} Hz is at or above the Nyquist limit fs/2 = {nyquist:g} Hz "
                f"(fs_hz = {fs:g} Hz); accepted: 0 < edge < {nyquist:g} Hz"
            )
    if len(edges) == 2 and not edges[0] < edges[1]:
        raise FilterDesignError(
            f"cutoff_hz band edges must be increasing (low < high), got {tuple(edges)}"
        )
    for edge in edges:
        if edge > NYQUIST_WARN_FRACTION * fs:
            warnings.warn(
                f"cutoff_hz edge {edge:g} Hz is above {NYQUIST_WARN_FRACTION:g}·fs = "
                f"{NYQUIST_WARN_FRACTION * fs:g} Hz (fs_hz = {fs:g} Hz): the response near the "
                "Nyquist limit is strongly warped",
                FilterWarning,
                stacklevel=2,
            )
    key = (int(order), tuple(edges), kind, fs)
    sos = _DESIGNS.get(key)
    if sos is None:
        # A design costs ~0.3-1.1 ms; a trial start in the RT loop designs the objective's output
        # filter: after the first time (the RT process warms the trial paths) it is a lookup.
        wn: float | list[float] = edges[0] if len(edges) == 1 else edges
        sos = np.ascontiguousarray(butterworth.butter_sos(int(order), wn, kind, fs),
                                   dtype=np.float64)
        if len(_DESIGNS) < 256:
            _DESIGNS[key] = sos
    return sos.copy()


#: Designs already made (validated arguments → SOS), so repeating one costs a copy.
_DESIGNS: dict[tuple[int, tuple[float, ...], str, float], np.ndarray] = {}


def _cascade_step(
    coefs: tuple[tuple[float, float, float, float, float], ...],
    state: np.ndarray,
    x: np.ndarray,
) -> tuple[np.ndarray, np.ndarray]:
    """One TDF-II step of the cascade, vectorised over columns: state (2·ns, K), x (K,)."""
    new = np.empty_like(state)
    xc = x
    for s, (b0, b1, b2, a1, a2) in enumerate(coefs):
        y = b0 * xc + state[2 * s]
        new[2 * s] = b1 * xc - a1 * y + state[2 * s + 1]
        new[2 * s + 1] = b2 * xc - a2 * y
        xc = y
    return xc, new


class SosFilter:
    """State of one SOS cascade applied to ``n_channels`` independent channels.

    ``sos`` is an ``(n_sections, 6)`` array as returned by :func:`butter_sos` (rows
    ``[b0, b1, b2, a0, a1, a2]``; rows with ``a0 != 1`` are normalised).
    """

    def __init__(self, sos: np.ndarray, n_channels: int = 1) -> None:
        arr = np.array(sos, dtype=np.float64)
        if arr.ndim != 2 or arr.shape[1] != 6 or arr.shape[0] < 1:
            raise FilterDesignError(
                f"sos must be an (n_sections >= 1, 6) array, got shape {arr.shape}"
            )
        if not np.all(np.isfinite(arr)):
            raise FilterDesignError("sos must contain only finite coefficients")
        if np.any(arr[:, 3] == 0.0):
            raise FilterDesignError("sos rows must have a0 != 0 (column 3)")
        arr = arr / arr[:, 3:4]
        if (
            isinstance(n_channels, bool)
            or not isinstance(n_channels, int | np.integer)
            or n_channels < 1
        ):
            raise FilterDesignError(f"n_channels must be an integer >= 1, got {n_channels!r}")
        self._sos = np.ascontiguousarray(arr)
        self._n_sections = int(arr.shape[0])
        self._n_channels = int(n_channels)
        self._coefs: tuple[tuple[float, float, float, float, float], ...] = tuple(
            (float(r[0]), float(r[1]), float(r[2]), float(r[4]), float(r[5])) for r in arr
        )
        # Steady state of every section for a constant unit input; scaled by x0 per channel.
        self._zi_unit = np.asarray(butterworth.sosfilt_zi(self._sos), dtype=np.float64)
        m = 2 * self._n_sections
        basis = np.zeros((m, m + 1))
        basis[:, :m] = np.eye(m)
        drive = np.zeros(m + 1)
        drive[m] = 1.0
        y_row, next_state = _cascade_step(self._coefs, basis, drive)
        self._a = np.ascontiguousarray(next_state[:, :m])
        self._b = np.ascontiguousarray(next_state[:, m])
        self._c = np.ascontiguousarray(y_row[:m])
        self._d = float(y_row[m])
        self._blocks: OrderedDict[int, tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]] = (
            OrderedDict()
        )
        self._zi = np.zeros((self._n_sections, 2, self._n_channels))
        self._z: list[float] = [0.0] * (m * self._n_channels)
        self._list_live = False
        self._initialised = False

    # ------------------------------------------------------------------ properties
    @property
    def sos(self) -> np.ndarray:
        """The (normalised) SOS coefficients, ``(n_sections, 6)`` (a copy)."""
        return self._sos.copy()

    @property
    def n_channels(self) -> int:
        return self._n_channels

    @property
    def n_sections(self) -> int:
        return self._n_sections

    @property
    def initialised(self) -> bool:
        """False until the first input (or ``reset(x0)``) has set the state."""
        return self._initialised

    @property
    def state(self) -> np.ndarray:
        """Current TDF-II state, ``(n_sections, 2, n_channels)`` (``sosfilt``'s ``zi`` layout), a copy."""
        self._sync_to_array()
        return self._zi.copy()

    # ------------------------------------------------------------------ state handling
    def reset(self, x0: np.ndarray | float | None = None) -> None:
        """Clear the state.

        ``x0`` None: the next input sample initialises the state at its own steady state.
        ``x0`` given (scalar, or ``(n_channels,)``): the state is set now to the steady state
        for a constant input ``x0``.
        """
        self._list_live = False
        if x0 is None:
            self._zi = np.zeros((self._n_sections, 2, self._n_channels))
            self._initialised = False
            return
        try:
            level = np.broadcast_to(np.asarray(x0, dtype=np.float64), (self._n_channels,))
        except (TypeError, ValueError):
            raise FilterDesignError(
                f"x0 must be a number or {self._n_channels} numbers (one per channel), got {x0!r}"
            ) from None
        if not np.all(np.isfinite(level)):
            raise FilterDesignError(f"x0 must be finite, got {x0!r}")
        self._set_steady(level)

    def _set_steady(self, level: np.ndarray) -> None:
        self._zi = np.ascontiguousarray(self._zi_unit[:, :, None] * level[None, None, :])
        self._list_live = False
        self._initialised = True

    def _sync_to_array(self) -> None:
        if self._list_live:
            zi = np.array(self._z).reshape(self._n_channels, self._n_sections, 2)
            self._zi = np.ascontiguousarray(zi.transpose(1, 2, 0))
            self._list_live = False

    def _sync_to_list(self) -> None:
        # List layout: channel-major, then section, then (z1, z2): the order step_values walks.
        self._z = self._zi.transpose(2, 0, 1).ravel().tolist()
        self._list_live = True

    # ------------------------------------------------------------------ block path
    def _block_mats(self, n: int) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        mats = self._blocks.get(n)
        if mats is not None:
            return mats
        a, b, c, d = self._a, self._b, self._c, self._d
        m = a.shape[0]
        obs = np.empty((n, m))  # obs[k] = C A^k: the state's contribution to output k
        row = c.copy()
        for k in range(n):
            obs[k] = row
            row = row @ a
        impulse = np.empty(n)  # h[0] = D, h[k] = C A^(k-1) B
        impulse[0] = d
        if n > 1:
            impulse[1:] = obs[: n - 1] @ b
        lag = np.subtract.outer(np.arange(n), np.arange(n))
        toeplitz = np.where(lag >= 0, impulse[np.clip(lag, 0, None)], 0.0)
        ctl = np.empty((m, n))  # ctl[:, j] = A^(n-1-j) B: input j's contribution to the final state
        col = b.copy()
        for j in range(n - 1, -1, -1):
            ctl[:, j] = col
            col = a @ col
        a_n = np.linalg.matrix_power(a, n)
        mats = (
            np.ascontiguousarray(toeplitz),
            np.ascontiguousarray(obs),
            np.ascontiguousarray(a_n),
            np.ascontiguousarray(ctl),
        )
        self._blocks[n] = mats
        if len(self._blocks) > _MATRIX_CACHE_SIZE:
            self._blocks.popitem(last=False)
        return mats

    def process(self, x: np.ndarray) -> np.ndarray:
        """Filter a block: ``(n,)`` (single channel) or ``(n, n_channels)``; returns the same shape.

        The first call initialises at ``x[0]`` unless :meth:`reset` set a level.
        """
        arr = np.asarray(x, dtype=np.float64)
        if arr.ndim == 1:
            if self._n_channels != 1:
                raise FilterDesignError(
                    f"x must have shape (n, {self._n_channels}) for this {self._n_channels}-channel "
                    f"filter, got {arr.shape}"
                )
            block = arr[:, None]
        elif arr.ndim == 2 and arr.shape[1] == self._n_channels:
            block = arr
        else:
            raise FilterDesignError(
                f"x must have shape (n, {self._n_channels})"
                + (" or (n,)" if self._n_channels == 1 else "")
                + f", got {arr.shape}"
            )
        n = block.shape[0]
        if n == 0:
            return np.empty(arr.shape)
        if not self._initialised:
            self._set_steady(block[0])
        self._sync_to_array()
        if n <= _MATRIX_MAX_N:
            toeplitz, obs, a_n, ctl = self._block_mats(n)
            state = self._zi.reshape(2 * self._n_sections, self._n_channels)
            out = toeplitz @ block + obs @ state
            self._zi = (a_n @ state + ctl @ block).reshape(self._zi.shape)
        else:
            from scipy import signal  # long blocks only (offline use): not at start-up

            out, zf = signal.sosfilt(self._sos, block, axis=0, zi=self._zi)
            self._zi = np.ascontiguousarray(zf)
        return out[:, 0] if arr.ndim == 1 else out

    # ------------------------------------------------------------------ per-sample path
    def step_values(self, xs: Sequence[float]) -> list[float]:
        """One sample per channel as plain floats in, plain floats out (the fastest path).

        ``xs`` has ``n_channels`` values; used by chains that keep their samples as floats.
        """
        if len(xs) != self._n_channels:
            raise FilterDesignError(
                f"expected {self._n_channels} values (one per channel), got {len(xs)}"
            )
        if not self._list_live:
            if not self._initialised:
                self._set_steady(np.asarray(xs, dtype=np.float64))
            self._sync_to_list()
        z = self._z
        coefs = self._coefs
        out = [0.0] * len(xs)
        i = 0
        for ch, x in enumerate(xs):
            for b0, b1, b2, a1, a2 in coefs:
                y = b0 * x + z[i]
                z[i] = b1 * x - a1 * y + z[i + 1]
                z[i + 1] = b2 * x - a2 * y
                x = y
                i += 2
            out[ch] = x
        return out

    def step_scalar(self, x: float) -> float:
        """One sample of a single-channel filter, float in, float out."""
        if self._n_channels != 1:
            raise FilterDesignError(
                f"step_scalar needs a 1-channel filter, this one has {self._n_channels}"
            )
        if not self._list_live:
            if not self._initialised:
                self._set_steady(np.array([float(x)]))
            self._sync_to_list()
        z = self._z
        i = 0
        for b0, b1, b2, a1, a2 in self._coefs:
            y = b0 * x + z[i]
            z[i] = b1 * x - a1 * y + z[i + 1]
            z[i + 1] = b2 * x - a2 * y
            x = y
            i += 2
        return x

    def step(self, x: np.ndarray | float) -> np.ndarray | float:
        """Filter one sample: a number (1-channel filter) -> float, or ``(n_channels,)`` -> array."""
        if isinstance(x, float | int) or np.ndim(x) == 0:
            if self._n_channels != 1:
                raise FilterDesignError(
                    f"x must have shape ({self._n_channels},) for this {self._n_channels}-channel "
                    f"filter, got a scalar"
                )
            return self.step_scalar(float(x))
        if isinstance(x, np.ndarray):
            if x.ndim != 1:
                raise FilterDesignError(
                    f"x must have shape ({self._n_channels},) for one sample, got {x.shape}"
                )
            values = x.tolist()
        else:
            values = [float(v) for v in x]
        return np.array(self.step_values(values))
