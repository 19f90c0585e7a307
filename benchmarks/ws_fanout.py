"""Websocket fan-out: N clients on /ws/live for a while, against a server on the simulated rig.

    python benchmarks/ws_fanout.py [--json] [--clients 50] [--rate-hz 30] [--duration-s 60]
                                   [--fake] [--no-viser]

Starts the server in a subprocess (``backend.api.app.serve`` on rig ``sim`` at time scale 1 with
a temporary SQLite database; with ``--fake``, or when the real RT process cannot be imported,
the test suite's wall-clock ``FakeRtClient`` instead, said so in the output), logs in, starts a
trial, connects the clients (one asyncio process, permessage-deflate off) and reads for
``--duration-s``. Reports:

* frames delivered per client (min / mean / max) against rate x duration,
* frame latency p50 / p99 / max in ms: receive time minus the frame's ``server_time`` (when the
  broadcaster built it, once per broadcaster tick); the same machine's clock on both ends,
* the RT figures from ``GET /api/status`` before and after the load: deadline misses in the
  window, lateness p99 / max and compute p99 (RT process, cumulative and last interval).

The clients share the machine with the server and the RT process: on a 2-core box the numbers
include that contention.
"""

from __future__ import annotations

import argparse
import asyncio
import json
import os
import subprocess
import sys
import tempfile
import textwrap
import time
from pathlib import Path
from typing import Any

import httpx
import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _server import free_port  # noqa: E402

ROOT = Path(__file__).resolve().parent.parent
PASSWORD = "bench-admin-password"


def _real_rt_importable() -> bool:
    try:
        import backend.rt.process  # noqa: F401
        import backend.rt.tick  # noqa: F401
    except Exception:
        return False
    return True


LAUNCH_REAL = """
from backend.api.app import serve
if __name__ == "__main__":
    serve(rig="sim", host="127.0.0.1", port={port}, viser_port={viser_port}, time_scale=1.0)
"""

LAUNCH_FAKE = """
import sys
sys.path.insert(0, {root!r})
if __name__ == "__main__":
    import uvicorn
    from backend.api.app import create_app
    from backend.settings import Settings
    from tests.api.conftest import FakeRtClient
    settings = Settings(host="127.0.0.1", port={port}, viser_port={viser_port})
    uvicorn.run(create_app(settings, rt_client=FakeRtClient()), host="127.0.0.1", port={port},
                log_level="warning", ws_per_message_deflate=False)
"""


def start_server(workdir: Path, port: int, viser_port: int, rate_hz: float, fake: bool) -> subprocess.Popen[bytes]:
    script = (LAUNCH_FAKE if fake else LAUNCH_REAL).format(port=port, viser_port=viser_port, root=str(ROOT))
    path = workdir / "launch_server.py"
    path.write_text(textwrap.dedent(script))
    env = dict(os.environ)
    env.update({
        "MYOSEEK_DATABASE_URL": f"sqlite:///{workdir / 'bench.db'}",
        "MYOSEEK_ADMIN_PASSWORD": PASSWORD,
        "MYOSEEK_WS_RATE_HZ": str(rate_hz),
        "PYTHONPATH": str(ROOT) + os.pathsep + env.get("PYTHONPATH", ""),
    })
    log = open(workdir / "server.log", "wb")  # noqa: SIM115 - closed with the process
    return subprocess.Popen([sys.executable, str(path)], cwd=workdir, env=env, stdout=log, stderr=log)


def wait_healthy(base: str, proc: subprocess.Popen[bytes], timeout_s: float = 90.0) -> None:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if proc.poll() is not None:
            raise RuntimeError(f"server exited with code {proc.returncode}")
        try:
            if httpx.get(f"{base}/api/health", timeout=1.0).status_code == 200:
                return
        except httpx.HTTPError:
            pass
        time.sleep(0.25)
    raise RuntimeError("server did not become healthy")


async def client(url: str, start_at: float, stop_at: float, out: dict[str, Any]) -> None:
    from websockets.asyncio.client import connect

    frames = 0
    lat: list[float] = []
    async with connect(url, compression=None, max_queue=None) as ws:
        while True:
            remaining = stop_at - time.time()
            if remaining <= 0:
                break
            try:
                text = await asyncio.wait_for(ws.recv(), timeout=remaining)
            except TimeoutError:
                break
            now = time.time()
            msg = json.loads(text)
            if msg.get("type") == "telemetry" and now >= start_at:
                frames += 1
                lat.append(now - float(msg["server_time"]))
    out["frames"] = frames
    out["latency_s"] = lat


async def run_clients(url: str, n: int, duration_s: float) -> list[dict[str, Any]]:
    results: list[dict[str, Any]] = [{} for _ in range(n)]
    start = time.time() + 1.0  # connect all first, then count from the same instant
    stop_at = start + duration_s
    tasks = [asyncio.create_task(client(url, start, stop_at, r)) for r in results]
    await asyncio.gather(*tasks)
    return results


def process_cpu_s(pid: int) -> float | None:
    """User + system CPU seconds of a process (Linux /proc), None elsewhere."""
    try:
        fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
        return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")
    except (OSError, ValueError, IndexError):
        return None


def rt_figures(timing: dict[str, Any]) -> dict[str, Any]:
    keys = ("ticks", "misses", "miss_rate", "lateness_p50_us", "lateness_p99_us", "lateness_max_us",
            "compute_p50_us", "compute_p99_us", "compute_max_us", "recent_lateness_p99_us",
            "recent_lateness_max_us", "recent_compute_p99_us", "sched_fifo")
    return {k: timing.get(k) for k in keys if k in timing}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--json", action="store_true", help="print one JSON document")
    ap.add_argument("--clients", type=int, default=50)
    ap.add_argument("--rate-hz", type=float, default=30.0)
    ap.add_argument("--duration-s", type=float, default=60.0)
    ap.add_argument("--fake", action="store_true", help="use the test suite's FakeRtClient")
    ap.add_argument("--no-viser", action="store_true", help="do not run the subject display")
    args = ap.parse_args(argv)
    fake = args.fake or not _real_rt_importable()
    port, viser_port = free_port(), (0 if args.no_viser else free_port())
    base = f"http://127.0.0.1:{port}"
    with tempfile.TemporaryDirectory(prefix="myoseek-ws-bench-") as tmp:
        workdir = Path(tmp)
        proc = start_server(workdir, port, viser_port, args.rate_hz, fake)
        try:
            wait_healthy(base, proc)
            tok = httpx.post(f"{base}/api/auth/token", data={"username": "admin", "password": PASSWORD}).json()
            h = {"Authorization": f"Bearer {tok['access_token']}"}
            trial = httpx.post(f"{base}/api/trials", headers=h, timeout=10.0, json={
                "weights": [1, 5, 3, 5], "stop_on_convergence": False,
                "max_duration_s": min(3600.0, args.duration_s + 60.0)}).json()
            before = httpx.get(f"{base}/api/status", headers=h).json()["rt"]["timing"]
            url = f"ws://127.0.0.1:{port}/ws/live?token={tok['access_token']}"
            cpu0, wall0 = process_cpu_s(proc.pid), time.monotonic()
            results = asyncio.run(run_clients(url, args.clients, args.duration_s))
            cpu1, wall1 = process_cpu_s(proc.pid), time.monotonic()
            status = httpx.get(f"{base}/api/status", headers=h).json()
            after = status["rt"]["timing"]
            httpx.post(f"{base}/api/trials/{trial['id']}/stop", headers=h, timeout=10.0)
        finally:
            proc.terminate()
            try:
                proc.wait(15)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait(5)
    frames = np.array([r.get("frames", 0) for r in results])
    lat = np.concatenate([np.asarray(r.get("latency_s", []), dtype=float) for r in results]) * 1e3
    expected = args.rate_hz * args.duration_s
    d_ticks = (after.get("ticks") or 0) - (before.get("ticks") or 0)
    d_miss = (after.get("misses") or 0) - (before.get("misses") or 0)
    report = {
        "rt": "fake (FakeRtClient)" if fake else "real (RtClient, rig sim, time scale 1)",
        "clients": args.clients, "rate_hz": args.rate_hz, "duration_s": args.duration_s,
        "viser": not args.no_viser, "trial_id": trial.get("id"),
        "frames_expected_per_client": expected,
        "frames_per_client": {"min": int(frames.min()), "mean": float(frames.mean()), "max": int(frames.max())},
        "delivered_ratio_min": float(frames.min() / expected) if expected else None,
        "latency_ms": {"p50": float(np.percentile(lat, 50)) if lat.size else None,
                       "p99": float(np.percentile(lat, 99)) if lat.size else None,
                       "max": float(lat.max()) if lat.size else None},
        "server_cpu_percent": None if cpu0 is None or cpu1 is None
        else 100.0 * (cpu1 - cpu0) / (wall1 - wall0),
        "machine_cpus": os.cpu_count(),
        "rt_window": {"ticks": d_ticks, "misses": d_miss,
                      "miss_rate": d_miss / d_ticks if d_ticks else None},
        "rt_after": rt_figures(after),
    }
    if args.json:
        print(json.dumps(report, indent=2))
    else:
        print(f"RT: {report['rt']}; {args.clients} clients x {args.rate_hz:g} Hz for {args.duration_s:g} s"
              f" (viser {'on' if report['viser'] else 'off'})")
        f = report["frames_per_client"]
        print(f"frames per client: min {f['min']}  mean {f['mean']:.1f}  max {f['max']}  (expected {expected:.0f})")
        la = report["latency_ms"]
        if la["p50"] is not None:
            print(f"frame latency: p50 {la['p50']:.2f} ms  p99 {la['p99']:.2f} ms  max {la['max']:.2f} ms")
        if report["server_cpu_percent"] is not None:
            print(f"server process CPU (excluding the RT process): {report['server_cpu_percent']:.0f} % of one core"
                  f" ({report['machine_cpus']} cores on this machine)")
        w = report["rt_window"]
        print(f"RT during the load: {w['ticks']} ticks, {w['misses']} misses"
              + (f" ({100 * w['miss_rate']:.3f} %)" if w["miss_rate"] is not None else ""))
        a = report["rt_after"]
        print("RT cumulative: lateness p99 {} us, max {} us; compute p99 {} us; last interval lateness p99 {} us"
              .format(*(round(a[k], 1) if isinstance(a.get(k), float) else a.get(k) for k in
                        ("lateness_p99_us", "lateness_max_us", "compute_p99_us", "recent_lateness_p99_us"))))
    return 0


if __name__ == "__main__":
    sys.exit(main())
