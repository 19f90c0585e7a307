"""WamCan against the simulated puck network on a python-can virtual bus; the rig builders.

Facts: Barrett's puck protocol and libbarrett (frame layouts, j2mp, CTS/IPNM conversions, bring-up, safety rules) and
the Robot lifecycle of hardware/interfaces.py."""

from __future__ import annotations

import itertools
import math
import random
import sys
import types
from collections.abc import Iterator
from dataclasses import dataclass, field
from typing import Any

import can
import numpy as np
import pytest

from core.errors import DeviceError
from hardware.interfaces import DeviceState, IoStatus, Robot, RobotState
from hardware.wam import can_protocol as cp
from hardware.wam.can_driver import WamCan, WamCanParameterError
from hardware.wam.puck_sim import PuckFaults, PuckNetwork
from tests.doubles import J2MP_REF as J2MP
from tests.doubles import LifecycleRobot

CTS = (4096, 4096, 4096, 4096)
IPNM = (2700, 2650, 2600, 2750)
_chan = itertools.count()


class ToyRobot(LifecycleRobot):
    """Deterministic Robot double: decoupled joints ``I·ddq = τ − b·dq`` integrated
    semi-implicitly over one period per write; records the torques it gets."""

    def __init__(self, q0: np.ndarray | None = None, rate_hz: float = 500.0) -> None:
        self.q = np.zeros(4) if q0 is None else np.array(q0, dtype=float)
        self.dq = np.zeros(4)
        self.inertia = np.array([0.9, 0.8, 0.3, 0.05])
        self.damping = np.array([2.0, 2.0, 1.0, 0.2])
        self.rate_hz = rate_hz
        self.t = 0.0
        self.writes: list[np.ndarray] = []

    def read(self) -> tuple[IoStatus, RobotState]:
        return IoStatus.OK, RobotState(self.q.copy(), self.dq.copy(), self.t)

    def write(self, tau_nm: np.ndarray) -> IoStatus:
        tau = np.array(tau_nm, dtype=float)
        self.writes.append(tau)
        dt = 1.0 / self.rate_hz
        self.dq = self.dq + dt * (tau - self.damping * self.dq) / self.inertia
        self.q = self.q + dt * self.dq
        self.t += dt
        return IoStatus.OK


@dataclass
class Pair:
    driver: WamCan
    net: PuckNetwork
    spy: can.BusABC
    sleeps: list[float] = field(default_factory=list)
    buses: list[can.BusABC] = field(default_factory=list)

    def wire(self) -> list[can.Message]:
        """Every frame seen on the bus since the last call (a third node listening)."""
        out = []
        while (m := self.spy.recv(timeout=0.0)) is not None:
            out.append(m)
        return out

    def close(self) -> None:
        for b in self.buses:
            b.shutdown()


def make_pair(robot: Robot | None = None, net_kw: dict[str, Any] | None = None, **drv_kw: Any) -> Pair:
    ch = f"test-can-driver-{next(_chan)}"
    buses = [can.Bus(interface="virtual", channel=ch, receive_own_messages=False) for _ in range(3)]
    nb, db, spy = buses
    net = PuckNetwork(nb, robot, j2mp=J2MP, cts=CTS, ipnm=IPNM, **(net_kw or {}))
    sleeps: list[float] = []
    drv_kw.setdefault("host_speed_check", False)
    driver = WamCan(db, j2mp=J2MP, pump=net.process_pending, sleep=sleeps.append, **drv_kw)
    return Pair(driver, net, spy, sleeps, buses)


@pytest.fixture
def pair() -> Iterator[Pair]:
    p = make_pair()
    yield p
    p.close()


def counts_of(q: np.ndarray) -> np.ndarray:
    """Motor counts for joint angles: round(j2mp · q · CTS / 2π)."""
    return np.rint(J2MP @ q * np.array(CTS) / (2 * math.pi))


def motor_count_error(q_a: np.ndarray, q_b: np.ndarray) -> np.ndarray:
    """|j2mp · (q_a − q_b)| in encoder counts."""
    return np.abs(J2MP @ (q_a - q_b) * np.array(CTS) / (2 * math.pi))


# --- bring-up ------------------------------------------------------------------------------


def test_bring_up_reads_firmware_and_per_puck_constants(pair: Pair) -> None:
    d = pair.driver
    d.configure()
    assert d.state is DeviceState.INACTIVE
    info: Any = d.info
    assert [info["pucks"][p]["cts"] for p in (1, 2, 3, 4)] == list(CTS)
    assert [info["pucks"][p]["ipnm"] for p in (1, 2, 3, 4)] == list(IPNM)
    assert [info["pucks"][p]["pidx"] for p in (1, 2, 3, 4)] == [1, 2, 3, 4]
    assert info["safety"]["vers"] == 61 and info["pucks"][1]["vers"] == 175


def test_bring_up_wakes_the_pucks_10_ms_apart_then_waits(pair: Pair) -> None:
    pair.driver.configure()
    frames = pair.wire()
    # Host frames to single nodes carry id = 0 << 5 | node.
    get_stat = [i for i, m in enumerate(frames) if m.arbitration_id < 32 and bytes(m.data) == b"\x05"]
    wakes = [
        i for i, m in enumerate(frames)
        if m.arbitration_id < 32 and bytes(m.data) == bytes([0x85, 0, 2, 0, 0, 0])
    ]
    # GET STAT to ids 1..31 first, then SET STAT = 2 to the sleeping arm pucks, then a check.
    assert [frames[i].arbitration_id for i in get_stat[:31]] == list(range(1, 32))
    assert [frames[i].arbitration_id for i in wakes] == [1, 2, 3, 4]
    assert get_stat[30] < wakes[0] and wakes[-1] < get_stat[31]
    assert [frames[i].arbitration_id for i in get_stat[31:]] == [1, 2, 3, 4]
    assert pair.sleeps == [0.010, 0.010, 0.010, 1.0]
    assert all(pair.net.nodes[p].values["STAT"] == 2 for p in (1, 2, 3, 4))


def test_bring_up_writes_the_safety_limits(pair: Pair) -> None:
    pair.driver.configure()
    s = pair.net.nodes[10].values
    # Velocity limits are m/s x 4096; torque limits are motor N·m x IPNM (the smallest IPNM).
    assert (s["VL1"], s["VL2"]) == (round(0.8 * 4096), round(1.5 * 4096))
    assert (s["TL1"], s["TL2"]) == (round(1.0 * 2600), round(1.5 * 2600))
    assert all(pair.net.nodes[p].values["MODE"] == cp.MODE_IDLE for p in (1, 2, 3, 4))


def test_unknown_firmware_refused_at_bring_up() -> None:
    p = make_pair(net_kw={"vers": 40})
    try:
        with pytest.raises(DeviceError, match="VERS=40"):
            p.driver.configure()
        assert p.driver.state is DeviceState.UNCONFIGURED
    finally:
        p.close()


def test_a_puck_without_positions_fails_bring_up() -> None:
    p = make_pair(net_kw={"faults": PuckFaults(missing_positions_from_s=0.0, missing_positions_pucks=(4,))})
    try:
        with pytest.raises(DeviceError, match=r"position reply from arm puck\(s\) \[4\]"):
            p.driver.configure()
    finally:
        p.close()


# --- positions -----------------------------------------------------------------------------


def test_position_request_and_reply_frames(pair: Pair) -> None:
    pair.driver.configure()
    pair.wire()
    pair.driver.read()
    frames = pair.wire()
    req = [m for m in frames if m.arbitration_id == 0x404]
    assert len(req) == 1 and bytes(req[0].data) == b"\x30"  # GET P (48) to group 4
    replies = [m for m in frames if m.arbitration_id in (0x423, 0x443, 0x463, 0x483)]
    assert len(replies) == 4 and all(len(m.data) == 3 for m in replies)


def test_positions_round_trip_within_one_count(pair: Pair) -> None:
    d, net = pair.driver, pair.net
    d.configure()
    rng = np.random.default_rng(3)
    lo, hi = np.array([-2.6, -2.0, -2.8, -0.9]), np.array([2.6, 2.0, 2.8, 3.1])
    for _ in range(50):
        q = rng.uniform(lo, hi)
        net.set_joint_positions(q)
        status, st = d.read()
        assert status is IoStatus.OK
        # angles = inv(j2mp) · diag(2π/CTS) · counts, exactly ...
        expected = np.linalg.solve(J2MP, counts_of(q) * 2 * math.pi / np.array(CTS))
        np.testing.assert_allclose(st.q_rad, expected, rtol=0, atol=1e-12)
        # ... hence within half a count of the true angle on every motor.
        assert motor_count_error(st.q_rad, q).max() <= 0.5 + 1e-9


def test_velocity_of_a_steady_motion(pair: Pair) -> None:
    d, net = pair.driver, pair.net
    net.set_joint_positions(np.zeros(4))
    d.configure()
    w = np.array([0.5, -0.3, 0.2, 1.0])  # rad/s
    for k in range(1, 400):
        net.set_joint_positions(w * k / 500.0)
        _, st = d.read()
    np.testing.assert_allclose(st.dq_rad_s, w, atol=0.02)


def test_reads_work_while_inactive_and_writes_are_refused(pair: Pair) -> None:
    d = pair.driver
    assert d.read()[0] is IoStatus.ERROR  # unconfigured
    d.configure()
    assert d.read()[0] is IoStatus.OK
    pair.wire()
    assert d.write(np.ones(4)) is IoStatus.ERROR
    assert not [m for m in pair.wire() if m.arbitration_id == 0x401]
    assert d.stats["write_refused"] == 1


# --- torques -------------------------------------------------------------------------------


def test_torque_frame_on_the_wire() -> None:
    robot = ToyRobot()
    p = make_pair(robot)
    try:
        d = p.driver
        d.configure()
        d.activate()
        tau = np.array([3.0, -2.0, 1.5, 0.7])
        p.wire()
        assert d.write(tau) is IoStatus.OK
        (frame,) = [m for m in p.wire() if m.arbitration_id == 0x401]
        prop, units = cp.unpack_torques(frame.data)
        assert frame.data[0] == 0xAA and prop == 42
        motor_nm = np.linalg.inv(J2MP).T @ tau  # motor torques = inv(j2mp)ᵀ · τ
        assert units == tuple(int(u) for u in np.rint(np.array(IPNM) * motor_nm))
    finally:
        p.close()


def test_torques_round_trip_to_the_robot() -> None:
    robot = ToyRobot()
    p = make_pair(robot)
    try:
        d = p.driver
        d.configure()
        d.activate()
        rng = np.random.default_rng(5)
        # One puck unit is 1/IPNM N·m at a motor: |Δτ_joint| <= |j2mp|ᵀ · 0.5/IPNM.
        bound = np.abs(J2MP).T @ (0.5 / np.array(IPNM))
        for _ in range(100):
            tau = rng.uniform(-10, 10, 4)
            assert d.write(tau) is IoStatus.OK
            assert np.all(np.abs(robot.writes[-1] - tau) <= bound + 1e-12)
    finally:
        p.close()


def test_torque_clamped_to_8191_and_counted() -> None:
    robot = ToyRobot()
    p = make_pair(robot)
    try:
        d = p.driver
        d.configure()
        d.activate()
        p.wire()
        # J1: motor torque = −τ1/42 -> 1000 N·m is −64286 units at IPNM 2700: beyond −8191.
        d.write(np.array([1000.0, 0.0, 0.0, 0.0]))
        (frame,) = [m for m in p.wire() if m.arbitration_id == 0x401]
        assert cp.unpack_torques(frame.data)[1] == (-8191, 0, 0, 0)
        assert d.stats["torque_clamp_events"] == 1
        d.write(np.array([1000.0, 1000.0, 1000.0, 1000.0]))
        assert d.stats["torque_clamp_events"] == 1 + 4
    finally:
        p.close()


def test_bad_torque_commands_are_errors_not_exceptions(pair: Pair) -> None:
    d = pair.driver
    d.configure()
    d.activate()
    assert d.write(np.array([np.nan, 0, 0, 0])) is IoStatus.ERROR
    assert d.write(np.zeros(3)) is IoStatus.ERROR
    assert d.stats["bad_torque"] == 2


def test_open_loop_2s_same_trajectory_as_direct_robot() -> None:
    """Same torque sequence via WamCan + PuckNetwork and directly to an identical Robot double:
    the joint trajectory read over CAN stays within one encoder count of the direct one."""
    via_can, direct = ToyRobot(), ToyRobot()
    p = make_pair(via_can)
    try:
        d = p.driver
        d.configure()
        d.activate()
        ipnm = np.array(IPNM, dtype=float)
        worst = 0.0
        for k in range(1000):  # 2 s at 500 Hz
            t = k / 500.0
            # Whole puck units, so the CAN path carries the torques exactly.
            units = np.rint(300 * np.sin(2 * math.pi * np.array([0.5, 0.7, 1.1, 1.3]) * t))
            tau = J2MP.T @ (units / ipnm)
            status, st = d.read()
            assert status is IoStatus.OK
            worst = max(worst, float(motor_count_error(st.q_rad, direct.q).max()))
            assert d.write(tau) is IoStatus.OK
            direct.write(tau)
        assert worst <= 1.0
        np.testing.assert_allclose(via_can.q, direct.q, rtol=0, atol=1e-9)
        assert abs(direct.q).max() > 0.05  # it did move
    finally:
        p.close()


# --- faults --------------------------------------------------------------------------------


def _active(robot: Robot | None = None, net_kw: dict[str, Any] | None = None, **kw: Any) -> Pair:
    p = make_pair(robot if robot is not None else ToyRobot(), net_kw, **kw)
    p.driver.configure()
    p.driver.activate()
    return p


@pytest.mark.parametrize("pucks", [(1, 2, 3, 4), (3,)])
def test_missing_position_replies_fault_within_two_ticks(pucks: tuple[int, ...]) -> None:
    p = _active(net_kw={"faults": PuckFaults(missing_positions_from_s=0.1, missing_positions_pucks=pucks)})
    try:
        d, net = p.driver, p.net
        statuses = []
        for _ in range(200):
            status, _ = d.read()
            statuses.append(status)
            if status is IoStatus.FAULT:
                break
            d.write(np.full(4, 0.5))
        k_miss = next(i for i, s in enumerate(statuses) if s is not IoStatus.OK)
        assert k_miss > 40  # replies flowed until t = 0.1 s
        # The first read without replies returns the stale sample (ERROR), the second FAULT.
        assert statuses[k_miss:] == [IoStatus.ERROR, IoStatus.FAULT]
        assert d.state is DeviceState.FAULT
        assert f"{list(pucks)}" in (d.fault_reason() or "")
        # Safe state: the last torque frame was zero and the pucks were idled ...
        assert net.last_torque_units == (0, 0, 0, 0)
        assert all(net.nodes[q].values["MODE"] == cp.MODE_IDLE for q in (1, 2, 3, 4))
        # ... and further torque writes are refused.
        p.wire()
        assert d.write(np.ones(4)) is IoStatus.FAULT
        assert not [m for m in p.wire() if m.arbitration_id == 0x401]
    finally:
        p.close()


def test_pendant_estop_is_a_fault() -> None:
    p = _active()
    try:
        d, net = p.driver, p.net
        for _ in range(3):
            d.read()
            d.write(np.zeros(4))
        net.pendant_estop(ifault=0)
        statuses = [d.read()[0] for _ in range(d.safety_poll_cycles + 1)]
        assert statuses[-1] is IoStatus.FAULT
        assert "E-STOP" in (d.fault_reason() or "")
        assert "IFAULT = 0" in (d.fault_reason() or "")
        assert d.write(np.ones(4)) is IoStatus.FAULT
    finally:
        p.close()


def test_timed_estop_from_the_pendant() -> None:
    p = _active(net_kw={"faults": PuckFaults(estop_at_s=0.05)})
    try:
        d = p.driver
        status = IoStatus.OK
        for _ in range(100):
            status, _ = d.read()
            if status is IoStatus.FAULT:
                break
            d.write(np.zeros(4))
        assert status is IoStatus.FAULT and "E-STOP" in (d.fault_reason() or "")
    finally:
        p.close()


def test_shift_idle_while_active_is_a_fault() -> None:
    p = _active()
    try:
        p.net.pendant_idle()
        for _ in range(p.driver.safety_poll_cycles + 1):
            p.driver.read()
        assert p.driver.state is DeviceState.FAULT
        assert "IDLE" in (p.driver.fault_reason() or "")
    finally:
        p.close()


def test_not_zeroed_refuses_activation_with_a_message() -> None:
    p = make_pair(ToyRobot(), {"zeroed": False})
    try:
        p.driver.configure()
        with pytest.raises(DeviceError, match="not zeroed"):
            p.driver.activate()
        assert p.driver.state is DeviceState.INACTIVE
        assert all(p.net.nodes[q].values["MODE"] == cp.MODE_IDLE for q in (1, 2, 3, 4))
    finally:
        p.close()


@pytest.mark.parametrize("mode, match", [("estop", "E-STOP"), ("idle", "Shift\\+Activate")])
def test_activation_refused_unless_the_safety_system_is_active(mode: str, match: str) -> None:
    p = make_pair(ToyRobot(), {"safety_mode": mode})
    try:
        p.driver.configure()
        with pytest.raises(DeviceError, match=match):
            p.driver.activate()
        assert p.driver.state is DeviceState.INACTIVE
    finally:
        p.close()


def test_activation_waits_for_the_pendant() -> None:
    """With activate_timeout_s, activate() polls until a person presses Shift+Activate."""
    now = [0.0]
    p = make_pair(ToyRobot(), {"safety_mode": "idle"}, activate_timeout_s=30.0, clock=lambda: now[0])
    try:
        d = p.driver
        d.configure()

        def sleep(dt: float) -> None:  # the operator presses Shift+Activate after 3 s
            now[0] += dt
            if now[0] >= 3.0:
                p.net.pendant_activate()

        d._sleep = sleep
        d.activate()
        assert d.state is DeviceState.ACTIVE
        assert 3.0 <= now[0] < 3.2
        assert all(p.net.nodes[q].values["MODE"] == cp.MODE_TORQUE for q in (1, 2, 3, 4))
    finally:
        p.close()


def test_malformed_frames_are_counted_never_fatal() -> None:
    p = _active()
    try:
        d, net = p.driver, p.net
        q0 = d.read()[1].q_rad
        rng = random.Random(11)
        n_total = 10_000
        for _ in range(n_total // 100):
            for _ in range(100):
                p.buses[0].send(net.make_garbage(rng))  # from the network's side of the bus
            status, st = d.read()
            assert status is IoStatus.OK
            np.testing.assert_array_equal(st.q_rad, q0)
            assert d.write(np.zeros(4)) is IoStatus.OK
        assert d.stats["malformed"] + d.stats["unexpected"] == n_total
        assert d.state is DeviceState.ACTIVE
    finally:
        p.close()


def test_arbitrary_random_frames_never_raise_and_are_all_accounted() -> None:
    p = make_pair(ToyRobot())
    try:
        d = p.driver
        d.configure()
        rng = random.Random(12)
        for _ in range(50):
            for _ in range(100):
                ext = rng.random() < 0.1
                m = can.Message(
                    arbitration_id=rng.randrange(1 << 29 if ext else 1 << 11),
                    data=bytes(rng.randrange(256) for _ in range(rng.randrange(9))),
                    is_extended_id=ext,
                )
                p.buses[2].send(m)
            d.read()
        s = d.stats
        assert s["frames_rx"] == s["position_replies"] + s["property_replies"] + s["malformed"] + s["unexpected"]
    finally:
        p.close()


# --- lifecycle -----------------------------------------------------------------------------


def test_deactivate_zero_torque_and_idle() -> None:
    p = _active()
    try:
        d, net = p.driver, p.net
        d.write(np.array([5.0, 5.0, 5.0, 5.0]))
        assert net.last_torque_units != (0, 0, 0, 0)
        d.deactivate()
        assert d.state is DeviceState.INACTIVE
        assert net.last_torque_units == (0, 0, 0, 0)
        assert all(net.nodes[q].values["MODE"] == cp.MODE_IDLE for q in (1, 2, 3, 4))
        assert d.write(np.ones(4)) is IoStatus.ERROR
    finally:
        p.close()


def test_fault_recovery_needs_configure() -> None:
    p = _active()
    try:
        d, net = p.driver, p.net
        net.pendant_estop()
        for _ in range(d.safety_poll_cycles + 1):
            d.read()
        assert d.state is DeviceState.FAULT
        d.deactivate()
        assert d.state is DeviceState.FAULT
        with pytest.raises(DeviceError, match="fault"):
            d.activate()
        net.pendant_idle()
        net.pendant_activate()
        d.configure()
        d.activate()
        assert d.state is DeviceState.ACTIVE and d.fault_reason() is None
    finally:
        p.close()


def test_bring_up_against_a_threaded_network_with_real_timeouts() -> None:
    """No pump: replies arrive asynchronously, as on a real bus; bring-up waits for them."""
    ch = f"test-can-driver-{next(_chan)}"
    nb = can.Bus(interface="virtual", channel=ch)
    db = can.Bus(interface="virtual", channel=ch)
    net = PuckNetwork(nb, ToyRobot(), j2mp=J2MP, cts=CTS, ipnm=IPNM)
    net.start()
    try:
        d = WamCan(db, j2mp=J2MP, sleep=lambda _s: None, reply_timeout_s=0.2, host_speed_check=False)
        d.configure()
        d.activate()
        assert d.state is DeviceState.ACTIVE
        assert [d.info["pucks"][p]["ipnm"] for p in (1, 2, 3, 4)] == list(IPNM)  # type: ignore[index]
        d.deactivate()
    finally:
        net.close()
        db.shutdown()


def test_close_shuts_an_owned_bus() -> None:
    ch = f"test-can-driver-{next(_chan)}"
    nb = can.Bus(interface="virtual", channel=ch)
    db = can.Bus(interface="virtual", channel=ch)
    net = PuckNetwork(nb, None, j2mp=J2MP)
    d = WamCan(db, j2mp=J2MP, pump=net.process_pending, sleep=lambda _s: None, own_bus=True)
    d.configure()
    d.close()
    assert d.state is DeviceState.CLOSED
    assert d.read()[0] is IoStatus.ERROR
    with pytest.raises(can.CanOperationError):
        db.send(can.Message(arbitration_id=1, data=b"", is_extended_id=False))
    nb.shutdown()


def test_default_transmission_is_the_reference_j2mp() -> None:
    pytest.importorskip("hardware.wam.model")
    bus = can.Bus(interface="virtual", channel=f"test-can-driver-{next(_chan)}")
    try:
        np.testing.assert_array_equal(WamCan(bus).j2mp, J2MP)
    finally:
        bus.shutdown()


@pytest.mark.parametrize(
    "kw, name",
    [
        ({"heartbeat_missed_cycles": 0}, "heartbeat_missed_cycles"),
        ({"rate_hz": -1.0}, "rate_hz"),
        ({"velocity_limits_m_s": (2.0, 1.0)}, "velocity_limits_m_s"),
        ({"torque_limits_nm": (0.0, 1.0)}, "torque_limits_nm"),
        ({"j2mp": np.zeros((4, 4))}, "j2mp"),
        ({"velocity_cutoff_hz": 400.0}, "velocity_cutoff_hz"),
        ({"tool_offset_m": -0.1}, "tool_offset_m"),
    ],
)
def test_bad_parameters_are_named(kw: dict[str, Any], name: str) -> None:
    bus = can.Bus(interface="virtual", channel=f"test-can-driver-{next(_chan)}")
    try:
        kw.setdefault("j2mp", J2MP)
        with pytest.raises(WamCanParameterError, match=name):
            WamCan(bus, **kw)
    finally:
        bus.shutdown()


def test_host_speed_check_faults_above_the_fault_limit() -> None:
    """With the WAM model available, a tool speed above VL2 (m/s) faults on the host side too."""
    pytest.importorskip("hardware.wam.model")
    from hardware.wam.model import WamModel

    model = WamModel(tool_offset_m=0.35)
    q0 = np.array([0.0, 0.6, 0.0, 1.2])
    jac = model.jacobian(q0)
    for speed, faults in ((0.4, False), (3.0, True)):
        w = np.array([0.0, 1.0, 0.0, 0.0]) * speed / np.linalg.norm(jac[:, 1])  # J2 only
        p = make_pair(None, host_speed_check=True, velocity_limits_m_s=(0.8, 1.5))
        try:
            d, net = p.driver, p.net
            net.set_joint_positions(q0)
            d.configure()
            d.activate()
            for k in range(1, 60):  # 0.12 s: a small arc, the Jacobian barely changes
                net.set_joint_positions(q0 + w * k / 500.0)
                d.read()
            assert (d.state is DeviceState.FAULT) is faults
            if faults:
                assert "tool speed" in (d.fault_reason() or "")
        finally:
            p.close()


# --- the wam-sim rig -----------------------------------------------------------------------


class _StillSubject:
    """A SubjectModel double: no hand force, no EMG signal."""

    muscle_names = ("a", "b", "c", "d")
    activations = np.zeros(4)

    def reset(self, hand_w: np.ndarray, seed: int) -> None: ...

    def see(self, t_s: float, p_des_uv: np.ndarray, theta_rad: float) -> None: ...

    def step(self, t_s: float, dt_s: float, hand_w: np.ndarray, hand_vel_w: np.ndarray) -> np.ndarray:
        return np.zeros(3)

    def emg(self, n_samples: int) -> np.ndarray:
        return np.zeros((n_samples, 4))


def _pd_gravity(model: Any, q: np.ndarray, dq: np.ndarray, q_des: np.ndarray) -> np.ndarray:
    kp = np.array([900.0, 2500.0, 600.0, 500.0])  # libbarrett defaults
    kd = np.array([10.0, 20.0, 10.0, 2.5])
    tau = model.gravity(q) + kp * (q_des - q) - kd * dq
    return np.clip(tau, -np.array([25.0, 20.0, 15.0, 15.0]), np.array([25.0, 20.0, 15.0, 15.0]))


def test_wam_sim_rig_runs_the_loop_through_can() -> None:
    sim_rig = pytest.importorskip("hardware.sim.rig")
    from hardware.wam.model import NOMINAL_Q
    from hardware.wam.puck_sim import WamSimRobot, make_wam_sim_rig

    q0 = np.asarray(NOMINAL_Q) + np.array([0.03, -0.04, 0.02, 0.05])  # near the held pose
    rigs = {
        "wam-sim": make_wam_sim_rig(subject_model=_StillSubject(), q0_rad=q0),
        "sim": sim_rig.make_sim_rig(subject_model=_StillSubject(), q0_rad=q0),
    }
    assert isinstance(rigs["wam-sim"].robot, WamSimRobot) and rigs["wam-sim"].name == "wam-sim"
    traj = {}
    try:
        for name, rig in rigs.items():
            robot = rig.robot
            model = rig.robot_model
            q_des = np.asarray(rig.q_des)
            robot.configure()
            robot.activate()
            qs = []
            for _ in range(500):  # 1 s
                status, st = robot.read()
                assert status is IoStatus.OK
                qs.append(st.q_rad)
                assert robot.write(_pd_gravity(model, st.q_rad, st.dq_rad_s, q_des)) is IoStatus.OK
            traj[name] = np.array(qs)
        # Same closed loop on both rigs: the CAN path only adds encoder quantization and a
        # filtered velocity, so the pose trajectories agree to a fraction of a degree.
        assert np.abs(traj["wam-sim"] - traj["sim"]).max() < math.radians(0.5)
        assert np.abs(traj["sim"][-1] - q_des).max() < np.abs(q0 - q_des).max()
    finally:
        for rig in rigs.values():
            rig.robot.close()


# --- real rigs: strings and files ----------------------------------------------------------


def test_rig_string_parsing() -> None:
    from hardware.wam.rigfile import LslSpec, TrignoSpec, parse_rig_string

    rs = parse_rig_string("wam:can=socketcan/can0,trigno=192.168.1.10,slots=5:6:7:8")
    assert (rs.can.interface, rs.can.channel, rs.can.bitrate) == ("socketcan", "can0", 1_000_000)
    assert isinstance(rs.emg, TrignoSpec)
    assert rs.emg.host == "192.168.1.10" and rs.emg.slots == (5, 6, 7, 8)
    assert (rs.emg.command_port, rs.emg.emg_port) == (50040, 50043)
    rs = parse_rig_string("wam:can=pcan/PCAN_USBBUS1,lsl=MyEMG,lsl_channels=0:1:2:3")
    assert isinstance(rs.emg, LslSpec) and rs.emg.name == "MyEMG" and rs.emg.channels == (0, 1, 2, 3)


@pytest.mark.parametrize(
    "spec, match",
    [
        ("wam:trigno=h", "can=INTERFACE/CHANNEL"),
        ("wam:can=can0,trigno=h", "INTERFACE/CHANNEL"),
        ("wam:can=socketcan/can0", "exactly one EMG source"),
        ("wam:can=socketcan/can0,trigno=h,lsl=x", "exactly one EMG source"),
        ("wam:can=socketcan/can0,trigno=h,bitrate=500000", "1000000"),
        ("wam:can=socketcan/can0,trigno=h,slots=1:2:3", "one Trigno slot per muscle"),
        ("wam:can=socketcan/can0,trigno=h,slots=1:2:3:3", "its own sensor slot"),
        ("wam:can=socketcan/can0,trigno=h,slots=1:2:3:17", "1..16"),
        ("wam:can=socketcan/can0,trigno=h,color=red", "unknown rig option 'color'"),
        ("wam:can=socketcan/can0,lsl=x,slots=1:2:3:4", "belong to trigno"),
    ],
)
def test_rig_string_errors_name_the_field(spec: str, match: str) -> None:
    from hardware.wam.rigfile import RigFileError, parse_rig_string

    with pytest.raises(RigFileError, match=match):
        parse_rig_string(spec)


def test_example_rig_yaml_is_valid(tmp_path: Any) -> None:
    from core.constants import MUSCLES
    from hardware.wam.rigfile import EXAMPLE_RIG_YAML, TrignoSpec, load_rig_file

    path = tmp_path / "rig.yaml"
    path.write_text(EXAMPLE_RIG_YAML)
    rs = load_rig_file(path)
    assert rs.name == "lab-wam-1" and rs.can.channel == "can0"
    assert isinstance(rs.emg, TrignoSpec) and rs.emg.slots == (1, 2, 3, 4)
    assert len(MUSCLES) == 4
    assert rs.velocity_limits_m_s == (0.8, 1.5)


@pytest.mark.parametrize(
    "yaml_text, match",
    [
        ("rig: wam\ncan: {interface: socketcan, channel: can0}\n", "'emg' must be a mapping"),
        ("can: {interface: socketcan, channel: can0, bitrate: 250000}\nemg: {source: lsl, stream: x}\n", "can.bitrate"),
        ("can: {interface: socketcan, channel: can0}\nemg: {source: trigno, host: h, slots: {lateral_deltoid: 1}}\n", "missing"),
        ("can: {interface: socketcan, channel: can0}\nemg: {source: trigno, host: h, slots: {lateral_deltoid: 1, "
         "anterior_deltoid: 2, biceps_brachii: 3, pectoralis_major: 4, triceps: 5}}\n", r"unknown: \['triceps'\]"),
        ("can: {interface: socketcan, channel: can0}\nemg: {source: bluetooth}\n", "emg.source"),
        ("can: {interface: socketcan, channel: can0}\nemg: {source: lsl, stream: x}\nwam: {speed: 3}\n", "unknown key"),
    ],
)
def test_rig_file_errors_name_the_field(tmp_path: Any, yaml_text: str, match: str) -> None:
    from hardware.wam.rigfile import RigFileError, load_rig_file

    path = tmp_path / "bad.yaml"
    path.write_text(yaml_text)
    with pytest.raises(RigFileError, match=match):
        load_rig_file(path)


def _fake_module(monkeypatch: pytest.MonkeyPatch, name: str, cls_name: str) -> list[dict[str, Any]]:
    calls: list[dict[str, Any]] = []

    class FakeSource:
        def __init__(self, *args: Any, **kwargs: Any) -> None:
            calls.append({"args": args, **kwargs})

    mod = types.ModuleType(name)
    setattr(mod, cls_name, FakeSource)
    monkeypatch.setitem(sys.modules, name, mod)
    return calls


def test_make_real_rig_builds_driver_and_trigno(monkeypatch: pytest.MonkeyPatch) -> None:
    from hardware.wam.rigfile import make_real_rig

    calls = _fake_module(monkeypatch, "hardware.trigno.client", "TrignoClient")
    rig = make_real_rig(f"wam:can=virtual/test-real-{next(_chan)},trigno=10.0.0.2,slots=4:3:2:1")
    try:
        assert isinstance(rig.robot, WamCan) and rig.simulated is False
        assert calls == [
            {"args": ("10.0.0.2",), "command_port": 50040, "emg_port": 50043,
             "channels": (4, 3, 2, 1), "expected_rate_hz": 2000.0}
        ]
        assert rig.robot.state is DeviceState.UNCONFIGURED  # nothing talked to the devices yet
    finally:
        rig.robot.close()


def test_make_real_rig_gives_the_tick_its_tool_offset(monkeypatch: pytest.MonkeyPatch) -> None:
    # The tick takes kinematics and the display plane from the rig: with a 0.36 m tool (libbarrett's
    # plate) the handle point at the nominal posture lies 1 cm further along the last link than
    # with the 0.35 m default, and the plane is centred on it.
    from hardware.wam.model import NOMINAL_Q, WamModel
    from hardware.wam.rigfile import make_real_rig

    _fake_module(monkeypatch, "hardware.trigno.client", "TrignoClient")
    rig = make_real_rig(f"wam:can=virtual/test-real-{next(_chan)},trigno=10.0.0.2,tool_offset_m=0.36")
    try:
        assert rig.robot_model is not None and rig.display_plane is not None
        p36 = rig.robot_model.fk(np.asarray(NOMINAL_Q, dtype=float))
        p35 = WamModel(tool_offset_m=0.35).fk(np.asarray(NOMINAL_Q, dtype=float))
        assert float(np.linalg.norm(p36 - p35)) == pytest.approx(0.01, abs=1e-9)
        assert np.allclose(rig.display_plane.center_w, WamModel(tool_offset_m=0.36).ellipse_center_w())
    finally:
        rig.robot.close()


def test_make_real_rig_from_a_file_with_lsl(monkeypatch: pytest.MonkeyPatch, tmp_path: Any) -> None:
    from hardware.wam.rigfile import make_real_rig

    calls = _fake_module(monkeypatch, "hardware.lsl", "LslEmgInlet")
    path = tmp_path / "lab.yml"
    path.write_text(
        f"can: {{interface: virtual, channel: test-real-{next(_chan)}}}\n"
        "emg: {source: lsl, stream: Amp, channels: [c1, c2, c3, c4]}\n"
    )
    rig = make_real_rig(str(path))
    try:
        assert calls[0]["name"] == "Amp" and calls[0]["stream_type"] == "EMG"
        assert calls[0]["channels"] == ("c1", "c2", "c3", "c4")
    finally:
        rig.robot.close()


def test_make_real_rig_unopenable_adapter_is_a_device_error() -> None:
    from hardware.wam.rigfile import make_real_rig

    with pytest.raises(DeviceError, match="cannot open CAN interface 'nosuchinterface'"):
        make_real_rig("wam:can=nosuchinterface/x0,trigno=h")

