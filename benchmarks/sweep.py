"""Sweep throughput on Dask: trials per minute with 1 and 2 local workers, measured in one run.

    python benchmarks/sweep.py [--trials 4] [--duration-s 40] [--scheduler tcp://HOST:8786] [--json]

Each trial runs the full simulated rig for ``--duration-s`` (no early stop), so the figure is
independent of where the seeker converges. Every worker loads the compiled kernels before the
clock starts, and runs one 1-s trial (not counted) so that each process's first-trial imports
are not in the figure either. With ``--scheduler`` it also runs the same grid on that cluster and reports whether
its rows equal the local ones (all columns but ``wall_s`` and ``worker``).
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from backend.rt.trial import PAPER_ESC  # noqa: E402
from backend.sweep import open_client, run_grid  # noqa: E402

TARGET = ">= 1.7x the trials per minute of one worker with 2 workers"


def _grid(trials: int, duration_s: float) -> list[dict]:
    return [{"subject": "default", "seed": i, "theta0_deg": 0.0, "weights": [1, 5, 3, 5],
             "esc": dict(PAPER_ESC), "max_duration_s": duration_s, "stop_on_convergence": False}
            for i in range(trials)]


def _warm_trial() -> float:
    """A 1-s trial on the worker before the clock starts: the first trial of a process also
    imports and builds what a trial needs (subject model, profiles, the WAM model), ~1 s that
    would otherwise count once per worker and favour the run with more workers."""
    from backend.sweep import run_one

    t0 = time.perf_counter()
    run_one({**_grid(1, 1.0)[0], "seed": 10_000})
    return time.perf_counter() - t0


def measure(grid: list[dict], workers: int | None = None, scheduler: str | None = None
            ) -> tuple[float, list[dict]]:
    client, cluster = open_client(scheduler, workers)
    try:
        client.run(_warm_trial)
        t0 = time.perf_counter()
        rows = list(run_grid(grid, client))
        rate = len(rows) / ((time.perf_counter() - t0) / 60.0)
    finally:
        client.close()
        if cluster is not None:
            cluster.close()
    return rate, rows


def _computed(rows: list[dict]) -> list[dict]:
    return sorted(({k: v for k, v in r.items() if k not in ("wall_s", "worker")} for r in rows),
                  key=lambda r: r["seed"])


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--trials", type=int, default=4)
    ap.add_argument("--duration-s", type=float, default=40.0)
    ap.add_argument("--scheduler", default=None)
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args()
    grid = _grid(args.trials, args.duration_s)
    one, rows1 = measure(grid, workers=1)
    two, rows2 = measure(grid, workers=2)
    out = {"trial_duration_s": args.duration_s, "trials": args.trials,
           "trials_per_min_1_worker": round(one, 2), "trials_per_min_2_workers": round(two, 2),
           "speedup_2_vs_1": round(two / one, 2), "target": TARGET,
           "rows_1_equal_2_workers": _computed(rows1) == _computed(rows2)}
    if args.scheduler:
        rate, rows_c = measure(grid, scheduler=args.scheduler)
        out["trials_per_min_cluster"] = round(rate, 2)
        out["rows_cluster_equal_local"] = _computed(rows_c) == _computed(rows1)
    if args.json:
        print(json.dumps(out))
    else:
        print(f"{args.duration_s:g} s trials: {one:.2f}/min with 1 worker, {two:.2f}/min with 2 "
              f"workers (x{two / one:.2f}; target {TARGET}); rows equal: "
              f"{out['rows_1_equal_2_workers']}")
        if args.scheduler:
            print(f"cluster {args.scheduler}: {out['trials_per_min_cluster']}/min, rows equal to "
                  f"local: {out['rows_cluster_equal_local']}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
