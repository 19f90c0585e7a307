"""The tick's compiled robot cycle (backend.rt._kernels.robot_cycle, Tick._cycle_kernel) against
the reference cycle: Pinocchio's kinematics, numpy's plane projection, SafetySupervisor.check_motion
and the robot law.

Documented tolerance: the kernel's end-effector position and Jacobian are a different formula
from Pinocchio's (hardware.sim._kernels.ee_kinematics' arithmetic), equal to rounding (measured
2.2e-16 m); P in the plane and the depth are summed in index order (numpy's dot may use FMA), so
they too agree to rounding (held here to 1e-15 m). The motion check's decisions are taken in
check_motion's own expressions on the kernel's P and depth, so the tick's trip decision is always
check_motion's on the values it reports (asserted on every state); against P from Pinocchio a
decision can differ only for a state within ~1e-15 m of the workspace limits (none on these
states). Torques agree with the reference law on Pinocchio's Jacobian and gravity within 1e-12 N·m.

The gravity torques are the kernel's own (backend.rt._kernels._gravity: the bodies' mass moments
summed from the tip), a different formula from Pinocchio's RNEA (computeGeneralizedGravity): held
to 1e-12 N·m on random postures over the whole joint circle (measured ~9e-15 N·m, |g| up to ~14 N·m).
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
import pytest

from backend.control.robot import InteractionLaw
from backend.rt.safety import SafetySupervisor
from backend.rt.tick import Tick, TickSettings
from core import jit
from core.geometry import DisplayPlane
from hardware.interfaces import Rig
from tests.rt.test_tick import FakeDisplay, FakeRobot, LandscapeEmg

pytest.importorskip("numba")


def _wam_tick() -> Tick:
    from hardware.wam.model import NOMINAL_Q, WamModel, ellipse_center_w

    disp = FakeDisplay()
    rig = Rig(name="fake", robot=FakeRobot(), emg=LandscapeEmg(disp), display=disp, simulated=True,
              robot_model=WamModel(), display_plane=DisplayPlane(center_w=ellipse_center_w()),
              q_des=np.asarray(NOMINAL_Q, float))
    return Tick(rig, TickSettings(), block=4)


def _state(tick: Tick) -> tuple[Any, ...]:
    f = tick._fade
    return (tick.tau.tolist(), tick._sat_this_cycle, f.value, f.rate, f.active, tick._iwork, tick._iforce_max,
            tick._ip_prev, list(tick.interaction_force_uv))


def _restore(tick: Tick, st: tuple[Any, ...]) -> None:
    tau, sat, value, rate, active, work, fmax, ip, fuv = st
    tick.tau[:] = tau
    tick._sat_this_cycle = sat
    tick._fade.value, tick._fade.rate, tick._fade.active = value, rate, active
    tick._iwork, tick._iforce_max, tick._ip_prev, tick.interaction_force_uv = work, fmax, ip, list(fuv)


def _close(a: Any, b: Any, tol: float) -> bool:
    if isinstance(a, list | tuple):
        return len(a) == len(b) and all(_close(x, y, tol) for x, y in zip(a, b, strict=True))
    if isinstance(a, bool) or isinstance(b, bool):
        return a == b
    return abs(a - b) <= tol * (1.0 + abs(b))


@pytest.mark.parametrize("law", ["resist", "assist", "none"])
def test_compiled_cycle_equals_the_reference_call_by_call(law: str) -> None:
    if not jit.ENABLED:
        pytest.skip("kernels are off (MYOSEEK_KERNELS=0)")
    from hardware.wam.model import NOMINAL_Q

    tick = _wam_tick()
    model = tick.model
    limits = tick.settings.safety
    rng = np.random.default_rng(7)
    counts = {0: 0, 1: 0, 2: 0}
    for i in range(3000):
        if law == "resist":
            tick._ilaw = InteractionLaw("resist", damping=float(rng.uniform(0, 80)), hard_cap_n=20.0)
        elif law == "assist":
            tick._ilaw = InteractionLaw("assist", stiffness=float(rng.uniform(0, 400)), cap_n=float(rng.uniform(1, 30)),
                                        far_m=float(rng.uniform(0.02, 0.2)), hard_cap_n=20.0)
        else:
            tick._ilaw = InteractionLaw()
        tick.q[:] = np.asarray(NOMINAL_Q) + rng.normal(0.0, 0.4 if i % 2 else 0.1, 4)
        tick.dq[:] = rng.normal(0.0, 1.0, 4)
        if i % 53 == 0:
            tick.q[1] = math.nan
        if i % 71 == 0:
            tick.dq[3] = limits.dq_fault_rad_s[3]  # exactly at the limit: not beyond it
        tick._p_des_l = rng.normal(0.0, 0.1, 2).tolist()
        tick._fade.value = float(rng.choice([0.0, rng.uniform(0, 1), 1.0]))
        tick._fade.rate = float(rng.choice([0.0, 0.01, -0.01]))
        tick._fade.active = bool(rng.integers(0, 2)) or tick._fade.value > 0.0
        tick._iwork = float(rng.uniform(0, 5))
        tick._iforce_max = float(rng.uniform(0, 10))
        tick._ip_prev = tuple(rng.normal(0.0, 0.1, 2).tolist())
        tick.interaction_force_uv = rng.normal(0.0, 3.0, 2).tolist() if i % 4 else [0.0, 0.0]
        use_fade = tick._fade.active
        saved = _state(tick)

        # the reference: Pinocchio, numpy, check_motion
        p_w, jac = model.fk_jacobian(tick.q)
        d = p_w - tick._c
        puv_ref = [float(d.dot(tick._u)), float(d.dot(tick._v))]
        depth_ref = float(d.dot(tick._n))
        sup_ref = SafetySupervisor(limits)
        sup_ref.check_motion(tick.dq, np.array(puv_ref), depth_ref)

        code = tick._cycle_kernel()
        fast = _state(tick)
        puv, depth = tick._p_uv_l, tick.depth_m
        # the tick's decision is check_motion's on the values it reports
        sup = SafetySupervisor(limits)
        sup.check_motion(tick.dq, tick.p_uv, depth)
        assert sup.latched == (code == 1), i
        assert sup.latched_flags == sup_ref.latched_flags, i  # and Pinocchio's on these states
        counts[code] += 1
        if np.isfinite(tick.q).all():
            assert np.allclose(puv, puv_ref, rtol=0.0, atol=1e-15), i
            assert abs(depth - depth_ref) <= 1e-15, i
            assert np.allclose(tick._jac_now, jac, rtol=0.0, atol=1e-15), i
        if code != 0:
            assert fast == saved, i  # nothing changed: the reference takes the cycle
            continue
        # the reference law on Pinocchio's Jacobian and the same P (the compiled law equals the
        # Python law bit for bit, test_tick_kernel)
        _restore(tick, saved)
        tick._p_uv_l = list(puv)
        tick._jac_now = jac
        assert tick._law_kernel(use_fade)
        assert _close(fast, _state(tick), 1e-12), (i, fast, _state(tick))
        _restore(tick, saved)
    assert counts[0] > 1000 and counts[1] > 200  # both sides of the motion check ran


def test_robot_cycle_runs_the_kernel_and_trips_as_check_motion() -> None:
    """Through Tick._robot_cycle: a state beyond the joint-velocity limit latches the same e-stop
    (flags, reason) with the compiled cycle on and off, and the safe state's torques are equal."""
    if not jit.ENABLED:
        pytest.skip("kernels are off (MYOSEEK_KERNELS=0)")
    out = []
    for on in (False, True):
        tick = _wam_tick()
        try:
            Tick.compiled_cycle = on
            robot = tick.rig.robot
            robot.q = np.asarray(tick.q_des, float).copy()
            for _ in range(5):
                tick._robot_cycle()
            assert not tick.safety.latched
            assert (tick._cycle_params is not None) == on
            robot.dq = np.array([0.0, 0.0, 4.5, 0.0])
            tick._robot_cycle()
            out.append((tick.safety.latched, tick.safety.latched_flags, tick.safety.reason, tick.tau.tolist()))
        finally:
            Tick.compiled_cycle = True
    assert out[0] == out[1] and out[0][0]


def test_kernel_gravity_equals_pinocchio_on_random_postures() -> None:
    if not jit.ENABLED:
        pytest.skip("kernels are off (MYOSEEK_KERNELS=0)")
    from backend.rt import _kernels as kn

    tick = _wam_tick()
    model = tick.model
    cp = kn.cycle_params(model.pin_model, model.ee_frame_id, tick._c, tick._u, tick._v, tick._n, 1e9, 1e9,
                         [1e9] * 4)
    rp = np.zeros(kn.P_KP + 16)
    rp[kn.P_N] = 4
    rp[kn.P_KP + 12:] = 1e9  # no torque limit
    wk, jac, co, tau = np.zeros(52), np.zeros((3, 4)), np.zeros(kn.O_SIZE), np.zeros(4)
    rng = np.random.default_rng(11)
    worst = 0.0
    for _ in range(3000):
        q = rng.uniform(-math.pi, math.pi, 4)
        rs = np.zeros(kn.R_SIZE)
        assert kn.robot_cycle(rs, rp, cp, q, np.zeros(4), np.zeros(0), jac, wk, co, tau) == kn.CYCLE_DONE
        g_ref = model.gravity(q)
        worst = max(worst, float(np.abs(wk[48:52] - g_ref).max()))
        # kp = kd = 0: the law's torques are the gravity torques
        assert np.abs(tau - g_ref).max() <= 1e-12
    assert worst <= 1e-12


def test_cycle_uses_the_controllers_gravity_when_it_is_not_the_models() -> None:
    """A controller whose gravity is not the model's WamModel.gravity gets its own torques passed in."""
    if not jit.ENABLED:
        pytest.skip("kernels are off (MYOSEEK_KERNELS=0)")
    tick = _wam_tick()
    tick._cycle_kernel()
    assert tick._cycle_grav
    tick2 = _wam_tick()
    tick2.controller._gravity = lambda q: np.full(4, 1.5)
    tick2._cycle_kernel()
    assert not tick2._cycle_grav
    tick3 = _wam_tick()
    tick3.controller._gravity = lambda q: np.full(4, 1.5)
    Tick.compiled_cycle = False
    try:
        tick3._robot_cycle()
    finally:
        Tick.compiled_cycle = True
    tick2.tau[:] = 0.0
    tick2._robot_cycle()
    np.testing.assert_allclose(tick2.tau, tick3.tau, rtol=0, atol=1e-12)
