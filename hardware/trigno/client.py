"""Delsys Trigno EMG client over TCP (Trigno Control Utility), an :class:`EmgSource`.

``TrignoClient.start()`` talks to the command port (reads the banner first, configures, checks the
sensors, computes the rate and refuses a mismatch), connects the EMG data port and sends START. A
background thread reads the data socket, decodes whole 64-byte rows (partial TCP reads are held
back until the row is complete) and fills a bounded buffer; ``read()`` hands out what has arrived,
without blocking, in volts.

Faults, never silently bridged:

* ``STOPPED`` from the server, a closed socket or a socket error -> ``state`` FAULT; ``read()``
  returns :attr:`IoStatus.FAULT` (with any samples that did arrive before it) and
  :meth:`fault_reason` says why. Bytes of an incomplete row at that moment are discarded and
  counted (``stats['partial_bytes_discarded']``).
* The bounded buffer overflowing (``read()`` not called often enough) drops the oldest rows,
  counts one gap (``stats['gaps']``, ``stats['dropped_rows']``) and makes the next ``read()`` return
  :attr:`IoStatus.ERROR` with the samples after the gap, so the consumer knows the data is not
  contiguous.
"""

from __future__ import annotations

import contextlib
import selectors
import socket
import threading
import time
from collections import deque
from collections.abc import Sequence
from types import TracebackType

import numpy as np

from core.errors import DeviceError
from hardware.interfaces import DeviceState, EmgSource, IoStatus
from hardware.trigno import protocol as P


class RowDecoder:
    """Turns an arbitrarily fragmented byte stream into whole rows of float32 little-endian values.

    ``feed(data)`` returns the rows completed by ``data`` as an ``(n, n_channels)`` float32 array
    (native byte order, volts); the bytes of an unfinished row stay buffered for the next call.
    """

    def __init__(self, n_channels: int = P.EMG_CHANNELS) -> None:
        if isinstance(n_channels, bool) or not isinstance(n_channels, int) or n_channels < 1:
            raise P.TrignoParameterError(f"n_channels must be a positive int, got {n_channels!r}")
        self.n_channels = n_channels
        self.row_bytes = n_channels * P.BYTES_PER_VALUE
        self._dtype = np.dtype(P.DATA_DTYPE)
        self._partial = bytearray(self.row_bytes)
        self._n_partial = 0
        self._empty = np.empty((0, n_channels), dtype=np.float32)
        self._empty.flags.writeable = False

    @property
    def pending_bytes(self) -> int:
        """Bytes of an incomplete row held back (0 .. row_bytes − 1)."""
        return self._n_partial

    def reset(self) -> int:
        """Forget a held-back partial row. Returns how many bytes were dropped."""
        dropped = self._n_partial
        self._n_partial = 0
        return dropped

    def feed(self, data: bytes | bytearray | memoryview) -> np.ndarray:
        mv = memoryview(data).cast("B")
        n_bytes = len(mv)
        rb = self.row_bytes
        held = self._n_partial
        total = held + n_bytes
        n_rows = total // rb
        if n_rows == 0:
            self._partial[held:total] = mv
            self._n_partial = total
            return self._empty
        out = np.empty((n_rows, self.n_channels), dtype=np.float32)
        start = 0
        first_row = 0
        if held:
            # Complete the held-back row with the head of this chunk.
            need = rb - held
            self._partial[held:rb] = mv[:need]
            out[0] = np.frombuffer(self._partial, dtype=self._dtype)
            start = need
            first_row = 1
        n_whole = n_rows - first_row
        end = start + n_whole * rb
        if n_whole:
            out[first_row:] = np.frombuffer(mv[start:end], dtype=self._dtype).reshape(
                n_whole, self.n_channels
            )
        rest = n_bytes - end
        self._partial[:rest] = mv[end:]
        self._n_partial = rest
        return out


class _RowRing:
    """Bounded FIFO of rows (float32); overflow drops the oldest rows and reports how many."""

    def __init__(self, capacity_rows: int, n_channels: int) -> None:
        self.capacity = capacity_rows
        self.n_channels = n_channels
        self._buf = np.zeros((capacity_rows, n_channels), dtype=np.float32)
        self._head = 0
        self.count = 0

    def push(self, rows: np.ndarray) -> int:
        cap = self.capacity
        n = len(rows)
        dropped = 0
        if n >= cap:
            dropped = self.count + n - cap
            rows = rows[n - cap :]
            n = cap
            self._head = 0
            self.count = 0
        else:
            overflow = self.count + n - cap
            if overflow > 0:
                self._head = (self._head + overflow) % cap
                self.count -= overflow
                dropped = overflow
        tail = (self._head + self.count) % cap
        first = min(n, cap - tail)
        self._buf[tail : tail + first] = rows[:first]
        if first < n:
            self._buf[: n - first] = rows[first:]
        self.count += n
        return dropped

    def pop(self, n_max: int) -> np.ndarray:
        n = min(self.count, n_max)
        out = np.empty((n, self.n_channels), dtype=np.float64)
        if n:
            cap = self.capacity
            first = min(n, cap - self._head)
            out[:first] = self._buf[self._head : self._head + first]
            if first < n:
                out[first:] = self._buf[: n - first]
            self._head = (self._head + n) % cap
            self.count -= n
        return out


class TrignoClient(EmgSource):
    """EMG from a Delsys Trigno base station via the Trigno Control Utility's TCP interface.

    Parameters:
        host: address of the PC running the Trigno Control Utility.
        command_port: ASCII command port (50040).
        emg_port: EMG data port (50043: 16 channels, all sensor types).
        channels: sensor slots (1..16), one per output column, in output order (the muscles).
        expected_rate_hz: the rate the rest of the system is configured for (Hz); ``start()``
            refuses a server whose ``MAX SAMPLES EMG? / FRAME INTERVAL?`` differs. None accepts any.
        backwards_compatibility, upsample: sent as ``BACKWARDS COMPATIBILITY ON|OFF`` and
            ``UPSAMPLE ON|OFF`` (both ON give 27 samples per 13.5 ms frame = 2000 Hz).
        timeout_s: connect and per-reply timeout (s).
        buffer_s: capacity of the receive buffer (s of samples); older samples are dropped and
            counted as a gap when ``read()`` falls this far behind.

    ``read()`` returns float64 volts, ``(n, len(channels))``, exactly the float32 values sent.
    ``stats``: ``bytes``, ``rows``, ``gaps``, ``dropped_rows``, ``partial_bytes_discarded``,
    ``unexpected_messages``.
    """

    def __init__(
        self,
        host: str,
        command_port: int = P.COMMAND_PORT,
        emg_port: int = P.EMG_PORT,
        channels: Sequence[int] = (1, 2, 3, 4),
        expected_rate_hz: float | None = 2000.0,
        backwards_compatibility: bool = True,
        upsample: bool = True,
        timeout_s: float = 2.0,
        buffer_s: float = 2.0,
    ) -> None:
        if not isinstance(host, str) or not host:
            raise P.TrignoParameterError(f"host must be a non-empty str, got {host!r}")
        self.host = host
        self.command_port = P.validate_port(command_port, "command_port")
        self.emg_port = P.validate_port(emg_port, "emg_port")
        if isinstance(channels, (str, bytes)) or not isinstance(channels, Sequence):
            raise P.TrignoParameterError(
                f"channels must be a sequence of sensor slots 1..16, got {channels!r}"
            )
        slots = tuple(P.validate_slot(c, "channels[]") for c in channels)
        if not slots:
            raise P.TrignoParameterError("channels must name at least one sensor slot (1..16)")
        if len(set(slots)) != len(slots):
            raise P.TrignoParameterError(f"channels must not repeat a sensor slot, got {slots}")
        self.channels: tuple[int, ...] = slots
        if expected_rate_hz is not None and not float(expected_rate_hz) > 0.0:
            raise P.TrignoParameterError(
                f"expected_rate_hz must be > 0 Hz or None, got {expected_rate_hz!r}"
            )
        self.expected_rate_hz = None if expected_rate_hz is None else float(expected_rate_hz)
        if not float(timeout_s) > 0.0:
            raise P.TrignoParameterError(f"timeout_s must be > 0 s, got {timeout_s!r}")
        if not float(buffer_s) > 0.0:
            raise P.TrignoParameterError(f"buffer_s must be > 0 s, got {buffer_s!r}")
        self.timeout_s = float(timeout_s)
        self.buffer_s = float(buffer_s)
        self.backwards_compatibility = bool(backwards_compatibility)
        self.upsample = bool(upsample)

        self.n_channels = len(slots)
        self.sample_rate_hz = self.expected_rate_hz if self.expected_rate_hz else 2000.0
        self.state = DeviceState.UNCONFIGURED

        #: What the server told us at start().
        self.banner: str | None = None
        self.start_indices: dict[int, int] = {}
        self.columns: tuple[int, ...] = ()
        self.samples_per_frame: int | None = None
        self.frame_interval_s: float | None = None
        self.stop_reply: str | None = None

        self.stats: dict[str, int] = {}
        self._reset_stats()
        self._cmd: socket.socket | None = None
        self._emg: socket.socket | None = None
        self._splitter = P.MessageSplitter()
        self._messages: deque[str] = deque()
        self._decoder = RowDecoder(P.EMG_CHANNELS)
        self._ring: _RowRing | None = None
        self._lock = threading.Lock()
        self._gap_pending = False
        self._fault: str | None = None
        self._thread: threading.Thread | None = None
        self._stop_evt = threading.Event()
        self._empty = np.empty((0, self.n_channels), dtype=np.float64)

    # ---------------------------------------------------------------- lifecycle
    def start(self) -> None:
        """Connect, configure, check sensors and rate, connect the data port and START.

        Raises :class:`DeviceError` (or its subclass :class:`TrignoProtocolError`) naming what is
        wrong: server unreachable, banner missing, a slot not paired, a rate mismatch, a reply
        the protocol does not allow.
        """
        if self.state == DeviceState.CLOSED:
            raise DeviceError("TrignoClient.start(): the client is closed")
        if self.state in (DeviceState.ACTIVE, DeviceState.FAULT):
            raise DeviceError(
                f"TrignoClient.start(): already started (state {self.state.value}); call stop() first"
            )
        self._reset_stats()
        self._fault = None
        self._gap_pending = False
        self._splitter = P.MessageSplitter()
        self._messages.clear()
        self._decoder.reset()
        try:
            self._cmd = self._connect(self.command_port, "command")
            self._read_banner()
            self._configure()
            self._emg = self._connect(self.emg_port, "EMG data")
            self._transact_ok(P.CMD_START)
        except BaseException:
            self._close_sockets()
            raise
        capacity = max(64, int(round(self.buffer_s * self.sample_rate_hz)))
        self._ring = _RowRing(capacity, self.n_channels)
        self._stop_evt.clear()
        self.state = DeviceState.ACTIVE
        self._thread = threading.Thread(
            target=self._reader, name=f"trigno-reader-{self.host}", daemon=True
        )
        self._thread.start()

    def stop(self) -> None:
        """Stop the reader, send STOP (best effort: the server may be gone) and close the sockets."""
        if self.state == DeviceState.CLOSED:
            return
        self._stop_evt.set()
        if self._thread is not None:
            self._thread.join(timeout=self.timeout_s + 1.0)
            self._thread = None
        self.stop_reply = None
        if self._cmd is not None:
            try:
                self._cmd.setblocking(True)
                self._cmd.settimeout(self.timeout_s)
                self.stop_reply = self._transact(P.CMD_STOP)
            except (OSError, DeviceError) as exc:
                self.stop_reply = f"(no reply: {exc})"
        self._close_sockets()
        self.state = DeviceState.UNCONFIGURED

    def close(self) -> None:
        """Stop and refuse further use."""
        self.stop()
        self.state = DeviceState.CLOSED

    def __enter__(self) -> TrignoClient:
        self.start()
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        self.stop()

    # --------------------------------------------------------------- real time
    def read(self, max_samples: int | None = None) -> tuple[IoStatus, np.ndarray]:
        """Samples that have arrived, ``(n, len(channels))`` float64 volts, non-blocking.

        OK: contiguous with the previous read. ERROR: the buffer overflowed since the previous read
        (a gap; the samples returned follow it). FAULT: the stream ended (see :meth:`fault_reason`);
        samples that arrived before the fault are still returned. ERROR with no samples when not
        started. ``max_samples`` None: everything buffered; negative counts as 0 (never raises).
        """
        ring = self._ring
        if ring is None or self.state not in (DeviceState.ACTIVE, DeviceState.FAULT):
            return IoStatus.ERROR, self._empty
        with self._lock:
            rows = ring.pop(ring.count if max_samples is None else max(int(max_samples), 0))
            gap = self._gap_pending
            self._gap_pending = False
        if self._fault is not None:
            return IoStatus.FAULT, rows
        return (IoStatus.ERROR if gap else IoStatus.OK), rows

    def fault_reason(self) -> str | None:
        return self._fault

    @property
    def available(self) -> int:
        """Samples buffered and not yet read."""
        ring = self._ring
        return 0 if ring is None else ring.count

    # ------------------------------------------------------------------ helpers
    def _reset_stats(self) -> None:
        self.stats.clear()
        self.stats.update(
            bytes=0,
            rows=0,
            gaps=0,
            dropped_rows=0,
            partial_bytes_discarded=0,
            unexpected_messages=0,
        )

    def _connect(self, port: int, what: str) -> socket.socket:
        try:
            sock = socket.create_connection((self.host, port), timeout=self.timeout_s)
        except OSError as exc:
            raise DeviceError(
                f"cannot connect to the Trigno {what} port {self.host}:{port}: {exc}"
            ) from exc
        sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        sock.settimeout(self.timeout_s)
        return sock

    def _next_message(self, waiting_for: str) -> str:
        """The next whole message on the command socket, waiting at most ``timeout_s``."""
        sock = self._cmd
        assert sock is not None
        deadline = time.monotonic() + self.timeout_s
        while not self._messages:
            remaining = deadline - time.monotonic()
            if remaining <= 0.0:
                raise P.TrignoProtocolError(
                    f"no reply to {waiting_for!r} from the Trigno server "
                    f"{self.host}:{self.command_port} within {self.timeout_s} s"
                )
            sock.settimeout(remaining)
            try:
                data = sock.recv(4096)
            except TimeoutError:
                continue
            except OSError as exc:
                raise DeviceError(
                    f"Trigno command connection failed while waiting for {waiting_for!r}: {exc}"
                ) from exc
            if not data:
                raise DeviceError(
                    f"the Trigno server {self.host}:{self.command_port} closed the command "
                    f"connection while we waited for {waiting_for!r}"
                )
            self._messages.extend(self._splitter.feed(data))
        return self._messages.popleft()

    def _read_banner(self) -> None:
        banner = self._next_message("the connection banner")
        if not P.is_banner(banner):
            raise P.TrignoProtocolError(
                f"expected the Trigno banner ({P.BANNER_PREFIX!r} ...) first on "
                f"{self.host}:{self.command_port}, got {banner!r}"
            )
        self.banner = banner

    def _transact(self, command: str) -> str:
        """Send one command and return its reply. An unprompted STOPPED is not a reply: skipped."""
        sock = self._cmd
        assert sock is not None
        try:
            sock.sendall(P.format_command(command))
        except OSError as exc:
            raise DeviceError(f"cannot send {command!r} to the Trigno server: {exc}") from exc
        while True:
            reply = self._next_message(command)
            if reply.upper() == P.MSG_STOPPED:
                continue
            if P.is_banner(reply):
                raise P.TrignoProtocolError(
                    f"the Trigno server sent its banner again in reply to {command!r}"
                )
            return reply

    def _transact_ok(self, command: str) -> None:
        P.expect_ok(command, self._transact(command))

    def _configure(self) -> None:
        self._transact_ok(P.cmd_backwards_compatibility(self.backwards_compatibility))
        self._transact_ok(P.cmd_upsample(self.upsample))
        for slot in self.channels:
            cmd = P.cmd_sensor_paired(slot)
            if not P.parse_yes_no(cmd, self._transact(cmd)):
                raise DeviceError(
                    f"Trigno sensor slot {slot} is not paired (the server answered NO to {cmd!r}); "
                    f"pair a sensor in slot {slot} in the Trigno Control Utility or change the "
                    f"channels {self.channels}"
                )
        starts: dict[int, int] = {}
        for slot in self.channels:
            cmd = P.cmd_sensor_start_index(slot)
            idx = P.parse_int(cmd, self._transact(cmd))
            if not P.MIN_SLOT <= idx <= P.EMG_CHANNELS:
                raise P.TrignoProtocolError(
                    f"the Trigno server answered {idx} to {cmd!r}; a start index must be in "
                    f"1..{P.EMG_CHANNELS}"
                )
            for other, other_idx in starts.items():
                if other_idx == idx:
                    raise P.TrignoProtocolError(
                        f"Trigno sensor slots {other} and {slot} both report STARTINDEX {idx}"
                    )
            starts[slot] = idx
        frame_s = P.parse_float(P.CMD_FRAME_INTERVAL, self._transact(P.CMD_FRAME_INTERVAL))
        per_frame = P.parse_int(P.CMD_MAX_SAMPLES_EMG, self._transact(P.CMD_MAX_SAMPLES_EMG))
        rate_hz = P.compute_rate_hz(per_frame, frame_s)
        if self.expected_rate_hz is not None and not P.rates_match(rate_hz, self.expected_rate_hz):
            raise DeviceError(
                f"the Trigno server streams EMG at {rate_hz:.3f} Hz (MAX SAMPLES EMG? = {per_frame} "
                f"per FRAME INTERVAL? = {frame_s} s) but expected_rate_hz is "
                f"{self.expected_rate_hz:.3f} Hz; set backwards compatibility and upsampling on the "
                f"base station (27 samples per frame = 2000 Hz) or configure the rate to match"
            )
        self.start_indices = starts
        self.columns = tuple(starts[s] - 1 for s in self.channels)
        self.samples_per_frame = per_frame
        self.frame_interval_s = frame_s
        self.sample_rate_hz = rate_hz

    def _set_fault(self, reason: str) -> None:
        with self._lock:
            self.stats["partial_bytes_discarded"] += self._decoder.reset()
            self._fault = reason
        self.state = DeviceState.FAULT

    def _take_emg(self, chunk: bytearray, view: memoryview, cols: np.ndarray) -> int:
        """One recv on the data socket into ``chunk``; decode and buffer whole rows. Returns bytes."""
        sock = self._emg
        assert sock is not None
        n = sock.recv_into(chunk)
        if n == 0:
            return 0
        rows = self._decoder.feed(view[:n])
        self.stats["bytes"] += n
        if len(rows):
            picked = np.take(rows, cols, axis=1)
            ring = self._ring
            assert ring is not None
            with self._lock:
                dropped = ring.push(picked)
                if dropped:
                    self.stats["gaps"] += 1
                    self.stats["dropped_rows"] += dropped
                    self._gap_pending = True
            self.stats["rows"] += len(rows)
        return n

    def _drain_emg(self, chunk: bytearray, view: memoryview, cols: np.ndarray) -> None:
        """Take whatever the data socket already holds (samples sent before a STOPPED)."""
        sock = self._emg
        assert sock is not None
        with contextlib.suppress(OSError):
            sock.setblocking(False)
            while self._take_emg(chunk, view, cols) > 0:
                pass

    def _reader(self) -> None:
        emg, cmd = self._emg, self._cmd
        assert emg is not None and cmd is not None
        chunk = bytearray(1 << 16)
        view = memoryview(chunk)
        cols = np.asarray(self.columns, dtype=np.intp)
        sel = selectors.DefaultSelector()
        try:
            emg.setblocking(False)
            cmd.setblocking(False)
            sel.register(emg, selectors.EVENT_READ, "emg")
            sel.register(cmd, selectors.EVENT_READ, "cmd")
            while not self._stop_evt.is_set():
                for key, _ in sel.select(timeout=0.05):
                    if key.data == "emg":
                        try:
                            n = self._take_emg(chunk, view, cols)
                        except BlockingIOError:
                            continue
                        if n == 0:
                            self._set_fault(
                                f"the Trigno server {self.host}:{self.emg_port} closed the EMG "
                                f"data connection"
                            )
                            return
                    else:
                        try:
                            data = cmd.recv(4096)
                        except BlockingIOError:
                            continue
                        if not data:
                            self._drain_emg(chunk, view, cols)
                            self._set_fault(
                                f"the Trigno server {self.host}:{self.command_port} closed the "
                                f"command connection"
                            )
                            return
                        for msg in self._splitter.feed(data):
                            if msg.upper() == P.MSG_STOPPED:
                                self._drain_emg(chunk, view, cols)
                                self._set_fault(
                                    "the Trigno server sent STOPPED: acquisition was stopped at "
                                    "the base station"
                                )
                                return
                            self.stats["unexpected_messages"] += 1
        except (OSError, DeviceError) as exc:
            self._set_fault(f"Trigno connection failed: {exc}")
        finally:
            sel.close()

    def _close_sockets(self) -> None:
        for sock in (self._emg, self._cmd):
            if sock is not None:
                with contextlib.suppress(OSError):
                    sock.close()
        self._emg = None
        self._cmd = None
