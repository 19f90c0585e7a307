"""The paper's EMG chain: band-pass, full-wave rectification, low-pass -> activation envelopes.

Defaults follow the paper: a 2nd-order Butterworth band-pass 30–950 Hz (a 4th-order
filter, two biquads), full-wave rectification, a 2nd-order Butterworth low-pass at 50 Hz, at 2 kHz.
Input is raw EMG in volts, ``(n_samples, n_channels)``; output the activation envelopes in volts,
or, with a :class:`Normalization`, as a fraction of MVC: ``clip((env - rest) / (mvc - rest), 0,
clip_max)``.

The band-pass starts at the steady state of the first input sample (any DC offset of the
electrodes passes without a start-up transient); the low-pass starts at the steady state of its
own first input. Block (:meth:`EmgChain.process`) and per-sample (:meth:`EmgChain.step`)
processing share the state and may be mixed.

Note: the paper's 950 Hz edge is above 0.45·fs at 2 kHz. That band at that rate is the documented
default (README, docs/units-and-columns.md), so building it is silent: a warning there would be
printed by every command and help nobody. Any other band with an edge above 0.45·fs gives a
:class:`~backend.control.filters.FilterWarning` where it is configured (building its chain); at
1 kHz the paper's band is an error (:class:`~backend.control.filters.FilterDesignError`, use
:meth:`EmgChainConfig.adapted_to`).
"""

from __future__ import annotations

import math
import warnings
from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np

from backend.control.filters import (
    NYQUIST_WARN_FRACTION,
    FilterWarning,
    SosFilter,
    butter_sos,
)
from core import jit
from core.errors import ConfigurationError

__all__ = [
    "EmgChain",
    "EmgChainConfig",
    "EmgConfigError",
    "Normalization",
    "mvc_from_envelope",
    "rest_from_envelope",
]


#: The paper's band-pass at its sample rate (its 950 Hz edge is above 0.45·fs by the paper's
#: choice): built without a FilterWarning, see the module docstring.
PAPER_BAND_HZ = (30.0, 950.0)
PAPER_FS_HZ = 2000.0


class EmgConfigError(ConfigurationError, ValueError):
    """Bad EMG chain configuration, normalisation or input shape."""


@dataclass(frozen=True)
class EmgChainConfig:
    """EMG chain settings. Frequencies in Hz; ``None`` for ``band_hz`` / ``lowpass_hz`` skips that stage."""

    fs_hz: float = 2000.0
    n_channels: int = 4
    band_hz: tuple[float, float] | None = (30.0, 950.0)
    band_order: int = 2
    lowpass_hz: float | None = 50.0
    lowpass_order: int = 2
    rectify: bool = True

    def __post_init__(self) -> None:
        if isinstance(self.n_channels, bool) or not isinstance(self.n_channels, int | np.integer):
            raise EmgConfigError(f"n_channels must be an integer >= 1, got {self.n_channels!r}")
        if self.n_channels < 1:
            raise EmgConfigError(f"n_channels must be >= 1, got {self.n_channels}")
        try:
            fs = float(self.fs_hz)
        except (TypeError, ValueError):
            fs = math.nan
        if not math.isfinite(fs) or fs <= 0.0:
            raise EmgConfigError(f"fs_hz must be a finite rate > 0 Hz, got {self.fs_hz!r}")

    def adapted_to(self, fs_hz: float) -> EmgChainConfig:
        """The same chain for a source sampled at ``fs_hz``.

        Edges above ``NYQUIST_WARN_FRACTION``·fs (0.45·fs) are lowered to it, with a
        :class:`FilterWarning` saying so (e.g. 30–950 Hz becomes 30–450 Hz at 1 kHz).
        """
        limit = NYQUIST_WARN_FRACTION * float(fs_hz)
        band = self.band_hz
        if band is not None and band[1] > limit:
            warnings.warn(
                f"band_hz upper edge {band[1]:g} Hz lowered to {limit:g} Hz "
                f"(0.45·fs for fs_hz = {float(fs_hz):g} Hz)",
                FilterWarning,
                stacklevel=2,
            )
            band = (band[0], limit)
        low = self.lowpass_hz
        if low is not None and low > limit:
            warnings.warn(
                f"lowpass_hz {low:g} Hz lowered to {limit:g} Hz (0.45·fs for fs_hz = {float(fs_hz):g} Hz)",
                FilterWarning,
                stacklevel=2,
            )
            low = limit
        return replace(self, fs_hz=float(fs_hz), band_hz=band, lowpass_hz=low)


@dataclass(frozen=True, eq=False)
class Normalization:
    """Per-channel scaling to a fraction of MVC: ``clip((env - rest_v) / (mvc_v - rest_v), 0, clip_max)``.

    ``rest_v`` and ``mvc_v`` are envelope levels in volts, one per channel (``mvc_v > rest_v``);
    ``clip_max`` the largest fraction passed on (1.2 = 120 % MVC).
    """

    rest_v: np.ndarray
    mvc_v: np.ndarray
    clip_max: float = 1.2
    _scale: np.ndarray = field(init=False, repr=False)

    def __post_init__(self) -> None:
        rest = np.atleast_1d(np.array(self.rest_v, dtype=np.float64))
        mvc = np.atleast_1d(np.array(self.mvc_v, dtype=np.float64))
        if rest.ndim != 1 or mvc.ndim != 1 or rest.shape != mvc.shape:
            raise EmgConfigError(
                f"rest_v and mvc_v must be 1-D with one value per channel and the same length, "
                f"got shapes {rest.shape} and {mvc.shape}"
            )
        if not (np.all(np.isfinite(rest)) and np.all(np.isfinite(mvc))):
            raise EmgConfigError("rest_v and mvc_v must be finite (volts)")
        bad = np.flatnonzero(~(mvc > rest))
        if bad.size:
            i = int(bad[0])
            raise EmgConfigError(
                f"mvc_v[{i}] = {mvc[i]:g} V must be above rest_v[{i}] = {rest[i]:g} V "
                f"(channels failing: {bad.tolist()}); recalibrate that channel"
            )
        try:
            clip = float(self.clip_max)
        except (TypeError, ValueError):
            clip = math.nan
        if not math.isfinite(clip) or clip <= 0.0:
            raise EmgConfigError(f"clip_max must be a finite fraction > 0, got {self.clip_max!r}")
        rest.flags.writeable = False
        mvc.flags.writeable = False
        scale = 1.0 / (mvc - rest)
        scale.flags.writeable = False
        object.__setattr__(self, "rest_v", rest)
        object.__setattr__(self, "mvc_v", mvc)
        object.__setattr__(self, "clip_max", clip)
        object.__setattr__(self, "_scale", scale)

    @property
    def n_channels(self) -> int:
        return int(self.rest_v.shape[0])

    def apply(self, env_v: np.ndarray) -> np.ndarray:
        """Envelopes (volts, ``(..., n_channels)``) -> fraction of MVC, clipped to ``[0, clip_max]``."""
        return np.clip(
            (np.asarray(env_v, dtype=np.float64) - self.rest_v) * self._scale, 0.0, self.clip_max
        )

    @classmethod
    def from_calibration(
        cls,
        rest_env_v: np.ndarray,
        mvc_env_v: np.ndarray,
        fs_hz: float,
        window_s: float = 0.5,
        clip_max: float = 1.2,
    ) -> Normalization:
        """From envelopes recorded at rest and during maximal efforts (``(n,)`` or ``(n, ch)``, volts)."""
        return cls(
            rest_v=np.atleast_1d(rest_from_envelope(rest_env_v)),
            mvc_v=np.atleast_1d(mvc_from_envelope(mvc_env_v, fs_hz, window_s)),
            clip_max=clip_max,
        )


def _as_envelope(env: np.ndarray, name: str) -> np.ndarray:
    arr = np.asarray(env, dtype=np.float64)
    if arr.ndim not in (1, 2) or arr.shape[0] == 0:
        raise EmgConfigError(f"{name} must be (n,) or (n, n_channels) with n >= 1, got {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise EmgConfigError(f"{name} must be finite")
    return arr


def rest_from_envelope(env_v: np.ndarray) -> np.ndarray | float:
    """Rest baseline: the mean envelope (volts) per channel of a recording at rest."""
    arr = _as_envelope(env_v, "env_v")
    out = arr.mean(axis=0)
    return float(out) if arr.ndim == 1 else out


def mvc_from_envelope(env_v: np.ndarray, fs_hz: float, window_s: float = 0.5) -> np.ndarray | float:
    """MVC level: the maximum of a ``window_s`` moving average of the envelope, per channel (volts).

    The usual sEMG normalisation: MVC = max of a 0.25–1 s moving average over the maximal efforts.
    ``env_v`` is ``(n,)`` or ``(n, ch)`` at ``fs_hz``; it must be at least one window long.
    """
    arr = _as_envelope(env_v, "env_v")
    try:
        fs = float(fs_hz)
        win_s = float(window_s)
    except (TypeError, ValueError):
        raise EmgConfigError("fs_hz and window_s must be numbers") from None
    if not math.isfinite(fs) or fs <= 0.0:
        raise EmgConfigError(f"fs_hz must be a finite rate > 0 Hz, got {fs_hz!r}")
    if not math.isfinite(win_s) or win_s <= 0.0:
        raise EmgConfigError(f"window_s must be a finite duration > 0 s, got {window_s!r}")
    width = max(1, round(win_s * fs))
    if arr.shape[0] < width:
        raise EmgConfigError(
            f"env_v has {arr.shape[0]} samples, shorter than one {win_s:g} s window "
            f"({width} samples at {fs:g} Hz)"
        )
    cols = arr[:, None] if arr.ndim == 1 else arr
    csum = np.vstack([np.zeros((1, cols.shape[1])), np.cumsum(cols, axis=0)])
    moving = (csum[width:] - csum[:-width]) / width
    out = moving.max(axis=0)
    return float(out[0]) if arr.ndim == 1 else out


_NO_STATE = np.zeros((0, 2, 1))
_KN: Any = None  # backend.control._kernels once loaded (it imports numba)


def _kernel_state(f: SosFilter | None) -> np.ndarray:
    """The filter's own state array (n_sections, 2, n_channels), which the kernel updates."""
    if f is None:
        return _NO_STATE
    f._sync_to_array()
    if not f._zi.flags.c_contiguous:
        f._zi = np.ascontiguousarray(f._zi)
    return f._zi


def _kernel_constants(chain: EmgChain, kn: Any) -> tuple[np.ndarray, np.ndarray, np.ndarray, int]:
    """(band-pass, low-pass, normalisation constants, flags) of a chain for ``kn.emg_envelope``."""
    none = np.zeros((0, 7))
    bp, lp, norm = chain._bp, chain._lp, chain._norm
    bp_k = none if bp is None else kn.filter_params(bp._sos, bp._zi_unit)
    lp_k = none if lp is None else kn.filter_params(lp._sos, lp._zi_unit)
    if norm is None:
        norm_k = np.zeros((3, chain._n))
    else:
        norm_k = np.ascontiguousarray(np.vstack(
            [norm.rest_v, norm._scale, np.full(chain._n, float(norm.clip_max))]))
    flags = ((kn.HAS_BP if bp is not None else 0) | (kn.RECTIFY if chain._rectify else 0)
             | (kn.HAS_LP if lp is not None else 0) | (kn.HAS_NORM if norm is not None else 0))
    return bp_k, lp_k, norm_k, flags


class EmgChain:
    """Band-pass -> |x| -> low-pass on every channel, optionally normalised to MVC.

    Raises :class:`~backend.control.filters.FilterDesignError` at construction when a band edge
    does not fit the configured rate, :class:`EmgConfigError` for a normalisation that does not
    match ``n_channels``.
    """

    def __init__(
        self,
        config: EmgChainConfig | None = None,
        normalization: Normalization | None = None,
    ) -> None:
        cfg = EmgChainConfig() if config is None else config
        if not isinstance(cfg, EmgChainConfig):
            raise EmgConfigError(f"config must be an EmgChainConfig, got {type(cfg).__name__}")
        self._config = cfg
        n = int(cfg.n_channels)
        self._n = n
        self._bp: SosFilter | None = None
        if cfg.band_hz is not None:
            low_hz, high_hz = cfg.band_hz
            with warnings.catch_warnings():
                if (float(low_hz), float(high_hz)) == PAPER_BAND_HZ and float(cfg.fs_hz) == PAPER_FS_HZ:
                    warnings.simplefilter("ignore", FilterWarning)  # documented default
                self._bp = SosFilter(
                    butter_sos(cfg.band_order, (low_hz, high_hz), "bandpass", cfg.fs_hz), n
                )
        self._lp: SosFilter | None = None
        if cfg.lowpass_hz is not None:
            self._lp = SosFilter(
                butter_sos(cfg.lowpass_order, cfg.lowpass_hz, "lowpass", cfg.fs_hz), n
            )
        self._rectify = bool(cfg.rectify)
        self._norm: Normalization | None = None
        self._norm_rest: list[float] = []
        self._norm_scale: list[float] = []
        self._norm_clip = 0.0
        self.set_normalization(normalization)

    @property
    def config(self) -> EmgChainConfig:
        return self._config

    @property
    def normalization(self) -> Normalization | None:
        return self._norm

    @property
    def n_channels(self) -> int:
        return self._n

    def set_normalization(self, normalization: Normalization | None) -> None:
        """Switch MVC normalisation on (a :class:`Normalization`) or off (``None``); takes effect at the next sample."""
        if normalization is not None:
            if not isinstance(normalization, Normalization):
                raise EmgConfigError(
                    f"normalization must be a Normalization or None, got {type(normalization).__name__}"
                )
            if normalization.n_channels != self._n:
                raise EmgConfigError(
                    f"normalization has {normalization.n_channels} channels, the chain has {self._n}"
                )
            self._norm_rest = normalization.rest_v.tolist()
            self._norm_scale = (1.0 / (normalization.mvc_v - normalization.rest_v)).tolist()
            self._norm_clip = float(normalization.clip_max)
        self._norm = normalization

    def reset(self) -> None:
        """Forget the filter states; the next sample initialises them again."""
        if self._bp is not None:
            self._bp.reset()
        if self._lp is not None:
            self._lp.reset()

    def process(self, emg_v: np.ndarray) -> np.ndarray:
        """Raw EMG ``(n, n_channels)`` volts -> envelopes ``(n, n_channels)`` (volts, or fraction of MVC)."""
        x = np.asarray(emg_v, dtype=np.float64)
        if x.ndim != 2 or x.shape[1] != self._n:
            raise EmgConfigError(f"emg_v must have shape (n, {self._n}), got {x.shape}")
        if x.shape[0] == 0:
            return np.empty((0, self._n))
        if jit.ENABLED:
            return self._process_compiled(x)
        if self._bp is not None:
            x = self._bp.process(x)
        if self._rectify:
            x = np.abs(x)
        if self._lp is not None:
            x = self._lp.process(x)
        if self._norm is not None:
            x = self._norm.apply(x)
        return x

    def _process_compiled(self, x: np.ndarray) -> np.ndarray:
        """:meth:`process` through the fused kernel (``backend.control._kernels.emg_envelope``):
        bit-identical to :meth:`step` sample by sample, equal to the matrix path to rounding."""
        global _KN
        kn = _KN
        if kn is None:
            from backend.control import _kernels as kn

            _KN = kn
        kc = self.__dict__.get("_kconst")
        if kc is None or kc[0] is not self._norm:
            kc = self._kconst = (self._norm, *_kernel_constants(self, kn))
        _, bp_k, lp_k, norm_k, flags = kc
        bp_zi = _kernel_state(self._bp)
        lp_zi = _kernel_state(self._lp)
        if self._bp is not None and not self._bp._initialised:
            flags |= kn.BP_INIT
        if self._lp is not None and not self._lp._initialised:
            flags |= kn.LP_INIT
        out = np.empty(x.shape)
        kn.emg_envelope(jit.kernel_array(x), out,
                        bp_k, bp_zi, lp_k, lp_zi, norm_k, flags)
        for f in (self._bp, self._lp):
            if f is not None:
                f._initialised = True
        # process_block's shortcut: the same call while the filters keep these state arrays
        # (reset, a steady start, the matrix path or a per-sample step in lists replace or leave them)
        self._kfast = (self._norm, self._bp, bp_zi, self._lp, lp_zi, kn.emg_envelope,
                       (bp_k, bp_zi, lp_k, lp_zi, norm_k, flags & ~(kn.BP_INIT | kn.LP_INIT)),
                       kn.emg_envelope_checked)
        return out

    def process_block_checked(self, x: np.ndarray, lim: float) -> np.ndarray | None:
        """:meth:`process_block` (same ``x``) in one compiled call that first checks every
        sample is within ``±lim`` (``-lim < v < lim``; NaN fails); None, the chain unchanged,
        when one is not or when the shortcut does not apply (the caller then checks and calls
        :meth:`process_block`)."""
        args = self.block_args()
        if args is not None:
            out = np.empty(x.shape)
            if self._kfast[7](x, out, lim, *args):
                return out
        return None

    def block_args(self) -> tuple[Any, ...] | None:
        """The compiled chain's arguments after the block and its output (``bp_k, bp_zi, lp_k,
        lp_zi, norm_k, flags`` of ``backend.control._kernels.emg_envelope``) when
        :meth:`process_block`'s shortcut applies, for a caller that runs the chain inside its own
        compiled call (the tick's ``backend.rt._kernels.tick_block``) on these very state
        arrays; None when it does not (the caller then goes through :meth:`process_block_checked`
        or :meth:`process`)."""
        kf = self.__dict__.get("_kfast")
        if kf is not None and jit.ENABLED and kf[0] is self._norm:
            bp = kf[1]
            lp = kf[3]
            if ((bp is None or (bp._zi is kf[2] and not bp._list_live)) and bp is self._bp
                    and (lp is None or (lp._zi is kf[4] and not lp._list_live)) and lp is self._lp):
                return kf[6]
        return None

    def process_block(self, x: np.ndarray) -> np.ndarray:
        """:meth:`process` (the same numbers) for a caller that owns ``x``: a float64 C-contiguous
        writeable ``(n, n_channels)`` array, ``n >= 1``, not checked here (the tick's EMG block
        after :func:`core.jit.kernel_array`). With the kernels on and the filters' state where
        the last compiled call left it, one call to the kernel; otherwise :meth:`process`."""
        args = self.block_args()
        if args is not None:
            out = np.empty(x.shape)
            self._kfast[5](x, out, *args)
            return out
        return self.process(x)

    def step(self, emg_v: np.ndarray) -> np.ndarray:
        """One sample ``(n_channels,)`` volts -> ``(n_channels,)`` envelopes (the real-time path)."""
        if jit.ENABLED and type(emg_v) is np.ndarray and emg_v.shape == (self._n,):
            return self.process_block(jit.kernel_array(emg_v.reshape(1, self._n)))[0]
        xs = emg_v.tolist() if isinstance(emg_v, np.ndarray) else [float(v) for v in emg_v]
        if len(xs) != self._n or (isinstance(emg_v, np.ndarray) and emg_v.ndim != 1):
            raise EmgConfigError(f"emg_v must have shape ({self._n},), got {np.shape(emg_v)}")
        if self._bp is not None:
            xs = self._bp.step_values(xs)
        if self._rectify:
            xs = [v if v >= 0.0 else -v for v in xs]
        if self._lp is not None:
            xs = self._lp.step_values(xs)
        if self._norm is not None:
            clip = self._norm_clip
            xs = [
                min(max((v - r) * s, 0.0), clip)
                for v, r, s in zip(xs, self._norm_rest, self._norm_scale, strict=True)
            ]
        return np.array(xs)
