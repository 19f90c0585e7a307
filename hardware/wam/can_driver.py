"""Barrett WAM 4-DOF over CAN (python-can), implementing :class:`hardware.interfaces.Robot`.

``WamCan(bus)`` takes any ``can.BusABC`` (socketcan, pcan, kvaser, virtual ...). Frame layouts
are in :mod:`hardware.wam.can_protocol`; the numbers come from Barrett's puck protocol (Barrett WAM manual, libbarrett).

Lifecycle
---------
``configure()`` (bring-up, outside the tick; raises :class:`DeviceError`):

1. find the nodes: GET STAT to ids 1-31, collect the replies until ``reply_timeout_s``;
   arm pucks 1-4 and the safety puck 10 must answer;
2. wake the nodes that are not ready: SET STAT = 2, ``wake_spacing_s`` (10 ms) apart, then
   wait ``wake_wait_s`` (1 s) and check they report STAT = 2;
3. read VERS of every node and choose its property table (unknown firmware is refused);
4. read CTS, IPNM and PIDX of every arm puck (PIDX must equal the puck's slot 1..4 in the
   packed torque frame);
5. write the safety puck's limits VL1/VL2 (tool velocity warn/fault, m/s x 4096) and TL1/TL2
   (motor torque warn/fault, N·m x IPNM), and read them back;
6. set the arm pucks to MODE idle (0) and read a first position from every puck.

``activate()``: refused unless the safety puck reports ZERO = 1 (arm zeroed) and its MODE is
ACTIVE. Then a zero torque frame is sent and the arm pucks are set to MODE torque (2) and read
back.

Who may do what (safety system): a person with the pendant moves the safety puck from ESTOP to
IDLE (Shift+Idle) and from IDLE to ACTIVE (Shift+Activate); the host cannot make either move and
never tries. The safety system idles the pucks whenever it leaves ACTIVE, whatever the host
asked. The host may only *lower* things: set puck MODE to idle, send zero torques, and ask for
torque mode, which only takes effect while the safety system is ACTIVE. ``activate()`` therefore
waits up to ``activate_timeout_s`` (default 0: refuse at once) for a person to press
Shift+Activate.

Per tick (no exceptions, no logging, no blocking):

* ``read()`` sends the group GET P (``0x404``), every ``safety_poll_cycles`` a GET MODE to the
  safety puck, then drains whatever frames have arrived (``recv(timeout=0)``). On a real bus the
  replies to this cycle's request arrive after ``read()`` returns and are used by the next one
  (one robot period of latency); a software twin passed as ``pump`` answers in between, so
  there is none. Joint angles = ``inv(j2mp) · diag(2π/CTS) · counts``; velocities are motor
  count differences over the cycles between replies, low-passed (first order,
  ``velocity_cutoff_hz``) in joint space.
* Heartbeat: a puck that delivered no new position for one cycle makes ``read()`` return
  ``ERROR`` (stale sample); for ``heartbeat_missed_cycles`` cycles, ``FAULT`` naming the silent
  pucks. The safety puck going out of ACTIVE while the driver is ACTIVE (E-STOP, Shift+Idle or a
  safety fault), or going silent, is a ``FAULT`` too; on E-STOP its IFAULT is asked for and
  added to the reason. Entering FAULT while ACTIVE sends zero torques and MODE idle at once.
* ``write(τ)``: motor torques = ``inv(j2mp)ᵀ · τ``, puck units = ``IPNM · motor torque``,
  rounded, clamped to +-8191 (``stats["torque_clamp_events"]`` counts clamped values), sent as
  the packed group SET T (``0x401``). Refused (``ERROR``; ``FAULT`` in FAULT) unless ACTIVE.
* Malformed or unexpected frames are counted in ``stats`` and otherwise ignored.

``deactivate()`` sends zero torques and MODE idle (ACTIVE -> INACTIVE; FAULT stays FAULT until
``configure()``). ``close()`` deactivates, and shuts the bus down if ``own_bus``.

Not thread-safe: one thread (the real-time loop) owns a ``WamCan``.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Iterable, Sequence
from typing import Protocol

import can
import numpy as np

from core.errors import ConfigurationError, DeviceError
from hardware.interfaces import DeviceState, IoStatus, Robot, RobotState
from hardware.wam import can_protocol as cp

_FULL_SCALE = 1 << cp.POSITION_BITS  # 22-bit counter wrap, for velocity differences
_HALF_SCALE = 1 << (cp.POSITION_BITS - 1)
_VL_SCALE = 4096.0  # safety puck velocity limits are m/s x 4096
_ESTOP_REASON = "safety system E-STOP (pendant e-stop or a safety-puck fault)"

STATS_KEYS: tuple[str, ...] = (
    "frames_rx",
    "position_replies",
    "property_replies",
    "malformed",
    "unexpected",
    "recv_errors",
    "send_errors",
    "torque_frames_tx",
    "torque_clamp_events",
    "write_refused",
    "bad_torque",
    "stale_reads",
    "speed_warnings",
    "faults",
)


class WamCanParameterError(ConfigurationError, ValueError):
    """A WamCan constructor parameter is out of range."""


def _pair(name: str, value: Sequence[float]) -> tuple[float, float]:
    try:
        warn, fault = (float(v) for v in value)
    except (TypeError, ValueError) as exc:
        raise WamCanParameterError(f"{name} must be a pair (warn, fault), got {value!r}") from exc
    if not (math.isfinite(warn) and math.isfinite(fault) and 0.0 < warn <= fault):
        raise WamCanParameterError(
            f"{name} must be finite with 0 < warn <= fault, got ({warn}, {fault})"
        )
    return warn, fault


class _Kinematics(Protocol):
    def jacobian(self, q: np.ndarray) -> np.ndarray: ...


def _no_pump() -> None:
    return None


class WamCan(Robot):
    """The WAM 4-DOF on a CAN bus.

    Parameters (units in the names): ``rate_hz`` robot rate; ``heartbeat_missed_cycles``
    cycles without a position reply before FAULT (>= 1); ``velocity_limits_m_s`` tool velocity
    (warn, fault) written to the safety puck and checked on the host when
    :class:`hardware.wam.model.WamModel` is available; ``torque_limits_nm`` motor torque
    (warn, fault) written to the safety puck as TL1/TL2; ``tool_offset_m`` tool point distance
    for the host speed check; ``j2mp`` joint-to-motor matrix (default
    ``hardware.wam.model.J2MP``); ``pump`` callable run after each batch of requests (a software
    twin's ``process_pending``); ``sleep``/``clock`` injectable for the bring-up delays.
    """

    n_joints = 4

    def __init__(
        self,
        bus: can.BusABC,
        *,
        rate_hz: float = 500.0,
        heartbeat_missed_cycles: int = 2,
        velocity_limits_m_s: Sequence[float] = (0.8, 1.5),
        torque_limits_nm: Sequence[float] = (1.0, 1.5),
        tool_offset_m: float = 0.35,
        j2mp: np.ndarray | Sequence[Sequence[float]] | None = None,
        velocity_cutoff_hz: float = 50.0,
        safety_poll_cycles: int = 5,
        reply_timeout_s: float = 0.05,
        wake_spacing_s: float = 0.010,
        wake_wait_s: float = 1.0,
        activate_timeout_s: float = 0.0,
        send_timeout_s: float = 0.001,
        host_speed_check: bool = True,
        sleep: Callable[[float], object] = time.sleep,
        clock: Callable[[], float] = time.monotonic,
        pump: Callable[[], object] | None = None,
        own_bus: bool = False,
    ) -> None:
        if not isinstance(bus, can.BusABC):
            raise WamCanParameterError(f"bus must be a can.BusABC, got {type(bus).__name__}")
        if not (math.isfinite(rate_hz) and rate_hz > 0.0):
            raise WamCanParameterError(f"rate_hz must be > 0, got {rate_hz!r}")
        if not (isinstance(heartbeat_missed_cycles, int) and heartbeat_missed_cycles >= 1):
            raise WamCanParameterError(
                f"heartbeat_missed_cycles must be an integer >= 1, got {heartbeat_missed_cycles!r}"
            )
        if not (isinstance(safety_poll_cycles, int) and safety_poll_cycles >= 1):
            raise WamCanParameterError(
                f"safety_poll_cycles must be an integer >= 1, got {safety_poll_cycles!r}"
            )
        if not (0.0 < velocity_cutoff_hz < rate_hz / 2.0):
            raise WamCanParameterError(
                f"velocity_cutoff_hz must be in (0, rate_hz/2 = {rate_hz / 2.0}), got {velocity_cutoff_hz!r}"
            )
        if not (math.isfinite(tool_offset_m) and tool_offset_m >= 0.0):
            raise WamCanParameterError(f"tool_offset_m must be >= 0 m, got {tool_offset_m!r}")
        for name, val in (
            ("reply_timeout_s", reply_timeout_s),
            ("wake_spacing_s", wake_spacing_s),
            ("wake_wait_s", wake_wait_s),
            ("activate_timeout_s", activate_timeout_s),
            ("send_timeout_s", send_timeout_s),
        ):
            if not (math.isfinite(val) and val >= 0.0):
                raise WamCanParameterError(f"{name} must be >= 0 s, got {val!r}")
        self.velocity_limits_m_s = _pair("velocity_limits_m_s", velocity_limits_m_s)
        self.torque_limits_nm = _pair("torque_limits_nm", torque_limits_nm)

        if j2mp is None:
            try:
                from hardware.wam.model import J2MP
            except ImportError as exc:
                raise DeviceError(
                    "j2mp not given and hardware.wam.model.J2MP cannot be imported: " f"{exc}"
                ) from exc
            j2mp = J2MP
        m = np.asarray(j2mp, dtype=float)
        if m.shape != (4, 4) or not np.all(np.isfinite(m)) or abs(np.linalg.det(m)) < 1e-9:
            raise WamCanParameterError(
                f"j2mp must be a finite invertible 4x4 matrix, got shape {m.shape}"
            )
        self.j2mp = m.copy()
        self._j2mp_inv = np.linalg.inv(m)

        self.bus = bus
        self.rate_hz = float(rate_hz)
        self.period_s = 1.0 / self.rate_hz
        self.heartbeat_missed_cycles = heartbeat_missed_cycles
        self.tool_offset_m = float(tool_offset_m)
        self.safety_poll_cycles = safety_poll_cycles
        self.reply_timeout_s = float(reply_timeout_s)
        self.wake_spacing_s = float(wake_spacing_s)
        self.wake_wait_s = float(wake_wait_s)
        self.activate_timeout_s = float(activate_timeout_s)
        self.send_timeout_s = float(send_timeout_s)
        self.host_speed_check = bool(host_speed_check)
        self._alpha = 1.0 - math.exp(-2.0 * math.pi * velocity_cutoff_hz / self.rate_hz)
        self._sleep = sleep
        self._clock = clock
        self._pump: Callable[[], object] = pump if pump is not None else _no_pump
        self._synchronous = pump is not None
        self._own_bus = own_bus

        self.state = DeviceState.UNCONFIGURED
        self.stats: dict[str, int] = dict.fromkeys(STATS_KEYS, 0)
        self.info: dict[str, object] = {}
        self.safety_mode: int | None = None
        self.safety_ifault: int | None = None
        self._fault_reason: str | None = None

        # Property replies seen: (node, prop id) -> (value, sequence number).
        self._props: dict[tuple[int, int], tuple[int, int]] = {}
        self._prop_seq = 0
        self._motor_props: dict[int, dict[str, int]] = {}
        self._safety_props: dict[str, int] = {}
        self._safety_mode_id = -1
        self._safety_ifault_id = -1
        self._awaiting_ifault = False

        # Prebuilt per-tick messages (virtual buses copy on send, real ones serialize).
        self._msg_get_p = can.Message(
            arbitration_id=cp.POSITION_REQUEST_ID, data=cp.encode_get(48), is_extended_id=False
        )
        self._msg_torque = can.Message(
            arbitration_id=cp.TORQUE_FRAME_ID, data=bytearray(8), is_extended_id=False
        )
        self._msg_safety_mode = can.Message(
            arbitration_id=cp.node_message_id(cp.HOST_ID, cp.SAFETY_PUCK_ID),
            data=cp.encode_get(8),
            is_extended_id=False,
        )
        self._zero_units = (0, 0, 0, 0)
        self._prop_t = 42

        # Runtime state (sized for the four arm pucks).
        self._pos_index = {cp.position_reply_id(p): i for i, p in enumerate(cp.ARM_PUCK_IDS)}
        self._cycle = 0
        self._rx_cycle = [0, 0, 0, 0]
        self._count = [0, 0, 0, 0]
        self._vcount = [0, 0, 0, 0]
        self._vcycle = [0, 0, 0, 0]
        self._counts_f = np.zeros(4)
        self._vmotor = np.zeros(4)
        self._dq_f = np.zeros(4)
        self._safety_rx_cycle = 0
        self._safety_timeout_cycles = 3 * safety_poll_cycles + 1
        self._counts_to_q = np.zeros((4, 4))
        self._units_per_nm = np.zeros((4, 4))
        self._last_state = RobotState(np.zeros(4), np.zeros(4), 0.0)
        self._speed_model: _Kinematics | None = None

    # --- low-level frame I/O --------------------------------------------------------------

    def _send(self, msg: can.Message) -> bool:
        try:
            self.bus.send(msg, timeout=self.send_timeout_s)
        except can.CanError:
            self.stats["send_errors"] += 1
            return False
        return True

    def _send_data(self, arbitration_id: int, data: bytes) -> bool:
        return self._send(can.Message(arbitration_id=arbitration_id, data=data, is_extended_id=False))

    def _handle(self, msg: can.Message) -> None:
        """Account for one received frame; never raises on bad content."""
        stats = self.stats
        stats["frames_rx"] += 1
        if msg.is_error_frame or msg.is_remote_frame or msg.is_extended_id:
            stats["unexpected"] += 1
            return
        aid = msg.arbitration_id
        data = msg.data
        idx = self._pos_index.get(aid)
        if idx is not None:
            if data is None or len(data) != 3:
                stats["malformed"] += 1
                return
            count = cp.decode_position(data)
            self._count[idx] = count
            self._counts_f[idx] = count
            self._rx_cycle[idx] = self._cycle
            stats["position_replies"] += 1
            return
        if (aid & 0x41F) == (cp.GROUP_BIT | cp.GROUP_PROPERTY_REPLY):
            if data is None or len(data) not in (4, 6) or not data[0] & 0x80:
                stats["malformed"] += 1
                return
            prop, value = cp.decode_set(data)
            node = (aid >> 5) & cp.NODE_MASK
            self._prop_seq += 1
            self._props[(node, prop)] = (value, self._prop_seq)
            stats["property_replies"] += 1
            if node == cp.SAFETY_PUCK_ID:
                if prop == self._safety_mode_id:
                    self._on_safety_mode(value)
                elif prop == self._safety_ifault_id:
                    self._on_ifault(value)
            return
        stats["unexpected"] += 1

    def _drain(self) -> None:
        recv = self.bus.recv
        handle = self._handle
        while True:
            try:
                msg = recv(timeout=0.0)
            except can.CanError:
                self.stats["recv_errors"] += 1
                return
            if msg is None:
                return
            try:
                handle(msg)
            except (ValueError, IndexError, TypeError):
                self.stats["malformed"] += 1

    def _collect(self, done: Callable[[], bool]) -> None:
        """Handle frames until ``done()`` or the reply timeout (outside the tick)."""
        self._pump()
        deadline = self._clock() + self.reply_timeout_s
        while not done():
            remaining = deadline - self._clock()
            wait_s = 0.0 if self._synchronous else max(0.0, remaining)
            try:
                msg = self.bus.recv(timeout=wait_s)
            except can.CanError:
                self.stats["recv_errors"] += 1
                return
            if msg is None:
                if self._synchronous or remaining <= 0.0:
                    return
                continue
            try:
                self._handle(msg)
            except (ValueError, IndexError, TypeError):
                self.stats["malformed"] += 1

    def _get_many(self, nodes: Iterable[int], prop_of: Callable[[int], int]) -> dict[int, int]:
        """GET a property of several nodes; ``{node: value}`` of those that answered."""
        wanted: dict[int, tuple[int, int]] = {}
        for node in nodes:
            prop = prop_of(node)
            key = (node, prop)
            wanted[node] = (prop, self._props.get(key, (0, 0))[1])
            self._send_data(cp.node_message_id(cp.HOST_ID, node), cp.encode_get(prop))

        def fresh(node: int) -> bool:
            prop, seq0 = wanted[node]
            return self._props.get((node, prop), (0, 0))[1] > seq0

        self._collect(lambda: all(fresh(n) for n in wanted))
        return {n: self._props[(n, wanted[n][0])][0] for n in wanted if fresh(n)}

    def _get(self, node: int, prop: int) -> int | None:
        return self._get_many((node,), lambda _n: prop).get(node)

    def _set(self, node: int, prop: int, value: int) -> None:
        self._send_data(cp.node_message_id(cp.HOST_ID, node), cp.encode_set(prop, value))

    # --- bring-up -------------------------------------------------------------------------

    def configure(self) -> None:
        """Bring the arm up (see the module docstring); state -> INACTIVE."""
        if self.state is DeviceState.CLOSED:
            raise DeviceError("configure(): the WAM driver is closed")
        if self.state is DeviceState.ACTIVE:
            raise DeviceError("configure(): the WAM is ACTIVE; call deactivate() first")
        self.state = DeviceState.UNCONFIGURED
        self.stats = dict.fromkeys(STATS_KEYS, 0)
        self._fault_reason = None
        self._safety_mode_id = self._safety_ifault_id = -1
        self._awaiting_ifault = False
        self._cycle = 0
        self._drain()  # discard whatever was queued before bring-up
        self.stats = dict.fromkeys(STATS_KEYS, 0)

        required = (*cp.ARM_PUCK_IDS, cp.SAFETY_PUCK_ID)
        stat = self._get_many(range(1, cp.MAX_NODE_ID + 1), lambda _n: cp.PROP_STAT)
        missing = [n for n in required if n not in stat]
        if missing:
            raise DeviceError(
                f"CAN bring-up: no STAT reply from node(s) {missing} (needed: arm pucks 1-4 and "
                f"the safety puck 10; answered: {sorted(stat)}). Check power, the CAN cable and "
                "terminators, and that the bus runs at 1 Mbit/s"
            )
        asleep = [n for n in required if stat[n] != cp.STAT_READY]
        if asleep:
            for k, node in enumerate(asleep):
                if k:
                    self._sleep(self.wake_spacing_s)
                self._set(node, cp.PROP_STAT, cp.STAT_READY)
            self._pump()
            self._sleep(self.wake_wait_s)
            stat2 = self._get_many(asleep, lambda _n: cp.PROP_STAT)
            still = [n for n in asleep if stat2.get(n) != cp.STAT_READY]
            if still:
                raise DeviceError(
                    f"CAN bring-up: node(s) {still} did not wake (STAT != 2 after SET STAT = 2 "
                    f"and {self.wake_wait_s} s)"
                )

        vers = self._get_many(required, lambda _n: cp.PROP_VERS)
        no_vers = [n for n in required if n not in vers]
        if no_vers:
            raise DeviceError(f"CAN bring-up: no VERS reply from node(s) {no_vers}")
        try:
            self._motor_props = {p: dict(cp.property_table("motor", vers[p])) for p in cp.ARM_PUCK_IDS}
            self._safety_props = dict(cp.property_table("safety", vers[cp.SAFETY_PUCK_ID]))
        except cp.UnsupportedFirmwareError as exc:
            raise DeviceError(f"CAN bring-up: {exc}") from exc
        for name in ("P", "T"):
            ids = {self._motor_props[p][name] for p in cp.ARM_PUCK_IDS}
            if len(ids) != 1:
                raise DeviceError(
                    f"CAN bring-up: arm pucks number property {name} differently ({sorted(ids)}) "
                    "across their firmware versions; the group GET P / SET T need one id"
                )
        prop_p = self._motor_props[1]["P"]
        prop_t = self._motor_props[1]["T"]
        self._msg_get_p.data[0] = prop_p & 0x7F
        self._prop_t = prop_t

        per_puck: dict[str, dict[int, int]] = {}
        for name in ("CTS", "IPNM", "PIDX"):
            got = self._get_many(cp.ARM_PUCK_IDS, self._motor_prop_getter(name))
            absent = [p for p in cp.ARM_PUCK_IDS if p not in got]
            if absent:
                raise DeviceError(f"CAN bring-up: no {name} reply from arm puck(s) {absent}")
            per_puck[name] = got
        bad = {p: v for p, v in per_puck["CTS"].items() if v <= 0}
        bad.update({p: v for p, v in per_puck["IPNM"].items() if v <= 0})
        if bad:
            raise DeviceError(f"CAN bring-up: CTS and IPNM must be > 0, pucks report {bad}")
        wrong_pidx = {p: v for p, v in per_puck["PIDX"].items() if v != cp.ARM_PUCK_IDS.index(p) + 1}
        if wrong_pidx:
            raise DeviceError(
                f"CAN bring-up: arm pucks 1-4 must have PIDX 1-4 (their slot in the packed torque "
                f"frame), got {wrong_pidx}"
            )
        cts = np.array([per_puck["CTS"][p] for p in cp.ARM_PUCK_IDS], dtype=float)
        ipnm = np.array([per_puck["IPNM"][p] for p in cp.ARM_PUCK_IDS], dtype=float)
        self._counts_to_q = self._j2mp_inv @ np.diag(2.0 * math.pi / cts)
        self._units_per_nm = np.diag(ipnm) @ self._j2mp_inv.T

        # Safety puck limits (the puck watches tool speed and the torque frames itself).
        s = self._safety_props
        ipnm_min = float(ipnm.min())  # one TL for all pucks: never looser than asked for any
        limits = {
            "VL1": round(self.velocity_limits_m_s[0] * _VL_SCALE),
            "VL2": round(self.velocity_limits_m_s[1] * _VL_SCALE),
            "TL1": round(self.torque_limits_nm[0] * ipnm_min),
            "TL2": round(self.torque_limits_nm[1] * ipnm_min),
        }
        for name, value in limits.items():
            self._set(cp.SAFETY_PUCK_ID, s[name], value)
        readback = {name: self._get(cp.SAFETY_PUCK_ID, s[name]) for name in limits}
        if readback != limits:
            raise DeviceError(
                f"CAN bring-up: the safety puck did not take its limits: wrote {limits}, "
                f"reads {readback}"
            )
        zero = self._get(cp.SAFETY_PUCK_ID, s["ZERO"])
        mode = self._get(cp.SAFETY_PUCK_ID, s["MODE"])
        if mode is None:
            raise DeviceError("CAN bring-up: the safety puck does not answer MODE")
        self.safety_mode = mode
        self.safety_ifault = self._get(cp.SAFETY_PUCK_ID, s["IFAULT"])
        self._safety_mode_id = s["MODE"]
        self._safety_ifault_id = s["IFAULT"]

        for p in cp.ARM_PUCK_IDS:
            self._set(p, self._motor_props[p]["MODE"], cp.MODE_IDLE)
        self._pump()

        # First positions, so read() has a valid sample from the start.
        self._rx_cycle = [-1, -1, -1, -1]
        self._send(self._msg_get_p)
        self._collect(lambda: min(self._rx_cycle) >= 0)
        silent = [cp.ARM_PUCK_IDS[i] for i in range(4) if self._rx_cycle[i] < 0]
        if silent:
            raise DeviceError(f"CAN bring-up: no position reply from arm puck(s) {silent}")
        self._vcount = list(self._count)
        self._vcycle = [0, 0, 0, 0]
        self._vmotor[:] = 0.0
        self._dq_f[:] = 0.0
        self._safety_rx_cycle = 0
        self._last_state = RobotState(self._counts_to_q @ self._counts_f, np.zeros(4), 0.0)
        self._speed_model, speed_note = self._load_speed_model()
        # Ask already for the first read()'s positions: on a real bus a reply arrives about half
        # a millisecond after its request, i.e. during the read() after the one that asked.
        self._send(self._msg_get_p)
        self._pump()

        self.info = {
            "pucks": {
                p: {
                    "vers": vers[p],
                    "cts": per_puck["CTS"][p],
                    "ipnm": per_puck["IPNM"][p],
                    "pidx": per_puck["PIDX"][p],
                }
                for p in cp.ARM_PUCK_IDS
            },
            "safety": {
                "vers": vers[cp.SAFETY_PUCK_ID],
                "zero": zero,
                "mode": mode,
                "ifault": self.safety_ifault,
                "limits": limits,
            },
            "other_nodes": sorted(set(stat) - set(required)),
            "host_speed_check": speed_note,
        }
        self.stats = dict.fromkeys(STATS_KEYS, 0)
        self.state = DeviceState.INACTIVE

    def _motor_prop_getter(self, name: str) -> Callable[[int], int]:
        def prop_of(puck: int) -> int:
            return self._motor_props[puck][name]

        return prop_of

    def _load_speed_model(self) -> tuple[_Kinematics | None, str]:
        """The kinematic model for the host-side tool speed check, and a note for ``info``."""
        if not self.host_speed_check:
            return None, "off (host_speed_check=False)"
        try:
            from hardware.wam.model import WamModel
        except ImportError as exc:
            return None, f"off (hardware.wam.model unavailable: {exc})"
        return WamModel(tool_offset_m=self.tool_offset_m), f"on (tool_offset_m={self.tool_offset_m})"

    def activate(self) -> None:
        """Torque mode; refused unless zeroed and the safety system is ACTIVE (pendant)."""
        if self.state is not DeviceState.INACTIVE:
            raise DeviceError(
                f"activate() needs the WAM configured and inactive; state is {self.state.value}"
                + (f" ({self._fault_reason})" if self._fault_reason else "")
            )
        s = self._safety_props
        zero = self._get(cp.SAFETY_PUCK_ID, s["ZERO"])
        if zero != 1:
            raise DeviceError(
                f"activate() refused: the safety puck reports the arm is not zeroed (ZERO = {zero}). "
                "Zero the WAM (put it in its home pose and run Barrett's zeroing), then "
                "configure() and activate() again"
            )
        t0 = self._clock()
        while True:
            mode = self._get(cp.SAFETY_PUCK_ID, s["MODE"])
            if mode == cp.SAFETY_ACTIVE:
                break
            if mode == cp.SAFETY_ESTOP:
                raise DeviceError(
                    "activate() refused: the safety system is in E-STOP. Release the e-stop, "
                    "press Shift+Idle, then Shift+Activate on the pendant"
                )
            if self._clock() - t0 >= self.activate_timeout_s:
                what = "does not answer MODE" if mode is None else "is IDLE"
                raise DeviceError(
                    f"activate() refused: the safety system {what}; a person must press "
                    "Shift+Activate on the pendant (the host cannot activate the arm)"
                )
            self._sleep(0.05)
        self.safety_mode = cp.SAFETY_ACTIVE
        self._send_torque_units(self._zero_units)
        for p in cp.ARM_PUCK_IDS:
            self._set(p, self._motor_props[p]["MODE"], cp.MODE_TORQUE)
        self._pump()
        modes = self._get_many(cp.ARM_PUCK_IDS, lambda p: self._motor_props[p]["MODE"])
        not_torque = {p: modes.get(p) for p in cp.ARM_PUCK_IDS if modes.get(p) != cp.MODE_TORQUE}
        if not_torque:
            self._idle_pucks()
            raise DeviceError(
                f"activate(): arm pucks did not enter torque mode (MODE by puck: {not_torque}); "
                "the safety system may have idled them"
            )
        self._safety_rx_cycle = self._cycle
        self.state = DeviceState.ACTIVE

    def _send_torque_units(self, units: Sequence[int]) -> int:
        n = cp.pack_torques_into(self._msg_torque.data, units, self._prop_t)
        if self._send(self._msg_torque):
            self.stats["torque_frames_tx"] += 1
        return n

    def _idle_pucks(self) -> None:
        """Safe state the host may always command: zero torques, pucks MODE idle."""
        if not self._motor_props:
            return
        self._send_torque_units(self._zero_units)
        for p in cp.ARM_PUCK_IDS:
            self._set(p, self._motor_props[p]["MODE"], cp.MODE_IDLE)
        self._pump()

    def deactivate(self) -> None:
        """Zero torques and MODE idle; ACTIVE -> INACTIVE (FAULT stays FAULT)."""
        if self.state in (DeviceState.ACTIVE, DeviceState.FAULT):
            self._idle_pucks()
        if self.state is DeviceState.ACTIVE:
            self.state = DeviceState.INACTIVE

    def close(self) -> None:
        if self.state is DeviceState.CLOSED:
            return
        self.deactivate()
        self.state = DeviceState.CLOSED
        if self._own_bus:
            self.bus.shutdown()

    def fault_reason(self) -> str | None:
        return self._fault_reason if self.state is DeviceState.FAULT else None

    # --- faults ---------------------------------------------------------------------------

    def _enter_fault(self, reason: str) -> None:
        if self.state is DeviceState.FAULT:
            return
        was_active = self.state is DeviceState.ACTIVE
        self.state = DeviceState.FAULT
        self._fault_reason = reason
        self.stats["faults"] += 1
        if was_active:
            self._idle_pucks()

    def _on_safety_mode(self, value: int) -> None:
        previous = self.safety_mode
        self.safety_mode = value
        self._safety_rx_cycle = self._cycle
        if value == cp.SAFETY_ESTOP and previous != cp.SAFETY_ESTOP and self._safety_ifault_id >= 0:
            self._awaiting_ifault = True
            self._send_data(
                cp.node_message_id(cp.HOST_ID, cp.SAFETY_PUCK_ID), cp.encode_get(self._safety_ifault_id)
            )
        if self.state is DeviceState.ACTIVE and value != cp.SAFETY_ACTIVE:
            if value == cp.SAFETY_ESTOP:
                self._enter_fault(_ESTOP_REASON)
            elif value == cp.SAFETY_IDLE:
                self._enter_fault("safety system went IDLE (pendant Shift+Idle); pucks idled")
            else:
                self._enter_fault(f"safety puck reports an unknown MODE {value}")

    def _on_ifault(self, value: int) -> None:
        self.safety_ifault = value
        if self._awaiting_ifault:
            self._awaiting_ifault = False
            if (
                self.state is DeviceState.FAULT
                and self._fault_reason is not None
                and self._fault_reason.startswith(_ESTOP_REASON)
            ):
                self._fault_reason += f"; safety puck IFAULT = {value}"

    # --- the tick -------------------------------------------------------------------------

    def read(self) -> tuple[IoStatus, RobotState]:
        """Joint angles (rad) and velocities (rad/s) from the position replies. Non-blocking."""
        state = self.state
        if state is DeviceState.UNCONFIGURED or state is DeviceState.CLOSED:
            return IoStatus.ERROR, self._last_state
        self._cycle += 1
        cycle = self._cycle
        self._send(self._msg_get_p)
        if cycle % self.safety_poll_cycles == 0:
            self._send(self._msg_safety_mode)
        self._pump()
        self._drain()

        # Velocities from the pucks that delivered a new count this cycle (others hold).
        rx = self._rx_cycle
        vmotor = self._vmotor
        for i in range(4):
            if rx[i] == cycle:
                dc = self._count[i] - self._vcount[i]
                if dc > _HALF_SCALE:
                    dc -= _FULL_SCALE
                elif dc < -_HALF_SCALE:
                    dc += _FULL_SCALE
                n = cycle - self._vcycle[i]
                vmotor[i] = dc / (n * self.period_s) if n > 0 else vmotor[i]
                self._vcount[i] = self._count[i]
                self._vcycle[i] = cycle
        q = self._counts_to_q @ self._counts_f
        dq_raw = self._counts_to_q @ vmotor
        self._dq_f += self._alpha * (dq_raw - self._dq_f)
        out = RobotState(q, self._dq_f.copy(), cycle * self.period_s)
        self._last_state = out

        missed = cycle - min(rx)
        if missed >= self.heartbeat_missed_cycles and self.state is not DeviceState.FAULT:
            silent = [cp.ARM_PUCK_IDS[i] for i in range(4) if cycle - rx[i] >= self.heartbeat_missed_cycles]
            self._enter_fault(
                f"position replies stopped from puck(s) {silent} "
                f"(none for {self.heartbeat_missed_cycles} robot cycles)"
            )
        if (
            cycle - self._safety_rx_cycle > self._safety_timeout_cycles
            and self.state is not DeviceState.FAULT
        ):
            self._enter_fault(
                f"the safety puck stopped answering MODE (no reply for {self._safety_timeout_cycles} cycles)"
            )
        if self._speed_model is not None and self.state is DeviceState.ACTIVE:
            self._check_speed(self._speed_model, q, out.dq_rad_s)

        if self.state is DeviceState.FAULT:
            return IoStatus.FAULT, out
        if missed >= 1:
            self.stats["stale_reads"] += 1
            return IoStatus.ERROR, out
        return IoStatus.OK, out

    def _check_speed(self, model: _Kinematics, q: np.ndarray, dq: np.ndarray) -> None:
        jac = model.jacobian(q)
        v = jac @ dq
        speed = math.sqrt(float(v[0] * v[0] + v[1] * v[1] + v[2] * v[2]))
        warn, fault = self.velocity_limits_m_s
        if speed > fault:
            self._enter_fault(f"host speed check: tool speed {speed:.2f} m/s above the fault limit {fault} m/s")
        elif speed > warn:
            self.stats["speed_warnings"] += 1

    def write(self, tau_nm: np.ndarray) -> IoStatus:
        """Joint torques (N·m) -> packed puck-unit torque frame. Non-blocking."""
        if self.state is not DeviceState.ACTIVE:
            self.stats["write_refused"] += 1
            return IoStatus.FAULT if self.state is DeviceState.FAULT else IoStatus.ERROR
        tau = np.asarray(tau_nm, dtype=float)
        if tau.shape != (4,) or not np.isfinite(tau).all():
            self.stats["bad_torque"] += 1
            return IoStatus.ERROR
        units = np.rint(self._units_per_nm @ tau)
        n = cp.pack_torques_into(self._msg_torque.data, units, self._prop_t)
        self.stats["torque_clamp_events"] += n
        if not self._send(self._msg_torque):
            return IoStatus.ERROR
        self.stats["torque_frames_tx"] += 1
        self._pump()
        return IoStatus.OK

    # --- conveniences ---------------------------------------------------------------------

    @property
    def motor_counts(self) -> tuple[int, int, int, int]:
        """Latest raw position counts of pucks 1..4."""
        c = self._count
        return c[0], c[1], c[2], c[3]

    def joint_to_puck_units(self, tau_nm: np.ndarray) -> np.ndarray:
        """Unrounded puck units ``IPNM · inv(j2mp)ᵀ · τ`` (after configure)."""
        return self._units_per_nm @ np.asarray(tau_nm, dtype=float)
