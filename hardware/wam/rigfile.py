"""Real rigs from a configuration string or a YAML rig file: the WAM on CAN plus an EMG source.

String form (``--rig``), comma-separated ``key=value`` after ``wam:``::

    wam:can=socketcan/can0,trigno=192.168.1.10,slots=1:2:3:4
    wam:can=pcan/PCAN_USBBUS1,lsl=MyAmplifierEMG

Keys: ``can=INTERFACE/CHANNEL`` (required; any python-can interface), ``bitrate`` (1000000,
the WAM bus rate; nothing else is accepted), ``trigno=HOST`` with ``slots=a:b:c:d`` (Trigno
sensor slot 1..16 per muscle, in ``MUSCLES`` order; default 1:2:3:4), ``command_port``,
``emg_port``, or ``lsl=STREAM_NAME`` with ``lsl_type`` (default EMG) and ``lsl_channels``
(``:``-separated indices or labels), or ``replay=PATH.npz`` with ``replay_loop`` (a recording
replayed as a device, :mod:`hardware.emg_sources.replay`); ``emg_rate_hz`` (2000);
``tool_offset_m`` (0.35).
Exactly one EMG source: ``trigno``, ``lsl`` or any other registered in :mod:`hardware.emg_sources`
(its name is the selector key; its module declares its further keys and its rig-file section).

A rig file (``*.yaml`` / ``*.yml``) says the same with names; see :data:`EXAMPLE_RIG_YAML`.
Muscles not listed under ``slots`` are refused: every measured muscle needs a sensor.

The Trigno client and the LSL inlet are imported only when a rig asks for them (the sources'
``build``).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from core.errors import DeviceError
from hardware import emg_sources
from hardware.emg_sources.fields import RigFileError, as_float, as_int, as_text
from hardware.emg_sources.lsl import LslSpec
from hardware.emg_sources.trigno import TRIGNO_SLOTS, TrignoSpec
from hardware.interfaces import EmgSource, Rig

__all__ = ["CanSpec", "EXAMPLE_RIG_YAML", "LslSpec", "RealRigSpec", "RigFileError", "TRIGNO_SLOTS",
           "TrignoSpec", "load_rig_file", "make_real_rig", "parse_real_rig_spec", "parse_rig_mapping",
           "parse_rig_string"]

WAM_BITRATE = 1_000_000

EXAMPLE_RIG_YAML = """\
# MyoSeek rig file: a Barrett WAM on CAN and a Delsys Trigno.
rig: wam
name: lab-wam-1
can:
  interface: socketcan     # any python-can interface: socketcan, pcan, kvaser, ...
  channel: can0
  bitrate: 1000000         # the WAM's bus runs at 1 Mbit/s
wam:
  tool_offset_m: 0.35      # 0.35 blank outer link, 0.36 libbarrett tool plate
  velocity_limits_m_s: [0.8, 1.5]   # tool speed warn / fault, written to the safety puck
  torque_limits_nm: [1.0, 1.5]      # motor torque warn / fault, written to the safety puck
emg:
  source: trigno           # or: lsl
  host: 192.168.1.10       # PC running the Trigno Control Utility
  command_port: 50040
  emg_port: 50043
  rate_hz: 2000
  slots:                   # Trigno sensor slot (1-16) on each muscle
    lateral_deltoid: 1
    anterior_deltoid: 2
    biceps_brachii: 3
    pectoralis_major: 4
# For an amplifier publishing on Lab Streaming Layer instead:
# emg:
#   source: lsl
#   stream: MyAmplifierEMG
#   type: EMG
#   channels: [0, 1, 2, 3]   # stream channel (index or label) per muscle, MUSCLES order
"""


@dataclass(frozen=True)
class CanSpec:
    interface: str
    channel: str
    bitrate: int = WAM_BITRATE


@dataclass(frozen=True)
class RealRigSpec:
    """A validated real rig: CAN bus, WAM settings and one EMG source (``emg_source`` names it in
    :mod:`hardware.emg_sources`; ``emg`` holds its settings, e.g. a :class:`TrignoSpec`)."""

    can: CanSpec
    emg: Any
    name: str = "wam"
    tool_offset_m: float = 0.35
    velocity_limits_m_s: tuple[float, float] = (0.8, 1.5)
    torque_limits_nm: tuple[float, float] = (1.0, 1.5)
    emg_rate_hz: float = 2000.0
    source: str = ""
    emg_source: str = ""


# --- validation helpers --------------------------------------------------------------------

_text = as_text
_int = as_int
_float = as_float


def _pair(value: object, where: str, hi: float) -> tuple[float, float]:
    if isinstance(value, str):
        value = value.split(":")
    if not isinstance(value, Sequence) or len(value) != 2:
        raise RigFileError(f"{where} must be a pair [warn, fault], got {value!r}")
    warn = _float(value[0], f"{where}[0] (warn)", 0.0, hi)
    fault = _float(value[1], f"{where}[1] (fault)", 0.0, hi)
    if not (0.0 < warn <= fault):
        raise RigFileError(f"{where} must satisfy 0 < warn <= fault, got [{warn}, {fault}]")
    return warn, fault


def _bitrate(value: object, where: str) -> int:
    rate = _int(value, where, 1, 10_000_000)
    if rate != WAM_BITRATE:
        raise RigFileError(
            f"{where}: the WAM's CAN bus runs at {WAM_BITRATE} bit/s; got {rate} "
            "(set the adapter, e.g. `ip link set can0 type can bitrate 1000000`)"
        )
    return rate


def _can_from_string(value: str, where: str) -> tuple[str, str]:
    interface, sep, channel = value.partition("/")
    if not sep or not interface.strip() or not channel.strip():
        raise RigFileError(
            f"{where} must be INTERFACE/CHANNEL (e.g. socketcan/can0, pcan/PCAN_USBBUS1), got {value!r}"
        )
    return interface.strip(), channel.strip()


# --- the string form -----------------------------------------------------------------------

def _string_keys() -> tuple[str, ...]:
    """The rig's keys with every registered EMG source's keys between them (source order)."""
    return ("can", "bitrate", *emg_sources.string_keys(), "emg_rate_hz", "tool_offset_m")


def parse_rig_string(spec: str) -> RealRigSpec:
    """Validate ``wam:key=value,...`` (see the module docstring)."""
    text = _text(spec, "rig string")
    head, sep, tail = text.partition(":")
    if head.strip().lower() != "wam" or not sep:
        raise RigFileError(f"a real rig string starts with 'wam:', got {spec!r}")
    opts: dict[str, str] = {}
    keys = _string_keys()
    for item in (s for s in tail.split(",") if s.strip()):
        key, eq, value = item.partition("=")
        key, value = key.strip(), value.strip()
        if not eq or not key or not value:
            raise RigFileError(f"rig option {item!r} must be KEY=VALUE; keys: {', '.join(keys)}")
        if key not in keys:
            raise RigFileError(f"unknown rig option {key!r}; accepted: {', '.join(keys)}")
        if key in opts:
            raise RigFileError(f"rig option {key!r} given twice")
        opts[key] = value
    if "can" not in opts:
        raise RigFileError("rig string needs can=INTERFACE/CHANNEL (e.g. can=socketcan/can0)")
    interface, channel = _can_from_string(opts["can"], "can")
    can_spec = CanSpec(interface, channel, _bitrate(opts.get("bitrate", WAM_BITRATE), "bitrate"))
    source_spec, emg = emg_sources.from_string_options(
        {k: v for k, v in opts.items() if k not in emg_sources.RIG_STRING_KEYS}
    )
    return RealRigSpec(
        can=can_spec,
        emg=emg,
        tool_offset_m=_float(opts.get("tool_offset_m", 0.35), "tool_offset_m", 0.0, 0.6),
        emg_rate_hz=_float(opts.get("emg_rate_hz", 2000.0), "emg_rate_hz", 1.0, 100_000.0),
        source=text,
        emg_source=source_spec.name,
    )


# --- the YAML form -------------------------------------------------------------------------


def _section(doc: Mapping[str, Any], key: str, required: bool = True) -> Mapping[str, Any]:
    value = doc.get(key)
    if value is None and not required:
        return {}
    if not isinstance(value, Mapping):
        raise RigFileError(f"rig file: '{key}' must be a mapping, got {value!r}")
    return value


def _no_unknown(section: Mapping[str, Any], where: str, allowed: Sequence[str]) -> None:
    unknown = sorted(set(section) - set(allowed))
    if unknown:
        raise RigFileError(f"rig file: unknown key(s) {unknown} in {where}; accepted: {list(allowed)}")


def parse_rig_mapping(doc: Mapping[str, Any], source: str = "<mapping>") -> RealRigSpec:
    """Validate a rig file's content (the YAML already parsed)."""
    if not isinstance(doc, Mapping):
        raise RigFileError(f"rig file {source}: the top level must be a mapping")
    _no_unknown(doc, "the top level", ("rig", "name", "can", "wam", "emg"))
    kind = doc.get("rig", "wam")
    if kind != "wam":
        raise RigFileError(f"rig file {source}: rig must be 'wam', got {kind!r}")
    can_s = _section(doc, "can")
    _no_unknown(can_s, "can", ("interface", "channel", "bitrate"))
    can_spec = CanSpec(
        interface=_text(can_s.get("interface"), "can.interface"),
        channel=_text(str(can_s.get("channel", "")), "can.channel"),
        bitrate=_bitrate(can_s.get("bitrate", WAM_BITRATE), "can.bitrate"),
    )
    wam_s = _section(doc, "wam", required=False)
    _no_unknown(wam_s, "wam", ("tool_offset_m", "velocity_limits_m_s", "torque_limits_nm"))
    emg_s = _section(doc, "emg")
    source_spec, emg = emg_sources.from_file_section(emg_s)
    return RealRigSpec(
        can=can_spec,
        emg=emg,
        name=_text(doc.get("name", "wam"), "name"),
        tool_offset_m=_float(wam_s.get("tool_offset_m", 0.35), "wam.tool_offset_m", 0.0, 0.6),
        velocity_limits_m_s=_pair(wam_s.get("velocity_limits_m_s", (0.8, 1.5)), "wam.velocity_limits_m_s", 5.0),
        torque_limits_nm=_pair(wam_s.get("torque_limits_nm", (1.0, 1.5)), "wam.torque_limits_nm", 10.0),
        emg_rate_hz=_float(emg_s.get("rate_hz", 2000.0), "emg.rate_hz", 1.0, 100_000.0),
        source=source,
        emg_source=source_spec.name,
    )


def load_rig_file(path: str | Path) -> RealRigSpec:
    """Read and validate a YAML rig file."""
    import yaml

    p = Path(path)
    try:
        text = p.read_text(encoding="utf-8")
    except OSError as exc:
        raise RigFileError(f"rig file {p}: cannot be read ({exc})") from exc
    try:
        doc = yaml.safe_load(text)
    except yaml.YAMLError as exc:
        raise RigFileError(f"rig file {p}: not valid YAML ({exc})") from exc
    return parse_rig_mapping(doc, str(p))


def parse_real_rig_spec(spec: str) -> RealRigSpec:
    """A ``wam:`` string or the path of a ``.yaml`` / ``.yml`` rig file."""
    text = _text(spec, "rig")
    if text.lower().endswith((".yaml", ".yml")):
        return load_rig_file(text)
    if text.lower().startswith("wam:"):
        return parse_rig_string(text)
    raise RigFileError(f"a real rig is 'wam:can=INTERFACE/CHANNEL,...' or a .yaml rig file, got {spec!r}")


# --- building ------------------------------------------------------------------------------


def _make_emg(spec: RealRigSpec) -> EmgSource:
    return emg_sources.build_source(
        emg_sources.get_source(spec.emg_source), spec.emg, emg_sources.EmgBuildContext(rate_hz=spec.emg_rate_hz)
    )


def make_real_rig(spec: str) -> Rig:
    """Build the real rig named by ``spec``: opens the CAN bus (python-can), creates the WAM
    driver and the EMG source. Nothing talks to the devices until ``configure()`` / ``start()``.
    Raises :class:`RigFileError` for a bad spec and :class:`DeviceError` when the CAN adapter
    cannot be opened or a driver module is missing."""
    import can

    from hardware.wam.can_driver import WamCan

    rs = parse_real_rig_spec(spec)
    try:
        bus = can.Bus(interface=rs.can.interface, channel=rs.can.channel, bitrate=rs.can.bitrate)
    except (can.CanError, OSError, ValueError, ImportError, NotImplementedError) as exc:
        raise DeviceError(
            f"cannot open CAN interface {rs.can.interface!r} channel {rs.can.channel!r} at "
            f"{rs.can.bitrate} bit/s: {exc}. Is the adapter plugged in and up "
            f"(socketcan: `ip link set {rs.can.channel} up type can bitrate {rs.can.bitrate}`)?"
        ) from exc
    try:
        robot = WamCan(
            bus,
            tool_offset_m=rs.tool_offset_m,
            velocity_limits_m_s=rs.velocity_limits_m_s,
            torque_limits_nm=rs.torque_limits_nm,
            own_bus=True,
        )
        emg = _make_emg(rs)
    except BaseException:
        bus.shutdown()
        raise
    info: dict[str, object] = {
        "spec": rs.source,
        "can": {"interface": rs.can.interface, "channel": rs.can.channel, "bitrate": rs.can.bitrate},
        "emg": emg_sources.get_source(rs.emg_source).describe(rs.emg),
        "tool_offset_m": rs.tool_offset_m,
    }
    # The tick's kinematics, gravity and display plane use the rig's own tool offset: the default
    # model (0.35 m) would misplace the handle point and the plane for any other tool.
    from core.geometry import DisplayPlane
    from hardware.wam.model import WamModel

    model = WamModel(tool_offset_m=rs.tool_offset_m)
    plane = DisplayPlane(center_w=model.ellipse_center_w())
    return Rig(name=rs.name, robot=robot, emg=emg, display=None, simulated=False, info=info,
               robot_model=model, display_plane=plane)
