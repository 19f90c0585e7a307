"""A full-chain headless trial with the compiled kernels against the pure-Python reference."""

from __future__ import annotations

import numpy as np
import pytest

from backend.rt.runner import HeadlessSession
from core import jit

pytest.importorskip("numba")


def _rows(enabled: bool, monkeypatch: pytest.MonkeyPatch) -> np.ndarray:
    monkeypatch.setattr(jit, "ENABLED", enabled)
    sess = HeadlessSession(subject="default", seed=5, settle_s=1.0)
    try:
        run = sess.run_trial({"weights": [1, 5, 3, 5], "max_duration_s": 8.0,
                              "stop_on_convergence": False})
    finally:
        sess.close()
    assert run.rows is not None
    return run.rows


def test_compiled_trial_rows_equal_the_reference_within_rounding(monkeypatch) -> None:
    """Documented tolerance: every column within 1e-9 of its own scale (measured: ~1e-12 after
    20 s; the kernels reorder floating-point sums, they do not change the model)."""
    ref = _rows(False, monkeypatch)
    fast = _rows(True, monkeypatch)
    assert ref.shape == fast.shape
    assert not np.array_equal(ref, fast)  # the compiled path did run
    scale = 1.0 + np.abs(ref).max(axis=0)
    assert (np.abs(fast - ref) <= 1e-9 * scale).all()
