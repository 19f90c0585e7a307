"""The ``myoseek`` command.

Every user error exits with status 2 and a one-line message naming what was wrong and what is
accepted; never a traceback.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import Any, NoReturn

import numpy as np

from core.errors import InputError, MyoSeekError


class CliError(InputError):
    """A user error: printed as ``myoseek: error: ...`` with exit status 2."""


def _fail(msg: str) -> NoReturn:
    raise CliError(msg)


class _Parser(argparse.ArgumentParser):
    def error(self, message: str) -> NoReturn:
        _fail(f"{self.prog}: {message}")


# ---------------------------------------------------------------------------- argument helpers
def _float_list(text: str, n: int | None, name: str) -> list[float]:
    try:
        vals = [float(x) for x in text.split(",") if x.strip() != ""]
    except ValueError:
        _fail(f"{name}: expected comma-separated numbers, got {text!r}")
    if n is not None and len(vals) != n:
        _fail(f"{name}: expected {n} comma-separated numbers, got {len(vals)} ({text!r})")
    return vals


def _weights(args: argparse.Namespace) -> list[float]:
    from backend.control.objective import validate_weights, weights_from_priorities

    if getattr(args, "priorities", None):
        names = [x.strip() for x in args.priorities.split(",")]
        try:
            return [float(x) for x in weights_from_priorities(names)]
        except ValueError as exc:
            _fail(f"--priorities: {exc}")
    w = _float_list(args.weights, 4, "--weights")
    try:
        return [float(x) for x in validate_weights(w)]
    except ValueError as exc:
        _fail(f"--weights: {exc}")


def _esc(args: argparse.Namespace) -> dict[str, float]:
    from backend.control.settings import ESC_NAMES, esc_defaults

    esc = esc_defaults()
    for k in ESC_NAMES:
        v = getattr(args, f"esc_{k}", None)
        if v is not None:
            esc[k] = v
    return esc


def _add_seeker_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("--seeker", default=None,
                   help="seeker that turns the ellipse: model (default) | classic (the paper's ESC, "
                   "--esc-* settings) | any registered name")
    p.add_argument("--seeker-param", action="append", default=[], metavar="KEY=VALUE",
                   help="a setting of the seeker, e.g. probe_max_deg=20 (repeatable)")


def _add_objective_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("--objective", default=None,
                   help="what the seeker maximises: weighted (default, the paper's J) | cocontraction | "
                   "any registered name (myoseek objectives)")
    p.add_argument("--objective-param", action="append", default=[], metavar="KEY=VALUE",
                   help="a setting of the objective, e.g. lambda=2 (repeatable)")


def _objective(args: argparse.Namespace) -> dict[str, Any]:
    """``objective`` and ``objective_params`` for a trial config."""
    from backend.control.objectives import DEFAULT_OBJECTIVE, ObjectiveParamError, validate_params

    name = args.objective or DEFAULT_OBJECTIVE
    params: dict[str, Any] = {}
    for item in args.objective_param:
        key, sep, value = item.partition("=")
        if not sep or not key.strip():
            _fail(f"--objective-param: expected KEY=VALUE, got {item!r}")
        try:
            params[key.strip()] = float(value)
        except ValueError:
            _fail(f"--objective-param {key.strip()}: expected a number, got {value!r}")
    try:
        validate_params(name, params)
    except ObjectiveParamError as exc:
        flag = "--objective" if exc.field == "objective" else f"--objective-param {exc.field.split('.', 1)[-1]}"
        _fail(f"{flag}: {exc}")
    return {"objective": name, "objective_params": params}


def cmd_objectives(args: argparse.Namespace) -> int:
    from backend.control.objectives import DEFAULT_OBJECTIVE, get_spec, objective_names

    specs = [get_spec(n).describe() for n in objective_names()]
    if args.json:
        print(json.dumps({"default": DEFAULT_OBJECTIVE, "objectives": specs}))
        return 0
    for d in specs:
        mark = " (default)" if d["name"] == DEFAULT_OBJECTIVE else ""
        print(f"{d['name']:<15}{d['description']}{mark}")
        if d["formula"]:
            print(f"{'':<15}{d['formula']}")
        for prm in d["params"]:
            print(f"{'':<15}{prm['name']} = {prm['default']:g} in [{prm['min']:g}, {prm['max']:g}] {prm['unit']}".rstrip()
                  + (f": {prm['description']}" if prm["description"] else ""))
    return 0


def _seeker(args: argparse.Namespace) -> dict[str, Any]:
    """``seeker`` and ``seeker_params`` for a trial config (validated by TrialConfig)."""
    from backend.control.seekers import DEFAULT_SEEKER, SeekerParamError, validate_params

    name = args.seeker or DEFAULT_SEEKER
    params: dict[str, Any] = {}
    for item in args.seeker_param:
        key, sep, value = item.partition("=")
        if not sep or not key.strip():
            _fail(f"--seeker-param: expected KEY=VALUE, got {item!r}")
        try:
            params[key.strip()] = float(value)
        except ValueError:
            _fail(f"--seeker-param {key.strip()}: expected a number, got {value!r}")
    try:
        validate_params(name, params)
    except SeekerParamError as exc:
        flag = "--seeker" if exc.field == "seeker" else f"--seeker-param {exc.field.split('.', 1)[-1]}"
        _fail(f"{flag}: {exc}")
    return {"seeker": name, "seeker_params": params}


def _check_subject(name: str) -> str:
    from hardware.sim.profiles import ProfileError, load_profile
    from hardware.sim.profiles import list_profiles as list_subjects

    if Path(name).suffix in (".yaml", ".yml"):
        if not Path(name).exists():
            _fail(f"--subject: no such profile file {name!r}")
        try:
            load_profile(name)
        except ProfileError as exc:
            _fail(f"--subject {name}: {exc}")
        return name
    if name not in list_subjects():
        _fail(f"--subject: unknown subject {name!r}; available: {', '.join(list_subjects())} (or a PATH.yaml)")
    return name


def _add_trial_args(p: argparse.ArgumentParser) -> None:
    g = p.add_mutually_exclusive_group()
    g.add_argument("--weights", default="1,5,3,5", help="W_m for the four muscles, e.g. 1,5,3,5")
    g.add_argument("--priorities", help="four of low|medium|high, e.g. low,high,medium,high")
    p.add_argument("--subject", default="default", help="built-in subject name or PATH.yaml")
    p.add_argument("--seed", type=int, default=0)


_EXERCISE_FLAGS = (
    ("semi-major-m", "semi_major_m", float, "ellipse semi-major axis (m)"),
    ("semi-minor-m", "semi_minor_m", float, "ellipse semi-minor axis (m)"),
    ("period-s", "period_s", float, "revolution period (s)"),
    ("direction", "direction", int, "+1 counter-clockwise, -1 clockwise"),
    ("interaction", "interaction", str, "none | resist | assist"),
    ("damping", "damping_n_s_m", float, "resist: viscous damping (N·s/m)"),
    ("stiffness", "stiffness_n_m", float, "assist: spring toward the cursor (N/m)"),
    ("force-cap-n", "force_cap_n", float, "assist: force cap (N)"),
)


def _add_exercise_args(p: argparse.ArgumentParser) -> None:
    from backend.control.exercise import DEFAULT_EXERCISE

    p.add_argument("--exercise", default=None, metavar="NAME",
                   help=f"exercise preset (default {DEFAULT_EXERCISE}; `myoseek exercises` lists them)")
    for flag, dest, typ, text in _EXERCISE_FLAGS:
        p.add_argument(f"--{flag}", dest=f"ex_{dest}", type=typ, default=None, help=f"override the preset's {text}")


def _exercise(args: argparse.Namespace, period_override: float | None = None) -> Any:
    """The trial's exercise from ``--exercise`` and the override flags; exit 2 naming the flag."""
    from backend.control.exercise import ExerciseError, resolve_exercise

    spec: dict[str, Any] = {"preset": args.exercise} if args.exercise is not None else {}
    if not spec:
        from backend.control.exercise import DEFAULT_EXERCISE

        spec = {"preset": DEFAULT_EXERCISE}
    for _flag, dest, _typ, _text in _EXERCISE_FLAGS:
        v = getattr(args, f"ex_{dest}", None)
        if v is not None:
            spec[dest] = v
    if period_override is not None:
        spec["period_s"] = period_override
    try:
        return resolve_exercise(spec)
    except ExerciseError as exc:
        field = exc.field.split(".")[-1]
        flag = next((f"--{f}" for f, d, _t, _x in _EXERCISE_FLAGS if d == field), "--exercise")
        if field == "period_s" and period_override is not None:
            flag = "--t-rev-s"
        _fail(f"{flag}: {str(exc).split(': ', 1)[-1]}")


def _setting_help(name: str) -> str:
    """A flag's help from the settings model: description, accepted range and default."""
    from backend.control.settings import setting

    st = setting(name)
    return f"{st.description}; {st.accepted()} (default {st.default:g})"


def _default(name: str) -> Any:
    from backend.control.settings import setting

    return setting(name).default


def _add_esc_args(p: argparse.ArgumentParser) -> None:
    from backend.control.settings import ESC

    for st in ESC:
        p.add_argument(f"--esc-{st.name.replace('_', '-')}", dest=f"esc_{st.name}", type=float, default=None,
                       help=f"ESC: {_setting_help('esc.' + st.name)}")


# ---------------------------------------------------------------------------- commands
def cmd_simulate(args: argparse.Namespace) -> int:
    from backend.rt.runner import HeadlessSession
    from backend.rt.trial import TrialConfig, TrialConfigError

    subject = _check_subject(args.subject)
    weights = _weights(args)
    from backend.control.settings import SettingError, setting

    for name in ("theta0_deg", "max_duration_s"):
        try:
            setting(name).check(getattr(args, name))
        except SettingError as exc:
            _fail(f"--{name.replace('_', '-')}: {exc.message}")
    try:
        cfg = TrialConfig.from_dict({
            "weights": weights,
            "theta0_rad": math.radians(args.theta0_deg),
            "max_duration_s": args.max_duration_s,
            "stop_on_convergence": not args.no_stop_on_convergence,
            "esc": _esc(args),
            "exercise": _exercise(args, args.t_rev_s).to_dict(),
            **_seeker(args),
            **_objective(args),
        })
    except TrialConfigError as exc:
        _fail(f"--{exc.field.replace('_', '-').replace('.', '-')}: {exc}")
    if args.out and Path(args.out).suffix not in (".csv", ".npz"):
        _fail(f"--out: must end in .csv or .npz, got {args.out!r}")
    if args.plot and Path(args.plot).suffix != ".png":
        _fail(f"--plot: must end in .png, got {args.plot!r}")
    sess = HeadlessSession(subject=subject, seed=args.seed)
    try:
        run = sess.run_trial(cfg, record=bool(args.out or args.plot))
        fault = sess.tick.safety.reason if run.status == "aborted" else None
    finally:
        sess.close()
    if fault:
        print(f"myoseek: the trial was aborted by a safety fault: {fault}", file=sys.stderr)
    summary = run.summary()
    if args.out:
        _write_rows(Path(args.out), run.rows, run.layout, run.result.get("telemetry", {}).get("obj_extra", ()))
    if args.plot:
        from backend.reports import plot_trial

        plot_trial(run.rows, Path(args.plot), title=f"W_m = {weights}", layout=run.layout)
    if args.json:
        print(json.dumps(summary))
    else:
        _print_summary(summary)
    return 1 if fault else 0


def _print_summary(s: dict[str, Any]) -> None:
    print(f"status            {s['status']}")
    print(f"weights           {s['weights']}")
    print(f"converged         {s['converged']}")
    if s["converged"]:
        print(f"solution          {s['solution_deg']:.2f} deg")
        print(f"convergence time  {s['convergence_time_s']:.1f} s")
    print(f"final theta       {s['final_theta_deg']:.2f} deg")
    ev = s.get("evidence")
    if ev:
        print(f"seeker            {s.get('seeker')}")
        print(f"verdict           {ev['label']}")
        gain = "-" if ev["gain_pct"] is None else (
            f"{ev['gain_pct']:+.1f} % [{ev['gain_ci_pct'][0]:+.1f}, {ev['gain_ci_pct'][1]:+.1f}]")
        ci = "-" if ev["ci_deg"] is None else f"[{ev['ci_deg'][0]:.1f}, {ev['ci_deg'][1]:.1f}] deg"
        p = "-" if ev["p_value"] is None else f"{ev['p_value']:.2g}"
        print(f"evidence          travel {ev['travel_deg']:.1f} deg, J gain over theta0 {gain}, "
              f"optimum interval {ci}, p = {p}")
    if s["rms_tracking_error_cm"] is not None:
        print(f"RMS tracking      {s['rms_tracking_error_cm']:.2f} cm")
    if s["mean_J"] is not None:
        print(f"mean J            {s['mean_J'] * 1e6:.1f} µV")
    print(f"speed             {s['sim_speed_factor']:.1f}x real time")


def _write_rows(path: Path, rows: np.ndarray | None, layout: Any = None, obj_extra: Any = ()) -> None:
    from backend.columns import row_columns  # the export's names (SI units)
    from core.telemetry import DEFAULT_LAYOUT

    COLUMN_NAMES = row_columns(layout or DEFAULT_LAYOUT, obj_extra)
    assert rows is not None
    path.parent.mkdir(parents=True, exist_ok=True)
    if path.suffix == ".npz":
        np.savez_compressed(path, rows=rows, columns=np.array(COLUMN_NAMES))
    else:
        np.savetxt(path, rows, delimiter=",", header=",".join(COLUMN_NAMES), comments="", fmt="%.9g")


def cmd_landscape(args: argparse.Namespace) -> int:
    from backend.rt.runner import landscape, local_maxima_deg

    subject = _check_subject(args.subject)
    weights = _weights(args)
    if not (0.5 <= args.step_deg <= 45):
        _fail(f"--step-deg: must be in [0.5, 45], got {args.step_deg}")
    n = int(round(180.0 / args.step_deg))
    thetas_deg = 90.0 - args.step_deg * np.arange(n)[::-1]  # (-90, 90]
    if not (1 <= args.revolutions <= 100):
        _fail(f"--revolutions: must be in 1..100, got {args.revolutions}")
    ex = _exercise(args)
    j, rms = landscape(tuple(weights), np.radians(thetas_deg), subject=subject, seed=args.seed,
                       fatigue=args.fatigue, measure_revolutions=args.revolutions, exercise=ex,
                       return_tracking=True)
    maxima = local_maxima_deg(thetas_deg, j)
    finite = j[np.isfinite(j)]
    ptp = float(100.0 * np.ptp(finite) / np.mean(finite)) if finite.size else None
    rms_cm = float(100.0 * math.sqrt(np.nanmean(np.square(rms)))) if np.isfinite(rms).any() else None
    if args.json:
        print(json.dumps({"weights": weights, "subject": subject, "exercise": ex.to_dict(),
                          "theta_deg": [float(x) for x in thetas_deg],
                          "J": [float(f"{x:.6g}") for x in j], "local_maxima_deg": maxima,
                          "peak_to_peak_pct": ptp, "rms_tracking_error_cm": rms_cm}))
    else:
        jmax = float(np.nanmax(j))
        for th, v in zip(thetas_deg, j, strict=True):
            bar = "#" * int(40 * v / jmax) if math.isfinite(v) and jmax > 0 else ""
            print(f"{th:7.1f} deg  {v * 1e6:8.1f} µV  {bar}")
        print("local maxima (deg):", ", ".join(f"{m:.1f}" for m in maxima))
        print(f"exercise {ex.name}: {ex.label()}; peak to peak {ptp:.1f} %; RMS tracking {rms_cm:.2f} cm")
    return 0


def cmd_probe(args: argparse.Namespace) -> int:
    from backend.probe import run_probe

    subject = _check_subject(args.subject)
    weights = _weights(args)
    if not (5 <= args.orientations <= 36):
        _fail(f"--orientations: must be in 5..36, got {args.orientations}")
    if not (1 <= args.revolutions <= 50):
        _fail(f"--revolutions: must be in 1..50, got {args.revolutions}")
    from backend.probe import MIN_REVOLUTION_MEANS

    if args.orientations * args.revolutions < MIN_REVOLUTION_MEANS:
        _fail(f"--revolutions: orientations × revolutions must be at least {MIN_REVOLUTION_MEANS} "
              f"(the fit has 6 parameters), got {args.orientations} × {args.revolutions}")
    ex = _exercise(args)
    out = run_probe(weights, subject=subject, seed=args.seed, exercise=ex,
                    orientations=args.orientations, revolutions=args.revolutions,
                    fatigue=not args.no_fatigue)
    out["subject"] = subject
    if args.json:
        print(json.dumps(out))
        return 0 if out["status"] == "completed" and "error" not in out else 1
    if "error" in out:
        print(f"myoseek: probe {out['status']}: {out['error']}", file=sys.stderr)
        return 1
    print(f"exercise          {ex.name}: {ex.label()}")
    scale, unit = _j_scale(out["J"])
    for th, jv in zip(out["theta_deg"], out["J"], strict=True):
        print(f"  {th:7.1f} deg  {jv * scale:8.4f} {unit}")
    print(out["summary"])
    lo, hi = out["ci_deg"]
    print(f"optimum           {out['optimum_deg']:.1f} deg, 95 % interval [{lo:.1f}, {hi:.1f}] deg")
    print(f"peak to peak      {out['peak_to_peak_pct']:.1f} % ± {out['peak_to_peak_sd_pct']:.1f} %  (p = {out['p_value']:.3g})")
    print(f"curvature         {out['curvature_per_rad2'] * scale:.4g} {unit}/rad²")
    k = out["suggested_k"]
    print(f"suggested k       {'-' if k is None else f'{k:.4g}'} (classic ESC, a = {out['suggested_k_a_rad']} rad, "
          f"tau = {out['suggested_k_tau_s']} s)")
    print(f"rig time          {out['duration_s']:.1f} s; RMS tracking {out['rms_tracking_error_cm']:.2f} cm")
    return 0


def _j_scale(values: list[float]) -> tuple[float, str]:
    """Scale and unit to print J (volts) readably: mV or µV."""
    m = max((abs(v) for v in values if math.isfinite(v)), default=0.0)
    return (1e3, "mV") if m >= 1e-4 else (1e6, "µV")


def cmd_exercises(args: argparse.Namespace) -> int:
    from backend.control.exercise import BOUNDS, DEFAULT_EXERCISE, list_exercises

    presets = list_exercises()
    if args.json:
        print(json.dumps({"default": DEFAULT_EXERCISE, "presets": [p.to_dict() for p in presets],
                          "bounds": {k: list(v) for k, v in BOUNDS.items()}}))
        return 0
    for p in presets:
        mark = " (default)" if p.name == DEFAULT_EXERCISE else ""
        print(f"{p.name:<15}{p.label()}{mark}")
        if p.description:
            print(f"{'':<15}{p.description}")
    return 0


def _json_default(x: Any) -> Any:
    """numpy scalars and arrays in a result, for ``json.dumps``."""
    if isinstance(x, np.generic):
        return x.item()
    if isinstance(x, np.ndarray):
        return x.tolist()
    raise TypeError(f"not JSON serialisable: {type(x).__name__}")


def cmd_protocol(args: argparse.Namespace) -> int:
    from backend.protocols.schema import ProtocolError, load_protocol

    try:
        proto = load_protocol(args.file)
    except ProtocolError as exc:
        _fail(f"protocol {args.file}: {exc}")
    if args.action == "validate":
        print(f"{proto.name}: valid, {len(proto.steps)} steps, {len(proto.trial_plan())} trials")
        return 0
    from backend.protocols.headless import run_protocol

    subject = _check_subject(args.subject)

    def progress(kind: str, info: dict[str, Any]) -> None:
        if not args.json:
            if kind == "trial":
                print(f"  {info['set']} trial {info['trial']}: {info['status']}", file=sys.stderr)
            else:
                print(f"  {kind} done", file=sys.stderr)

    out = run_protocol(proto, subject=subject, seed=args.seed, on_step=progress)
    rows = out["trials"]
    if out.get("aborted"):
        print(f"myoseek: protocol stopped: {out['aborted']}", file=sys.stderr)
    keys = ("set", "weights", "trial", "status", "fault", "solution_deg", "convergence_time_s",
            "converged", "rms_tracking_error_cm", "mean_J", "seeker", "evidence")
    status = 1 if out.get("aborted") else 0
    if args.json:
        # one object: the set trials (the keys scripts read), the probes with their fitted
        # landscapes, the calibration, and why the run stopped (null when it ran to the end)
        print(json.dumps({"protocol": proto.name, "subject": subject, "seed": args.seed,
                          "trials": [{k: r.get(k) for k in keys} for r in rows],
                          "probes": out.get("probes") or [], "calibration": out.get("calibration"),
                          "aborted": out.get("aborted")}, default=_json_default))
        return status
    print(f"{'Weight factor':<16}{'Trial':>6}{'Solution (deg)':>16}{'Conv. time (s)':>16}"
          f"{'RMS track (cm)':>16}{'mean J (V)':>12}  Verdict")
    for r in rows:
        w = "[" + ",".join(f"{x:g}" for x in r["weights"]) + "]"
        sol = "-" if r["solution_deg"] is None else f"{r['solution_deg']:.2f}"
        ct = "-" if r["convergence_time_s"] is None else f"{r['convergence_time_s']:.1f}"
        rms = "-" if r["rms_tracking_error_cm"] is None else f"{r['rms_tracking_error_cm']:.2f}"
        mj = "-" if r["mean_J"] is None else f"{r['mean_J']:.4g}"
        verdict = (r.get("evidence") or {}).get("label", "-")
        print(f"{w:<16}{r['trial']:>6}{sol:>16}{ct:>16}{rms:>16}{mj:>12}  {verdict}")
    for pr in out.get("probes") or []:
        print(f"{pr['name']}: {pr.get('summary') or pr.get('error')}")
    return status


def cmd_subjects_sample(args: argparse.Namespace) -> int:
    """``myoseek subjects sample --n N --seed S [--out DIR]``: a virtual cohort as YAML."""
    import yaml

    from hardware.sim.population import PopulationError, sample_profiles, write_profiles

    if args.n is None:
        _fail("subjects sample --n: required, an integer in [1, 100000]")
    if not (1 <= args.n <= 100_000):
        _fail(f"subjects sample --n: must be an integer in [1, 100000], got {args.n}")
    if not (0 <= args.seed < 2**63):
        _fail(f"subjects sample --seed: must be an integer in [0, 2**63), got {args.seed}")
    try:
        profiles = sample_profiles(args.n, args.seed)
        if args.out:
            paths = write_profiles(profiles, args.out, args.seed)
            print(f"{len(paths)} subject profiles (seed {args.seed}) -> {args.out}")
        else:
            print(yaml.safe_dump_all(profiles, sort_keys=False), end="")
    except PopulationError as exc:
        _fail(f"subjects sample: {exc}")
    return 0


def cmd_subjects(args: argparse.Namespace) -> int:
    from hardware.sim.profiles import list_profiles as list_subjects
    from hardware.sim.profiles import load_profile

    if getattr(args, "action", None) == "sample":
        return cmd_subjects_sample(args)
    names = list_subjects()
    if args.json:
        print(json.dumps(names))
        return 0
    for name in names:
        prof = load_profile(name)
        desc = getattr(prof, "description", "") or ""
        print(f"{name:<16}{desc}")
    return 0


def cmd_serve(args: argparse.Namespace) -> int:
    if args.time_scale != 1.0 and not args.rig.startswith(("sim", "wam-sim")):
        _fail(f"--time-scale: only 1.0 is allowed on a real rig ({args.rig!r}); >1 only on simulated rigs")
    for name in ("port", "viser_port"):
        v = getattr(args, name)
        if v is not None and not (0 <= v <= 65535):
            _fail(f"--{name.replace('_', '-')}: must be a TCP port in 0..65535, got {v}")
    if not (0 < args.time_scale <= 50):
        _fail(f"--time-scale: must be in (0, 50], got {args.time_scale}")
    from backend.api.app import serve

    serve(rig=args.rig, host=args.host, port=args.port, viser_port=args.viser_port,
          time_scale=args.time_scale)
    return 0


def cmd_users(args: argparse.Namespace, rest: list[str]) -> int:
    from backend.api.app import users_cli

    return int(users_cli(rest))


def cmd_db(args: argparse.Namespace) -> int:
    from backend.db.session import upgrade

    try:
        upgrade(args.url)
    except Exception as exc:  # a bad URL or an unreachable server: say which, no traceback
        _fail(f"db upgrade: could not upgrade {args.url or 'the configured database'}: "
              f"{type(exc).__name__}: {str(exc).splitlines()[0] if str(exc) else ''}")
    print("database upgraded")
    return 0


def cmd_trigno_sim(rest: list[str]) -> int:
    from hardware.trigno.sim_server import main as trigno_main

    return int(trigno_main(rest) or 0)


def cmd_sweep(rest: list[str]) -> int:
    from backend.sweep import main as sweep_main

    return int(sweep_main(rest) or 0)


def build_parser() -> argparse.ArgumentParser:
    p = _Parser(prog="myoseek", description="MyoSeek: EMG-driven extremum seeking for robot-assisted exercise")
    sub = p.add_subparsers(dest="command", metavar="COMMAND", parser_class=_Parser)

    s = sub.add_parser("simulate", help="run one trial headless on the simulated rig")
    _add_trial_args(s)
    s.add_argument("--theta0-deg", type=float, default=_default("theta0_deg"), help=_setting_help("theta0_deg"))
    s.add_argument("--max-duration-s", type=float, default=_default("max_duration_s"),
                   help=_setting_help("max_duration_s"))
    s.add_argument("--no-stop-on-convergence", action="store_true")
    s.add_argument("--t-rev-s", type=float, default=None, help="revolution period (s); overrides the exercise's")
    _add_exercise_args(s)
    _add_esc_args(s)
    _add_seeker_args(s)
    _add_objective_args(s)
    s.add_argument("--json", action="store_true")
    s.add_argument("--out", help="write every sample to FILE.csv or FILE.npz")
    s.add_argument("--plot", help="draw θ(t), J(t) and the activations to FILE.png")

    s = sub.add_parser("landscape", help="steady-state J at fixed orientations (no ESC)")
    _add_trial_args(s)
    s.add_argument("--step-deg", type=float, default=5.0)
    s.add_argument("--fatigue", action="store_true", help="leave fatigue on (off by default)")
    s.add_argument("--revolutions", type=int, default=5,
                   help="whole revolutions averaged per orientation after settling (EMG noise "
                   "averages out as 1/sqrt(revolutions))")
    _add_exercise_args(s)
    s.add_argument("--json", action="store_true")

    s = sub.add_parser("probe", help="measure the orientation landscape quickly (fit with an interval)")
    _add_trial_args(s)
    _add_exercise_args(s)
    s.add_argument("--orientations", type=int, default=6, help="orientations over the half-turn (5..36)")
    s.add_argument("--revolutions", type=int, default=3, help="measured revolutions per orientation (1..50)")
    s.add_argument("--no-fatigue", action="store_true", help="freeze the simulated subject's fatigue")
    s.add_argument("--json", action="store_true")

    s = sub.add_parser("exercises", help="list the exercise presets")
    s.add_argument("--json", action="store_true")

    s = sub.add_parser("objectives", help="list the objectives a trial can maximise")
    s.add_argument("--json", action="store_true")

    s = sub.add_parser("protocol", help="validate or run a protocol file")
    s.add_argument("action", choices=["run", "validate"])
    s.add_argument("file", help="protocol name (paper-2021) or PATH.yaml")
    s.add_argument("--subject", default="default")
    s.add_argument("--seed", type=int, default=0)
    s.add_argument("--json", action="store_true")

    s = sub.add_parser("subjects", help="list the built-in simulated subjects, or sample a cohort")
    s.add_argument("action", nargs="?", choices=["list", "sample"], default="list",
                   help="list (default) or sample a virtual cohort (docs/cohort.md)")
    s.add_argument("--json", action="store_true")
    s.add_argument("--n", type=int, default=None, help="sample: number of subjects (1..100000)")
    s.add_argument("--seed", type=int, default=0, help="sample: seed (the same seed, the same cohort)")
    s.add_argument("--out", default=None, help="sample: folder for the YAML files (default: stdout)")

    s = sub.add_parser("serve", help="run the control server and console")
    s.add_argument("--rig", default="sim", help="sim | wam-sim | wam:... | RIG.yaml")
    # unset options leave MYOSEEK_HOST / _PORT / _VISER_PORT (or the defaults) in charge
    s.add_argument("--host", default=None, help="default: MYOSEEK_HOST or 127.0.0.1")
    s.add_argument("--port", type=int, default=None, help="default: MYOSEEK_PORT or 8000")
    s.add_argument("--viser-port", type=int, default=None, help="default: MYOSEEK_VISER_PORT or 8080")
    s.add_argument("--time-scale", type=float, default=1.0, help="simulated rigs only")

    sub.add_parser("users", help="manage users (add, list, passwd, disable)", add_help=False)
    s = sub.add_parser("db", help="database maintenance")
    s.add_argument("action", choices=["upgrade"])
    s.add_argument("--url", default=None)
    sub.add_parser("trigno-sim", help="run a simulated Delsys Trigno server", add_help=False)
    sub.add_parser("sweep", help="in-silico parameter sweeps", add_help=False)
    return p


def _show_warning(message: Warning | str, category: type[Warning], filename: str, lineno: int,
                  file: Any = None, line: str | None = None) -> None:
    print(f"myoseek: warning: {message}", file=sys.stderr)


def main(argv: Sequence[str] | None = None) -> int:
    import warnings

    argv = list(sys.argv[1:] if argv is None else argv)
    warnings.showwarning = _show_warning
    warnings.simplefilter("once")
    try:
        # pass-through commands take their own arguments
        if argv and argv[0] in ("users", "trigno-sim", "sweep"):
            rest = argv[1:]
            if argv[0] == "users":
                return cmd_users(argparse.Namespace(), rest)
            if argv[0] == "trigno-sim":
                return cmd_trigno_sim(rest)
            return cmd_sweep(rest)
        from backend.sweep import join_negative_values

        parser = build_parser()
        args = parser.parse_args(join_negative_values(argv))
        if args.command is None:
            parser.print_help()
            return 2
        handler = {
            "simulate": cmd_simulate,
            "landscape": cmd_landscape,
            "probe": cmd_probe,
            "exercises": cmd_exercises,
            "objectives": cmd_objectives,
            "protocol": cmd_protocol,
            "subjects": cmd_subjects,
            "serve": cmd_serve,
            "db": cmd_db,
        }[args.command]
        return handler(args)
    except CliError as exc:
        print(f"myoseek: error: {exc}", file=sys.stderr)
        return 2
    except MyoSeekError as exc:
        # the CLI's error edge, by branch: a device that failed exits 1; a value or a
        # configuration that is not accepted exits 2, as a wrong flag does
        from core.errors import DeviceError

        print(f"myoseek: error: {exc}", file=sys.stderr)
        return 1 if isinstance(exc, DeviceError) else 2
    except KeyboardInterrupt:
        print("myoseek: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    raise SystemExit(main())
