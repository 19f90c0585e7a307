"""Robustness of the ESC on the simulated subject: over seeds × initial orientations, the share of
trials whose θ̂ settles within ±15° of a maximum of the landscape (measured first, no ESC) within
90 s.

    python benchmarks/robustness.py [--seeds 0-9] [--theta0-deg -80,-40,0,40,80] [--workers 2] [--json]

"Settled" uses the paper's criterion (θ̂ within ±10° for 10 s); a trial counts when it converged
and its solution lies within ±15° of a landscape maximum (wrap-aware, period 180°).
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from backend.rt.runner import landscape, local_maxima_deg  # noqa: E402
from backend.rt.trial import PAPER_ESC  # noqa: E402
from backend.sweep import _run_jobs, parse_floats, parse_int_range  # noqa: E402


def _angdist(a: float, b: float) -> float:
    d = (a - b) % 180.0
    return min(d, 180.0 - d)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--seeds", default="0-9")
    ap.add_argument("--theta0-deg", default="-80,-40,0,40,80")
    ap.add_argument("--weights", default="1,5,3,5")
    ap.add_argument("--subject", default="default")
    ap.add_argument("--max-duration-s", type=float, default=90.0)
    ap.add_argument("--step-deg", type=float, default=10.0)
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args()
    weights = [float(x) for x in args.weights.split(",")]
    seeds = parse_int_range(args.seeds, "--seeds")
    thetas = parse_floats(args.theta0_deg, "--theta0-deg", -90.0, 90.0, lo_open=True)
    n = int(round(180.0 / args.step_deg))
    grid_deg = 90.0 - args.step_deg * np.arange(n)[::-1]
    j = landscape(tuple(weights), np.radians(grid_deg), subject=args.subject)
    maxima = local_maxima_deg(grid_deg, j)
    jobs = [{"subject": args.subject, "seed": s, "theta0_deg": t, "weights": weights,
             "esc": dict(PAPER_ESC), "max_duration_s": args.max_duration_s}
            for s in seeds for t in thetas]
    rows = list(_run_jobs(jobs, args.workers))
    ok = 0
    for r in rows:
        near = r["converged"] and maxima and min(_angdist(r["solution_deg"], m) for m in maxima) <= 15.0
        r["near_maximum"] = bool(near)
        ok += bool(near)
    out = {
        "trials": len(rows),
        "settled_near_maximum": ok,
        "rate": ok / len(rows) if rows else math.nan,
        "converged_rate": sum(1 for r in rows if r["converged"]) / len(rows) if rows else math.nan,
        "landscape_maxima_deg": maxima,
        "landscape_peak_to_peak_pct": float(100 * (np.nanmax(j) - np.nanmin(j)) / np.nanmean(j)),
        "median_convergence_time_s": float(np.median([r["convergence_time_s"] for r in rows if r["converged"]]))
        if any(r["converged"] for r in rows) else None,
        "target": ">= 90 % within ±15° of a landscape maximum in 90 s",
    }
    if args.json:
        print(json.dumps(out))
    else:
        print(f"landscape maxima {maxima} (peak-to-peak {out['landscape_peak_to_peak_pct']:.1f} %)")
        print(f"{ok}/{len(rows)} trials settled within ±15° of a maximum ({100 * out['rate']:.0f} %); "
              f"converged {100 * out['converged_rate']:.0f} %")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
