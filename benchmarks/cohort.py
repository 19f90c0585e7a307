"""Robustness of the simulated rig over a virtual cohort (issue 16).

    python benchmarks/cohort.py [--json] [--subjects 50] [--population-seed 0] [--seeds 0,1]
                                [--theta0-deg -80,-40,0,40,80] [--duration-s 10] [--workers 1]
                                [--presets NAME,...] [--weights 3,5,1,1] [--out rows.csv]
                                [--first-subject K] [--summarize rows.csv,...]

Runs ``subjects × exercise presets × θ0 × seeds`` trials headless (the ESC trial a user starts:
the paper's ESC parameters, fatigue on, one fresh rig per trial, 2 s of settling first) on
subjects sampled by :mod:`hardware.sim.population`, and reports

* **safety aborts**: count, and every abort with its reason and the subject's key parameters;
* **tracking error**: the distribution of per-trial RMS tracking error (cm), and where the
  paper's mean 2.87 cm falls in it;
* **landscape depth** per preset: for each subject × seed, the spread of the trial-mean J over
  the θ0 grid, ``(max − min) / mean`` (the ESC moves θ only a few degrees in a short trial with
  the paper's gains, so the trial mean is J near θ0); its distribution over the cohort.

Presets come from the exercise registry (``backend.control.exercise.PRESETS``) when it exists:
every registered preset is run, so adding a preset needs no change here. Without a registry the
paper's task (0.15 × 0.06 m, 2 s, no added interaction: the tick's default) is the only one.
Trials may be short (``--duration-s``, default 10 s): the numbers are per trial; say so when
quoting them.
"""

from __future__ import annotations

import argparse
import csv
import json
import math
import multiprocessing as mp
import statistics
import sys
import time
from pathlib import Path
from typing import Any

PAPER_TRACKING_CM = 2.87  # the paper's mean RMS tracking error


def discover_presets() -> list[str | None]:
    """Names of the registered exercise presets, or ``[None]`` (the tick's default: the paper's
    task) when there is no registry."""
    try:
        from backend.control.exercise import PRESETS  # type: ignore[import-not-found,unused-ignore]
    except ImportError:
        return [None]
    names = list(PRESETS)
    return names or [None]


def run_job(job: dict[str, Any]) -> dict[str, Any]:
    """One trial; never raises (an exception becomes status "error")."""
    from backend.rt.runner import HeadlessSession

    row = {k: job[k] for k in ("subject", "preset", "theta0_deg", "seed")}
    row.update(job["params"])
    t0 = time.perf_counter()
    try:
        sess = HeadlessSession(subject=job["path"], seed=job["seed"], settle_s=2.0)
        try:
            cfg: dict[str, Any] = {"weights": job["weights"], "theta0_rad": math.radians(job["theta0_deg"]),
                                   "max_duration_s": job["duration_s"], "stop_on_convergence": False}
            if job["preset"] is not None:
                cfg["exercise"] = job["preset"]
            run = sess.run_trial(cfg, record=False)
            reason = sess.tick.safety.reason if run.status == "aborted" else None
        finally:
            sess.close()
        s = run.summary()
        row.update(status=run.status, reason=reason, rms_tracking_error_cm=s["rms_tracking_error_cm"],
                   mean_J=s["mean_J"], final_theta_deg=s["final_theta_deg"], duration_s=s["duration_s"],
                   error=None)
    except Exception as exc:  # noqa: BLE001 - one failing trial must not end the benchmark
        row.update(status="error", reason=None, rms_tracking_error_cm=None, mean_J=None,
                   final_theta_deg=None, duration_s=None, error=f"{type(exc).__name__}: {exc}")
    row["wall_s"] = round(time.perf_counter() - t0, 2)
    return row


_FLOATS = ("theta0_deg", "rms_tracking_error_cm", "mean_J", "final_theta_deg", "duration_s", "wall_s",
           "age_y", "height_cm", "mass_kg", "bmi", "strength_scale", "shoulder_above_hand_m",
           "stiffness_n_m", "delay_s")


def read_rows(path: Path) -> list[dict[str, Any]]:
    """Rows of a ``--out`` CSV with their types back (empty cells are None)."""
    out = []
    with path.open(newline="") as fh:
        for r in csv.DictReader(fh):
            row: dict[str, Any] = {k: (None if v == "" else v) for k, v in r.items()}
            for k in _FLOATS:
                if row.get(k) is not None:
                    row[k] = float(row[k])
            row["seed"] = int(row["seed"])
            out.append(row)
    return out


def _quantiles(xs: list[float]) -> dict[str, float] | None:
    if not xs:
        return None
    xs = sorted(xs)

    def q(p: float) -> float:
        i = p * (len(xs) - 1)
        lo = int(math.floor(i))
        hi = min(lo + 1, len(xs) - 1)
        return xs[lo] + (xs[hi] - xs[lo]) * (i - lo)

    return {"n": len(xs), "mean": statistics.fmean(xs), "sd": statistics.pstdev(xs), "min": xs[0],
            "p5": q(0.05), "p25": q(0.25), "median": q(0.5), "p75": q(0.75), "p95": q(0.95),
            "max": xs[-1]}


def _label(preset: Any) -> str:
    return "default" if preset in (None, "None", "") else str(preset)


def summarize(rows: list[dict[str, Any]], thetas: list[float]) -> dict[str, Any]:
    """Aborts, tracking distribution and landscape depth per preset ("default": no registry, the
    tick's default task, the paper's)."""
    aborts = [r for r in rows if r["status"] == "aborted"]
    errors = [r for r in rows if r["status"] == "error"]
    track = [r["rms_tracking_error_cm"] for r in rows if r["rms_tracking_error_cm"] is not None
             and r["status"] != "aborted"]
    below = sum(1 for x in track if x <= PAPER_TRACKING_CM)
    depth: dict[str, list[float]] = {}
    groups: dict[tuple[Any, ...], dict[float, float]] = {}
    for r in rows:
        if r["status"] == "completed" and r["mean_J"] is not None:
            groups.setdefault((_label(r["preset"]), r["subject"], r["seed"]), {})[r["theta0_deg"]] = r["mean_J"]
    for (preset, _subj, _seed), js in groups.items():
        if len(js) == len(thetas):
            vals = list(js.values())
            depth.setdefault(preset, []).append((max(vals) - min(vals)) / statistics.fmean(vals))
    by_preset_track: dict[str, list[float]] = {}
    for r in rows:
        if r["rms_tracking_error_cm"] is not None and r["status"] != "aborted":
            by_preset_track.setdefault(_label(r["preset"]), []).append(r["rms_tracking_error_cm"])
    return {
        "trials": len(rows),
        "aborted": len(aborts),
        "errors": len(errors),
        "aborts": [{k: r[k] for k in ("subject", "preset", "theta0_deg", "seed", "reason", "sex", "age_y",
                                      "height_cm", "strength_scale", "shoulder_above_hand_m",
                                      "stiffness_n_m")} for r in aborts],
        "error_messages": sorted({r["error"] for r in errors})[:10],
        "tracking_cm": _quantiles(track),
        "tracking_cm_by_preset": {p: _quantiles(v) for p, v in by_preset_track.items()},
        "paper_tracking_cm": PAPER_TRACKING_CM,
        "fraction_at_or_below_paper": below / len(track) if track else None,
        "fraction_at_or_below_paper_by_preset": {
            p: sum(1 for x in v if x <= PAPER_TRACKING_CM) / len(v) for p, v in by_preset_track.items() if v},
        "landscape_depth_by_preset": {p: _quantiles(v) for p, v in depth.items()},
    }


def _fmt_q(q: dict[str, float] | None, scale: float = 1.0, unit: str = "") -> str:
    if q is None:
        return "-"
    return (f"median {q['median'] * scale:.2f}{unit}, IQR {q['p25'] * scale:.2f}-{q['p75'] * scale:.2f}, "
            f"p5-p95 {q['p5'] * scale:.2f}-{q['p95'] * scale:.2f}, mean {q['mean'] * scale:.2f} "
            f"± {q['sd'] * scale:.2f} (n {q['n']})")


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--subjects", type=int, default=50)
    ap.add_argument("--population-seed", type=int, default=0)
    ap.add_argument("--first-subject", type=int, default=0, metavar="K",
                    help="run subjects K … K + N − 1 of the cohort (subject i depends only on the seed "
                         "and i: continues a stopped run; join the CSVs and --summarize them)")
    ap.add_argument("--seeds", default="0,1")
    ap.add_argument("--theta0-deg", default="-80,-40,0,40,80")
    ap.add_argument("--duration-s", type=float, default=10.0)
    ap.add_argument("--weights", default="3,5,1,1")
    ap.add_argument("--presets", default=None, help="comma-separated preset names (default: all registered)")
    ap.add_argument("--workers", type=int, default=1)
    ap.add_argument("--out", default=None, help="CSV of every trial")
    ap.add_argument("--json", action="store_true")
    ap.add_argument("--summarize", default=None, metavar="CSV",
                    help="only summarize the rows of earlier runs' --out CSVs (comma-separated; partial ones too)")
    from backend.sweep import join_negative_values

    args = ap.parse_args(join_negative_values(sys.argv[1:] if argv is None else argv))
    if args.summarize:
        rows = [r for f in args.summarize.split(",") if f for r in read_rows(Path(f))]
        thetas = sorted({r["theta0_deg"] for r in rows})
        summary = summarize(rows, thetas)
        summary.update(theta0_deg=thetas, presets=sorted({_label(r["preset"]) for r in rows}),
                       subjects=len({r["subject"] for r in rows}), seeds=sorted({r["seed"] for r in rows}))
        print(json.dumps(summary) if args.json else json.dumps(summary, indent=1))
        return 0

    from hardware.sim.population import age_band, key_parameters, sample_profiles, write_profiles

    if not 1 <= args.subjects <= 10_000:
        print(f"cohort.py: error: --subjects must be in [1, 10000], got {args.subjects}", file=sys.stderr)
        return 2
    seeds = [int(x) for x in args.seeds.split(",") if x.strip()]
    thetas = [float(x) for x in args.theta0_deg.split(",") if x.strip()]
    if any(not -90.0 < t <= 90.0 for t in thetas):
        print(f"cohort.py: error: --theta0-deg values must be in (-90, 90], got {thetas}", file=sys.stderr)
        return 2
    weights = [float(x) for x in args.weights.split(",")]
    presets: list[str | None] = (discover_presets() if args.presets is None
                                 else [p.strip() for p in args.presets.split(",") if p.strip()])
    if args.first_subject < 0:
        print(f"cohort.py: error: --first-subject must be >= 0, got {args.first_subject}", file=sys.stderr)
        return 2
    profiles = sample_profiles(args.first_subject + args.subjects, args.population_seed)[args.first_subject:]
    folder = Path(args.out).with_suffix("") if args.out else Path("/tmp") / f"myoseek-cohort-{args.population_seed}"
    paths = write_profiles(profiles, folder.with_name(folder.name + "-subjects"), args.population_seed)
    jobs = []
    for path, data in zip(paths, profiles, strict=True):
        params = key_parameters(data)
        params["age_band"] = age_band(params["age_y"])
        for preset in presets:
            for th in thetas:
                for seed in seeds:
                    jobs.append({"subject": data["name"], "path": str(path), "params": params,
                                 "preset": preset, "theta0_deg": th, "seed": seed, "weights": weights,
                                 "duration_s": args.duration_s})
    t0 = time.perf_counter()
    rows: list[dict[str, Any]] = []
    fh = open(args.out, "w", newline="") if args.out else None  # noqa: SIM115 - rows as they finish
    writer: Any = None

    def add(row: dict[str, Any]) -> None:
        nonlocal writer
        rows.append(row)
        if fh is not None:
            if writer is None:
                writer = csv.DictWriter(fh, fieldnames=list(row.keys()))
                writer.writeheader()
            writer.writerow(row)
            fh.flush()
        if not args.json and len(rows) % 25 == 0:
            print(f"  {len(rows)}/{len(jobs)} trials, {time.perf_counter() - t0:.0f} s", file=sys.stderr)

    try:
        if args.workers <= 1:
            for job in jobs:
                add(run_job(job))
        else:
            with mp.get_context("spawn").Pool(args.workers) as pool:
                for row in pool.imap_unordered(run_job, jobs):
                    add(row)
    finally:
        if fh is not None:
            fh.close()
    wall = time.perf_counter() - t0
    summary = summarize(rows, thetas)
    summary.update(subjects=args.subjects, population_seed=args.population_seed, seeds=seeds,
                   theta0_deg=thetas, presets=[_label(p) for p in presets], weights=weights,
                   trial_duration_s=args.duration_s, wall_s=round(wall, 1))
    if args.json:
        print(json.dumps(summary))
        return 0
    print(f"cohort: {args.subjects} subjects (seed {args.population_seed}) × presets {summary['presets']} × "
          f"θ0 {thetas} × seeds {seeds} = {len(rows)} trials of {args.duration_s:g} s, W_m {weights}, "
          f"{wall:.0f} s wall")
    print(f"safety aborts: {summary['aborted']}   errors: {summary['errors']}")
    for a in summary["aborts"]:
        print(f"  {a['subject']} {a['preset']} θ0 {a['theta0_deg']:g} seed {a['seed']}: {a['reason']} "
              f"({a['sex']}, {a['age_y']:.0f} y, {a['height_cm']:.0f} cm, strength {a['strength_scale']:.2f}, "
              f"shoulder {a['shoulder_above_hand_m']:+.2f} m, K {a['stiffness_n_m']:.0f} N/m)")
    for m in summary["error_messages"]:
        print(f"  error: {m}")
    print(f"tracking RMS: {_fmt_q(summary['tracking_cm'], unit=' cm')}")
    frac = summary["fraction_at_or_below_paper"]
    if frac is not None:
        print(f"  the paper's {PAPER_TRACKING_CM} cm is at the {100 * frac:.0f}th percentile of the cohort's trials")
    for p, q in summary["tracking_cm_by_preset"].items():
        fp = summary["fraction_at_or_below_paper_by_preset"].get(p)
        at = "" if fp is None else f"; the paper's {PAPER_TRACKING_CM} cm at its {100 * fp:.0f}th percentile"
        print(f"  preset {p}: {_fmt_q(q, unit=' cm')}{at}")
    for p, q in summary["landscape_depth_by_preset"].items():
        print(f"landscape depth (max-min)/mean of J over θ0, preset {p}: {_fmt_q(q, scale=100.0, unit=' %')}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
