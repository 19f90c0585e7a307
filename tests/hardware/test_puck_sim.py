"""The simulated puck network, driven frame by frame from a raw host bus.

Facts: Barrett's puck protocol as libbarrett implements it (ids, layouts, wake-up, safety modes and who may change them)."""

from __future__ import annotations

import itertools
import math
from collections.abc import Iterator

import can
import numpy as np
import pytest

from hardware.interfaces import DeviceState, IoStatus, RobotState
from hardware.wam import can_protocol as cp
from hardware.wam.puck_sim import PuckFaults, PuckNetwork, PuckSimError
from tests.doubles import J2MP_REF as J2MP
from tests.doubles import LifecycleRobot

_chan = itertools.count()


class RecordingRobot(LifecycleRobot):
    """A Robot double that holds a fixed state and records the torques written to it."""

    def __init__(self, q: np.ndarray) -> None:
        self.q = np.asarray(q, dtype=float)
        self.writes: list[np.ndarray] = []
        self.rate_hz = 500.0

    def read(self) -> tuple[IoStatus, RobotState]:
        return IoStatus.OK, RobotState(self.q.copy(), np.zeros(4), 0.0)

    def write(self, tau_nm: np.ndarray) -> IoStatus:
        self.writes.append(np.array(tau_nm, dtype=float))
        return IoStatus.OK


class Host:
    """The host side of the bus: send a frame, pump the network, collect what came back."""

    def __init__(self, bus: can.BusABC, net: PuckNetwork) -> None:
        self.bus, self.net = bus, net

    def send(self, aid: int, data: bytes) -> list[can.Message]:
        self.bus.send(can.Message(arbitration_id=aid, data=data, is_extended_id=False))
        self.net.process_pending()
        out = []
        while (m := self.bus.recv(timeout=0.0)) is not None:
            out.append(m)
        return out

    def get(self, node: int, prop: int) -> list[can.Message]:
        return self.send(node, bytes([prop]))

    def set(self, node: int, prop: int, value: int) -> list[can.Message]:
        return self.send(node, bytes([0x80 | prop, 0]) + value.to_bytes(4, "little", signed=True))


@pytest.fixture
def rig() -> Iterator[tuple[Host, PuckNetwork, RecordingRobot]]:
    ch = f"test-puck-sim-{next(_chan)}"
    hb = can.Bus(interface="virtual", channel=ch, receive_own_messages=False)
    nb = can.Bus(interface="virtual", channel=ch, receive_own_messages=False)
    robot = RecordingRobot(np.array([0.3, -0.8, 0.5, 1.5]))
    net = PuckNetwork(nb, robot, j2mp=J2MP, cts=4096, ipnm=(2700, 2600, 2500, 2400))
    yield Host(hb, net), net, robot
    hb.shutdown()
    nb.shutdown()


def _wake_all(host: Host) -> None:
    for p in cp.ARM_PUCK_IDS:
        host.set(p, 5, 2)


def test_the_network_activates_the_robot_behind_it(rig) -> None:
    _host, _net, robot = rig
    assert robot.state is DeviceState.ACTIVE


def test_stat_reply_and_wake_up(rig) -> None:
    host, _net, _robot = rig
    (reply,) = host.get(1, 5)
    assert reply.arbitration_id == 0x426
    assert bytes(reply.data) == bytes([0x85, 0x00, 0x00, 0x00, 0x00, 0x00])  # STAT 0: asleep
    assert host.set(1, 5, 2) == []  # a SET is not answered
    (reply,) = host.get(1, 5)
    assert bytes(reply.data) == bytes([0x85, 0x00, 0x02, 0x00, 0x00, 0x00])


def test_asleep_pucks_answer_only_stat_and_vers(rig) -> None:
    host, _net, _robot = rig
    assert host.get(2, 68) == []  # CTS
    assert host.send(0x404, b"\x30") == []  # group GET P
    (reply,) = host.get(2, 0)
    assert reply.arbitration_id == 0x446
    assert cp.decode_set(reply.data) == (0, 175)


def test_safety_puck_is_awake_and_reports_its_properties(rig) -> None:
    host, _net, _robot = rig
    (reply,) = host.get(10, 5)
    assert reply.arbitration_id == 0x546
    assert cp.decode_set(reply.data) == (5, 2)
    assert cp.decode_set(host.get(10, 0)[0].data) == (0, 61)  # VERS
    assert cp.decode_set(host.get(10, 42)[0].data) == (42, 1)  # ZERO
    assert cp.decode_set(host.get(10, 8)[0].data) == (8, cp.SAFETY_ACTIVE)


def test_property_values_per_puck(rig) -> None:
    host, _net, _robot = rig
    _wake_all(host)
    (reply,) = host.get(3, 68)
    assert bytes(reply.data) == bytes([0xC4, 0x00, 0x00, 0x10, 0x00, 0x00])  # CTS 4096
    assert cp.decode_set(host.get(3, 86)[0].data) == (86, 2500)  # IPNM of puck 3
    assert cp.decode_set(host.get(4, 70)[0].data) == (70, 4)  # PIDX


def test_group_position_reply_bytes(rig) -> None:
    host, _net, robot = rig
    _wake_all(host)
    replies = host.send(0x404, b"\x30")
    assert [m.arbitration_id for m in replies] == [0x423, 0x443, 0x463, 0x483]
    expected = np.rint(J2MP @ robot.q * 4096 / (2 * math.pi)).astype(int)
    for m, c in zip(replies, expected, strict=True):
        assert len(m.data) == 3
        raw = (m.data[0] << 16) | (m.data[1] << 8) | m.data[2]
        assert m.data[0] & 0xC0 == 0  # [00MMMMMM]
        assert (raw - (1 << 22) if raw & (1 << 21) else raw) == c


def test_negative_position_encoding(rig) -> None:
    host, net, robot = rig
    _wake_all(host)
    # One count on every motor is 2π/4096 rad; choose q so that motor 1 sits at -2 counts.
    robot.q = np.linalg.solve(J2MP, np.array([-2.0, 0, 0, 0]) * 2 * math.pi / 4096)
    replies = host.send(0x404, b"\x30")
    assert bytes(replies[0].data) == bytes([0x3F, 0xFF, 0xFE])


def test_torque_frame_becomes_joint_torque(rig) -> None:
    host, net, robot = rig
    _wake_all(host)
    for p in cp.ARM_PUCK_IDS:
        host.set(p, 8, 2)  # MODE torque (the safety system is ACTIVE)
    units = (270, -520, 750, 2400)
    data = bytes([0xAA]) + int(
        "".join(format(u & 0x3FFF, "014b") for u in units), 2
    ).to_bytes(7, "big")
    host.send(0x401, data)
    motor_nm = np.array(units) / np.array([2700, 2600, 2500, 2400])
    np.testing.assert_allclose(robot.writes[-1], J2MP.T @ motor_nm, rtol=1e-12)
    assert net.last_torque_units == units


def test_pucks_not_in_torque_mode_give_no_torque_but_time_passes(rig) -> None:
    host, net, robot = rig
    _wake_all(host)
    host.send(0x401, cp.pack_torques((100, 100, 100, 100))[0])
    np.testing.assert_array_equal(robot.writes[-1], np.zeros(4))
    assert net.t_s == pytest.approx(1 / 500)


def test_torque_mode_needs_the_safety_system_active() -> None:
    ch = f"test-puck-sim-{next(_chan)}"
    hb = can.Bus(interface="virtual", channel=ch)
    nb = can.Bus(interface="virtual", channel=ch)
    try:
        net = PuckNetwork(nb, None, j2mp=J2MP, safety_mode="idle", awake=True)
        host = Host(hb, net)
        host.set(1, 8, 2)
        assert cp.decode_set(host.get(1, 8)[0].data) == (8, cp.MODE_IDLE)
        assert net.stats["refused_mode_changes"] == 1
    finally:
        hb.shutdown()
        nb.shutdown()


def test_host_cannot_raise_the_safety_mode_but_may_lower_it() -> None:
    ch = f"test-puck-sim-{next(_chan)}"
    hb = can.Bus(interface="virtual", channel=ch)
    nb = can.Bus(interface="virtual", channel=ch)
    try:
        net = PuckNetwork(nb, None, j2mp=J2MP, safety_mode="estop", awake=True)
        host = Host(hb, net)
        host.set(10, 8, cp.SAFETY_IDLE)  # ESTOP -> IDLE: a person's job
        assert net.safety_mode == cp.SAFETY_ESTOP
        net.pendant_idle()
        host.set(10, 8, cp.SAFETY_ACTIVE)  # IDLE -> ACTIVE: a person's job
        assert net.safety_mode == cp.SAFETY_IDLE
        assert net.pendant_activate()
        assert net.safety_mode == cp.SAFETY_ACTIVE
        host.set(1, 8, 2)
        host.set(10, 8, cp.SAFETY_IDLE)  # ACTIVE -> IDLE: the host may stop the arm
        assert net.safety_mode == cp.SAFETY_IDLE
        assert cp.decode_set(host.get(1, 8)[0].data) == (8, cp.MODE_IDLE)  # pucks idled
        assert net.stats["refused_mode_changes"] == 2
    finally:
        hb.shutdown()
        nb.shutdown()


def test_shift_activate_needs_a_zeroed_arm() -> None:
    ch = f"test-puck-sim-{next(_chan)}"
    nb = can.Bus(interface="virtual", channel=ch)
    try:
        net = PuckNetwork(nb, None, j2mp=J2MP, safety_mode="idle", zeroed=False)
        assert not net.pendant_activate()
        assert net.safety_mode == cp.SAFETY_IDLE
        net.set_zeroed(True)
        assert net.pendant_activate()
    finally:
        nb.shutdown()


def test_estop_idles_the_pucks_and_zeroes_torque(rig) -> None:
    host, net, robot = rig
    _wake_all(host)
    for p in cp.ARM_PUCK_IDS:
        host.set(p, 8, 2)
    net.pendant_estop()
    assert cp.decode_set(host.get(10, 8)[0].data) == (8, cp.SAFETY_ESTOP)
    assert cp.decode_set(host.get(2, 8)[0].data) == (8, cp.MODE_IDLE)
    host.send(0x401, cp.pack_torques((500, 500, 500, 500))[0])
    np.testing.assert_array_equal(robot.writes[-1], np.zeros(4))


def test_torque_above_tl2_estops(rig) -> None:
    host, net, robot = rig
    _wake_all(host)
    for p in cp.ARM_PUCK_IDS:
        host.set(p, 8, 2)
    host.set(10, 48, 1000)  # TL2
    host.send(0x401, cp.pack_torques((0, 0, 1001, 0))[0])
    assert net.safety_mode == cp.SAFETY_ESTOP
    np.testing.assert_array_equal(robot.writes[-1], np.zeros(4))
    assert cp.decode_set(host.get(10, 55)[0].data) == (55, 3)  # IFAULT: puck 3 (sim convention)


def test_missing_positions_from_a_time_and_a_puck() -> None:
    ch = f"test-puck-sim-{next(_chan)}"
    hb = can.Bus(interface="virtual", channel=ch)
    nb = can.Bus(interface="virtual", channel=ch)
    try:
        faults = PuckFaults(missing_positions_from_s=0.004, missing_positions_pucks=(2,))
        net = PuckNetwork(nb, None, j2mp=J2MP, awake=True, faults=faults)
        host = Host(hb, net)
        seen = []
        for _ in range(4):
            seen.append([m.arbitration_id for m in host.send(0x404, b"\x30")])
            net.idle_period()
        assert seen[0] == seen[1] == [0x423, 0x443, 0x463, 0x483]
        assert seen[2] == seen[3] == [0x423, 0x463, 0x483]
    finally:
        hb.shutdown()
        nb.shutdown()


def test_timed_pendant_estop() -> None:
    ch = f"test-puck-sim-{next(_chan)}"
    hb = can.Bus(interface="virtual", channel=ch)
    nb = can.Bus(interface="virtual", channel=ch)
    try:
        net = PuckNetwork(nb, None, j2mp=J2MP, awake=True, faults=PuckFaults(estop_at_s=0.01))
        host = Host(hb, net)
        modes = []
        for _ in range(8):
            modes.append(cp.decode_set(host.get(10, 8)[0].data)[1])
            net.idle_period()
        assert modes[:5] == [cp.SAFETY_ACTIVE] * 5  # t = 0 .. 0.008 s
        assert modes[5:] == [cp.SAFETY_ESTOP] * 3  # t >= 0.01 s
    finally:
        hb.shutdown()
        nb.shutdown()


def _is_valid_reply_for_host(m: can.Message) -> bool:
    """The puck protocol: a host accepts 3-byte positions from arm pucks on 0x403 | id << 5 and
    4- or 6-byte SET-layout property replies on 0x406 | id << 5, standard ids only."""
    if m.is_extended_id or m.is_remote_frame or m.is_error_frame:
        return False
    aid, d = m.arbitration_id, bytes(m.data)
    if aid in (0x423, 0x443, 0x463, 0x483):
        return len(d) == 3
    if aid & 0x41F == 0x406:
        return len(d) in (4, 6) and bool(d[0] & 0x80)
    return False


def test_garbage_is_never_a_valid_reply(rig) -> None:
    _host, net, _robot = rig
    import random

    rng = random.Random(7)
    frames = [net.make_garbage(rng) for _ in range(3000)]
    assert not any(_is_valid_reply_for_host(m) for m in frames)


def test_unknown_firmware_answers_only_vers_and_stat() -> None:
    ch = f"test-puck-sim-{next(_chan)}"
    hb = can.Bus(interface="virtual", channel=ch)
    nb = can.Bus(interface="virtual", channel=ch)
    try:
        net = PuckNetwork(nb, None, j2mp=J2MP, vers=40, awake=True)
        host = Host(hb, net)
        assert cp.decode_set(host.get(1, 0)[0].data) == (0, 40)
        assert host.get(1, 68) == []
    finally:
        hb.shutdown()
        nb.shutdown()


def test_background_thread_answers_without_pumping() -> None:
    ch = f"test-puck-sim-{next(_chan)}"
    hb = can.Bus(interface="virtual", channel=ch)
    nb = can.Bus(interface="virtual", channel=ch)
    net = PuckNetwork(nb, None, j2mp=J2MP)
    net.start()
    try:
        hb.send(can.Message(arbitration_id=10, data=b"\x05", is_extended_id=False))
        reply = hb.recv(timeout=2.0)  # waits for the event, returns as soon as it arrives
        assert reply is not None and reply.arbitration_id == 0x546
    finally:
        net.close()
        hb.shutdown()


def test_bad_parameters_are_named() -> None:
    ch = f"test-puck-sim-{next(_chan)}"
    nb = can.Bus(interface="virtual", channel=ch)
    try:
        with pytest.raises(PuckSimError, match="cts"):
            PuckNetwork(nb, None, j2mp=J2MP, cts=(4096, 0, 4096, 4096))
        with pytest.raises(PuckSimError, match="safety_mode"):
            PuckNetwork(nb, None, j2mp=J2MP, safety_mode="on")
        with pytest.raises(PuckSimError, match="missing_positions_pucks"):
            PuckFaults(missing_positions_pucks=(7,))
    finally:
        nb.shutdown()
