"""Tracking at real speed: REST trials on the simulated rig at time scale 1, quiet and loaded.

    python benchmarks/realtime_tracking.py [--json] [--trials 10] [--duration-s 12] [--load 2]
                                           [--conditions quiet,loaded]

Starts ``myoseek serve --rig sim`` (a temporary database), signs in, and runs ``--trials`` REST
trials per condition (``POST /api/trials``, W_m [3, 5, 1, 1], θ0 0°, no stop on convergence,
``--duration-s`` each; the first right after the server came up, as in issue 17), waiting for
each to end (``GET /api/trials/{id}``). Conditions: ``quiet`` (nothing of ours beside the
server) and ``loaded`` (``--load`` CPU-bound processes spinning beside it, started before the
server). An aborted trial is counted and the e-stop reset before the next. The reference is the
same sequence of trials run headless (virtual clock, one session, the same subject and seed).

Reports per condition: trials, aborts (with reasons), mean / max RMS tracking error (cm), the
ratio to headless, and the RT process's timing figures (deadline-miss rate, lateness p99) from
``GET /api/status``; the issue-17 targets are 0 aborts and tracking within 20 % of headless.
The machine's load average is printed: "quiet" means no load of ours, not an idle machine.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _server import SimServer  # noqa: E402

WEIGHTS = [3.0, 5.0, 1.0, 1.0]
TARGET_RATIO = 1.2


def start_load(n: int) -> list[subprocess.Popen[bytes]]:
    code = "x = 0\nwhile True:\n    x += 1\n"
    return [subprocess.Popen([sys.executable, "-c", code]) for _ in range(n)]


def stop_procs(procs: list[subprocess.Popen[bytes]]) -> None:
    for p in procs:
        p.terminate()
    for p in procs:
        try:
            p.wait(5)
        except subprocess.TimeoutExpired:
            p.kill()


def run_server_trials(n: int, duration_s: float, label: str) -> dict[str, Any]:
    with SimServer(prefix="myoseek_rttrack_", extra_args=["--time-scale", "1"],
                   up_timeout_s=180.0) as srv:
        http, auth = srv.http, srv.auth
        out: dict[str, Any] = {"condition": label, "trials": [], "server_log": srv.server_log}
        for _ in range(n):
            r = http.post("/api/trials", headers=auth, json={
                "weights": WEIGHTS, "theta0_deg": 0.0, "max_duration_s": duration_s,
                "stop_on_convergence": False})
            if r.status_code != 201:
                out["trials"].append({"status": "refused", "error": r.text[:200]})
                http.post("/api/estop/reset", headers=auth)
                time.sleep(1.0)
                continue
            tid = r.json()["id"]
            t_end = time.monotonic() + duration_s + 60.0
            while True:
                time.sleep(0.5)
                tr = http.get(f"/api/trials/{tid}", headers=auth).json()
                if tr["status"] != "running" or time.monotonic() > t_end:
                    break
            out["trials"].append({"id": tid, "status": tr["status"], "fault": tr.get("fault"),
                                  "rms_tracking_error_cm": tr.get("rms_tracking_error_cm"),
                                  "duration_s": tr.get("duration_s")})
            if tr["status"] != "completed":
                http.post("/api/estop/reset", headers=auth)
                time.sleep(1.0)
        out["timing"] = srv.timing()
    return out


def run_headless(n: int, duration_s: float) -> list[float]:
    """The same trials on a virtual clock (one session: fatigue carries over as on the server)."""
    from backend.rt.runner import HeadlessSession

    sess = HeadlessSession(subject="default", seed=0)
    out = []
    try:
        for _ in range(n):
            run = sess.run_trial({"weights": WEIGHTS, "theta0_rad": 0.0, "max_duration_s": duration_s,
                                  "stop_on_convergence": False}, record=False)
            rms = run.result.get("rms_tracking_error_m")
            out.append(math.nan if rms is None else 100.0 * rms)
            sess.idle(1.0)
    finally:
        sess.close()
    return out


def _summary(cond: dict[str, Any], headless_mean: float) -> dict[str, Any]:
    trials = cond["trials"]
    done = [t["rms_tracking_error_cm"] for t in trials
            if t.get("status") == "completed" and t.get("rms_tracking_error_cm") is not None]
    aborts = [t for t in trials if t.get("status") != "completed"]
    mean = sum(done) / len(done) if done else math.nan
    timing = cond.get("timing") or {}
    return {
        "condition": cond["condition"], "trials": len(trials), "aborted": len(aborts),
        "abort_reasons": sorted({str(t.get("fault") or t.get("error") or t.get("status")) for t in aborts}),
        "mean_rms_cm": mean, "max_rms_cm": max(done) if done else math.nan,
        "ratio_to_headless": mean / headless_mean if headless_mean > 0 else math.nan,
        "miss_rate": timing.get("miss_rate"), "lateness_p99_us": timing.get("lateness_p99_us"),
        "ok": len(aborts) == 0 and mean <= TARGET_RATIO * headless_mean,
    }


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--trials", type=int, default=10, help="REST trials per condition")
    ap.add_argument("--duration-s", type=float, default=12.0)
    ap.add_argument("--load", type=int, default=2, help="CPU-bound processes in the loaded condition")
    ap.add_argument("--conditions", default="quiet,loaded")
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args(argv)
    conds = [c.strip() for c in args.conditions.split(",") if c.strip()]
    if any(c not in ("quiet", "loaded") for c in conds) or not conds:
        print(f"realtime_tracking.py: error: --conditions accepts quiet, loaded; got {args.conditions!r}",
              file=sys.stderr)
        return 2
    t0 = time.perf_counter()
    headless = run_headless(args.trials, args.duration_s)
    h_mean = sum(headless) / len(headless)
    results = []
    load_avg = {}
    for c in conds:
        procs = start_load(args.load) if c == "loaded" else []
        try:
            time.sleep(1.0 if procs else 0.0)
            load_avg[c] = os.getloadavg()[0]
            cond = run_server_trials(args.trials, args.duration_s, c)
            load_avg[c] = max(load_avg[c], os.getloadavg()[0])
        finally:
            stop_procs(procs)
        results.append((cond, _summary(cond, h_mean)))
    doc = {"trials_per_condition": args.trials, "trial_duration_s": args.duration_s, "weights": WEIGHTS,
           "headless_rms_cm": headless, "headless_mean_rms_cm": h_mean, "load_processes": args.load,
           "load_average_1min": load_avg, "target_ratio": TARGET_RATIO,
           "conditions": [s for _, s in results],
           "per_trial": {c["condition"]: c["trials"] for c, _ in results},
           "wall_s": round(time.perf_counter() - t0, 1)}
    if args.json:
        print(json.dumps(doc))
    else:
        print(f"REST trials at time scale 1: {args.trials} per condition, {args.duration_s:g} s each, "
              f"W_m {WEIGHTS}, θ0 0°")
        print(f"headless reference: mean RMS {h_mean:.2f} cm ({', '.join(f'{x:.2f}' for x in headless)})")
        for _, s in results:
            print(f"{s['condition']:<7} load avg {load_avg[s['condition']]:.1f}: {s['trials']} trials, "
                  f"{s['aborted']} aborted, mean RMS {s['mean_rms_cm']:.2f} cm (max {s['max_rms_cm']:.2f}), "
                  f"{s['ratio_to_headless']:.3f}× headless, RT misses "
                  f"{100 * (s['miss_rate'] or 0):.2f} %, lateness p99 {s['lateness_p99_us'] or 0:.0f} µs "
                  f"-> {'OK' if s['ok'] else 'NOT OK'}")
            for reason in s["abort_reasons"]:
                print(f"    abort: {reason}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
