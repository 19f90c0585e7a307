"""Real rigs from a configuration string or a YAML rig file: the WAM on CAN plus an EMG source.

String form (``--rig``), comma-separated ``key=value`` after ``wam:``::

    wam:can=socketcan/can0,trigno=192.168.1.10,slots=1:2:3:4
    wam:can=pcan/PCAN_USBBUS1,lsl=MyAmplifierEMG

Keys: ``can=INTERFACE/CHANNEL`` (required; any python-can interface), ``bitrate`` (1000000,
the WAM bus rate; nothing else is accepted), ``trigno=HOST`` with ``slots=a:b:c:d`` (Trigno
sensor slot 1..16 per muscle, in ``MUSCLES`` order; default 1:2:3:4), ``command_port``,
``emg_port``, or ``lsl=STREAM_NAME`` with ``lsl_type`` (default EMG) and ``lsl_channels``
(``:``-separated indices or labels); ``emg_rate_hz`` (2000); ``tool_offset_m`` (0.35).
Exactly one of ``trigno`` and ``lsl``.

A rig file (``*.yaml`` / ``*.yml``) says the same with names; see :data:`EXAMPLE_RIG_YAML`.
Muscles not listed under ``slots`` are refused: every measured muscle needs a sensor.

The Trigno client and the LSL inlet are imported only when a rig asks for them.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from core.constants import MUSCLES, muscle_mismatch
from core.errors import ConfigurationError, DeviceError
from hardware.interfaces import EmgSource, Rig

WAM_BITRATE = 1_000_000
TRIGNO_SLOTS = range(1, 17)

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


class RigFileError(ConfigurationError, ValueError):
    """A real-rig string or rig file is not valid; the message names the field."""


@dataclass(frozen=True)
class CanSpec:
    interface: str
    channel: str
    bitrate: int = WAM_BITRATE


@dataclass(frozen=True)
class TrignoSpec:
    host: str
    slots: tuple[int, ...] = (1, 2, 3, 4)
    command_port: int = 50040
    emg_port: int = 50043


@dataclass(frozen=True)
class LslSpec:
    name: str
    stream_type: str = "EMG"
    channels: tuple[int | str, ...] | None = None


@dataclass(frozen=True)
class RealRigSpec:
    """A validated real rig: CAN bus, WAM settings and one EMG source."""

    can: CanSpec
    emg: TrignoSpec | LslSpec
    name: str = "wam"
    tool_offset_m: float = 0.35
    velocity_limits_m_s: tuple[float, float] = (0.8, 1.5)
    torque_limits_nm: tuple[float, float] = (1.0, 1.5)
    emg_rate_hz: float = 2000.0
    source: str = ""


# --- validation helpers --------------------------------------------------------------------


def _text(value: object, where: str) -> str:
    if not isinstance(value, str) or not value.strip():
        raise RigFileError(f"{where} must be a non-empty string, got {value!r}")
    return value.strip()


def _int(value: object, where: str, lo: int, hi: int) -> int:
    problem = RigFileError(f"{where} must be an integer in {lo}..{hi}, got {value!r}")
    if isinstance(value, bool):
        raise problem
    if isinstance(value, int):
        iv = value
    else:
        try:
            iv = int(str(value).strip())
        except ValueError:
            raise problem from None
    if not (lo <= iv <= hi):
        raise problem
    return iv


def _float(value: object, where: str, lo: float, hi: float) -> float:
    try:
        fv = float(value)  # type: ignore[arg-type]
    except (TypeError, ValueError):
        raise RigFileError(f"{where} must be a number in [{lo}, {hi}], got {value!r}") from None
    if isinstance(value, bool) or not (math.isfinite(fv) and lo <= fv <= hi):
        raise RigFileError(f"{where} must be a number in [{lo}, {hi}], got {value!r}")
    return fv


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


def _slots(values: Sequence[object], where: str) -> tuple[int, ...]:
    if len(values) != len(MUSCLES):
        raise RigFileError(
            f"{where} needs one Trigno slot per muscle ({len(MUSCLES)}: {', '.join(MUSCLES)}), "
            f"got {len(values)}"
        )
    slots = tuple(_int(v, f"{where}[{m}]", 1, 16) for v, m in zip(values, MUSCLES, strict=True))
    if len(set(slots)) != len(slots):
        raise RigFileError(f"{where} must give each muscle its own sensor slot, got {slots}")
    return slots


def _lsl_channels(values: Sequence[object], where: str) -> tuple[int | str, ...]:
    if len(values) != len(MUSCLES):
        raise RigFileError(
            f"{where} needs one stream channel per muscle ({len(MUSCLES)}), got {len(values)}"
        )
    out: list[int | str] = []
    for v in values:
        if isinstance(v, int) and not isinstance(v, bool) and v >= 0:
            out.append(v)
        elif isinstance(v, str) and v.strip():
            s = v.strip()
            out.append(int(s) if s.isdigit() else s)
        else:
            raise RigFileError(f"{where} entries must be channel indices >= 0 or labels, got {v!r}")
    return tuple(out)


# --- the string form -----------------------------------------------------------------------

_STRING_KEYS = (
    "can",
    "bitrate",
    "trigno",
    "slots",
    "command_port",
    "emg_port",
    "lsl",
    "lsl_type",
    "lsl_channels",
    "emg_rate_hz",
    "tool_offset_m",
)


def parse_rig_string(spec: str) -> RealRigSpec:
    """Validate ``wam:key=value,...`` (see the module docstring)."""
    text = _text(spec, "rig string")
    head, sep, tail = text.partition(":")
    if head.strip().lower() != "wam" or not sep:
        raise RigFileError(f"a real rig string starts with 'wam:', got {spec!r}")
    opts: dict[str, str] = {}
    for item in (s for s in tail.split(",") if s.strip()):
        key, eq, value = item.partition("=")
        key, value = key.strip(), value.strip()
        if not eq or not key or not value:
            raise RigFileError(f"rig option {item!r} must be KEY=VALUE; keys: {', '.join(_STRING_KEYS)}")
        if key not in _STRING_KEYS:
            raise RigFileError(f"unknown rig option {key!r}; accepted: {', '.join(_STRING_KEYS)}")
        if key in opts:
            raise RigFileError(f"rig option {key!r} given twice")
        opts[key] = value
    if "can" not in opts:
        raise RigFileError("rig string needs can=INTERFACE/CHANNEL (e.g. can=socketcan/can0)")
    interface, channel = _can_from_string(opts["can"], "can")
    can_spec = CanSpec(interface, channel, _bitrate(opts.get("bitrate", WAM_BITRATE), "bitrate"))
    emg = _emg_choice(
        trigno=opts.get("trigno"),
        lsl=opts.get("lsl"),
        where=("trigno", "lsl"),
        slots=opts["slots"].split(":") if "slots" in opts else None,
        command_port=opts.get("command_port"),
        emg_port=opts.get("emg_port"),
        lsl_type=opts.get("lsl_type"),
        lsl_channels=opts["lsl_channels"].split(":") if "lsl_channels" in opts else None,
    )
    if isinstance(emg, LslSpec) and any(k in opts for k in ("slots", "command_port", "emg_port")):
        raise RigFileError("slots / command_port / emg_port belong to trigno=, not lsl=")
    if isinstance(emg, TrignoSpec) and any(k in opts for k in ("lsl_type", "lsl_channels")):
        raise RigFileError("lsl_type / lsl_channels belong to lsl=, not trigno=")
    return RealRigSpec(
        can=can_spec,
        emg=emg,
        tool_offset_m=_float(opts.get("tool_offset_m", 0.35), "tool_offset_m", 0.0, 0.6),
        emg_rate_hz=_float(opts.get("emg_rate_hz", 2000.0), "emg_rate_hz", 1.0, 100_000.0),
        source=text,
    )


def _emg_choice(
    *,
    trigno: object,
    lsl: object,
    where: tuple[str, str],
    slots: Sequence[object] | None,
    command_port: object,
    emg_port: object,
    lsl_type: object,
    lsl_channels: Sequence[object] | None,
) -> TrignoSpec | LslSpec:
    if (trigno is None) == (lsl is None):
        raise RigFileError(
            f"give exactly one EMG source: {where[0]} (Delsys Trigno host) or {where[1]} "
            "(Lab Streaming Layer stream name)"
        )
    if trigno is not None:
        return TrignoSpec(
            host=_text(trigno, where[0]),
            slots=_slots(slots, "slots") if slots is not None else (1, 2, 3, 4),
            command_port=_int(command_port, "command_port", 1, 65535) if command_port is not None else 50040,
            emg_port=_int(emg_port, "emg_port", 1, 65535) if emg_port is not None else 50043,
        )
    return LslSpec(
        name=_text(lsl, where[1]),
        stream_type=_text(lsl_type, "lsl type") if lsl_type is not None else "EMG",
        channels=_lsl_channels(lsl_channels, "lsl channels") if lsl_channels is not None else None,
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
    source_kind = emg_s.get("source")
    if source_kind == "trigno":
        _no_unknown(emg_s, "emg", ("source", "host", "command_port", "emg_port", "slots", "rate_hz"))
        slots_map = emg_s.get("slots")
        if slots_map is None:
            slots: list[object] | None = None
        elif isinstance(slots_map, Mapping):
            mismatch = muscle_mismatch(slots_map)
            if mismatch:
                raise RigFileError(f"rig file: emg.slots must name each muscle of {list(MUSCLES)} once{mismatch}")
            slots = [slots_map[m] for m in MUSCLES]
        else:
            raise RigFileError(f"rig file: emg.slots must map muscle -> slot, got {slots_map!r}")
        emg: TrignoSpec | LslSpec = _emg_choice(
            trigno=emg_s.get("host", ""),
            lsl=None,
            where=("emg.host", "emg.stream"),
            slots=slots,
            command_port=emg_s.get("command_port"),
            emg_port=emg_s.get("emg_port"),
            lsl_type=None,
            lsl_channels=None,
        )
    elif source_kind == "lsl":
        _no_unknown(emg_s, "emg", ("source", "stream", "type", "channels", "rate_hz"))
        chans = emg_s.get("channels")
        if chans is not None and (isinstance(chans, str) or not isinstance(chans, Sequence)):
            raise RigFileError(f"rig file: emg.channels must be a list, got {chans!r}")
        emg = _emg_choice(
            trigno=None,
            lsl=emg_s.get("stream", ""),
            where=("emg.host", "emg.stream"),
            slots=None,
            command_port=None,
            emg_port=None,
            lsl_type=emg_s.get("type"),
            lsl_channels=chans,
        )
    else:
        raise RigFileError(f"rig file: emg.source must be 'trigno' or 'lsl', got {source_kind!r}")
    return RealRigSpec(
        can=can_spec,
        emg=emg,
        name=_text(doc.get("name", "wam"), "name"),
        tool_offset_m=_float(wam_s.get("tool_offset_m", 0.35), "wam.tool_offset_m", 0.0, 0.6),
        velocity_limits_m_s=_pair(wam_s.get("velocity_limits_m_s", (0.8, 1.5)), "wam.velocity_limits_m_s", 5.0),
        torque_limits_nm=_pair(wam_s.get("torque_limits_nm", (1.0, 1.5)), "wam.torque_limits_nm", 10.0),
        emg_rate_hz=_float(emg_s.get("rate_hz", 2000.0), "emg.rate_hz", 1.0, 100_000.0),
        source=source,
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
    emg = spec.emg
    if isinstance(emg, TrignoSpec):
        try:
            from hardware.trigno.client import TrignoClient
        except ImportError as exc:
            raise DeviceError(f"the Trigno client (hardware.trigno.client) cannot be imported: {exc}") from exc
        client: EmgSource = TrignoClient(
            emg.host,
            command_port=emg.command_port,
            emg_port=emg.emg_port,
            channels=emg.slots,
            expected_rate_hz=spec.emg_rate_hz,
        )
        return client
    try:
        from hardware.lsl import LslEmgInlet
    except ImportError as exc:
        raise DeviceError(f"the LSL inlet (hardware.lsl) cannot be imported: {exc}") from exc
    inlet: EmgSource = LslEmgInlet(
        name=emg.name,
        stream_type=emg.stream_type,
        channels=emg.channels,
        expected_rate_hz=spec.emg_rate_hz,
    )
    return inlet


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
        "emg": (
            {"source": "trigno", "host": rs.emg.host, "slots": dict(zip(MUSCLES, rs.emg.slots, strict=True))}
            if isinstance(rs.emg, TrignoSpec)
            else {"source": "lsl", "stream": rs.emg.name, "type": rs.emg.stream_type}
        ),
        "tool_offset_m": rs.tool_offset_m,
    }
    return Rig(name=rs.name, robot=robot, emg=emg, display=None, simulated=False, info=info)
