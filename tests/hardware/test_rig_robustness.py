"""The simulated rig holds where it used to fault (issues 16 and 17).

* θ crossing ±90°: the cursor must not jump (it did by the ellipse's diameter, and the subject's
  lunge after it drove J4 past 4 rad/s: ``simulate --weights 3,5,1,1 --theta0-deg -83 --seed 3``).
* The subject sees the screen on the rig's simulated time: the offset between the caller's loop
  time and the rig's time (the rig's build time under a wall clock) must not change the physics.
* After a fault the status says what the person must do (``recovery``), live, and on the
  simulated rig the subject brings a drifted handle back so that a reset is accepted.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
import pytest

import backend.rt.runner as runner_mod
from backend.control.trajectory import Ellipse, EllipseTrajectory
from backend.rt.runner import HeadlessSession
from core.clock import VirtualClock
from core.telemetry import FIELDS
from hardware.sim.subject import DEPTH_COMFORT_M
from hardware.wam.model import NOMINAL_Q


# --- the cursor across the wrap of θ ---------------------------------------------------------
@pytest.mark.parametrize("theta_from_deg, theta_to_deg", [(-89.9, 89.9), (89.9, -89.9), (90.0, -89.5)])
def test_cursor_does_not_jump_when_theta_wraps(theta_from_deg: float, theta_to_deg: float) -> None:
    ell = Ellipse(0.15, 0.06, 2.0)
    for phase in np.linspace(0.0, 2 * math.pi, 13):
        tr = EllipseTrajectory(ell, float(phase))
        p0 = tr.position(math.radians(theta_from_deg))
        p1 = tr.position(math.radians(theta_to_deg))
        # a 0.2-1° turn of the curve moves a point at most 0.15 m × 1° = 2.6 mm
        assert np.linalg.norm(p1 - p0) < 0.15 * math.radians(1.0) + 1e-9
        # and the point is still on the ellipse drawn at the new orientation
        pts = ell.points(np.linspace(0, 2 * math.pi, 20001), math.radians(theta_to_deg))
        assert np.min(np.linalg.norm(pts - p1, axis=1)) < 1e-4


def test_cursor_keeps_turning_counter_clockwise_across_the_wrap() -> None:
    tr = EllipseTrajectory(Ellipse(0.15, 0.06, 2.0), 0.0)
    dt = 1e-3
    prev = tr.step(dt, math.radians(89.95))
    thetas = np.radians(np.concatenate([np.linspace(89.95, 90.0, 50), np.linspace(-89.99, -89.5, 50)]))
    for th in thetas:
        p = tr.step(dt, float(th))
        # one step of the cursor moves at most (speed on the major axis) × dt = 0.15·π·1e-3 m
        assert np.linalg.norm(p - prev) < 0.15 * math.pi * dt * 1.01 + 0.15 * math.radians(0.1)
        # counter-clockwise: the cross product of position and displacement is positive
        assert prev[0] * (p[1] - prev[1]) - prev[1] * (p[0] - prev[0]) > 0.0
        prev = p


def test_issue16_vertical_orientation_no_longer_aborts() -> None:
    """The reported case: aborted at 12.6 s (J4 −4.21 rad/s) when θ dithered across −90°."""
    sess = HeadlessSession(subject="default", seed=3)
    try:
        run = sess.run_trial({"weights": [3, 5, 1, 1], "theta0_rad": math.radians(-83.0),
                              "max_duration_s": 14.0, "stop_on_convergence": False}, record=True)
    finally:
        sess.close()
    assert run.status == "completed", sess.tick.safety.reason
    rows = run.rows
    assert rows is not None
    theta = rows[:, FIELDS["theta_rad"].start]
    # the trial did cross the wrap (otherwise this test would prove nothing)
    assert np.any(np.abs(np.diff(theta)) > math.pi / 2)
    pd = rows[:, FIELDS["p_des_m"]]
    step = np.linalg.norm(np.diff(pd, axis=0), axis=1)
    assert step.max() < 1e-3  # 0.15 m·π/s × 0.5 ms = 0.24 mm per sample, plus the ellipse's turn
    dq = rows[:, FIELDS["dq_rad_s"]]
    assert np.abs(dq).max() < 2.0  # far from the 4 rad/s fault
    assert run.result["rms_tracking_error_m"] < 0.035
    # the hand stayed well inside the depth band, so the subject's return-to-plane force was
    # never engaged in the trial (rows of normal trials are those of the model without it)
    model = sess.rig.robot_model
    plane = sess.rig.display_plane
    q = rows[::50, FIELDS["q_rad"]]
    depth = [float((model.fk(qi) - plane.center_w) @ plane.normal_w) for qi in q]
    assert max(abs(d) for d in depth) < 0.5 * DEPTH_COMFORT_M


@pytest.mark.parametrize("theta0_deg", [90.0, -89.0])
def test_issue17_orientations_at_the_vertical_run(theta0_deg: float) -> None:
    """85°, 89°, 90° and −89° tripped a J4 velocity fault within ~3 s (issue 17)."""
    sess = HeadlessSession(subject="default", seed=1, settle_s=1.0)
    try:
        run = sess.run_trial({"weights": [3, 5, 1, 1], "theta0_rad": math.radians(theta0_deg),
                              "max_duration_s": 6.0, "stop_on_convergence": False}, record=False)
    finally:
        sess.close()
    assert run.status == "completed", sess.tick.safety.reason


# --- one time base for what the subject sees and does ---------------------------------------
def _tracking_with_rig_clock_offset(monkeypatch: pytest.MonkeyPatch, offset_s: float) -> float:
    class OffsetClock(VirtualClock):
        def __init__(self) -> None:
            super().__init__(offset_s)

    monkeypatch.setattr(runner_mod, "VirtualClock", OffsetClock)
    sess = HeadlessSession(subject="default", seed=1, settle_s=2.0)
    try:
        run = sess.run_trial({"weights": [3, 5, 1, 1], "theta0_rad": 0.0, "max_duration_s": 6.0,
                              "stop_on_convergence": False}, record=False)
    finally:
        sess.close()
    assert run.status == "completed"
    return float(run.result["rms_tracking_error_m"])


def test_physics_does_not_depend_on_when_the_rig_clock_started(monkeypatch: pytest.MonkeyPatch) -> None:
    """The tick counts loop time from 0; the rig's simulated time starts at its clock's now().
    Under a wall clock that offset is the rig's build time; an offset of 0.13 s gave 27.6 cm RMS
    before the fix (the subject's 80 ms prediction window straddled its newest view)."""
    base = _tracking_with_rig_clock_offset(monkeypatch, 0.0)
    assert 0.015 < base < 0.035  # the paper's 2.87 cm, roughly
    for off in (0.13, 0.7):
        assert _tracking_with_rig_clock_offset(monkeypatch, off) == pytest.approx(base, rel=1e-6)


# --- faults one can recover from -------------------------------------------------------------
def _advance(sess: HeadlessSession, seconds: float) -> None:
    tick = sess.tick
    for _ in range(int(round(seconds / (tick.block * tick.dt)))):
        sess._advance()


def test_recovery_is_none_without_a_fault_and_says_what_to_do_after_one() -> None:
    sess = HeadlessSession(subject="default", seed=2, settle_s=1.0)
    try:
        tick = sess.tick
        assert tick.status["recovery"] is None
        assert tick.command({"type": "estop", "reason": "test"})["ok"]
        rec = tick.status["recovery"]
        assert rec["distance_m"] is None and "reset" in rec["message"]
        assert tick.command({"type": "reset"})["ok"]
        assert tick.status["recovery"] is None
    finally:
        sess.close()


def test_drifted_arm_is_brought_back_and_the_reset_then_works() -> None:
    """A fault leaves the arm limp (gravity support only); here it has folded 0.36 m towards the
    robot. The reset is refused, the status says how far is left to go and updates live, the
    simulated subject brings the handle back, then the reset is accepted and a trial runs."""
    sess = HeadlessSession(subject="default", seed=2, settle_s=1.0)
    try:
        tick = sess.tick
        limit = tick.settings.safety.workspace_depth_m
        assert tick.command({"type": "estop", "reason": "test fault"})["ok"]
        q = np.array(NOMINAL_Q, dtype=float)
        q[3] = 2.6  # elbow folded: the end-effector 0.36 m behind the display plane
        sess.rig.robot.displace(q)
        _advance(sess, 0.01)
        assert tick.depth_m < -limit
        refused = tick.command({"type": "reset"})
        assert not refused["ok"] and "off the display plane" in refused["error"]
        rec = tick.status["recovery"]
        assert "back to the plane" in rec["message"]
        assert rec["distance_m"] == pytest.approx(-tick.depth_m - limit, abs=1e-9)
        first = rec["distance_m"]
        _advance(sess, 0.04)
        later = tick.status["recovery"]
        assert later is not None and later["distance_m"] is not None and later["distance_m"] < first
        dq_max = 0.0
        for _ in range(200):  # the subject brings it back within seconds, without a lunge
            _advance(sess, 0.02)
            dq_max = max(dq_max, float(np.abs(tick.dq).max()))
        assert dq_max < 4.0  # below the velocity fault
        assert abs(tick.depth_m) <= DEPTH_COMFORT_M + 0.02
        assert tick.command({"type": "reset"})["ok"]
        assert tick.status["recovery"] is None
        run = sess.run_trial({"weights": [3, 5, 1, 1], "theta0_rad": 0.0, "max_duration_s": 5.0,
                              "stop_on_convergence": False}, record=False)
        assert run.status == "completed", tick.safety.reason
    finally:
        sess.close()


def test_hand_exerts_no_normal_force_near_the_plane() -> None:
    """Within the comfort band the subject does not steer depth (rows of normal trials unchanged);
    beyond it he guides it back at a bounded speed (0.15 m/s at most)."""
    from hardware.sim.subject import load_subject

    s: Any = load_subject("default", 0)
    c = s.center_w
    n = np.cross(s.u_w, s.v_w)
    s.reset(c, 0)
    f_in = s.step(0.0, 0.002, c + 0.05 * n, np.zeros(3))
    assert abs(float(f_in @ n)) < 1e-12
    f_out = s.step(0.002, 0.002, c - 0.30 * n, np.zeros(3))
    assert float(f_out @ n) == pytest.approx(60.0 * 0.15, rel=1e-9)  # at rest, 0.22 m beyond
    f_fast = s.step(0.004, 0.002, c - 0.30 * n, 0.15 * n)
    assert abs(float(f_fast @ n)) < 1e-9  # already returning at the guided speed
    f_near = s.step(0.006, 0.002, c + (DEPTH_COMFORT_M + 0.07) * n, np.zeros(3))
    assert float(f_near @ n) == pytest.approx(-60.0 * 0.07 / 0.7, rel=1e-9)


def test_recovery_outside_the_workspace_names_the_way_back() -> None:
    sess = HeadlessSession(subject="default", seed=2, settle_s=1.0)
    try:
        tick = sess.tick
        radius = tick.settings.safety.workspace_radius_m
        assert tick.command({"type": "estop", "reason": "test fault"})["ok"]
        q = np.array(NOMINAL_Q, dtype=float)
        q[0] = 0.65  # J1 swung: the handle ~0.44 m to the side of the ellipse centre
        sess.rig.robot.displace(q)
        _advance(sess, 0.002)
        r = math.hypot(*tick.p_uv)
        assert r > radius
        rec = tick.status["recovery"]
        assert "centre of the ellipse" in rec["message"]
        assert rec["distance_m"] == pytest.approx(r - radius, abs=1e-9)
        assert not tick.command({"type": "reset"})["ok"]
    finally:
        sess.close()
