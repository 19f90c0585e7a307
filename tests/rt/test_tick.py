"""The tick wired to an analytic plant: the loop finds a known optimum, obeys commands, goes safe.

The plant is a test double whose EMG amplitude depends on the orientation the display shows
through a known π-periodic landscape, so the facts checked are the landscape's maxima, not the
implementation.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from backend.rt.tick import Tick, TickSettings
from core.errors import ConfigurationError
from core.geometry import DisplayPlane
from core.telemetry import FIELDS, SafetyFlag
from hardware.interfaces import DeviceState, Display, EmgSource, IoStatus, Rig, RobotState
from tests.doubles import LifecycleRobot

FS = 2000.0
CENTER = np.array([0.6, 0.0, 0.0])


def bimodal(theta: float) -> float:
    """π-periodic, maxima near +35° and −50° (the paper's two optima), range about [0, 1]."""
    k = 2.0
    return math.exp(k * (math.cos(2 * (theta - math.radians(35))) - 1)) + 0.9 * math.exp(
        k * (math.cos(2 * (theta + math.radians(50))) - 1)
    )


class FakeModel:
    n_joints = 4

    def fk(self, q: np.ndarray) -> np.ndarray:
        return CENTER + np.array([0.0, 0.01 * q[0], 0.01 * q[1]])

    def gravity(self, q: np.ndarray) -> np.ndarray:
        return np.array([0.0, 3.0, 0.5, 0.2])

    def jacobian(self, q: np.ndarray) -> np.ndarray:
        return np.zeros((3, 4))


class FakeRobot(LifecycleRobot):
    def __init__(self) -> None:
        self.state = DeviceState.UNCONFIGURED
        self.q = np.zeros(4)
        self.dq = np.zeros(4)
        self.written: list[np.ndarray] = []
        self.fail_reads = False

    def read(self) -> tuple[IoStatus, RobotState]:
        if self.fail_reads:
            return IoStatus.ERROR, RobotState(self.q, self.dq)
        return IoStatus.OK, RobotState(self.q.copy(), self.dq.copy())

    def write(self, tau_nm: np.ndarray) -> IoStatus:
        self.written.append(np.array(tau_nm))
        return IoStatus.OK


class FakeDisplay(Display):
    def __init__(self) -> None:
        self.theta = 0.0

    def show(self, t_s: float, p_des_m: np.ndarray, theta_rad: float) -> None:
        self.theta = theta_rad


class LandscapeEmg(EmgSource):
    """100 Hz carrier whose amplitude follows the landscape at the displayed orientation."""

    def __init__(self, display: FakeDisplay, amp_v: float = 2e-4, depth: float = 0.25) -> None:
        self.display = display
        self.state = DeviceState.UNCONFIGURED
        self.n = 0
        self.amp = amp_v
        self.depth = depth
        self.dropout = False
        self.nan = False

    def start(self) -> None:
        self.state = DeviceState.ACTIVE

    def stop(self) -> None:
        self.state = DeviceState.INACTIVE

    def read(self, max_samples: int | None = None) -> tuple[IoStatus, np.ndarray]:
        m = max_samples or 1
        if self.dropout:
            self.n += m
            return IoStatus.OK, np.zeros((0, 4))
        t = (self.n + np.arange(m)) / FS
        self.n += m
        a = self.amp * (1.0 + self.depth * bimodal(self.display.theta))
        x = np.outer(np.sin(2 * math.pi * 100.0 * t), np.full(4, a))
        if self.nan:
            x[:] = np.nan
        return IoStatus.OK, x


def make_tick(block: int = 1, subject: object = None) -> tuple[Tick, FakeRobot, LandscapeEmg]:
    disp = FakeDisplay()
    robot = FakeRobot()
    emg = LandscapeEmg(disp)
    rig = Rig(name="fake", robot=robot, emg=emg, display=disp, simulated=True,
              robot_model=FakeModel(), display_plane=DisplayPlane(center_w=CENTER),
              q_des=np.zeros(4), subject=subject)  # type: ignore[arg-type]
    return Tick(rig, TickSettings(), block=block), robot, emg


def run(tick: Tick, seconds: float) -> list[dict]:
    events = []
    for _ in range(int(round(seconds * FS / tick.block))):
        tick.step()
        events.extend(tick.drain_events())
    return events


def start(tick: Tick, **cfg) -> dict:
    base = {"trial_id": 7, "weights": [1, 5, 3, 5], "theta0_rad": 0.0, "max_duration_s": 120.0}
    base.update(cfg)
    return tick.command({"type": "start_trial", "config": base})


@pytest.mark.parametrize(("theta0_deg", "expect_deg"), [(0.0, 35.0), (-75.0, -50.0)])
def test_loop_climbs_to_the_nearest_landscape_maximum(theta0_deg: float, expect_deg: float) -> None:
    # the exact maxima of the weighted landscape (the two bumps overlap a little)
    grid = np.radians(np.linspace(-89.9, 90, 3600))
    vals = np.array([bimodal(t) for t in grid])
    peaks = [math.degrees(grid[i]) for i in range(1, len(grid) - 1) if vals[i] > vals[i - 1] and vals[i] >= vals[i + 1]]
    target = min(peaks, key=lambda p: abs(p - expect_deg))
    # scale (averaged ESC: time constant ≈ 2/(k·a·|J''|)): J = 14·(2/π)·2e-4·(1 + 0.25·f), so J'' ≈ −3.6e-3 V/rad² at the peak;
    # k = 4000, ω_l = 0.3 give an averaged loop with ω_n ≈ 0.35 rad/s and ζ ≈ 0.4
    tick, _, _ = make_tick(block=4)
    esc = {"k": 4000.0, "omega_l": 0.3}
    # the classic (gradient) ESC climbs the nearest hill; the model seeker looks for the global one
    cfg = {"theta0_rad": math.radians(theta0_deg), "esc": esc, "stop_on_convergence": False,
           "max_duration_s": 60.0, "seeker": "classic"}
    assert start(tick, **cfg)["ok"]
    events = run(tick, 61.0)
    ended = [e for e in events if e["type"] == "trial_ended"]
    assert ended and ended[0]["status"] == "completed"
    res = ended[0]["result"]
    assert abs(math.degrees(res["final_theta_rad"]) - target) < 3.0, (res, target)
    assert res["converged"]
    conv = [e for e in events if e["type"] == "converged"]
    assert len(conv) == 1 and conv[0]["declared_at_s"] >= 2.0 + 1 / 0.3 + 10.0


def test_block_and_per_sample_ticks_agree() -> None:
    a, _, _ = make_tick(block=1)
    b, _, _ = make_tick(block=4)
    for t in (a, b):
        assert start(t, theta0_rad=0.3)["ok"]
        run(t, 5.0)
    assert a.theta_hat == pytest.approx(b.theta_hat, abs=1e-9)
    np.testing.assert_allclose(a.row, b.row, rtol=1e-9, atol=1e-12)


def test_rows_carry_time_trial_and_weights() -> None:
    tick, _, _ = make_tick()
    assert start(tick)["ok"]
    ts = []
    for _ in range(10):
        tick.step()
        ts.append(tick.row[FIELDS["t_s"].start])
    np.testing.assert_allclose(np.diff(ts), 1 / FS)
    assert tick.row[FIELDS["trial_id"].start] == 7
    np.testing.assert_array_equal(tick.row[FIELDS["weights"]], [1, 5, 3, 5])


def test_weights_change_mid_trial_takes_effect_immediately() -> None:
    tick, _, _ = make_tick()
    assert start(tick)["ok"]
    run(tick, 3.0)
    j_before = tick.J
    ack = tick.command({"type": "set_weights", "weights": [2, 10, 6, 10]})
    assert ack["ok"]
    tick.step()
    # all channels equal: doubling every weight doubles J at once
    assert pytest.approx(2 * j_before, rel=2e-3) == tick.J
    bad = tick.command({"type": "set_weights", "weights": [1, 2, 3]})
    assert not bad["ok"] and bad["field"] == "weights"


def test_invalid_start_names_the_field_and_nothing_starts() -> None:
    tick, _, _ = make_tick()
    for cfg, field in (({"weights": [0, 0, 0, 0]}, "weights"), ({"theta0_rad": 2.0}, "theta0_rad"),
                       ({"esc": {"omega": 0.05}}, "esc.omega"), ({"esc": {"bogus": 1}}, "esc.bogus"),
                       ({"colour": 1}, "colour")):
        ack = start(tick, **cfg)
        assert not ack["ok"] and ack["field"] == field, ack
    assert tick.trial is None
    assert start(tick)["ok"]
    assert not start(tick)["ok"], "a second trial while one runs must be refused"


def test_estop_latches_goes_safe_and_reset_resumes_nothing() -> None:
    tick, robot, _ = make_tick()
    robot.q[2] = 0.2  # J3 off its held angle: the PD pushes back, so PD + g differs from g
    assert start(tick)["ok"]
    run(tick, 1.0)
    assert np.abs(robot.written[-1] - FakeModel().gravity(robot.q)).max() > 1.0
    assert tick.command({"type": "estop", "reason": "test"})["ok"]
    events = run(tick, 0.01)
    assert not any(e["type"] == "trial_started" for e in events)
    assert tick.trial is None and tick.last_result is not None
    assert tick.last_result["status"] == "aborted"
    # safe state: gravity support only (no PD), from the very next robot cycle
    np.testing.assert_allclose(robot.written[-1], FakeModel().gravity(robot.q))
    assert int(tick.row[FIELDS["flags"].start]) & SafetyFlag.ESTOP
    refused = start(tick, trial_id=8)
    assert not refused["ok"] and "e-stop" in refused["error"]
    assert tick.command({"type": "reset"})["ok"]
    run(tick, 0.5)
    assert tick.trial is None, "nothing resumes by itself after a reset"
    assert start(tick, trial_id=9)["ok"]


def test_emg_dropout_holds_the_seeker_and_flags() -> None:
    tick, _, emg = make_tick()
    assert start(tick, theta0_rad=0.2)["ok"]
    run(tick, 8.0)
    emg.dropout = True
    run(tick, 0.06)
    th = tick.theta_hat
    run(tick, 1.0)
    flags = int(tick.row[FIELDS["flags"].start])
    assert flags & SafetyFlag.EMG_TIMEOUT and flags & SafetyFlag.ESC_HOLD
    assert tick.theta_hat == th, "θ̂ must be frozen while EMG is missing"
    emg.dropout = False
    run(tick, 0.5)
    assert not int(tick.row[FIELDS["flags"].start]) & SafetyFlag.EMG_TIMEOUT


def test_non_finite_emg_is_flagged_and_does_not_poison_the_filters() -> None:
    tick, _, emg = make_tick()
    assert start(tick)["ok"]
    run(tick, 3.0)
    emg.nan = True
    run(tick, 0.2)
    assert int(tick.row[FIELDS["flags"].start]) & SafetyFlag.EMG_INVALID
    emg.nan = False
    run(tick, 1.0)
    assert np.all(np.isfinite(tick.act)) and math.isfinite(tick.J_f)


def test_robot_read_errors_fault_the_rig() -> None:
    tick, robot, _ = make_tick()
    assert start(tick)["ok"]
    robot.fail_reads = True
    events = run(tick, 0.02)
    assert any(e["type"] == "fault" for e in events)
    assert tick.safety.latched and tick.trial is None
    refused = tick.command({"type": "reset"})
    assert refused["ok"] is True  # the fake robot is not in FAULT state: the cause is gone


def test_mvc_units_normalise_the_envelopes_for_the_trial_only() -> None:
    tick, _, _ = make_tick()
    run(tick, 0.5)
    env_v = tick.act.copy()  # ~ (2/π)·2e-4·(1 + 0.25 f) V at the idle orientation
    norm = {"rest_v": [0.0] * 4, "mvc_v": [float(2 * env_v[0])] * 4}
    assert start(tick, objective_units="mvc", normalization=norm)["ok"]
    run(tick, 0.05)
    np.testing.assert_allclose(tick.act, 0.5, rtol=0.05)  # half of the stated MVC
    tick.command({"type": "stop"})
    run(tick, 0.05)
    np.testing.assert_allclose(tick.act, env_v, rtol=0.05)  # back in volts after the trial
    bad = start(tick, trial_id=8, objective_units="mvc")
    assert not bad["ok"] and bad["field"] == "normalization"
    bad = start(tick, trial_id=8, objective_units="mvc",
                normalization={"rest_v": [1e-3] * 4, "mvc_v": [1e-4] * 4})
    assert not bad["ok"] and bad["field"] == "normalization"


def test_subject_commands_need_a_simulated_subject() -> None:
    tick, _, _ = make_tick()
    ack = tick.command({"type": "subject", "action": "effort", "muscle": "biceps_brachii"})
    assert not ack["ok"] and "no simulated subject" in ack["error"]

    class Subject:
        def __init__(self) -> None:
            self.calls: list[tuple] = []

        def set_effort_override(self, muscle, level=1.0):
            self.calls.append(("effort", muscle, level))

        def set_fatigue_enabled(self, enabled):
            self.calls.append(("fatigue", enabled))

        def rest(self, duration_s):
            self.calls.append(("rest", duration_s))

        def clear_fatigue(self):
            self.calls.append(("clear",))

    subj = Subject()
    tick, _, _ = make_tick(subject=subj)
    assert tick.command({"type": "subject", "action": "effort", "muscle": "biceps_brachii", "level": 1.0})["ok"]
    assert tick.command({"type": "subject", "action": "clear_fatigue"})["ok"]
    assert tick.command({"type": "subject", "action": "rest", "duration_s": 30})["ok"]
    assert subj.calls == [("effort", "biceps_brachii", 1.0), ("clear",), ("rest", 30.0)]
    assert not tick.command({"type": "subject", "action": "effort", "level": 2.0})["ok"]


def test_a_subject_without_the_hooks_is_refused_when_the_tick_is_built() -> None:
    class Partial:
        def clear_fatigue(self):
            pass

    with pytest.raises(ConfigurationError, match=r"set_effort_override.*set_fatigue_enabled.*rest"):
        make_tick(subject=Partial())


def test_non_finite_joint_angles_fault_instead_of_dropping_the_arm() -> None:
    tick, robot, _ = make_tick()
    assert start(tick)["ok"]
    run(tick, 0.5)
    robot.q[1] = np.nan
    events = run(tick, 0.01)
    assert any(e["type"] == "fault" and "non-finite" in e["reason"] for e in events)
    assert tick.trial is None and tick.safety.latched


def test_overrun_estop_carries_its_own_flag() -> None:
    tick, _, _ = make_tick()
    assert start(tick)["ok"]
    run(tick, 0.1)
    assert tick.command({"type": "estop", "reason": "overrun", "cause": "overrun"})["ok"]
    run(tick, 0.01)
    flags = int(tick.row[FIELDS["flags"].start])
    assert flags & SafetyFlag.OVERRUN_FAULT and flags & SafetyFlag.ESTOP


def test_reset_refused_while_the_hand_is_off_the_display_plane() -> None:
    tick, robot, _ = make_tick()
    tick.command({"type": "estop", "reason": "test"})
    tick.depth_m = 0.5  # as measured by the last robot cycle
    refused = tick.command({"type": "reset"})
    assert not refused["ok"] and "off the display plane" in refused["error"]
