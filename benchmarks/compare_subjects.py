"""Landscapes of two subject models side by side (docs/myoarm.md, "Comparison").

For each subject and exercise preset: the steady-state objective at fixed ellipse orientations
(``backend.rt.runner.landscape_detail``: through the real tick and EMG chain, fatigue off, one
trial per orientation, J for every weight vector rebuilt from the recorded activations) for the
paper's three weight vectors (read from protocols/paper-2021.yaml), then per weight vector the
local maxima, peak-to-peak, curvature J'' at the global maximum and the 2θ/4θ harmonic content;
per measured muscle its preferred orientation (mean activation maximal) and modulation.

Presets: ``paper`` (the paper's task, 0.15 × 0.06 m, 2 s, no robot resistance) and the other
presets of ``backend.control.exercise``.

    nice python benchmarks/compare_subjects.py [--subjects default,myoarm,myoarm:nopassive]
        [--step-deg 15]
        [--revolutions 12] [--settle-s 4] [--presets paper,...] [--json]
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np
import yaml

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from core.constants import MUSCLES  # noqa: E402
from hardware.sim.subject import load_subject  # noqa: E402


def paper_weights() -> list[list[float]]:
    """The weight vectors of the paper's protocol, in set order."""
    data = yaml.safe_load((ROOT / "protocols" / "paper-2021.yaml").read_text(encoding="utf-8"))
    out: list[list[float]] = []
    for step in data["steps"]:
        if "set" not in step:
            continue
        w = [float(x) for x in step["set"]["weights"]]
        if w not in out:
            out.append(w)
    return out


def preset_names() -> list[str]:
    """``paper`` plus the exercise presets' names, if the registry exists."""
    names = ["paper"]
    try:
        from backend.control import exercise  # type: ignore[attr-defined]
    except ImportError:
        return names
    reg: Any = None
    for attr in ("list_presets", "preset_names"):
        fn = getattr(exercise, attr, None)
        if callable(fn):
            reg = fn()
            break
    if reg is None:
        reg = getattr(exercise, "PRESETS", {})
    for n in reg:
        if n not in names:
            names.append(str(n))
    return names


def _harmonics(th: np.ndarray, j: np.ndarray) -> dict[str, float]:
    """Least-squares fit J ≈ c + A2 cos(2(θ − φ2)) + A4 cos(4(θ − φ4)) on the grid."""
    x = np.column_stack(
        [np.ones_like(th), np.cos(2 * th), np.sin(2 * th), np.cos(4 * th), np.sin(4 * th)]
    )
    c, a2, b2, a4, b4 = np.linalg.lstsq(x, j, rcond=None)[0]
    amp2, amp4 = math.hypot(a2, b2), math.hypot(a4, b4)
    return {
        "mean": float(c),
        "amp_2theta": amp2,
        "max_2theta_deg": math.degrees(math.atan2(b2, a2) / 2.0),
        "amp_4theta": amp4,
        "ratio_4_to_2": amp4 / amp2 if amp2 > 0 else math.inf,
    }


def summarize(th_deg: np.ndarray, j: np.ndarray) -> dict[str, Any]:
    """Local maxima (wrap-aware, highest first), peak-to-peak (% of mean), J'' at the global
    maximum (V/rad², central differences on the periodic grid) and the harmonic fit."""
    n = len(j)
    h = math.radians(float(th_deg[1] - th_deg[0]))
    idx = [i for i in range(n) if j[i] > j[(i - 1) % n] and j[i] >= j[(i + 1) % n]]
    idx.sort(key=lambda i: -j[i])
    g = int(np.argmax(j))
    curv = (j[(g + 1) % n] - 2 * j[g] + j[(g - 1) % n]) / (h * h)
    return {
        "local_maxima_deg": [float(th_deg[i]) for i in idx],
        "global_max_deg": float(th_deg[g]),
        "J_min_v": float(j.min()),
        "J_max_v": float(j.max()),
        "peak_to_peak_pct": float(100.0 * (j.max() - j.min()) / j.mean()),
        "curvature_at_max_v_per_rad2": float(curv),
        "harmonics": _harmonics(np.radians(th_deg), j),
    }


def _muscles(th_deg: np.ndarray, act: np.ndarray) -> dict[str, dict[str, float]]:
    """Per channel: preferred (mean activation maximal) and least orientation, modulation."""
    out = {}
    for c, name in enumerate(MUSCLES):
        a = act[:, c]
        out[name] = {
            "preferred_deg": float(th_deg[int(np.argmax(a))]),
            "least_deg": float(th_deg[int(np.argmin(a))]),
            "mean_activation": float(a.mean()),
            "modulation_pct": float(100.0 * (a.max() - a.min()) / a.mean()),
        }
    return out


def tick_landscape(
    subject: str,
    preset: str,
    weights: list[list[float]],
    th_deg: np.ndarray,
    revs: int,
    settle_s: float = 4.0,
    session: Any = None,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``backend.rt.runner.landscape_detail`` under ``preset``: one trial per orientation, J for
    every weight vector (the others rebuilt from the recorded activations, checked against the
    tick's own J). Returns J (k, n), mean activation over the measured revolutions (n, 4) and RMS
    tracking error (n,), metres."""
    from backend.rt.runner import landscape_detail

    r = landscape_detail(weights, np.radians(th_deg), subject=subject, seed=0,
                         settle_s=settle_s, measure_revolutions=revs, exercise=preset,
                         session=session)
    return r["J"], r["mean_activation"], r["rms_tracking_error_m"]


def run_one(
    subject: str,
    preset: str,
    weights: list[list[float]],
    th_deg: np.ndarray,
    revs: int,
    settle_s: float,
) -> dict[str, Any] | None:
    t0 = time.perf_counter()
    from backend.rt.runner import HeadlessSession

    # "NAME:nopassive": a MyoArm subject without its passive muscle forces (a diagnostic).
    base, _, variant = subject.partition(":")
    if variant and variant != "nopassive":
        raise SystemExit(f"unknown subject variant {variant!r} (known: nopassive)")
    sess = HeadlessSession(subject=base, seed=0, fatigue=False)
    try:
        s = sess.subject
        if variant == "nopassive":
            s.passive_forces = False
        js, act, rms = tick_landscape(base, preset, weights, th_deg, revs,
                                      settle_s=settle_s, session=sess)
        out: dict[str, Any] = {
            "J_v": js.tolist(),
            "mean_activation": act.tolist(),
            "rms_tracking_error_cm": (100.0 * rms).tolist(),
            "muscles": _muscles(th_deg, act),
            "infeasible_updates": int(getattr(s, "infeasible_count", 0)),
        }
    finally:
        sess.close()
    out["summary"] = [summarize(th_deg, js[k]) for k in range(len(weights))]
    out["wall_s"] = time.perf_counter() - t0
    return out


def _drive(subj: Any, seconds: float) -> tuple[float, float, float]:
    """Open-loop drive along the paper's ellipse at 500 Hz (see + step + emg, as the rig calls
    them): wall time per robot step amortised, per step without a muscle update, per muscle
    update (µs)."""
    c = subj.center_w
    dt = 0.002
    plain: list[float] = []
    upd: list[float] = []
    subj.reset(c, 0)
    q = subj.joint_angles_rad
    t_all = time.perf_counter()
    for k in range(1, int(seconds / dt) + 1):
        t = k * dt
        ph = math.pi * t
        uv = np.array([0.15 * math.cos(ph) - 0.15, 0.06 * math.sin(ph)])
        hand = c + uv[0] * subj.u_w + uv[1] * subj.v_w
        vel = math.pi * (-0.15 * math.sin(ph) * subj.u_w + 0.06 * math.cos(ph) * subj.v_w)
        t0 = time.perf_counter()
        subj.see(t, uv, 0.0)
        subj.step(t, dt, hand, vel)
        subj.emg(4)
        el = time.perf_counter() - t0
        q2 = subj.joint_angles_rad
        (plain if np.array_equal(q2, q) else upd).append(el)
        q = q2
    total = time.perf_counter() - t_all
    n = int(seconds / dt)
    return 1e6 * total / n, 1e6 * float(np.median(plain)), 1e6 * float(np.median(upd))


def speed(subjects: list[str], seconds: float = 4.0, repeats: int = 3) -> dict[str, Any]:
    """Interleaved timing of the subjects (best of ``repeats``) and a profile of the muscle update
    of each (cumulative time of the top calls)."""
    import cProfile
    import pstats

    subs = {name: load_subject(name) for name in subjects}
    best: dict[str, list[float]] = {}
    for _ in range(repeats):
        for name, s in subs.items():
            r = _drive(s, seconds)
            b = best.get(name)
            best[name] = list(r) if b is None else [min(x, y) for x, y in zip(b, r, strict=True)]
    out: dict[str, Any] = {}
    for name, s in subs.items():
        prof = cProfile.Profile()
        prof.enable()
        _drive(s, seconds)
        prof.disable()
        st = pstats.Stats(prof)
        rows = []
        for (fn, line, func), (_cc, nc, tt, ct, _callers) in st.stats.items():  # type: ignore[attr-defined]
            rows.append((tt, ct, nc, f"{Path(fn).name}:{line}({func})"))
        rows.sort(reverse=True)
        out[name] = {
            "step_us_amortised": best[name][0],
            "step_us_without_update": best[name][1],
            "step_us_with_update": best[name][2],
            "profile_top_self_time": [
                {"where": w, "calls": nc, "self_s": tt, "cumulative_s": ct}
                for tt, ct, nc, w in rows[:12]
            ],
        }
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--subjects", default="default,myoarm")
    ap.add_argument("--presets", default="", help="comma list (default: paper + the registry's)")
    ap.add_argument("--step-deg", type=float, default=15.0)
    ap.add_argument("--revolutions", type=int, default=12)
    ap.add_argument("--settle-s", type=float, default=4.0,
                    help="seconds per orientation before J is measured (the ellipse turns, then settles)")
    ap.add_argument("--json", action="store_true")
    ap.add_argument("--speed", action="store_true", help="time and profile the subjects instead")
    args = ap.parse_args(argv)
    if args.speed:
        sp = speed([s for s in args.subjects.split(",") if s])
        if args.json:
            print(json.dumps(sp))
            return 0
        for name, r in sp.items():
            print(
                f"{name}: {r['step_us_amortised']:.0f} µs per robot step amortised "
                f"(see+step+emg), {r['step_us_without_update']:.0f} µs without and "
                f"{r['step_us_with_update']:.0f} µs with a muscle update"
            )
            for row in r["profile_top_self_time"]:
                print(
                    f"    {row['self_s']:7.3f} s self {row['cumulative_s']:7.3f} s cum  {row['calls']:6d}  {row['where']}"
                )
        return 0
    weights = paper_weights()
    n = int(round(180.0 / args.step_deg))
    th_deg = 90.0 - args.step_deg * np.arange(n)[::-1]
    presets = [p for p in args.presets.split(",") if p] or preset_names()
    subjects = [s for s in args.subjects.split(",") if s]
    result: dict[str, Any] = {
        "weights": weights,
        "theta_deg": th_deg.tolist(),
        "revolutions": args.revolutions,
        "settle_s": args.settle_s,
        "runs": {},
    }
    for preset in presets:
        for subj in subjects:
            r = run_one(subj, preset, weights, th_deg, args.revolutions, args.settle_s)
            if r is not None:
                result["runs"][f"{subj}/{preset}"] = r
    if args.json:
        print(json.dumps(result))
        return 0
    print(f"theta (deg): {', '.join(f'{x:g}' for x in th_deg)}; {args.revolutions} revolutions")
    for key, r in result["runs"].items():
        print(f"\n== {key}  ({r['wall_s']:.0f} s)")
        for w, js, sm in zip(weights, r["J_v"], r["summary"], strict=True):
            hm = sm["harmonics"]
            print(
                f"  W={w}: J {1e3 * sm['J_min_v']:.4f}-{1e3 * sm['J_max_v']:.4f} mV, "
                f"p2p {sm['peak_to_peak_pct']:.2f} %, maxima {sm['local_maxima_deg']}, "
                f"J''(max) {sm['curvature_at_max_v_per_rad2']:.2e} V/rad², "
                f"2θ max {hm['max_2theta_deg']:.0f}°, 4θ/2θ {hm['ratio_4_to_2']:.2f}"
            )
            print("    J (mV): " + " ".join(f"{1e3 * v:.4f}" for v in js))
        for name, mm in r.get("muscles", {}).items():
            print(
                f"  {name:17s} preferred {mm['preferred_deg']:6.1f}°, least {mm['least_deg']:6.1f}°, "
                f"mean a {mm['mean_activation']:.4f}, modulation {mm['modulation_pct']:.1f} %"
            )
        if "rms_tracking_error_cm" in r:
            e = r["rms_tracking_error_cm"]
            print(
                f"  tracking RMS {min(e):.2f}-{max(e):.2f} cm; infeasible SO updates {'-' if r['infeasible_updates'] is None else r['infeasible_updates']}"
            )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
