"""Delsys Trigno: protocol facts, row decoding, and the client against the simulated server.

Facts from the Delsys Trigno Control Utility SDK user guide: commands/replies end ``\\r\\n\\r\\n``; a banner comes first; rows are
16 float32 little-endian volts (64 bytes); rate = MAX SAMPLES EMG? / FRAME INTERVAL? (27/0.0135 s =
2000 Hz, 26 → 1925.926, 29 → 2148.148); STARTINDEX places a sensor in the row.
"""

from __future__ import annotations

import socket
import struct
import time
from pathlib import Path

import numpy as np
import pytest

from core.errors import DeviceError
from hardware.interfaces import DeviceState, IoStatus
from hardware.trigno import protocol as P
from hardware.trigno.client import RowDecoder, TrignoClient
from hardware.trigno.sim_server import FileSource, SyntheticSource, TrignoSimServer, main

REAL_EMG = Path(__file__).resolve().parents[3] / "shared" / "data" / "real-emg"
pytestmark = pytest.mark.timeout(60)


# ------------------------------------------------------------------ test doubles / helpers
class CountingSource:
    """Sensor slot s, global row r -> (16 r + s) · 2⁻²⁰ V: exact in float32 for r < 2²⁰."""

    def __init__(self) -> None:
        self.n = 0

    def __call__(self, n_rows: int) -> np.ndarray:
        rows = np.arange(self.n, self.n + n_rows)[:, None]
        self.n += n_rows
        return ((16 * rows + np.arange(1, 17)[None, :]) * 2.0**-20).astype(np.float32)


def expected_counting(row0: int, n_rows: int, slots: tuple[int, ...]) -> np.ndarray:
    rows = np.arange(row0, row0 + n_rows)[:, None]
    return (16 * rows + np.asarray(slots)[None, :]) * 2.0**-20


def collect(
    client: TrignoClient, n_rows: int, timeout_s: float = 10.0
) -> tuple[list[IoStatus], np.ndarray]:
    """Read until ``n_rows`` samples or a fault arrived (bounded wait, not a timing assertion)."""
    statuses: list[IoStatus] = []
    parts: list[np.ndarray] = []
    got = 0
    deadline = time.monotonic() + timeout_s
    while got < n_rows and time.monotonic() < deadline:
        status, x = client.read()
        statuses.append(status)
        if len(x):
            parts.append(x)
            got += len(x)
        if status == IoStatus.FAULT:
            break
        time.sleep(0.002)
    data = np.concatenate(parts) if parts else np.empty((0, client.n_channels))
    return statuses, data


def wait_until(predicate, timeout_s: float = 10.0) -> bool:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if predicate():
            return True
        time.sleep(0.002)
    return predicate()


def recv_message(sock: socket.socket, splitter: P.MessageSplitter, pending: list[str]) -> str:
    while not pending:
        data = sock.recv(4096)
        assert data, "server closed the connection"
        pending.extend(splitter.feed(data))
    return pending.pop(0)


# ------------------------------------------------------------------------- protocol facts
def test_command_bytes_end_with_crlfcrlf():
    assert P.format_command("START") == b"START\r\n\r\n"
    assert P.format_command("SENSOR 3 PAIRED?") == b"SENSOR 3 PAIRED?\r\n\r\n"
    for bad in ("", "   ", "STOP\r\nSTART", "ÉTAT?"):
        with pytest.raises(P.TrignoParameterError, match="command"):
            P.format_command(bad)


@pytest.mark.parametrize(("per_frame", "rate_hz"), [(27, 2000.0), (26, 1925.926), (29, 2148.148)])
def test_rate_is_samples_per_frame_over_frame_interval(per_frame, rate_hz):
    assert P.compute_rate_hz(per_frame, 0.0135) == pytest.approx(rate_hz, abs=1e-3)


def test_rate_from_nonsense_is_refused():
    with pytest.raises(P.TrignoProtocolError, match="MAX SAMPLES EMG"):
        P.compute_rate_hz(0, 0.0135)
    with pytest.raises(P.TrignoProtocolError, match="FRAME INTERVAL"):
        P.compute_rate_hz(27, 0.0)


def test_message_splitter_reassembles_byte_by_byte():
    stream = P.format_reply(P.DEFAULT_BANNER) + b"OK\r\n\r\n" + b"27\r\n\r\nYE"
    splitter = P.MessageSplitter()
    out: list[str] = []
    for i in range(len(stream)):
        out.extend(splitter.feed(stream[i : i + 1]))
    assert out == ["Delsys Trigno System Digital Protocol Version 3.6.0", "OK", "27"]
    assert splitter.pending_bytes == 2


def test_malformed_replies_name_command_and_reply():
    with pytest.raises(P.TrignoProtocolError, match=r"'banana'.*'MAX SAMPLES EMG\?'.*integer"):
        P.parse_int("MAX SAMPLES EMG?", "banana")
    with pytest.raises(P.TrignoProtocolError, match=r"'MAYBE'.*YES or NO"):
        P.parse_yes_no("SENSOR 1 PAIRED?", "MAYBE")
    with pytest.raises(P.TrignoProtocolError, match=r"'INVALID COMMAND'.*'UPSAMPLE ON'"):
        P.expect_ok("UPSAMPLE ON", "INVALID COMMAND")
    with pytest.raises(P.TrignoProtocolError, match="CANNOT COMPLETE"):
        P.parse_float("FRAME INTERVAL?", "CANNOT COMPLETE")


# ---------------------------------------------------------------------------- row decoding
def test_row_layout_is_float32_little_endian():
    dec = RowDecoder(16)
    row = bytes.fromhex("0000803f") + bytes.fromhex("000000c0") + bytes(56)  # 1.0, -2.0, zeros
    out = dec.feed(row)
    assert out.shape == (1, 16)
    assert out.dtype == np.float32
    assert out[0, 0] == 1.0 and out[0, 1] == -2.0 and not out[0, 2:].any()


def test_row_decoder_random_fragments_bit_exact():
    rng = np.random.default_rng(7)
    n_rows = 3000
    values = rng.standard_normal((n_rows, 16)).astype(np.float32) * np.float32(1e-3)
    # Signed zero, infinities, a subnormal and a NaN must survive bit for bit.
    values[0, :5] = np.array([0.0, -0.0, np.inf, -np.inf, 1e-45], dtype=np.float32)
    values[1, 0] = np.float32("nan")
    stream = b"".join(struct.pack("<16f", *map(float, r)) for r in values)
    assert len(stream) == 64 * n_rows

    dec = RowDecoder(16)
    parts = []
    pos = 0
    while pos < len(stream):
        size = int(rng.integers(0, 300))  # includes empty reads and sub-row fragments
        parts.append(dec.feed(stream[pos : pos + size]))
        pos += size
        assert dec.pending_bytes == min(pos, len(stream)) % 64
    out = np.concatenate(parts)
    assert out.shape == (n_rows, 16)
    assert np.array_equal(out.view(np.uint32), values.view(np.uint32))


def test_row_decoder_holds_incomplete_tail():
    dec = RowDecoder(16)
    data = struct.pack("<16f", *range(16)) * 2
    assert dec.feed(data[:100]).shape == (1, 16)
    assert dec.pending_bytes == 36
    tail = dec.feed(data[100:])
    assert tail.tolist() == [list(map(float, range(16)))]
    assert dec.reset() == 0


# ---------------------------------------------------------------- client vs simulated server
@pytest.mark.parametrize("fragments", ["random", 1, 1000])
def test_client_samples_bit_exact_with_start_index_mapping(fragments):
    # Slot 1 sits in column 3 of the row, slot 3 in column 1, slot 4 in column 7: the client must
    # undo that from STARTINDEX, not assume slot n = column n.
    n_frames = 60 if fragments == 1 else 200
    server = TrignoSimServer(
        start_indices={1: 3, 3: 1, 4: 7},
        source=CountingSource(),
        fragment_sizes=fragments,
        realtime=False,
        max_frames=n_frames,
        seed=3,
    )
    with server:
        # The buffer holds the whole run: this test is about the bytes, not about flow control.
        client = TrignoClient(
            "127.0.0.1", server.command_port, server.emg_port, channels=(1, 2, 3, 4), buffer_s=10.0
        )
        client.start()
        try:
            assert client.start_indices == {1: 3, 2: 2, 3: 1, 4: 7}
            assert client.sample_rate_hz == pytest.approx(2000.0)
            assert server.settings == {"backwards_compatibility": True, "upsample": True}
            statuses, data = collect(client, 27 * n_frames)
        finally:
            client.stop()
    assert set(statuses) == {IoStatus.OK}
    assert data.shape == (27 * n_frames, 4)
    assert np.array_equal(data, expected_counting(0, 27 * n_frames, (1, 2, 3, 4)))
    assert client.stats["rows"] == 27 * n_frames
    assert client.stats["bytes"] == 64 * 27 * n_frames
    assert client.stats["gaps"] == 0


def test_channels_in_any_order_and_subset():
    with TrignoSimServer(
        paired_slots=(2, 5, 9), source=CountingSource(), realtime=False, max_frames=20
    ) as server:
        client = TrignoClient("127.0.0.1", server.command_port, server.emg_port, channels=(9, 2))
        client.start()
        _, data = collect(client, 540)
        client.stop()
    assert np.array_equal(data, expected_counting(0, 540, (9, 2)))


def test_real_time_frames_arrive_whole():
    # Realtime pacing: 27 rows per 13.5 ms frame; whatever the timing, the samples are contiguous.
    with TrignoSimServer(source=CountingSource(), fragment_sizes="random", max_frames=6) as server:
        client = TrignoClient("127.0.0.1", server.command_port, server.emg_port)
        client.start()
        _, data = collect(client, 6 * 27)
        client.stop()
        assert server.rows_sent == 6 * 27
    assert np.array_equal(data, expected_counting(0, 6 * 27, (1, 2, 3, 4)))


def test_banner_comes_first_and_would_shift_replies():
    with (
        TrignoSimServer(realtime=False, max_frames=0) as server,
        socket.create_connection(("127.0.0.1", server.command_port), timeout=2.0) as sock,
    ):
        splitter, pending = P.MessageSplitter(), list[str]()
        # A client that sends before reading takes the banner for the reply...
        sock.sendall(P.format_command("MAX SAMPLES EMG?"))
        first = recv_message(sock, splitter, pending)
        assert P.is_banner(first)
        # ...and the real reply then arrives where the next command's reply is expected.
        sock.sendall(P.format_command("FRAME INTERVAL?"))
        assert recv_message(sock, splitter, pending) == "27"
        assert recv_message(sock, splitter, pending) == "0.0135"


def test_client_reads_banner_even_when_it_trickles_in():
    # Banner and replies cut into 1-byte writes: every reply must still pair with its command.
    with TrignoSimServer(
        start_indices={1: 4, 2: 3, 3: 2, 4: 1}, fragment_sizes=1, realtime=False, max_frames=1
    ) as server:
        client = TrignoClient("127.0.0.1", server.command_port, server.emg_port)
        client.start()
        client.stop()
    assert client.banner is not None and client.banner.startswith(P.BANNER_PREFIX)
    assert client.start_indices == {1: 4, 2: 3, 3: 2, 4: 1}
    assert (client.samples_per_frame, client.frame_interval_s) == (27, 0.0135)
    assert client.stop_reply == "OK"


def test_missing_banner_is_a_clear_error():
    with TrignoSimServer(banner="HELLO", realtime=False, max_frames=0) as server:
        client = TrignoClient("127.0.0.1", server.command_port, server.emg_port)
        with pytest.raises(P.TrignoProtocolError, match=r"banner.*'HELLO'"):
            client.start()
    assert client.state == DeviceState.UNCONFIGURED


def test_unpaired_slot_is_named():
    with TrignoSimServer(paired_slots=(1, 2, 4), realtime=False, max_frames=0) as server:
        client = TrignoClient(
            "127.0.0.1", server.command_port, server.emg_port, channels=(1, 2, 3, 4)
        )
        with pytest.raises(DeviceError, match=r"sensor slot 3 is not paired"):
            client.start()
        assert "START" not in server.commands
    assert client.state == DeviceState.UNCONFIGURED


@pytest.mark.parametrize(("mode", "rate"), [("native", "1925.926"), ("avanti", "2148.148")])
def test_rate_mismatch_refused_with_both_numbers(mode, rate):
    with TrignoSimServer(rate_mode=mode, realtime=False, max_frames=0) as server:
        client = TrignoClient(
            "127.0.0.1", server.command_port, server.emg_port, expected_rate_hz=2000.0
        )
        with pytest.raises(DeviceError, match=rf"{rate} Hz.*2000\.000 Hz"):
            client.start()
        assert "START" not in server.commands


def test_rate_accepted_when_it_matches_the_configuration():
    with TrignoSimServer(rate_mode="native", realtime=False, max_frames=2) as server:
        client = TrignoClient(
            "127.0.0.1", server.command_port, server.emg_port, expected_rate_hz=1925.926
        )
        client.start()
        client.stop()
    assert client.sample_rate_hz == pytest.approx(26 / 0.0135)


@pytest.mark.parametrize(
    ("command", "reply", "pattern"),
    [
        ("MAX SAMPLES EMG?", "twenty-seven", r"'twenty-seven'.*'MAX SAMPLES EMG\?'"),
        ("FRAME INTERVAL?", "CANNOT COMPLETE", r"'CANNOT COMPLETE'.*'FRAME INTERVAL\?'"),
        ("UPSAMPLE ON", "INVALID COMMAND", r"'INVALID COMMAND'.*'UPSAMPLE ON'"),
        ("SENSOR 2 PAIRED?", "MAYBE", r"'MAYBE'.*'SENSOR 2 PAIRED\?'"),
        ("SENSOR 2 STARTINDEX?", "17", r"17.*'SENSOR 2 STARTINDEX\?'.*1\.\.16"),
        ("SENSOR 3 STARTINDEX?", "1", r"slots 1 and 3 both report STARTINDEX 1"),
        ("START", "CANNOT COMPLETE", r"'CANNOT COMPLETE'.*'START'"),
    ],
)
def test_malformed_command_reply_is_a_clear_error(command, reply, pattern):
    with TrignoSimServer(reply_overrides={command: reply}, realtime=False, max_frames=0) as server:
        client = TrignoClient("127.0.0.1", server.command_port, server.emg_port)
        with pytest.raises(P.TrignoProtocolError, match=pattern):
            client.start()
    assert client.state == DeviceState.UNCONFIGURED


def test_server_stopped_mid_stream_is_a_fault_without_gap():
    with TrignoSimServer(source=CountingSource(), fragment_sizes="random") as server:
        client = TrignoClient("127.0.0.1", server.command_port, server.emg_port)
        client.start()
        assert server.wait_frames(8)
        server.inject_stop()
        statuses, data = collect(client, 10**9)
        rows_sent = server.rows_sent
        assert statuses[-1] == IoStatus.FAULT
        assert client.state == DeviceState.FAULT
        assert "STOPPED" in (client.fault_reason() or "")
        # Once faulted, it stays faulted: nothing is silently resumed.
        assert client.read()[0] == IoStatus.FAULT
        client.stop()
    assert IoStatus.ERROR not in statuses
    assert 0 < len(data) <= rows_sent
    # What did arrive is the contiguous start of the stream, bit-exact.
    assert np.array_equal(data, expected_counting(0, len(data), (1, 2, 3, 4)))
    assert client.stats["gaps"] == 0


def test_disconnect_mid_row_is_a_fault_and_the_partial_row_is_counted():
    with TrignoSimServer(source=CountingSource()) as server:
        client = TrignoClient("127.0.0.1", server.command_port, server.emg_port)
        client.start()
        assert server.wait_frames(5)
        server.inject_disconnect(partial_bytes=10)
        statuses, data = collect(client, 10**9)
        rows_sent = server.rows_sent
        client.stop()
    assert statuses[-1] == IoStatus.FAULT
    assert "closed" in (client.fault_reason() or "")
    assert len(data) == rows_sent  # every whole row sent before the drop arrived
    assert np.array_equal(data, expected_counting(0, rows_sent, (1, 2, 3, 4)))
    assert client.stats["partial_bytes_discarded"] == 10
    assert client.stats["bytes"] == 64 * rows_sent + 10


def test_buffer_overflow_is_a_counted_gap_never_bridged():
    n_sent = 27 * 20
    with TrignoSimServer(source=CountingSource(), realtime=False, max_frames=20) as server:
        client = TrignoClient("127.0.0.1", server.command_port, server.emg_port, buffer_s=0.05)
        client.start()  # buffer: 0.05 s × 2000 Hz = 100 rows
        assert wait_until(lambda: client.stats["rows"] == n_sent)
        status, data = client.read()
        status_after, after = client.read()
        client.stop()
    assert status == IoStatus.ERROR  # the samples returned follow a gap
    assert len(data) == 100
    assert client.stats["dropped_rows"] == n_sent - 100
    assert client.stats["gaps"] >= 1
    assert np.array_equal(data, expected_counting(n_sent - 100, 100, (1, 2, 3, 4)))
    assert (status_after, len(after)) == (IoStatus.OK, 0)


def test_read_honours_max_samples_and_keeps_order():
    with TrignoSimServer(source=CountingSource(), realtime=False, max_frames=4) as server:
        client = TrignoClient("127.0.0.1", server.command_port, server.emg_port)
        client.start()
        assert wait_until(lambda: client.stats["rows"] == 108)
        assert client.read(max_samples=0)[1].shape == (0, 4)
        assert client.read(max_samples=-3)[1].shape == (0, 4)  # never raises inside the tick
        first = client.read(max_samples=10)[1]
        rest = client.read()[1]
        client.stop()
    assert len(first) == 10 and len(rest) == 98
    assert np.array_equal(np.concatenate([first, rest]), expected_counting(0, 108, (1, 2, 3, 4)))


def test_read_before_start_is_an_error_not_an_exception():
    client = TrignoClient("127.0.0.1")
    status, data = client.read()
    assert status == IoStatus.ERROR and data.shape == (0, 4)


def test_unreachable_server_names_host_and_port():
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    client = TrignoClient("127.0.0.1", command_port=port, timeout_s=0.5)
    with pytest.raises(DeviceError, match=rf"command port 127\.0\.0\.1:{port}"):
        client.start()


@pytest.mark.parametrize(
    ("kwargs", "pattern"),
    [
        ({"channels": (0, 1)}, "channels"),
        ({"channels": (1, 1)}, "repeat"),
        ({"channels": ()}, "at least one"),
        ({"command_port": 70000}, "command_port"),
        ({"expected_rate_hz": -1.0}, "expected_rate_hz"),
    ],
)
def test_client_parameters_validated(kwargs, pattern):
    with pytest.raises(ValueError, match=pattern):
        TrignoClient("127.0.0.1", **kwargs)


# ----------------------------------------------------------------- simulated server itself
def test_server_protocol_answers():
    with (
        TrignoSimServer(paired_slots=(1, 2), realtime=False, max_frames=3) as server,
        socket.create_connection(("127.0.0.1", server.command_port), timeout=2.0) as sock,
    ):
        splitter, pending = P.MessageSplitter(), list[str]()
        assert P.is_banner(recv_message(sock, splitter, pending))

        def ask(cmd: str) -> str:
            sock.sendall(P.format_command(cmd))
            return recv_message(sock, splitter, pending)

        assert ask("FOO BAR") == "INVALID COMMAND"
        assert ask("SENSOR 2 PAIRED?") == "YES"
        assert ask("SENSOR 3 PAIRED?") == "NO"
        assert ask("SENSOR 3 STARTINDEX?") == "CANNOT COMPLETE"
        assert ask("SENSOR 17 PAIRED?") == "INVALID COMMAND"
        assert ask("SENSOR 1 CHANNEL 1 RATE?") == "2000.000"
        with socket.create_connection(("127.0.0.1", server.emg_port), timeout=2.0) as emg:
            assert wait_until(lambda: server._emg_conn is not None)
            assert ask("START") == "OK"
            want = 3 * 27 * 64
            buf = b""
            while len(buf) < want:
                chunk = emg.recv(want - len(buf))
                assert chunk
                buf += chunk
            assert server.wait_idle()
        assert ask("UPSAMPLE OFF") == "OK"  # settings allowed again after max_frames
        ask("QUIT")
        assert sock.recv(16) == b""  # QUIT closes the command connection
    rows = np.frombuffer(buf, "<f4").reshape(-1, 16)
    assert rows.shape == (81, 16)
    assert not rows[:, 2:].any()  # unpaired slots carry nothing


def test_server_parameters_validated():
    with pytest.raises(ValueError, match="rate_mode"):
        TrignoSimServer(rate_mode="fast")
    with pytest.raises(ValueError, match="start_indices"):
        TrignoSimServer(start_indices={1: 2, 2: 2})
    with pytest.raises(ValueError, match="fragment_sizes"):
        TrignoSimServer(fragment_sizes=0)


def test_synthetic_source_amplitude_and_spectrum():
    src = SyntheticSource(seed=1, n_active=4)
    x = np.concatenate([src(27) for _ in range(1500)])  # 20.25 s at 2000 Hz
    assert x.shape == (40500, 16) and x.dtype == np.float32
    rms = np.sqrt(np.mean(x.astype(np.float64) ** 2, axis=0))
    assert np.all(rms[4:] == pytest.approx(5e-6, rel=0.05))  # noise floor only
    # Active slots: modulated between 5 % and 100 % of 0.5 mV.
    assert np.all((rms[:4] > 1e-4) & (rms[:4] < 0.5e-3))
    # Median frequency of the shaped noise: about 95 Hz for this shaping filter (docs/subject-model.md measures 92 Hz).
    f = np.fft.rfftfreq(len(x), 1 / 2000.0)
    p = np.abs(np.fft.rfft(x[:, 0].astype(np.float64))) ** 2
    median_hz = f[np.searchsorted(np.cumsum(p), p.sum() / 2)]
    assert 75.0 < median_hz < 120.0
    again = SyntheticSource(seed=1, n_active=4)
    assert np.array_equal(np.concatenate([again(27) for _ in range(1500)]), x)


@pytest.mark.skipif(not REAL_EMG.is_dir(), reason="../shared/data/real-emg is absent")
def test_file_source_replays_real_emg_through_client():
    path = REAL_EMG / "emg_bursts.npz"
    raw = np.load(path)["emg_v"].astype(np.float64)
    src = FileSource(path)  # 1000 Hz -> resampled by the server to 2000 Hz
    with TrignoSimServer(
        source=src, fragment_sizes="random", realtime=False, max_frames=100
    ) as server:
        client = TrignoClient("127.0.0.1", server.command_port, server.emg_port)
        client.start()
        _, data = collect(client, 2700)
        client.stop()
    reference = FileSource(path)
    reference.prepare(2000.0)
    expected = np.concatenate([reference(27) for _ in range(100)])[:, :4]
    assert np.array_equal(data, expected.astype(np.float64))
    # Upsampling by 2 keeps the signal: the stream's RMS over the first 1.35 s matches the file's.
    n = 1350
    assert np.sqrt(np.mean(data[:, 0] ** 2)) == pytest.approx(
        np.sqrt(np.mean(raw[:n] ** 2)), rel=0.1
    )
    # Copy j of the single channel starts j/4 of the way into the recording.
    reference.prepare(1000.0)
    first = reference(1)[0]
    assert first[1] == np.float32(raw[len(raw) // 4])
    assert first[3] == np.float32(raw[3 * len(raw) // 4])


@pytest.mark.skipif(not REAL_EMG.is_dir(), reason="../shared/data/real-emg is absent")
def test_file_source_resamples_to_native_rate():
    src = FileSource(REAL_EMG / "emg_fatigue.npz")
    src.prepare(26 / 0.0135)
    assert src.fs_hz == pytest.approx(1925.926, abs=1e-3)  # 52/27 of 1000 Hz


def test_file_source_rejects_bad_files(tmp_path):
    bad = tmp_path / "bad.npz"
    np.savez(bad, emg=np.zeros(10))
    with pytest.raises(ValueError, match="emg_v"):
        FileSource(bad)
    with pytest.raises(ValueError, match="no such file"):
        FileSource(tmp_path / "missing.npz")


def test_main_argument_errors_exit_2(tmp_path):
    for argv in (
        ["--slots", "0,17"],
        ["--command-port", "x"],
        ["--source", str(tmp_path / "no.npz")],
    ):
        with pytest.raises(SystemExit) as info:
            main(argv)
        assert info.value.code == 2


def test_main_serves_and_reports_where(capsys):
    assert main(["--command-port", "0", "--emg-port", "0", "--duration-s", "0.05"]) == 0
    out = capsys.readouterr().out
    assert "commands on 127.0.0.1:" in out and "EMG on 127.0.0.1:" in out and "2000.000 Hz" in out
