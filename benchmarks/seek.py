"""Seeker benchmark on the simulated rig: success rate and time to success per method and preset.

For each subject × weight vector × exercise preset:

1. **Reference landscape**: fixed-orientation trials every ``--ref-step-deg`` (15°) over the
   half-turn, fatigue frozen, J averaged over ``--ref-revs`` (≥ 12) whole revolutions after one
   settling revolution; fitted with the 2θ/4θ model (:func:`backend.control.landscape_fit.fit_landscape`).
   θ_ref* is the fit's optimum; the *success set* is where J_ref ≥ J_min + 0.8 (J_max − J_min).
2. **Trials** from θ0 ∈ {θ_ref* ± 60°, θ_ref* ± 30°, 0} × ``--seeds`` seeds, each method in turn,
   each on a fresh simulated subject (fatigue on) with the same seed:

   * ``classic-paper`` — the classic ESC with the paper's parameters (a = 0.1, k = 1000);
   * ``classic-probe`` — a landscape probe (6 orientations × 3 revolutions, the probe mode of the
     tick), then the classic ESC with a = 0.25 rad and k from the probe's curvature for a 5 s local
     time constant (``suggested_k``); the probe's time is counted;
   * ``model`` — the model-based seeker with its defaults (no probe).

   Success: θ̂ enters the success set and stays there ≥ 10 s (an entry less than 10 s before the
   end of a trial does not count, so trials run ``--duration-s`` long enough past the entry;
   the same rule as :func:`backend.control.seekers.synthetic.first_stay`). Time to success = the entry time, counted from the start of the first trial of the
   method (probe and warm-up included).
3. **Fatigue**: for the model seeker, the paper's two back-to-back trials from the same θ0 on the
   same (fatiguing) subject; the ratio of the second trial's time to success to the first's.

Subjects: by default every built-in profile (``default``, ``left_fatigable``, ``small_weak`` and the
MuJoCo MyoArm ``myoarm``, ``myoarm_left``); ``--quick``: ``default`` and ``myoarm``. A MyoArm
subject is skipped, with the reason printed, when its extra (``myoseek[myoarm]``) is missing.

``--population N --population-seed S`` replaces the subjects by N subjects sampled from the
virtual cohort (:mod:`hardware.sim.population`, docs/cohort.md) exactly as ``myoseek sweep
--population`` samples them (:func:`backend.sweep._population_subjects`: YAML profiles written
beside ``--json``, or under /tmp); every case and trial carries the subject's key parameters
(``subject_params``: sex, age, height, mass, strength, placement, stiffness, delay) and the
report adds success by subgroup per method (:func:`backend.sweep.summarize_subgroups`: sex × age
band, height and strength terciles; "success" is the benchmark's — the success set held 10 s).

Prints a table and writes ``--json`` / ``--plot``. ``--quick`` runs a reduced study (``default``
and ``myoarm``, one weight vector, fewer revolutions and seeds) for a slow machine.

The trials of each case run as Dask tasks (``backend.sweep.dask_map``): on a local cluster of
``--workers`` processes (default one per core, one thread each), or on an existing cluster with
``--scheduler tcp://HOST:8786``; every trial is seeded, so the report does not depend on where
its trials ran. A trial that fails is reported as a failure with its error, not a dead study.

Usage: ``python benchmarks/seek.py [--quick] [--population N --population-seed S] [--workers N | --scheduler ADDR] [--json out.json]
[--plot out.png]``
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
import warnings
from pathlib import Path
from typing import Any

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from backend.control.landscape_fit import (  # noqa: E402
    design_matrix,
    fit_landscape,
    probe_orientations,
)
from backend.control.seekers.synthetic import first_stay  # noqa: E402
from backend.rt.runner import HeadlessSession  # noqa: E402
from backend.rt.trial import PAPER_ESC  # noqa: E402
from core.telemetry import FIELDS  # noqa: E402

PAPER_WEIGHTS = ((1.0, 5.0, 3.0, 5.0), (3.0, 5.0, 1.0, 1.0), (1.0, 1.0, 5.0, 5.0))
METHODS = ("classic-paper", "classic-probe", "model")
HOLD_S = 10.0
_T = FIELDS["t_s"].start
_TH = FIELDS["theta_hat_rad"].start
_J = FIELDS["J"].start


def _presets() -> list[str]:
    """The default preset and ``paper``, from the exercise registry."""
    from backend.control.exercise import DEFAULT_EXERCISE, PRESETS

    out = [DEFAULT_EXERCISE]
    if "paper" in PRESETS and DEFAULT_EXERCISE != "paper":
        out.append("paper")
    return out


def _period(exercise: str) -> float:
    from backend.control.exercise import resolve_exercise

    return float(resolve_exercise(exercise).period_s)


def _wrap_deg(x: float) -> float:
    y = 90.0 - (90.0 - x) % 180.0
    return 90.0 if y <= -90.0 else y


def reference(subject: str, weights: tuple[float, ...], exercise: str, seed: int, revs: int,
              step_deg: float, cache: Path | None = None) -> dict[str, Any]:
    """Long-averaged landscape at fixed orientations, fatigue frozen, and its 2θ/4θ fit.

    With ``cache`` (a JSON file), a landscape measured before with the same settings is reused."""
    key = f"{subject}|{list(weights)}|{exercise}|{seed}|{revs}|{step_deg}"
    store: dict[str, Any] = json.loads(cache.read_text()) if cache is not None and cache.exists() else {}
    if key in store:
        return _fit_reference(store[key]["theta_deg"], store[key]["J"])
    t_rev = _period(exercise)
    n = int(round(180.0 / step_deg))
    thetas = [_wrap_deg(90.0 - step_deg * i) for i in range(n)][::-1]
    sess = HeadlessSession(subject=subject, seed=seed, fatigue=False)
    js: list[float] = []
    try:
        for th in thetas:
            settle = 2.0 * t_rev  # the rate limiter turns the ellipse, then one revolution settles
            run = sess.run_trial({"weights": list(weights), "theta0_rad": math.radians(th),
                                  "max_duration_s": settle + revs * t_rev, "stop_on_convergence": False,
                                  "mode": "fixed", "exercise": exercise}, record=True)
            assert run.rows is not None
            t, j = run.rows[:, _T], run.rows[:, _J]
            # J is the mean of the last revolution: sample it at whole revolutions after settling
            marks = [settle + (k + 1) * t_rev for k in range(revs)]
            idx = np.clip(np.searchsorted(t, marks) , 0, len(t) - 1)
            js.append(float(np.mean(j[idx])))
    finally:
        sess.close()
    if cache is not None:
        store[key] = {"theta_deg": thetas, "J": js}
        cache.write_text(json.dumps(store))
    return _fit_reference(thetas, js)


def _fit_reference(thetas: list[float], js: list[float]) -> dict[str, Any]:
    fit = fit_landscape(np.radians(thetas), np.asarray(js))
    grid = np.radians(np.arange(-89.5, 90.0, 0.5))
    curve = design_matrix(grid, None) @ fit.coef[:5]
    lo, hi = float(curve.min()), float(curve.max())
    return {"theta_deg": thetas, "J": js, "optimum_deg": fit.optimum_deg, "ci_deg": list(fit.ci_deg),
            "peak_to_peak_pct": fit.peak_to_peak_pct, "p_value": fit.p_value,
            "significant": fit.significant, "coef": fit.coef.tolist(), "j_min": lo, "j_max": hi,
            "curvature_per_rad2": fit.curvature}


def _in_set(ref: dict[str, Any], theta_rad: np.ndarray) -> np.ndarray:
    c = np.asarray(ref["coef"][:5])
    j = design_matrix(theta_rad, None) @ c
    return j >= ref["j_min"] + 0.8 * (ref["j_max"] - ref["j_min"])


def _probe(sess: HeadlessSession, weights: tuple[float, ...], exercise: str) -> tuple[dict[str, Any], float]:
    """The tick's probe mode: 6 orientations × 3 revolutions; returns (fit dict, duration)."""
    ths = probe_orientations(6, 3)
    run = sess.run_trial({"weights": list(weights), "theta0_rad": float(ths[0]), "max_duration_s": 300.0,
                          "stop_on_convergence": False, "mode": "probe", "exercise": exercise,
                          "probe": {"orientations_rad": [float(x) for x in ths], "revolutions": 3}},
                         record=False)
    p = run.result["probe"]
    fit = fit_landscape(p["theta_rad"], p["J"], p["t_s"])
    d = fit.to_dict(a=0.25, tau_s=5.0)
    d["J"] = p["J"]
    return d, float(run.result["duration_s"])


def one_trial(method: str, subject: str, weights: tuple[float, ...], exercise: str, theta0_deg: float,
              seed: int, duration_s: float, ref: dict[str, Any], second: bool = False) -> dict[str, Any]:
    """One method from one θ0 on a fresh subject; with ``second``, two back-to-back trials."""
    sess = HeadlessSession(subject=subject, seed=seed)
    offset = 0.0
    cfg: dict[str, Any] = {"weights": list(weights), "theta0_rad": math.radians(theta0_deg),
                           "max_duration_s": duration_s, "stop_on_convergence": False,
                           "exercise": exercise}
    out: dict[str, Any] = {"method": method, "theta0_deg": theta0_deg, "seed": seed}
    try:
        if method == "classic-paper":
            cfg.update(seeker="classic", esc=dict(PAPER_ESC))
        elif method == "classic-probe":
            probe, offset = _probe(sess, weights, exercise)
            k = probe.get("suggested_k")
            k = float(k) if k and math.isfinite(k) and k > 0 else PAPER_ESC["k"]
            k = min(k, 1e7)
            cfg.update(seeker="classic", esc={**PAPER_ESC, "a": 0.25, "k": k})
            out["probe_k"] = k
            out["probe_s"] = offset
        else:
            cfg.update(seeker="model")
        runs = [sess.run_trial(cfg)]
        if second:
            runs.append(sess.run_trial(cfg))
    finally:
        sess.close()
    times = []
    for r in runs:
        assert r.rows is not None
        t = r.rows[:, _T]
        good = _in_set(ref, r.rows[:, _TH])
        e = first_stay(t, good, HOLD_S)
        times.append(None if e is None else e + offset)
    r0 = runs[0]
    s0 = r0.summary()
    out.update(status=s0["status"], rms_tracking_error_cm=s0["rms_tracking_error_cm"])
    out.update(time_s=times[0], success=times[0] is not None,
               criterion_s=r0.result.get("convergence_time_s"),
               converged=bool(r0.result.get("converged")),
               final_theta_deg=math.degrees(r0.result["final_theta_rad"]),
               evidence=r0.result.get("evidence"), seeker=r0.result.get("seeker"))
    if second:
        out["time2_s"] = times[1]
    return out


def trial_job(job: dict[str, Any]) -> dict[str, Any]:
    """One Dask task: :func:`one_trial` on a job's keyword arguments."""
    warnings.simplefilter("ignore")
    return one_trial(**job)


def _failed_trial(job: dict[str, Any], exc: BaseException) -> dict[str, Any]:
    return {"method": job["method"], "theta0_deg": job["theta0_deg"], "seed": job["seed"],
            "time_s": None, "success": False, "criterion_s": None, "converged": False,
            "final_theta_deg": math.nan, "evidence": None, "seeker": None,
            "error": f"{type(exc).__name__}: {exc}"}


def summarize(trials: list[dict[str, Any]]) -> dict[str, Any]:
    ok = [t["time_s"] for t in trials if t["success"]]
    n = len(trials)
    sig = [t for t in trials if t.get("evidence")]
    return {
        "n": n,
        "success_pct": 100.0 * len(ok) / n if n else None,
        "median_s": float(np.median(ok)) if ok else None,
        "p90_s": float(np.percentile(ok, 90)) if ok else None,
        "significant_pct": 100.0 * sum(1 for t in sig if t["evidence"]["significant"]) / len(sig) if sig else None,
        "criterion_met_pct": 100.0 * sum(1 for t in trials if t["converged"]) / n if n else None,
    }


def unavailable_reason(subject: str) -> str | None:
    """Why ``subject`` cannot run here (a MyoArm profile without the ``myoarm`` extra), or None."""
    from hardware.sim.profiles import load_profile

    if load_profile(subject).model != "myoarm":
        return None
    from hardware.sim.myoarm import MyoArmUnavailable, myoarm_model

    try:
        myoarm_model()
    except MyoArmUnavailable as exc:
        return str(exc)
    return None


def default_subjects(quick: bool) -> list[str]:
    """The subject list without ``--subjects``: all built-in profiles (``myoarm`` among them), or
    ``default`` and ``myoarm`` for ``--quick``."""
    from hardware.sim.profiles import list_profiles

    names = list(list_profiles())
    return [s for s in ("default", "myoarm") if s in names] if quick else names


def population_subjects(n: int, seed: int, json_path: str | None) -> tuple[list[str], dict[str, dict[str, Any]]]:
    """N sampled subjects as ``myoseek sweep --population`` samples them (the same call): their
    YAML paths (written to ``<json stem>-subjects/``, or under /tmp without ``--json``) and key
    parameters by path."""
    from backend.sweep import _population_subjects

    out = json_path or str(Path("/tmp") / f"myoseek-seek-population-{seed}.json")
    return _population_subjects(argparse.Namespace(population=n, population_seed=seed, out=out))


def build_cases(subjects: list[str], weights_list: tuple[tuple[float, ...], ...], presets: list[str],
                params: dict[str, dict[str, Any]] | None = None) -> list[dict[str, Any]]:
    """The study's cases, subject × weights × preset (each run from every θ0 × seed × method);
    with ``params`` (a population) each case carries its subject's key parameters."""
    cases = []
    for subject in subjects:
        for w in weights_list:
            for preset in presets:
                c: dict[str, Any] = {"subject": subject, "weights": list(w), "preset": preset}
                if params:
                    c["subject_params"] = params[subject]
                cases.append(c)
    return cases


def subgroup_summary(cases: list[dict[str, Any]]) -> dict[str, list[dict[str, Any]]]:
    """Per method, success by subgroup (``backend.sweep.summarize_subgroups`` over the trials,
    with the benchmark's success as "converged")."""
    from backend.sweep import summarize_subgroups

    by_method: dict[str, list[dict[str, Any]]] = {}
    for c in cases:
        for m, trials in c["trials"].items():
            for t in trials:
                by_method.setdefault(m, []).append({
                    **t["subject_params"], "subject": c["subject"], "status": t["status"],
                    "converged": t["success"], "rms_tracking_error_cm": t["rms_tracking_error_cm"]})
    return {m: summarize_subgroups(rows) for m, rows in by_method.items()}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n", 1)[0])
    ap.add_argument("--quick", action="store_true", help="reduced study (default subject, [1,5,3,5])")
    ap.add_argument("--subjects", default=None, help="comma-separated subjects (default: all built-in)")
    ap.add_argument("--presets", default=None, help="comma-separated presets (default: the default and paper)")
    ap.add_argument("--methods", default=",".join(METHODS))
    ap.add_argument("--seeds", type=int, default=None)
    ap.add_argument("--first-seed", type=int, default=1, help="seeds run first-seed, first-seed + 1, ...")
    ap.add_argument("--weights", default=None, help="one weight vector, e.g. 3,5,1,1 (default: the paper's three)")
    ap.add_argument("--ref-revs", type=int, default=None)
    ap.add_argument("--ref-step-deg", type=float, default=15.0)
    ap.add_argument("--duration-s", type=float, default=None)
    ap.add_argument("--theta0", default=None, help="offsets from θ_ref* (deg) and 'zero', e.g. -60,-30,30,60,zero")
    ap.add_argument("--no-fatigue-pair", action="store_true")
    ap.add_argument("--ref-cache", default=None, help="JSON file to keep/reuse reference landscapes")
    ap.add_argument("--population", type=int, default=None, metavar="N",
                    help="run every case on each of N subjects sampled from the cohort (docs/cohort.md)")
    ap.add_argument("--population-seed", type=int, default=0, metavar="S")
    ap.add_argument("--json", default=None)
    ap.add_argument("--plot", default=None)
    ap.add_argument("--workers", type=int, default=None,
                    help="local Dask cluster size (default: one worker per core)")
    ap.add_argument("--scheduler", default=None, help="run the trials on this Dask scheduler")
    a = ap.parse_args(argv)
    warnings.simplefilter("ignore")

    quick = a.quick
    params: dict[str, dict[str, Any]] = {}
    if a.population is not None:
        if a.subjects:
            ap.error("--population replaces --subjects; give one of them")
        from backend.sweep import SweepError

        try:
            subjects, params = population_subjects(a.population, a.population_seed, a.json)
        except SweepError as exc:
            ap.error(str(exc))
    else:
        subjects = a.subjects.split(",") if a.subjects else default_subjects(quick)
        runnable = []
        for subj in subjects:
            why = unavailable_reason(subj)
            if why is None:
                runnable.append(subj)
            else:
                print(f"# skipped subject {subj}: {why}", flush=True)
        subjects = runnable
    presets = a.presets.split(",") if a.presets else _presets()
    weights_list = PAPER_WEIGHTS[:1] if quick else PAPER_WEIGHTS
    if a.weights:
        weights_list = (tuple(float(x) for x in a.weights.split(",")),)
    seeds = a.seeds or (1 if quick else 5)
    ref_revs = a.ref_revs or (6 if quick else 12)
    duration = a.duration_s or (50.0 if quick else 90.0)
    offsets = (a.theta0 or "-60,-30,30,60,zero").split(",")
    methods = a.methods.split(",")
    report: dict[str, Any] = {"config": {"subjects": subjects, "presets": presets, "weights": weights_list,
                                         "seeds": seeds, "ref_revs": ref_revs, "duration_s": duration,
                                         "offsets": offsets, "methods": methods, "quick": quick},
                              "cases": []}
    from backend.sweep import dask_map, open_client

    if a.population is not None:
        report["population"] = {"n": a.population, "seed": a.population_seed}
    client, cluster = open_client(a.scheduler, a.workers)
    t_wall = time.time()
    try:
        _run_cases(a, client, dask_map, build_cases(subjects, weights_list, presets, params),
                   offsets, seeds, methods, ref_revs, duration, report)
    finally:
        client.close()
        if cluster is not None:
            cluster.close()
    report["wall_s"] = time.time() - t_wall
    if params:
        report["subgroups"] = subgroup_summary(report["cases"])
    _report(a, report)
    return 0


def _run_cases(a: argparse.Namespace, client: Any, dask_map: Any, specs: list[dict[str, Any]],
               offsets: list[str], seeds: int, methods: list[str], ref_revs: int, duration: float,
               report: dict[str, Any]) -> None:
    for spec in specs:
        subject, w, preset = spec["subject"], tuple(spec["weights"]), spec["preset"]
        ref = reference(subject, w, preset, 0, ref_revs, a.ref_step_deg,
                        Path(a.ref_cache) if a.ref_cache else None)
        print(f"# {subject} W={list(w)} {preset}: θ_ref* = {ref['optimum_deg']:.1f}°, "
              f"landscape {ref['peak_to_peak_pct']:.1f} % p-p (p = {ref['p_value']:.2g})", flush=True)
        case: dict[str, Any] = {**spec, "reference": ref, "trials": {m: [] for m in methods}}
        jobs = []
        for off in offsets:
            th0 = 0.0 if off == "zero" else _wrap_deg(ref["optimum_deg"] + float(off))
            for seed in range(seeds):
                for m in methods:
                    pair = m == "model" and not a.no_fatigue_pair and off == offsets[0]
                    jobs.append({"method": m, "subject": subject, "weights": w,
                                 "exercise": preset, "theta0_deg": th0,
                                 "seed": seed + a.first_seed, "duration_s": duration,
                                 "ref": ref, "second": pair})
        done: dict[int, dict[str, Any]] = {}
        index = {id(j): i for i, j in enumerate(jobs)}
        for job, tr, _worker in dask_map(trial_job, jobs, client, on_error=_failed_trial):
            done[index[id(job)]] = tr
            ev = tr["evidence"] or {}
            ts = "-" if tr["time_s"] is None else f"{tr['time_s']:.1f} s"
            print(f"  {tr['method']:14s} θ0 {job['theta0_deg']:6.1f}  seed {job['seed']}  "
                  f"success {ts:>8s}  criterion {tr['criterion_s'] or '-'}  final "
                  f"{tr['final_theta_deg']:.1f}  {ev.get('verdict')} p={ev.get('p_value')}"
                  f"{'  ' + tr['error'] if tr.get('error') else ''}", flush=True)
        for i in range(len(jobs)):  # in grid order, wherever and whenever each one ran
            if "subject_params" in spec:
                done[i]["subject_params"] = spec["subject_params"]
            case["trials"][jobs[i]["method"]].append(done[i])
        case["summary"] = {m: summarize(case["trials"][m]) for m in methods}
        pairs = [t for t in case["trials"].get("model", []) if "time2_s" in t
                 and t["time_s"] and t["time2_s"]]
        case["fatigue_ratio"] = (float(np.median([t["time2_s"] / t["time_s"] for t in pairs]))
                                 if pairs else None)
        report["cases"].append(case)


def _report(a: argparse.Namespace, report: dict[str, Any]) -> None:
    print()
    print(f"{'subject':10s} {'W':14s} {'preset':8s} {'method':14s} {'success':>8s} {'median':>8s} "
          f"{'p90':>8s} {'signif.':>8s}")
    for c in report["cases"]:
        for m, s in c["summary"].items():
            def f(x: float | None, unit: str = "") -> str:
                return "-" if x is None else f"{x:.1f}{unit}"
            print(f"{c['subject']:10s} {str(c['weights']):14s} {c['preset']:8s} {m:14s} "
                  f"{f(s['success_pct'], '%'):>8s} {f(s['median_s'], 's'):>8s} {f(s['p90_s'], 's'):>8s} "
                  f"{f(s['significant_pct'], '%'):>8s}")
        if c.get("fatigue_ratio") is not None:
            print(f"  model: second/first trial time to success (fatigue) = {c['fatigue_ratio']:.2f}")
    for m, groups in report.get("subgroups", {}).items():
        print(f"\nsuccess by subgroup, {m} (population of {a.population}, seed {a.population_seed}):")
        for g in groups:
            track = g["median_rms_tracking_error_cm"]
            print(f"  {g['grouping']:16s} {g['group']:12s} {g['subjects']:3d} subjects {g['trials']:4d} trials "
                  f"success {100 * g['convergence_rate']:5.1f} %  aborted {g['aborted']}  "
                  f"tracking {'-' if track is None else f'{track:.2f} cm'}")
    if a.json:
        Path(a.json).write_text(json.dumps(report, indent=1, default=float))
    if a.plot:
        _plot(report, Path(a.plot))


def _plot(report: dict[str, Any], path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    cases = report["cases"]
    fig, axes = plt.subplots(1, max(1, len(cases)), figsize=(4.5 * max(1, len(cases)), 3.6), squeeze=False)
    for ax, c in zip(axes[0], cases, strict=False):
        for i, (m, trials) in enumerate(c["trials"].items()):
            ts = [t["time_s"] for t in trials]
            ok = [x for x in ts if x is not None]
            ax.scatter([i] * len(ok), ok, s=14)
            ax.text(i, 2, f"{c['summary'][m]['success_pct']:.0f}%", ha="center", fontsize=8)
        ax.set_xticks(range(len(c["trials"])), list(c["trials"]), rotation=20, fontsize=8)
        ax.set_ylabel("time to success (s)")
        ax.set_title(f"{c['subject']} {c['weights']} {c['preset']}", fontsize=9)
        ax.axhspan(23.9, 28.2, color="0.9", zorder=0)
    fig.tight_layout()
    fig.savefig(path, dpi=110)


if __name__ == "__main__":
    raise SystemExit(main())
