"""The array-based convergence detector (and its compiled update_many) against the deque-based
implementation it replaced (tests/control/_convergence_deque.py): the same declarations, results
and state, sample by sample and in blocks, across non-finite samples, wraps and ring growth."""

from __future__ import annotations

import math

import numpy as np
import pytest

from backend.control import convergence
from backend.control._convergence_run import S_CAP
from backend.control.convergence import ConvergenceDetector, ConvergenceError
from core import jit
from tests.control._convergence_deque import DequeConvergenceDetector


def _series(rng: np.random.Generator, n: int) -> tuple[np.ndarray, np.ndarray]:
    t = np.cumsum(rng.choice([5e-4, 5e-4, 5e-4, 1e-3, 0.0], n))
    th = np.cumsum(rng.normal(0.0, rng.choice([0.002, 0.01, 0.05]), n)) + rng.uniform(-1.5, 1.5)
    th = (th + 0.5 * math.pi) % math.pi - 0.5 * math.pi  # wrapped on (−π/2, π/2]: exercises the unwrap
    for _ in range(int(rng.integers(0, 4))):
        th[int(rng.integers(0, n))] = rng.choice([math.nan, math.inf])
    return t, th


def _state(d: object) -> tuple[object, ...]:
    return (d._index, d._start, d._sum, d._last_raw, d._last_unwrapped, list(d._win), list(d._maxq),  # type: ignore[attr-defined]
            list(d._minq), d.settled_since_s, d.result())  # type: ignore[attr-defined]


@pytest.mark.parametrize("cap0", [4096, 8])
@pytest.mark.parametrize("mode", ["python", "compiled", "arrays-in-python"])
def test_array_detector_equals_the_deque_detector(cap0: int, mode: str, monkeypatch: pytest.MonkeyPatch) -> None:
    """``python``: kernels off (the state in lists); ``compiled``: arrays and the kernel;
    ``arrays-in-python``: built with the kernels on, fed with them off (the Python step on arrays)."""
    if mode != "python" and not jit.ENABLED:
        pytest.skip("kernels are off (MYOSEEK_KERNELS=0)")
    monkeypatch.setattr(jit, "ENABLED", mode != "python")
    monkeypatch.setattr(convergence, "_CAP0", cap0)
    rng = np.random.default_rng(3)
    n_declared = 0
    for trial in range(40):
        n = int(rng.integers(200, 6000))
        t, th = _series(rng, n)
        kw = dict(band_rad=float(rng.uniform(0.02, 0.3)), hold_s=float(rng.uniform(0.05, 1.5)))
        if trial % 5 == 0:
            kw["wrap_period_rad"] = None
        ref, one, blk = DequeConvergenceDetector(**kw), ConvergenceDetector(**kw), ConvergenceDetector(**kw)
        if mode == "arrays-in-python":
            monkeypatch.setattr(jit, "ENABLED", False)
        declared_ref = declared = -1
        i = 0
        tl, thl = t.tolist(), th.tolist()
        for j in range(n):
            was = ref.converged
            if ref.update(tl[j], thl[j]) and not was:
                declared_ref = j
            assert one.update(tl[j], thl[j]) == ref.converged
            if j % 97 == 0:
                assert _state(one) == _state(ref)
        while i < n:
            m = int(rng.integers(1, 9))
            if i % 2:
                k = blk.update_many(t[i:i + m], th[i:i + m])  # arrays
            else:
                k = blk.update_many(tl[i:i + m], thl[i:i + m])  # lists
            if k >= 0:
                assert declared == -1
                declared = i + k
            i += m
        assert declared == declared_ref
        assert _state(one) == _state(ref)
        assert _state(blk) == _state(ref)
        n_declared += declared >= 0
        one.reset()
        ref.reset()
        assert _state(one) == _state(ref)
        if mode == "arrays-in-python":
            monkeypatch.setattr(jit, "ENABLED", True)
    assert 5 <= n_declared <= 35


def test_reserve_keeps_declarations_and_avoids_growth(monkeypatch: pytest.MonkeyPatch) -> None:
    """A reserved detector declares at the same sample with the same result as one that grows
    its rings, and never grows while a stretch fits (the tick's trial reserves hold_s/dt + 2)."""
    dt = 1.0 / 2000.0
    n = 30000
    t = np.arange(n) * dt
    rng = np.random.default_rng(7)
    theta = 0.3 + 0.02 * rng.standard_normal(n)  # settled: declared 10 s after the first sample
    a = ConvergenceDetector(hold_s=10.0)
    b = ConvergenceDetector(hold_s=10.0)
    b.reserve(int(math.ceil(10.0 / dt)) + 2)
    grown = []
    real_grow = ConvergenceDetector._grow

    def counting_grow(self: ConvergenceDetector) -> None:
        grown.append(self is b)
        real_grow(self)

    monkeypatch.setattr(ConvergenceDetector, "_grow", counting_grow)
    ia = next(i for i in range(n) if a.update(float(t[i]), float(theta[i])))
    ib = next(i for i in range(n) if b.update(float(t[i]), float(theta[i])))
    assert ia == ib == 20000
    assert (a.solution_rad, a.declared_at_s, a.window_start_s) == (b.solution_rad, b.declared_at_s, b.window_start_s)
    assert grown and not any(grown)  # a grew its rings, b never did
    # reserved in the middle of a stretch: the rings grow with their contents kept
    c = ConvergenceDetector(hold_s=10.0)
    for i in range(5000):
        assert not c.update(float(t[i]), float(theta[i]))
    c.reserve(40000)
    assert int(c._st[S_CAP]) >= 40000
    ic = next(i for i in range(5000, n) if c.update(float(t[i]), float(theta[i])))
    assert ic == ia and c.solution_rad == a.solution_rad and c.window_start_s == a.window_start_s
    with pytest.raises(ConvergenceError, match="whole number >= 1"):
        b.reserve(0)


def test_trial_reserves_its_detector() -> None:
    from backend.rt.tick import TickSettings
    from backend.rt.trial import RunningTrial, TrialConfig

    run = RunningTrial(TrialConfig(trial_id=1), TickSettings(), lambda *a, **k: None)
    assert int(run.detector._st[S_CAP]) >= run.detector.hold_s / run.dt + 2


def test_criterion_reads_only_slots_it_wrote() -> None:
    """reserve() leaves its ring unzeroed: poison it with NaN and the declarations must equal a
    zeroed detector's through stretch restarts, a NaN reset, π-wraps and a declaration."""
    if not jit.ENABLED:
        pytest.skip("the array state exists with the kernels on (lists otherwise)")
    dt = 1.0 / 2000.0
    rng = np.random.default_rng(11)
    n = 60000
    t = np.arange(n) * dt
    theta = np.where(t < 6.0, 1.4 * np.sin(2.0 * t), 1.55 + 0.03 * rng.standard_normal(n))  # wraps by π
    theta = (theta + math.pi / 2) % math.pi - math.pi / 2
    theta[15000] = np.nan
    a = ConvergenceDetector(hold_s=10.0)
    b = ConvergenceDetector(hold_s=10.0)
    b.reserve(20002)
    b._ring[:] = np.nan
    da = [a.update(float(t[i]), float(theta[i])) for i in range(n)]
    db = [b.update(float(t[i]), float(theta[i])) for i in range(n)]
    assert da == db and any(da)
    assert (a.solution_rad, a.declared_at_s, a.window_start_s) == (b.solution_rad, b.declared_at_s, b.window_start_s)
