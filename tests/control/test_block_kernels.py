"""The control core's block calls (``Objective.process``, ``ExtremumSeeker.process``,
``seekers.step_block``, ``EllipseTrajectory.process``) against their per-sample ``step`` loops.

With the compiled kernels (backend/control/_block_kernels.py) each block call must give exactly
the numbers of the loop of steps, whatever the block sizes (blocks straddling the objective's
window refresh, the model seeker's revolution ends and the end of its opening sweep, NaN holds,
a morphing ellipse, θ wrapping by π). With the kernels off the same calls loop over ``step``
(the objective keeps its vectorised reference, equal to rounding)."""

from __future__ import annotations

import copy
import math

import numpy as np
import pytest

from backend.control.esc import EscParamError, EscParams, ExtremumSeeker
from backend.control.objective import Objective
from backend.control.seekers import SeekerContext, SeekerParamError, build_seeker, step_block
from backend.control.trajectory import EllipseTrajectory
from backend.rt.trial import PAPER_ESC
from core import jit
from core.geometry import TrajectoryError

DT = 1.0 / 2000.0
W = [1.0, 5.0, 3.0, 5.0]
SIZES = (27, 1, 26, 500, 3, 28, 4001, 2)


@pytest.fixture(params=[True, False], ids=["kernels", "reference"])
def kernels(request: pytest.FixtureRequest, monkeypatch: pytest.MonkeyPatch) -> bool:
    if request.param:
        pytest.importorskip("numba")
    monkeypatch.setattr(jit, "ENABLED", request.param)
    return bool(request.param)


def _chunks(n: int, sizes: tuple[int, ...] = SIZES) -> list[slice]:
    out, i, k = [], 0, 0
    while i < n:
        m = sizes[k % len(sizes)]
        out.append(slice(i, min(n, i + m)))
        i, k = i + m, k + 1
    return out


def _activations(n: int, seed: int = 0) -> np.ndarray:
    rng = np.random.default_rng(seed)
    m = 1e-4 * (1.0 + np.abs(rng.standard_normal((n, 4))))
    m[0] = np.nan  # the output filter must start at the first finite J
    m[3999, 1] = np.inf  # on the window's refresh position: skipped, the refresh comes later
    m[5000:5003] = np.nan
    return m


@pytest.mark.parametrize("cutoff", [1.0, None], ids=["filtered", "unfiltered"])
def test_objective_process_equals_steps(kernels: bool, cutoff: float | None) -> None:
    m = _activations(13000)
    a, b = Objective(W, output_cutoff_hz=cutoff), Objective(W, output_cutoff_hz=cutoff)
    steps = np.array([a.step(row) for row in m])
    parts = [b.process(m[s]) for s in _chunks(len(m))]
    j = np.concatenate([p[0] for p in parts])
    jf = np.concatenate([p[1] for p in parts])
    if kernels:
        np.testing.assert_array_equal(j, steps[:, 0])
        np.testing.assert_array_equal(jf, steps[:, 1])
        assert b._sums == a._sums and b._count == a._count and b._pos == a._pos
    else:  # the vectorised reference: cumulative sums, equal to rounding
        np.testing.assert_allclose(j, steps[:, 0], rtol=1e-12, atol=0.0)
        np.testing.assert_allclose(jf, steps[:, 1], rtol=1e-9, atol=0.0)
    assert np.isnan(j[[0, 3999, 5000, 5001, 5002]]).all()
    # and the per-sample path carries on from the block path's state
    nxt = 1e-4 * np.ones(4)
    assert b.step(nxt) == pytest.approx(a.step(nxt), rel=1e-12)


def test_objective_window_mean_is_known(kernels: bool) -> None:
    """A fact, not a comparison: constant activations give J = W·m at every sample, and a step
    in one muscle enters J linearly over one window (N = 20 samples here)."""
    obj = Objective(W, t_rev_s=0.01, output_cutoff_hz=None)
    m = np.tile([1.0, 2.0, 3.0, 4.0], (60, 1))
    m[30:, 0] = 3.0  # +2 on a weight-1 muscle
    j, jf = obj.process(m)
    base = 1 * 1 + 5 * 2 + 3 * 3 + 5 * 4
    np.testing.assert_allclose(j[:30], base, rtol=1e-12)
    np.testing.assert_allclose(j[30:50], base + 2.0 * np.arange(1, 21) / 20, rtol=1e-12)
    np.testing.assert_allclose(j[50:], base + 2.0, rtol=1e-12)
    np.testing.assert_array_equal(jf, j)


@pytest.mark.parametrize("overrides", [{}, {"warmup_s": 0.2, "max_rate": 0.5},
                                       {"bounds": (-0.3, 0.4), "theta0": 0.35}],
                         ids=["paper", "warmup+rate", "bounded"])
def test_esc_process_equals_steps(kernels: bool, overrides: dict) -> None:
    p = EscParams(**{**PAPER_ESC, "dt": DT, "theta0": 0.1, **overrides})
    a = ExtremumSeeker(p)
    b = copy.deepcopy(a)
    t = np.arange(20000) * DT
    j = 1e-3 * (1.0 + 0.05 * np.cos(2.0 * (t - 0.6))) + 1e-6 * np.sin(37.0 * t)
    j[7000:7040] = np.nan  # a hold, then the high-pass restarts at the next J
    ref = np.array([a.step(v) for v in j])
    got = np.concatenate([b.process(j[s]) for s in _chunks(len(j))])
    np.testing.assert_array_equal(got, ref)
    assert (b.theta_hat, b.xi, b.t_s, b.holding) == (a.theta_hat, a.xi, a.t_s, a.holding)
    assert b.step(1e-3) == a.step(1e-3)


def test_esc_process_vector_and_errors(kernels: bool) -> None:
    p = EscParams(a=[0.1, 0.08], omega=[1.0, 1.7], omega_l=0.1, omega_h=0.5, k=[1000.0, 800.0], dt=DT,
                  theta0=[0.0, 0.1])
    a = ExtremumSeeker(p)
    b = copy.deepcopy(a)
    j = 1e-3 * (1.0 + 0.01 * np.sin(np.arange(3000) * 0.01))
    ref = np.array([a.step(v) for v in j])
    got = np.concatenate([b.process(j[s]) for s in _chunks(len(j))])
    assert got.shape == (3000, 2)
    np.testing.assert_array_equal(got, ref)
    with pytest.raises(EscParamError, match="1-D block"):
        b.process(np.zeros((3, 2)))
    assert b.process([]).shape == (0, 2)


def _model_run(ctx: SeekerContext, n: int, closed: bool) -> tuple[np.ndarray, np.ndarray, list[float]]:
    """The model seeker stepped per sample on a known landscape (peak at 0.6 rad), J being the
    mean over the last revolution as the objective gives it; returns J, the outputs and the
    applied orientations (the previous output, or a fixed open-loop path)."""
    s = build_seeker("model", ctx)
    j = np.empty(n)
    out = np.empty(n)
    applied: list[float] = []
    th = ctx.theta0_rad
    rng = np.random.default_rng(4)
    n_rev = round(ctx.t_rev_s / ctx.dt_s)
    inst = np.zeros(n_rev)
    total = 0.0
    for i in range(n):
        app = th if closed else 0.5 * math.sin(i * 1e-3)
        x = 1e-3 * (1.0 + 0.05 * math.cos(2.0 * (app - 0.6))) * (1.0 + 0.002 * rng.standard_normal())
        total += x - inst[i % n_rev]
        inst[i % n_rev] = x
        v = total / min(i + 1, n_rev)
        if 9000 <= i < 9100:
            v = math.nan  # a hold drops the revolution in progress
        j[i] = v
        applied.append(app)
        th = out[i] = s.step(v, app)
    return j, out, applied


@pytest.mark.parametrize("closed", [True, False], ids=["closed-loop", "open-loop"])
def test_model_step_block_equals_steps(kernels: bool, closed: bool) -> None:
    ctx = SeekerContext(dt_s=DT, theta0_rad=0.2, t_rev_s=2.0, esc=PAPER_ESC)
    n = 50000  # 25 s: the opening sweep's end with a decision, ~12 revolution ends
    j, ref, applied = _model_run(ctx, n, closed)
    s = build_seeker("model", ctx)
    parts, th = [], ctx.theta0_rad
    for sl in _chunks(n):
        o = step_block(s, j[sl], th if closed else np.array(applied[sl]))
        parts.append(o)
        th = float(o[-1])
    np.testing.assert_array_equal(np.concatenate(parts), ref)
    assert s.revolutions >= 10
    s2 = build_seeker("model", ctx)
    for v, app in zip(j.tolist(), applied, strict=True):
        s2.step(v, app)
    assert s.estimate() == s2.estimate()
    if closed:
        assert abs(s.theta_hat - 0.6) < 0.15, s.estimate()  # and it found the peak


def test_step_block_classic_and_plain_seekers(kernels: bool) -> None:
    ctx = SeekerContext(dt_s=DT, theta0_rad=0.1, t_rev_s=2.0, esc=PAPER_ESC)
    a, b = build_seeker("classic", ctx), build_seeker("classic", ctx)
    j = 1e-3 * (1.0 + 0.05 * np.cos(2.0 * (np.arange(9000) * DT - 0.6)))
    ref = np.array([a.step(v, 0.0) for v in j])
    got = np.concatenate([step_block(b, j[s], 0.0) for s in _chunks(len(j))])
    np.testing.assert_array_equal(got, ref)

    class Echo:  # a third-party seeker without its own block call: the loop over step
        uses_filtered_j = False

        def step(self, j: float, theta_applied_rad: float) -> float:
            return theta_applied_rad + j

    np.testing.assert_array_equal(step_block(Echo(), [1.0, 2.0, 3.0], 0.5), [1.5, 3.5, 6.5])
    np.testing.assert_array_equal(step_block(Echo(), [1.0, 2.0], [0.5, 0.25]), [1.5, 2.25])
    with pytest.raises(SeekerParamError, match="one value per sample"):
        step_block(Echo(), [1.0, 2.0], [0.5])
    with pytest.raises(SeekerParamError, match="one value per sample"):
        step_block(build_seeker("model", ctx), [1.0, 2.0], [0.5])


def test_trajectory_process_equals_steps(kernels: bool) -> None:
    a, b = EllipseTrajectory(phase0_rad=0.3), EllipseTrajectory(phase0_rad=0.3)
    for t in (a, b):
        t.start_morph(0.12, 0.02, 1.5)  # a new exercise's ellipse grows in
    n = 12000
    th = 1.4 * np.sin(np.arange(n) * 2e-3)
    th[6000:] = np.where(th[6000:] > 0, th[6000:] - math.pi, th[6000:])  # wraps by π
    ref = np.array([a.step(DT, v) for v in th])
    got = np.concatenate([b.process(DT, th[s]) for s in _chunks(n)])
    np.testing.assert_array_equal(got, ref)
    assert (b.phase_rad, b.current_axes_m) == (a.phase_rad, a.current_axes_m)
    # a fact: on the unmorphed ellipse at θ = 0 the cursor is at (a cos φ, b sin φ)
    c = EllipseTrajectory()
    ph = c.phase_rad + c.ellipse.omega_rad_s * DT * np.arange(1, 5)
    np.testing.assert_allclose(c.process(DT, np.zeros(4)),
                               np.column_stack([c.ellipse.semi_major_m * np.cos(ph),
                                                c.ellipse.semi_minor_m * np.sin(ph)]), rtol=1e-12)
    with pytest.raises(TrajectoryError, match="1-D block"):
        c.process(DT, np.zeros((2, 2)))
    with pytest.raises(TrajectoryError, match="dt_s must be finite"):
        c.process(math.nan, np.zeros(2))
