"""Exercise interaction on the simulated rig: passivity, limits, fades, e-stop, adaptation, probe."""

from __future__ import annotations

import math

import numpy as np
import pytest

from backend.control.exercise import resolve_exercise
from backend.rt.runner import HeadlessSession


@pytest.fixture(scope="module")
def sess():
    s = HeadlessSession(subject="default", seed=3, fatigue=False)
    yield s
    s.close()


def _start(sess, exercise, duration=30.0, theta0=0.3):
    cfg = {"trial_id": sess._next_id, "weights": [1, 5, 3, 5], "theta0_rad": theta0,
           "max_duration_s": duration, "stop_on_convergence": False, "mode": "fixed",
           "exercise": exercise}
    sess._next_id += 1
    ack = sess.tick.command({"type": "start_trial", "config": cfg})
    assert ack["ok"], ack


def _run_cycles(sess, n):
    """Advance n robot cycles; per cycle: delivered force, hand p and v (display plane), τ."""
    tick = sess.tick
    u, v = tick._u, tick._v
    out = []
    for _ in range(n):
        sess._advance()
        jac = tick.model.jacobian(tick.q)
        vw = jac @ tick.dq
        out.append((*tick.interaction_force_uv, *tick.p_uv.tolist(), float(vw @ u), float(vw @ v),
                    *tick.tau.tolist(), tick.trial is not None))
    tick.drain_events()
    return np.array(out)


def test_resist_is_passive_over_30_s_and_inside_the_limits(sess):
    _start(sess, {"preset": "resist", "damping_n_s_m": 30.0}, duration=30.0)
    rec = _run_cycles(sess, int(30.0 * 500) + 10)
    f, p, vel, tau = rec[:, 0:2], rec[:, 2:4], rec[:, 4:6], rec[:, 6:10]
    # F·v at every cycle (the law opposes the measured velocity): never positive
    assert np.all(np.sum(f * vel, axis=1) <= 1e-12)
    # the work of the held force over each period, ∫ F·v dt exactly: negative in total
    work = float(np.sum(f[:-1] * np.diff(p, axis=0)))
    assert work < -10.0  # J: 30 N·s/m at ~0.4 m/s for 30 s removes hundreds of joules
    res = sess.tick.last_result
    assert res["interaction_work_j"] <= 0.0
    assert res["interaction_work_j"] == pytest.approx(work, rel=0.05)
    assert np.max(np.hypot(f[:, 0], f[:, 1])) <= sess.tick.settings.safety.interaction_force_max_n + 1e-9
    lim = np.asarray(sess.tick.settings.safety.tau_limit_nm)
    assert np.all(np.abs(tau) <= lim + 1e-9)
    # the subject pushed through: tracking in the paper's band
    assert res["rms_tracking_error_m"] < 0.04


def test_assist_fades_in_and_out_and_is_capped(sess):
    ex = {"preset": "assist", "stiffness_n_m": 300.0, "force_cap_n": 12.0, "fade_s": 0.5}
    _start(sess, ex, duration=6.0)
    rec = _run_cycles(sess, int(8.0 * 500))
    mag = np.hypot(rec[:, 0], rec[:, 1])
    active = rec[:, 10].astype(bool)
    assert np.max(mag) <= 12.0 + 1e-9 and np.max(mag) > 1.0
    assert mag[0] <= 12.0 * 1e-4  # starts from nothing
    # fade-in: over the first 0.5 s the force stays below the fade envelope times the cap
    t = np.arange(mag.size) / 500.0
    x = np.clip(t / 0.5, 0, 1)
    env = 12.0 * x * x * (3 - 2 * x)
    assert np.all(mag[t < 0.5] <= env[t < 0.5] + 12.0 * 0.02)
    # fade-out after the trial ended: not cut at once; gone once the cursor has stopped (1 s)
    end = int(np.argmin(active))  # first cycle without a trial
    assert end > 0
    assert np.max(mag[end - 5:end]) > 0.5
    assert np.max(mag[end + 40:end + 60]) > 0.1  # still there 0.1 s after the end
    assert np.all(mag[end + 510:] == 0.0)


def test_estop_leaves_gravity_support_from_its_first_cycle(sess):
    _start(sess, {"preset": "assist", "stiffness_n_m": 200.0}, duration=20.0)
    _run_cycles(sess, 1500)
    tick = sess.tick
    assert math.hypot(*tick.interaction_force_uv) > 0.5
    tick.command({"type": "estop", "reason": "test"})
    sess._advance()  # the first robot cycle after the e-stop
    g = tick.model.gravity(tick.q)
    assert tick.tau == pytest.approx(g, abs=1e-12)
    assert tick.interaction_force_uv == [0.0, 0.0]
    tick.drain_events()
    ok = tick.command({"type": "reset"})
    if ok["ok"]:
        _run_cycles(sess, 50)
        assert tick.interaction_force_uv == [0.0, 0.0]  # a reset does not bring it back


def test_subject_learns_the_resistance_and_paper_task_is_unchanged():
    s = HeadlessSession(subject="small_weak", seed=5, fatigue=False)
    try:
        for th in (0.0, 1.4, -1.4):
            s.run_trial({"weights": [1, 5, 3, 5], "theta0_rad": th, "max_duration_s": 8.0,
                         "stop_on_convergence": False, "mode": "fixed", "exercise": "paper"}, record=False)
        assert s.subject.adaptation["b_ff_n_s_m"] == 0.0  # the paper's task: no feedforward at all
        s.run_trial({"weights": [1, 5, 3, 5], "theta0_rad": 0.0, "max_duration_s": 8.0,
                     "stop_on_convergence": False, "mode": "fixed",
                     "exercise": {"preset": "resist", "damping_n_s_m": 25.0}}, record=False)
        ad = s.subject.adaptation
        # the field's damping plus the robot's own friction (~5 N·s/m), minus the offset
        assert ad["b_est_n_s_m"] == pytest.approx(25.0 + 5.0, abs=4.0)
        assert ad["b_ff_n_s_m"] > 0.8 * (ad["b_est_n_s_m"] - 6.5)  # within a few revolutions
    finally:
        s.close()


def test_exercise_stored_with_the_trial_and_its_result(sess):
    run = sess.run_trial({"weights": [1, 5, 3, 5], "theta0_rad": 0.0, "max_duration_s": 3.0,
                          "stop_on_convergence": False, "mode": "fixed", "exercise": "resist-light"},
                         record=False)
    assert run.config["exercise"] == resolve_exercise("resist-light").to_dict()
    assert run.config["t_rev_s"] == resolve_exercise("resist-light").period_s
    assert run.result["exercise"]["name"] == "resist-light"
    assert run.summary()["exercise"]["name"] == "resist-light"


def test_back_to_back_trials_keep_the_resistance(sess):
    """The same law in the next trial carries on from its fade: no drop the subject would lurch into."""
    ex = {"preset": "resist", "damping_n_s_m": 30.0}
    _start(sess, ex, duration=6.0)
    _run_cycles(sess, int(6.0 * 500) + 2)  # trial over, the resistance fading out
    before = math.hypot(*sess.tick.interaction_force_uv)
    _start(sess, ex, duration=4.0)
    rec = _run_cycles(sess, 5)
    assert before > 1.0
    assert np.hypot(rec[0, 0], rec[0, 1]) > 0.5 * before
    _run_cycles(sess, int(4.5 * 500))
    assert sess.tick.last_result["status"] == "completed"


def test_the_cursor_never_jumps_when_a_new_exercise_follows_an_unfinished_morph() -> None:
    # A trial on a bigger ellipse that ends before its 2-s size morph is over leaves the resting
    # cursor on intermediate axes; the next trial must morph from those, not from the previous
    # trial's target size (a 3-cm jump under the hand threw the simulated subject's arm on the
    # e2e server, and would jerk a person's). The cursor moves at most v·dt per EMG sample:
    # 2π·0.20 m / 2 s ≈ 0.63 m/s, 0.31 mm per 0.5-ms sample on the largest ellipse here.
    s = HeadlessSession(subject="default", seed=1, fatigue=False)
    try:
        tick = s.tick
        steps: list[float] = []
        last = tick.p_des.copy()

        def run(n: int) -> None:
            nonlocal last
            for _ in range(n):
                s.advance()
                steps.append(float(np.hypot(*(tick.p_des - last))))
                last = tick.p_des.copy()

        for exercise, seconds in (("paper", 3.0), ("resist", 0.7), ("paper", 3.0)):
            _start(s, exercise, duration=seconds, theta0=0.0)
            run(int(seconds * 500) + 600)  # the trial, then 1.2 s of the cursor slowing to rest
        axes_after = tick.trajectory.current_axes_m
        assert axes_after[0] < 0.20  # the resist trial's morph to 0.20 m was left unfinished...
        assert max(steps) < 0.5e-3 * 4  # ...and no robot cycle (4 samples) moved the cursor > 2 mm
    finally:
        s.close()


def test_continued_trajectory_starts_exactly_where_the_cursor_is() -> None:
    from backend.control.trajectory import Ellipse, EllipseTrajectory

    tr = EllipseTrajectory(Ellipse(0.15, 0.06, 2.0), 0.4)
    tr.step(0.0, 0.3)
    tr = tr.continued(Ellipse(0.20, 0.06, 2.0), morph_s=2.0)
    for _ in range(500):  # 0.5 s of a 2-s morph
        tr.step(1e-3, 0.3)
    a_mid, b_mid = tr.current_axes_m
    assert 0.15 < a_mid < 0.20 and b_mid == pytest.approx(0.06)
    p = tr.position(0.3)
    nxt = tr.continued(Ellipse(0.15, 0.06, 2.0), morph_s=2.0)
    assert nxt.current_axes_m == (a_mid, b_mid)
    np.testing.assert_array_equal(nxt.position(0.3), p)
    same = nxt.continued(Ellipse(a_mid, b_mid, 2.0), morph_s=2.0)  # no size change: no morph
    assert same.current_axes_m == (a_mid, b_mid)
