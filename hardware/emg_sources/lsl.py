"""An amplifier publishing on Lab Streaming Layer as an EMG source.

Rig string: ``lsl=STREAM_NAME`` with ``lsl_type`` (default EMG) and ``lsl_channels``
(``:``-separated stream channel indices or labels, one per muscle in ``MUSCLES`` order). Rig file::

    emg: {source: lsl, stream: NAME, type: EMG, channels: [0, 1, 2, 3]}

The inlet (:mod:`hardware.lsl`, pylsl) is imported only when a rig is built with it.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

from core.constants import MUSCLES
from core.errors import DeviceError
from hardware.emg_sources import EmgBuildContext, EmgSourceSpec, register
from hardware.emg_sources.fields import RigFileError, as_text
from hardware.interfaces import EmgSource


@dataclass(frozen=True)
class LslSpec:
    name: str
    stream_type: str = "EMG"
    channels: tuple[int | str, ...] | None = None


def _channels(values: Sequence[object], where: str) -> tuple[int | str, ...]:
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


def _settings(name: object, where: str, stream_type: object, channels: Sequence[object] | None) -> LslSpec:
    return LslSpec(
        name=as_text(name, where),
        stream_type=as_text(stream_type, "lsl type") if stream_type is not None else "EMG",
        channels=_channels(channels, "lsl channels") if channels is not None else None,
    )


def from_string(value: str, opts: Mapping[str, str]) -> LslSpec:
    chans = opts["lsl_channels"].split(":") if "lsl_channels" in opts else None
    return _settings(value, "lsl", opts.get("lsl_type"), chans)


def from_file(section: Mapping[str, Any]) -> LslSpec:
    chans = section.get("channels")
    if chans is not None and (isinstance(chans, str) or not isinstance(chans, Sequence)):
        raise RigFileError(f"rig file: emg.channels must be a list, got {chans!r}")
    return _settings(section.get("stream", ""), "emg.stream", section.get("type"), chans)


def build(settings: LslSpec, ctx: EmgBuildContext) -> EmgSource:
    try:
        from hardware.lsl import LslEmgInlet
    except ImportError as exc:
        raise DeviceError(f"the LSL inlet (hardware.lsl) cannot be imported: {exc}") from exc
    inlet: EmgSource = LslEmgInlet(
        name=settings.name,
        stream_type=settings.stream_type,
        channels=settings.channels,
        expected_rate_hz=ctx.rate_hz,
    )
    return inlet


def describe(settings: LslSpec) -> dict[str, Any]:
    return {"source": "lsl", "stream": settings.name, "type": settings.stream_type}


register(EmgSourceSpec("lsl", from_string, from_file, build, string_keys=("lsl_type", "lsl_channels"),
                       file_keys=("stream", "type", "channels"), selector_help="Lab Streaming Layer stream name",
                       file_selector="stream", describe=describe, description="an amplifier on Lab Streaming Layer"))
