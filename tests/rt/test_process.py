"""RT process and RtClient against a fake tick (imported by the spawned child from this file)."""

from __future__ import annotations

import math
import multiprocessing as mp
import os
import signal
import time
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from backend.rt.channel import ChannelClosed, CommandTimeout, make_channel
from backend.rt.process import OVERRUN_LIMIT_S, RtClient, RtNotRunning, RtStartError
from core.telemetry import FIELDS, ROW_WIDTH, SafetyFlag

FAKE = "tests.rt.test_process:build_fake_tick"
DT_S = 5e-4
T_COL = FIELDS["t_s"].start
FLAGS_COL = FIELDS["flags"].start


class FakeTick:
    """Tick double: t_s advances by DT_S per step; commands echo, emit events, e-stop.

    With ``estop_file`` it appends a line per e-stop (``estop <reason>``) and, on close, the
    number of steps it ran after the first e-stop (``closed <n>``).
    """

    dt = DT_S

    def __init__(self, estop_file: str | None, slow_step_s: float,
                 crash_after_steps: int | None = None, block: int = 1) -> None:
        self.crash_after_steps = crash_after_steps
        self.block = block
        if block > 1:  # like the real tick: `block` samples per step in `rows`, row = rows[-1]
            self.rows = np.zeros((block, ROW_WIDTH))
        self.row = self.rows[-1] if block > 1 else np.zeros(ROW_WIDTH)
        self.n = 0
        self.events: list[dict[str, Any]] = []
        self.estop = False
        self.steps_after_estop = 0
        self.shutdown_requested = False
        self.estop_file = estop_file
        self.slow_step_s = slow_step_s

    stall_s = 0.0

    def step(self) -> None:
        if self.stall_s:
            time.sleep(self.stall_s)
            self.stall_s = 0.0
        self.n += 1
        if self.crash_after_steps is not None and self.n > self.crash_after_steps:
            raise ZeroDivisionError("fake tick blew up")
        if self.block > 1:
            self.rows[:, T_COL] = (self.n - 1) * self.block * DT_S + DT_S * np.arange(
                1, self.block + 1)
        self.row[T_COL] = self.n * self.block * DT_S
        self.row[FLAGS_COL] = float(SafetyFlag.ESTOP) if self.estop else 0.0
        if self.estop:
            self.steps_after_estop += 1
        if self.slow_step_s:
            end = time.perf_counter() + self.slow_step_s
            while time.perf_counter() < end:
                pass

    def _log(self, line: str) -> None:
        if self.estop_file:
            with open(self.estop_file, "a") as f:
                f.write(line + "\n")

    def command(self, cmd: dict[str, Any]) -> dict[str, Any]:
        kind = cmd.get("type")
        if kind == "echo":
            return {"ok": True, "echo": cmd.get("value"), "n": self.n}
        if kind == "emit":
            for i in range(int(cmd["count"])):
                self.events.append({"type": "test", "i": i, "t_wall": time.time()})
            return {"ok": True}
        if kind == "estop":
            reason = str(cmd.get("reason"))
            self.estop = True
            self.events.append({"type": "estop", "reason": reason, "t_wall": time.time()})
            self._log(f"estop {reason}")
            return {"ok": True, "estop": True}
        if kind == "stall":  # the next step takes this long (a starved RT process)
            self.stall_s = float(cmd["s"])
            return {"ok": True}
        if kind == "reset":
            self.estop = False
            self.events.append({"type": "reset", "t_wall": time.time()})
            return {"ok": True, "estop": False}
        if kind == "shutdown":
            self.estop = True
            self.shutdown_requested = True
            self._log("shutdown")
            return {"ok": True}
        if kind == "status":
            return {"ok": True, "status": self.status}
        return {"ok": False, "error": f"unknown command type {kind!r}"}

    def drain_events(self) -> list[dict[str, Any]]:
        ev, self.events = self.events, []
        return ev

    @property
    def status(self) -> dict[str, Any]:
        return {"rig": "fake", "estop": self.estop, "t_loop_s": self.n * DT_S}

    def close(self) -> None:
        self._log(f"closed {self.steps_after_estop}")


def build_fake_tick(rig: str, clock: Any = None, time_scale: float = 1.0,
                    estop_file: str | None = None, fail: str | None = None,
                    slow_step_s: float = 0.0, crash_after_steps: int | None = None,
                    block: int = 1) -> FakeTick:
    if fail:
        raise ValueError(f"fake tick refused: {fail}")
    assert clock is not None and isinstance(clock.now(), float)
    return FakeTick(estop_file, slow_step_s, crash_after_steps, block)


def _until(cond, timeout_s: float = 10.0):
    """Poll `cond` (real processes: there is no virtual clock to step) until truthy or timeout."""
    deadline = time.monotonic() + timeout_s
    while True:
        value = cond()
        if value or time.monotonic() > deadline:
            return value
        time.sleep(0.01)


def _collect(client: RtClient, into: list[dict[str, Any]]) -> list[dict[str, Any]]:
    into.extend(client.poll_events())
    return into


def _client(**kw: Any) -> RtClient:
    kw.setdefault("realtime", False)  # the test runner's CPUs are shared
    kw.setdefault("ring_seconds", 5.0)
    return RtClient("sim", tick_factory=FAKE, **kw)


def _shm_exists(name: str) -> bool:
    return os.path.exists(f"/dev/shm/{name}")


def _exited(pid: int) -> bool:
    try:
        with open(f"/proc/{pid}/status") as f:
            return any(line.startswith("State:") and "Z" in line.split()[1] for line in f)
    except FileNotFoundError:
        return True


# ---------------------------------------------------------------- channel (both ends here)
def test_channel_answers_are_matched_to_requests_by_id_even_after_a_timeout() -> None:
    import threading

    server = make_channel()
    rt = server.rt_end
    log: list[tuple[int, dict[str, Any]]] = []

    def rt_side() -> None:
        # Hold the first request until the second has arrived, then answer both in order:
        # the late answer to #1 must not be taken for the answer to #2.
        pending: list[tuple[int, dict[str, Any]]] = []
        while len(pending) < 2:
            msg = rt.poll()
            if msg is None:
                time.sleep(0.001)
                continue
            pending.append(msg)
            log.append(msg)
        for req_id, cmd in pending:
            rt.respond(req_id, {"ok": True, "value": cmd["value"]})

    thread = threading.Thread(target=rt_side)
    thread.start()
    try:
        with pytest.raises(CommandTimeout, match="'echo'"):
            server.request({"type": "echo", "value": 1}, timeout_s=0.05)
        assert server.request({"type": "echo", "value": 2}, timeout_s=5.0) == {"ok": True,
                                                                               "value": 2}
    finally:
        thread.join(5.0)
    assert [cmd["value"] for _, cmd in log] == [1, 2]
    assert log[0][0] != log[1][0]
    with pytest.raises(ValueError, match="cmd must be a dict"):
        server.request({"value": 3})
    with pytest.raises(ValueError, match="timeout_s"):
        server.request({"type": "echo"}, timeout_s=0)
    server.close()


def test_channel_events_never_block_and_drops_are_counted() -> None:
    server = make_channel(events_maxsize=4)
    rt = server.rt_end
    accepted = [rt.emit({"type": "test", "i": i}) for i in range(10)]
    assert accepted == [True] * 4 + [False] * 6
    assert rt.events_dropped == 6 and rt.events_sent == 4
    got: list[dict[str, Any]] = []
    _until(lambda: got.extend(server.poll_events()) or len(got) >= 4)  # type: ignore[func-returns-value]
    assert [e["i"] for e in got] == [0, 1, 2, 3]
    assert rt.emit({"type": "test", "i": 10})  # room again once the server has read
    rt.close(flush=False)
    server.close()


def test_channel_reports_a_closed_peer() -> None:
    server = make_channel()
    rt = server.rt_end
    server._conn.close()  # what the kernel does to a dead server's end of the pipe
    with pytest.raises(ChannelClosed):
        rt.poll()
    rt.close(flush=False)
    server.close()
    server2 = make_channel()
    server2.rt_end._conn.close()  # ... and to a dead RT process's end
    with pytest.raises(ChannelClosed):
        server2.request({"type": "status"}, timeout_s=1.0)
    server2.close()


# ---------------------------------------------------------------- RT process
def test_start_command_round_trip_rows_events_timing_and_clean_shutdown() -> None:
    client = _client()
    client.start()
    try:
        assert client.alive and client.info["period_s"] == pytest.approx(DT_S)
        assert client.info["overrun_limit_ticks"] == math.ceil(OVERRUN_LIMIT_S / DT_S)
        assert client.latest() is not None  # start() returns once the loop has run

        answer = client.send({"type": "echo", "value": 41})
        assert answer["ok"] is True and answer["echo"] == 41 and answer["n"] >= 1
        assert client.send({"type": "nope"})["ok"] is False

        rows, cursor, lost = client.read_new(0)
        _until(lambda: client.write_count > cursor + 200)
        more, cursor2, lost2 = client.read_new(cursor)
        t = np.concatenate([rows, more])[:, T_COL]
        assert lost == lost2 == 0 and t.size == cursor2 > 200
        np.testing.assert_allclose(np.diff(t), DT_S, rtol=1e-9)  # every tick, in order
        assert t[0] == pytest.approx(DT_S)

        assert client.send({"type": "emit", "count": 3})["ok"]
        got: list[dict[str, Any]] = []
        _until(lambda: len(_collect(client, got)) >= 3)
        assert [e["i"] for e in got if e["type"] == "test"] == [0, 1, 2]

        timing = _until(lambda: (tm := client.timing())["ticks"] > 0 and tm)
        assert timing["alive"] and timing["ticks"] > 0 and timing["period_s"] == pytest.approx(DT_S)
        assert timing["lateness_max_us"] >= timing["lateness_p99_us"] >= timing["lateness_p50_us"]
        assert timing["events_dropped"] == 0 and not timing["sched_fifo"]
        ring = client.ring_name
    finally:
        client.shutdown()
    assert not client.alive and client.exitcode == 0
    assert not any(e["type"] == "fault" for e in client.poll_events())
    assert ring is not None and not _shm_exists(ring)
    with pytest.raises(RtNotRunning):
        client.send({"type": "echo"})


def test_a_tick_producing_four_rows_per_step_is_paced_per_robot_period() -> None:
    client = _client(block=4)
    client.start()
    try:
        assert client.info["block"] == 4
        assert client.info["period_s"] == pytest.approx(4 * DT_S)
        _until(lambda: client.write_count > 400)
        rows, cursor, lost = client.read_new(0)
        assert lost == 0 and cursor == rows.shape[0] > 400 and cursor % 4 == 0
        np.testing.assert_allclose(rows[:, T_COL], DT_S * np.arange(1, cursor + 1), rtol=1e-12)
    finally:
        client.shutdown()


def test_failure_to_build_the_tick_carries_the_child_exception() -> None:
    client = _client(fail="no such rig 'moon'")
    with pytest.raises(RtStartError, match="fake tick refused: no such rig 'moon'") as info:
        client.start()
    assert "ValueError" in str(info.value)
    assert not client.alive


def test_kill_9_of_the_rt_process_reports_one_fault(tmp_path: Path) -> None:
    client = _client()
    client.start()
    try:
        pid = client.pid
        assert pid is not None
        os.kill(pid, signal.SIGKILL)
        assert _until(lambda: not client.alive)
        assert client.exitcode == -signal.SIGKILL
        faults = [e for e in client.poll_events() if e["type"] == "fault"]
        assert len(faults) == 1
        assert faults[0]["reason"] == f"RT process died (exit code {-signal.SIGKILL})"
        assert "t_wall" in faults[0]
        assert client.poll_events() == []  # reported once
        with pytest.raises(RtNotRunning, match="exit code -9"):
            client.send({"type": "echo"})
        assert client.latest() is not None  # the server can still flush what was recorded
    finally:
        client.shutdown()


def test_sigterm_goes_safe_then_exits(tmp_path: Path) -> None:
    log = tmp_path / "estop.log"
    client = _client(estop_file=str(log))
    client.start()
    try:
        assert client.pid is not None
        os.kill(client.pid, signal.SIGTERM)
        assert _until(lambda: not client.alive)
        assert client.exitcode == 0
        lines = log.read_text().splitlines()
        assert lines[0] == "estop RT process terminated"
        assert lines[-1].startswith("closed ") and int(lines[-1].split()[1]) >= 1
    finally:
        client.shutdown()


def test_a_crashing_tick_estops_reports_and_the_client_sees_the_death(tmp_path: Path) -> None:
    log = tmp_path / "estop.log"
    client = _client(estop_file=str(log), crash_after_steps=2000)
    client.start()
    try:
        assert _until(lambda: not client.alive)
        assert client.exitcode == 1
        got: list[dict[str, Any]] = []
        _until(lambda: sum(e["type"] == "fault" for e in _collect(client, got)) >= 2)
        reasons = [e["reason"] for e in got if e["type"] == "fault"]
        assert reasons == ["RT loop crashed: ZeroDivisionError: fake tick blew up",
                           "RT process died (exit code 1)"]
        assert log.read_text().splitlines()[0] == "estop RT loop crashed"
    finally:
        client.shutdown()


def test_consecutive_overruns_estop_with_reason_overrun(tmp_path: Path) -> None:
    # Each step takes 1.5 ms against a 0.5 ms period: every tick after the first misses.
    client = _client(slow_step_s=1.5e-3, overrun_limit_ticks=20)
    client.start()
    try:
        got: list[dict[str, Any]] = []
        _until(lambda: any(e["type"] == "estop" for e in _collect(client, got)))
        assert [e["reason"] for e in got if e["type"] == "estop"] == ["overrun"]
        timing = _until(lambda: (tm := client.timing())["overrun_estops"] and tm)
        assert timing["overrun_estops"] == 1 and timing["misses"] >= 20
        assert timing["max_consecutive_misses"] >= 20
    finally:
        client.shutdown()


def _intermediate_server(tmp: str) -> None:
    """Plays the server: starts an RtClient, reports the RT pid, then waits to be killed."""
    client = _client(estop_file=os.path.join(tmp, "estop.log"))
    client.start()
    Path(tmp, "rt.pid.tmp").write_text(str(client.pid))
    os.replace(os.path.join(tmp, "rt.pid.tmp"), os.path.join(tmp, "rt.pid"))
    time.sleep(120)


def test_rt_process_goes_safe_and_exits_when_the_server_dies(tmp_path: Path) -> None:
    ctx = mp.get_context("spawn")
    server = ctx.Process(target=_intermediate_server, args=(str(tmp_path),))
    server.start()
    try:
        pid_file = tmp_path / "rt.pid"
        assert _until(pid_file.exists, timeout_s=30.0), "the intermediate never started RT"
        rt_pid = int(pid_file.read_text())
        assert not _exited(rt_pid)
        os.kill(server.pid, signal.SIGKILL)  # type: ignore[arg-type]
        server.join(5.0)
        assert _until(lambda: _exited(rt_pid), timeout_s=5.0), "RT process outlived the server"
        lines = (tmp_path / "estop.log").read_text().splitlines()
        assert lines[0] == "estop server process died"
        # It kept ticking in the safe state before closing the devices.
        assert lines[-1].startswith("closed ") and int(lines[-1].split()[1]) >= 1
    finally:
        if server.is_alive():
            server.kill()
            server.join()


def test_bad_arguments_name_the_parameter() -> None:
    with pytest.raises(ValueError, match="time_scale"):
        RtClient(time_scale=0)
    with pytest.raises(ValueError, match="tick_factory"):
        RtClient(tick_factory="backend.rt.tick.build_tick")
    with pytest.raises(ValueError, match="ring_seconds"):
        RtClient(ring_seconds=float("inf"))
    with pytest.raises(ValueError, match="rig"):
        RtClient(rig="")
    with pytest.raises(ValueError, match="overrun_limit_ticks"):
        RtClient(overrun_limit_ticks=-1)
    client = RtClient()
    with pytest.raises(RtNotRunning, match="start"):
        client.send({"type": "status"})
    client.shutdown()  # harmless before start


# ---------------------------------------------------------------- e-stop word, deadlines, watchdog
def test_estop_word_is_delivered_while_a_command_holds_the_channel() -> None:
    # A command in flight holds the channel's lock (up to its 2 s timeout); the e-stop must not
    # queue behind it.
    client = _client()
    client.start()
    try:
        channel = client._channel
        assert channel is not None
        with channel._lock:  # what a request waiting for its answer holds
            t0 = time.monotonic()
            assert client.latch_estop("pedal", timeout_s=1.0)
            latency_s = time.monotonic() - t0
        assert latency_s < 0.25, latency_s
        got: list[dict[str, Any]] = []
        _until(lambda: any(e["type"] == "estop" for e in _collect(client, got)))
        assert [e["reason"] for e in got if e["type"] == "estop"] == ["pedal"]
        assert client.send({"type": "status"})["status"]["estop"] is True
        # a reason longer than the word carries is truncated, not refused
        assert client.latch_estop("x" * 10_000, timeout_s=1.0)
    finally:
        client.shutdown()
    with pytest.raises(RtNotRunning):
        client.latch_estop("after shutdown")


def test_a_command_whose_answer_timed_out_never_runs_later() -> None:
    client = _client()
    client.start()
    try:
        assert client.send({"type": "stall", "s": 0.6})["ok"]  # the next step hangs 0.6 s
        time.sleep(0.05)
        with pytest.raises(CommandTimeout):
            client.send({"type": "emit", "count": 3}, timeout_s=0.2)
        time.sleep(0.6)  # the loop has served the late command by now
        got = client.poll_events()
        assert [e for e in got if e["type"] == "test"] == []
        ack = client.send({"type": "emit", "count": 1}, timeout_s=2.0)  # in time: it runs
        assert ack["ok"]
        got = _until(lambda: [e for e in _collect(client, []) if e["type"] == "test"])
        assert len(got) == 1
    finally:
        client.shutdown()


class _StubPacer:
    period_s = DT_S
    consecutive_misses = 0


class _StubChannel:
    events_sent = events_dropped = 0

    def __init__(self) -> None:
        self.events: list[dict[str, Any]] = []

    def poll(self) -> None:
        return None

    def emit(self, event: dict[str, Any]) -> bool:
        self.events.append(event)
        return True


def _stub_loop(limit: int) -> Any:
    from backend.rt.process import RtOptions, _Loop

    opts = RtOptions(ring_name="-", status_name="-", parent_pid=os.getppid(),
                     overrun_limit_ticks=limit, parent_check_s=1e9, publish_every_s=1e9)
    return _Loop(opts, _StubChannel(), FakeTick(None, 0.0), None, None, _StubPacer(), 1,  # type: ignore[arg-type]
                 [False])


def test_reset_is_refused_while_the_overrun_persists_and_the_watchdog_rearms_at_once() -> None:
    loop = _stub_loop(limit=20)
    loop.pacer.consecutive_misses = 25
    loop.service()
    assert loop.overrun_estops == 1 and loop.tick.estop
    refused = loop._deadline_command({"type": "reset"})
    assert not refused["ok"] and "still overrunning" in refused["error"]
    assert loop.tick.estop
    # behind, but below the limit: the reset is accepted ...
    loop.pacer.consecutive_misses = 5
    assert loop._deadline_command({"type": "reset"})["ok"]
    assert not loop.tick.estop
    # ... and an overrun that builds up again without one met deadline trips again
    loop.pacer.consecutive_misses = 21
    loop.service()
    assert loop.overrun_estops == 2 and loop.tick.estop


def test_commands_past_their_deadline_are_dropped_by_the_rt_side() -> None:
    from backend.rt.channel import DEADLINE_KEY

    loop = _stub_loop(limit=0)
    late = loop._deadline_command({"type": "emit", "count": 2, DEADLINE_KEY: time.monotonic() - 1})
    assert late["late"] and not late["ok"] and "deadline" in late["error"]
    assert loop.tick.events == []
    ok = loop._deadline_command({"type": "emit", "count": 2, DEADLINE_KEY: time.monotonic() + 5})
    assert ok["ok"] and len(loop.tick.events) == 2


# ----------------------------------------------------------------------------- e-stop ordering
def _loop_with_word() -> tuple[Any, Any]:
    from backend.rt.estop_word import EstopWord

    word = EstopWord()
    loop = _stub_loop(limit=0)
    loop.estop_word = EstopWord(word.name)  # the RT side attaches, as in rt_main
    return loop, word


def test_a_reset_sent_before_an_e_stop_never_clears_it() -> None:
    loop, word = _loop_with_word()
    try:
        stamp = word.request_seq()  # the reset is sent ...
        seq = word.request("pressed after the reset")  # ... then the e-stop is posted
        loop.take_estop()  # the next pass takes the e-stop before serving the command queue
        assert word.acked(seq) and loop.tick.estop
        refused = loop._deadline_command({"type": "reset", "estop_seq": stamp})
        assert not refused["ok"] and refused["estop_newer"]
        assert loop.tick.estop
        # an e-stop posted but not yet taken when the older reset is served: latched, kept
        stamp = word.request_seq()
        seq = word.request("not yet taken")
        assert not loop._deadline_command({"type": "reset", "estop_seq": stamp})["ok"]
        assert word.acked(seq) and loop.tick.estop
        # a reset sent after the e-stop clears it
        assert loop._deadline_command({"type": "reset", "estop_seq": word.request_seq()})["ok"]
        assert not loop.tick.estop
    finally:
        loop.estop_word.close()
        word.close()


def test_the_rt_client_stamps_a_reset_with_the_e_stop_request_number(monkeypatch) -> None:
    from backend.rt.estop_word import EstopWord
    from backend.rt.process import RtClient

    client = RtClient(rig="sim")
    sent: list[dict[str, Any]] = []

    class _Chan:
        def request(self, cmd: dict[str, Any], timeout_s: float) -> dict[str, Any]:
            sent.append(cmd)
            return {"ok": True}

    client._channel = _Chan()  # type: ignore[assignment]
    client._estop_word = EstopWord()
    monkeypatch.setattr(RtClient, "alive", property(lambda self: True))
    try:
        client._estop_word.request("one")
        client.send({"type": "reset"})
        assert sent[-1]["estop_seq"] == 1 == client.estop_seq()
    finally:
        client._estop_word.close()


def test_an_e_stop_is_acknowledged_only_once_latched_and_retried_otherwise() -> None:
    loop, word = _loop_with_word()
    try:
        real = loop.tick.command
        loop.tick.command = lambda cmd: (_ for _ in ()).throw(RuntimeError("bus error"))
        seq = word.request("first try fails")
        loop.take_estop()
        assert not word.acked(seq) and loop.estop_word.pending()  # not acked, taken again
        loop.tick.command = real
        loop.take_estop()
        assert word.acked(seq) and loop.tick.estop
    finally:
        loop.estop_word.close()
        word.close()


def test_an_e_stop_posted_while_the_rt_process_starts_is_latched() -> None:
    from backend.rt.estop_word import EstopWord

    word = EstopWord()
    try:
        word.request("pressed during start-up")
        rt_side = EstopWord(word.name)  # attached after the request
        try:
            assert rt_side.pending()
        finally:
            rt_side.close()
    finally:
        word.close()


@pytest.mark.parametrize("kind", ["stop", "estop", "shutdown"])
def test_stop_estop_and_shutdown_are_never_dropped_for_lateness(kind: str) -> None:
    from backend.rt.channel import DEADLINE_KEY

    loop = _stub_loop(limit=0)
    seen: list[dict[str, Any]] = []
    real = loop.tick.command
    loop.tick.command = lambda cmd: (seen.append(cmd), real(cmd))[1]
    resp = loop._deadline_command({"type": kind, "reason": "late", DEADLINE_KEY: time.monotonic() - 1})
    assert not resp.get("late") and [c["type"] for c in seen] == [kind]
    assert DEADLINE_KEY not in seen[0]
