"""core.butterworth: the numpy Butterworth design is scipy.signal.butter's, byte for byte.

The telemetry rows depend on these coefficients, so equality here is exact (``tobytes``, signed
zeros included), over every order the project accepts, the four band types, random edges over
the whole band and several sample rates, and the designs the project itself makes.
"""

from __future__ import annotations

import numpy as np
import pytest
from scipy import signal

from core.butterworth import KINDS, butter_sos, sosfilt_zi

RATES = (2000.0, 1000.0, 2148.1481, 250.0, 44100.0)


def _same(got: np.ndarray, want: np.ndarray) -> bool:
    return got.dtype == want.dtype and got.shape == want.shape and got.tobytes() == want.tobytes()


def _cases(seed: int, per_rate: int) -> list[tuple[int, object, str, float]]:
    rng = np.random.default_rng(seed)
    out: list[tuple[int, object, str, float]] = []
    for order in range(1, 21):
        for fs in RATES:
            for _ in range(per_rate):
                f = float(rng.uniform(0.001, 0.499) * fs)
                lo, hi = (float(x) for x in np.sort(rng.uniform(0.001, 0.499, 2)) * fs)
                out += [(order, f, "lowpass", fs), (order, f, "highpass", fs),
                        (order, [lo, hi], "bandpass", fs), (order, [lo, hi], "bandstop", fs)]
    return out


@pytest.mark.parametrize("seed", [0, 1])
def test_designs_and_initial_states_equal_scipy_over_orders_bands_and_rates(seed: int) -> None:
    bad = []
    for order, edges, kind, fs in _cases(seed, 1):
        want = signal.butter(order, edges, kind, output="sos", fs=fs)
        got = butter_sos(order, edges, kind, fs)
        if not (_same(got, want) and _same(sosfilt_zi(got), signal.sosfilt_zi(want))):
            bad.append((order, edges, kind, fs))
    assert not bad, f"{len(bad)} designs differ from scipy's, e.g. {bad[:3]}"


@pytest.mark.parametrize(("order", "edges", "kind", "fs"), [
    (4, [20.0, 450.0], "bandpass", 2000.0),  # the EMG chain's band-pass
    (2, [20.0, 450.0], "bandpass", 2000.0),
    (4, 6.0, "lowpass", 2000.0),  # the envelope low-pass
    (2, 6.0, "lowpass", 2000.0),
    (2, 0.5, "lowpass", 2000.0),  # an objective's output low-pass
    (1, 2.0, "lowpass", 500.0),
    (2, [1.0, 10.0], "bandpass", 2000.0),  # the synthesiser's motion-artefact band
    (20, 1e-3, "lowpass", 2000.0),  # the extremes the design accepts
    (20, 999.99, "highpass", 2000.0),
    (20, [1e-3, 999.99], "bandstop", 2000.0),
    (np.int64(3), np.float64(7.0), "highpass", np.float64(300.0)),
    (5, np.array([3.0, 9.0]), "bandpass", 100),
])
def test_the_projects_designs_and_the_extremes_equal_scipy(order, edges, kind, fs) -> None:
    want = signal.butter(order, edges, kind, output="sos", fs=fs)
    got = butter_sos(order, edges, kind, fs)
    assert _same(got, want)
    assert _same(sosfilt_zi(got), signal.sosfilt_zi(want))


def test_sosfilt_zi_equals_scipy_for_sections_that_are_not_normalised() -> None:
    rng = np.random.default_rng(3)
    for _ in range(50):
        sos = butter_sos(int(rng.integers(1, 9)), float(rng.uniform(1, 900)), "lowpass", 2000.0)
        sos = sos * rng.uniform(0.5, 2.0, (sos.shape[0], 1))  # a0 != 1
        assert _same(sosfilt_zi(sos), signal.sosfilt_zi(sos))
    ints = np.array([[1, 2, 1, 2, 1, 0]])
    assert _same(sosfilt_zi(ints), signal.sosfilt_zi(ints))


@pytest.mark.parametrize(("args", "match"), [
    ((0, 10.0, "lowpass", 2000.0), "order"),
    ((21, 10.0, "lowpass", 2000.0), "order"),
    ((2, 10.0, "notch", 2000.0), "kind"),
    ((2, [10.0, 20.0], "lowpass", 2000.0), "one edge"),
    ((2, 10.0, "bandpass", 2000.0), "two edges"),
    ((2, 1000.0, "lowpass", 2000.0), "fs/2"),
    ((2, 0.0, "highpass", 2000.0), "fs/2"),
    ((2, [30.0, 20.0], "bandpass", 2000.0), "increasing"),
])
def test_bad_arguments_are_refused(args, match) -> None:
    with pytest.raises(ValueError, match=match):
        butter_sos(*args)


def test_kinds_are_the_four_band_types() -> None:
    assert set(KINDS) == {"lowpass", "highpass", "bandpass", "bandstop"}
    with pytest.raises(ValueError):
        sosfilt_zi(np.zeros((2, 5)))
