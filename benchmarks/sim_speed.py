"""Simulation speed: simulated seconds per wall second for a 60 s headless trial with the full
2 kHz EMG chain, and the peak memory of the process.

    python benchmarks/sim_speed.py [--duration-s 60] [--repeats 3] [--no-reference] [--json]

Prints the median speed factor over the repeats with the compiled kernels and, in the same run,
with the pure-Python reference paths (``core.jit.ENABLED`` off), and their ratio; the seconds
spent loading the kernels (numba import + cache, or compiling on a machine's first run) are
reported apart and not counted in the trials. Where the time goes: cProfile top entries with
--profile.
"""

from __future__ import annotations

import argparse
import json
import resource
import statistics
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from backend.kernels import warm_up  # noqa: E402
from backend.rt.runner import HeadlessSession  # noqa: E402
from core import jit  # noqa: E402

TARGET = ">= 60x real time (aim 100x) with the kernels, one core"


def one_run(duration_s: float, seed: int) -> float:
    sess = HeadlessSession(subject="default", seed=seed)
    try:
        run = sess.run_trial({"weights": [1, 5, 3, 5], "max_duration_s": duration_s,
                              "stop_on_convergence": False}, record=False)
    finally:
        sess.close()
    return run.sim_speed_factor


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--duration-s", type=float, default=60.0)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--json", action="store_true")
    ap.add_argument("--no-reference", action="store_true", help="skip the reference-path runs")
    ap.add_argument("--profile", action="store_true", help="print the top cProfile entries of one run")
    args = ap.parse_args()
    if args.profile:
        import cProfile
        import pstats

        prof = cProfile.Profile()
        prof.enable()
        one_run(min(args.duration_s, 20.0), 0)
        prof.disable()
        pstats.Stats(prof).sort_stats("tottime").print_stats(18)
    load_s = warm_up()
    compiled = jit.ENABLED
    speeds = [one_run(args.duration_s, seed) for seed in range(args.repeats)]
    ref: list[float] = []
    if compiled and not args.no_reference:
        jit.ENABLED = False
        ref = [one_run(args.duration_s, seed) for seed in range(args.repeats)]
        jit.ENABLED = True
    peak_mb = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0
    med = statistics.median(speeds)
    out = {
        "duration_s": args.duration_s,
        "repeats": args.repeats,
        "kernels": compiled,
        "kernels_load_s": round(load_s, 3),
        "sim_speed_factor_median": round(med, 2),
        "sim_speed_factor_all": [round(s, 2) for s in speeds],
        "reference_speed_factor_median": round(statistics.median(ref), 2) if ref else None,
        "reference_speed_factor_all": [round(s, 2) for s in ref],
        "kernel_vs_reference": round(med / statistics.median(ref), 2) if ref else None,
        "peak_rss_mb": round(peak_mb, 1),
        "target": TARGET,
        "meets_target": med >= 60.0,
    }
    if args.json:
        print(json.dumps(out))
    else:
        print(f"{args.duration_s:g} s trial, full 2 kHz chain, kernels {'on' if compiled else 'off'}: "
              f"median {out['sim_speed_factor_median']}x real time (runs: {out['sim_speed_factor_all']}), "
              f"peak RSS {out['peak_rss_mb']} MB; kernels loaded in {load_s:.2f} s")
        if ref:
            print(f"reference path: median {out['reference_speed_factor_median']}x (runs: "
                  f"{out['reference_speed_factor_all']}); kernels / reference = "
                  f"{out['kernel_vs_reference']}x")
        print(f"target {TARGET}: {'met' if out['meets_target'] else 'not met'}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
