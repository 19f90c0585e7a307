"""benchmarks/compare_subjects.py under an exercise preset: J for every weight vector rebuilt
from one trial's activations equals ``backend.rt.runner.landscape`` run with that weight vector."""

from __future__ import annotations

import importlib.util
from pathlib import Path

import numpy as np
import pytest

from backend.rt.runner import landscape

ROOT = Path(__file__).resolve().parents[1]


def test_rebuilt_landscape_equals_runner_landscape_for_other_weights() -> None:
    spec = importlib.util.spec_from_file_location("compare_subjects", ROOT / "benchmarks" / "compare_subjects.py")
    assert spec is not None and spec.loader is not None
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    weights = [[1.0, 5.0, 3.0, 5.0], [1.0, 1.0, 5.0, 5.0]]
    th = np.array([30.0])
    js, act, rms = mod.tick_landscape("default", "resist", weights, th, revs=1)
    direct, direct_rms = landscape(tuple(weights[1]), np.radians(th), subject="default",
                                   measure_revolutions=1, exercise="resist", return_tracking=True)
    assert js[1, 0] == pytest.approx(direct[0], rel=1e-9)  # the second vector was never run by the tick
    assert js[0, 0] != pytest.approx(js[1, 0], rel=1e-3)
    assert rms[0] == pytest.approx(direct_rms[0], rel=1e-9)
    assert act.shape == (1, 4) and np.all(act > 0)
