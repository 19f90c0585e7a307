"""A simulated WAM puck network: arm pucks 1-4 and the safety puck 10 on a python-can bus.

:class:`PuckNetwork` answers frames exactly as the pucks do (layouts in
:mod:`hardware.wam.can_protocol`) and is a CAN facade over any :class:`Robot`, typically the
simulated WAM of ``hardware.sim.rig``:

* GET STAT / SET STAT = 2 (wake-up: arm pucks start asleep, STAT 0, and answer only STAT and
  VERS until woken), property GET/SET for VERS, CTS, IPNM, PIDX, MT, MODE and the safety
  puck's ZERO, PEN, SAFE, VL1/VL2, TL1/TL2, IFAULT, MODE; replies on ``0x406 | id << 5`` in the
  SET layout with 4-byte values;
* the group GET P (``0x404``) -> one 3-byte position per awake puck on ``0x403 | id << 5``,
  motor counts ``round(j2mp · q · CTS / 2π)`` from ``robot.read()``;
* the packed torque frame (``0x401``): puck units -> motor torque ``units / IPNM`` ->
  joint torque ``j2mpᵀ · motor torque`` -> ``robot.write(τ)``, which advances the simulation
  one robot period. Pucks not in torque mode (MODE 2), or while the safety system is not
  ACTIVE, contribute zero torque; the frame still advances the simulation (gravity acts).

Safety system as modelled here (Barrett WAM manual, the safety puck's modes): the pendant (``pendant_*`` methods) moves the
safety MODE ESTOP -> IDLE -> ACTIVE; Shift+Activate needs ZERO = 1. The host may lower the mode
ACTIVE -> IDLE with a SET; any other host SET of the safety MODE is ignored and counted. Leaving
ACTIVE idles every arm puck. A host SET MODE = 2 on an arm puck is ignored while the safety
system is not ACTIVE. Simulation conventions (not Barrett facts): a packed torque above TL2
(when TL2 > 0) e-stops with IFAULT = the puck's id; VL1/VL2 are stored, not enforced; SETs of
VERS, CTS, IPNM, PIDX and P (zeroing) are ignored; properties this model does not know are not
answered.

Pumping: :meth:`PuckNetwork.process_pending` handles everything queued on its bus, so a
single-threaded loop ``driver.write -> network.process_pending -> driver.read`` is
deterministic; :meth:`PuckNetwork.start` runs the same in a background thread instead.

:func:`make_wam_sim_rig` builds ``--rig wam-sim``: the plain simulated rig with its robot
replaced by a :class:`~hardware.wam.can_driver.WamCan` talking over a virtual bus to a
:class:`PuckNetwork` that wraps the simulated robot.
"""

from __future__ import annotations

import itertools
import math
import random
import threading
import uuid
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import can
import numpy as np

from core.errors import ConfigurationError, DeviceError
from hardware.interfaces import DeviceState, IoStatus, Rig, Robot
from hardware.wam import can_protocol as cp
from hardware.wam.can_driver import WamCan

DEFAULT_MOTOR_VERS = 175
DEFAULT_SAFETY_VERS = 61

# Motor-puck properties fixed by the hardware and firmware in this model: SETs are ignored.
_READ_ONLY = frozenset({"VERS", "CTS", "IPNM", "PIDX", "P"})

_SAFETY_MODES = {"estop": cp.SAFETY_ESTOP, "idle": cp.SAFETY_IDLE, "active": cp.SAFETY_ACTIVE}


class PuckSimError(ConfigurationError, ValueError):
    """A PuckNetwork parameter is out of range."""


@dataclass
class PuckFaults:
    """Faults to inject, on the network's clock ``t_s`` (robot periods run x period).

    ``missing_positions_from_s``: from then on, the pucks in ``missing_positions_pucks`` stop
    answering position requests. ``estop_at_s``: the pendant e-stop is pressed then.
    ``garbage_per_cycle``: malformed / unexpected frames emitted after each group position
    request, from a ``seed``-ed generator."""

    missing_positions_from_s: float | None = None
    missing_positions_pucks: tuple[int, ...] = cp.ARM_PUCK_IDS
    estop_at_s: float | None = None
    garbage_per_cycle: int = 0
    seed: int = 0

    def __post_init__(self) -> None:
        bad = [p for p in self.missing_positions_pucks if p not in cp.ARM_PUCK_IDS]
        if bad:
            raise PuckSimError(
                f"missing_positions_pucks must be arm pucks {cp.ARM_PUCK_IDS}, got {bad}"
            )
        if self.garbage_per_cycle < 0:
            raise PuckSimError(f"garbage_per_cycle must be >= 0, got {self.garbage_per_cycle}")


@dataclass
class _Node:
    node_id: int
    role: str  # "motor" or "safety"
    vers: int
    values: dict[str, int]
    names_by_id: dict[int, str]


def _per_puck(name: str, value: int | Sequence[int]) -> tuple[int, int, int, int]:
    vals = (value,) * 4 if isinstance(value, int | np.integer) else tuple(value)
    if len(vals) != 4 or not all(isinstance(v, int | np.integer) and v > 0 for v in vals):
        raise PuckSimError(f"{name} must be a positive integer or 4 of them, got {value!r}")
    return int(vals[0]), int(vals[1]), int(vals[2]), int(vals[3])


class PuckNetwork:
    """The pucks of a 4-DOF WAM and its safety puck, answering on ``bus``.

    ``robot``: the arm behind the pucks (configured and activated here if it is not: the
    physical arm always obeys physics); None keeps static joint angles ``q_rad`` instead.
    ``vers``/``safety_vers``: firmware versions reported; ``cts``/``ipnm``: per puck or one
    value for all; ``zeroed``: the safety puck's ZERO; ``safety_mode``: "estop", "idle" or
    "active" at power-up; ``awake``: arm pucks start with STAT 2 instead of 0."""

    def __init__(
        self,
        bus: can.BusABC,
        robot: Robot | None = None,
        *,
        vers: int = DEFAULT_MOTOR_VERS,
        safety_vers: int = DEFAULT_SAFETY_VERS,
        cts: int | Sequence[int] = 4096,
        ipnm: int | Sequence[int] = 2700,
        zeroed: bool = True,
        faults: PuckFaults | None = None,
        safety_mode: str = "active",
        awake: bool = False,
        j2mp: np.ndarray | Sequence[Sequence[float]] | None = None,
        rate_hz: float | None = None,
    ) -> None:
        if not isinstance(bus, can.BusABC):
            raise PuckSimError(f"bus must be a can.BusABC, got {type(bus).__name__}")
        if safety_mode not in _SAFETY_MODES:
            raise PuckSimError(f"safety_mode must be one of {sorted(_SAFETY_MODES)}, got {safety_mode!r}")
        if j2mp is None:
            from hardware.wam.model import J2MP

            j2mp = J2MP
        m = np.asarray(j2mp, dtype=float)
        if m.shape != (4, 4) or abs(np.linalg.det(m)) < 1e-9:
            raise PuckSimError(f"j2mp must be an invertible 4x4 matrix, got shape {m.shape}")
        self.j2mp = m.copy()
        rate = rate_hz if rate_hz is not None else (robot.rate_hz if robot is not None else 500.0)
        if not (math.isfinite(rate) and rate > 0):
            raise PuckSimError(f"rate_hz must be > 0, got {rate!r}")
        self.period_s = 1.0 / float(rate)
        self.bus = bus
        self.robot = robot
        self.faults = faults if faults is not None else PuckFaults()
        self._cts = np.array(_per_puck("cts", cts), dtype=float)
        self._ipnm = np.array(_per_puck("ipnm", ipnm), dtype=float)
        self._rng = random.Random(self.faults.seed)
        self._lock = threading.RLock()
        self._thread: threading.Thread | None = None
        self._stop = threading.Event()

        self.t_s = 0.0
        self.q_rad = np.zeros(4)  # used when robot is None
        self.last_torque_units: tuple[int, int, int, int] = (0, 0, 0, 0)
        self.last_tau_nm = np.zeros(4)
        self.n_torque_frames = 0
        self.n_periods = 0
        self._estop_fired = False
        self.stats: dict[str, int] = {
            "frames_rx": 0,
            "malformed": 0,
            "ignored": 0,
            "unanswered_gets": 0,
            "refused_mode_changes": 0,
            "position_replies": 0,
            "suppressed_position_replies": 0,
            "robot_read_errors": 0,
            "robot_write_errors": 0,
            "garbage_tx": 0,
        }

        self.nodes: dict[int, _Node] = {}
        for i, pid in enumerate(cp.ARM_PUCK_IDS):
            values = {
                "VERS": vers,
                "STAT": cp.STAT_READY if awake else cp.STAT_RESET,
                "MODE": cp.MODE_IDLE,
                "T": 0,
                "MT": cp.TORQUE_LIMIT,
                "P": 0,
                "CTS": int(self._cts[i]),
                "PIDX": i + 1,
                "IPNM": int(self._ipnm[i]),
            }
            self.nodes[pid] = _Node(pid, "motor", vers, values, self._names("motor", vers))
        safety_values = {
            "VERS": safety_vers,
            "STAT": cp.STAT_READY,
            "MODE": _SAFETY_MODES[safety_mode],
            "ZERO": 1 if zeroed else 0,
            "PEN": 0,
            "SAFE": 0,
            "VL1": 0,
            "VL2": 0,
            "TL1": 0,
            "TL2": 0,
            "IFAULT": 0,
        }
        self.nodes[cp.SAFETY_PUCK_ID] = _Node(
            cp.SAFETY_PUCK_ID, "safety", safety_vers, safety_values,
            self._names("safety", safety_vers),
        )
        # Id of T in the arm pucks' firmware (the packed torque frame's first byte is 0x80 | T).
        self._t_id = next((i for i, n in self.nodes[1].names_by_id.items() if n == "T"), 42)
        if robot is not None:
            if robot.state is DeviceState.UNCONFIGURED:
                robot.configure()
            if robot.state is DeviceState.INACTIVE:
                robot.activate()

    @staticmethod
    def _names(role: str, vers: int) -> dict[int, str]:
        """Property id -> name this firmware answers; only VERS and STAT for unknown firmware."""
        try:
            table = cp.property_table(role, vers)
        except cp.UnsupportedFirmwareError:
            table = {"VERS": cp.PROP_VERS, "STAT": cp.PROP_STAT}
        return {pid: name for name, pid in table.items()}

    # --- the pendant and other outside actions ----------------------------------------------

    @property
    def safety_mode(self) -> int:
        return self.nodes[cp.SAFETY_PUCK_ID].values["MODE"]

    @property
    def zeroed(self) -> bool:
        return self.nodes[cp.SAFETY_PUCK_ID].values["ZERO"] == 1

    def set_zeroed(self, zeroed: bool) -> None:
        with self._lock:
            self.nodes[cp.SAFETY_PUCK_ID].values["ZERO"] = 1 if zeroed else 0

    def _leave_active(self, mode: int) -> None:
        self.nodes[cp.SAFETY_PUCK_ID].values["MODE"] = mode
        for pid in cp.ARM_PUCK_IDS:
            self.nodes[pid].values["MODE"] = cp.MODE_IDLE

    def pendant_estop(self, ifault: int = 0) -> None:
        """The e-stop button: safety MODE -> ESTOP, every arm puck idled."""
        with self._lock:
            self.nodes[cp.SAFETY_PUCK_ID].values["IFAULT"] = ifault
            self._leave_active(cp.SAFETY_ESTOP)

    def pendant_idle(self) -> None:
        """Shift+Idle (after releasing the e-stop): ESTOP or ACTIVE -> IDLE."""
        with self._lock:
            self._leave_active(cp.SAFETY_IDLE)

    def pendant_activate(self) -> bool:
        """Shift+Activate: IDLE -> ACTIVE, only when zeroed. True when it took effect."""
        with self._lock:
            s = self.nodes[cp.SAFETY_PUCK_ID].values
            if s["MODE"] != cp.SAFETY_IDLE or s["ZERO"] != 1:
                return False
            s["MODE"] = cp.SAFETY_ACTIVE
            return True

    def set_joint_positions(self, q_rad: Sequence[float] | np.ndarray) -> None:
        """Joint angles reported when there is no robot behind the pucks."""
        q = np.asarray(q_rad, dtype=float)
        if q.shape != (4,) or not np.isfinite(q).all():
            raise PuckSimError(f"q_rad must be 4 finite angles (rad), got {q_rad!r}")
        with self._lock:
            self.q_rad = q.copy()

    def motor_counts(self, q_rad: np.ndarray) -> np.ndarray:
        """Encoder counts of pucks 1..4 for joint angles ``q_rad``: ``round(j2mp·q·CTS/2π)``."""
        return np.rint(self.j2mp @ q_rad * self._cts / (2.0 * math.pi)).astype(np.int64)

    # --- frame handling ---------------------------------------------------------------------

    def process_pending(self) -> int:
        """Handle every frame queued on the bus now; returns how many were handled."""
        n = 0
        with self._lock:
            while True:
                msg = self.bus.recv(timeout=0.0)
                if msg is None:
                    return n
                self._handle(msg)
                n += 1

    def _reply(self, arbitration_id: int, data: bytes) -> None:
        self.bus.send(can.Message(arbitration_id=arbitration_id, data=data, is_extended_id=False))

    def _handle(self, msg: can.Message) -> None:
        self.stats["frames_rx"] += 1
        if self.faults.estop_at_s is not None and not self._estop_fired and self.t_s >= self.faults.estop_at_s:
            self._estop_fired = True
            self.pendant_estop()
        if msg.is_error_frame or msg.is_remote_frame or msg.is_extended_id:
            self.stats["ignored"] += 1
            return
        is_group, _sender, target = cp.split_id(msg.arbitration_id)
        data = bytes(msg.data)
        if is_group:
            if target not in (cp.GROUP_ALL_BUT_SAFETY, cp.GROUP_LOWER_ARM, cp.GROUP_WAM_PROPERTY):
                self.stats["ignored"] += 1
                return
            if target == cp.GROUP_LOWER_ARM and len(data) == 8 and data[0] == 0x80 | self._t_id:
                self._apply_torques(data)
                return
            members = [self.nodes[p] for p in cp.ARM_PUCK_IDS]
        else:
            node = self.nodes.get(target)
            if node is None:
                self.stats["ignored"] += 1
                return
            members = [node]
        try:
            prop, value = cp.decode_request(data)
        except cp.CanProtocolError:
            self.stats["malformed"] += 1
            return
        if value is None and is_group and members[0].names_by_id.get(prop) == "P":
            self._answer_positions()
            return
        for node in members:
            if value is None:
                self._answer_get(node, prop)
            else:
                self._apply_set(node, prop, value)

    def _answer_get(self, node: _Node, prop: int) -> None:
        name = node.names_by_id.get(prop)
        asleep = node.role == "motor" and node.values["STAT"] != cp.STAT_READY
        if name is None or (asleep and name not in ("STAT", "VERS")):
            self.stats["unanswered_gets"] += 1
            return
        if name == "P" and node.role == "motor":
            q = self._joint_positions()
            if q is None:
                return
            value = int(self.motor_counts(q)[node.node_id - 1])
        else:
            value = node.values[name]
        self._reply(cp.property_reply_id(node.node_id), cp.encode_property_reply(prop, value))

    def _apply_set(self, node: _Node, prop: int, value: int) -> None:
        name = node.names_by_id.get(prop)
        if name is None:
            self.stats["ignored"] += 1
            return
        v = node.values
        if node.role == "safety":
            if name == "MODE":
                if v["MODE"] == cp.SAFETY_ACTIVE and value == cp.SAFETY_IDLE:
                    self._leave_active(cp.SAFETY_IDLE)
                elif value != v["MODE"]:
                    self.stats["refused_mode_changes"] += 1
                return
            v[name] = value
            return
        if (v["STAT"] != cp.STAT_READY and name != "STAT") or name in _READ_ONLY:
            self.stats["ignored"] += 1
            return
        if name == "MODE" and value == cp.MODE_TORQUE and self.safety_mode != cp.SAFETY_ACTIVE:
            self.stats["refused_mode_changes"] += 1
            return
        v[name] = value

    def _joint_positions(self) -> np.ndarray | None:
        if self.robot is None:
            return self.q_rad
        status, state = self.robot.read()
        if status is not IoStatus.OK:
            self.stats["robot_read_errors"] += 1
            return None
        return np.asarray(state.q_rad, dtype=float)

    def _answer_positions(self) -> None:
        q = self._joint_positions()
        if q is not None:
            counts = self.motor_counts(q)
            f = self.faults
            cut = f.missing_positions_from_s is not None and self.t_s >= f.missing_positions_from_s
            for i, pid in enumerate(cp.ARM_PUCK_IDS):
                if self.nodes[pid].values["STAT"] != cp.STAT_READY:
                    continue
                if cut and pid in f.missing_positions_pucks:
                    self.stats["suppressed_position_replies"] += 1
                    continue
                c = int(counts[i])
                c = ((c + (1 << 21)) % (1 << 22)) - (1 << 21)  # the 22-bit field wraps
                self._reply(cp.position_reply_id(pid), cp.encode_position(c))
                self.stats["position_replies"] += 1
        if self.faults.garbage_per_cycle:
            self.emit_garbage(self.faults.garbage_per_cycle)

    def _apply_torques(self, data: bytes) -> None:
        _prop, vals = cp.unpack_torques(data)
        safety = self.nodes[cp.SAFETY_PUCK_ID].values
        active = safety["MODE"] == cp.SAFETY_ACTIVE
        units = [0, 0, 0, 0]
        for i, pid in enumerate(cp.ARM_PUCK_IDS):
            v = self.nodes[pid].values
            slot = v["PIDX"] - 1
            u = vals[slot] if 0 <= slot < 4 else 0
            if active and safety["TL2"] > 0 and abs(u) > safety["TL2"]:
                self.pendant_estop(ifault=pid)
                active = False
            if active and v["STAT"] == cp.STAT_READY and v["MODE"] == cp.MODE_TORQUE:
                mt = v["MT"]
                units[i] = max(-mt, min(mt, u))
        if not active:
            units = [0, 0, 0, 0]
        self._run_period(units)
        self.n_torque_frames += 1

    def _run_period(self, units: Sequence[int]) -> None:
        """Apply puck-unit torques for one robot period: ``τ = j2mpᵀ · units / IPNM``."""
        self.last_torque_units = (int(units[0]), int(units[1]), int(units[2]), int(units[3]))
        tau = self.j2mp.T @ (np.array(units, dtype=float) / self._ipnm)
        self.last_tau_nm = tau
        if self.robot is not None:
            status = self.robot.write(tau)
            if status is not IoStatus.OK:
                self.stats["robot_write_errors"] += 1
        self.n_periods += 1
        self.t_s = self.n_periods * self.period_s

    def idle_period(self) -> None:
        """Let one robot period pass with no torque frame: the pucks produce no torque."""
        with self._lock:
            self._run_period((0, 0, 0, 0))

    # --- garbage ----------------------------------------------------------------------------

    def make_garbage(self, rng: random.Random | None = None) -> can.Message:
        """One frame a host must reject: by the protocol it is malformed or not for the host."""
        r = rng if rng is not None else self._rng
        kind = r.randrange(6)
        if kind == 0:  # position reply id with a wrong length
            n = r.choice((0, 1, 2, 4, 5, 6, 7, 8))
            aid = cp.position_reply_id(r.choice(cp.ARM_PUCK_IDS))
            return can.Message(arbitration_id=aid, data=bytes(r.randrange(256) for _ in range(n)), is_extended_id=False)
        if kind == 1:  # property reply with a length other than 4 / 6
            n = r.choice((0, 1, 2, 3, 5, 7, 8))
            aid = cp.property_reply_id(r.randrange(32))
            data = bytes([0x80 | r.randrange(128)] + [r.randrange(256) for _ in range(max(0, n - 1))])[:n]
            return can.Message(arbitration_id=aid, data=data, is_extended_id=False)
        if kind == 2:  # property reply without the SET bit
            aid = cp.property_reply_id(r.randrange(32))
            n = r.choice((4, 6))
            data = bytes([r.randrange(128)] + [r.randrange(256) for _ in range(n - 1)])
            return can.Message(arbitration_id=aid, data=data, is_extended_id=False)
        if kind == 3:  # position reply from a node that is not an arm puck
            node = r.choice([n for n in range(32) if n not in cp.ARM_PUCK_IDS])
            data = bytes(r.randrange(256) for _ in range(3))
            return can.Message(arbitration_id=cp.position_reply_id(node), data=data, is_extended_id=False)
        if kind == 4:  # an id that is neither a position nor a property reply
            while True:
                aid = r.randrange(0x800)
                if (aid & 0x41F) not in (0x403, 0x406):
                    break
            data = bytes(r.randrange(256) for _ in range(r.randrange(9)))
            return can.Message(arbitration_id=aid, data=data, is_extended_id=False)
        if r.randrange(2):  # extended-id frame
            return can.Message(
                arbitration_id=r.randrange(1 << 29), data=bytes(r.randrange(256) for _ in range(3)),
                is_extended_id=True,
            )
        return can.Message(
            arbitration_id=cp.position_reply_id(r.choice(cp.ARM_PUCK_IDS)), is_remote_frame=True,
            dlc=3, is_extended_id=False,
        )

    def emit_garbage(self, n: int, rng: random.Random | None = None) -> None:
        """Send ``n`` frames from :meth:`make_garbage` onto the bus."""
        for _ in range(n):
            self.bus.send(self.make_garbage(rng))
            self.stats["garbage_tx"] += 1

    # --- background thread ------------------------------------------------------------------

    def start(self) -> None:
        """Answer frames from a background thread (for a real-time process) instead of pumping."""
        if self._thread is not None:
            return
        self._stop.clear()
        self._thread = threading.Thread(target=self._run, name="puck-network", daemon=True)
        self._thread.start()

    def _run(self) -> None:
        while not self._stop.is_set():
            try:
                msg = self.bus.recv(timeout=0.005)
            except can.CanError:
                return
            if msg is not None:
                with self._lock:
                    self._handle(msg)

    def stop(self) -> None:
        if self._thread is None:
            return
        self._stop.set()
        self._thread.join(timeout=1.0)
        self._thread = None

    def close(self, close_robot: bool = True) -> None:
        """Stop the thread, shut the bus down and (by default) close the robot behind it."""
        self.stop()
        self.bus.shutdown()
        if close_robot and self.robot is not None:
            self.robot.close()


# --- the wam-sim rig -----------------------------------------------------------------------

_channel_counter = itertools.count()

#: make_wam_sim_rig options for the puck network (``can_faults`` is PuckNetwork's ``faults``;
#: ``faults`` stays the simulated rig's SimFaults) and for the driver; the rest go to make_sim_rig.
NETWORK_OPTIONS = ("vers", "safety_vers", "cts", "ipnm", "zeroed", "can_faults", "safety_mode")
DRIVER_OPTIONS = (
    "heartbeat_missed_cycles",
    "velocity_limits_m_s",
    "torque_limits_nm",
    "host_speed_check",
    "safety_poll_cycles",
    "velocity_cutoff_hz",
)


class WamSimRobot(WamCan):
    """A :class:`WamCan` over a virtual bus whose far end is a :class:`PuckNetwork`, pumped
    synchronously inside read/write, so a caller sees a plain Robot. Closing it closes the
    network and the robot behind it.

    The world does not wait for the host: a ``write()`` that sends no torque frame (refused while
    INACTIVE or in FAULT, or a bad command) still lets one robot period pass, with the pucks
    producing no torque (:meth:`PuckNetwork.idle_period`)."""

    def __init__(self, bus: can.BusABC, network: PuckNetwork, **kwargs: Any) -> None:
        kwargs.setdefault("sleep", lambda _s: None)  # no wake-up wait in software
        super().__init__(bus, pump=network.process_pending, own_bus=True, **kwargs)
        self.network = network

    def write(self, tau_nm: np.ndarray) -> IoStatus:
        sent = self.stats["torque_frames_tx"]
        status = super().write(tau_nm)
        if self.stats["torque_frames_tx"] == sent and self.state is not DeviceState.CLOSED:
            self.network.idle_period()
        return status

    def close(self) -> None:
        if self.state is DeviceState.CLOSED:
            return
        super().close()
        self.network.close()


def new_virtual_channel(prefix: str = "myoseek-wam") -> str:
    """A virtual-bus channel name no other rig in this process uses."""
    return f"{prefix}-{next(_channel_counter)}-{uuid.uuid4().hex[:8]}"


def make_wam_sim_rig(
    subject: str | Path = "default", seed: int = 0, clock: Any = None, **opts: Any
) -> Rig:
    """``--rig wam-sim``: the simulated rig driven through the CAN path in software.

    Builds ``hardware.sim.rig.make_sim_rig(subject, seed, clock, **rest)``, then replaces
    ``rig.robot`` by a :class:`WamSimRobot` whose puck network wraps the simulated robot.
    CAN-layer options: :data:`NETWORK_OPTIONS` (to :class:`PuckNetwork`; ``can_faults`` is its
    ``faults``) and :data:`DRIVER_OPTIONS` (to :class:`WamCan`); ``j2mp`` goes to the network and
    the driver, ``tool_offset_m`` to the simulated rig and the driver.
    ``rig.info["puck_network"]`` is the network (for fault injection)."""
    from hardware.sim.rig import make_sim_rig

    net_opts = {k: opts.pop(k) for k in NETWORK_OPTIONS if k in opts}
    if "can_faults" in net_opts:
        net_opts["faults"] = net_opts.pop("can_faults")
    drv_opts = {k: opts.pop(k) for k in DRIVER_OPTIONS if k in opts}
    if "tool_offset_m" in opts:
        drv_opts["tool_offset_m"] = opts["tool_offset_m"]
    j2mp = opts.pop("j2mp", None)
    rig = make_sim_rig(subject=subject, seed=seed, clock=clock, **opts)
    inner = rig.robot
    channel = new_virtual_channel()
    net_bus = can.Bus(interface="virtual", channel=channel, receive_own_messages=False)
    drv_bus = can.Bus(interface="virtual", channel=channel, receive_own_messages=False)
    try:
        network = PuckNetwork(net_bus, inner, j2mp=j2mp, **net_opts)
        robot = WamSimRobot(drv_bus, network, rate_hz=inner.rate_hz, j2mp=j2mp, **drv_opts)
    except (DeviceError, ValueError):
        net_bus.shutdown()
        drv_bus.shutdown()
        raise
    rig.robot = robot
    rig.name = "wam-sim"
    rig.info = dict(rig.info)
    rig.info.update({"can": {"interface": "virtual", "channel": channel}, "puck_network": network})
    return rig
