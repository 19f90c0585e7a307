"""The tick's inlined motion shaping equals the blocks of backend.control.motion bit for bit; its
commands come from one table; one list of causes refuses a reset and gives the advice."""

from __future__ import annotations

import numpy as np
import pytest

from backend.control import trajectory as trajectory_mod
from backend.control.motion import CursorRamp, ThetaRateLimiter
from backend.control.seekers import SeekerSpec, register, unregister
from backend.rt.tick import _SUBJECT_ACTIONS, RESET_CAUSES, Tick
from core.telemetry import FIELDS, SafetyFlag
from hardware.interfaces import DeviceState
from tests.rt.test_tick import make_tick, start

TH = FIELDS["theta_rad"].start
FL = FIELDS["flags"].start


class Jumper:
    """Commands far-apart orientations in turn (across the ±π/2 wrap too), every ``hold`` calls."""

    uses_filtered_j = True
    TARGETS = (1.4, -1.4, 0.2, -1.5, 1.5, -0.6)

    def __init__(self, theta0: float, hold: int = 2500) -> None:
        self.theta_hat = theta0
        self.holding = False
        self.hold = hold
        self.calls = 0
        self.last_cmd = theta0

    def step(self, j: float, theta_applied_rad: float) -> float:
        self.last_cmd = self.TARGETS[(self.calls // self.hold) % len(self.TARGETS)]
        self.calls += 1
        self.theta_hat = self.last_cmd
        return self.last_cmd

    def estimate(self) -> None:
        return None


@pytest.fixture
def jumper():
    made: list[Jumper] = []

    def build(ctx, params):
        made.append(Jumper(ctx.theta0_rad))
        return made[-1]

    register(SeekerSpec("jumper", build))
    yield made
    unregister("jumper")


def test_the_ticks_theta_and_rate_flag_equal_the_limiter_block(jumper) -> None:
    tick, _, _ = make_tick(block=1)
    theta0 = 1.2
    assert start(tick, theta0_rad=theta0, seeker="jumper", stop_on_convergence=False, max_duration_s=20.0)["ok"]
    ref = ThetaRateLimiter(tick._theta_step_max, theta=tick.theta)
    n_limited = n_wrapped = 0
    for _ in range(int(18.0 * 2000)):
        calls = jumper[0].calls if jumper else 0
        before = ref.theta
        tick.step()
        cmd = jumper[0].last_cmd if jumper and jumper[0].calls > calls else theta0
        th, limited = ref.step(cmd)
        assert tick.row[TH] == th
        assert bool(int(tick.row[FL]) & SafetyFlag.THETA_RATE_LIMITED) == limited
        n_limited += limited
        n_wrapped += abs(th - before) > 1.0
    assert jumper and jumper[0].calls > 20000  # the seeker ran
    assert n_limited > 10000 and n_wrapped >= 2  # the limiter worked, across the wrap


def test_the_ticks_cursor_advance_equals_the_ramp_block(monkeypatch) -> None:
    advances: list[float] = []
    step = trajectory_mod.EllipseTrajectory.step

    def recording_step(self, dt_s, theta_rad):
        advances.append(dt_s)
        return step(self, dt_s, theta_rad)

    monkeypatch.setattr(trajectory_mod.EllipseTrajectory, "step", recording_step)
    # the Python path calls the trajectory (the compiled path repeats its arithmetic: tests/rt/test_tick_kernel.py)
    monkeypatch.setattr(Tick, "compiled_path", False)
    tick, _, _ = make_tick(block=1)
    ref = CursorRamp(tick.dt, tick.settings.cursor_ramp_s)
    n_moving = 0
    for second in range(12):
        if second in (1, 6):  # two trials: ramp up, full speed, ramp down, rest
            assert start(tick, trial_id=second, max_duration_s=3.0, stop_on_convergence=False)["ok"]
        for _ in range(2000):
            running = tick.run is not None
            del advances[:]
            tick.step()
            adv = ref.step(running)
            assert advances == ([] if ref.stopped else [adv])
            n_moving += not ref.stopped
    assert tick.trial is None and ref.stopped
    assert n_moving > 2 * (3 * 2000 + 1000)


def test_the_accepted_commands_are_the_tables_keys() -> None:
    tick, _, _ = make_tick()
    reply = tick.command({"type": "frobnicate"})
    assert not reply["ok"]
    listed = reply["error"].split("accepted: ", 1)[1].split(", ")
    assert listed == list(Tick.COMMANDS)
    # the commands the RT clients send, each reaching its handler
    assert set(Tick.COMMANDS) == {"start_trial", "stop", "set_weights", "estop", "reset", "display", "status",
                                  "subject", "shutdown"}
    for name in Tick.COMMANDS:
        fresh, _, _ = make_tick()
        assert "unknown command" not in str(fresh.command({"type": name}).get("error", ""))
    assert "unknown command type ['x']" in tick.command({"type": ["x"]})["error"]


class Subject:
    def __init__(self) -> None:
        self.calls: list[str] = []

    def set_effort_override(self, muscle, level) -> None:
        self.calls.append("effort")

    def set_fatigue_enabled(self, on) -> None:
        self.calls.append("fatigue")

    def rest(self, seconds) -> None:
        self.calls.append("rest")

    def clear_fatigue(self) -> None:
        self.calls.append("clear_fatigue")


def test_the_accepted_subject_actions_are_the_tables_keys() -> None:
    subj = Subject()
    tick, _, _ = make_tick(subject=subj)
    reply = tick.command({"type": "subject", "action": "juggle"})
    assert reply["error"].split("accepted: ", 1)[1].split(", ") == list(_SUBJECT_ACTIONS)
    for action in _SUBJECT_ACTIONS:
        assert tick.command({"type": "subject", "action": action, "muscle": "biceps"})["ok"]
    assert subj.calls == list(_SUBJECT_ACTIONS)


def _refusal_and_advice(tick: Tick) -> tuple[str, str]:
    reply = tick.command({"type": "reset"})
    assert not reply["ok"]
    return reply["error"], tick.status["recovery"]["message"]


def test_one_cause_list_gives_the_refusal_and_the_advice_in_its_order() -> None:
    """Every cause the fake rig can produce at once (its arm has no depth off the plane: the
    golden test covers that one); fixing them in turn walks the list in its order."""
    tick, robot, emg = make_tick()
    tick.step()
    tick.command({"type": "estop", "reason": "drill"})
    assert [c.__name__ for c in RESET_CAUSES] == ["_robot_fault", "_emg_fault", "_joint_speed",
                                                  "_workspace_radius", "_depth"]
    robot.state = DeviceState.FAULT
    emg.state = DeviceState.FAULT
    robot.dq = np.full(4, 50.0)
    robot.q = np.array([60.0, 0.0, 0.0, 0.0])  # the fake arm's hand is 0.6 m right of the centre

    def robot_cycle() -> None:
        for _ in range(tick.decimation):
            tick.step()

    robot_cycle()
    seen = []
    for fix in (lambda: setattr(robot, "state", DeviceState.INACTIVE),
                lambda: setattr(emg, "state", DeviceState.ACTIVE),
                lambda: setattr(robot, "dq", np.zeros(4)),
                lambda: setattr(robot, "q", np.zeros(4))):
        present = [(c.__name__, c(tick)) for c in RESET_CAUSES]
        name, first = next((n, c) for n, c in present if c is not None)
        refusal, advice = _refusal_and_advice(tick)
        assert refusal == f"cannot reset: {first.refusal}"
        assert advice == first.advice
        seen.append(name)
        if name == "_workspace_radius":
            assert tick.status["recovery"]["distance_m"] == pytest.approx(0.6 - 0.4)
        fix()
        robot_cycle()
    assert seen == ["_robot_fault", "_emg_fault", "_joint_speed", "_workspace_radius"]
    assert all(c(tick) is None for c in RESET_CAUSES)
    assert tick.status["recovery"]["message"].startswith("safe state (drill)")
    assert tick.command({"type": "reset"})["ok"]
