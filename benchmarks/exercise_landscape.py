"""Landscapes and tracking under each exercise preset, for every built-in subject; probe vs reference.

    nice python -m benchmarks.exercise_landscape [--presets paper,resist] [--subjects ...]
        [--step-deg 15] [--revolutions 4] [--json]
    nice python -m benchmarks.exercise_landscape --probe-check [--reference-revolutions 12]

Landscape mode: for each subject and preset, θ is held at every ``step`` over the half-turn
(fatigue frozen, the subject first tracks 8 s of the exercise to learn it), the per-channel
activation envelopes are averaged over ``revolutions`` whole revolutions after 4 s of settling,
and J = W·mean(activation) is formed for each of the paper's three weight vectors from the same
sweep (J is linear in the activations, so one sweep serves all three). Printed: the peak-to-peak
change of J in % of its mean, the best orientation, and the RMS tracking error over the measured
revolutions (all orientations pooled).

Probe-check mode (default subject): a reference landscape with ``reference_revolutions`` per 15°
step, fitted with the 2θ/4θ model, against a default probe (6 orientations × 3 revolutions,
fatigue on) per weight vector and preset: does the probe's 95 % interval hold the reference θ*,
and does the probe call the effect significant?
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from typing import Any

import numpy as np

from backend.control.exercise import resolve_exercise
from backend.control.landscape_fit import fit_landscape
from backend.probe import run_probe
from backend.rt.runner import HeadlessSession
from core.telemetry import FIELDS

PAPER_WEIGHTS = ([1.0, 5.0, 3.0, 5.0], [3.0, 5.0, 1.0, 1.0], [1.0, 1.0, 5.0, 5.0])


def sweep(subject: str, preset: str, step_deg: float, revolutions: int, seed: int = 1) -> dict[str, Any]:
    """Per-channel activation means at each orientation and the pooled RMS tracking error."""
    ex = resolve_exercise(preset)
    thetas = np.arange(-90.0 + step_deg, 90.0 + 1e-9, step_deg)
    sess = HeadlessSession(subject=subject, seed=seed, fatigue=False)
    acts, sq = [], []
    t0 = time.perf_counter()
    try:
        sess.run_trial({"weights": [1, 1, 1, 1], "theta0_rad": 0.0, "max_duration_s": 8.0,
                        "stop_on_convergence": False, "mode": "fixed", "exercise": ex.to_dict()}, record=False)
        for th in thetas:
            dur = 4.0 + revolutions * ex.period_s
            run = sess.run_trial({"weights": [1, 1, 1, 1], "theta0_rad": math.radians(th), "max_duration_s": dur,
                                  "stop_on_convergence": False, "mode": "fixed", "exercise": ex.to_dict()})
            rows = run.rows
            assert rows is not None
            sel = rows[:, FIELDS["t_s"].start] > dur - revolutions * ex.period_s
            acts.append(rows[sel][:, FIELDS["act_v"]].mean(axis=0))
            e = rows[sel][:, FIELDS["p_m"]] - rows[sel][:, FIELDS["p_des_m"]]
            sq.append(float(np.mean(np.sum(e * e, axis=1))))
    finally:
        sess.close()
    return {"thetas_deg": thetas, "acts": np.array(acts), "rms_cm": 100.0 * math.sqrt(float(np.mean(sq))),
            "wall_s": time.perf_counter() - t0}


def landscape_table(subjects: list[str], presets: list[str], step_deg: float, revolutions: int) -> list[dict[str, Any]]:
    out = []
    for subject in subjects:
        for preset in presets:
            sw = sweep(subject, preset, step_deg, revolutions)
            for w in PAPER_WEIGHTS:
                j = sw["acts"] @ np.asarray(w)
                out.append({
                    "subject": subject, "preset": preset, "weights": w,
                    "peak_to_peak_pct": float(100.0 * np.ptp(j) / np.mean(j)),
                    "best_deg": float(sw["thetas_deg"][int(np.argmax(j))]),
                    "mean_J_mV": float(1e3 * np.mean(j)),
                    "rms_tracking_cm": sw["rms_cm"],
                })
            print(f"# {subject} {preset}: {sw['wall_s']:.0f} s wall", file=sys.stderr)
    return out


def probe_check(presets: list[str], reference_revolutions: int, subject: str = "default") -> list[dict[str, Any]]:
    out = []
    for preset in presets:
        sw = sweep(subject, preset, 15.0, reference_revolutions)
        for i, w in enumerate(PAPER_WEIGHTS):
            j = sw["acts"] @ np.asarray(w)
            ref = fit_landscape(np.radians(sw["thetas_deg"]), j)
            pr = run_probe(w, subject=subject, seed=10 + i, exercise=preset)
            ci_ok = None
            if "error" not in pr:
                lo, hi = (math.radians(x) for x in pr["ci_deg"])
                length = (hi - lo) % math.pi if not pr["ci_full"] else math.pi
                ci_ok = bool(pr["ci_full"] or (ref.optimum - lo) % math.pi <= length + 1e-12)
            out.append({
                "preset": preset, "weights": w,
                "reference_optimum_deg": ref.optimum_deg,
                "reference_peak_to_peak_pct": ref.peak_to_peak_pct,
                "reference_p_value": ref.p_value,
                "probe_optimum_deg": pr.get("optimum_deg"), "probe_ci_deg": pr.get("ci_deg"),
                "probe_peak_to_peak_pct": pr.get("peak_to_peak_pct"),
                "probe_p_value": pr.get("p_value"), "probe_significant": pr.get("significant"),
                "probe_duration_s": pr.get("duration_s"), "probe_rms_tracking_cm": pr.get("rms_tracking_error_cm"),
                "reference_in_probe_ci": ci_ok,
            })
            print(f"# {preset} {w}: reference {ref.optimum_deg:.1f}°, probe {pr.get('optimum_deg')}", file=sys.stderr)
    return out


def main(argv: list[str] | None = None) -> int:
    from hardware.sim.profiles import list_profiles

    p = argparse.ArgumentParser(prog="benchmarks.exercise_landscape")
    p.add_argument("--presets", default="paper,resist")
    p.add_argument("--subjects", default=",".join(list_profiles()))
    p.add_argument("--step-deg", type=float, default=15.0)
    p.add_argument("--revolutions", type=int, default=4)
    p.add_argument("--probe-check", action="store_true")
    p.add_argument("--reference-revolutions", type=int, default=12)
    p.add_argument("--json", action="store_true")
    a = p.parse_args(argv)
    presets = [x.strip() for x in a.presets.split(",") if x.strip()]
    if a.probe_check:
        rows = probe_check(presets, a.reference_revolutions)
        if a.json:
            print(json.dumps(rows))
        else:
            for r in rows:
                print(f"{r['preset']:<8}{str(r['weights']):<22} ref θ* {r['reference_optimum_deg']:6.1f}° "
                      f"({r['reference_peak_to_peak_pct']:.1f} %)  probe θ* {r['probe_optimum_deg']:6.1f}° "
                      f"CI {r['probe_ci_deg']}  p {r['probe_p_value']:.3g}  in CI: {r['reference_in_probe_ci']}")
        return 0
    subjects = [x.strip() for x in a.subjects.split(",") if x.strip()]
    rows = landscape_table(subjects, presets, a.step_deg, a.revolutions)
    if a.json:
        print(json.dumps(rows))
        return 0
    print(f"{'subject':<16}{'preset':<9}{'weights':<22}{'p-p %':>7}{'best °':>8}{'RMS cm':>8}")
    for r in rows:
        print(f"{r['subject']:<16}{r['preset']:<9}{str(r['weights']):<22}{r['peak_to_peak_pct']:7.1f}"
              f"{r['best_deg']:8.1f}{r['rms_tracking_cm']:8.2f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
