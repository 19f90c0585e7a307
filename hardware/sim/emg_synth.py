"""Surface-EMG synthesis in volts: activation-modulated, band-limited Gaussian noise.

Per channel ``k`` and sample ``n`` (activation-modulated band-limited Gaussian noise)::

    x_k[n] = G_k · s(a_k[n]) · (h_k * w_k)[n] + v_k[n]  (+ mains hum, + motion artefact)

* ``w_k`` white Gaussian noise, ``h_k`` the shaping filter
  ``H(s) = ω_h² s / ((s + ω_l)(s + ω_h)²)`` (f_l ≈ 60 Hz, f_h ≈ 120 Hz: peak ~65 Hz, median
  ~95 Hz, the classic surface-EMG power spectrum shape; Shwedyk et al. 1977, Hermens et al.
  SENIAM 1999), discretised with the bilinear transform (``scipy.signal.bilinear_zpk``) and
  normalised to unit RMS, so ``G_k`` is the RMS voltage at full activation;
* ``s(a) = a^p``: the EMG-amplitude/force relation, ``p = 1`` (linear) by default. Published
  exponents range from ~1 (small hand muscles) to ~1.2-2 (biceps, deltoid: Lawrence & De Luca
  1983 *J. Appl. Physiol.* 54:1653; Woods & Bigland-Ritchie 1983);
* ``v_k`` the amplifier/skin noise floor, white, ``noise_floor_v`` RMS;
* fatigue compresses the spectrum: both corners are multiplied by the per-channel frequency
  scale (1 when fresh; the subject passes ``1 − drop·M_F``), which moves the median frequency by
  the same factor (20-40 % lower at exhaustion: De Luca 1984, Merletti et al. 1990);
* optional mains hum (a sine common to all channels) and motion artefacts (the 1-10 Hz part of
  the hand acceleration, coupled into each channel with a fixed random gain), off by default.

Streaming. Shaped noise is generated in fixed internal blocks of ``block`` samples whose random
numbers come from one generator in a fixed order; the filter coefficients for a block are set
from the frequency scale given with the block's first sample. Output therefore depends only on
the per-sample inputs, never on how a stream is cut into calls: chunked == whole, exactly. A
call of 4 samples (one robot tick at 2 kHz) costs a slice and a multiply-add.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from typing import Any

import numpy as np

from core import butterworth, jit
from core.errors import ConfigurationError

__all__ = ["EmgSynth", "EmgSynthError", "shaping_sos"]


class EmgSynthError(ConfigurationError, ValueError):
    """Bad EMG-synthesis parameters or inputs."""


def shaping_sos(fs_hz: float, f_low_hz: float, f_high_hz: float) -> np.ndarray:
    """Second-order sections (2, 6) of the bilinear-discretised shaping filter
    ``H(s) = ω_h² s / ((s + ω_l)(s + ω_h)²)`` (unnormalised gain).

    Written out in closed form (what ``scipy.signal.bilinear_zpk`` then ``zpk2sos`` return, to
    the last bit, at a hundredth of the cost: the subject redesigns the filter whenever fatigue
    moves a channel's spectral scale): with ``K = 2·fs``, each pole ``−ω`` maps to
    ``(K − ω)/(K + ω)``, the zero at ``s = 0`` to ``z = 1`` and the two zeros at infinity to
    ``z = −1``; the gain is ``ω_h²·K/((K + ω_l)(K + ω_h)²)``. Section 1 holds the gain, the
    double zero at −1 and one ω_h pole; section 2 the zero at 1 and the ω_l, ω_h poles. Corners
    so high that a pole maps to z <= 0 (ω_h >= 2·fs) are left to scipy, which pairs those
    differently."""
    wl = 2.0 * math.pi * f_low_hz
    wh = 2.0 * math.pi * f_high_hz
    k2 = 2.0 * fs_hz
    zl = (k2 - wl) / (k2 + wl)
    zh = (k2 - wh) / (k2 + wh)
    if not (0.0 < zh < zl < 1.0):
        from scipy import signal  # corners out of any EMG range: not on a normal run's path

        z, p, gain = signal.bilinear_zpk([0.0], [-wl, -wh, -wh], wh * wh, fs_hz)
        return signal.zpk2sos(z, p, gain)
    k = wh * wh * (k2 / ((k2 + wl) * (k2 + wh) * (k2 + wh)))
    return np.array(
        [[k, 2.0 * k, k, 1.0, -zh, 0.0], [1.0, -1.0, 0.0, 1.0, -(zl + zh), zl * zh]]
    )


#: ``hardware.sim._emg_kernels.impulse_energy`` once loaded (the module imports numba).
_impulse_energy: Any = None


def _unit_gain(sos: np.ndarray) -> float:
    """RMS of the filter's output for unit-variance white input (sqrt of impulse energy).

    The impulse response is summed over 4096 samples, or over the shortest power of two
    (>= 256) past which the slowest pole has decayed by e^-45 (the tail's energy is then below
    e^-90 of the total, far below rounding, and the pairwise sum of the kept head is the same).
    With the kernels on, ``hardware.sim._emg_kernels.impulse_energy`` does the filtering and
    the sum (bit-identical)."""
    pole = 0.0
    for sec in sos:
        a1, a2 = float(sec[4]), float(sec[5])
        disc = a1 * a1 - 4.0 * a2
        mag = (
            max(abs(-a1 + math.sqrt(disc)), abs(-a1 - math.sqrt(disc))) / 2.0
            if disc >= 0.0
            else math.sqrt(a2)
        )
        pole = max(pole, mag)
    n = 4096
    if 0.0 < pole < 1.0:
        need = 45.0 / -math.log(pole)
        while n > 256 and n / 2 >= need:
            n //= 2
    if jit.ENABLED:
        global _impulse_energy
        if _impulse_energy is None:
            from hardware.sim._emg_kernels import impulse_energy

            _impulse_energy = impulse_energy
        return float(math.sqrt(_impulse_energy(jit.kernel_array(sos), n)))
    from scipy import signal  # the reference path (kernels off)

    imp = np.zeros(n)
    imp[0] = 1.0
    h = signal.sosfilt(sos, imp)
    return float(math.sqrt(np.sum(h * h)))


def _sosfilt_rows_public(sos: np.ndarray, x: np.ndarray, zi: np.ndarray) -> None:
    """Filter each row of ``x`` (m, n) in place with ``sos``, carrying the state ``zi``
    (m, n_sections, 2) in place: ``scipy.signal.sosfilt`` along the last axis."""
    from scipy import signal

    y, z = signal.sosfilt(sos, x, axis=-1, zi=np.moveaxis(zi, 0, 1))
    x[...] = y
    zi[...] = np.moveaxis(z, 1, 0)


def _pick_sosfilt_rows() -> Callable[[np.ndarray, np.ndarray, np.ndarray], None]:
    """scipy's compiled cascade (``scipy.signal._sosfilt._sosfilt``, what ``sosfilt`` runs after
    its argument checks, which cost ten times the filtering of a 256-sample block) when it is
    there and gives ``sosfilt``'s numbers exactly on a test signal; else the public function."""
    try:
        from scipy.signal._sosfilt import _sosfilt  # private: checked below, never trusted blindly
    except ImportError:  # pragma: no cover - depends on the scipy version
        return _sosfilt_rows_public
    rng = np.random.default_rng(0)
    sos = butterworth.butter_sos(4, 200.0, "lowpass", 2000.0)
    x = rng.standard_normal((2, 64))
    zi = rng.standard_normal((2, sos.shape[0], 2))
    want_y, want_z = x.copy(), zi.copy()
    _sosfilt_rows_public(sos, want_y, want_z)
    got_y, got_z = x.copy(), zi.copy()
    try:
        _sosfilt(sos, got_y, got_z)
    except Exception:  # noqa: BLE001 - any signature change: use the public path  # pragma: no cover
        return _sosfilt_rows_public
    if not (np.array_equal(got_y, want_y) and np.array_equal(got_z, want_z)):  # pragma: no cover
        return _sosfilt_rows_public
    return _sosfilt


#: ``hardware.sim._emg_kernels.shape_block`` once loaded (EmgSynth._next_block, kernels on).
_shape_block: Any = None

#: The noise blocks' cascade: ``hardware.sim._emg_kernels.sosfilt_rows`` with the kernels on
#: (bit-identical to scipy's, and no ``scipy.signal`` import, which costs over a second of
#: start-up), else scipy's (:func:`_pick_sosfilt_rows`); each looked up on first use.
_sosfilt_kernel: Any = None
_sosfilt_scipy: Callable[[np.ndarray, np.ndarray, np.ndarray], None] | None = None


def _load_sosfilt_rows() -> None:
    """Look up the cascade :func:`_sosfilt_rows` runs (the kernel module's import, or scipy's and
    its check) unless done: :class:`EmgSynth` calls it at construction, so that no noise block
    inside a loop pays for it."""
    global _sosfilt_kernel, _sosfilt_scipy
    if jit.ENABLED:
        if _sosfilt_kernel is None:
            from hardware.sim._emg_kernels import sosfilt_rows

            _sosfilt_kernel = sosfilt_rows
    elif _sosfilt_scipy is None:
        _sosfilt_scipy = _pick_sosfilt_rows()


def _sosfilt_rows(sos: np.ndarray, x: np.ndarray, zi: np.ndarray) -> None:
    """Filter each row of ``x`` (m, n, C order) in place with ``sos``, carrying ``zi``
    (m, n_sections, 2, C order) in place; ``sos`` with ``a0 = 1`` (what :func:`shaping_sos`
    gives)."""
    _load_sosfilt_rows()
    if jit.ENABLED:
        _sosfilt_kernel(jit.kernel_array(sos), x, zi)
    else:
        assert _sosfilt_scipy is not None
        _sosfilt_scipy(sos, x, zi)


def _vector(x: object, n: int, name: str, lo: float, hi: float) -> np.ndarray:
    try:
        arr = np.broadcast_to(np.asarray(x, dtype=float), (n,)).copy()
    except ValueError as exc:
        raise EmgSynthError(
            f"{name} must be {n} values (or one) in [{lo:g}, {hi:g}], got {x!r}"
        ) from exc
    if not (np.isfinite(arr).all() and (arr >= lo).all() and (arr <= hi).all()):
        raise EmgSynthError(f"{name} must be {n} values (or one) in [{lo:g}, {hi:g}], got {x!r}")
    return arr


class EmgSynth:
    """Streaming multichannel EMG generator (volts).

    Parameters
    ----------
    n_channels, fs_hz:
        Channels and sample rate (Hz).
    gains_v:
        RMS volts at full activation, per channel (or one value).
    noise_floor_v:
        RMS of the additive white noise floor (V).
    seed:
        Seed of the generator (determinism).
    f_low_hz, f_high_hz:
        Shaping-filter corners (Hz) of the fresh muscle.
    mains:
        None (off), a frequency in Hz (50 or 60, 10 µV amplitude), or ``(freq_hz, amplitude_v)``.
    motion_artefacts:
        False (off), True (50 µV per m/s² of band-passed hand acceleration), or the gain in V per m/s².
    amplitude_exponent:
        ``p`` of ``s(a) = a^p``.
    block:
        Internal generation block (samples).
    """

    def __init__(
        self,
        n_channels: int = 4,
        fs_hz: float = 2000.0,
        gains_v: Sequence[float] | float = 1.0e-3,
        noise_floor_v: float = 3.0e-6,
        seed: int = 0,
        f_low_hz: float = 60.0,
        f_high_hz: float = 120.0,
        mains: float | tuple[float, float] | None = None,
        motion_artefacts: bool | float = False,
        amplitude_exponent: float = 1.0,
        block: int = 256,
    ) -> None:
        if not (isinstance(n_channels, int) and 1 <= n_channels <= 64):
            raise EmgSynthError(f"n_channels must be an integer in [1, 64], got {n_channels!r}")
        if not (isinstance(fs_hz, int | float) and 200.0 <= fs_hz <= 20000.0):
            raise EmgSynthError(f"fs_hz must be in [200, 20000] Hz, got {fs_hz!r}")
        self.n_channels = n_channels
        self.fs_hz = float(fs_hz)
        self.gains_v = _vector(gains_v, n_channels, "gains_v", 0.0, 0.05)
        if not (isinstance(noise_floor_v, int | float) and 0.0 <= noise_floor_v <= 1e-3):
            raise EmgSynthError(f"noise_floor_v must be in [0, 1e-3] V, got {noise_floor_v!r}")
        self.noise_floor_v = float(noise_floor_v)
        nyq = 0.5 * self.fs_hz
        if not (0.0 < f_low_hz < f_high_hz < 0.45 * self.fs_hz):
            raise EmgSynthError(
                f"need 0 < f_low_hz < f_high_hz < 0.45·fs = {0.9 * nyq:g} Hz, "
                f"got f_low_hz={f_low_hz!r}, f_high_hz={f_high_hz!r}"
            )
        self.f_low_hz = float(f_low_hz)
        self.f_high_hz = float(f_high_hz)
        if not (isinstance(amplitude_exponent, int | float) and 0.3 <= amplitude_exponent <= 3.0):
            raise EmgSynthError(
                f"amplitude_exponent must be in [0.3, 3], got {amplitude_exponent!r}"
            )
        self.amplitude_exponent = float(amplitude_exponent)
        if mains is None:
            self._mains: tuple[float, float] | None = None
        elif isinstance(mains, int | float) and not isinstance(mains, bool):
            self._mains = (float(mains), 10e-6)
        elif isinstance(mains, tuple | list) and len(mains) == 2:
            self._mains = (float(mains[0]), float(mains[1]))
        else:
            raise EmgSynthError(
                f"mains must be None, a frequency (Hz) or (freq_hz, amplitude_v), got {mains!r}"
            )
        if self._mains is not None and not (
            0.0 < self._mains[0] < nyq and 0.0 <= self._mains[1] <= 1e-2
        ):
            raise EmgSynthError(
                f"mains frequency must be in (0, fs/2) and amplitude in [0, 0.01] V, got {mains!r}"
            )
        if isinstance(motion_artefacts, bool):
            self._art_gain = 50e-6 if motion_artefacts else 0.0
        elif isinstance(motion_artefacts, int | float) and 0.0 <= motion_artefacts <= 1e-2:
            self._art_gain = float(motion_artefacts)
        else:
            raise EmgSynthError(
                f"motion_artefacts must be a bool or a gain in [0, 0.01] V/(m/s²), got {motion_artefacts!r}"
            )
        if not (isinstance(block, int) and 16 <= block <= 8192):
            raise EmgSynthError(f"block must be an integer in [16, 8192], got {block!r}")
        self.block = block
        self._seed = int(seed)
        self._art_sos = butterworth.butter_sos(2, [1.0, 10.0], "bandpass", self.fs_hz)
        _load_sosfilt_rows()
        self.reset(seed)

    # --- state ----------------------------------------------------------------------------
    def reset(self, seed: int | None = None) -> None:
        """Restart the stream (and the generator, with ``seed`` or the constructor's)."""
        if seed is not None:
            self._seed = int(seed)
        self._rng = np.random.default_rng(self._seed)
        ch = self.n_channels
        self._zi = np.zeros((ch, 2, 2))
        self._sos = [shaping_sos(self.fs_hz, self.f_low_hz, self.f_high_hz) for _ in range(ch)]
        self._sos_stack_of: tuple[np.ndarray, ...] | None = None  # see _sos_stack
        self._sos_stack_a: np.ndarray | None = None
        g = _unit_gain(self._sos[0])
        self._norm = np.full(ch, 1.0 / g)
        self._scale = np.ones(ch)
        self._buf = np.zeros((self.block, ch))
        self._floor = np.zeros((self.block, ch))
        self._pos = self.block  # empty: the next sample triggers a block
        self._n = 0  # samples produced so far
        self._art_zi = np.zeros((self._art_sos.shape[0], 2))
        self._art_coupling = self._rng.uniform(0.5, 1.0, ch) * self._rng.choice([-1.0, 1.0], ch)

    @property
    def samples_generated(self) -> int:
        return self._n

    def _set_scale(self, scale: np.ndarray) -> None:
        for k in range(self.n_channels):
            s = float(scale[k])
            if abs(s - self._scale[k]) > 1e-4:
                sos = shaping_sos(self.fs_hz, self.f_low_hz * s, self.f_high_hz * s)
                self._sos[k] = sos
                self._norm[k] = 1.0 / _unit_gain(sos)
                self._scale[k] = s

    def _next_block(self, scale: np.ndarray | None) -> None:
        if scale is not None:
            self._set_scale(scale)
        w = self._rng.standard_normal((self.block, self.n_channels))
        stack = self._sos_stack() if jit.ENABLED else None
        if stack is not None:
            # every channel's cascade and gain in one compiled call (the loop below, bit for bit)
            global _shape_block
            if _shape_block is None:
                from hardware.sim._emg_kernels import shape_block

                _shape_block = shape_block
            _shape_block(stack, w, self._zi, self._norm, self._buf)
        else:
            rows = np.ascontiguousarray(w.T)  # one row per channel, filtered in place
            for k in range(self.n_channels):
                _sosfilt_rows(self._sos[k], rows[k : k + 1], self._zi[k : k + 1])
            np.multiply(rows.T, self._norm, out=self._buf)
        self._floor = self._rng.standard_normal((self.block, self.n_channels)) * self.noise_floor_v
        self._pos = 0

    def _sos_stack(self) -> np.ndarray | None:
        """The channels' cascades as one (ch, n_sections, 6) array for the compiled block
        (``_emg_kernels.shape_block``), rebuilt when a channel's cascade was replaced (by
        identity: :meth:`_set_scale` replaces them, nothing edits one in place); None when
        their shapes differ (a corner left to scipy's design), for the per-channel loop."""
        sos = self._sos
        of = self._sos_stack_of
        if of is None or len(of) != len(sos) or any(a is not b for a, b in zip(of, sos, strict=True)):
            first = sos[0].shape
            if all(x.shape == first for x in sos):
                self._sos_stack_a = np.array(sos, dtype=np.float64)
            else:
                self._sos_stack_a = None
            self._sos_stack_of = tuple(sos)
        return self._sos_stack_a

    def shaped_noise(
        self, n: int, freq_scale: np.ndarray | None = None
    ) -> tuple[np.ndarray, np.ndarray]:
        """Next ``n`` samples of unit-RMS shaped noise and of the noise floor, (n, ch) each.
        ``freq_scale`` (n, ch) or (ch,) or None: the spectral scale per sample."""
        ch = self.n_channels
        out = np.empty((n, ch))
        floor = np.empty((n, ch))
        i = 0
        while i < n:
            if self._pos >= self.block:
                sc = None
                if freq_scale is not None:
                    sc = freq_scale[i] if freq_scale.ndim == 2 else freq_scale
                self._next_block(sc)
            take = min(n - i, self.block - self._pos)
            out[i : i + take] = self._buf[self._pos : self._pos + take]
            floor[i : i + take] = self._floor[self._pos : self._pos + take]
            self._pos += take
            i += take
        return out, floor

    def generate(
        self,
        activation: np.ndarray,
        freq_scale: np.ndarray | None = None,
        hand_acc_m_s2: np.ndarray | float | None = None,
    ) -> np.ndarray:
        """EMG (n, ch) volts for per-sample activations ``activation`` (n, ch) in [0, 1] (values
        are clipped). ``freq_scale``: spectral scale, (n, ch), (ch,) or None (unchanged).
        ``hand_acc_m_s2``: hand acceleration magnitude, (n,) or a scalar, used only when motion
        artefacts are on."""
        a = np.asarray(activation, dtype=float)
        if a.ndim != 2 or a.shape[1] != self.n_channels:
            raise EmgSynthError(f"activation must have shape (n, {self.n_channels}), got {a.shape}")
        n = a.shape[0]
        fsc = None
        if freq_scale is not None:
            fsc = np.asarray(freq_scale, dtype=float)
            if fsc.shape not in ((n, self.n_channels), (self.n_channels,)):
                raise EmgSynthError(
                    f"freq_scale must have shape ({n}, {self.n_channels}) or ({self.n_channels},), got {fsc.shape}"
                )
            if not ((fsc > 0.2).all() and (fsc <= 2.0).all()):
                raise EmgSynthError("freq_scale values must be in (0.2, 2]")
        return self._generate(a, fsc, hand_acc_m_s2)

    def _generate(
        self, a: np.ndarray, fsc: np.ndarray | None, hand_acc_m_s2: np.ndarray | float | None
    ) -> np.ndarray:
        """:meth:`generate` without the input checks."""
        n = a.shape[0]
        noise, floor = self._take(n, fsc)
        amp = np.minimum(np.maximum(a, 0.0), 1.0)
        if self.amplitude_exponent != 1.0:
            amp = amp**self.amplitude_exponent
        x = amp * self.gains_v * noise + floor
        return self._finish(x, n, hand_acc_m_s2)

    def ramp_amplitudes(
        self, a_start: np.ndarray, a_end: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray]:
        """Precompute a linear activation ramp for :meth:`_generate_ramp`: ``(r0, dr)`` (ch,)
        each. Activations are clipped to [0, 1]; with ``amplitude_exponent == 1`` the gains are
        folded in (the output is then linear in the ramp fraction)."""
        lo = np.minimum(np.maximum(a_start, 0.0), 1.0)
        hi = np.minimum(np.maximum(a_end, 0.0), 1.0)
        if self.amplitude_exponent == 1.0:
            lo *= self.gains_v
            hi *= self.gains_v
        hi -= lo
        return lo, hi

    def _generate_ramp(
        self,
        frac: list[float],
        r0: np.ndarray,
        dr: np.ndarray,
        fsc: np.ndarray | None,
        hand_acc_m_s2: np.ndarray | float | None,
    ) -> np.ndarray:
        """EMG (n, ch) for activations ``start + frac_k·(end − start)`` with ``(r0, dr)`` from
        :meth:`ramp_amplitudes` and ``frac`` (n floats in [0, 1]): the subject's per-tick path,
        the same law as :meth:`generate` in four array operations."""
        n = len(frac)
        noise, floor = self._take(n, fsc)
        ramp = r0 + np.array(frac)[:, None] * dr
        if self.amplitude_exponent == 1.0:
            x = ramp * noise + floor
        else:
            x = np.minimum(np.maximum(ramp, 0.0), 1.0) ** self.amplitude_exponent * self.gains_v * noise + floor
        return self._finish(x, n, hand_acc_m_s2)

    @property
    def chunkable(self) -> bool:
        """True when the output depends only on the activations and the noise stream (no mains
        hum, no motion artefacts), so that :meth:`peek_ramp` may compute samples ahead."""
        return self._mains is None and self._art_gain == 0.0

    def samples_in_block(self, n: int) -> int:
        """How many of the next ``n`` samples the current noise block still holds."""
        return max(0, min(n, self.block - self._pos))

    def peek_ramp(self, frac: list[float], r0: np.ndarray, dr: np.ndarray) -> np.ndarray:
        """EMG (len(frac), ch) of the next samples for a ramp (see :meth:`_generate_ramp`),
        computed from the current block *without consuming it*: :meth:`consume` then takes
        the samples as they are handed out. Needs :attr:`chunkable` and
        ``len(frac) <= samples_in_block(len(frac))``."""
        n = len(frac)
        p = self._pos
        if not self.chunkable or p + n > self.block:
            raise EmgSynthError(
                f"peek_ramp needs {n} samples within the current block ({self.block - p} left) "
                "and no mains hum or motion artefacts"
            )
        ramp = r0 + np.array(frac)[:, None] * dr
        if self.amplitude_exponent != 1.0:
            ramp = np.minimum(np.maximum(ramp, 0.0), 1.0) ** self.amplitude_exponent * self.gains_v
        return ramp * self._buf[p : p + n] + self._floor[p : p + n]

    def peek_blocks(self, n: int) -> tuple[np.ndarray, np.ndarray]:
        """Views of the next ``n`` samples of the current block, shaped noise and noise floor
        (n, ch) each, not consumed (what :meth:`peek_ramp` combines; the subject's compiled
        chunk reads them). Needs :attr:`chunkable` and ``n <= samples_in_block(n)``."""
        p = self._pos
        if not self.chunkable or p + n > self.block:
            raise EmgSynthError(
                f"peek_blocks needs {n} samples within the current block ({self.block - p} left) "
                "and no mains hum or motion artefacts"
            )
        return self._buf[p : p + n], self._floor[p : p + n]

    def consume(self, n: int) -> None:
        """Mark ``n`` samples of the current block (computed by :meth:`peek_ramp`) as used."""
        self._pos += n
        self._n += n

    def _take(self, n: int, fsc: np.ndarray | None) -> tuple[np.ndarray, np.ndarray]:
        """Next ``n`` samples of shaped noise and floor: a view of the current block when it
        holds them (the common case), else :meth:`shaped_noise`."""
        p = self._pos
        if p + n <= self.block:
            self._pos = p + n
            return self._buf[p : p + n], self._floor[p : p + n]
        return self.shaped_noise(n, fsc)

    def _finish(
        self, x: np.ndarray, n: int, hand_acc_m_s2: np.ndarray | float | None
    ) -> np.ndarray:
        """Add mains hum and motion artefacts (when on) and count the samples."""
        if self._mains is not None:
            f, amp_v = self._mains
            t = (self._n + np.arange(n)) / self.fs_hz
            x += (amp_v * np.sin(2.0 * math.pi * f * t))[:, None]
        if self._art_gain > 0.0 and hand_acc_m_s2 is not None:
            from scipy import signal  # motion artefacts (off by default) only

            acc = np.broadcast_to(np.asarray(hand_acc_m_s2, dtype=float), (n,))
            band, self._art_zi = signal.sosfilt(self._art_sos, acc, zi=self._art_zi)
            x += self._art_gain * band[:, None] * self._art_coupling
        self._n += n
        return x
