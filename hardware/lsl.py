"""Lab Streaming Layer: an EMG inlet (:class:`EmgSource`) and a telemetry outlet.

* :class:`LslEmgInlet` takes EMG from any amplifier that publishes an LSL stream: it resolves the
  stream by name or type, checks its nominal rate against the configuration, and pulls whatever
  has arrived, non-blocking, into a preallocated buffer. A lost stream is a FAULT.
* :class:`LslTelemetryOutlet` publishes what the loop computes (activations, J, J_f, θ, θ̂, P,
  P_des) at the loop rate so LabRecorder can record it beside the raw streams.

``pylsl`` is imported on first use, not at import time, so that a process can point liblsl at its
own configuration (``LSLAPICFG`` or :func:`pylsl.set_config_filename`) before liblsl starts.
"""

from __future__ import annotations

import contextlib
import importlib
from collections.abc import Sequence
from types import ModuleType
from typing import Any

import numpy as np

from core.constants import MUSCLES
from core.errors import ConfigurationError, DeviceError
from core.telemetry import DEFAULT_LAYOUT, EXTRA_FIELD, TelemetryLayout
from hardware.interfaces import DeviceState, EmgSource, IoStatus


class LslParameterError(ConfigurationError, ValueError):
    """A Lab Streaming Layer parameter is out of range."""


def _pylsl() -> ModuleType:
    try:
        return importlib.import_module("pylsl")
    except Exception as exc:  # ImportError, or liblsl failing to load (OSError / RuntimeError)
        raise DeviceError(
            f"Lab Streaming Layer is unavailable (import pylsl failed: {exc})"
        ) from exc


class LslEmgInlet(EmgSource):
    """EMG from a Lab Streaming Layer stream.

    Parameters:
        name: stream name to resolve (e.g. the amplifier app's outlet name); None resolves by type.
        stream_type: stream type to resolve ("EMG"), also required to match when ``name`` is given
            (None: any type).
        channels: which stream channels feed the output columns, in output order: 0-based indices
            or channel labels from the stream description. None: all channels.
        expected_rate_hz: refuse a stream whose nominal rate differs (Hz, ±0.01). None accepts any
            regular rate.
        resolve_timeout_s: how long ``start()`` looks for the stream (s).
        buffer_s: how much liblsl buffers for us (s).
        max_chunk: samples pulled per call into the preallocated buffer.
        gap_threshold_s: a jump between consecutive time stamps larger than
            max(this, 10 sample periods) is counted in ``stats['gaps']`` (the sender lost samples).

    The inlet is opened with ``recover=False``: liblsl does not silently reconnect to a restarted
    sender (which would bridge a gap); a lost stream is a FAULT and needs ``stop()``/``start()``.

    ``read()`` returns float64 volts ``(n, n_channels)``; ``last_timestamps`` holds the LSL time
    stamps (s, sender clock) of the samples of the last read.
    """

    def __init__(
        self,
        name: str | None = None,
        stream_type: str | None = "EMG",
        channels: Sequence[int | str] | None = None,
        expected_rate_hz: float | None = None,
        resolve_timeout_s: float = 5.0,
        buffer_s: float = 2.0,
        max_chunk: int = 1024,
        gap_threshold_s: float = 0.02,
    ) -> None:
        if name is None and stream_type is None:
            raise LslParameterError("give a stream name or a stream_type to resolve by")
        for label, value in (("name", name), ("stream_type", stream_type)):
            if value is not None and (not isinstance(value, str) or not value):
                raise LslParameterError(f"{label} must be a non-empty str or None, got {value!r}")
        if expected_rate_hz is not None and not float(expected_rate_hz) > 0.0:
            raise LslParameterError(
                f"expected_rate_hz must be > 0 or None, got {expected_rate_hz!r}"
            )
        if not float(resolve_timeout_s) > 0.0:
            raise LslParameterError(f"resolve_timeout_s must be > 0 s, got {resolve_timeout_s!r}")
        if not float(buffer_s) > 0.0:
            raise LslParameterError(f"buffer_s must be > 0 s, got {buffer_s!r}")
        if isinstance(max_chunk, bool) or not isinstance(max_chunk, int) or max_chunk < 1:
            raise LslParameterError(f"max_chunk must be a positive int, got {max_chunk!r}")
        if channels is not None:
            if (
                isinstance(channels, (str, bytes))
                or not isinstance(channels, Sequence)
                or not channels
            ):
                raise LslParameterError(
                    f"channels must be None or a non-empty sequence of indices or labels, got {channels!r}"
                )
            self.n_channels = len(channels)
        self.name = name
        self.stream_type = stream_type
        self.requested_channels = None if channels is None else tuple(channels)
        self.expected_rate_hz = None if expected_rate_hz is None else float(expected_rate_hz)
        self.resolve_timeout_s = float(resolve_timeout_s)
        self.buffer_s = float(buffer_s)
        self.max_chunk = max_chunk
        self.gap_threshold_s = float(gap_threshold_s)
        if self.expected_rate_hz is not None:
            self.sample_rate_hz = self.expected_rate_hz
        self.state = DeviceState.UNCONFIGURED
        self.stats: dict[str, int] = {"rows": 0, "gaps": 0}
        self.stream_info: dict[str, Any] = {}
        self.last_timestamps = np.empty(0, dtype=np.float64)
        self._inlet: Any = None
        self._lost_error: type[BaseException] = RuntimeError
        self._buf = np.empty((0, 0))
        self._ts = np.empty(0)
        self._cols = np.empty(0, dtype=np.intp)
        self._last_ts: float | None = None
        self._fault: str | None = None
        self._empty = np.empty((0, self.n_channels), dtype=np.float64)

    def _describe(self) -> str:
        parts = []
        if self.name is not None:
            parts.append(f"name={self.name!r}")
        if self.stream_type is not None:
            parts.append(f"type={self.stream_type!r}")
        return ", ".join(parts)

    def start(self) -> None:
        """Resolve the stream, check it (numeric, regular rate, channels, rate match), subscribe."""
        if self.state in (DeviceState.ACTIVE, DeviceState.FAULT):
            raise DeviceError(f"LslEmgInlet.start(): already started (state {self.state.value})")
        if self.state == DeviceState.CLOSED:
            raise DeviceError("LslEmgInlet.start(): the inlet is closed")
        pylsl = _pylsl()
        if self.name is not None:
            found = pylsl.resolve_byprop(
                "name", self.name, minimum=1, timeout=self.resolve_timeout_s
            )
            if self.stream_type is not None:
                found = [s for s in found if s.type() == self.stream_type]
        else:
            found = pylsl.resolve_byprop(
                "type", self.stream_type, minimum=1, timeout=self.resolve_timeout_s
            )
        if not found:
            raise DeviceError(
                f"no Lab Streaming Layer stream with {self._describe()} found within "
                f"{self.resolve_timeout_s} s"
            )
        info = found[0]
        if info.channel_format() == pylsl.cf_string:
            raise DeviceError(f"LSL stream {info.name()!r} carries strings, not EMG samples")
        rate_hz = float(info.nominal_srate())
        if not rate_hz > 0.0:
            raise DeviceError(
                f"LSL stream {info.name()!r} has an irregular rate (nominal_srate {rate_hz}); "
                f"EMG needs a regular rate"
            )
        if self.expected_rate_hz is not None and abs(rate_hz - self.expected_rate_hz) > 0.01:
            raise DeviceError(
                f"LSL stream {info.name()!r} runs at {rate_hz:.3f} Hz but expected_rate_hz is "
                f"{self.expected_rate_hz:.3f} Hz"
            )
        inlet = pylsl.StreamInlet(
            info, max_buflen=max(1, int(np.ceil(self.buffer_s))), recover=False
        )
        try:
            full = inlet.info(timeout=self.resolve_timeout_s)
            n_stream = int(full.channel_count())
            labels = full.get_channel_labels() or []
            cols = self._resolve_channels(n_stream, labels, full.name())
            inlet.open_stream(timeout=self.resolve_timeout_s)
        except DeviceError:
            raise
        except Exception as exc:
            raise DeviceError(f"cannot open LSL stream {info.name()!r}: {exc}") from exc
        self.stream_info = {
            "name": full.name(),
            "type": full.type(),
            "source_id": full.source_id(),
            "hostname": full.hostname(),
            "channel_count": n_stream,
            "labels": labels,
            "nominal_srate": rate_hz,
        }
        self._lost_error = pylsl.util.LostError
        self._inlet = inlet
        self._cols = np.asarray(cols, dtype=np.intp)
        self.n_channels = len(cols)
        self._empty = np.empty((0, self.n_channels), dtype=np.float64)
        self._buf = np.empty((self.max_chunk, n_stream), dtype=inlet.np_dtype)
        self.sample_rate_hz = rate_hz
        self.stats = {"rows": 0, "gaps": 0}
        self._last_ts = None
        self._fault = None
        self.state = DeviceState.ACTIVE

    def _resolve_channels(self, n_stream: int, labels: list[Any], stream: str) -> list[int]:
        if self.requested_channels is None:
            return list(range(n_stream))
        cols: list[int] = []
        for ch in self.requested_channels:
            if isinstance(ch, str):
                if ch not in labels:
                    raise DeviceError(
                        f"LSL stream {stream!r} has no channel labelled {ch!r}; labels: {labels}"
                    )
                cols.append(labels.index(ch))
            elif isinstance(ch, int) and not isinstance(ch, bool) and 0 <= ch < n_stream:
                cols.append(ch)
            else:
                raise DeviceError(
                    f"channels: {ch!r} is not a channel of LSL stream {stream!r} "
                    f"(0-based index < {n_stream} or a label)"
                )
        return cols

    def stop(self) -> None:
        """Unsubscribe and drop the inlet."""
        if self._inlet is not None:
            # The outlet may be gone already; there is nothing to undo then.
            with contextlib.suppress(Exception):
                self._inlet.close_stream()
            self._inlet = None
        if self.state != DeviceState.CLOSED:
            self.state = DeviceState.UNCONFIGURED

    def close(self) -> None:
        self.stop()
        self.state = DeviceState.CLOSED

    def fault_reason(self) -> str | None:
        return self._fault

    def read(self, max_samples: int | None = None) -> tuple[IoStatus, np.ndarray]:
        """Samples that have arrived (non-blocking), ``(n, n_channels)`` float64.

        FAULT once the stream is lost (liblsl LostError); ERROR with no samples when not started.
        ``max_samples`` None: everything available; negative counts as 0 (never raises).
        """
        if self.state == DeviceState.FAULT:
            return IoStatus.FAULT, self._empty
        inlet = self._inlet
        if inlet is None or self.state != DeviceState.ACTIVE:
            return IoStatus.ERROR, self._empty
        limit = max(int(max_samples), 0) if max_samples is not None else 1 << 62
        parts: list[np.ndarray] = []
        stamps: list[np.ndarray] = []
        got = 0
        while got < limit:
            want = min(self.max_chunk, limit - got)
            try:
                _, ts = inlet.pull_chunk(timeout=0.0, max_samples=want, dest_obj=self._buf)
            except self._lost_error:
                self._fault = f"LSL stream {self.stream_info.get('name')!r} was lost"
                self.state = DeviceState.FAULT
                break
            n = len(ts)
            if n == 0:
                break
            parts.append(self._buf[:n][:, self._cols].astype(np.float64))
            stamps.append(np.asarray(ts, dtype=np.float64))
            got += n
            if n < want:
                break
        if not parts:
            return (IoStatus.FAULT if self._fault else IoStatus.OK), self._empty
        out = parts[0] if len(parts) == 1 else np.concatenate(parts)
        ts_all = stamps[0] if len(stamps) == 1 else np.concatenate(stamps)
        self._count_gaps(ts_all)
        self.last_timestamps = ts_all
        self.stats["rows"] += len(out)
        return (IoStatus.FAULT if self._fault else IoStatus.OK), out

    def _count_gaps(self, ts: np.ndarray) -> None:
        limit_s = max(self.gap_threshold_s, 10.0 / self.sample_rate_hz)
        ts_full = ts if self._last_ts is None else np.concatenate(([self._last_ts], ts))
        if len(ts_full) > 1:
            self.stats["gaps"] += int(np.count_nonzero(np.diff(ts_full) > limit_s))
        self._last_ts = float(ts[-1])


#: Telemetry channels published by :class:`LslTelemetryOutlet`: (label, unit, row field, index).
TELEMETRY_CHANNELS: tuple[tuple[str, str, str, int], ...] = (
    *((f"act_{m}", "a.u.", "act_v", i) for i, m in enumerate(MUSCLES)),
    ("J", "a.u.", "J", 0),
    ("J_f", "a.u.", "J_f", 0),
    ("theta", "rad", "theta_rad", 0),
    ("theta_hat", "rad", "theta_hat_rad", 0),
    ("p_u", "m", "p_m", 0),
    ("p_v", "m", "p_m", 1),
    ("p_des_u", "m", "p_des_m", 0),
    ("p_des_v", "m", "p_des_m", 1),
)


def telemetry_channels(layout: TelemetryLayout = DEFAULT_LAYOUT) -> tuple[tuple[str, str, str, int], ...]:
    """The published channels for rows of ``layout``: :data:`TELEMETRY_CHANNELS`, then one
    ``obj_extraN`` channel per objective extra-output slot (the running objective's outputs beyond
    J, J_f in declared order; NaN when a slot is unused)."""
    extra = tuple((f"obj_extra{i + 1}", "a.u.", EXTRA_FIELD, i) for i in range(layout.extra_slots))
    return TELEMETRY_CHANNELS + extra


def telemetry_columns(layout: TelemetryLayout = DEFAULT_LAYOUT) -> np.ndarray:
    """Indices into a telemetry row of ``layout`` (``core.telemetry``) of the published channels."""
    f = layout.fields
    return np.asarray([f[field].start + i for _, _, field, i in telemetry_channels(layout)], dtype=np.intp)


class LslTelemetryOutlet:
    """Publishes the loop's telemetry on LSL: 12 float64 channels at ``rate_hz`` (plus one per
    objective extra-output slot of ``layout``).

    Channels (labels, units and the muscle order in the stream description):
    activations of the 4 muscles (``MUSCLES`` order; volts, or fraction of MVC once normalised),
    J, J_f, θ, θ̂ (rad), P (u, v) and P_des (u, v) in the display plane (m).

    ``push_rows(rows)`` takes telemetry rows ``(n, ROW_WIDTH)`` as the tick writes them;
    ``push(values)`` takes ``(n, 12)`` already in channel order.
    """

    def __init__(
        self,
        name: str = "MyoSeek",
        source_id: str = "myoseek-telemetry",
        rate_hz: float = 2000.0,
        stream_type: str = "MyoSeekTelemetry",
        chunk_size: int = 0,
        layout: TelemetryLayout = DEFAULT_LAYOUT,
    ) -> None:
        if not isinstance(name, str) or not name:
            raise LslParameterError(f"name must be a non-empty str, got {name!r}")
        if not isinstance(source_id, str) or not source_id:
            raise LslParameterError(f"source_id must be a non-empty str, got {source_id!r}")
        if not float(rate_hz) > 0.0:
            raise LslParameterError(f"rate_hz must be > 0 Hz, got {rate_hz!r}")
        pylsl = _pylsl()
        self.name = name
        self.rate_hz = float(rate_hz)
        channels_spec = telemetry_channels(layout)
        self.n_channels = len(channels_spec)
        self.labels = tuple(label for label, *_ in channels_spec)
        info = pylsl.StreamInfo(
            name, stream_type, self.n_channels, self.rate_hz, pylsl.cf_double64, source_id
        )
        desc = info.desc()
        desc.append_child_value("manufacturer", "MyoSeek")
        desc.append_child_value("muscles", ",".join(MUSCLES))
        channels = desc.append_child("channels")
        for label, unit, field, idx in channels_spec:
            ch = channels.append_child("channel")
            ch.append_child_value("label", label)
            ch.append_child_value("unit", unit)
            ch.append_child_value("field", f"{field}[{idx}]")
        self._outlet: Any = pylsl.StreamOutlet(info, chunk_size=chunk_size)
        self._cols = telemetry_columns(layout)
        self.rows_pushed = 0

    def push(self, values: np.ndarray, timestamp: float = 0.0) -> None:
        """Push ``(n, 12)`` values in channel order. ``timestamp``: LSL clock of the last sample
        (0: now)."""
        arr = np.asarray(values, dtype=np.float64)
        if arr.ndim == 1:
            arr = arr[None, :]
        if arr.ndim != 2 or arr.shape[1] != self.n_channels:
            raise LslParameterError(
                f"values must have shape (n, {self.n_channels}), got {np.shape(values)}"
            )
        if len(arr) == 0:
            return
        self._outlet.push_chunk(np.ascontiguousarray(arr), timestamp)
        self.rows_pushed += len(arr)

    def push_rows(self, rows: np.ndarray, timestamp: float = 0.0) -> None:
        """Push telemetry rows ``(n, ROW_WIDTH)`` (or one row); publishes the channel columns."""
        arr = np.asarray(rows, dtype=np.float64)
        if arr.ndim == 1:
            arr = arr[None, :]
        if arr.ndim != 2 or arr.shape[1] <= int(self._cols.max()):
            raise LslParameterError(
                f"rows must be telemetry rows (n, ROW_WIDTH), got shape {np.shape(rows)}"
            )
        self.push(arr[:, self._cols], timestamp)

    def have_consumers(self) -> bool:
        return bool(self._outlet.have_consumers())

    def close(self) -> None:
        """Destroy the outlet (inlets see the stream as lost)."""
        self._outlet = None
