"""Landscape fit (the probe's maths) against synthetic landscapes with known harmonics and noise."""

from __future__ import annotations

import math

import numpy as np
import pytest

from backend.control.landscape_fit import (
    LandscapeFitError,
    design_matrix,
    fit_landscape,
    gain_between,
    probe_orientations,
    wrap_half_pi,
)

HALF_PI = math.pi / 2


def true_curve(coef4, th):
    a1, b1, a2, b2 = coef4
    return a1 * np.cos(2 * th) + b1 * np.sin(2 * th) + a2 * np.cos(4 * th) + b2 * np.sin(4 * th)


def truth(coef4):
    """θ* and J''(θ*) of a known landscape by brute force (1e6-point grid, finite differences)."""
    grid = np.linspace(-HALF_PI, HALF_PI, 1_000_001)
    j = true_curve(coef4, grid)
    i = int(np.argmax(j))
    ts = grid[i]
    h = 1e-4
    curv = (
        true_curve(coef4, ts + h) - 2 * true_curve(coef4, ts) + true_curve(coef4, ts - h)
    ) / h**2
    return float(ts), float(curv), float(np.ptp(j))


def landscape(depth, phase_deg, c0=1.0, fourth=0.3):
    """2θ term of relative depth ``depth`` peaking at phase_deg, plus a 4θ term of ``fourth`` of it."""
    ph = math.radians(phase_deg)
    amp = depth / 2 * c0
    a2, b2 = fourth * amp * math.cos(1.3), fourth * amp * math.sin(1.3)
    return np.array([amp * math.cos(2 * ph), amp * math.sin(2 * ph), a2, b2])


def probe_design(rng, n_or=6, revs=4, period=2.0):
    """Probe-like data layout: n_or orientations, revs revolutions each, shuffled visiting order."""
    th = np.linspace(-HALF_PI, HALF_PI, n_or, endpoint=False) + math.pi / n_or / 2
    order = rng.permutation(n_or)
    th = np.repeat(th[order], revs)
    t = np.arange(th.size) * period
    return th, t


def draw(rng, coef4, noise, c0=1.0, drift=0.0, n_or=6, revs=4):
    th, t = probe_design(rng, n_or, revs)
    j = c0 + true_curve(coef4, th) + drift * t + noise * c0 * rng.standard_normal(th.size)
    return th, t, j


def test_noise_free_recovery_of_optimum_curvature_and_peak_to_peak():
    coef4 = landscape(0.10, 37.0, c0=2e-3)  # J in volts, as the rig reports it
    rng = np.random.default_rng(0)
    th, t = probe_design(rng)
    j = 2e-3 + true_curve(coef4, th) + 1e-6 * (t - t.mean())
    j = j + 1e-12 * rng.standard_normal(j.size)  # rounding-level noise
    f = fit_landscape(th, j, t)
    ts, curv, ptp = truth(coef4)
    assert f.optimum == pytest.approx(ts, abs=1e-5)
    assert f.curvature == pytest.approx(curv, rel=1e-4)
    assert f.peak_to_peak_pct == pytest.approx(ptp / 2e-3 * 100, rel=2e-3)
    assert f.drift == pytest.approx(1e-6, rel=1e-4)
    assert f.significant and f.p_value < 1e-12
    assert f.ci_halfwidth_deg < 0.01


def test_optimum_near_vertical_wraps_and_interval_wraps():
    coef4 = landscape(0.10, 88.0, fourth=0.0)
    ts, _, _ = truth(coef4)
    assert math.degrees(ts) == pytest.approx(88.0, abs=0.01)
    rng = np.random.default_rng(3)
    th, t, j = draw(rng, coef4, 0.003)
    f = fit_landscape(th, j, t)
    assert -90.0 < f.optimum_deg <= 90.0
    assert abs(math.degrees(wrap_half_pi(f.optimum - ts))) < 10.0
    assert f.ci_contains(ts) and f.ci_contains(ts + math.pi)  # period pi


@pytest.mark.parametrize(("depth", "noise"), [(0.10, 0.01), (0.03, 0.01)])
def test_ci_coverage_is_honest(depth, noise):
    """The 95 % interval covers the true θ* in 90–99 % of 300 noisy draws (with a drift)."""
    coef4 = landscape(depth, -25.0)
    ts, _, _ = truth(coef4)
    rng = np.random.default_rng(11)
    n = 300
    hits = 0
    for i in range(n):
        th, t, j = draw(rng, coef4, noise, drift=2e-4)
        f = fit_landscape(th, j, t, n_boot=1000, seed=i)
        hits += f.ci_contains(ts)
    coverage = hits / n
    assert 0.90 <= coverage <= 0.99, coverage


def test_optimum_recovered_with_noise_on_a_sharp_landscape():
    coef4 = landscape(0.10, 40.0, fourth=0.0)
    rng = np.random.default_rng(12)
    errors = [
        math.degrees(
            wrap_half_pi(
                fit_landscape(*draw(rng, coef4, 0.01)[::2], n_boot=100).optimum - math.radians(40.0)
            )
        )
        for _ in range(100)
    ]
    assert abs(np.mean(errors)) < 1.5
    assert np.sqrt(np.mean(np.square(errors))) < 6.0


def test_probe_order_decorrelates_drift():
    """The visiting order beats the sorted sweep on the orientation coefficients' variance."""
    order = probe_orientations(6, 4)
    assert sorted(np.round(np.degrees(order), 6)) == [-75.0, -45.0, -15.0, 15.0, 45.0, 75.0]

    def var(o):
        th = np.repeat(o, 4)
        rows = np.arange(24)
        t = (rows // 4) * 5.0 + rows % 4
        x = design_matrix(th, t, t.mean())
        return np.trace(np.linalg.inv(x.T @ x)[1:5, 1:5])

    assert var(order) < 0.9 * var(np.sort(order))
    with pytest.raises(LandscapeFitError, match="orientations=4"):
        probe_orientations(4, 4)


def test_curvature_recovered_with_noise():
    coef4 = landscape(0.10, 10.0)
    _, curv, _ = truth(coef4)
    rng = np.random.default_rng(5)
    est = [
        fit_landscape(*draw(rng, coef4, 0.005, revs=6)[::2], n_boot=200).curvature
        for _ in range(50)
    ]
    assert np.mean(est) == pytest.approx(curv, rel=0.1)


def test_flat_landscape_false_positive_rate():
    """No orientation effect (constant + drift + noise): p < 0.05 in ≤ 7 % of 1000 draws, p uniform-ish."""
    rng = np.random.default_rng(21)
    zero = np.zeros(4)
    ps = []
    for _ in range(1000):
        th, t, j = draw(rng, zero, 0.01, drift=5e-4)
        ps.append(fit_landscape(th, j, t, n_boot=20).p_value)
    ps = np.asarray(ps)
    fp = np.mean(ps < 0.05)
    assert 0.02 <= fp <= 0.07, fp
    assert 0.45 <= np.mean(ps < 0.5) <= 0.55  # uniform-ish in the middle too


def test_flat_landscape_summary_says_no_preference():
    rng = np.random.default_rng(2)
    for _ in range(20):
        th, t, j = draw(rng, np.zeros(4), 0.01)
        f = fit_landscape(th, j, t)
        if not f.significant:
            break
    assert "no significant preference" in f.summary()
    assert f"{f.peak_to_peak_pct:.1f} % ± {f.peak_to_peak_sd_pct:.1f} %" in f.summary()


def test_drift_correlated_with_order_does_not_fake_an_effect():
    """A 10 %/min fatigue drift over a flat landscape: with the drift term the test stays honest."""
    rng = np.random.default_rng(8)
    fps = 0
    for _ in range(200):
        th, t, j = draw(rng, np.zeros(4), 0.01, drift=-0.1 / 60)
        fps += fit_landscape(th, j, t, n_boot=20).significant
    assert fps / 200 <= 0.08
    # Without time the same drift leaks into the orientation terms far more often.
    fps_no_t = 0
    rng = np.random.default_rng(8)
    for _ in range(200):
        th, t, j = draw(rng, np.zeros(4), 0.01, drift=-0.1 / 60)
        fps_no_t += fit_landscape(th, j, None, n_boot=20).significant
    assert fps_no_t > 2 * fps


def test_suggested_k_matches_classic_esc_time_constant():
    coef4 = landscape(0.10, 0.0, c0=1e-3)
    rng = np.random.default_rng(0)
    th, t = probe_design(rng)
    j = 1e-3 + true_curve(coef4, th) + 1e-12 * rng.standard_normal(th.size)
    f = fit_landscape(th, j, t)
    _, curv, _ = truth(coef4)
    k = f.suggested_k(0.1, 5.0)
    assert k == pytest.approx(2.0 / (0.1 * abs(curv) * 5.0), rel=1e-4)
    assert 2.0 / (k * 0.1 * abs(f.curvature)) == pytest.approx(5.0)
    with pytest.raises(LandscapeFitError):
        f.suggested_k(0.0, 5.0)


def test_gain_between_exact_and_covered():
    coef4 = landscape(0.10, 30.0)
    th_from, th_to = math.radians(-40), math.radians(30)
    c0 = 1.0
    true_gain = (
        100
        * (true_curve(coef4, th_to) - true_curve(coef4, th_from))
        / (c0 + true_curve(coef4, th_from))
    )
    rng = np.random.default_rng(4)
    hits = 0
    gains = []
    for i in range(200):
        th, t, j = draw(rng, coef4, 0.01, drift=1e-4)
        g = gain_between(fit_landscape(th, j, t, n_boot=1000, seed=i), th_from, th_to)
        gains.append(g.gain_pct)
        hits += g.ci_pct[0] <= true_gain <= g.ci_pct[1]
    assert np.mean(gains) == pytest.approx(true_gain, abs=0.5)
    assert 0.90 <= hits / 200 <= 0.99
    # Same orientation: zero gain, not significant.
    f = fit_landscape(*draw(rng, coef4, 0.01)[::2])
    g0 = gain_between(f, 0.3, 0.3 + math.pi)
    assert g0.gain_pct == pytest.approx(0.0, abs=1e-9) and not g0.significant


def test_evaluate_returns_curve_and_standard_error():
    coef4 = landscape(0.10, 30.0)
    rng = np.random.default_rng(6)
    th, t, j = draw(rng, coef4, 0.01)
    f = fit_landscape(th, j, t)
    grid = np.linspace(-HALF_PI, HALF_PI, 50)
    mean, se = f.evaluate(grid)
    assert mean.shape == se.shape == (50,)
    assert np.all(se > 0) and np.max(np.abs(mean - 1.0 - true_curve(coef4, grid))) < 5 * np.max(se)


def test_bad_input_names_the_field():
    with pytest.raises(LandscapeFitError, match="distinct orientations"):
        fit_landscape(np.zeros(20), np.ones(20))
    with pytest.raises(LandscapeFitError, match="J: 5 usable"):
        fit_landscape(np.linspace(0, 3, 5), np.ones(5))
    with pytest.raises(LandscapeFitError, match="t has"):
        fit_landscape(np.linspace(0, 3, 20), np.ones(20), np.ones(3))


def test_the_f_tests_p_value_is_scipy_stats_to_the_bit() -> None:
    """f_sf (the F-test's p-value without importing scipy.stats) equals scipy.stats.f.sf
    exactly, inside the support and at its edges (0, negative, inf, NaN, bad dof)."""
    from scipy import stats

    from backend.control.landscape_fit import f_sf

    rng = np.random.default_rng(9)
    fs = [*rng.exponential(2.0, 400), *(10.0 ** rng.uniform(-8, 3, 200)), 0.0, -0.0, -1.0,
          math.inf, math.nan, 1e300, 5e-324]
    for f in fs:
        for dfd in (1, 2, 3, 7, 40, 1000):
            for dfn in (4, 1):
                want = float(stats.f.sf(f, dfn, dfd))
                got = f_sf(float(f), dfn, dfd)
                assert (math.isnan(want) and math.isnan(got)) or (
                    got == want and math.copysign(1.0, got) == math.copysign(1.0, want)), (f, dfn, dfd)
    assert math.isnan(f_sf(2.0, 4, 0)) and math.isnan(stats.f.sf(2.0, 4, 0))
