"""WAM model against facts: the DH and inertia tables of Barrett's WAM documentation (libbarrett's 4-DOF WAM configuration), evaluated here with plain
numpy (no Pinocchio), finite differences, and the structure of rigid-body dynamics."""

from __future__ import annotations

import math

import numpy as np
import pytest

from hardware.wam.model import (
    HOME_Q,
    NOMINAL_Q,
    IkError,
    WamModel,
    WamModelError,
    joint_to_motor_angles,
    joint_to_motor_torques,
    motor_to_joint_angles,
    motor_to_joint_torques,
    reflected_armature,
    sphere_depth_deviation_m,
)
from tests.doubles import J2MP_REF

# --- the tables, typed again from Barrett's tables (independent of the module's copy) -----------
DH = [  # a, alpha, d
    (0.0, -math.pi / 2, 0.0),
    (0.0, math.pi / 2, 0.0),
    (0.045, -math.pi / 2, 0.55),
    (-0.045, math.pi / 2, 0.0),
]
MASS = [10.7677, 3.8749, 1.8023, 1.0651]
COM = [
    (-0.00443, 0.12189, -0.00066),
    (-0.00237, 0.03106, 0.01542),
    (-0.03826, 0.20751, 0.00003),
    (0.01095, -0.00003, 0.14054),
]
INERTIA6 = [
    (0.13488033, -0.00213041, -0.00012485, 0.11328369, 0.00068555, 0.09046330),
    (0.02140958, 0.00027172, 0.00002461, 0.01377875, -0.00181920, 0.01558906),
    (0.05911077, -0.00249612, 0.00000738, 0.00324550, -0.00001767, 0.05927043),
    (0.01848577, 0.00000219, -0.00160868, 0.01891658, 0.00000515, 0.00197517),
]
J_ROTOR = 9.293e-5
G = 9.81


def dh_matrix(a: float, alpha: float, d: float, theta: float) -> np.ndarray:
    """Rz(θ)·Tz(d)·Tx(a)·Rx(α), written out."""
    ct, st, ca, sa = math.cos(theta), math.sin(theta), math.cos(alpha), math.sin(alpha)
    return np.array(
        [
            [ct, -st * ca, st * sa, a * ct],
            [st, ct * ca, -ct * sa, a * st],
            [0.0, sa, ca, d],
            [0.0, 0.0, 0.0, 1.0],
        ]
    )


def frames(q: np.ndarray) -> list[np.ndarray]:
    """World transforms of DH frames 0..4."""
    out = [np.eye(4)]
    for (a, alpha, d), th in zip(DH, q, strict=True):
        out.append(out[-1] @ dh_matrix(a, alpha, d, th))
    return out


def np_fk(q: np.ndarray, tool: float) -> np.ndarray:
    return (frames(q)[4] @ np.array([0.0, 0.0, tool, 1.0]))[:3]


def np_coms(q: np.ndarray) -> list[np.ndarray]:
    fr = frames(q)
    return [(fr[i + 1] @ np.array([*COM[i], 1.0]))[:3] for i in range(4)]


def np_potential(q: np.ndarray) -> float:
    return sum(m * G * c[2] for m, c in zip(MASS, np_coms(q), strict=True))


def np_mass_matrix(q: np.ndarray, armature: np.ndarray) -> np.ndarray:
    """Σ_i m_i Jv_iᵀJv_i + Jω_iᵀ (R_i I_i R_iᵀ) Jω_i  + diag(armature), from the tables."""
    fr = frames(q)
    coms = np_coms(q)
    m_mat = np.diag(armature).astype(float)
    for i in range(4):
        jv = np.zeros((3, 4))
        jw = np.zeros((3, 4))
        for j in range(i + 1):  # joint j+1 turns about z of frame j, through its origin
            z = fr[j][:3, 2]
            o = fr[j][:3, 3]
            jv[:, j] = np.cross(z, coms[i] - o)
            jw[:, j] = z
        ixx, ixy, ixz, iyy, iyz, izz = INERTIA6[i]
        inertia = np.array([[ixx, ixy, ixz], [ixy, iyy, iyz], [ixz, iyz, izz]])
        r = fr[i + 1][:3, :3]
        m_mat += MASS[i] * jv.T @ jv + jw.T @ (r @ inertia @ r.T) @ jw
    return m_mat


@pytest.fixture(scope="module")
def model() -> WamModel:
    return WamModel()


def random_qs(n: int, seed: int = 0) -> np.ndarray:
    rng = np.random.default_rng(seed)
    lo = np.array([-2.6, -2.0, -2.8, -0.9])
    hi = np.array([2.6, 2.0, 2.8, 3.1])
    return lo + (hi - lo) * rng.random((n, 4))


# --- kinematics ---------------------------------------------------------------------------------
def test_upright_pose_by_hand() -> None:
    # q = 0: T1 = Rx(−π/2), T2 = Rx(+π/2) cancel; T3 moves (a3, 0, d3) = (0.045, 0, 0.55) and turns
    # by Rx(−π/2); T4 moves a4 = −0.045 along x3 = x0 and turns back by Rx(+π/2); the tool adds
    # its offset along z4 = z0. So p = (0.045 − 0.045, 0, 0.55 + tool) and R = I.
    for tool in (0.35, 0.36):
        m = WamModel(tool_offset_m=tool)
        r, p = m.fk_pose(np.zeros(4))
        np.testing.assert_allclose(p, [0.0, 0.0, 0.55 + tool], atol=1e-12)
        np.testing.assert_allclose(r, np.eye(3), atol=1e-12)


@pytest.mark.parametrize("tool", [0.35, 0.36])
def test_fk_matches_numpy_dh_chain(tool: float) -> None:
    m = WamModel(tool_offset_m=tool)
    qs = np.vstack([HOME_Q, NOMINAL_Q, random_qs(50)])
    for q in qs:
        np.testing.assert_allclose(m.fk(q), np_fk(q, tool), atol=1e-12)
        r, p = m.fk_pose(q)
        np.testing.assert_allclose(r, frames(q)[4][:3, :3], atol=1e-12)
        np.testing.assert_allclose(p, np_fk(q, tool), atol=1e-12)


def test_home_pose_is_folded_behind(model: WamModel) -> None:
    # Home: J2 = −2 rad tilts the upper arm away from the subject (−x), J4 = 3.13 folds it back.
    p = model.fk(HOME_Q)
    assert p[0] < -0.1 and abs(p[1]) < 1e-9 and abs(p[2]) < 0.05


def test_jacobian_matches_finite_differences(model: WamModel) -> None:
    eps = 1e-6
    for q in random_qs(20, seed=1):
        fd = np.column_stack(
            [(model.fk(q + eps * e) - model.fk(q - eps * e)) / (2 * eps) for e in np.eye(4)]
        )
        np.testing.assert_allclose(model.jacobian(q), fd, atol=1e-8)


def test_fk_and_jacobian_stay_right_in_any_call_order(model: WamModel) -> None:
    # Interleaved calls at changing, repeated and in-place-modified q, with the other dynamics
    # calls in between (they share the Pinocchio data), against the numpy DH chain; returned
    # arrays are the caller's own.
    qs = random_qs(30, seed=7)
    q = qs[0].copy()
    for k, q_next in enumerate(qs):
        p, jac = model.fk_jacobian(q)
        np.testing.assert_allclose(p, np_fk(q, 0.35), atol=1e-12)
        np.testing.assert_array_equal(jac, model.jacobian(q))
        np.testing.assert_array_equal(p, model.fk(q))
        p[:] = 99.0
        jac[:] = 99.0
        np.testing.assert_allclose(model.fk(q), np_fk(q, 0.35), atol=1e-12)
        assert not np.any(model.jacobian(q) == 99.0)
        if k % 3 == 0:
            model.mass_matrix(q_next)
            model.inverse_dynamics(q_next, q, q)
        q[:] = q_next  # the same array, new values
        np.testing.assert_allclose(model.fk(q), np_fk(q_next, 0.35), atol=1e-12)


def test_joint_limits_and_poses(model: WamModel) -> None:
    np.testing.assert_array_equal(model.q_min, [-2.6, -2.0, -2.8, -0.9])
    np.testing.assert_array_equal(model.q_max, [2.6, 2.0, 2.8, 3.1])
    np.testing.assert_array_equal(model.HOME_Q, [0.0, -2.0, 0.0, 3.13])
    assert model.in_limits(NOMINAL_Q)
    # home's J4 = 3.13 rad is 0.03 rad past the tabulated 3.1: folded, the elbow rests on its stop
    assert not model.in_limits(HOME_Q)
    assert not model.in_limits(np.array([0.0, 2.1, 0.0, 0.0]))


# --- dynamics -----------------------------------------------------------------------------------
@pytest.mark.parametrize("armature", [True, False])
def test_mass_matrix_matches_tables(armature: bool) -> None:
    m = WamModel(armature=armature)
    arm = J_ROTOR * (J2MP_REF**2).sum(axis=0) if armature else np.zeros(4)
    for q in np.vstack([NOMINAL_Q, random_qs(20, seed=2)]):
        mm = m.mass_matrix(q)
        np.testing.assert_allclose(mm, np_mass_matrix(q, arm), atol=1e-10)
        np.testing.assert_allclose(mm, mm.T, atol=0)
        assert np.linalg.eigvalsh(mm).min() > 0


def test_gravity_is_gradient_of_table_potential(model: WamModel) -> None:
    eps = 1e-6
    for q in np.vstack([NOMINAL_Q, HOME_Q, random_qs(20, seed=3)]):
        grad = np.array(
            [(np_potential(q + eps * e) - np_potential(q - eps * e)) / (2 * eps) for e in np.eye(4)]
        )
        np.testing.assert_allclose(model.gravity(q), grad, atol=1e-7)
        # the model's potential is the same function up to a constant (zero at frame 0 height)
        assert model.potential_energy(q) == pytest.approx(np_potential(q), abs=1e-9)


def test_upright_pose_needs_no_holding_torque_at_j1(model: WamModel) -> None:
    # J1 turns about the vertical: gravity never loads it, in any pose.
    for q in random_qs(10, seed=4):
        assert abs(model.gravity(q)[0]) < 1e-12


def test_rnea_equals_m_c_g(model: WamModel) -> None:
    rng = np.random.default_rng(5)
    for q in random_qs(20, seed=6):
        dq, ddq = rng.normal(size=4), rng.normal(size=4)
        tau = model.inverse_dynamics(q, dq, ddq)
        expected = (
            model.mass_matrix(q) @ ddq + model.coriolis_matrix(q, dq) @ dq + model.gravity(q)
        )
        np.testing.assert_allclose(tau, expected, atol=1e-10)
        np.testing.assert_allclose(model.forward_dynamics(q, dq, tau), ddq, atol=1e-9)


def test_mdot_minus_2c_is_skew_symmetric(model: WamModel) -> None:
    rng = np.random.default_rng(7)
    eps = 1e-6
    for q in random_qs(10, seed=8):
        dq = rng.normal(size=4)
        mdot = (model.mass_matrix(q + eps * dq) - model.mass_matrix(q - eps * dq)) / (2 * eps)
        n = mdot - 2 * model.coriolis_matrix(q, dq)
        np.testing.assert_allclose(n + n.T, 0.0, atol=1e-7)


def test_kinetic_energy_is_quadratic_form(model: WamModel) -> None:
    q, dq = NOMINAL_Q, np.array([0.3, -0.2, 0.1, 0.5])
    assert model.kinetic_energy(q, dq) == pytest.approx(0.5 * dq @ model.mass_matrix(q) @ dq)


# --- transmission -------------------------------------------------------------------------------
def test_transmission_round_trip_and_power_balance() -> None:
    rng = np.random.default_rng(9)
    for _ in range(10):
        q, dq, tau = rng.normal(size=(3, 4))
        np.testing.assert_allclose(motor_to_joint_angles(joint_to_motor_angles(q)), q, atol=1e-12)
        np.testing.assert_allclose(joint_to_motor_angles(q), J2MP_REF @ q, atol=1e-12)
        tau_m = joint_to_motor_torques(tau)
        # power is the same on both sides of a lossless transmission
        assert tau_m @ (J2MP_REF @ dq) == pytest.approx(tau @ dq, abs=1e-12)
        np.testing.assert_allclose(motor_to_joint_torques(tau_m), tau, atol=1e-12)
    # J1 alone: 42:1 and a sign flip
    assert joint_to_motor_torques([4.2, 0, 0, 0])[0] == pytest.approx(-0.1)


def test_reflected_armature_is_jr_times_ratio_squared() -> None:
    # J2/J3 differential: both motors see 28.25 (J2) and 16.8155 (J3).
    expected = J_ROTOR * np.array([42.0**2, 2 * 28.25**2, 2 * 16.8155**2, 18.0**2])
    np.testing.assert_allclose(reflected_armature(), expected, rtol=1e-12)
    # and the full reflected inertia J2MPᵀ·J_r·J2MP has no off-diagonal terms
    full = J_ROTOR * J2MP_REF.T @ J2MP_REF
    np.testing.assert_allclose(full - np.diag(np.diag(full)), 0.0, atol=1e-15)
    m_on, m_off = WamModel(armature=True), WamModel(armature=False)
    np.testing.assert_allclose(
        m_on.mass_matrix(NOMINAL_Q) - m_off.mass_matrix(NOMINAL_Q), np.diag(expected), atol=1e-12
    )


# --- exercise geometry --------------------------------------------------------------------------
def test_nominal_pose_faces_the_subject(model: WamModel) -> None:
    c = model.ellipse_center_w()
    assert 0.6 < c[0] < 0.9 and abs(c[1]) < 1e-9 and abs(c[2]) < 0.02
    jac = model.jacobian(NOMINAL_Q)
    # J1 moves the hand sideways (±y), J2 up/down (±z): the vertical plane in front of the subject
    d1, d2 = jac[:, 0] / np.linalg.norm(jac[:, 0]), jac[:, 1] / np.linalg.norm(jac[:, 1])
    assert abs(d1[1]) > 0.999 and abs(d2[2]) > 0.999


def test_j1_j2_keep_hand_on_sphere(model: WamModel) -> None:
    r = np.linalg.norm(model.fk(NOMINAL_Q))
    for q12 in np.random.default_rng(10).uniform(-1.0, 1.0, size=(20, 2)):
        q = np.array([q12[0], q12[1], NOMINAL_Q[2], NOMINAL_Q[3]])
        assert np.linalg.norm(model.fk(q)) == pytest.approx(r, abs=1e-12)


@pytest.mark.parametrize("theta_deg", [-90, -45, 0, 30, 60, 90])
def test_ellipse_reachable_with_j1_j2_only(model: WamModel, theta_deg: float) -> None:
    c = model.ellipse_center_w()
    r = float(np.linalg.norm(c))
    th = math.radians(theta_deg)
    for phi in np.linspace(0, 2 * math.pi, 24, endpoint=False):
        uv = np.array([0.15 * math.cos(phi), 0.06 * math.sin(phi)])
        uv = np.array([[math.cos(th), -math.sin(th)], [math.sin(th), math.cos(th)]]) @ uv
        target = c + np.array([0.0, uv[0], uv[1]])
        q = model.ik_j1j2(target)
        assert model.in_limits(q)
        np.testing.assert_allclose(q[2:], NOMINAL_Q[2:], atol=0)
        p = model.fk(q)
        np.testing.assert_allclose(p[1:], target[1:], atol=1e-6)  # exact in the display plane
        # depth off the plane: the hand is on the sphere |p| = r, i.e. x = sqrt(r² − y² − z²)
        rho = math.hypot(p[1], p[2])
        assert r - p[0] == pytest.approx(sphere_depth_deviation_m(r, rho), abs=1e-9)
        # the centre is 6 mm above the sphere's vertical tangent point: 16.7 mm at worst
        assert 0 <= c[0] - p[0] < 0.0168


def test_sphere_depth_deviation_formula() -> None:
    assert sphere_depth_deviation_m(1.0, 0.6) == pytest.approx(0.2)  # 1 − sqrt(1 − 0.36)
    assert sphere_depth_deviation_m(0.7327, 0.15) == pytest.approx(0.0155, abs=2e-4)


def test_ik_unreachable_raises(model: WamModel) -> None:
    with pytest.raises(IkError, match="not reachable"):
        model.ik_j1j2(np.array([0.7, 0.0, 0.9]))  # beyond the 0.73 m sphere's top in-plane


# --- bad input ----------------------------------------------------------------------------------
def test_bad_inputs_name_the_parameter(model: WamModel) -> None:
    with pytest.raises(WamModelError, match="tool_offset_m"):
        WamModel(tool_offset_m=-0.1)
    with pytest.raises(WamModelError, match="tool_offset_m"):
        WamModel(tool_offset_m="0.35")  # type: ignore[arg-type]
    with pytest.raises(WamModelError, match=r"q must have shape \(4,\)"):
        model.fk(np.zeros(3))
    with pytest.raises(WamModelError, match="dq"):
        model.coriolis_matrix(np.zeros(4), np.zeros(5))
    with pytest.raises(WamModelError, match="tau_nm"):
        joint_to_motor_torques([1.0, 2.0])
    with pytest.raises(WamModelError, match="p_w"):
        model.ik_j1j2(np.array([np.nan, 0.0, 0.0]))
