"""EMG chain: envelope of amplitude-modulated noise, streaming, normalisation, MVC, real recordings."""

from __future__ import annotations

import math
import warnings
from pathlib import Path

import numpy as np
import pytest
from scipy import signal

from backend.control.emg import (
    EmgChain,
    EmgChainConfig,
    EmgConfigError,
    Normalization,
    mvc_from_envelope,
    rest_from_envelope,
)
from backend.control.filters import FilterDesignError, FilterWarning

FS = 2000.0
REAL_EMG = Path(__file__).resolve().parents[2] / ".." / "shared" / "data" / "real-emg"
#: Group delay of a 2nd-order Butterworth low-pass at DC: sqrt(2) / (2π fc).
LP_DELAY_S = math.sqrt(2.0) / (2.0 * math.pi * 50.0)


def paper_chain(**kw) -> EmgChain:
    """The paper's chain (its 950 Hz edge is above 0.45·fs at 2 kHz: the warning is expected)."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", FilterWarning)
        return EmgChain(EmgChainConfig(**kw))


def test_default_chain_is_the_papers_and_silent_but_other_warped_bands_warn() -> None:
    cfg = EmgChainConfig()
    assert (cfg.fs_hz, cfg.band_hz, cfg.band_order, cfg.lowpass_hz, cfg.lowpass_order) == (
        2000.0,
        (30.0, 950.0),
        2,
        50.0,
        2,
    )
    with warnings.catch_warnings():
        warnings.simplefilter("error", FilterWarning)  # the documented default says nothing
        EmgChain()
    with pytest.warns(FilterWarning, match="920"):  # a band someone configured: warned
        EmgChain(EmgChainConfig(band_hz=(30.0, 920.0)))


def bandpass_power_fraction(chain: EmgChain, lo_hz: float, hi_hz: float) -> float:
    """Fraction of a flat-spectrum noise's power in [lo, hi] Hz that the chain's band-pass keeps."""
    assert chain._bp is not None
    freqs = np.linspace(lo_hz, hi_hz, 4001)
    _, h = signal.sosfreqz(chain._bp.sos, worN=freqs, fs=chain.config.fs_hz)
    return float(np.mean(np.abs(h) ** 2))


def band_limited_noise(rng: np.random.Generator, n: int, lo_hz: float, hi_hz: float) -> np.ndarray:
    """Unit-variance Gaussian noise with a flat spectrum between lo and hi Hz, nothing outside."""
    spec = np.fft.rfft(rng.standard_normal(n))
    f = np.fft.rfftfreq(n, 1.0 / FS)
    spec[(f < lo_hz) | (f > hi_hz)] = 0.0
    x = np.fft.irfft(spec, n)
    return x / x.std()


@pytest.mark.parametrize(("lo_hz", "hi_hz"), [(0.0, 1000.0), (80.0, 400.0)])
def test_envelope_of_steady_noise_is_the_rectified_gaussian_mean(
    lo_hz: float, hi_hz: float
) -> None:
    """E|x| = sqrt(2/π)·σ for Gaussian x; the band-pass keeps a computable share of the power."""
    rng = np.random.default_rng(11)
    sigma_v = 1e-4
    x = sigma_v * band_limited_noise(rng, 40000, lo_hz, hi_hz)
    chain = paper_chain(n_channels=1)
    env = chain.process(x[:, None])[:, 0]
    sigma_out = sigma_v * math.sqrt(bandpass_power_fraction(chain, lo_hz, hi_hz))
    expected = math.sqrt(2.0 / math.pi) * sigma_out
    # 18 s of samples: the estimate's own scatter is well under 1 %, so 5 % is a firm bound.
    assert env[4000:].mean() == pytest.approx(expected, rel=0.05)


def test_envelope_tracks_burst_modulated_noise() -> None:
    rng = np.random.default_rng(5)
    n = int(20 * FS)
    t = np.arange(n) / FS
    modulation = (
        0.05 + np.sin(np.pi * 0.5 * t) ** 4
    )  # a contraction every 2 s, near silence between
    x = 1e-4 * modulation[:, None] * rng.standard_normal((n, 4))
    env = paper_chain().process(x)
    skip, lag = int(0.5 * FS), round(LP_DELAY_S * FS)
    for c in range(4):
        r = np.corrcoef(env[skip + lag :, c], modulation[skip : n - lag])[0, 1]
        assert r > 0.95
    # The best-matching lag is the chain's few-ms delay (the 50 Hz low-pass: 4.5 ms).
    lags = np.arange(0, 41)
    score = [np.corrcoef(env[skip + k :, 0], modulation[skip : n - k])[0, 1] for k in lags]
    assert 1.0 <= lags[int(np.argmax(score))] / FS * 1e3 <= 12.0


def test_envelope_tracks_sinusoidal_modulation_at_the_lowpass_time_scale() -> None:
    """Per sample, the 50 Hz envelope of noise carries ~0.2σ of its own estimation noise;
    averaged over 20 ms (1/50 Hz) it follows the modulation closely."""
    rng = np.random.default_rng(8)
    n = int(20 * FS)
    t = np.arange(n) / FS
    modulation = 1.0 + 0.8 * np.sin(2 * np.pi * 0.5 * t)
    x = 1e-4 * modulation * rng.standard_normal(n)
    chain = paper_chain(n_channels=1)
    env = chain.process(x[:, None])[:, 0]
    skip, lag, b = int(0.5 * FS), round(LP_DELAY_S * FS), 40
    e = env[skip + lag :]
    m = modulation[skip : n - lag]
    k = e.size // b
    r_bins = np.corrcoef(e[: k * b].reshape(k, b).mean(1), m[: k * b].reshape(k, b).mean(1))[0, 1]
    assert r_bins > 0.95
    assert np.corrcoef(e, m)[0, 1] > 0.9
    # Amplitude: envelope / modulation is the rectified-Gaussian factor of the band-pass output.
    factor = (
        math.sqrt(2.0 / math.pi) * 1e-4 * math.sqrt(bandpass_power_fraction(chain, 0.0, 1000.0))
    )
    slope = float(np.dot(e, m) / np.dot(m, m))
    assert slope == pytest.approx(factor, rel=0.05)


def scipy_chain(cfg: EmgChainConfig, x: np.ndarray) -> np.ndarray:
    """The chain written directly with scipy (whole signal, steady-state starts)."""
    from backend.control.filters import butter_sos

    assert cfg.band_hz is not None and cfg.lowpass_hz is not None
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", FilterWarning)
        bp = butter_sos(cfg.band_order, cfg.band_hz, "bandpass", cfg.fs_hz)
    lp = butter_sos(cfg.lowpass_order, cfg.lowpass_hz, "lowpass", cfg.fs_hz)
    y, _ = signal.sosfilt(bp, x, axis=0, zi=signal.sosfilt_zi(bp)[:, :, None] * x[0])
    r = np.abs(y)
    env, _ = signal.sosfilt(lp, r, axis=0, zi=signal.sosfilt_zi(lp)[:, :, None] * r[0])
    return env


def test_blocks_samples_and_uneven_chunks_equal_the_whole_signal() -> None:
    rng = np.random.default_rng(3)
    x = 1e-4 * rng.standard_normal((3000, 4)) + np.array([2e-3, -1e-3, 0.0, 5e-4])  # DC offsets
    cfg = EmgChainConfig()
    want = scipy_chain(cfg, x)
    scale = np.abs(want).max()
    chain = paper_chain()
    out: list[np.ndarray] = []
    i, k = 0, 0
    sizes = [27, 1, 26, 28, 100, 5, 64, 65, 300]
    while i < len(x):
        n = sizes[k % len(sizes)]
        if k % 3 == 1:
            out.extend(chain.step(row)[None] for row in x[i : i + n])
        else:
            out.append(chain.process(x[i : i + n]))
        i, k = i + n, k + 1
    np.testing.assert_allclose(np.vstack(out), want, rtol=0, atol=1e-9 * scale)
    chain.reset()
    np.testing.assert_allclose(
        np.vstack([chain.step(r) for r in x]), want, rtol=0, atol=1e-12 * scale
    )


def test_dc_offset_gives_no_startup_transient() -> None:
    x = np.full((200, 4), 3e-3)  # electrode offset, no muscle activity
    np.testing.assert_allclose(paper_chain().process(x), 0.0, atol=1e-15)
    chain = paper_chain()
    np.testing.assert_allclose(np.vstack([chain.step(r) for r in x]), 0.0, atol=1e-15)


def test_normalisation_is_fraction_of_mvc_clipped() -> None:
    rest = np.array([1e-5, 2e-5, 1e-5, 0.0])
    mvc = np.array([1.1e-4, 2.2e-4, 5.1e-4, 1e-4])
    norm = Normalization(rest, mvc)
    env = np.array([[6e-5, 1.2e-4, 5e-6, 2e-4]])
    np.testing.assert_allclose(norm.apply(env), [[0.5, 0.5, 0.0, 1.2]], rtol=1e-12)
    # Through the chain: same input, same envelope, then the definition above.
    rng = np.random.default_rng(1)
    x = 1e-4 * rng.standard_normal((1000, 4))
    raw = paper_chain().process(x)
    chain = EmgChain(EmgChainConfig(), normalization=norm)
    want = np.clip((raw - rest) / (mvc - rest), 0.0, 1.2)
    np.testing.assert_allclose(chain.process(x), want, rtol=1e-12)
    chain.reset()
    np.testing.assert_allclose(np.vstack([chain.step(r) for r in x]), want, rtol=1e-9, atol=1e-15)


def test_normalisation_validation() -> None:
    with pytest.raises(EmgConfigError, match=r"mvc_v\[2\].*above rest_v\[2\]"):
        Normalization(np.array([1e-5, 1e-5, 3e-5, 1e-5]), np.array([1e-4, 1e-4, 2e-5, 1e-4]))
    with pytest.raises(EmgConfigError, match="same length"):
        Normalization(np.zeros(4), np.ones(3))
    with pytest.raises(EmgConfigError, match="finite"):
        Normalization(np.zeros(2), np.array([1.0, math.nan]))
    with pytest.raises(EmgConfigError, match="clip_max"):
        Normalization(np.zeros(2), np.ones(2), clip_max=0.0)
    with pytest.raises(EmgConfigError, match="2 channels, the chain has 4"):
        paper_chain().set_normalization(Normalization(np.zeros(2), np.ones(2)))


def test_mvc_is_the_max_of_the_moving_average_and_rest_the_mean() -> None:
    fs = 1000.0
    env = np.full(5000, 1.0)
    env[2000:3000] = 3.0  # a 1 s maximal effort
    assert mvc_from_envelope(env, fs, window_s=0.5) == pytest.approx(3.0)
    env[2400:2500] = 8.0  # a 0.1 s spike inside it: the best 0.5 s window holds it whole
    assert mvc_from_envelope(env, fs, window_s=0.5) == pytest.approx((0.1 * 8.0 + 0.4 * 3.0) / 0.5)
    two = np.column_stack([env, 2.0 * env])
    np.testing.assert_allclose(mvc_from_envelope(two, fs, 0.5), [4.0, 8.0])
    np.testing.assert_allclose(rest_from_envelope(np.array([[1.0, 2.0], [3.0, 6.0]])), [2.0, 4.0])
    norm = Normalization.from_calibration(np.full(100, 1.0), env, fs)
    assert norm.rest_v.tolist() == [1.0] and norm.mvc_v[0] == pytest.approx(4.0)
    with pytest.raises(EmgConfigError, match="shorter than one 0.5 s window"):
        mvc_from_envelope(np.ones(100), fs, 0.5)
    with pytest.raises(EmgConfigError, match="window_s"):
        mvc_from_envelope(env, fs, 0.0)


def test_chain_validation() -> None:
    with pytest.raises(EmgConfigError, match="n_channels"):
        EmgChainConfig(n_channels=0)
    with pytest.raises(EmgConfigError, match="fs_hz"):
        EmgChainConfig(fs_hz=-1.0)
    chain = paper_chain()
    with pytest.raises(EmgConfigError, match=r"\(n, 4\)"):
        chain.process(np.zeros((10, 3)))
    with pytest.raises(EmgConfigError, match=r"\(4,\)"):
        chain.step(np.zeros(3))


def test_stages_can_be_switched_off() -> None:
    x = np.array([[1.0, -2.0], [-3.0, 4.0]])
    chain = EmgChain(EmgChainConfig(n_channels=2, band_hz=None, lowpass_hz=None))
    np.testing.assert_allclose(chain.process(x), np.abs(x))
    chain = EmgChain(EmgChainConfig(n_channels=2, band_hz=None, lowpass_hz=None, rectify=False))
    np.testing.assert_allclose(chain.process(x), x)


# --------------------------------------------------------------------------- real recordings


def load_real(name: str) -> tuple[np.ndarray, float]:
    path = REAL_EMG / f"{name}.npz"
    if not path.exists():
        pytest.skip(f"real EMG recording {path} is absent (needs ../shared/data/real-emg)")
    with np.load(path) as data:
        return data["emg_v"].astype(np.float64), float(data["fs_hz"])


def real_chain(fs_hz: float) -> EmgChain:
    return EmgChain(EmgChainConfig(fs_hz=fs_hz, n_channels=1, band_hz=(30.0, 450.0)))


def test_paper_chain_refuses_a_1khz_source_and_adapts_cleanly() -> None:
    _, fs = load_real("emg_bursts")
    assert fs == 1000.0
    with pytest.raises(FilterDesignError, match=r"950 Hz.*500 Hz"):
        EmgChain(EmgChainConfig(fs_hz=fs))
    with pytest.warns(FilterWarning, match="450"):
        cfg = EmgChainConfig().adapted_to(fs)
    assert cfg.band_hz == (30.0, 450.0) and cfg.fs_hz == 1000.0 and cfg.lowpass_hz == 50.0
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        EmgChain(cfg)


def test_envelope_is_high_during_rms_detected_bursts() -> None:
    x, fs = load_real("emg_bursts")
    env = real_chain(fs).process(x[:, None])[:, 0]
    # Independent burst detector: 100 ms moving RMS of the raw signal above 3x its median.
    xc = x - x.mean()
    w = int(0.1 * fs)
    moving_rms = np.sqrt(np.convolve(xc**2, np.ones(w) / w, mode="same"))
    burst = moving_rms > 3.0 * np.median(moving_rms)
    edges = np.diff(np.concatenate([[0], burst.astype(int), [0]]))
    starts, stops = np.flatnonzero(edges == 1), np.flatnonzero(edges == -1)
    long_bursts = [(a, b) for a, b in zip(starts, stops, strict=True) if b - a >= 0.3 * fs]
    assert len(long_bursts) >= 8  # the recording's cyclic contractions
    rest_level = np.median(env[~burst])
    high = env > 3.0 * np.median(env)
    for a, b in long_bursts:
        assert env[a:b].mean() > 4.0 * rest_level
        assert high[a:b].mean() > 0.7
    assert (high == burst).mean() > 0.85


def test_envelope_amplitude_rises_with_fatigue() -> None:
    x, fs = load_real("emg_fatigue")
    env = real_chain(fs).process(x[:, None])[:, 0]
    n = int(20 * fs)
    # The recording ends with a few seconds of rest: compare the last 20 s of activity.
    active = np.flatnonzero(env > 0.25 * np.percentile(env, 99))
    end = int(active[-1])
    assert end > 100 * fs
    first, last = env[:n], env[end - n : end]
    assert last.mean() > 1.3 * first.mean()
    assert np.percentile(last, 90) > 1.3 * np.percentile(first, 90)
