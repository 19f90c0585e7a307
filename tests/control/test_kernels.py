"""The compiled EMG chain (backend/control/_kernels.py) against the pure-Python reference paths."""

from __future__ import annotations

import math

import numpy as np
import pytest

from backend.control.emg import EmgChain, EmgChainConfig, Normalization
from core import jit

pytest.importorskip("numba")


@pytest.fixture
def kernels(monkeypatch: pytest.MonkeyPatch):
    def use(flag: bool) -> None:
        monkeypatch.setattr(jit, "ENABLED", flag)

    return use


def _emg(n: int, seed: int = 0) -> np.ndarray:
    rng = np.random.default_rng(seed)
    # a DC offset, so the start-up initialisation matters, plus wide-band noise of EMG size
    return 2e-4 + 1e-4 * rng.standard_normal((n, 4))


def _chunks(x: np.ndarray, seed: int) -> list[np.ndarray]:
    rng = np.random.default_rng(seed)
    out, i = [], 0
    while i < x.shape[0]:
        k = int(rng.integers(1, 40))
        out.append(x[i : i + k])
        i += k
    return out


@pytest.mark.parametrize("norm", [None, Normalization(rest_v=np.full(4, 1e-5), mvc_v=np.full(4, 2e-4))])
def test_compiled_blocks_are_bit_identical_to_the_per_sample_path(kernels, norm) -> None:
    x = _emg(3000)
    ref = EmgChain(EmgChainConfig(fs_hz=2000.0, n_channels=4), norm)
    want = np.array([ref.step(row) for row in x])
    kernels(True)
    fast = EmgChain(EmgChainConfig(fs_hz=2000.0, n_channels=4), norm)
    got = np.vstack([fast.process(c) for c in _chunks(x, 1)])
    assert np.array_equal(got, want)


def test_compiled_blocks_match_the_matrix_block_path_to_rounding(kernels) -> None:
    x = _emg(4000, seed=2)
    kernels(False)
    ref = EmgChain(EmgChainConfig(fs_hz=2000.0, n_channels=4))
    want = np.vstack([ref.process(x[i : i + 4]) for i in range(0, x.shape[0], 4)])
    kernels(True)
    fast = EmgChain(EmgChainConfig(fs_hz=2000.0, n_channels=4))
    got = np.vstack([fast.process(x[i : i + 4]) for i in range(0, x.shape[0], 4)])
    assert not np.array_equal(got, want)  # two different evaluation orders...
    np.testing.assert_allclose(got, want, rtol=0, atol=1e-12 * np.abs(want).max())  # ...same values


def test_compiled_and_reference_paths_share_the_filter_state(kernels) -> None:
    """Alternating kernel blocks and per-sample steps on one chain equals the per-sample path."""
    x = _emg(400, seed=3)
    ref = EmgChain(EmgChainConfig(fs_hz=2000.0, n_channels=4))
    want = np.array([ref.step(row) for row in x])
    kernels(True)
    mixed = EmgChain(EmgChainConfig(fs_hz=2000.0, n_channels=4))
    got = []
    for i in range(0, 400, 8):
        got.append(mixed.process(x[i : i + 4]))
        got.extend(mixed.step(row)[None, :] for row in x[i + 4 : i + 8])
    assert np.array_equal(np.vstack(got), want)
    mixed.reset()  # the reset re-arms the start-up on the compiled path too
    np.testing.assert_array_equal(mixed.process(x[:50]), want[:50])


def test_read_only_and_strided_input_do_not_compile_new_specialisations(kernels) -> None:
    """A device buffer (read-only), a strided view or float32 would otherwise make numba compile
    on the spot: seconds of stall in the RT loop."""
    from backend.control import _kernels as kn

    kernels(True)
    chain = EmgChain(EmgChainConfig(fs_hz=2000.0, n_channels=4))
    x = _emg(64, seed=4)
    chain.process(x[:8])
    before = len(kn.emg_envelope.signatures)
    ro = x[8:16].copy()
    ro.flags.writeable = False
    chain.process(ro)
    chain.process(np.asfortranarray(x[16:24]))
    chain.process(x[24:40:2])
    chain.step(x[40])
    assert len(kn.emg_envelope.signatures) == before == 1


@pytest.mark.parametrize("norm", [None, Normalization(rest_v=np.full(4, 1e-5), mvc_v=np.full(4, 2e-4))])
def test_process_block_is_process_through_resets_reference_steps_and_normalisation(kernels, norm) -> None:
    """The tick's shortcut (EmgChain.process_block) gives the per-sample path's numbers while the
    filters' state moves between the compiled call, the reference's lists, a reset and a steady start."""
    x = _emg(1200, seed=4)
    ref = EmgChain(EmgChainConfig(fs_hz=2000.0, n_channels=4), norm)
    want = np.array([ref.step(row) for row in x])
    chain = EmgChain(EmgChainConfig(fs_hz=2000.0, n_channels=4), norm)
    got = []
    for i in range(0, 1200, 8):
        kernels(True)
        got.append(chain.process_block(np.ascontiguousarray(x[i : i + 4])))
        if i % 32 == 0:
            kernels(False)  # per-sample steps in the filters' lists
        got.extend(chain.step(row)[None, :] for row in x[i + 4 : i + 8])
    assert np.array_equal(np.vstack(got), want)
    kernels(True)
    chain.reset()  # a new state array: the shortcut does not apply, the start-up runs again
    np.testing.assert_array_equal(chain.process_block(np.ascontiguousarray(x[:50])), want[:50])
    chain.set_normalization(None)
    plain = EmgChain(EmgChainConfig(fs_hz=2000.0, n_channels=4))
    plain.process(x[:50])
    np.testing.assert_array_equal(chain.process_block(np.ascontiguousarray(x[50:54])), plain.process(x[50:54]))


def test_process_block_checked_refuses_a_block_with_a_bad_sample_and_leaves_the_state(kernels) -> None:
    kernels(True)
    x = _emg(40, seed=5)
    chain = EmgChain(EmgChainConfig(fs_hz=2000.0, n_channels=4))
    ref = EmgChain(EmgChainConfig(fs_hz=2000.0, n_channels=4))
    assert chain.process_block_checked(np.ascontiguousarray(x[:4]), 1.0) is None  # no shortcut yet
    np.testing.assert_array_equal(chain.process_block(np.ascontiguousarray(x[:4])), ref.process(x[:4]))
    for bad in (math.nan, 1.0, -1.0, math.inf):
        b = x[4:8].copy()
        b[2, 1] = bad
        assert chain.process_block_checked(b, 1.0) is None
    np.testing.assert_array_equal(chain.process_block_checked(np.ascontiguousarray(x[4:8]), 1.0), ref.process(x[4:8]))
