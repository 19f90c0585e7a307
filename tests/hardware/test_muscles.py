"""Muscle geometry against published moment arms, static optimisation against its definition,
activation dynamics against the first-order law."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.optimize import minimize

from core.constants import MUSCLES
from hardware.sim.arm import Arm, segment_parameters
from hardware.sim.muscles import (
    MUSCLE_TABLE,
    N_MUSCLES,
    ActivationDynamics,
    MuscleError,
    MuscleGeometry,
    StaticOptimizer,
    channel_matrix,
    force_velocity,
    muscle_names,
)

GEOM = segment_parameters(1.804, 93.2)
ARM = Arm(GEOM, np.zeros(3))
MG = MuscleGeometry(1.0)
FMAX = np.array([m.fmax_n for m in MUSCLE_TABLE])
IDX = {n: i for i, n in enumerate(muscle_names())}


def moment_arms(q_deg: list[float]) -> np.ndarray:
    q = np.radians(q_deg)
    return MG.moment_arms(q, ARM.humerus_rotation_t(q), ARM.joint_axes_t(q)).copy()


def test_measured_muscles_come_first() -> None:
    assert muscle_names()[:4] == MUSCLES
    w = channel_matrix()
    assert w.shape == (4, N_MUSCLES)
    np.testing.assert_allclose(w.sum(axis=1), 1.0)


def test_lateral_deltoid_abduction_moment_arm_grows_with_abduction() -> None:
    # Kuechle et al. 1997, Ackland et al. 2008: ~1-2 cm at the side, ~3 cm at 60-90°.
    r = [moment_arms([0, ab, 0, 90])[1, IDX["lateral_deltoid"]] for ab in (0, 30, 60, 90)]
    assert 0.01 <= r[0] <= 0.025
    assert 0.025 <= r[3] <= 0.045
    assert r[0] < r[1] < r[2] <= r[3] + 1e-3


def test_shoulder_actions_have_the_anatomical_sign() -> None:
    r = moment_arms([30, 15, 0, 80])
    flex, abd, rot = r[0], r[1], r[2]
    assert flex[IDX["anterior_deltoid"]] > 0.01  # flexor
    assert flex[IDX["biceps_brachii"]] > 0.0
    assert flex[IDX["posterior_deltoid"]] < -0.01  # extensor
    assert flex[IDX["latissimus_dorsi"]] < 0.0
    assert abd[IDX["lateral_deltoid"]] > 0.01 and abd[IDX["supraspinatus"]] > 0.01  # abductors
    assert abd[IDX["pectoralis_major_sternal"]] < -0.01 and abd[IDX["latissimus_dorsi"]] < -0.01
    assert rot[IDX["subscapularis"]] > 0.01  # internal rotator
    assert rot[IDX["infraspinatus_teres_minor"]] < -0.01  # external rotator


def test_elbow_moment_arms_in_published_ranges() -> None:
    # Murray et al. 1995: at 90° biceps ~3.5-5.5 cm, brachialis ~2-3 cm, brachioradialis 4-7 cm,
    # triceps ~-1.5 to -2.5 cm.
    r = moment_arms([0, 0, 0, 90])[3]
    assert 0.035 <= r[IDX["biceps_brachii"]] <= 0.06
    assert 0.018 <= r[IDX["brachialis"]] <= 0.032
    assert 0.04 <= r[IDX["brachioradialis"]] <= 0.07
    assert -0.026 <= r[IDX["triceps_lateral_medial"]] <= -0.014
    # Flexor moment arms peak near mid-flexion, not at full extension.
    r0 = moment_arms([0, 0, 0, 5])[3]
    assert r0[IDX["biceps_brachii"]] < r[IDX["biceps_brachii"]]
    # Shoulder-only muscles have no elbow action and vice versa.
    assert r[IDX["anterior_deltoid"]] == 0.0
    assert np.all(moment_arms([0, 0, 0, 90])[:3, IDX["brachialis"]] == 0.0)


def test_moment_arm_matches_virtual_work_of_muscle_length() -> None:
    # R = −∂l/∂q for a straight line of action: compare with finite differences of the
    # humeral-point-to-origin distance (lateral deltoid, shoulder DOFs).
    i = IDX["lateral_deltoid"]
    m = MUSCLE_TABLE[i]
    h, o = np.array(m.humeral_pt), np.array(m.proximal_pt)
    q0 = np.radians([30.0, 20.0, 10.0, 80.0])

    def length(q: np.ndarray) -> float:
        return float(np.linalg.norm(o - ARM.humerus_rotation_t(q) @ h))

    r = MG.moment_arms(q0, ARM.humerus_rotation_t(q0), ARM.joint_axes_t(q0))[:, i]
    for j in range(3):
        dq = np.zeros(4)
        dq[j] = 1e-6
        fd = -(length(q0 + dq) - length(q0 - dq)) / 2e-6
        assert r[j] == pytest.approx(fd, abs=1e-7)


def test_every_shoulder_and_elbow_torque_direction_is_reachable() -> None:
    c = moment_arms([35, 15, 15, 80]) * FMAX
    for j in range(4):
        pos = np.clip(c[j], 0, None).sum()
        neg = np.clip(c[j], None, 0).sum()
        assert pos > 20.0 and neg < -20.0, f"joint {j}: +{pos:.1f} / {neg:.1f} N·m"


def test_static_optimisation_meets_random_feasible_torques_within_bounds() -> None:
    rng = np.random.default_rng(7)
    opt = StaticOptimizer()
    for k in range(200):
        q = [rng.uniform(0, 70), rng.uniform(0, 40), rng.uniform(-20, 40), rng.uniform(40, 120)]
        c = moment_arms(q) * FMAX
        a_true = rng.uniform(0.0, 0.5, N_MUSCLES) * (rng.random(N_MUSCLES) < 0.7)
        tau = c @ a_true
        res = opt.solve(c, tau)
        assert res.feasible, k
        np.testing.assert_allclose(c @ res.activations, tau, atol=1e-3)
        assert res.activations.min() >= 0.0 and res.activations.max() <= 1.0
        # Least norm: never more effort than the activations that generated the torque.
        assert res.activations @ res.activations <= a_true @ a_true + 1e-9


def test_static_optimisation_is_the_bounded_least_norm_solution() -> None:
    rng = np.random.default_rng(3)
    c = moment_arms([40, 10, 20, 90]) * FMAX
    opt = StaticOptimizer()
    for _ in range(3):
        tau = c @ rng.uniform(0, 0.3, N_MUSCLES)
        ours = opt.solve(c, tau).activations
        ref = minimize(
            lambda a: a @ a,
            np.full(N_MUSCLES, 0.1),
            jac=lambda a: 2 * a,
            constraints=[{"type": "eq", "fun": lambda a, t=tau: c @ a - t, "jac": lambda a: c}],
            bounds=[(0.0, 1.0)] * N_MUSCLES,
            method="SLSQP",
            options={"ftol": 1e-14, "maxiter": 500},
        )
        np.testing.assert_allclose(ours, ref.x, atol=1e-5)


def test_infeasible_torque_is_flagged_with_bounded_best_fit() -> None:
    c = moment_arms([30, 10, 10, 80]) * FMAX
    opt = StaticOptimizer()
    res = opt.solve(c, np.array([400.0, 0.0, 0.0, 0.0]))
    assert not res.feasible
    assert res.activations.min() >= 0.0 and res.activations.max() <= 1.0
    # Best effort: every muscle that helps flexion is saturated.
    helps = c[0] > 0.0
    assert np.all(res.activations[helps & (np.abs(c[1:]).sum(0) < 1e-9)] == pytest.approx(1.0))
    assert c[0] @ res.activations > 0.5 * np.clip(c[0], 0, None).sum()


def test_activation_dynamics_time_constants() -> None:
    dyn = ActivationDynamics(1, tau_act_s=0.012, tau_deact_s=0.045)
    dt = 1e-4
    t = 0.0
    while dyn.a[0] < 1.0 - math.exp(-1.0):
        dyn.step(np.ones(1), dt)
        t += dt
    assert t == pytest.approx(0.012, abs=2 * dt)
    dyn.reset(1.0)
    t = 0.0
    while dyn.a[0] > math.exp(-1.0):
        dyn.step(np.zeros(1), dt)
        t += dt
    assert t == pytest.approx(0.045, abs=2 * dt)
    # Exact discretisation: one big step equals many small ones.
    d1 = ActivationDynamics(1)
    d2 = ActivationDynamics(1)
    d1.step(np.full(1, 0.5), 0.008)
    for _ in range(80):
        d2.step(np.full(1, 0.5), 0.0001)
    assert d1.a[0] == pytest.approx(d2.a[0], rel=1e-12)


def test_force_velocity_shape() -> None:
    f = force_velocity(np.array([-1.0, -0.5, -0.1, 0.0, 0.1, 1.0, 5.0]))
    assert f[3] == 1.0
    assert np.all(np.diff(f) >= 0)  # monotonic
    assert f[0] < 0.1 and f[-1] == pytest.approx(1.8, abs=0.01)
    # Hill (k = 0.25): at v = −v_max/2, F = 0.5/3 F0.
    assert f[1] == pytest.approx(0.5 / 3.0, rel=1e-9)


def test_bad_inputs() -> None:
    with pytest.raises(MuscleError):
        ActivationDynamics(2, tau_act_s=0.05, tau_deact_s=0.01)
    with pytest.raises(MuscleError):
        MuscleGeometry(scale=3.0)


def test_every_moment_arm_is_minus_the_length_gradient() -> None:
    # R = −∂l/∂q (virtual work of a straight line of action) for every muscle and every joint,
    # at random postures: shoulder muscles from humeral point to proximal point, elbow muscles
    # from the last humeral point to the forearm insertion in the flexion plane.
    rng = np.random.default_rng(21)
    mg = MuscleGeometry(1.1)
    sh = [i for i, m in enumerate(MUSCLE_TABLE) if m.humeral_pt is not None]
    el = [i for i, m in enumerate(MUSCLE_TABLE) if m.elbow_distal_pt is not None]

    def lengths(q: np.ndarray) -> np.ndarray:
        rot = ARM.humerus_rotation_t(q)
        out = np.zeros(N_MUSCLES)
        for i in sh:
            h = np.array(MUSCLE_TABLE[i].humeral_pt) * 1.1
            o = np.array(MUSCLE_TABLE[i].proximal_pt) * 1.1
            out[i] += np.linalg.norm(o - rot @ h)
        c, s = math.cos(q[3]), math.sin(q[3])
        for i in el:
            hx, hy = np.array(MUSCLE_TABLE[i].elbow_proximal_pt) * 1.1
            fx, fy = np.array(MUSCLE_TABLE[i].elbow_distal_pt) * 1.1
            out[i] += math.hypot(hx - (c * fx - s * fy), hy - (s * fx + c * fy))
        return out

    for _ in range(20):
        q0 = np.radians(
            [rng.uniform(-20, 100), rng.uniform(-10, 60), rng.uniform(-40, 60), rng.uniform(5, 140)]
        )
        r = mg.moment_arms(q0, ARM.humerus_rotation_t(q0), ARM.joint_axes_t(q0)).copy()
        for j in range(4):
            dq = np.zeros(4)
            dq[j] = 1e-6
            fd = -(lengths(q0 + dq) - lengths(q0 - dq)) / 2e-6
            np.testing.assert_allclose(r[j], fd, atol=2e-8)
        # Muscles that do not cross a joint have no arm about it (exactly).
        assert np.all(r[:3, [i for i in range(N_MUSCLES) if i not in sh]] == 0.0)
        assert np.all(r[3, [i for i in range(N_MUSCLES) if i not in el]] == 0.0)


def test_humerus_rotation_and_axes_are_the_joint_sequence() -> None:
    # Rz(q0)·Rx(−q1)·Ry(q2), the axes its columns/partial products define (arm module docstring).
    def rz(a: float) -> np.ndarray:
        return np.array([[math.cos(a), -math.sin(a), 0], [math.sin(a), math.cos(a), 0], [0, 0, 1]])

    def rx(a: float) -> np.ndarray:
        return np.array([[1, 0, 0], [0, math.cos(a), -math.sin(a)], [0, math.sin(a), math.cos(a)]])

    def ry(a: float) -> np.ndarray:
        return np.array([[math.cos(a), 0, math.sin(a)], [0, 1, 0], [-math.sin(a), 0, math.cos(a)]])

    rng = np.random.default_rng(5)
    for _ in range(50):
        q = rng.uniform(-2.0, 2.0, 4)
        rot = rz(q[0]) @ rx(-q[1]) @ ry(q[2])
        np.testing.assert_allclose(ARM.humerus_rotation_t(q), rot, atol=1e-15)
        np.testing.assert_allclose(np.linalg.det(ARM.humerus_rotation_t(q)), 1.0, atol=1e-14)
        axes = np.stack([[0, 0, 1.0], rz(q[0]) @ [-1.0, 0, 0], rz(q[0]) @ rx(-q[1]) @ [0, 1.0, 0]])
        np.testing.assert_allclose(ARM.joint_axes_t(q), axes, atol=1e-15)


@pytest.mark.parametrize("n_dof", [2, 3, 4])
def test_static_optimisation_kkt_conditions_any_size(n_dof: int) -> None:
    # The bounded least-norm solution is a = clip(Cᵀλ, 0, 1) with C a = τ (the dual's
    # stationarity): check both, for 4×17 (Cholesky path) and smaller systems (LAPACK path),
    # warm-started over a slowly changing sequence as in the subject.
    rng = np.random.default_rng(40 + n_dof)
    opt = StaticOptimizer(n_dof=n_dof)
    base = moment_arms([35, 15, 10, 85])[:n_dof] * FMAX
    for k in range(60):
        c = base * (1.0 + 0.02 * math.sin(0.1 * k))
        tau = c @ (0.15 + 0.1 * rng.random(N_MUSCLES))
        res = opt.solve(c, tau)
        assert res.feasible
        np.testing.assert_allclose(c @ res.activations, tau, atol=1e-3)
        a = res.activations
        free = (a > 1e-9) & (a < 1.0 - 1e-9)
        lam, *_ = np.linalg.lstsq(c[:, free].T, a[free], rcond=None)
        np.testing.assert_allclose(np.clip(c.T @ lam, 0.0, 1.0), a, atol=1e-6)


def test_force_velocity_array_and_per_muscle_forms_agree() -> None:
    # The same Hill law whether one muscle set (1-D, up to 64 values) or any array is given.
    v = np.linspace(-1.2, 2.5, 200)
    whole = force_velocity(v.reshape(10, 20))
    parts = np.concatenate([force_velocity(v[i : i + 17]) for i in range(0, 200, 17)])
    np.testing.assert_allclose(parts, whole.ravel(), rtol=1e-15, atol=0)
    assert force_velocity(np.array(0.3)).shape == ()
