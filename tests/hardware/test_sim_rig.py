"""Simulated rig: lifecycle rules, EMG released by clock time, injected faults, the registry and
the clocks. The subject is a small test double (a spring pulling the hand toward what it sees)."""

from __future__ import annotations

import math
import sys
import types
from collections.abc import Callable
from typing import Any

import numpy as np
import pytest

from backend.control.robot import paper_controller
from core.clock import ClockError, MonotonicClock, VirtualClock
from core.errors import DeviceError
from core.geometry import DisplayPlane
from hardware.interfaces import DeviceState, IoStatus, Rig
from hardware.registry import RigSpecError, available_rigs, make_rig, parse_rig_spec
from hardware.sim.rig import SimFaults, SimRigError, make_sim_rig
from hardware.wam.model import NOMINAL_Q

T = 1.0 / 500.0  # robot period
TS = 1.0 / 2000.0  # EMG period


class SpringSubject:
    """Pulls the hand toward the cursor it was last shown; EMG sample m has value m·1e-6 V on
    channel 0 (so order and gaps are visible) and −m·1e-6 V on channel 1."""

    muscle_names = ("lateral_deltoid", "anterior_deltoid", "biceps_brachii", "pectoralis_major")

    def __init__(self, plane: DisplayPlane | None = None, k_n_m: float = 200.0, b_n_s_m: float = 20.0):
        self.plane = plane
        self.k, self.b = k_n_m, b_n_s_m
        self.activations = np.zeros(4)
        self.seen: list[tuple[float, np.ndarray, float]] = []
        self.steps: list[tuple[float, float]] = []
        self.m = 0

    def reset(self, hand_w: np.ndarray, seed: int) -> None:
        self.hand0 = np.array(hand_w, dtype=float)
        self.target_w = self.hand0.copy()
        self.seed = seed
        self.m = 0

    def see(self, t_s: float, p_des_uv: np.ndarray, theta_rad: float) -> None:
        self.seen.append((t_s, np.array(p_des_uv), theta_rad))
        if self.plane is not None:
            self.target_w = self.plane.to_world(p_des_uv)

    def step(self, t_s: float, dt_s: float, hand_w: np.ndarray, hand_vel_w: np.ndarray) -> np.ndarray:
        self.steps.append((t_s, dt_s))
        return self.k * (self.target_w - hand_w) - self.b * hand_vel_w

    def emg(self, n_samples: int) -> np.ndarray:
        idx = np.arange(self.m + 1, self.m + n_samples + 1, dtype=float)
        self.m += n_samples
        out = np.zeros((n_samples, 4))
        out[:, 0] = idx * 1e-6
        out[:, 1] = -idx * 1e-6
        return out

    def fatigue_state(self) -> dict[str, Any]:
        return {}

    def set_fatigue_enabled(self, enabled: bool) -> None:
        pass


def new_rig(**kw: Any) -> tuple[Rig, SpringSubject, VirtualClock]:
    clock = kw.pop("clock", VirtualClock())
    subj = kw.pop("subject_model", SpringSubject())
    rig = make_sim_rig(clock=clock, subject_model=subj, **kw)
    if subj.plane is None:
        subj.plane = rig.display_plane
    return rig, subj, clock


def active(rig: Rig) -> None:
    rig.robot.configure()
    rig.robot.activate()
    rig.emg.start()


def gravity(rig: Rig) -> np.ndarray:
    return rig.robot_model.gravity(rig.robot.read()[1].q_rad)  # type: ignore[union-attr]


def run_robot(
    rig: Rig, clock: VirtualClock, seconds: float, tau: Callable[[Rig], np.ndarray] | None = None
) -> list[np.ndarray]:
    """Robot-rate loop: read, write (gravity support unless tau given), advance the clock; returns
    all EMG released."""
    got = []
    for _ in range(int(round(seconds / T))):
        rig.robot.write(gravity(rig) if tau is None else tau(rig))
        clock.advance(T)
        status, x = rig.emg.read()
        assert status is IoStatus.OK
        got.append(x)
    return got


# --- construction -------------------------------------------------------------------------------
def test_rig_starts_at_nominal_and_resets_subject_there() -> None:
    rig, subj, _ = new_rig(seed=7)
    model = rig.robot_model
    rig.robot.configure()
    status, st = rig.robot.read()
    assert status is IoStatus.OK
    np.testing.assert_array_equal(st.q_rad, NOMINAL_Q)
    np.testing.assert_array_equal(st.dq_rad_s, 0.0)
    np.testing.assert_allclose(subj.hand0, model.fk(NOMINAL_Q))  # type: ignore[union-attr]
    assert subj.seed == 7
    plane = rig.display_plane
    np.testing.assert_allclose(plane.center_w, model.fk(NOMINAL_Q))  # type: ignore[union-attr]
    assert rig.simulated and rig.info["sim_wam"] is not None and rig.info["self_paced"] is False
    assert rig.robot.rate_hz == 500.0 and rig.emg.sample_rate_hz == 2000.0 and rig.emg.n_channels == 4


# --- lifecycle ----------------------------------------------------------------------------------
def test_lifecycle_rules() -> None:
    rig, subj, clock = new_rig()
    robot = rig.robot
    assert robot.state is DeviceState.UNCONFIGURED
    assert robot.write(np.zeros(4)) is IoStatus.ERROR
    assert robot.read()[0] is IoStatus.ERROR
    assert robot.sim_time_s == 0.0 and not subj.steps  # type: ignore[attr-defined]  # nothing moved
    with pytest.raises(DeviceError):
        robot.activate()
    robot.configure()
    assert robot.state is DeviceState.INACTIVE
    # INACTIVE: torques refused, but the period passes with gravity support only
    q0 = robot.read()[1].q_rad
    for _ in range(250):
        assert robot.write(np.array([0.0, 0.0, 0.0, 15.0])) is IoStatus.ERROR
        clock.advance(T)
    assert robot.sim_time_s == pytest.approx(0.5)
    assert np.abs(robot.read()[1].q_rad - q0).max() < 1e-4
    robot.activate()
    assert robot.state is DeviceState.ACTIVE
    assert robot.write(gravity(rig)) is IoStatus.OK
    robot.deactivate()
    assert robot.state is DeviceState.INACTIVE
    robot.close()
    assert robot.state is DeviceState.CLOSED
    assert robot.write(np.zeros(4)) is IoStatus.ERROR
    with pytest.raises(DeviceError):
        robot.configure()


def test_non_finite_torque_gives_error_and_gravity_support_only() -> None:
    rig, _, clock = new_rig()
    active(rig)
    q0 = rig.robot.read()[1].q_rad
    for _ in range(500):
        assert rig.robot.write(np.array([np.nan, 0.0, 0.0, 0.0])) is IoStatus.ERROR
        clock.advance(T)
    assert rig.robot.write(np.zeros(3)) is IoStatus.ERROR
    assert np.abs(rig.robot.read()[1].q_rad - q0).max() < 1e-4  # held, not fallen
    assert rig.robot.state is DeviceState.ACTIVE


def test_injected_robot_fault_and_recovery() -> None:
    rig, _, clock = new_rig(faults=SimFaults(robot_fault_at_s=0.1))
    active(rig)
    run_robot(rig, clock, 0.1)
    assert rig.robot.state is DeviceState.ACTIVE
    status, st = rig.robot.read()
    assert status is IoStatus.FAULT and rig.robot.state is DeviceState.FAULT
    assert "injected" in (rig.robot.fault_reason() or "")
    assert rig.robot.write(np.zeros(4)) is IoStatus.FAULT
    with pytest.raises(DeviceError, match="deactivate"):
        rig.robot.configure()
    rig.robot.deactivate()
    rig.robot.configure()
    rig.robot.activate()
    assert rig.robot.read()[0] is IoStatus.OK and rig.robot.write(gravity(rig)) is IoStatus.OK


# --- EMG timing ---------------------------------------------------------------------------------
def test_emg_released_by_clock_one_sample_per_half_millisecond() -> None:
    rig, _, clock = new_rig()
    active(rig)
    values = []
    for k in range(400):  # 0.2 s of a 2 kHz tick: write every 4th sample, read every sample
        if k % 4 == 0:
            rig.robot.write(gravity(rig))
        status, x = rig.emg.read()
        assert status is IoStatus.OK
        # a sample stamped t is out once the clock reaches t: one per tick after the first
        assert x.shape == ((0, 4) if k == 0 else (1, 4))
        values.extend(x[:, 0].tolist())
        clock.advance(TS)
    # samples m = 1, 2, 3 ... in order, none missing, stamps m · 0.5 ms
    np.testing.assert_allclose(np.array(values) / 1e-6, np.arange(1, 400))
    assert rig.emg.last_sample_t_s == pytest.approx(399 * TS)  # type: ignore[union-attr]


def test_emg_not_due_is_held_and_max_samples_respected() -> None:
    rig, _, clock = new_rig()
    active(rig)
    for _ in range(10):
        rig.robot.write(gravity(rig))  # 20 ms simulated, the clock still at 0
    assert rig.emg.read()[1].shape == (0, 4)
    clock.advance(0.0101)
    status, x = rig.emg.read(max_samples=7)
    assert status is IoStatus.OK and x.shape == (7, 4)
    assert rig.emg.read()[1].shape == (13, 4)  # 20 due by 10 ms, 7 already taken
    clock.advance(1.0)
    assert rig.emg.read()[1].shape == (20, 4)


def test_emg_ring_wraps_in_order_and_drops_oldest_when_full() -> None:
    rig, _, clock = new_rig(emg_buffer_s=0.01)  # room for 20 samples
    active(rig)
    emg = rig.emg
    got: list[float] = []
    for _ in range(3):
        rig.robot.write(gravity(rig))
    clock.set(rig.robot.sim_time_s)  # type: ignore[union-attr]
    got.extend(emg.read(5)[1][:, 0].tolist())
    for _ in range(3):  # 19 pending: the ring wraps
        rig.robot.write(gravity(rig))
    clock.set(rig.robot.sim_time_s)  # type: ignore[union-attr]
    got.extend(emg.read()[1][:, 0].tolist())
    np.testing.assert_allclose(np.array(got) / 1e-6, np.arange(1, 25))
    for _ in range(10):  # 40 samples into 20 places, nobody reading
        rig.robot.write(gravity(rig))
    clock.set(rig.robot.sim_time_s)  # type: ignore[union-attr]
    x = emg.read()[1]
    assert emg.overflow_count == 20  # type: ignore[union-attr]
    np.testing.assert_allclose(x[:, 0] / 1e-6, np.arange(45, 65))  # the newest 20, in order


def test_reset_state_restarts_physics_and_subject() -> None:
    rig, subj, clock = new_rig()
    active(rig)
    run_robot(rig, clock, 0.1, tau=lambda r: gravity(r) + np.array([2.0, 0.0, 0.0, 0.0]))
    assert abs(rig.robot.read()[1].q_rad[0]) > 1e-3
    q = np.array([0.2, 0.9, 0.0, 1.5])
    rig.robot.reset_state(q, seed=11)  # type: ignore[union-attr]
    st = rig.robot.read()[1]
    np.testing.assert_array_equal(st.q_rad, q)
    np.testing.assert_array_equal(st.dq_rad_s, 0.0)
    assert st.t_s == clock.now() and subj.seed == 11
    np.testing.assert_allclose(subj.hand0, rig.robot_model.fk(q))  # type: ignore[union-attr]


def test_emg_read_refused_until_started() -> None:
    rig, _, _ = new_rig()
    rig.robot.configure()
    status, x = rig.emg.read()
    assert status is IoStatus.ERROR and x.shape == (0, 4)


@pytest.mark.parametrize("emg_rate_hz", [2000.0, 1925.926, 2148.148])
def test_emg_count_follows_the_rate_for_non_integer_ratios(emg_rate_hz: float) -> None:
    rig, _, clock = new_rig(emg_rate_hz=emg_rate_hz)
    active(rig)
    got = run_robot(rig, clock, 1.0)
    n = sum(x.shape[0] for x in got)
    assert n == math.floor(emg_rate_hz * 1.0 + 1e-9)  # every sample instant in (0, 1] s, once
    vals = np.concatenate(got)[:, 0] / 1e-6
    np.testing.assert_allclose(vals, np.arange(1, n + 1))


def test_self_paced_rig_releases_each_period_at_once() -> None:
    subj = SpringSubject()
    rig = make_sim_rig(subject_model=subj)
    assert rig.info["self_paced"] is True
    active(rig)
    rig.robot.write(np.array(rig.robot_model.gravity(NOMINAL_Q)))  # type: ignore[union-attr]
    assert rig.info["clock"].now() == pytest.approx(T)  # type: ignore[attr-defined]
    assert rig.emg.read()[1].shape == (4, 4)


# --- faults -------------------------------------------------------------------------------------
def test_emg_dropout_nan_and_saturation_windows() -> None:
    faults = SimFaults(emg_dropout_s=(0.1, 0.2), emg_nan_s=(0.3, 0.35), emg_saturate_s=(0.4, 0.45))
    rig, _, clock = new_rig(faults=faults)
    active(rig)
    x = np.concatenate(run_robot(rig, clock, 0.5))
    # sample m is stamped m · 0.5 ms; [0.1, 0.2) s holds m = 200..399, which never arrive
    m = np.array([i for i in range(1, 1001) if not 200 <= i < 400])
    assert x.shape == (m.size, 4)
    t = m * TS
    nan_w = (t >= 0.3) & (t < 0.35)
    sat_w = (t >= 0.4) & (t < 0.45)
    clean = ~nan_w & ~sat_w
    np.testing.assert_allclose(x[clean, 0], m[clean] * 1e-6)  # the rest untouched, in order
    assert nan_w.sum() == 100 and np.isnan(x[nan_w]).all()
    assert not np.isnan(x[~nan_w]).any()
    # saturated: driven to the ±11 mV rail with the sample's sign (ch 0 +, ch 1 −, ch 2 zero → +)
    assert sat_w.sum() == 100
    np.testing.assert_array_equal(x[sat_w, 0], 0.011)
    np.testing.assert_array_equal(x[sat_w, 1], -0.011)
    np.testing.assert_array_equal(x[sat_w, 2], 0.011)


def test_robot_read_error_window_and_single_shot() -> None:
    rig, _, clock = new_rig(faults=SimFaults(robot_read_error_s=(0.05, 0.06)))
    active(rig)
    statuses = []
    for _ in range(50):
        status, st = rig.robot.read()
        statuses.append(status)
        if status is IoStatus.ERROR:
            assert st.t_s < 0.05  # the last good state, stale
        rig.robot.write(gravity(rig))
        clock.advance(T)
    bad = [i for i, s in enumerate(statuses) if s is IoStatus.ERROR]
    assert bad == list(range(25, 30))  # clock 0.050, 0.052, ..., 0.058
    rig, _, clock = new_rig(faults=SimFaults(robot_read_error_s=0.01))
    active(rig)
    statuses = []
    for _ in range(20):
        statuses.append(rig.robot.read()[0])
        rig.robot.write(gravity(rig))
        clock.advance(T)
    assert statuses.count(IoStatus.ERROR) == 1 and statuses[5] is IoStatus.ERROR


def test_bad_fault_and_rig_parameters() -> None:
    with pytest.raises(SimRigError, match="emg_dropout_s"):
        SimFaults(emg_dropout_s=(0.2, 0.1))
    with pytest.raises(SimRigError, match="emg_rail_v"):
        SimFaults(emg_rail_v=0.0)
    with pytest.raises(SimRigError, match="seed"):
        make_sim_rig(seed=-1, subject_model=SpringSubject())
    with pytest.raises(SimRigError, match="emg_rate_hz"):
        make_sim_rig(emg_rate_hz=0.0, subject_model=SpringSubject())
    with pytest.raises(SimRigError, match="subject_model lacks"):
        make_sim_rig(subject_model=object())


def test_broken_subject_force_faults_the_robot() -> None:
    subj = SpringSubject()
    subj.step = lambda *a: np.array([np.nan, 0.0, 0.0])  # type: ignore[method-assign]
    rig, _, _ = new_rig(subject_model=subj)
    active(rig)
    rig.robot.write(np.zeros(4))
    assert rig.robot.state is DeviceState.FAULT and "hand force" in (rig.robot.fault_reason() or "")
    assert np.all(np.isfinite(rig.robot.read()[1].q_rad))


# --- the closed loop: display → subject → hand force → arm ---------------------------------------
def test_subject_pulls_hand_to_the_cursor_it_sees() -> None:
    rig, subj, clock = new_rig()
    active(rig)
    model = rig.robot_model
    plane = rig.display_plane
    ctl = paper_controller(model)  # type: ignore[arg-type]
    target_uv = np.array([0.10, 0.05])
    for k in range(1000):  # 2 s
        status, st = rig.robot.read()
        rig.display.show(k * T, target_uv, 0.3)  # type: ignore[union-attr]
        tau, _ = ctl.compute(st.q_rad, st.dq_rad_s)
        assert rig.robot.write(tau) is IoStatus.OK
        clock.advance(T)
    assert subj.seen[-1][2] == 0.3
    st = rig.robot.read()[1]
    p_uv = plane.to_display(model.fk(st.q_rad))  # type: ignore[union-attr]
    np.testing.assert_allclose(p_uv, target_uv, atol=3e-3)
    np.testing.assert_allclose(st.q_rad[2:], NOMINAL_Q[2:], atol=0.01)
    # the subject was stepped once per period with t and dt of that period
    assert subj.steps[0] == (0.0, T) and subj.steps[-1][0] == pytest.approx(999 * T)


# --- registry -----------------------------------------------------------------------------------
def test_registry_parses_and_builds_sim() -> None:
    assert parse_rig_spec("sim") == ("sim", {})
    assert parse_rig_spec("sim:subject=alice,seed=3") == ("sim", {"subject": "alice", "seed": 3})
    assert parse_rig_spec("wam:can=socketcan/can0,trigno=10.0.0.2")[0] == "real"
    assert parse_rig_spec("rigs/lab.yaml") == ("real", {"spec": "rigs/lab.yaml"})
    clock = VirtualClock()
    rig = make_rig("sim:subject=alice,seed=3", clock=clock, subject_model=SpringSubject())
    assert rig.info["seed"] == 3 and rig.info["subject_name"] == "alice" and rig.info["clock"] is clock
    rig = make_rig("sim:seed=3", seed=5, subject_model=SpringSubject())
    assert rig.info["seed"] == 5  # keyword overrides win
    assert set(available_rigs()) >= {"sim", "sim:subject=NAME,seed=N", "wam-sim"}


@pytest.mark.parametrize(
    ("spec", "match"),
    [
        ("robot9000", "accepted"),
        ("", "non-empty"),
        ("sim:seed", "KEY=VALUE"),
        ("sim:colour=red", "accepted keys"),
        ("sim:seed=three", "int"),
        ("wam-sim:emg_rate_hz=3", "accepted keys"),
    ],
)
def test_registry_rejects_bad_specs(spec: str, match: str) -> None:
    with pytest.raises(RigSpecError, match=match):
        make_rig(spec)


def test_registry_rejects_unknown_overrides() -> None:
    with pytest.raises(RigSpecError, match="override"):
        make_rig("sim", colour="red")
    with pytest.raises(RigSpecError, match="override"):
        make_rig("wam:can=socketcan/can0,trigno=h", seed=1)


def test_registry_dispatches_lazily_to_other_factories(monkeypatch: pytest.MonkeyPatch) -> None:
    calls: list[tuple[Any, ...]] = []

    def make_wam_sim_rig(subject: str, seed: int, clock: Any) -> str:
        calls.append(("wam-sim", subject, seed, clock))
        return "R1"

    def make_real_rig(spec: str) -> str:
        calls.append(("real", spec))
        return "R2"

    puck = types.ModuleType("hardware.wam.puck_sim")
    puck.make_wam_sim_rig = make_wam_sim_rig  # type: ignore[union-attr]
    rigfile = types.ModuleType("hardware.wam.rigfile")
    rigfile.make_real_rig = make_real_rig  # type: ignore[union-attr]
    monkeypatch.setitem(sys.modules, "hardware.wam.puck_sim", puck)
    monkeypatch.setitem(sys.modules, "hardware.wam.rigfile", rigfile)
    clock = VirtualClock()
    assert make_rig("wam-sim", clock=clock, subject="bob", seed=2) == "R1"
    assert make_rig("wam-sim:seed=4") == "R1"
    assert make_rig("wam:can=socketcan/can0,trigno=10.0.0.2") == "R2"
    assert make_rig("lab.yml") == "R2"
    assert calls == [
        ("wam-sim", "bob", 2, clock),
        ("wam-sim", "default", 4, None),
        ("real", "wam:can=socketcan/can0,trigno=10.0.0.2"),
        ("real", "lab.yml"),
    ]


# --- clocks -------------------------------------------------------------------------------------
def test_virtual_clock() -> None:
    c = VirtualClock(t0=1.5)
    assert c.now() == 1.5
    assert c.advance(0.5) == 2.0 and c.now() == 2.0
    c.set(-3.0)
    assert c.now() == -3.0
    with pytest.raises(ClockError, match="dt"):
        c.advance(-1e-3)
    with pytest.raises(ClockError, match="t0"):
        VirtualClock(t0=math.nan)
    # compensated summation: a million 0.5 ms steps land on 500 s
    c = VirtualClock()
    for _ in range(1_000_000):
        c.advance(5e-4)
    assert abs(c.now() - 500.0) < 1e-9


def test_monotonic_clock_validation_and_monotony() -> None:
    with pytest.raises(ClockError, match="time_scale"):
        MonotonicClock(time_scale=0.0)
    c = MonotonicClock(time_scale=10.0)
    readings = [c.now() for _ in range(100)]
    assert readings[0] >= 0.0 and all(b >= a for a, b in zip(readings, readings[1:], strict=False))


def test_registry_sim_with_the_built_in_subject() -> None:
    clock = VirtualClock()
    rig = make_rig("sim:subject=default,seed=1", clock=clock)
    active(rig)
    got = run_robot(rig, clock, 0.5)
    x = np.concatenate(got)
    assert x.shape == (1000, 4) and np.isfinite(x).all()  # 2 kHz for 0.5 s, volts
    assert rig.robot.state is DeviceState.ACTIVE and rig.robot.fault_reason() is None


@pytest.mark.parametrize("faults", [None, SimFaults(emg_nan_s=(0.01, 0.02))])
def test_emg_push_from_equals_push(faults) -> None:
    """SimEmg.push_from (the robot's per-period call, stamps computed into the ring) leaves the
    source exactly as push(base + offsets) does: a small ring that wraps and overflows, a time
    restart, and injected faults (which take push's path)."""
    from hardware.sim.rig import SimEmg

    rng = np.random.default_rng(3)
    offsets = np.arange(1, 6) * 5e-4
    sources = []
    for fused in (False, True):
        clock = VirtualClock()
        src = SimEmg(clock, 2000.0, 4, faults, buffer_s=0.01)  # 20 samples: wraps
        src.start()
        rng = np.random.default_rng(3)
        got = []
        base = 0.0
        for k in range(60):
            n = int(rng.integers(1, 6))
            x = rng.standard_normal((n, 4))
            if k == 30:
                base = 0.0  # the robot's time restarted
            if fused:
                src.push_from(base, offsets, x)
            else:
                src.push(base + offsets[:n], x)
            base += n * 5e-4
            if k % 3 == 0:
                clock.set(base - 1e-3)
                status, out = src.read()
                got.append((status, out.copy(), src.last_sample_t_s))
        sources.append((got, src.overflow_count, src.pending, src._ascending))
    (ga, oa, pa, aa), (gb, ob, pb, ab) = sources
    assert (oa, pa, aa) == (ob, pb, ab) and oa > 0
    for (s1, x1, t1), (s2, x2, t2) in zip(ga, gb, strict=True):
        assert s1 == s2
        np.testing.assert_array_equal(x1, x2)
        assert t1 == t2 or (math.isnan(t1) and math.isnan(t2))
