"""Real-time loop timing: deadline misses, lateness and tick compute time of the RT process.

    python benchmarks/rt_loop.py [--json] [--duration-s 60] [--with-server] [--fake-tick]
                                 [--block 4|1] [--ws-clients 50] [--runs 3]
                                 [--fake-work-us 300 --period-us 2000] [--floor-s 20]

Runs an :class:`~backend.rt.process.RtClient` on the simulated rig at time scale 1 (the real tick
from ``backend.rt.tick``; a trivial stand-in tick, with a printed note, when the real one cannot
be built), reads the ring like the recorder does, and reports the RT process's own figures:

* deadline-miss rate: ticks whose wake-up was more than one period (500 µs) after its deadline,
* lateness (wake-up − deadline) p50 / p99 / max in µs,
* tick compute time (loop body: step + ring push + housekeeping) p50 / p99 / max in µs,
* the worst passes (the RT process's slow-pass record): compute split into step and service,
  the RT thread's CPU time over the pass and over the wait before it, lateness, the command
  served and the events emitted. A late pass whose wait used no CPU was not running (a stall
  outside the process); a pass whose CPU time equals its compute time computed that long.

``--with-server`` instead starts ``python -m backend.cli serve --rig sim`` (when the server
package is importable) with ``MYOSEEK_RT_BLOCK=--block``, logs in, starts a trial, keeps
``--ws-clients`` websocket clients (default 1) reading ``/ws/live`` at the server's frame rate
(30 Hz), and reports the server's RT figures from ``GET /api/status``. ``--runs N`` repeats the
whole measurement N times in a row and reports each run.

Targets (issue 12): misses <= 0.01 %, p99 lateness <= 100 µs, in every run.
"""

from __future__ import annotations

import argparse
import json
import sys
import threading
import time
from pathlib import Path
from typing import Any

import numpy as np

from core.telemetry import FIELDS, ROW_WIDTH

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _server import SimServer  # noqa: E402

TARGET_MISS_RATE = 1e-4
TARGET_P99_LATENESS_US = 100.0
REAL_TICK = "backend.rt.tick:build_tick"
BENCH_TICK = "rt_loop:build_bench_tick"  # this file; the spawned child finds it on sys.path


class BenchTick:
    """Stand-in tick: fills t_s and a few columns, optionally spins ``work_us`` per step."""

    dt = 5e-4

    def __init__(self, work_us: float) -> None:
        self.row = np.zeros(ROW_WIDTH)
        self.n = 0
        self.work_s = work_us * 1e-6
        self.events: list[dict[str, Any]] = []
        self.shutdown_requested = False
        self._t = FIELDS["t_s"].start
        self._emg = FIELDS["emg_v"]

    def step(self) -> None:
        self.n += 1
        self.row[self._t] = self.n * self.dt
        self.row[self._emg] = self.n % 7
        if self.work_s:
            end = time.perf_counter() + self.work_s
            while time.perf_counter() < end:
                pass

    def command(self, cmd: dict[str, Any]) -> dict[str, Any]:
        if cmd.get("type") == "shutdown":
            self.shutdown_requested = True
        return {"ok": True}

    def drain_events(self) -> list[dict[str, Any]]:
        ev, self.events = self.events, []
        return ev


def build_bench_tick(rig: str, clock: Any = None, time_scale: float = 1.0,
                     work_us: float = 0.0) -> BenchTick:
    return BenchTick(work_us)


# ---------------------------------------------------------------------- RtClient run
def _start_client(args: argparse.Namespace, notes: list[str]) -> tuple[Any, str]:
    from backend.rt.process import RtClient, RtStartError

    common: dict[str, Any] = dict(time_scale=1.0, realtime=not args.no_realtime, cpu=args.cpu,
                                  busy_wait_s=args.busy_wait_us * 1e-6)
    if not args.fake_tick:
        try:
            import backend.rt.tick  # noqa: F401
        except Exception as exc:  # noqa: BLE001 - any import failure means: use the stand-in
            notes.append(f"real tick not importable ({exc!r}); using the stand-in tick")
        else:
            extra = {"block": args.block} if args.block != 1 else {}
            client = RtClient("sim", tick_factory=REAL_TICK, **common, **extra)
            try:
                client.start()
                return client, "real"
            except RtStartError as exc:
                last = str(exc).strip().splitlines()[-1]
                notes.append(f"real tick failed to build ({last}); using the stand-in tick")
    sys.path.insert(0, str(Path(__file__).resolve().parent))
    period = {"period_s": args.period_us * 1e-6} if args.period_us else {}
    client = RtClient("sim", tick_factory=BENCH_TICK, work_us=args.fake_work_us, **common, **period)
    client.start()
    return client, "fake"


def run_client(args: argparse.Namespace) -> dict[str, Any]:
    notes: list[str] = []
    client, kind = _start_client(args, notes)
    out: dict[str, Any] = {"mode": "rt_client", "tick": kind, "notes": notes}
    timing: dict[str, Any] = {}
    try:
        if kind == "real":
            ans = client.send({"type": "start_trial", "config": {
                "trial_id": 1, "weights": [1, 5, 3, 5], "max_duration_s": args.duration_s + 30,
                "stop_on_convergence": False}}, timeout_s=5.0)
            out["trial_started"] = bool(ans.get("ok"))
            if not ans.get("ok"):
                notes.append(f"start_trial refused: {ans.get('error')}")
        cursor, rows, lost, events = client.write_count, 0, 0, 0
        t_end = time.monotonic() + args.duration_s
        while time.monotonic() < t_end and client.alive:
            time.sleep(0.25)  # the recorder's cadence
            new, cursor, n_lost = client.read_new(cursor)
            rows += new.shape[0]
            lost += n_lost
            events += len(client.poll_events())
        time.sleep(0.6)  # one more publication of the figures
        timing = client.timing()
        new, cursor, n_lost = client.read_new(cursor)
        out.update(rows_read=rows + new.shape[0], rows_lost=lost + n_lost, events=events,
                   alive_at_end=client.alive)
    finally:
        client.shutdown()
    out["timing"] = timing
    return out


# ---------------------------------------------------------------------- server run
def run_server(args: argparse.Namespace) -> dict[str, Any] | None:
    try:
        from websockets.exceptions import ConnectionClosed
        from websockets.sync.client import connect

        import backend.api.app  # noqa: F401
        import backend.cli  # noqa: F401
    except Exception as exc:  # noqa: BLE001
        print(f"note: server not importable ({exc!r}); measuring the RT loop alone", file=sys.stderr)
        return None
    frames = [0]
    lock = threading.Lock()
    stop = threading.Event()
    with SimServer(extra_env={"MYOSEEK_RT_BLOCK": str(args.block)}, up_timeout_s=90.0,
                   http_timeout_s=10.0) as srv:
        out: dict[str, Any] = {"mode": "server", "notes": [], "server_log": srv.server_log}
        try:
            def reader() -> None:
                with connect(f"ws://127.0.0.1:{srv.port}/ws/live?token={srv.token}") as ws:
                    while not stop.is_set():
                        try:
                            ws.recv(timeout=1.0)
                            with lock:
                                frames[0] += 1
                        except TimeoutError:
                            continue
                        except ConnectionClosed:
                            return  # the server stops at the end of the run

            for _ in range(max(1, args.ws_clients)):
                threading.Thread(target=reader, daemon=True).start()
            r = srv.http.post("/api/trials", headers=srv.auth, json={
                "weights": [1, 5, 3, 5], "max_duration_s": args.duration_s + 30,
                "stop_on_convergence": False})
            out["trial_started"] = r.status_code == 201
            if r.status_code != 201:
                out["notes"].append(f"POST /api/trials -> {r.status_code}: {r.text[:200]}")
            time.sleep(args.duration_s)
            out["timing"] = srv.timing()
            if out["timing"] is None:
                out["notes"].append("GET /api/status carries no RT timing figures")
            out["ws_clients"] = max(1, args.ws_clients)
            out["ws_frames"] = frames[0]
            out["ws_frame_rate_hz"] = frames[0] / args.duration_s / out["ws_clients"]
        finally:
            stop.set()
    return out


# ---------------------------------------------------------------------- report
def _verdict(timing: dict[str, Any] | None) -> dict[str, Any]:
    if not timing:
        return {}
    return {
        "miss_rate_ok": timing["miss_rate"] <= TARGET_MISS_RATE,
        "p99_lateness_ok": timing["lateness_p99_us"] <= TARGET_P99_LATENESS_US,
    }


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--json", action="store_true", help="print one JSON document")
    ap.add_argument("--duration-s", type=float, default=60.0)
    ap.add_argument("--with-server", action="store_true",
                    help="measure the server's RT process with one websocket client attached")
    ap.add_argument("--fake-tick", action="store_true", help="use the stand-in tick")
    ap.add_argument("--fake-work-us", type=float, default=0.0,
                    help="compute time the stand-in tick burns per step (µs)")
    ap.add_argument("--no-realtime", action="store_true", help="skip SCHED_FIFO / timer slack")
    ap.add_argument("--cpu", type=int, default=None, help="pin the RT process to this CPU")
    ap.add_argument("--busy-wait-us", type=float, default=300.0)
    ap.add_argument("--block", type=int, default=4,
                    help="EMG samples per real-tick step (4: one step per robot period, the server's "
                    "default MYOSEEK_RT_BLOCK, chosen by this benchmark; or 1)")
    ap.add_argument("--period-us", type=float, default=None,
                    help="loop period for the stand-in tick (default its 500 µs): with --fake-tick "
                    "--fake-work-us 300 --period-us 2000 the loop of block 4 without the tick, i.e. "
                    "what the machine alone costs (wake-up stalls)")
    ap.add_argument("--ws-clients", type=int, default=1,
                    help="websocket clients on /ws/live (with --with-server)")
    ap.add_argument("--runs", type=int, default=1, help="repeat the measurement this many times")
    ap.add_argument("--floor-s", type=float, default=0.0,
                    help="before each run, this many seconds of the same loop with the stand-in "
                    "tick (300 µs of work per pass, the real tick's period): the misses the "
                    "machine causes by itself, printed beside the run's")
    args = ap.parse_args(argv)
    if not args.duration_s > 0:
        ap.error("--duration-s must be > 0")

    runs = [_one_measurement(args) for _ in range(max(1, args.runs))]
    if args.json:
        doc = runs[0] if len(runs) == 1 else {
            "runs": runs,
            "all_met": all(bool(r["verdict"]) and all(r["verdict"].values()) for r in runs)}
        print(json.dumps(doc, indent=2, default=str))
        return 0
    for i, result in enumerate(runs):
        if len(runs) > 1:
            print(f"--- run {i + 1} of {len(runs)}")
        _print(args, result)
    return 0


def _floor(args: argparse.Namespace) -> dict[str, Any]:
    """The stand-in tick on the same loop for ``--floor-s`` seconds (see ``--period-us``)."""
    floor_args = argparse.Namespace(**{**vars(args), "fake_tick": True, "fake_work_us": 300.0,
                                       "period_us": 500.0 * max(1, args.block),
                                       "duration_s": args.floor_s})
    return run_client(floor_args).get("timing") or {}


def _one_measurement(args: argparse.Namespace) -> dict[str, Any]:
    floor = _floor(args) if args.floor_s > 0 else None
    result = run_server(args) if args.with_server else None
    if result is None:
        result = run_client(args)
    result.update(duration_s=args.duration_s, block=args.block, targets={
        "miss_rate_max": TARGET_MISS_RATE, "lateness_p99_us_max": TARGET_P99_LATENESS_US},
        verdict=_verdict(result.get("timing")))
    if floor is not None:
        result["floor"] = {k: floor.get(k) for k in (
            "ticks", "misses", "miss_rate", "max_consecutive_misses", "lateness_p99_us",
            "lateness_max_us", "compute_max_us")}
        result["floor"]["duration_s"] = args.floor_s
    return result


def _print(args: argparse.Namespace, result: dict[str, Any]) -> None:
    for note in result.get("notes", []):
        print(f"note: {note}")
    t = result.get("timing") or {}
    print(f"mode {result['mode']}, tick {result.get('tick', 'server')}, block {args.block}, "
          f"{args.duration_s:g} s, SCHED_FIFO {t.get('sched_fifo')}, affinity {t.get('affinity')}")
    if t:
        print(f"ticks {t['ticks']}, misses {t['misses']} ({100 * t['miss_rate']:.4f} %, "
              f"max run {t['max_consecutive_misses']})")
        print(f"lateness  p50 {t['lateness_p50_us']:8.1f} µs  p99 {t['lateness_p99_us']:8.1f} µs"
              f"  max {t['lateness_max_us']:8.1f} µs")
        print(f"compute   p50 {t['compute_p50_us']:8.1f} µs  p99 {t['compute_p99_us']:8.1f} µs"
              f"  max {t['compute_max_us']:8.1f} µs")
    slow = t.get("slow_passes") or []
    if slow:
        print(f"slowest passes ({t.get('slow_over_floor')} over {t.get('slow_floor_us') or 0:.0f} µs; "
              "compute = step + push + service, cpu = the RT thread's CPU time):")
        for r in slow[:12]:
            print(f"  pass {r['pass']:7d} at {r['t_s']:7.2f} s: compute {r['compute_us']:7.0f} µs "
                  f"(step {r['step_us']:6.0f}, service {r['service_us']:6.0f}, cpu {r['cpu_us']:6.0f}), "
                  f"late {r['lateness_us']:6.0f} µs (wait cpu {r['wait_cpu_us']:6.0f}), "
                  f"command {r['command']}, events {r['events']}, {'+'.join(r['what']) or '-'}, "
                  f"threads {r['threads']}, faults {r.get('faults')}")
    if "rows_read" in result:
        print(f"ring: {result['rows_read']} rows read, {result['rows_lost']} lost")
    if "ws_frames" in result:
        print(f"websocket: {result['ws_clients']} clients, {result['ws_frames']} frames "
              f"({result['ws_frame_rate_hz']:.1f} Hz each)")
    fl = result.get("floor")
    if fl and fl.get("ticks"):
        print(f"floor (stand-in tick, {fl['duration_s']:g} s just before): ticks {fl['ticks']}, misses "
              f"{fl['misses']} ({100 * fl['miss_rate']:.4f} %, max run {fl['max_consecutive_misses']}), "
              f"lateness p99 {fl['lateness_p99_us']:.1f} µs max {fl['lateness_max_us']:.1f} µs, "
              f"compute max {fl['compute_max_us']:.1f} µs")
    print(f"targets: misses <= {100 * TARGET_MISS_RATE:g} %, p99 lateness <= "
          f"{TARGET_P99_LATENESS_US:g} µs -> {result['verdict']}")

if __name__ == "__main__":
    sys.exit(main())
