"""Objective J = W_m · mean(M over one revolution): analytic means, drift, weight changes, filter, validation."""

from __future__ import annotations

import math

import numpy as np
import pytest

from backend.control.objective import (
    Objective,
    ObjectiveError,
    WeightsError,
    validate_weights,
    weights_from_priorities,
)
from core.constants import MUSCLES

W = np.array([1.0, 5.0, 3.0, 5.0])  # the paper's first set


def run_steps(obj: Objective, m: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    out = np.array([obj.step(row) for row in m])
    return out[:, 0], out[:, 1]


def run_chunks(
    obj: Objective, m: np.ndarray, sizes=(27, 1, 26, 500, 3, 28, 4001)
) -> tuple[np.ndarray, np.ndarray]:
    js, jfs, i, k = [], [], 0, 0
    while i < len(m):
        n = sizes[k % len(sizes)]
        j, jf = obj.process(m[i : i + n])
        js.append(j)
        jfs.append(jf)
        i, k = i + n, k + 1
    return np.concatenate(js), np.concatenate(jfs)


def test_window_length_is_t_rev_over_t_s() -> None:
    assert Objective(W).window_samples == 4000  # 2 s at 2 kHz
    assert Objective(W, fs_hz=2000.0, t_rev_s=1.5).window_samples == 3000
    assert Objective(W, fs_hz=1925.926, t_rev_s=2.0).window_samples == 3852  # round(3851.852)
    obj = Objective(W, t_rev_s=0.01)  # 20 samples
    for _ in range(19):
        obj.step(np.ones(4))
    assert not obj.window_full
    obj.step(np.ones(4))
    assert obj.window_full


@pytest.mark.parametrize("mode", ["step", "block"])
def test_constant_activations_give_w_dot_m_from_the_first_sample(mode: str) -> None:
    m = np.tile([2e-4, 1e-4, 3e-4, 5e-5], (9000, 1))
    obj = Objective(W)
    j, jf = run_steps(obj, m) if mode == "step" else run_chunks(obj, m)
    expected = float(W @ m[0])
    np.testing.assert_allclose(j, expected, rtol=1e-12)
    # The output filter starts at the steady state of the first J: no transient either.
    np.testing.assert_allclose(jf, expected, rtol=1e-9)


@pytest.mark.parametrize("mode", ["step", "block"])
def test_ramp_gives_the_analytic_window_mean(mode: str) -> None:
    fs, t_rev = 1000.0, 0.5
    n_win = 500
    k = np.arange(3000, dtype=np.float64)
    slope = np.array([1.0, 2.0, 3.0, 4.0]) * 1e-6
    m = k[:, None] * slope
    obj = Objective(W, fs_hz=fs, t_rev_s=t_rev)
    j, _ = run_steps(obj, m) if mode == "step" else run_chunks(obj, m)
    # Mean of k·s over the samples in the window: k/2 before it fills, k - (N-1)/2 after.
    mean_k = np.where(k < n_win, k / 2.0, k - (n_win - 1) / 2.0)
    np.testing.assert_allclose(j, mean_k * float(W @ slope), rtol=1e-10, atol=1e-18)


def test_block_equals_step_on_random_data_with_uneven_chunks() -> None:
    rng = np.random.default_rng(4)
    m = np.abs(rng.standard_normal((12000, 4))) * 1e-4
    j1, jf1 = run_steps(Objective(W), m)
    j2, jf2 = run_chunks(Objective(W), m)
    np.testing.assert_allclose(j2, j1, rtol=1e-11)
    np.testing.assert_allclose(jf2, jf1, rtol=1e-8)


def exact_window_mean(m: np.ndarray, end: int, n_win: int) -> np.ndarray:
    """Correctly rounded mean of rows end-n_win+1 .. end, per column (math.fsum)."""
    rows = m[max(0, end - n_win + 1) : end + 1]
    return np.array([math.fsum(rows[:, c]) for c in range(4)]) / rows.shape[0]


def drift_data(n: int, seed: int) -> np.ndarray:
    rng = np.random.default_rng(seed)
    m = rng.uniform(0.0, 1e-3, (n, 4))
    # Huge outliers early on: a running sum that is never refreshed keeps their rounding
    # residue (~1e6 · 1e-16 = 1e-10) long after they left the window, i.e. ~1e-8 of J here.
    m[[10, 123, 4567, 9999], :] = 1e6
    return m


def test_no_drift_over_a_million_samples_blocks() -> None:
    n = 1_000_000
    m = drift_data(n, 0)
    obj = Objective(W, output_cutoff_hz=None)
    j, _ = run_chunks(obj, m, sizes=(27,))
    for end in (n // 2 + 13, n - 1):
        want = float(W @ exact_window_mean(m, end, 4000))
        assert j[end] == pytest.approx(want, rel=1e-12)


def test_no_drift_per_sample() -> None:
    n = 200_000
    m = drift_data(n, 1)
    obj = Objective(W, output_cutoff_hz=None)
    j, _ = run_steps(obj, m)
    for end in (n // 2 + 7, n - 1):
        want = float(W @ exact_window_mean(m, end, 4000))
        assert j[end] == pytest.approx(want, rel=1e-12)


def test_weight_change_takes_effect_at_the_next_sample() -> None:
    rng = np.random.default_rng(9)
    m = np.abs(rng.standard_normal((6000, 4))) * 1e-4
    new_w = np.array([3.0, 5.0, 1.0, 1.0])
    for mode in ("step", "block"):
        obj = Objective(W, output_cutoff_hz=None)
        first = m[:5000]
        run_steps(obj, first) if mode == "step" else run_chunks(obj, first)
        obj.set_weights(new_w)
        np.testing.assert_array_equal(obj.weights, new_w)
        j = obj.step(m[5000])[0] if mode == "step" else obj.process(m[5000:5001])[0][0]
        # The whole window is re-weighted at once: the window keeps activations.
        assert j == pytest.approx(float(new_w @ exact_window_mean(m, 5000, 4000)), rel=1e-12)


def test_output_filter_is_a_1hz_second_order_butterworth() -> None:
    """With a one-sample window J = W·m; J_f then shows the low-pass's -3 dB at 1 Hz."""
    fs = 2000.0
    obj = Objective([1.0, 0.0, 0.0, 0.0], fs_hz=fs, t_rev_s=1.0 / fs)
    assert obj.window_samples == 1
    t = np.arange(int(12 * fs)) / fs
    base, amp = 1e-3, 1e-4
    m = np.zeros((t.size, 4))
    m[:, 0] = base + amp * np.sin(2 * np.pi * 1.0 * t)
    _, jf = obj.process(m)
    seg = slice(int(4 * fs), None)
    tt = t[seg]
    basis = np.column_stack([np.sin(2 * np.pi * tt), np.cos(2 * np.pi * tt), np.ones_like(tt)])
    coef, *_ = np.linalg.lstsq(basis, jf[seg], rcond=None)
    assert math.hypot(coef[0], coef[1]) == pytest.approx(amp / math.sqrt(2.0), rel=1e-3)
    assert coef[2] == pytest.approx(base, rel=1e-6)  # unit DC gain
    # Phase of a 2nd-order Butterworth at its cutoff: -90°.
    assert math.degrees(math.atan2(coef[1], coef[0])) == pytest.approx(-90.0, abs=0.5)


@pytest.mark.parametrize("mode", ["step", "block"])
def test_non_finite_activations_are_skipped(mode: str) -> None:
    rng = np.random.default_rng(2)
    m = np.abs(rng.standard_normal((300, 4))) * 1e-4
    bad = m.copy()
    bad[[5, 77, 78, 200], 1] = [math.nan, math.inf, -math.inf, math.nan]
    keep = np.isfinite(bad).all(axis=1)
    obj_bad = Objective(W, t_rev_s=0.05)
    obj_ref = Objective(W, t_rev_s=0.05)
    if mode == "step":
        j, jf = run_steps(obj_bad, bad)
    else:
        j, jf = run_chunks(obj_bad, bad, sizes=(27, 50))
    jr, jfr = run_steps(obj_ref, m[keep])
    assert np.isnan(j[~keep]).all() and np.isnan(jf[~keep]).all()
    np.testing.assert_allclose(j[keep], jr, rtol=1e-11)
    np.testing.assert_allclose(jf[keep], jfr, rtol=1e-9)


def test_reset_empties_the_window() -> None:
    obj = Objective(W, t_rev_s=0.01)
    run_steps(obj, np.ones((50, 4)))
    obj.reset()
    assert obj.count == 0 and not obj.window_full
    j, jf = obj.step(np.full(4, 2.0))
    assert j == pytest.approx(2.0 * W.sum()) and jf == pytest.approx(2.0 * W.sum())


# --------------------------------------------------------------------------- weights


def test_validate_weights_accepts_four_non_negative_finite_values() -> None:
    np.testing.assert_array_equal(validate_weights([1, 5, 3, 5]), W)
    np.testing.assert_array_equal(validate_weights((0, 0, 0, 2.5)), [0, 0, 0, 2.5])


@pytest.mark.parametrize(
    ("w", "match"),
    [
        ([1, 2, 3], "exactly 4"),
        ([1, 2, 3, 4, 5], "exactly 4"),
        ([[1, 2], [3, 4]], "exactly 4"),
        ([1, math.nan, 3, 4], "finite"),
        ([1, math.inf, 3, 4], "finite"),
        ([1, -1, 3, 4], ">= 0"),
        ([0, 0, 0, 0], "not all be zero"),
        ("1,5,3,5", "4 numbers"),
        (["a", 1, 2, 3], "4 numbers"),
        ({"biceps_brachii": 3}, "weights_from_priorities"),
    ],
)
def test_bad_weights(w, match) -> None:
    with pytest.raises(WeightsError, match=match):
        validate_weights(w)
    with pytest.raises(WeightsError):
        Objective(W).set_weights(w)


def test_priorities_map_to_gains_1_3_5() -> None:
    p = {
        "lateral_deltoid": "low",
        "anterior_deltoid": "high",
        "biceps_brachii": "medium",
        "pectoralis_major": "high",
    }
    np.testing.assert_array_equal(weights_from_priorities(p), [1, 5, 3, 5])
    np.testing.assert_array_equal(
        weights_from_priorities(["medium", "high", "low", "low"]), [3, 5, 1, 1]
    )
    loose: dict[str, str | float] = {
        "Lateral deltoid": "LOW",
        "anterior-deltoid": 2.5,
        "biceps_brachii": "high",
        "pectoralis_major": 0,
    }
    np.testing.assert_array_equal(weights_from_priorities(loose), [1, 2.5, 5, 0])


def test_bad_priorities_list_what_is_accepted() -> None:
    full = dict.fromkeys(MUSCLES, "low")
    with pytest.raises(
        WeightsError, match="unknown muscle 'triceps'.*lateral_deltoid.*pectoralis_major"
    ):
        weights_from_priorities({**full, "triceps": "high"})
    with pytest.raises(WeightsError, match="unknown priority 'extreme'.*low.*medium.*high"):
        weights_from_priorities({**full, "biceps_brachii": "extreme"})
    with pytest.raises(WeightsError, match="missing for biceps_brachii"):
        weights_from_priorities({m: "low" for m in MUSCLES if m != "biceps_brachii"})
    with pytest.raises(WeightsError, match="4 values"):
        weights_from_priorities(["low", "high"])
    with pytest.raises(WeightsError, match="mapping"):
        weights_from_priorities("low")
    with pytest.raises(WeightsError, match=">= 0"):
        weights_from_priorities([1, -2, 3, 4])


@pytest.mark.parametrize(
    ("kw", "match"),
    [
        ({"fs_hz": 0.0}, "fs_hz"),
        ({"t_rev_s": -1.0}, "t_rev_s"),
        ({"t_rev_s": math.nan}, "t_rev_s"),
        ({"t_rev_s": 1e-5}, "at least 1 sample"),
    ],
)
def test_bad_objective_parameters(kw, match) -> None:
    with pytest.raises(ObjectiveError, match=match):
        Objective(W, **kw)


def test_bad_activation_shape() -> None:
    with pytest.raises(ObjectiveError, match=r"\(n, 4\)"):
        Objective(W).process(np.zeros((5, 3)))
