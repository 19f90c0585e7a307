"""The Delsys Trigno (its Control Utility's TCP command and EMG ports) as an EMG source.

Rig string: ``trigno=HOST`` with ``slots=a:b:c:d`` (sensor slot 1..16 per muscle, ``MUSCLES``
order; default 1:2:3:4), ``command_port`` (50040), ``emg_port`` (50043). Rig file::

    emg: {source: trigno, host: HOST, command_port: 50040, emg_port: 50043,
          slots: {lateral_deltoid: 1, anterior_deltoid: 2, biceps_brachii: 3, pectoralis_major: 4}}

The client (:mod:`hardware.trigno.client`) is imported only when a rig is built with it.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

from core.constants import MUSCLES, muscle_mismatch
from core.errors import DeviceError
from hardware.emg_sources import EmgBuildContext, EmgSourceSpec, register
from hardware.emg_sources.fields import RigFileError, as_int, as_text
from hardware.interfaces import EmgSource

TRIGNO_SLOTS = range(1, 17)


@dataclass(frozen=True)
class TrignoSpec:
    host: str
    slots: tuple[int, ...] = (1, 2, 3, 4)
    command_port: int = 50040
    emg_port: int = 50043


def _slots(values: Sequence[object], where: str) -> tuple[int, ...]:
    if len(values) != len(MUSCLES):
        raise RigFileError(
            f"{where} needs one Trigno slot per muscle ({len(MUSCLES)}: {', '.join(MUSCLES)}), "
            f"got {len(values)}"
        )
    slots = tuple(as_int(v, f"{where}[{m}]", 1, 16) for v, m in zip(values, MUSCLES, strict=True))
    if len(set(slots)) != len(slots):
        raise RigFileError(f"{where} must give each muscle its own sensor slot, got {slots}")
    return slots


def _settings(host: object, where: str, slots: Sequence[object] | None, command_port: object,
              emg_port: object) -> TrignoSpec:
    return TrignoSpec(
        host=as_text(host, where),
        slots=_slots(slots, "slots") if slots is not None else (1, 2, 3, 4),
        command_port=as_int(command_port, "command_port", 1, 65535) if command_port is not None else 50040,
        emg_port=as_int(emg_port, "emg_port", 1, 65535) if emg_port is not None else 50043,
    )


def from_string(value: str, opts: Mapping[str, str]) -> TrignoSpec:
    slots = opts["slots"].split(":") if "slots" in opts else None
    return _settings(value, "trigno", slots, opts.get("command_port"), opts.get("emg_port"))


def from_file(section: Mapping[str, Any]) -> TrignoSpec:
    slots_map = section.get("slots")
    if slots_map is None:
        slots: list[object] | None = None
    elif isinstance(slots_map, Mapping):
        mismatch = muscle_mismatch(slots_map)
        if mismatch:
            raise RigFileError(f"rig file: emg.slots must name each muscle of {list(MUSCLES)} once{mismatch}")
        slots = [slots_map[m] for m in MUSCLES]
    else:
        raise RigFileError(f"rig file: emg.slots must map muscle -> slot, got {slots_map!r}")
    return _settings(section.get("host", ""), "emg.host", slots, section.get("command_port"),
                     section.get("emg_port"))


def build(settings: TrignoSpec, ctx: EmgBuildContext) -> EmgSource:
    try:
        from hardware.trigno.client import TrignoClient
    except ImportError as exc:
        raise DeviceError(f"the Trigno client (hardware.trigno.client) cannot be imported: {exc}") from exc
    client: EmgSource = TrignoClient(
        settings.host,
        command_port=settings.command_port,
        emg_port=settings.emg_port,
        channels=settings.slots,
        expected_rate_hz=ctx.rate_hz,
    )
    return client


def describe(settings: TrignoSpec) -> dict[str, Any]:
    return {"source": "trigno", "host": settings.host, "slots": dict(zip(MUSCLES, settings.slots, strict=True))}


register(EmgSourceSpec("trigno", from_string, from_file, build, string_keys=("slots", "command_port", "emg_port"),
                       file_keys=("host", "command_port", "emg_port", "slots"), selector_help="Delsys Trigno host",
                       file_selector="host", describe=describe, description="Delsys Trigno over TCP"))
