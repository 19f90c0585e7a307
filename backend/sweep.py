"""In-silico parameter sweeps: ``myoseek sweep``.

Runs the Cartesian grid subjects × seeds × θ0 × ESC parameters × weights on the simulated rig in
parallel worker processes, writes one row per trial as it finishes (so a sweep interrupted with
Ctrl-C keeps every finished row), then prints a summary per parameter setting and draws a plot.

``--population N --population-seed S`` replaces ``--subjects`` by N subjects sampled from the
virtual cohort (:mod:`hardware.sim.population`, docs/cohort.md), written as YAML beside the
results (``<out stem>-subjects/``); every grid point runs on each of them, every row carries the
subject's key parameters (:data:`POPULATION_COLUMNS`) and the summary adds success by subgroup
(sex × age band, height and strength terciles).
"""

from __future__ import annotations

import argparse
import csv
import itertools
import json
import math
import multiprocessing as mp
import re
import statistics
import sys
import time
from collections.abc import Iterator, Sequence
from pathlib import Path
from typing import Any, NoReturn

from core.errors import InputError

ESC_KEYS = ("a", "omega", "omega_l", "omega_h", "k", "phase")  # == backend.control.settings.ESC_NAMES (the CSV columns)
RESULT_COLUMNS = (
    "subject", "seed", "theta0_deg", "weights", "esc_a", "esc_omega", "esc_omega_l", "esc_omega_h",
    "esc_k", "esc_phase", "status", "converged", "solution_deg", "convergence_time_s",
    "final_theta_deg", "rms_tracking_error_cm", "mean_J", "duration_s", "wall_s", "error", "exercise",
    "worker",
)
#: Columns that name a grid point (a resumed sweep skips points whose key is in the output).
KEY_COLUMNS = ("subject", "seed", "theta0_deg", "weights") + tuple(f"esc_{k}" for k in ESC_KEYS) + (
    "exercise",)
#: Extra columns of a population sweep (``--population N``): the subject's key parameters.
POPULATION_COLUMNS = (
    "sex", "age_y", "age_band", "height_cm", "mass_kg", "bmi", "strength_scale", "handedness",
    "shoulder_above_hand_m", "stiffness_n_m", "delay_s",
)


class SweepError(InputError, ValueError):
    """An invalid grid value; the message names the option."""


def _fail(msg: str) -> NoReturn:
    raise SweepError(msg)


class _Parser(argparse.ArgumentParser):
    def error(self, message: str) -> NoReturn:
        _fail(message)


def parse_int_range(text: str, name: str) -> list[int]:
    """``0-9`` or ``1,4,7`` or ``0-3,8``."""
    out: list[int] = []
    for part in text.split(","):
        part = part.strip()
        if not part:
            continue
        m = re.fullmatch(r"(-?\d+)(?:-(-?\d+))?", part)
        if m is None:
            _fail(f"{name}: expected integers or ranges like 0-9, got {part!r}")
        lo = int(m.group(1))
        hi = int(m.group(2)) if m.group(2) is not None else lo
        if hi < lo:
            _fail(f"{name}: range {part!r} is empty (end below start)")
        out.extend(range(lo, hi + 1))
    if not out:
        _fail(f"{name}: no values given")
    return out


def parse_floats(text: str, name: str, lo: float | None = None, hi: float | None = None,
                 lo_open: bool = False) -> list[float]:
    out = []
    for part in text.split(","):
        part = part.strip()
        if not part:
            continue
        try:
            v = float(part)
        except ValueError:
            _fail(f"{name}: expected comma-separated numbers, got {part!r}")
        if not math.isfinite(v):
            _fail(f"{name}: {part!r} is not finite")
        if lo is not None and (v < lo or (lo_open and v == lo)):
            _fail(f"{name}: {v:g} is out of range (must be {'>' if lo_open else '>='} {lo:g})")
        if hi is not None and v > hi:
            _fail(f"{name}: {v:g} is out of range (must be <= {hi:g})")
        out.append(v)
    if not out:
        _fail(f"{name}: no values given")
    return out


def build_grid(args: argparse.Namespace) -> list[dict[str, Any]]:
    from backend.control.objective import validate_weights
    from backend.control.settings import setting
    from backend.rt.trial import PAPER_ESC, TrialConfig, TrialConfigError
    from hardware.sim.profiles import ProfileError, load_profile
    from hardware.sim.profiles import list_profiles as list_subjects

    subjects = [s.strip() for s in args.subjects.split(",") if s.strip()]
    population: dict[str, dict[str, Any]] = {}
    if getattr(args, "population", None) is not None:
        subjects, population = _population_subjects(args)
    for s in subjects:
        if Path(s).suffix in (".yaml", ".yml"):
            try:
                load_profile(s)
            except (ProfileError, OSError) as exc:
                _fail(f"--subjects: {s}: {exc}")
        elif s not in list_subjects():
            _fail(f"--subjects: unknown subject {s!r}; available: {', '.join(list_subjects())} or PATH.yaml")
    seeds = parse_int_range(args.seeds, "--seeds")
    th0 = setting("theta0_deg")
    thetas = parse_floats(args.theta0_deg, "--theta0-deg", th0.lo, th0.hi, lo_open=th0.lo_open)
    weight_sets = []
    for w in args.weights.split(";"):
        vals = parse_floats(w, "--weights")
        try:
            weight_sets.append([float(x) for x in validate_weights(vals)])
        except ValueError as exc:
            _fail(f"--weights: {exc}")
    esc_axes: dict[str, list[float]] = {}
    for k in ESC_KEYS:
        text = getattr(args, f"esc_{k}")
        st = setting(f"esc.{k}")  # bounds from the settings model (backend.control.settings)
        esc_axes[k] = [PAPER_ESC[k]] if text is None else parse_floats(
            text, f"--esc-{k.replace('_', '-')}", st.lo, st.hi, lo_open=st.lo_open)
    from backend.control.exercise import ExerciseError, resolve_exercise

    try:
        exercise = resolve_exercise(getattr(args, "exercise", None)).to_dict()
    except ExerciseError as exc:
        _fail(f"--exercise: {str(exc).split(': ', 1)[-1]}")
    grid = []
    for subj, seed, th, w, *esc_vals in itertools.product(
        subjects, seeds, thetas, weight_sets, *(esc_axes[k] for k in ESC_KEYS)
    ):
        esc = dict(zip(ESC_KEYS, esc_vals, strict=True))
        try:
            TrialConfig.from_dict({"weights": w, "theta0_rad": math.radians(th), "esc": esc,
                                   "max_duration_s": args.max_duration_s})
        except TrialConfigError as exc:
            _fail(f"--esc-*: the combination {esc} is invalid: {exc}")
        job = {"subject": subj, "seed": seed, "theta0_deg": th, "weights": w, "esc": esc,
               "max_duration_s": args.max_duration_s, "exercise": exercise}
        if population:
            job["subject_params"] = population[subj]
        grid.append(job)
    return grid


def _population_subjects(args: argparse.Namespace) -> tuple[list[str], dict[str, dict[str, Any]]]:
    """``--population N --population-seed S``: sample the cohort, write it next to ``--out``
    (``<out stem>-subjects/``), and return the YAML paths and each one's key parameters."""
    from hardware.sim.population import (
        PopulationError,
        age_band,
        key_parameters,
        sample_profiles,
        write_profiles,
    )

    n, seed = args.population, args.population_seed
    if not (1 <= n <= 10_000):
        _fail(f"--population: must be an integer in [1, 10000], got {n}")
    if not (0 <= seed < 2**63):
        _fail(f"--population-seed: must be an integer in [0, 2**63), got {seed}")
    out = Path(args.out)
    folder = out.with_name(f"{out.stem}-subjects")
    try:
        profiles = sample_profiles(n, seed)
        paths = write_profiles(profiles, folder, seed)
    except PopulationError as exc:
        _fail(f"--population: {exc}")
    params = {}
    for p, data in zip(paths, profiles, strict=True):
        kp = key_parameters(data)
        kp["age_band"] = age_band(kp["age_y"])
        params[str(p)] = kp
    return [str(p) for p in paths], params


def run_one(job: dict[str, Any]) -> dict[str, Any]:
    """Worker: one trial on a fresh simulated rig (rested subject); a failure becomes a row with
    status "error" and the message."""
    try:
        return _run_one(job)
    except Exception as exc:  # one failing grid point must not end the sweep
        return error_row(job, exc)


def _run_one(job: dict[str, Any]) -> dict[str, Any]:
    from backend.rt.runner import HeadlessSession

    sess = HeadlessSession(subject=job["subject"], seed=job["seed"])
    try:
        run = sess.run_trial({
            "weights": job["weights"],
            "theta0_rad": math.radians(job["theta0_deg"]),
            "max_duration_s": job["max_duration_s"],
            "stop_on_convergence": job.get("stop_on_convergence", True),
            "esc": job["esc"],
            "seeker": "classic",  # the grid is over the classic ESC's parameters
            "exercise": job.get("exercise"),
        }, record=False)
    finally:
        sess.close()
    s = run.summary()
    row = {"subject": job["subject"], "seed": job["seed"], "theta0_deg": job["theta0_deg"],
           "weights": ",".join(f"{x:g}" for x in job["weights"])}
    for k in ESC_KEYS:
        row[f"esc_{k}"] = job["esc"][k]
    for k in ("status", "converged", "solution_deg", "convergence_time_s", "final_theta_deg",
              "rms_tracking_error_cm", "mean_J", "duration_s"):
        row[k] = s[k]
    row["exercise"] = (job.get("exercise") or {}).get("name")
    row["wall_s"] = round(run.wall_s, 3)
    row["error"] = None
    row.update(job.get("subject_params", {}))
    return row


def _run_jobs(grid: list[dict[str, Any]], workers: int) -> Iterator[dict[str, Any]]:
    if workers <= 1:
        for job in grid:
            yield run_one(job)
        return
    ctx = mp.get_context("spawn")
    pool = ctx.Pool(workers)
    try:
        yield from pool.imap_unordered(run_one, grid)
        pool.close()
    except BaseException:
        pool.terminate()
        raise
    finally:
        pool.join()


def _task_on_worker(fn: Any, job: dict[str, Any]) -> tuple[Any, str]:
    """What a Dask task runs: ``fn(job)`` and the name of the worker that ran it (its ``--name``
    when one was given, otherwise its address)."""
    try:
        from distributed import get_worker

        w = get_worker()
        name = w.name if isinstance(w.name, str) and w.name else w.address
    except (ImportError, ValueError):
        name = "local"
    return fn(job), str(name)


def _warm_worker() -> float:
    from backend.kernels import warm_up

    return warm_up()


def open_client(scheduler: str | None = None, workers: int | None = None) -> tuple[Any, Any]:
    """A ``distributed.Client`` on ``scheduler`` (``tcp://HOST:8786``), or on a new
    ``LocalCluster`` of ``workers`` processes (default: one per core) with one thread each.
    Returns ``(client, cluster)``; ``cluster`` is None for an external scheduler. Every worker
    loads the compiled kernels before the first task."""
    import os

    from distributed import Client, LocalCluster

    cluster = None
    if scheduler:
        client = Client(scheduler, timeout="20s")
    else:
        n = workers or os.cpu_count() or 1
        cluster = LocalCluster(n_workers=n, threads_per_worker=1, processes=True,
                               dashboard_address=None, silence_logs=40)
        client = Client(cluster)
    client.run(_warm_worker)
    return client, cluster


def dask_map(fn: Any, jobs: Sequence[dict[str, Any]], client: Any,
             on_error: Any = None) -> Iterator[tuple[dict[str, Any], Any, str]]:
    """Submit ``fn(job)`` for every job as one Dask task each and yield ``(job, result, worker)``
    as tasks finish. A task that fails outside ``fn`` (its worker died, say) yields
    ``on_error(job, exc)`` as result and worker "?" (raises if ``on_error`` is None).
    ``fn`` must be importable on the workers (a module-level function). Used by ``myoseek
    sweep``; ``benchmarks/seek.py`` can submit its trials the same way."""
    from distributed import as_completed

    futures = {}
    for job in jobs:
        fut = client.submit(_task_on_worker, fn, job, pure=False)
        futures[fut] = job
    try:
        for fut in as_completed(futures):
            job = futures.pop(fut)
            try:
                result, worker = fut.result()
            except Exception as exc:  # noqa: BLE001 - a lost task must not end the sweep
                if on_error is None:
                    raise
                result, worker = on_error(job, exc), "?"
            yield job, result, worker
    finally:
        if futures:
            client.cancel(list(futures))


def error_row(job: dict[str, Any], exc: BaseException) -> dict[str, Any]:
    """The row of a grid point whose trial failed: its key, status "error" and the message."""
    row: dict[str, Any] = {k: None for k in RESULT_COLUMNS}
    row.update(subject=job["subject"], seed=job["seed"], theta0_deg=job["theta0_deg"],
               weights=",".join(f"{x:g}" for x in job["weights"]), status="error",
               converged=False, error=f"{type(exc).__name__}: {exc}")
    for k in ESC_KEYS:
        row[f"esc_{k}"] = job["esc"][k]
    row["exercise"] = (job.get("exercise") or {}).get("name")
    row.update(job.get("subject_params", {}))
    return row


def job_key(job: dict[str, Any]) -> tuple[Any, ...]:
    """The grid point of a job, as :func:`row_key` gives it for its row (an exercise preset, when
    the job names one, is part of the point)."""
    return (str(job["subject"]), int(job["seed"]), float(job["theta0_deg"]),
            ",".join(f"{x:g}" for x in job["weights"]),
            *(float(job["esc"][k]) for k in ESC_KEYS), (job.get("exercise") or {}).get("name"))


def row_key(row: dict[str, Any]) -> tuple[Any, ...]:
    """The grid point of a result row (as written to CSV: strings; or as produced: numbers)."""
    return (str(row["subject"]), int(row["seed"]), float(row["theta0_deg"]), str(row["weights"]),
            *(float(row[f"esc_{k}"]) for k in ESC_KEYS), row.get("exercise") or None)


def run_grid(grid: Sequence[dict[str, Any]], client: Any) -> Iterator[dict[str, Any]]:
    """Every grid point as a Dask task; rows (with ``worker``) as they finish. A failing point,
    inside the trial or on its worker, is an error row."""
    for _job, row, worker in dask_map(run_one, grid, client, on_error=error_row):
        row["worker"] = worker
        yield row


def summarize(rows: Sequence[dict[str, Any]]) -> list[dict[str, Any]]:
    """Per parameter setting (weights × ESC parameters × subject): rates and spreads."""
    keyf = ("subject", "weights") + tuple(f"esc_{k}" for k in ESC_KEYS)
    groups: dict[tuple[Any, ...], list[dict[str, Any]]] = {}
    for r in rows:
        groups.setdefault(tuple(r[k] for k in keyf), []).append(r)
    out = []
    for key, rs in sorted(groups.items(), key=lambda kv: str(kv[0])):
        conv = [r for r in rs if r["converged"]]
        sols = [r["solution_deg"] for r in conv]
        times = [r["convergence_time_s"] for r in conv]
        track = [r["rms_tracking_error_cm"] for r in rs if r["rms_tracking_error_cm"] is not None]
        out.append({
            **dict(zip(keyf, key, strict=True)),
            "trials": len(rs),
            "convergence_rate": len(conv) / len(rs),
            "median_convergence_time_s": statistics.median(times) if times else None,
            "solution_spread_deg": statistics.pstdev(sols) if len(sols) > 1 else 0.0 if sols else None,
            "solutions_deg": sorted(round(s, 1) for s in sols),
            "median_rms_tracking_error_cm": statistics.median(track) if track else None,
        })
    return out


def summarize_subgroups(rows: Sequence[dict[str, Any]]) -> list[dict[str, Any]]:
    """Population sweeps: success by subgroup (sex × age band, and height and strength terciles
    of the cohort); "success" = the trial ran to its end without a safety abort and converged."""
    pop = [r for r in rows if r.get("sex") is not None]
    if not pop:
        return []

    def tercile_labels(key: str) -> dict[int, str]:
        vals = sorted(float(r[key]) for r in pop)
        lo, hi = vals[len(vals) // 3], vals[(2 * len(vals)) // 3]
        return {id(r): ("low" if float(r[key]) < lo else "high" if float(r[key]) >= hi else "mid")
                for r in pop}

    h_t = tercile_labels("height_cm")
    s_t = tercile_labels("strength_scale")
    groupings: dict[str, Any] = {
        "sex × age": lambda r: f"{r['sex']} {r['age_band']}",
        "height tercile": lambda r: h_t[id(r)],
        "strength tercile": lambda r: s_t[id(r)],
    }
    out = []
    for gname, keyf in groupings.items():
        groups: dict[str, list[dict[str, Any]]] = {}
        for r in pop:
            groups.setdefault(keyf(r), []).append(r)
        for label, rs in sorted(groups.items()):
            track = [r["rms_tracking_error_cm"] for r in rs if r["rms_tracking_error_cm"] is not None]
            out.append({
                "grouping": gname, "group": label, "trials": len(rs),
                "subjects": len({r["subject"] for r in rs}),
                "aborted": sum(1 for r in rs if r["status"] == "aborted"),
                "errors": sum(1 for r in rs if r["status"] == "error"),
                "convergence_rate": sum(1 for r in rs if r["converged"]) / len(rs),
                "median_rms_tracking_error_cm": statistics.median(track) if track else None,
            })
    return out


def plot_sweep(rows: Sequence[dict[str, Any]], path: Path) -> None:
    """Convergence scatter: solution vs convergence time, coloured by ESC gain (like the paper's
    last figure), plus solution vs θ0."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (a1, a2) = plt.subplots(1, 2, figsize=(11, 4.5), constrained_layout=True)
    ks = sorted({r["esc_k"] for r in rows})
    cmap = plt.get_cmap("viridis", max(len(ks), 2))
    for i, k in enumerate(ks):
        rs = [r for r in rows if r["esc_k"] == k and r["converged"]]
        a1.scatter([r["convergence_time_s"] for r in rs], [r["solution_deg"] for r in rs], s=18,
                   color=cmap(i), label=f"k = {k:g}", alpha=0.8)
        a2.scatter([r["theta0_deg"] + (i - len(ks) / 2) for r in rs], [r["solution_deg"] for r in rs],
                   s=18, color=cmap(i), alpha=0.8)
        miss = [r for r in rows if r["esc_k"] == k and not r["converged"]
                and r["final_theta_deg"] is not None]
        a2.scatter([r["theta0_deg"] for r in miss], [r["final_theta_deg"] for r in miss], marker="x",
                   color=cmap(i), s=22)
    a1.set_xlabel("convergence time (s)")
    a1.set_ylabel("solution (deg)")
    a1.set_ylim(-90, 90)
    a1.grid(alpha=0.3)
    a1.legend(fontsize=8)
    a2.set_xlabel("θ0 (deg)")
    a2.set_ylabel("solution (deg); x = not converged (final θ̂)")
    a2.set_ylim(-90, 90)
    a2.grid(alpha=0.3)
    n_conv = sum(1 for r in rows if r["converged"])
    fig.suptitle(f"Sweep: {len(rows)} trials, {n_conv} converged")
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)


_STRING_COLUMNS = {"subject", "weights", "status", "error", "worker", "sex", "age_band",
                   "handedness", "exercise"}
_BOOL_COLUMNS = {"converged"}
_INT_COLUMNS = {"seed"}


def _parquet_schema(columns: Sequence[str]) -> Any:
    import pyarrow as pa

    def kind(c: str) -> Any:
        if c in _STRING_COLUMNS:
            return pa.string()
        if c in _BOOL_COLUMNS:
            return pa.bool_()
        if c in _INT_COLUMNS:
            return pa.int64()
        return pa.float64()

    return pa.schema([(c, kind(c)) for c in columns])


def _from_csv(row: dict[str, str], columns: Sequence[str]) -> dict[str, Any]:
    """A row read back from the CSV journal, with the types it was written with."""
    out: dict[str, Any] = {}
    for c in columns:
        v = row.get(c)
        if v is None or v == "":
            out[c] = None
        elif c in _STRING_COLUMNS:
            out[c] = v
        elif c in _BOOL_COLUMNS:
            out[c] = v == "True"
        elif c in _INT_COLUMNS:
            out[c] = int(v)
        else:
            out[c] = float(v)
    return out


class _RowWriter:
    """Streams finished rows to ``<stem>.csv`` (one flushed line per row: the journal a resumed
    sweep reads) and ``<stem>.parquet`` (a row group per batch, a valid file once closed; a
    resumed sweep rewrites it from the journal plus the new rows).

    ``resume``: keep the rows already in the CSV (:attr:`previous`) and append; otherwise start
    both files afresh.
    """

    def __init__(self, path: Path, population: bool = False, resume: bool = True,
                 parquet_every_s: float = 5.0) -> None:
        self.csv_path = path.with_suffix(".csv")
        self.parquet_path = path.with_suffix(".parquet")
        self.columns = RESULT_COLUMNS + (POPULATION_COLUMNS if population else ())
        self.previous: list[dict[str, Any]] = []
        self.rows: list[dict[str, Any]] = []
        self.csv_path.parent.mkdir(parents=True, exist_ok=True)
        if resume and self.csv_path.exists() and self.csv_path.stat().st_size > 0:
            with self.csv_path.open(newline="") as fh:
                reader = csv.DictReader(fh)
                if tuple(reader.fieldnames or ()) != self.columns:
                    _fail(f"--out: {self.csv_path} has columns {reader.fieldnames}, this sweep "
                          f"writes {list(self.columns)}; choose another --out to start afresh")
                self.previous = [_from_csv(r, self.columns) for r in reader]
            self._fh = self.csv_path.open("a", newline="")
            self._csv = csv.DictWriter(self._fh, fieldnames=self.columns)
        else:
            self._fh = self.csv_path.open("w", newline="")
            self._csv = csv.DictWriter(self._fh, fieldnames=self.columns)
            self._csv.writeheader()
            self._fh.flush()
        self._pq: Any = None
        self._pending: list[dict[str, Any]] = []
        self._every = parquet_every_s
        self._last = time.monotonic()
        try:
            import pyarrow.parquet as pq

            self._pq = pq.ParquetWriter(self.parquet_path, _parquet_schema(self.columns))
            if self.previous:
                self._write_parquet(self.previous)
        except ImportError:
            self._pq = None

    def done_keys(self) -> set[tuple[Any, ...]]:
        return {row_key(r) for r in self.previous}

    def _write_parquet(self, rows: list[dict[str, Any]]) -> None:
        import pyarrow as pa

        cols = {c: [r.get(c) for r in rows] for c in self.columns}
        self._pq.write_table(pa.table(cols, schema=self._pq.schema))

    def add(self, row: dict[str, Any]) -> None:
        self.rows.append(row)
        self._csv.writerow({c: row.get(c) for c in self.columns})
        self._fh.flush()
        if self._pq is not None:
            self._pending.append(row)
            now = time.monotonic()
            if now - self._last >= self._every:
                self._last = now
                self._write_parquet(self._pending)
                self._pending = []

    def close(self) -> None:
        self._fh.close()
        if self._pq is not None:
            if self._pending:
                self._write_parquet(self._pending)
                self._pending = []
            self._pq.close()
            self._pq = None


def build_parser() -> argparse.ArgumentParser:
    p = _Parser(prog="myoseek sweep", description=__doc__)
    p.add_argument("--subjects", default="default", help="comma-separated names or PATH.yaml")
    p.add_argument("--seeds", default="0", help="e.g. 0-9 or 0,3,5")
    from backend.control.settings import setting

    p.add_argument("--theta0-deg", default="0",
                   help=f"comma-separated, each {setting('theta0_deg').accepted()}")
    p.add_argument("--weights", default="1,5,3,5", help="W_m; several sets separated by ';'")
    for k in ESC_KEYS:
        st = setting(f"esc.{k}")
        p.add_argument(f"--esc-{k.replace('_', '-')}", dest=f"esc_{k}", default=None,
                       help=f"comma-separated values of the ESC {st.description}, each {st.accepted()} "
                       f"(default {st.default:g})")
    p.add_argument("--population", type=int, default=None, metavar="N",
                   help="run every grid point on each of N sampled subjects (docs/cohort.md) "
                   "instead of --subjects; results carry each subject's key parameters")
    p.add_argument("--population-seed", type=int, default=0, metavar="S",
                   help="seed of the sampled cohort (the same seed, the same subjects)")
    p.add_argument("--max-duration-s", type=float, default=90.0)
    p.add_argument("--exercise", default=None, help="exercise preset for every trial (default: the default preset)")
    p.add_argument("--workers", type=int, default=None,
                   help="worker processes of the local Dask cluster (default: one per core)")
    p.add_argument("--scheduler", default=None, metavar="tcp://HOST:8786",
                   help="run the trials on this Dask scheduler's workers instead of a local cluster")
    p.add_argument("--out", default="sweep-results.csv",
                   help="results.csv or results.parquet; both files are written (same stem), and "
                   "an existing one is resumed: grid points already in it are skipped")
    p.add_argument("--restart", action="store_true",
                   help="discard the rows already in --out instead of resuming")
    p.add_argument("--plot", default=None, help="PNG path (default: next to --out)")
    p.add_argument("--json", action="store_true", help="print the summary as JSON")
    p.add_argument("--no-progress", action="store_true")
    return p


def join_negative_values(argv: Sequence[str]) -> list[str]:
    """``--theta0-deg -60,0,60`` -> ``--theta0-deg=-60,0,60``: argparse takes a value that starts
    with '-' and is not a plain number for an option."""
    out: list[str] = []
    items = list(argv)
    i = 0
    while i < len(items):
        tok = items[i]
        nxt = items[i + 1] if i + 1 < len(items) else None
        if tok.startswith("--") and "=" not in tok and nxt is not None and re.match(r"^-\d", nxt):
            out.append(f"{tok}={nxt}")
            i += 2
        else:
            out.append(tok)
            i += 1
    return out


def main(argv: Sequence[str] | None = None) -> int:
    try:
        args = build_parser().parse_args(join_negative_values(sys.argv[1:] if argv is None else argv))
        if args.workers is not None and not (1 <= args.workers <= 256):
            _fail(f"--workers: must be in 1..256, got {args.workers}")
        if args.scheduler is not None and not re.fullmatch(r"(tcp|tls|inproc|ucx)://\S+",
                                                           args.scheduler):
            _fail(f"--scheduler: expected an address like tcp://HOST:8786, got {args.scheduler!r}")
        if not (0 < args.max_duration_s <= 3600):
            _fail(f"--max-duration-s: must be in (0, 3600], got {args.max_duration_s}")
        out = Path(args.out)
        if out.suffix not in (".csv", ".parquet"):
            _fail(f"--out: must end in .csv or .parquet, got {args.out!r}")
        if out.suffix == ".parquet":
            try:
                import pyarrow  # noqa: F401
            except ImportError:
                _fail("--out: writing .parquet needs pyarrow (pip install pyarrow); use .csv instead")
        grid = build_grid(args)
        writer = _RowWriter(out, population=args.population is not None, resume=not args.restart)
    except SweepError as exc:
        print(f"myoseek sweep: error: {exc}", file=sys.stderr)
        return 2
    plot_path = Path(args.plot) if args.plot else out.with_suffix(".png")
    done = writer.done_keys()
    todo = [job for job in grid if job_key(job) not in done]
    interrupted = False
    t0 = time.perf_counter()
    bar: Any = None
    client = cluster = None
    try:
        if todo:
            client, cluster = open_client(args.scheduler, args.workers)
        if not args.no_progress:
            from tqdm import tqdm

            bar = tqdm(total=len(grid), initial=len(grid) - len(todo), unit="trial",
                       file=sys.stderr, dynamic_ncols=True)
        n_conv = sum(1 for r in writer.previous if r["converged"])
        for row in run_grid(todo, client) if todo else ():
            writer.add(row)
            n_conv += 1 if row["converged"] else 0
            if bar is not None:
                bar.update(1)
                bar.set_postfix(converged=n_conv)
    except KeyboardInterrupt:
        interrupted = True
    finally:
        if bar is not None:
            bar.close()
        writer.close()
        if client is not None:
            client.close()
        if cluster is not None:
            cluster.close()
    wall = time.perf_counter() - t0
    wanted = {job_key(job) for job in grid}
    rows = [r for r in writer.previous if row_key(r) in wanted] + writer.rows
    summary = summarize(rows)
    subgroups = summarize_subgroups(rows)
    if rows:
        plot_sweep(rows, plot_path)
    if args.json:
        doc = {"trials": len(rows), "planned": len(grid), "ran": len(writer.rows),
               "skipped": len(grid) - len(todo), "interrupted": interrupted,
               "wall_s": round(wall, 2), "summary": summary, "out": str(out),
               "plot": str(plot_path) if rows else None}
        if args.population is not None:
            doc["population"] = {"n": args.population, "seed": args.population_seed}
            doc["subgroups"] = subgroups
        print(json.dumps(doc))
    else:
        resumed = f" ({len(grid) - len(todo)} already in {out.name})" if len(todo) < len(grid) else ""
        print(f"{len(rows)}/{len(grid)} trials, {len(writer.rows)} run in {wall:.1f} s{resumed}"
              f"{' (interrupted; finished rows kept, run again to resume)' if interrupted else ''}"
              f" -> {writer.csv_path}, {writer.parquet_path}")
        print(f"{'subject':<10}{'weights':<12}{'k':>8}{'a':>6}{'omega':>7}{'n':>5}{'conv':>7}"
              f"{'t_med(s)':>10}{'spread(°)':>11}{'track(cm)':>11}  solutions")
        for s in summary:
            tmed = "-" if s["median_convergence_time_s"] is None else f"{s['median_convergence_time_s']:.1f}"
            spr = "-" if s["solution_spread_deg"] is None else f"{s['solution_spread_deg']:.1f}"
            trk = "-" if s["median_rms_tracking_error_cm"] is None else f"{s['median_rms_tracking_error_cm']:.2f}"
            sols = ", ".join(f"{x:g}" for x in s["solutions_deg"][:8])
            print(f"{Path(str(s['subject'])).stem[:9]:<10}{s['weights']:<12}{s['esc_k']:>8g}{s['esc_a']:>6g}"
                  f"{s['esc_omega']:>7g}{s['trials']:>5}{100 * s['convergence_rate']:>6.0f}%"
                  f"{tmed:>10}{spr:>11}{trk:>11}  {sols}")
        if subgroups:
            print(f"\nby subgroup (population of {args.population}, seed {args.population_seed}):")
            print(f"{'grouping':<18}{'group':<16}{'subj':>5}{'n':>6}{'abort':>7}{'conv':>7}{'track(cm)':>11}")
            for g in subgroups:
                trk = "-" if g["median_rms_tracking_error_cm"] is None else f"{g['median_rms_tracking_error_cm']:.2f}"
                print(f"{g['grouping']:<18}{g['group']:<16}{g['subjects']:>5}{g['trials']:>6}"
                      f"{g['aborted']:>7}{100 * g['convergence_rate']:>6.0f}%{trk:>11}")
        if rows:
            print(f"plot: {plot_path}")
    return 130 if interrupted else 0
