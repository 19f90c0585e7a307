"""A recording replayed as an EMG device: the whole loop on known EMG without electrodes.

Rig string: ``replay=PATH.npz`` with ``replay_loop`` (``true`` default, ``false``). Rig file::

    emg: {source: replay, path: recording.npz, loop: true, rate_hz: 2000}

The npz holds ``emg_v`` (volts, shape ``(n_samples, 4)``, one column per muscle in ``MUSCLES``
order) and ``fs_hz`` — the format ``myoseek trigno-sim --source`` reads. ``fs_hz`` must equal the
rig's EMG rate (``emg_rate_hz`` / ``emg.rate_hz``): the replay is not resampled.

Samples are released by the rig's clock like a device's: at ``start()`` the first is due, then
one every ``1/fs_hz`` s (a virtual clock in simulation; wall time on a real rig). With
``loop: false`` the source reports an error once the recording has run out (no more EMG, as when
an amplifier stops), so a trial on it goes safe instead of seeking on nothing.

Uses: ``sim:replay=PATH`` drives the simulated arm and subject with a recorded EMG (the subject
moves, the tick processes the recording); ``wam:can=…,replay=PATH`` exercises the real WAM's
loop without an amplifier.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from core.constants import MUSCLES
from hardware.emg_sources import EmgBuildContext, EmgSourceSpec, register
from hardware.emg_sources.fields import RigFileError, as_text
from hardware.interfaces import DeviceState, EmgSource, IoStatus


@dataclass(frozen=True)
class ReplaySpec:
    path: str
    loop: bool = True


def _bool(value: object, where: str) -> bool:
    if isinstance(value, bool):
        return value
    if isinstance(value, str) and value.strip().lower() in ("true", "false", "yes", "no", "1", "0"):
        return value.strip().lower() in ("true", "yes", "1")
    raise RigFileError(f"{where} must be true or false, got {value!r}")


def _settings(path: object, where: str, loop: object, loop_where: str) -> ReplaySpec:
    p = as_text(path, where)
    if not p.lower().endswith(".npz"):
        raise RigFileError(f"{where} must be a .npz recording (emg_v, fs_hz), got {p!r}")
    if not Path(p).is_file():
        raise RigFileError(f"{where}: no such file {p!r}")
    return ReplaySpec(p, True if loop is None else _bool(loop, loop_where))


def from_string(value: str, opts: Mapping[str, str]) -> ReplaySpec:
    return _settings(value, "replay", opts.get("replay_loop"), "replay_loop")


def from_file(section: Mapping[str, Any]) -> ReplaySpec:
    return _settings(section.get("path", ""), "emg.path", section.get("loop"), "emg.loop")


class ReplayEmg(EmgSource):
    """``emg_v`` (n, 4) at ``fs_hz`` released by ``now()`` (see the module docstring)."""

    def __init__(self, emg_v: np.ndarray, fs_hz: float, now: Callable[[], float], loop: bool = True) -> None:
        self._x = np.ascontiguousarray(emg_v, dtype=np.float64)
        self.n_channels = int(self._x.shape[1])
        self.sample_rate_hz = float(fs_hz)
        self._now = now
        self.loop = loop
        self._t0 = 0.0
        self._k = 0
        self._empty = np.zeros((0, self.n_channels))
        self._reason: str | None = None
        self.state = DeviceState.UNCONFIGURED

    def start(self) -> None:
        self._t0 = self._now()
        self._k = 0
        self._reason = None
        self.state = DeviceState.ACTIVE

    def stop(self) -> None:
        if self.state is DeviceState.ACTIVE:
            self.state = DeviceState.INACTIVE

    def read(self, max_samples: int | None = None) -> tuple[IoStatus, np.ndarray]:
        if self.state is not DeviceState.ACTIVE:
            return IoStatus.ERROR, self._empty
        due = int(math.floor((self._now() - self._t0) * self.sample_rate_hz + 1e-6)) + 1
        n = due - self._k
        if max_samples is not None:
            n = min(n, max(int(max_samples), 0))
        if n <= 0:
            return IoStatus.OK, self._empty
        total = self._x.shape[0]
        if not self.loop and self._k + n > total:
            n = total - self._k
            if n <= 0:
                self._reason = f"the replayed recording ended after {total} samples"
                return IoStatus.ERROR, self._empty
        idx = np.arange(self._k, self._k + n) % total
        self._k += n
        return IoStatus.OK, self._x[idx]

    def fault_reason(self) -> str | None:
        return self._reason


def load_recording(path: str, where: str = "replay") -> tuple[np.ndarray, float]:
    """``(emg_v (n, 4), fs_hz)`` from the npz; errors name ``where``."""
    try:
        with np.load(path) as data:
            missing = [k for k in ("emg_v", "fs_hz") if k not in data.files]
            if missing:
                raise RigFileError(f"{where} {path!r} lacks {missing}; it needs 'emg_v' (volts) and 'fs_hz'")
            emg = np.asarray(data["emg_v"], dtype=np.float64)
            fs = float(data["fs_hz"])
    except (OSError, ValueError) as exc:
        if isinstance(exc, RigFileError):
            raise
        raise RigFileError(f"{where} {path!r} cannot be read as an npz ({exc})") from exc
    if emg.ndim != 2 or emg.shape[1] != len(MUSCLES) or emg.shape[0] < 1:
        raise RigFileError(f"{where} {path!r}: emg_v must have shape (n_samples, {len(MUSCLES)}) "
                           f"(muscles {', '.join(MUSCLES)}), got {emg.shape}")
    if not np.all(np.isfinite(emg)):
        raise RigFileError(f"{where} {path!r}: emg_v must be finite")
    if not (math.isfinite(fs) and fs > 0):
        raise RigFileError(f"{where} {path!r}: fs_hz must be > 0, got {fs}")
    return emg, fs


def build(settings: ReplaySpec, ctx: EmgBuildContext) -> EmgSource:
    emg, fs = load_recording(settings.path)
    if abs(fs - ctx.rate_hz) > 1e-9 * ctx.rate_hz:
        raise RigFileError(f"replay {settings.path!r} is sampled at {fs:g} Hz but the rig's EMG rate is "
                           f"{ctx.rate_hz:g} Hz; set the rig's emg_rate_hz to {fs:g} (it is not resampled)")
    now = ctx.clock.now if ctx.clock is not None else time.monotonic
    return ReplayEmg(emg, fs, now, settings.loop)


def describe(settings: ReplaySpec) -> dict[str, Any]:
    return {"source": "replay", "path": settings.path, "loop": settings.loop}


register(EmgSourceSpec("replay", from_string, from_file, build, string_keys=("replay_loop",),
                       file_keys=("path", "loop"), selector_help="a .npz recording replayed",
                       file_selector="path", describe=describe, description="a recording replayed as a device"))
