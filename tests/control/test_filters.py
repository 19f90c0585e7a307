"""Streaming Butterworth filters: responses against the analytic Butterworth, chunking, start-up, validation."""

from __future__ import annotations

import math
import warnings

import numpy as np
import pytest
from scipy import signal

from backend.control.filters import FilterDesignError, FilterWarning, SosFilter, butter_sos

FS = 2000.0


def analog_lowpass_mag(f_hz: np.ndarray, fc_hz: float, order: int) -> np.ndarray:
    """|H| of the analog Butterworth low-pass: 1 / sqrt(1 + (f/fc)^(2n))."""
    return 1.0 / np.sqrt(1.0 + (np.asarray(f_hz) / fc_hz) ** (2 * order))


def bilinear_lowpass_mag(f_hz: np.ndarray, fc_hz: float, order: int, fs_hz: float) -> np.ndarray:
    """|H| of the bilinear-transformed Butterworth with the cutoff prewarped (what butter designs)."""
    ratio = np.tan(np.pi * np.asarray(f_hz) / fs_hz) / np.tan(np.pi * fc_hz / fs_hz)
    return 1.0 / np.sqrt(1.0 + ratio ** (2 * order))


def bilinear_bandpass_mag(
    f_hz: np.ndarray, band_hz: tuple[float, float], order: int, fs_hz: float
) -> np.ndarray:
    """|H| of the prewarped band-pass Butterworth: low-pass prototype at (Ω² − Ω0²)/(Ω·B)."""
    w = np.tan(np.pi * np.asarray(f_hz) / fs_hz)
    wl, wh = (math.tan(math.pi * e / fs_hz) for e in band_hz)
    ratio = (w**2 - wl * wh) / (w * (wh - wl))
    return 1.0 / np.sqrt(1.0 + ratio ** (2 * order))


def sine_amplitude(y: np.ndarray, f_hz: float, fs_hz: float) -> float:
    """Amplitude of the f_hz component of y by least squares on sin and cos."""
    t = np.arange(y.size) / fs_hz
    basis = np.column_stack([np.sin(2 * np.pi * f_hz * t), np.cos(2 * np.pi * f_hz * t)])
    coef, *_ = np.linalg.lstsq(basis, y, rcond=None)
    return float(np.hypot(*coef))


# --------------------------------------------------------------------------- responses


@pytest.mark.parametrize("order", [1, 2, 4])
def test_lowpass_magnitude_matches_butterworth(order: int) -> None:
    fc = 50.0
    sos = butter_sos(order, fc, "lowpass", FS)
    freqs = np.array([2.0, 10.0, 25.0, 50.0, 75.0, 100.0])  # all <= fs/20: far from Nyquist
    _, h = signal.sosfreqz(sos, worN=freqs, fs=FS)
    mag = np.abs(h)
    # The design is exactly the prewarped bilinear Butterworth ...
    np.testing.assert_allclose(
        mag, bilinear_lowpass_mag(freqs, fc, order, FS), rtol=1e-9, atol=1e-12
    )
    # ... and close to the analog one: for f <= fs/20 the frequency warp tan(x)/x - 1 is below
    # 0.9 %, and |dH/d ln f| <= 0.385·order, so |ΔH| <= 0.0035·order.
    np.testing.assert_allclose(mag, analog_lowpass_mag(freqs, fc, order), atol=0.0035 * order)
    # -3 dB at the cutoff (exact because the cutoff is prewarped).
    assert 20 * math.log10(mag[freqs == fc][0]) == pytest.approx(-10 * math.log10(2.0), abs=1e-9)


def test_bandpass_magnitude_matches_butterworth() -> None:
    band = (30.0, 450.0)
    sos = butter_sos(2, band, "bandpass", FS)
    assert sos.shape == (2, 6)  # a 2nd-order band-pass is a 4th-order filter: two biquads
    freqs = np.array([5.0, 15.0, 30.0, 60.0, 116.2, 200.0, 450.0])
    _, h = signal.sosfreqz(sos, worN=freqs, fs=FS)
    mag = np.abs(h)
    np.testing.assert_allclose(
        mag, bilinear_bandpass_mag(freqs, band, 2, FS), rtol=1e-9, atol=1e-12
    )
    np.testing.assert_allclose(mag[[2, 6]], 1 / math.sqrt(2), rtol=1e-9)  # -3 dB at both edges
    centre = math.sqrt(band[0] * band[1])  # analog centre frequency, gain ~1 there
    _, hc = signal.sosfreqz(sos, worN=[centre], fs=FS)
    assert abs(hc[0]) == pytest.approx(1.0, abs=0.01)


def test_paper_band_design_is_the_prewarped_butterworth() -> None:
    with pytest.warns(FilterWarning, match="950"):
        sos = butter_sos(2, (30.0, 950.0), "bandpass", FS)
    freqs = np.array([10.0, 30.0, 100.0, 300.0, 600.0, 950.0])
    _, h = signal.sosfreqz(sos, worN=freqs, fs=FS)
    np.testing.assert_allclose(
        np.abs(h), bilinear_bandpass_mag(freqs, (30.0, 950.0), 2, FS), rtol=1e-9, atol=1e-12
    )


@pytest.mark.parametrize("mode", ["block", "step"])
def test_filtering_sines_gives_the_butterworth_gain(mode: str) -> None:
    """The running filter (not only the design) attenuates sines by the analytic |H|."""
    fc, order = 50.0, 2
    sos = butter_sos(order, fc, "lowpass", FS)
    n = 8000
    t = np.arange(n) / FS
    freqs = [10.0, 50.0, 100.0]
    x = np.column_stack([np.sin(2 * np.pi * f * t) for f in freqs])
    filt = SosFilter(sos, n_channels=3)
    y = filt.process(x) if mode == "block" else np.vstack([filt.step(row) for row in x])
    settle = 2000  # 1 s: the transient of a 50 Hz filter is long gone
    for c, f in enumerate(freqs):
        amp = sine_amplitude(y[settle:, c], f, FS)
        assert amp == pytest.approx(bilinear_lowpass_mag(np.array(f), fc, order, FS), rel=1e-3)


# --------------------------------------------------------------------------- streaming


def reference(sos: np.ndarray, x: np.ndarray) -> np.ndarray:
    """Whole-signal scipy filtering from the steady state of the first sample."""
    zi = signal.sosfilt_zi(sos)[:, :, None] * x[0][None, None, :]
    y, _ = signal.sosfilt(sos, x, axis=0, zi=zi)
    return y


UNEVEN = [1, 2, 27, 26, 28, 64, 65, 3, 200, 1, 7, 500, 13]


@pytest.mark.parametrize(
    ("order", "cutoff", "btype"),
    [
        (2, (30.0, 950.0), "bandpass"),
        (2, 50.0, "lowpass"),
        (4, 20.0, "highpass"),
        (2, 1.0, "lowpass"),
    ],
)
def test_uneven_chunks_blocks_and_samples_equal_whole_signal(order, cutoff, btype) -> None:
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", FilterWarning)
        sos = butter_sos(order, cutoff, btype, FS)
    rng = np.random.default_rng(7)
    x = rng.standard_normal((3000, 4)) * [1e-4, 2e-4, 5e-5, 1e-3] + [1e-3, -2e-3, 0.0, 5e-3]
    want = reference(sos, x)
    scale = np.abs(want).max()

    blocks = SosFilter(sos, n_channels=4)
    out, i, k = [], 0, 0
    while i < len(x):
        n = UNEVEN[k % len(UNEVEN)]
        out.append(blocks.process(x[i : i + n]))
        i, k = i + n, k + 1
    # 1e-8 of full scale: the block path sums the same terms in another order, and a 1 Hz
    # low-pass at 2 kHz (poles 0.998) amplifies rounding by ~1e5.
    np.testing.assert_allclose(np.vstack(out), want, rtol=0, atol=1e-8 * scale)

    samples = SosFilter(sos, n_channels=4)
    got = np.vstack([samples.step(row) for row in x])
    np.testing.assert_allclose(got, want, rtol=0, atol=1e-12 * scale)

    mixed = SosFilter(sos, n_channels=4)
    out, i, k = [], 0, 0
    while i < len(x):
        n = UNEVEN[k % len(UNEVEN)]
        if k % 2:
            out.extend(np.asarray(mixed.step(row))[None, :] for row in x[i : i + n])
        else:
            out.append(mixed.process(x[i : i + n]))
        i, k = i + n, k + 1
    np.testing.assert_allclose(np.vstack(out), want, rtol=0, atol=1e-8 * scale)


def test_single_channel_shapes_and_scalar_step() -> None:
    sos = butter_sos(2, 50.0, "lowpass", FS)
    rng = np.random.default_rng(1)
    x = rng.standard_normal(500)
    want = reference(sos, x[:, None])[:, 0]
    f = SosFilter(sos)
    y = f.process(x[:100])
    assert y.shape == (100,)
    rest = [f.step(float(v)) for v in x[100:]]
    assert all(isinstance(v, float) for v in rest)
    np.testing.assert_allclose(np.concatenate([y, rest]), want, atol=1e-12)


# --------------------------------------------------------------------------- start-up


@pytest.mark.parametrize("mode", ["block", "step"])
def test_steady_state_start_has_no_transient(mode: str) -> None:
    level = np.array([1.5, -2e-3, 0.0, 3e-4])
    x = np.tile(level, (400, 1))
    with pytest.warns(FilterWarning):
        bp = SosFilter(butter_sos(2, (30.0, 950.0), "bandpass", FS), n_channels=4)
    lp = SosFilter(butter_sos(2, 50.0, "lowpass", FS), n_channels=4)
    if mode == "block":
        y_bp, y_lp = bp.process(x), lp.process(x)
    else:
        y_bp = np.vstack([bp.step(r) for r in x])
        y_lp = np.vstack([lp.step(r) for r in x])
    # A band-pass has zero DC gain: a constant input gives zero output from the first sample.
    np.testing.assert_allclose(y_bp, 0.0, atol=1e-12)
    # A low-pass has unit DC gain: the output is the input level from the first sample.
    np.testing.assert_allclose(y_lp, x, rtol=1e-12, atol=1e-15)


def test_reset_with_level_overrides_first_sample_start() -> None:
    sos = butter_sos(2, 50.0, "lowpass", FS)
    f = SosFilter(sos)
    f.reset(2.0)
    y = f.process(np.zeros(2000))
    # Started at rest at 2.0 and fed 0: the output decays from 2 (the step response, mirrored).
    step = signal.sosfilt(sos, np.ones(2000))
    np.testing.assert_allclose(y, 2.0 * (1.0 - step), atol=1e-12)
    f.reset()
    assert not f.initialised
    np.testing.assert_allclose(f.process(np.full(10, 3.0)), 3.0, rtol=1e-12)


def test_reset_per_channel_levels() -> None:
    f = SosFilter(butter_sos(2, 50.0, "lowpass", FS), n_channels=2)
    f.reset(np.array([1.0, -4.0]))
    np.testing.assert_allclose(f.step(np.array([1.0, -4.0])), [1.0, -4.0], rtol=1e-12)
    with pytest.raises(FilterDesignError, match="x0"):
        f.reset(np.array([1.0, 2.0, 3.0]))
    with pytest.raises(FilterDesignError, match="finite"):
        f.reset(math.nan)


# --------------------------------------------------------------------------- validation


def test_edge_at_or_above_nyquist_is_an_error_naming_the_limit() -> None:
    with pytest.raises(FilterDesignError, match=r"950 Hz.*fs/2 = 500 Hz"):
        butter_sos(2, (30.0, 950.0), "bandpass", 1000.0)
    with pytest.raises(FilterDesignError, match=r"fs/2 = 500 Hz"):
        butter_sos(2, 500.0, "lowpass", 1000.0)


def test_edge_above_045_fs_warns_and_below_does_not() -> None:
    with pytest.warns(FilterWarning, match="0.45"):
        butter_sos(2, 460.0, "lowpass", 1000.0)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        butter_sos(2, 440.0, "lowpass", 1000.0)
        butter_sos(2, (30.0, 450.0), "bandpass", 1000.0)
    with pytest.warns(FilterWarning):
        sos = butter_sos(2, (30.0, 950.0), "bandpass", 2000.0)  # valid at 2 kHz, but near Nyquist
    assert sos.shape == (2, 6)
    assert issubclass(FilterWarning, UserWarning)
    assert issubclass(FilterDesignError, ValueError)


@pytest.mark.parametrize(
    ("args", "match"),
    [
        ((0, 50.0, "lowpass", FS), "order"),
        ((True, 50.0, "lowpass", FS), "order"),
        ((2.0, 50.0, "lowpass", FS), "order"),
        ((2, 50.0, "notch", FS), "btype"),
        ((2, 50.0, "lowpass", 0.0), "fs_hz"),
        ((2, 50.0, "lowpass", math.inf), "fs_hz"),
        ((2, -5.0, "lowpass", FS), "> 0"),
        ((2, math.nan, "lowpass", FS), "finite"),
        ((2, (30.0, 50.0), "lowpass", FS), "one frequency"),
        ((2, 50.0, "bandpass", FS), r"\(low_hz, high_hz\)"),
        ((2, (300.0, 30.0), "bandpass", FS), "increasing"),
    ],
)
def test_bad_design_parameters(args, match) -> None:
    with pytest.raises(FilterDesignError, match=match):
        butter_sos(*args)


def test_bad_filter_construction_and_input_shapes() -> None:
    sos = butter_sos(2, 50.0, "lowpass", FS)
    with pytest.raises(FilterDesignError, match="n_sections"):
        SosFilter(np.ones((2, 5)))
    with pytest.raises(FilterDesignError, match="finite"):
        SosFilter(np.full((1, 6), math.nan))
    with pytest.raises(FilterDesignError, match="a0"):
        SosFilter(np.array([[1.0, 0, 0, 0.0, 0, 0]]))
    with pytest.raises(FilterDesignError, match="n_channels"):
        SosFilter(sos, n_channels=0)
    f = SosFilter(sos, n_channels=4)
    with pytest.raises(FilterDesignError, match=r"\(n, 4\)"):
        f.process(np.zeros((10, 3)))
    with pytest.raises(FilterDesignError, match=r"\(n, 4\)"):
        f.process(np.zeros(10))
    with pytest.raises(FilterDesignError, match="scalar"):
        f.step(1.0)
    with pytest.raises(FilterDesignError, match="4 values"):
        f.step(np.zeros(3))
    assert f.process(np.zeros((0, 4))).shape == (0, 4)
    assert not f.initialised  # an empty block does not start the filter


def test_non_normalised_sos_rows_are_normalised() -> None:
    sos = butter_sos(2, 50.0, "lowpass", FS)
    scaled = sos * 3.0  # same filter, a0 = 3
    x = np.random.default_rng(2).standard_normal(300)
    np.testing.assert_allclose(SosFilter(scaled).process(x), SosFilter(sos).process(x), atol=1e-14)


def test_a_repeated_design_is_the_same_filter_and_a_private_copy() -> None:
    """butter_sos remembers its designs (a trial start in the RT loop repeats one): the same
    coefficients as scipy's, and the caller may modify what it gets."""
    from scipy import signal as _signal

    from backend.control.filters import butter_sos as _design

    a = _design(2, 0.5, "lowpass", 2000.0)
    a[0, 0] = 99.0
    b = _design(2, 0.5, "lowpass", 2000.0)
    assert np.array_equal(b, _signal.butter(2, 0.5, btype="lowpass", output="sos", fs=2000.0))
