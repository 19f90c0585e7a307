"""Simulated WAM against physics: energy conservation and balance, static equilibria, stops."""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
import pytest

from backend.control.robot import RobotControlError, paper_controller
from hardware.sim.wam import (
    DEFAULT_FRICTION_COULOMB_NM,
    DEFAULT_FRICTION_VISCOUS_NMS_RAD,
    PAPER_KD,
    PAPER_KP,
    SimWam,
    SimWamError,
    WamSimState,
)
from hardware.wam.model import NOMINAL_Q, WamModel

DT = 1.0 / 500.0


@pytest.fixture(scope="module")
def model() -> WamModel:
    return WamModel()


def run(
    sim: SimWam,
    st: WamSimState,
    n: int,
    torque: Callable[[WamSimState], np.ndarray],
    force: Callable[[WamSimState], np.ndarray] | None = None,
) -> list[WamSimState]:
    """Step n periods with tau = torque(state) and F = force(state) (or None); return the states."""
    out = []
    for _ in range(n):
        st = sim.step(st, torque(st), None if force is None else force(st))
        out.append(st)
    return out


# --- energy -------------------------------------------------------------------------------------
@pytest.mark.parametrize("armature", [True, False])
@pytest.mark.parametrize(
    ("q0", "dq0"),
    [
        ((0.0, 0.05, 0.0, 0.3), (1.0, 0.3, 1.0, 0.5)),  # falls from near upright and whirls
        ((0.0, -0.3, 0.5, 1.0), (1.5, 1.0, 1.0, -1.0)),
    ],
)
def test_free_arm_conserves_energy(
    armature: bool, q0: tuple[float, ...], dq0: tuple[float, ...]
) -> None:
    # No friction, no controller, gravity on. The hard stops are off: they are dissipative by
    # design and these swings pass the joint limits.
    m = WamModel(armature=armature)
    sim = SimWam(m, friction_viscous=0.0, friction_coulomb=0.0, joint_stops=False)
    st = WamSimState(np.array(q0), np.array(dq0))
    e0 = sim.total_energy(st)
    states = run(sim, st, 500, lambda s: np.zeros(4))  # 1 s
    energies = np.array([sim.total_energy(s) for s in states])
    kinetic = np.array([m.kinetic_energy(s.q, s.dq) for s in states])
    assert kinetic.max() > 3.0  # a real swing: joules exchanged between potential and kinetic
    assert np.abs(energies - e0).max() < 1e-3 * kinetic.max()


def test_friction_dissipates_exactly_its_work(model: WamModel) -> None:
    # Energy balance of the free arm with friction: E(0) − E(T) = ∫ dqᵀ τ_f dt, and E never rises.
    sim = SimWam(model, joint_stops=False)
    st = WamSimState(np.array([0.0, 0.3, 0.5, 1.0]), np.array([1.0, 0.5, -1.0, 0.5]))
    states = [st, *run(sim, st, 250, lambda s: np.zeros(4))]
    energies = np.array([sim.total_energy(s) for s in states])
    power = np.array([s.dq @ sim.friction_torque(s.dq) for s in states])
    work = float(np.sum(0.5 * (power[1:] + power[:-1])) * DT)
    assert work > 1.0
    assert energies[0] - energies[-1] == pytest.approx(work, rel=0.01)
    assert np.all(np.diff(energies) <= 1e-9)


def test_friction_brings_a_gravity_compensated_arm_to_rest(model: WamModel) -> None:
    sim = SimWam(model)
    st = WamSimState(np.array(NOMINAL_Q), np.array([0.5, 0.3, 0.2, -0.3]))
    states = run(sim, st, 1500, lambda s: model.gravity(s.q))
    kin = np.array([model.kinetic_energy(s.q, s.dq) for s in states])
    assert kin[0] > 0.05
    assert np.all(np.diff(kin) <= 1e-9)  # gravity exactly cancelled: only friction does work
    assert kin[-1] < 1e-9 * kin[0]


def test_default_friction_reflects_motor_side_values() -> None:
    # Coulomb scales with the transmission ratio, viscous with its square (column sums of J2MP).
    np.testing.assert_allclose(
        DEFAULT_FRICTION_COULOMB_NM, 0.015 * np.array([42, 56.5, 33.631, 18]), rtol=1e-12
    )
    np.testing.assert_allclose(
        DEFAULT_FRICTION_VISCOUS_NMS_RAD,
        3e-4 * np.array([1764, 2 * 28.25**2, 2 * 16.8155**2, 324]),
        rtol=1e-12,
    )


# --- control ------------------------------------------------------------------------------------
@pytest.mark.parametrize("q", [NOMINAL_Q, (0.4, -0.7, 1.0, 2.0), (-1.0, 1.5, -0.5, 0.2)])
def test_gravity_compensation_holds_a_pose(model: WamModel, q: tuple[float, ...]) -> None:
    sim = SimWam(model)
    st = WamSimState(np.array(q, dtype=float), np.zeros(4))
    p0 = model.fk(st.q)
    states = run(sim, st, 1000, lambda s: model.gravity(s.q))  # 2 s
    drift = max(np.linalg.norm(model.fk(s.q) - p0) for s in states)
    assert drift < 1e-3
    # and without it the arm falls away
    fallen = run(sim, st, 100, lambda s: np.zeros(4))[-1]
    assert np.linalg.norm(model.fk(fallen.q) - p0) > 0.01


def test_paper_controller_gains_and_equilibrium(model: WamModel) -> None:
    ctl = paper_controller(model)
    np.testing.assert_array_equal(ctl.kp, PAPER_KP)
    np.testing.assert_array_equal(ctl.kd, PAPER_KD)
    np.testing.assert_array_equal(ctl.kp, [0, 0, 600, 500])
    np.testing.assert_array_equal(ctl.kd, [0, 0, 10, 2.5])
    np.testing.assert_array_equal(ctl.tau_limit_nm, [25, 20, 15, 15])
    tau, sat = ctl.compute(np.array(NOMINAL_Q), np.zeros(4))
    np.testing.assert_allclose(tau, model.gravity(NOMINAL_Q), atol=1e-12)  # at q_des: g(q) only
    assert not sat.any()


def test_pd_static_deflection_is_torque_over_stiffness(model: WamModel) -> None:
    # A hand force along the radius through frame 0 loads neither J1 nor J2 (their axes cross
    # there) but loads the elbow: the J4 PD settles at δ = τ_ext / kp.
    sim = SimWam(model)
    ctl = paper_controller(model)
    q0 = np.array(NOMINAL_Q)
    c = model.fk(q0)
    force = 20.0 * c / np.linalg.norm(c)
    tau_ext = model.jacobian(q0).T @ force
    assert abs(tau_ext[0]) < 1e-9 and abs(tau_ext[1]) < 1e-9 and abs(tau_ext[3]) > 4.0
    st = run(sim, WamSimState(q0.copy(), np.zeros(4)), 1000, lambda s: ctl.compute(s.q, s.dq)[0], lambda s: force)[-1]
    assert st.q[3] - q0[3] == pytest.approx(tau_ext[3] / PAPER_KP[3], rel=0.03)
    assert abs(st.q[2] - q0[2]) < 1e-5


def test_pd_holds_j3_j4_while_the_hand_moves_j1_j2(model: WamModel) -> None:
    sim = SimWam(model)
    ctl = paper_controller(model)
    q0 = np.array(NOMINAL_Q)
    target = model.fk(q0) + np.array([0.0, 0.10, 0.05])  # 10 cm right, 5 cm up in the display plane

    def hand(s: WamSimState) -> np.ndarray:  # a stiff hand pulling toward the target
        return 200.0 * (target - model.fk(s.q)) - 20.0 * model.jacobian(s.q) @ s.dq

    states = run(sim, WamSimState(q0.copy(), np.zeros(4)), 1000, lambda s: ctl.compute(s.q, s.dq)[0], hand)
    p = model.fk(states[-1].q)
    np.testing.assert_allclose(p[1:], target[1:], atol=3e-3)  # reached in the plane
    assert abs(states[-1].q[0] - q0[0]) > 0.1 and abs(states[-1].q[1] - q0[1]) > 0.05
    dev = max(float(np.abs(s.q[2:] - q0[2:]).max()) for s in states)
    assert dev < 0.01  # J3, J4 held within 0.6°


def test_hand_force_enters_as_jacobian_transpose(model: WamModel) -> None:
    # From rest with gravity compensated and no friction, a hand force F gives ddq = M⁻¹ JᵀF.
    sim = SimWam(model, friction_viscous=0.0, friction_coulomb=0.0)
    q0 = np.array(NOMINAL_Q)
    force = np.array([3.0, -5.0, 8.0])
    h = 1e-5
    st = sim.step(WamSimState(q0.copy(), np.zeros(4)), model.gravity(q0), force, dt_s=h)
    expected = np.linalg.solve(model.mass_matrix(q0), model.jacobian(q0).T @ force)
    np.testing.assert_allclose(st.dq / h, expected, rtol=1e-3)


# --- joint stops --------------------------------------------------------------------------------
def test_hard_stop_holds_with_spring_penetration(model: WamModel) -> None:
    sim = SimWam(model)
    push = np.array([0.0, 0.0, 0.0, 10.0])
    states = run(sim, WamSimState(np.array([0.0, 1.0, 0.0, 2.9]), np.zeros(4)), 1500, lambda s: model.gravity(s.q) + push)
    q4 = np.array([s.q[3] for s in states])
    assert q4.max() < model.q_max[3] + 0.06  # the impact overshoot stays small
    # at rest the spring carries the net 10 N·m: penetration = 10 / 1000 rad
    assert q4[-1] - model.q_max[3] == pytest.approx(10.0 / sim.stop_stiffness_nm_rad, rel=0.02)
    # without stops the same push drives J4 far past its limit
    free = SimWam(model, joint_stops=False)
    end = run(free, WamSimState(np.array([0.0, 1.0, 0.0, 2.9]), np.zeros(4)), 500, lambda s: model.gravity(s.q) + push)[-1]
    assert end.q[3] > model.q_max[3] + 0.5


def test_stop_torque_pushes_back_only(model: WamModel) -> None:
    sim = SimWam(model)
    inside = sim.stop_torque(np.array(NOMINAL_Q), np.ones(4))
    np.testing.assert_array_equal(inside, 0.0)
    q = np.array([-2.7, 2.1, 0.0, 0.0])  # J1 below, J2 above
    tau = sim.stop_torque(q, np.array([0.0, 0.0, 0.0, 0.0]))
    assert tau[0] == pytest.approx(1000.0 * 0.1) and tau[1] == pytest.approx(-1000.0 * 0.1)
    # leaving the stop fast: the damper would pull, the stop does not
    tau = sim.stop_torque(q, np.array([100.0, -100.0, 0.0, 0.0]))
    np.testing.assert_array_equal(tau[:2], 0.0)


# --- bad input ----------------------------------------------------------------------------------
def test_bad_inputs_are_rejected_with_the_parameter_name(model: WamModel) -> None:
    sim = SimWam(model)
    st = WamSimState(np.array(NOMINAL_Q), np.zeros(4))
    with pytest.raises(SimWamError, match="tau_nm"):
        sim.step(st, np.array([0.0, np.nan, 0.0, 0.0]))
    with pytest.raises(SimWamError, match="tau_nm"):
        sim.step(st, np.zeros(3))
    with pytest.raises(SimWamError, match="f_ext_w"):
        sim.step(st, np.zeros(4), np.zeros(4))
    with pytest.raises(SimWamError, match="dt_s"):
        sim.step(st, np.zeros(4), dt_s=0.0)
    with pytest.raises(SimWamError, match="friction_viscous"):
        SimWam(model, friction_viscous=(-1.0, 0, 0, 0))
    with pytest.raises(SimWamError, match="friction_coulomb"):
        SimWam(model, friction_coulomb=(1.0, 2.0))
    with pytest.raises(SimWamError, match="substeps"):
        SimWam(model, substeps=0)
    with pytest.raises(SimWamError, match="model"):
        SimWam("wam")  # type: ignore[arg-type]
    with pytest.raises(RobotControlError, match="override"):
        paper_controller(model, gain=3)


def test_rk4_matches_a_tight_reference_solution_with_friction_and_hand_force(
    model: WamModel,
) -> None:
    # The per-tick integrator against scipy's adaptive solver on the same ODE
    # M ddq + C dq + g = τ − τ_f(dq) + Jᵀ F (τ, F held), 0.5 s from a moving start.
    from scipy.integrate import solve_ivp

    sim = SimWam(model)
    q0 = np.array(NOMINAL_Q) + np.array([0.1, -0.05, 0.2, -0.1])
    dq0 = np.array([0.8, -0.5, 0.6, 0.4])
    tau = np.array([0.5, -0.3, 0.2, 0.1]) + model.gravity(q0)
    f = np.array([0.0, 4.0, -3.0])
    tau_total = tau + model.jacobian(q0).T @ f

    def rhs(_t: float, x: np.ndarray) -> np.ndarray:
        q, dq = x[:4], x[4:]
        return np.concatenate((dq, model.forward_dynamics(q, dq, tau_total - sim.friction_torque(dq))))

    ref = solve_ivp(rhs, (0.0, 0.5), np.concatenate((q0, dq0)), rtol=1e-12, atol=1e-12, method="DOP853")
    st = WamSimState(q=q0, dq=dq0)
    for _ in range(250):
        st = sim.step_generalized(st, tau_total, DT)
    np.testing.assert_allclose(st.q, ref.y[:4, -1], atol=1e-8)
    np.testing.assert_allclose(st.dq, ref.y[4:, -1], atol=1e-7)


def test_stops_exert_nothing_inside_the_limits(model: WamModel) -> None:
    # Close to a limit (where the step checks the stops) but inside it, the arm moves exactly as
    # without stops.
    with_stops = SimWam(model)
    without = SimWam(model, joint_stops=False)
    q0 = np.array(NOMINAL_Q, dtype=float)
    q0[3] = model.q_max[3] - 0.004  # 4 mrad inside the elbow's upper limit
    st_a = st_b = WamSimState(q=q0, dq=np.zeros(4))
    tau = model.gravity(q0) + np.array([0.0, 0.0, 0.0, -0.5])  # pulls away from the limit
    for _ in range(5):
        st_a = with_stops.step_generalized(st_a, tau, DT)
        st_b = without.step_generalized(st_b, tau, DT)
        assert np.all(st_a.q <= model.q_max)
    np.testing.assert_allclose(st_a.q, st_b.q, rtol=0, atol=1e-15)
    np.testing.assert_allclose(st_a.dq, st_b.dq, rtol=0, atol=1e-13)
