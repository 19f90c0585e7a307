"""A simulated Trigno Control Utility: the command and EMG data ports on loopback.

``TrignoSimServer`` answers the ASCII protocol (banner, ``OK`` / ``INVALID COMMAND`` /
``CANNOT COMPLETE``, the queries :class:`~hardware.trigno.client.TrignoClient` uses) and, between
START and STOP, streams frames of ``MAX SAMPLES EMG?`` rows every 13.5 ms: 16 float32
little-endian volts per row, each paired sensor's samples in the column of its start index.
Bytes go out in arbitrary fragment sizes (``fragment_sizes``) to exercise the client's buffering;
``realtime=False`` streams as fast as TCP allows (tests), ``max_frames`` bounds a run.

Sources (what the sensors "measure"): any callable ``source(n_rows) -> (n_rows, 16)`` volts, column
k = sensor slot k + 1. A source with a ``prepare(rate_hz)`` method is told the stream rate first.
Provided: :class:`SyntheticSource` (activation-modulated shaped noise, :mod:`hardware.sim.emg_synth`) and
:class:`FileSource` (a recording in an npz with ``emg_v`` and ``fs_hz``, resampled).

``main()`` is ``myoseek trigno-sim``: a bench server for a lab PC.
"""

from __future__ import annotations

import argparse
import contextlib
import socket
import sys
import threading
import time
from collections.abc import Callable, Iterable, Iterator, Sequence
from fractions import Fraction
from pathlib import Path
from types import TracebackType
from typing import Literal

import numpy as np
from scipy import signal

from hardware.trigno import protocol as P

SourceFn = Callable[[int], np.ndarray]
FragmentSpec = None | int | Literal["random"]

#: Amplitudes of the synthetic EMG (volts RMS): full activation, and the electrode noise floor.
SYNTH_FULL_SCALE_V_RMS: float = 0.5e-3
SYNTH_NOISE_FLOOR_V_RMS: float = 5e-6


class SyntheticSource:
    """Activation-modulated, band-limited Gaussian noise on ``n_active`` slots (1..n_active).

    ``x = G · a(t) · (h * w) + v``: ``w`` white noise through the shaping filter
    ``H(s) = ω_h² s / ((s + ω_l)(s + ω_h)²)`` (f_l = 60 Hz, f_h = 120 Hz, scaled to unit RMS),
    ``a(t)`` a slow raised cosine between 0.05 and 1 (0.2–0.6 Hz, random phase per slot),
    ``G`` = 0.5 mV RMS, ``v`` a 5 µV RMS white floor on all 16 columns. Volts, float32.
    Deterministic for a given seed and sequence of calls.
    """

    def __init__(self, seed: int = 0, n_active: int = 4, fs_hz: float = 2000.0) -> None:
        if isinstance(n_active, bool) or not isinstance(n_active, int) or not 0 <= n_active <= 16:
            raise P.TrignoParameterError(f"n_active must be an int in 0..16, got {n_active!r}")
        self.seed = seed
        self.n_active = n_active
        self._rng = np.random.default_rng(seed)
        self._freq_hz = self._rng.uniform(0.2, 0.6, size=n_active)
        self._phase_rad = self._rng.uniform(0.0, 2.0 * np.pi, size=n_active)
        self._n = 0
        self.prepare(fs_hz)

    def prepare(self, rate_hz: float) -> None:
        """Design the shaping filter for the stream rate (Hz) and restart its state."""
        if not rate_hz > 0.0:
            raise P.TrignoParameterError(f"rate_hz must be > 0, got {rate_hz!r}")
        self.fs_hz = float(rate_hz)
        w_l = 2.0 * np.pi * 60.0
        w_h = 2.0 * np.pi * 120.0
        z, p, k = signal.bilinear_zpk([0.0], [-w_l, -w_h, -w_h], w_h**2, self.fs_hz)
        sos = signal.zpk2sos(z, p, k)
        impulse = np.zeros(int(self.fs_hz * 2.0))
        impulse[0] = 1.0
        h = signal.sosfilt(sos, impulse)
        sos = sos.copy()
        sos[0, :3] /= np.sqrt(np.sum(h * h))  # unit RMS output for unit white noise
        self._sos = sos
        self._zi = np.zeros((len(sos), 2, max(self.n_active, 1)))

    def __call__(self, n_rows: int) -> np.ndarray:
        out = self._rng.standard_normal((n_rows, 16)) * SYNTH_NOISE_FLOOR_V_RMS
        if self.n_active:
            t_s = (self._n + np.arange(n_rows))[:, None] / self.fs_hz
            act = 0.05 + 0.95 * 0.5 * (
                1.0 - np.cos(2.0 * np.pi * self._freq_hz * t_s + self._phase_rad)
            )
            w = self._rng.standard_normal((n_rows, self.n_active))
            shaped, self._zi = signal.sosfilt(self._sos, w, axis=0, zi=self._zi)
            out[:, : self.n_active] += SYNTH_FULL_SCALE_V_RMS * act * shaped
        self._n += n_rows
        return out.astype(np.float32)


class FileSource:
    """A recording replayed in a loop: an npz with ``emg_v`` (volts) and ``fs_hz``.

    ``emg_v`` 2-D ``(n_samples, n_channels ≤ 16)`` goes to slots 1..n_channels. 1-D (one channel)
    is copied to ``n_copies`` slots, copy j starting j/n_copies of the way into the recording so
    the channels differ. Resampled (polyphase, rational ratio) to the stream rate on ``prepare``.
    """

    def __init__(self, path_npz: str | Path, n_copies: int = 4) -> None:
        path = Path(path_npz)
        if not path.is_file():
            raise P.TrignoParameterError(f"path_npz: no such file {str(path)!r}")
        with np.load(path) as data:
            missing = [k for k in ("emg_v", "fs_hz") if k not in data.files]
            if missing:
                raise P.TrignoParameterError(
                    f"path_npz {str(path)!r} lacks {missing}; it needs 'emg_v' (volts) and 'fs_hz'"
                )
            emg = np.asarray(data["emg_v"], dtype=np.float64)
            fs_hz = float(data["fs_hz"])
        if not fs_hz > 0.0:
            raise P.TrignoParameterError(f"fs_hz in {str(path)!r} must be > 0, got {fs_hz}")
        if emg.ndim == 1:
            if (
                isinstance(n_copies, bool)
                or not isinstance(n_copies, int)
                or not 1 <= n_copies <= 16
            ):
                raise P.TrignoParameterError(f"n_copies must be an int in 1..16, got {n_copies!r}")
            emg = np.stack(
                [np.roll(emg, -((j * len(emg)) // n_copies)) for j in range(n_copies)], axis=1
            )
        elif emg.ndim != 2 or emg.shape[1] > 16:
            raise P.TrignoParameterError(
                f"emg_v in {str(path)!r} must be 1-D or (n_samples, n_channels <= 16), "
                f"got shape {emg.shape}"
            )
        if len(emg) < 2 or not np.all(np.isfinite(emg)):
            raise P.TrignoParameterError(
                f"emg_v in {str(path)!r} must hold at least 2 finite samples"
            )
        self.path = path
        self.fs_file_hz = fs_hz
        self._raw = emg
        self._data = np.zeros((0, 16), dtype=np.float32)
        self._pos = 0
        self.prepare(fs_hz)

    def prepare(self, rate_hz: float) -> None:
        """Resample the recording to ``rate_hz`` and rewind."""
        ratio = Fraction(float(rate_hz) / self.fs_file_hz).limit_denominator(1000)
        if ratio == 1:
            res = self._raw
        else:
            res = signal.resample_poly(self._raw, ratio.numerator, ratio.denominator, axis=0)
        data = np.zeros((len(res), 16), dtype=np.float32)
        data[:, : res.shape[1]] = res
        self._data = data
        self.fs_hz = self.fs_file_hz * float(ratio)
        self._pos = 0

    def __call__(self, n_rows: int) -> np.ndarray:
        n_data = len(self._data)
        idx = (self._pos + np.arange(n_rows)) % n_data
        self._pos = (self._pos + n_rows) % n_data
        return self._data[idx]


def _fragments(data: bytes, spec: FragmentSpec, rng: np.random.Generator) -> Iterable[bytes]:
    if spec is None:
        yield data
        return
    pos = 0
    n = len(data)
    while pos < n:
        size = int(rng.integers(1, 3 * P.ROW_BYTES)) if spec == "random" else int(spec)
        yield data[pos : pos + size]
        pos += size


class TrignoSimServer:
    """A Trigno Control Utility twin on ``host`` (loopback by default).

    Parameters:
        command_port, emg_port: 0 lets the OS choose; the bound ports are ``.command_port`` and
            ``.emg_port`` after :meth:`start`.
        rate_mode: ``"bc-upsample"`` (27 rows per 13.5 ms frame, 2000 Hz), ``"native"`` (26,
            1925.926 Hz) or ``"avanti"`` (29, 2148.148 Hz): what the base station delivers,
            whatever the client sets.
        paired_slots: slots with a sensor (others answer NO to PAIRED? and stream zeros).
        start_indices: {slot: start index 1..16}; slots not listed take the remaining indices in
            slot order. None: slot n at index n.
        source: ``source(n_rows) -> (n_rows, 16)`` volts (column k = slot k + 1). Default
            :class:`SyntheticSource` (seed).
        fragment_sizes: how bytes are cut into TCP writes, on both ports: None (whole frames /
            replies), an int (bytes per write) or ``"random"`` (1..191 bytes, seeded).
        realtime: pace frames at 13.5 ms (True) or stream as fast as possible (False).
        max_frames: stop streaming after this many frames in total (None: unbounded).
        banner: the first message on the command port.
        reply_overrides: {command: reply} answered verbatim instead (malformed-reply tests).
        record: keep every frame's source rows in ``.recorded`` (tests).
    """

    def __init__(
        self,
        host: str = "127.0.0.1",
        command_port: int = 0,
        emg_port: int = 0,
        rate_mode: str = "bc-upsample",
        paired_slots: Sequence[int] = tuple(range(1, 17)),
        start_indices: dict[int, int] | None = None,
        source: SourceFn | None = None,
        fragment_sizes: FragmentSpec = None,
        seed: int = 0,
        realtime: bool = True,
        max_frames: int | None = None,
        banner: str = P.DEFAULT_BANNER,
        reply_overrides: dict[str, str] | None = None,
        record: bool = False,
    ) -> None:
        if rate_mode not in P.SAMPLES_PER_FRAME:
            raise P.TrignoParameterError(
                f"rate_mode must be one of {sorted(P.SAMPLES_PER_FRAME)}, got {rate_mode!r}"
            )
        self.host = host
        self._req_ports = (
            P.validate_port(command_port, "command_port", allow_zero=True),
            P.validate_port(emg_port, "emg_port", allow_zero=True),
        )
        self.command_port = self._req_ports[0]
        self.emg_port = self._req_ports[1]
        self.rate_mode = rate_mode
        self.rows_per_frame = P.SAMPLES_PER_FRAME[rate_mode]
        self.frame_interval_s = P.FRAME_INTERVAL_S
        self.rate_hz = P.compute_rate_hz(self.rows_per_frame, self.frame_interval_s)
        self.paired_slots = tuple(
            sorted({P.validate_slot(s, "paired_slots[]") for s in paired_slots})
        )
        self.start_indices = self._resolve_start_indices(start_indices or {})
        if (
            fragment_sizes is not None
            and fragment_sizes != "random"
            and (
                isinstance(fragment_sizes, bool)
                or not isinstance(fragment_sizes, int)
                or fragment_sizes < 1
            )
        ):
            raise P.TrignoParameterError(
                f"fragment_sizes must be None, 'random' or a positive int, got {fragment_sizes!r}"
            )
        if max_frames is not None and max_frames < 0:
            raise P.TrignoParameterError(f"max_frames must be >= 0 or None, got {max_frames}")
        self.fragment_sizes: FragmentSpec = fragment_sizes
        self.realtime = bool(realtime)
        self.max_frames = max_frames
        self.banner = banner
        self.reply_overrides = {self._normalize(k): v for k, v in (reply_overrides or {}).items()}
        self.record = record
        self.recorded: list[np.ndarray] = []

        self.source: SourceFn = source if source is not None else SyntheticSource(seed)
        prepare = getattr(self.source, "prepare", None)
        if callable(prepare):
            prepare(self.rate_hz)
        self._rng = np.random.default_rng(seed)
        slots = np.asarray(self.paired_slots, dtype=np.intp)
        self._src_cols = slots - 1
        self._wire_cols = np.asarray(
            [self.start_indices[s] - 1 for s in self.paired_slots], np.intp
        )

        #: Settings the client sent, and what happened.
        self.settings: dict[str, bool] = {"backwards_compatibility": False, "upsample": False}
        self.commands: list[str] = []
        self.frames_sent = 0
        self.rows_sent = 0
        self.errors: list[str] = []

        self._cond = threading.Condition()
        self._emg_lock = threading.Lock()
        self._streaming = False
        self._closing = False
        self._cmd_listener: socket.socket | None = None
        self._emg_listener: socket.socket | None = None
        self._cmd_conn: socket.socket | None = None
        self._emg_conn: socket.socket | None = None
        self._threads: list[threading.Thread] = []

    # ------------------------------------------------------------- public API
    def start(self) -> TrignoSimServer:
        """Bind both ports and serve in background threads. Returns self."""
        self._cmd_listener = self._listen(self._req_ports[0])
        self._emg_listener = self._listen(self._req_ports[1])
        self.command_port = self._cmd_listener.getsockname()[1]
        self.emg_port = self._emg_listener.getsockname()[1]
        for target, name in (
            (self._serve_commands, "cmd"),
            (self._accept_emg, "emg-accept"),
            (self._stream, "stream"),
        ):
            t = threading.Thread(target=target, name=f"trigno-sim-{name}", daemon=True)
            t.start()
            self._threads.append(t)
        return self

    def close(self) -> None:
        """Stop streaming, close every socket and join the threads."""
        with self._cond:
            self._closing = True
            self._streaming = False
            self._cond.notify_all()
        for sock in (self._cmd_listener, self._emg_listener):
            if sock is not None:
                with contextlib.suppress(OSError):
                    sock.close()
        self._drop_connections()
        for t in self._threads:
            t.join(timeout=2.0)
        self._threads.clear()

    def __enter__(self) -> TrignoSimServer:
        return self.start()

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        self.close()

    @property
    def streaming(self) -> bool:
        return self._streaming

    def wait_frames(self, n_frames: int, timeout_s: float = 5.0) -> bool:
        """Block until ``n_frames`` frames have been sent in total (True) or the timeout (False)."""
        with self._cond:
            return self._cond.wait_for(lambda: self.frames_sent >= n_frames, timeout=timeout_s)

    def wait_idle(self, timeout_s: float = 5.0) -> bool:
        """Block until streaming has stopped (max_frames reached, STOP, injection) or timeout."""
        with self._cond:
            return self._cond.wait_for(lambda: not self._streaming, timeout=timeout_s)

    def inject_stop(self) -> None:
        """Stop streaming after the current frame and send an unprompted ``STOPPED``."""
        with self._emg_lock:
            with self._cond:
                self._streaming = False
                self._cond.notify_all()
            self._send_cmd(P.format_reply(P.MSG_STOPPED))

    def inject_disconnect(self, partial_bytes: int = 0) -> None:
        """Drop both connections abruptly, after writing ``partial_bytes`` of a next row."""
        if not 0 <= partial_bytes < P.ROW_BYTES:
            raise P.TrignoParameterError(
                f"partial_bytes must be in 0..{P.ROW_BYTES - 1}, got {partial_bytes}"
            )
        with self._emg_lock:
            with self._cond:
                self._streaming = False
                self._cond.notify_all()
            if partial_bytes and self._emg_conn is not None:
                with contextlib.suppress(OSError):
                    self._emg_conn.sendall(b"\x5a" * partial_bytes)
        self._drop_connections()

    # --------------------------------------------------------------- internals
    def _resolve_start_indices(self, given: dict[int, int]) -> dict[int, int]:
        out: dict[int, int] = {}
        for slot, idx in given.items():
            P.validate_slot(slot, "start_indices key")
            P.validate_slot(idx, f"start_indices[{slot}]")
            out[slot] = idx
        if len(set(out.values())) != len(out):
            raise P.TrignoParameterError(f"start_indices must not repeat an index, got {given}")
        free = [i for i in range(1, 17) if i not in out.values()]
        for slot in range(1, 17):
            if slot not in out:
                out[slot] = free.pop(0)
        return out

    def _listen(self, port: int) -> socket.socket:
        sock = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
        sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        sock.bind((self.host, port))
        sock.listen(2)
        sock.settimeout(0.05)
        return sock

    @staticmethod
    def _normalize(command: str) -> str:
        return " ".join(command.upper().split())

    def _send_cmd(self, data: bytes) -> None:
        conn = self._cmd_conn
        if conn is None:
            return
        try:
            for frag in _fragments(data, self.fragment_sizes, self._rng):
                conn.sendall(frag)
        except OSError:
            self._cmd_conn = None

    def _drop_connections(self) -> None:
        for attr in ("_emg_conn", "_cmd_conn"):
            conn = getattr(self, attr)
            setattr(self, attr, None)
            if conn is not None:
                with contextlib.suppress(OSError):
                    conn.shutdown(socket.SHUT_RDWR)
                with contextlib.suppress(OSError):
                    conn.close()

    def _answer(self, command: str) -> str:
        cmd = self._normalize(command)
        self.commands.append(cmd)
        if cmd in self.reply_overrides:
            return self.reply_overrides[cmd]
        words = cmd.split()
        if cmd == P.CMD_QUIT:
            return "BYE"  # then the connection closes; the exact word is unverified
        if cmd == P.CMD_START:
            with self._cond:
                self._streaming = True
                self._cond.notify_all()
            return P.REPLY_OK
        if cmd == P.CMD_STOP:
            with self._cond:
                self._streaming = False
                self._cond.notify_all()
            return P.REPLY_OK
        if (
            len(words) == 3
            and words[:2] == ["BACKWARDS", "COMPATIBILITY"]
            or (len(words) == 2 and words[0] == "UPSAMPLE")
        ):
            if words[-1] not in ("ON", "OFF"):
                return P.REPLY_INVALID
            if self._streaming:
                return P.REPLY_CANNOT
            key = "upsample" if words[0] == "UPSAMPLE" else "backwards_compatibility"
            self.settings[key] = words[-1] == "ON"
            return P.REPLY_OK
        if cmd == P.CMD_FRAME_INTERVAL:
            return f"{self.frame_interval_s:g}"
        if cmd == P.CMD_MAX_SAMPLES_EMG:
            return str(self.rows_per_frame)
        if len(words) >= 3 and words[0] == "SENSOR":
            return self._answer_sensor(words)
        return P.REPLY_INVALID

    def _answer_sensor(self, words: list[str]) -> str:
        try:
            slot = int(words[1])
        except ValueError:
            return P.REPLY_INVALID
        if not 1 <= slot <= 16:
            return P.REPLY_INVALID
        query = " ".join(words[2:])
        paired = slot in self.paired_slots
        if query == "PAIRED?":
            return "YES" if paired else "NO"
        if query in ("TYPE?", "STARTINDEX?", "CHANNEL 1 RATE?") and not paired:
            return P.REPLY_CANNOT
        if query == "TYPE?":
            return "O" if self.rate_mode == "avanti" else "A"
        if query == "STARTINDEX?":
            return str(self.start_indices[slot])
        if query == "CHANNEL 1 RATE?":
            return f"{self.rate_hz:.3f}"
        return P.REPLY_INVALID

    def _accepted(self, listener: socket.socket | None) -> Iterator[socket.socket]:
        """Connections accepted on ``listener`` (TCP_NODELAY set) until the server closes."""
        assert listener is not None
        while not self._closing:
            try:
                conn, _ = listener.accept()
            except TimeoutError:
                continue
            except OSError:
                return
            conn.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
            yield conn

    def _serve_commands(self) -> None:
        for conn in self._accepted(self._cmd_listener):
            conn.settimeout(0.05)
            old, self._cmd_conn = self._cmd_conn, conn
            if old is not None:
                with contextlib.suppress(OSError):
                    old.close()
            self._send_cmd(P.format_reply(self.banner))
            splitter = P.MessageSplitter()
            while not self._closing and self._cmd_conn is conn:
                try:
                    data = conn.recv(4096)
                except TimeoutError:
                    continue
                except OSError:
                    break
                if not data:
                    break
                try:
                    messages = splitter.feed(data)
                except P.TrignoProtocolError as exc:
                    self.errors.append(str(exc))
                    break
                quit_requested = False
                for msg in messages:
                    reply = self._answer(msg)
                    self._send_cmd(P.format_reply(reply))
                    if self._normalize(msg) == P.CMD_QUIT:
                        quit_requested = True
                        break
                if quit_requested:
                    break
            if self._cmd_conn is conn:
                self._cmd_conn = None
            with contextlib.suppress(OSError):
                conn.close()

    def _accept_emg(self) -> None:
        for conn in self._accepted(self._emg_listener):
            with self._emg_lock:
                old, self._emg_conn = self._emg_conn, conn
            if old is not None:
                with contextlib.suppress(OSError):
                    old.close()
            with self._cond:
                self._cond.notify_all()

    def _frame_bytes(self) -> bytes:
        n = self.rows_per_frame
        src = np.asarray(self.source(n), dtype=np.float32)
        if src.shape != (n, 16):
            raise P.TrignoParameterError(
                f"source({n}) must return shape ({n}, 16) volts, got {src.shape}"
            )
        wire = np.zeros((n, 16), dtype=P.DATA_DTYPE)
        wire[:, self._wire_cols] = src[:, self._src_cols]
        if self.record:
            self.recorded.append(src.copy())
        return wire.tobytes()

    def _stream(self) -> None:
        next_t = time.monotonic()
        was_streaming = False
        while True:
            with self._cond:
                ready = self._cond.wait_for(
                    lambda: self._closing or (self._streaming and self._emg_conn is not None),
                    timeout=0.1,
                )
                if self._closing:
                    return
                if not ready:
                    was_streaming = False
                    continue
            if not was_streaming:
                next_t = time.monotonic()
                was_streaming = True
            if self.realtime:
                next_t += self.frame_interval_s
                delay = next_t - time.monotonic()
                if delay > 0.0:
                    time.sleep(delay)
                elif delay < -10 * self.frame_interval_s:
                    next_t = time.monotonic()  # fell far behind (suspended): do not burst
            with self._emg_lock:
                conn = self._emg_conn
                if not self._streaming or conn is None:
                    continue
                try:
                    data = self._frame_bytes()
                except Exception as exc:  # a broken source must not kill the server silently
                    self.errors.append(f"source failed: {exc}")
                    with self._cond:
                        self._streaming = False
                        self._cond.notify_all()
                    continue
                try:
                    for frag in _fragments(data, self.fragment_sizes, self._rng):
                        conn.sendall(frag)
                except OSError as exc:
                    self.errors.append(f"EMG client gone: {exc}")
                    self._emg_conn = None
                    with self._cond:
                        self._streaming = False
                        self._cond.notify_all()
                    continue
                with self._cond:
                    self.frames_sent += 1
                    self.rows_sent += self.rows_per_frame
                    if self.max_frames is not None and self.frames_sent >= self.max_frames:
                        self._streaming = False
                    self._cond.notify_all()


# -------------------------------------------------------------------- command line
def _port_arg(text: str) -> int:
    try:
        port = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"a TCP port must be an integer, got {text!r}") from None
    if not 0 <= port <= 65535:
        raise argparse.ArgumentTypeError(f"a TCP port must be in 0..65535, got {port}")
    return port


def _slots_arg(text: str) -> tuple[int, ...]:
    try:
        slots = tuple(int(s) for s in text.split(",") if s.strip())
    except ValueError:
        raise argparse.ArgumentTypeError(
            f"--slots must be comma-separated sensor slots 1..16, got {text!r}"
        ) from None
    if not slots or any(not 1 <= s <= 16 for s in slots) or len(set(slots)) != len(slots):
        raise argparse.ArgumentTypeError(
            f"--slots must be distinct sensor slots 1..16, comma-separated, got {text!r}"
        )
    return slots


def main(argv: Sequence[str] | None = None) -> int:
    """``myoseek trigno-sim``: serve a simulated Trigno until Ctrl-C (or ``--duration-s``)."""
    parser = argparse.ArgumentParser(
        prog="myoseek trigno-sim",
        description="Simulated Delsys Trigno Control Utility (command + EMG ports) for bench tests.",
    )
    parser.add_argument("--host", default="127.0.0.1", help="address to listen on")
    parser.add_argument("--command-port", type=_port_arg, default=P.COMMAND_PORT)
    parser.add_argument("--emg-port", type=_port_arg, default=P.EMG_PORT)
    parser.add_argument(
        "--source", default="synthetic", help="'synthetic' or a PATH.npz with emg_v and fs_hz"
    )
    parser.add_argument("--slots", type=_slots_arg, default=(1, 2, 3, 4), help="paired slots")
    parser.add_argument("--rate-mode", choices=sorted(P.SAMPLES_PER_FRAME), default="bc-upsample")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument(
        "--duration-s", type=float, default=None, help="exit after this many seconds"
    )
    args = parser.parse_args(argv)

    source: SourceFn
    if args.source == "synthetic":
        source = SyntheticSource(args.seed, n_active=len(args.slots))
        # SyntheticSource animates slots 1..n; map the paired slots onto them in order.
        source = _SlotMapped(source, args.slots)
    else:
        try:
            source = _SlotMapped(FileSource(args.source, n_copies=len(args.slots)), args.slots)
        except (P.TrignoParameterError, OSError, ValueError) as exc:
            parser.error(f"--source: {exc}")
    server = TrignoSimServer(
        host=args.host,
        command_port=args.command_port,
        emg_port=args.emg_port,
        rate_mode=args.rate_mode,
        paired_slots=args.slots,
        source=source,
        seed=args.seed,
    )
    try:
        server.start()
    except OSError as exc:
        print(f"trigno-sim: cannot listen on {args.host}: {exc}", file=sys.stderr)
        return 1
    print(
        f"trigno-sim: commands on {server.host}:{server.command_port}, EMG on "
        f"{server.host}:{server.emg_port} ({server.rate_mode}, {server.rate_hz:.3f} Hz, "
        f"slots {','.join(map(str, server.paired_slots))}, source {args.source})",
        flush=True,
    )
    try:
        t_end = None if args.duration_s is None else time.monotonic() + args.duration_s
        while t_end is None or time.monotonic() < t_end:
            time.sleep(0.1 if t_end is None else max(0.0, min(0.1, t_end - time.monotonic())))
    except KeyboardInterrupt:
        pass
    finally:
        server.close()
    return 0


class _SlotMapped:
    """Puts columns 0..k-1 of a source onto the given slots (so ``--slots 5,9`` carry signal)."""

    def __init__(self, inner: SourceFn, slots: Sequence[int]) -> None:
        self.inner = inner
        self.cols = np.asarray(slots, dtype=np.intp) - 1

    def prepare(self, rate_hz: float) -> None:
        prepare = getattr(self.inner, "prepare", None)
        if callable(prepare):
            prepare(rate_hz)

    def __call__(self, n_rows: int) -> np.ndarray:
        src = np.asarray(self.inner(n_rows), dtype=np.float32)
        out = np.zeros((n_rows, 16), dtype=np.float32)
        out[:, self.cols] = src[:, : len(self.cols)]
        return out


if __name__ == "__main__":
    raise SystemExit(main())
