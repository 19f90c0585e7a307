"""Landscapes of two subject models side by side (docs/myoarm.md, "Comparison").

For each subject and exercise preset: the steady-state objective at fixed ellipse orientations
(``measure_landscape``: the SimWam with the paper's PD + gravity controller, fatigue frozen) for the
paper's three weight vectors (read from protocols/paper-2021.yaml), then per weight vector the
local maxima, peak-to-peak, curvature J'' at the global maximum and the 2θ/4θ harmonic content;
per measured muscle its preferred orientation (mean activation maximal) and modulation.

Presets: ``paper`` is the paper's task (0.15 × 0.06 m, 2 s, no robot resistance — what
``measure_landscape`` runs). When ``backend.control.exercise`` exists (exercise presets), its
preset names are listed and every other preset is run through ``backend.rt.runner.landscape``
if that function takes a ``preset`` argument (J only, through the real tick and EMG chain).

    nice python benchmarks/compare_subjects.py [--subjects default,myoarm] [--step-deg 15]
        [--revolutions 12] [--presets paper,...] [--json]
"""

from __future__ import annotations

import argparse
import inspect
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

from backend.control.constants import MUSCLES  # noqa: E402
from hardware.sim.subject import load_subject, measure_landscape  # noqa: E402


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


def run_one(
    subject: str,
    preset: str,
    weights: list[list[float]],
    th_deg: np.ndarray,
    revs: int,
    settle: int,
) -> dict[str, Any] | None:
    t0 = time.perf_counter()
    if preset == "paper":
        s = load_subject(subject)
        r = measure_landscape(
            s, np.array(weights), np.radians(th_deg), revolutions=revs, settle_revolutions=settle
        )
        act = r["mean_activation"]
        muscles = {}
        for c, name in enumerate(MUSCLES):
            a = act[:, c]
            muscles[name] = {
                "preferred_deg": float(th_deg[int(np.argmax(a))]),
                "least_deg": float(th_deg[int(np.argmin(a))]),
                "mean_activation": float(a.mean()),
                "modulation_pct": float(100.0 * (a.max() - a.min()) / a.mean()),
            }
        js = np.atleast_2d(r["J"])
        out: dict[str, Any] = {
            "J_v": js.tolist(),
            "mean_activation": act.tolist(),
            "rms_tracking_error_cm": (100.0 * r["rms_tracking_error_m"]).tolist(),
            "muscles": muscles,
            "infeasible_updates": int(getattr(s, "infeasible_count", 0)),
        }
    else:
        from backend.rt.runner import landscape

        if "preset" not in inspect.signature(landscape).parameters:
            print(
                f"  {subject}/{preset}: runner.landscape takes no preset; skipped", file=sys.stderr
            )
            return None
        js = np.array(
            [
                landscape(
                    tuple(w),
                    np.radians(th_deg),
                    subject=subject,
                    measure_revolutions=revs,
                    preset=preset,  # type: ignore[call-arg]
                )
                for w in weights
            ]
        )
        out = {"J_v": js.tolist()}
    out["summary"] = [summarize(th_deg, js[k]) for k in range(len(weights))]
    out["wall_s"] = time.perf_counter() - t0
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--subjects", default="default,myoarm")
    ap.add_argument("--presets", default="", help="comma list (default: paper + the registry's)")
    ap.add_argument("--step-deg", type=float, default=15.0)
    ap.add_argument("--revolutions", type=int, default=12)
    ap.add_argument("--settle-revolutions", type=int, default=1)
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args(argv)
    weights = paper_weights()
    n = int(round(180.0 / args.step_deg))
    th_deg = 90.0 - args.step_deg * np.arange(n)[::-1]
    presets = [p for p in args.presets.split(",") if p] or preset_names()
    subjects = [s for s in args.subjects.split(",") if s]
    result: dict[str, Any] = {
        "weights": weights,
        "theta_deg": th_deg.tolist(),
        "revolutions": args.revolutions,
        "settle_revolutions": args.settle_revolutions,
        "runs": {},
    }
    for preset in presets:
        for subj in subjects:
            r = run_one(subj, preset, weights, th_deg, args.revolutions, args.settle_revolutions)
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
                f"  tracking RMS {min(e):.2f}-{max(e):.2f} cm; infeasible SO updates {r['infeasible_updates']}"
            )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
