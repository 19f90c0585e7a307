"""Convergence criterion (θ̂ within ±10° for >= 10 s) on constructed series."""

from __future__ import annotations

import math

import numpy as np
import pytest

from backend.control.convergence import (
    ConvergenceDetector,
    ConvergenceError,
    ConvergenceResult,
    analyze,
)

DEG = math.pi / 180.0
DT = 0.01  # 100 Hz keeps the series short; the criterion is rate-independent


def times(duration_s: float, dt: float = DT) -> np.ndarray:
    return np.arange(round(duration_s / dt) + 1) * dt


def brute_force(
    t: np.ndarray, theta: np.ndarray, band: float, hold: float
) -> tuple[int, int] | None:
    """Oracle straight from the definition: first k whose longest settled suffix j..k spans >= hold."""
    for k in range(t.size):
        j = k
        lo = hi = theta[k]
        while j > 0:
            lo2, hi2 = min(lo, theta[j - 1]), max(hi, theta[j - 1])
            if hi2 - lo2 > 2 * band:
                break
            lo, hi, j = lo2, hi2, j - 1
        if t[k] - t[j] >= hold - 1e-9:
            return j, k
    return None


def feed(det: ConvergenceDetector, t: np.ndarray, theta: np.ndarray) -> ConvergenceResult:
    for tk, vk in zip(t, theta, strict=True):
        det.update(float(tk), float(vk))
    return det.result()


def test_exponential_approach_converges_at_the_analytic_time() -> None:
    """θ = A e^(−t/τ): the settled stretch ending at T starts at t_j with θ(t_j) − θ(T) = 20°.
    Declaration at T = t_j + 10 s with A e^(−t_j/τ) (1 − e^(−10/τ)) = 20°."""
    amp, tau = 80.0 * DEG, 5.0
    t = times(40.0)
    theta = amp * np.exp(-t / tau)
    t_j = tau * math.log(amp * (1.0 - math.exp(-10.0 / tau)) / (20.0 * DEG))
    res = analyze(t, theta)
    assert res.converged and res.declared_at_s is not None and res.window_start_s is not None
    assert res.declared_at_s == pytest.approx(t_j + 10.0, abs=DT)
    assert res.window_start_s == pytest.approx(t_j, abs=DT)
    assert res.convergence_time_s == res.declared_at_s
    k0 = round(res.window_start_s / DT)
    k1 = round(res.declared_at_s / DT)
    assert res.solution_rad == pytest.approx(float(np.mean(theta[k0 : k1 + 1])), abs=1e-12)
    assert brute_force(t, theta, 10 * DEG, 10.0) == (k0, k1)


def test_settling_after_a_jump_is_declared_exactly_hold_later() -> None:
    t = times(30.0)
    # 60° until 5 s, then a ±9° wobble about 30°: the first settled sample is the one at 5 s
    # (60° is 30°..39° away from every later value), so the declaration comes 10 s later.
    theta = np.where(t < 5.0, 60.0 * DEG, 30.0 * DEG + 9.0 * DEG * np.sin(2 * np.pi * t / 3.0))
    res = analyze(t, theta)
    k5 = round(5.0 / DT)
    assert res.window_start_s == t[k5]
    assert res.declared_at_s == t[k5 + round(10.0 / DT)]
    assert res.solution_rad == pytest.approx(float(np.mean(theta[k5 : k5 + 1001])), abs=1e-12)
    assert brute_force(t, theta, 10 * DEG, 10.0) == (k5, k5 + 1000)


def test_constant_series_converges_at_hold_time_to_the_sample() -> None:
    dt = 5e-4  # the ESC rate: 20000 samples of 5e-4 s must count as 10 s despite rounding
    t = np.arange(30000) * dt
    res = analyze(t, np.full(t.size, 0.3))
    assert res.declared_at_s == t[20000]
    assert res.window_start_s == 0.0
    assert res.solution_rad == pytest.approx(0.3, abs=1e-12)


@pytest.mark.parametrize(
    "theta_fn",
    [
        lambda t: 30 * DEG * np.sin(2 * np.pi * t / 8.0),  # swings 60° in every 8 s
        lambda t: -60 * DEG + 2.5 * DEG * t,  # drifts 25° per 10 s
    ],
)
def test_never_converges(theta_fn) -> None:
    t = times(40.0)
    res = analyze(t, theta_fn(t))
    assert res == ConvergenceResult(converged=False)
    assert brute_force(t, theta_fn(t), 10 * DEG, 10.0) is None


def test_converges_late_after_a_long_search() -> None:
    t = times(70.0)
    rng = np.random.default_rng(0)
    searching = 35 * DEG + 40 * DEG * np.sin(2 * np.pi * t / 4.0)
    settled = -50 * DEG + 6 * DEG * np.sin(0.7 * t) + 1 * DEG * rng.standard_normal(t.size)
    theta = np.where(t < 40.0, searching, settled)
    res = analyze(t, theta)
    oracle = brute_force(t, theta, 10 * DEG, 10.0)
    assert res.converged and oracle is not None and res.declared_at_s is not None
    assert res.declared_at_s == pytest.approx(t[oracle[1]])
    assert res.window_start_s == pytest.approx(t[oracle[0]])
    assert 49.0 <= res.declared_at_s <= 50.0 + DT
    assert res.solution_deg == pytest.approx(-50.0, abs=2.0)


def test_online_update_equals_offline_analysis() -> None:
    rng = np.random.default_rng(3)
    t = times(60.0)
    theta = 0.6 * np.exp(-t / 8.0) * np.cos(t) + 0.02 * rng.standard_normal(t.size)
    det = ConvergenceDetector()
    declared_flags = [det.update(float(a), float(b)) for a, b in zip(t, theta, strict=True)]
    res = analyze(t, theta)
    assert det.result() == res
    assert res.converged
    k = declared_flags.index(True)
    assert t[k] == res.declared_at_s and all(declared_flags[k:])


def test_wrap_near_90_degrees_is_unwrapped_with_period_pi() -> None:
    t = times(20.0)
    raw = 88 * DEG + 5 * DEG * np.sin(2 * np.pi * t / 3.0)  # 83°..93°, i.e. -87° past 90°
    wrapped = np.where(raw > math.pi / 2, raw - math.pi, raw)
    assert wrapped.min() < -80 * DEG and wrapped.max() > 80 * DEG
    res = analyze(t, wrapped)
    assert res.converged and res.solution_rad is not None
    assert res.declared_at_s == pytest.approx(10.0, abs=DT)
    diff = (
        res.solution_rad - float(np.mean(raw[: round(10.0 / DT) + 1])) + math.pi / 2
    ) % math.pi - math.pi / 2
    assert abs(diff) < 1e-9
    assert -math.pi / 2 < res.solution_rad <= math.pi / 2
    # 89° then -89° are 2° apart, not 178°.
    det = ConvergenceDetector(band_rad=1.5 * DEG, hold_s=0.5)
    for k in range(100):
        det.update(k * 0.01, 89 * DEG if k % 2 else -89 * DEG)
    assert det.converged
    # Without unwrapping (a bounded seeker) the same series never settles.
    assert not analyze(t, wrapped, wrap_period_rad=None).converged


def test_non_finite_sample_breaks_the_stretch() -> None:
    t = times(30.0)
    theta = np.full(t.size, 0.2)
    theta[round(5.0 / DT)] = math.nan
    res = analyze(t, theta)
    assert res.window_start_s == pytest.approx(5.0 + DT)
    assert res.declared_at_s == pytest.approx(15.0 + DT)


def test_declaration_is_latched_and_reset_clears_it() -> None:
    det = ConvergenceDetector(band_rad=5 * DEG, hold_s=2.0)
    for k in range(301):
        det.update(k * DT, 0.1)
    assert det.converged and det.declared_at_s == pytest.approx(2.0)
    before = det.result()
    assert det.update(3.5, 1.4)  # a wild value afterwards changes nothing
    assert det.result() == before
    det.reset()
    assert not det.converged and det.declared_at_s is None and det.solution_rad is None


def test_band_and_hold_are_configurable() -> None:
    t = times(30.0)
    theta = 0.2 + 4 * DEG * np.sin(np.pi * t)  # an 8° wide wobble, period 2 s
    assert analyze(t, theta, band_rad=5 * DEG, hold_s=3.0).declared_at_s == pytest.approx(3.0)
    assert not analyze(t, theta, band_rad=3 * DEG, hold_s=3.0).converged


@pytest.mark.parametrize(
    ("kw", "match"),
    [
        ({"band_rad": 0.0}, "band_rad"),
        ({"band_rad": math.nan}, "band_rad"),
        ({"band_rad": math.pi / 4}, "too wide"),
        ({"hold_s": -1.0}, "hold_s"),
        ({"hold_s": "10"}, "hold_s"),
        ({"wrap_period_rad": 0.0}, "wrap_period_rad"),
    ],
)
def test_bad_parameters(kw, match) -> None:
    with pytest.raises(ConvergenceError, match=match):
        ConvergenceDetector(**kw)


def test_bad_series() -> None:
    with pytest.raises(ConvergenceError, match="same length"):
        analyze(np.arange(5.0), np.zeros(4))
    with pytest.raises(ConvergenceError, match="nondecreasing"):
        analyze(np.array([0.0, 1.0, 0.5]), np.zeros(3))
    assert analyze(np.zeros(0), np.zeros(0)) == ConvergenceResult(converged=False)


def test_update_many_equals_update_sample_by_sample() -> None:
    """The block form the tick's compiled path uses: the same state, declarations and results."""
    rng = np.random.default_rng(4)
    n_declared = 0
    for trial in range(40):
        n = int(rng.integers(200, 3000))
        t = (np.arange(n) + 1) * 0.01
        th = np.cumsum(rng.normal(0.0, 0.02 if trial % 2 else 0.004, n)) + rng.uniform(-1.5, 1.5)
        th[rng.integers(0, n, 3)] = np.nan if trial % 3 else np.inf
        kw = {"band_rad": 0.2, "hold_s": float(rng.uniform(0.5, 5.0))}
        if trial % 4 == 0:
            kw["wrap_period_rad"] = None
        ref, blk = ConvergenceDetector(**kw), ConvergenceDetector(**kw)
        declared_ref = -1
        for i, (a, b) in enumerate(zip(t.tolist(), th.tolist(), strict=True)):
            was = ref.converged
            if ref.update(a, b) and not was:
                declared_ref = i
        declared = -1
        i = 0
        while i < n:
            m = int(rng.integers(1, 9))
            k = blk.update_many(t[i:i + m].tolist(), th[i:i + m].tolist())
            if k >= 0:
                assert declared == -1
                declared = i + k
            i += m
        assert declared == declared_ref
        n_declared += declared >= 0
        assert blk.result() == ref.result()
        assert (blk._index, blk._start, blk._sum, blk._last_raw, blk._last_unwrapped) == \
            (ref._index, ref._start, ref._sum, ref._last_raw, ref._last_unwrapped)
        assert list(blk._win) == list(ref._win) and list(blk._maxq) == list(ref._maxq)
        if blk.converged:  # latched: no second declaration
            assert blk.update_many([t[-1] + 1.0], [0.0]) == -1 and blk.result() == ref.result()
    assert 5 <= n_declared <= 35  # both outcomes covered
