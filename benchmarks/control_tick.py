"""Cost of one EMG sample through the control core: EMG chain (4 ch) + objective + ESC + trajectory.

Two modes, both on synthetic 4-channel EMG (Gaussian noise, 0.1 mV):

* per-sample: ``EmgChain.step`` + ``Objective.step`` + ``ExtremumSeeker.step`` +
  ``EllipseTrajectory.step`` for every sample, and the same with the model seeker's ``step``;
* each registered objective (:mod:`backend.control.objectives`) alone, ``step`` on 4 floats as
  the tick calls it;
* blocks of 27 samples (one Trigno frame), the control core's block calls: ``EmgChain.process``
  + ``Objective.process`` + the seeker's block (``ExtremumSeeker.process`` for the classic ESC on
  J_f; ``backend.control.seekers.step_block`` for the model seeker on J, each sample's applied
  orientation its previous output) + ``EllipseTrajectory.process``, for both seekers. Each block
  call is bit-identical to its per-sample loop (tests/control/test_block_kernels.py).

Prints the median (and p99) microseconds per sample, the components' medians, and the targets
(<= 10 µs per sample per-sample, <= 2 µs per sample in blocks), with the compiled kernels and, in
the same run, with the pure-Python reference paths (``core.jit.ENABLED`` off), and the ratios. ``--json`` prints one JSON object
instead. The garbage collector is off while timing, as in the real-time loop. If
``backend.control.esc`` does not import, the ESC is reported missing and left out (θ held at 0).

Usage: ``python benchmarks/control_tick.py [--json] [--seconds S] [--repeats R]``
"""

from __future__ import annotations

import argparse
import gc
import json
import math
import platform
import sys
import time
import warnings
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from backend.control.emg import EmgChain  # noqa: E402
from backend.control.filters import FilterWarning  # noqa: E402
from backend.control.objective import Objective  # noqa: E402
from backend.control.trajectory import EllipseTrajectory  # noqa: E402
from backend.kernels import warm_up  # noqa: E402
from core import jit  # noqa: E402

FS_HZ = 2000.0
DT_S = 1.0 / FS_HZ
BLOCK = 27
TARGET_PER_SAMPLE_US = 10.0
TARGET_BLOCK_US = 2.0


def _load_esc() -> tuple[Callable[[], Any] | None, str | None]:
    """A factory for the paper's ESC, or (None, reason) when esc.py is not usable yet."""
    try:
        from backend.control.esc import EscParams, ExtremumSeeker
    except Exception as exc:  # the module is written in parallel: report whatever fails
        return None, f"{type(exc).__name__}: {exc}"

    def make() -> Any:
        return ExtremumSeeker(
            EscParams(a=0.1, omega=1.0, omega_l=0.1, omega_h=0.5, k=1000.0, dt=DT_S, theta0=0.0)
        )

    try:
        make()
    except Exception as exc:
        return None, f"{type(exc).__name__}: {exc}"
    return make, None


def _make_chain() -> EmgChain:
    with warnings.catch_warnings():
        # The paper's 950 Hz edge is above 0.45·fs at 2 kHz; that warning is expected here.
        warnings.simplefilter("ignore", FilterWarning)
        return EmgChain()


def _median_p99(samples_us: np.ndarray) -> tuple[float, float]:
    return float(np.median(samples_us)), float(np.percentile(samples_us, 99))


def bench_per_sample(emg: np.ndarray, esc_factory: Callable[[], Any] | None) -> dict[str, Any]:
    """Time every sample of the per-sample chain; also time each component alone."""
    chain = _make_chain()
    obj = Objective([1.0, 5.0, 3.0, 5.0], fs_hz=FS_HZ)
    esc = esc_factory() if esc_factory is not None else None
    traj = EllipseTrajectory()
    n = emg.shape[0]
    rows = list(emg)  # per-sample ndarray views, as a device read would hand them over
    total = np.empty(n)
    clock = time.perf_counter_ns
    theta = 0.0
    for i in range(n):
        t0 = clock()
        env = chain.step(rows[i])
        _, j_f = obj.step(env)
        if esc is not None:
            theta = esc.step(j_f)
        traj.step(DT_S, theta)
        total[i] = clock() - t0
    out: dict[str, Any] = {}
    out["per_sample_us"], out["per_sample_p99_us"] = _median_p99(total / 1e3)

    # The same chain with the model seeker (on J, fed the orientation it commanded last).
    from backend.control.seekers import SeekerContext, build_seeker
    from backend.rt.trial import PAPER_ESC

    chain = _make_chain()
    obj = Objective([1.0, 5.0, 3.0, 5.0], fs_hz=FS_HZ)
    model = build_seeker("model", SeekerContext(dt_s=DT_S, theta0_rad=0.0, t_rev_s=2.0, esc=PAPER_ESC))
    traj = EllipseTrajectory()
    theta = 0.0
    for i in range(n):
        t0 = clock()
        env = chain.step(rows[i])
        j, _ = obj.step(env)
        theta = model.step(j, theta)
        traj.step(DT_S, theta)
        total[i] = clock() - t0
    out["per_sample_model_us"], out["per_sample_model_p99_us"] = _median_p99(total / 1e3)

    # Components alone (same inputs), so a regression can be pinned to one block.
    chain = _make_chain()
    obj = Objective([1.0, 5.0, 3.0, 5.0], fs_hz=FS_HZ)
    esc = esc_factory() if esc_factory is not None else None
    traj = EllipseTrajectory()
    t_chain = np.empty(n)
    t_obj = np.empty(n)
    t_esc = np.empty(n)
    t_traj = np.empty(n)
    for i in range(n):
        t0 = clock()
        env = chain.step(rows[i])
        t1 = clock()
        _, j_f = obj.step(env)
        t2 = clock()
        if esc is not None:
            theta = esc.step(j_f)
        t3 = clock()
        traj.step(DT_S, theta)
        t4 = clock()
        t_chain[i] = t1 - t0
        t_obj[i] = t2 - t1
        t_esc[i] = t3 - t2
        t_traj[i] = t4 - t3
    out["components_us"] = {
        "emg_chain_step": float(np.median(t_chain)) / 1e3,
        "objective_step": float(np.median(t_obj)) / 1e3,
        "esc_step": float(np.median(t_esc)) / 1e3 if esc is not None else None,
        "trajectory_step": float(np.median(t_traj)) / 1e3,
    }
    return out


def bench_blocks(emg: np.ndarray, esc_factory: Callable[[], Any] | None,
                 seeker: str = "classic") -> dict[str, Any]:
    """Time blocks of 27 samples through the block calls; report µs per sample. ``seeker``:
    "classic" (the paper's ESC on J_f, from ``esc_factory``) or "model" (on J)."""
    from backend.control.seekers import SeekerContext, build_seeker, step_block
    from backend.rt.trial import PAPER_ESC

    chain = _make_chain()
    obj = Objective([1.0, 5.0, 3.0, 5.0], fs_hz=FS_HZ)
    esc = esc_factory() if esc_factory is not None and seeker == "classic" else None
    model = (build_seeker("model", SeekerContext(dt_s=DT_S, theta0_rad=0.0, t_rev_s=2.0, esc=PAPER_ESC))
             if seeker == "model" else None)
    traj = EllipseTrajectory()
    n_blocks = emg.shape[0] // BLOCK
    blocks = [np.ascontiguousarray(emg[b * BLOCK : (b + 1) * BLOCK]) for b in range(n_blocks)]
    per_block = np.empty(n_blocks)
    t_front = np.empty(n_blocks)
    clock = time.perf_counter_ns
    theta = 0.0
    held = np.zeros(BLOCK)
    for b in range(n_blocks):
        t0 = clock()
        env = chain.process(blocks[b])
        j, j_f = obj.process(env)
        t1 = clock()
        if esc is not None:
            thetas = esc.process(j_f)
        elif model is not None:
            thetas = step_block(model, j, theta)
            theta = float(thetas[-1])
        else:
            thetas = held
        traj.process(DT_S, thetas)
        per_block[b] = clock() - t0
        t_front[b] = t1 - t0
    med, p99 = _median_p99(per_block / 1e3 / BLOCK)
    return {
        "block27_us_per_sample": med,
        "block27_p99_us_per_sample": p99,
        "block27_emg_objective_us_per_block": float(np.median(t_front)) / 1e3,
    }


def bench_seekers(n: int) -> dict[str, Any]:
    """Every built-in seeker's ``step(J, θ)`` alone, per sample (µs): median, p99, mean and max
    (the model seeker's once-per-revolution fit shows in the mean and the max)."""
    from backend.control.seekers import SeekerContext, build_seeker
    from backend.rt.trial import PAPER_ESC

    out: dict[str, Any] = {}
    clock = time.perf_counter_ns
    for name in ("classic", "model"):
        s = build_seeker(name, SeekerContext(dt_s=DT_S, theta0_rad=0.2, t_rev_s=2.0, esc=PAPER_ESC))
        t = np.empty(n)
        theta = 0.2
        for i in range(n):
            j = 1e-3 * (1.0 + 0.05 * math.cos(2.0 * (theta - 0.6)))
            t0 = clock()
            theta = s.step(j, theta)
            t[i] = clock() - t0
        us = t / 1e3
        n_rev = int(round(2.0 / DT_S))  # the model refits at the end of each revolution
        ends = us[n_rev - 1::n_rev]
        out[name] = {"median_us": float(np.median(us)), "p99_us": float(np.percentile(us, 99)),
                     "mean_us": float(np.mean(us)), "max_us": float(np.max(us)),
                     "revolution_end_median_us": float(np.median(ends)) if ends.size else None}
    return out


def bench_objectives(n: int) -> dict[str, Any]:
    """Every registered objective's ``step(act)`` alone, as the tick calls it (4 floats from the
    registry's build), per sample (µs): median and p99."""
    from backend.control.objectives import ObjectiveContext, build_objective, objective_names

    rng = np.random.default_rng(1)
    acts = (1e-4 * np.abs(rng.standard_normal((n, 4)))).tolist()
    clock = time.perf_counter_ns
    out: dict[str, Any] = {}
    for name in objective_names():
        obj = build_objective(name, ObjectiveContext((1.0, 5.0, 3.0, 5.0), FS_HZ, 2.0, 1.0))
        t = np.empty(n)
        for i in range(n):
            a = acts[i]
            t0 = clock()
            obj.step(a)
            t[i] = clock() - t0
        us = t / 1e3
        out[name] = {"median_us": float(np.median(us)), "p99_us": float(np.percentile(us, 99))}
    return out


def run(seconds: float, repeats: int) -> dict[str, Any]:
    esc_factory, esc_error = _load_esc()
    rng = np.random.default_rng(0)
    n = max(BLOCK, int(round(seconds * FS_HZ)))
    emg = 1e-4 * rng.standard_normal((n, 4))
    results: list[tuple[dict[str, Any], dict[str, Any]]] = []
    gc_was_enabled = gc.isenabled()
    gc.collect()
    gc.disable()
    try:
        for _ in range(repeats):
            results.append((bench_per_sample(emg, esc_factory), bench_blocks(emg, esc_factory),
                            bench_blocks(emg, esc_factory, "model")))
    # The repeat with the lowest median stands for the machine when it is least disturbed.
        seekers = min((bench_seekers(n) for _ in range(repeats)), key=lambda r: r["model"]["median_us"])
        objectives = min((bench_objectives(n) for _ in range(repeats)),
                         key=lambda r: r["weighted"]["median_us"])
    finally:
        if gc_was_enabled:
            gc.enable()
    per = min((r[0] for r in results), key=lambda r: r["per_sample_us"])
    blk = min((r[1] for r in results), key=lambda r: r["block27_us_per_sample"])
    blk_m = min((r[2] for r in results), key=lambda r: r["block27_us_per_sample"])
    return {
        "per_sample_us": per["per_sample_us"],
        "per_sample_p99_us": per["per_sample_p99_us"],
        "per_sample_model_us": per["per_sample_model_us"],
        "per_sample_model_p99_us": per["per_sample_model_p99_us"],
        "block27_us_per_sample": blk["block27_us_per_sample"],
        "block27_p99_us_per_sample": blk["block27_p99_us_per_sample"],
        "block27_emg_objective_us_per_block": blk["block27_emg_objective_us_per_block"],
        "block27_model_us_per_sample": blk_m["block27_us_per_sample"],
        "block27_model_p99_us_per_sample": blk_m["block27_p99_us_per_sample"],
        "components_us": per["components_us"],
        "seekers_us": seekers,
        "objectives_us": objectives,
        "esc": "ok" if esc_factory is not None else "missing",
        "esc_error": esc_error,
        "targets_us": {"per_sample": TARGET_PER_SAMPLE_US, "block27_per_sample": TARGET_BLOCK_US},
        "meets_targets": bool(
            per["per_sample_us"] <= TARGET_PER_SAMPLE_US
            and per["per_sample_model_us"] <= TARGET_PER_SAMPLE_US
            and blk["block27_us_per_sample"] <= TARGET_BLOCK_US
            and blk_m["block27_us_per_sample"] <= TARGET_BLOCK_US
        ),
        "samples": n,
        "repeats": repeats,
        "python": platform.python_version(),
        "numpy": np.__version__,
    }


def run_both(seconds: float, repeats: int) -> dict[str, Any]:
    """Both paths in one run: the kernels (when numba is there) and the reference."""
    load_s = warm_up()
    res = run(seconds, repeats)
    res["kernels"] = jit.ENABLED
    res["kernels_load_s"] = round(load_s, 3)
    if jit.ENABLED:
        jit.ENABLED = False
        try:
            ref = run(seconds, repeats)
        finally:
            jit.ENABLED = True
        res["reference"] = {k: ref[k] for k in ("per_sample_us", "per_sample_model_us", "block27_us_per_sample",
                                                "block27_model_us_per_sample",
                                                "block27_emg_objective_us_per_block",
                                                "components_us")}
        res["reference_vs_kernel"] = {
            "per_sample": round(ref["per_sample_us"] / res["per_sample_us"], 2),
            "block27": round(ref["block27_us_per_sample"] / res["block27_us_per_sample"], 2),
            "block27_model": round(ref["block27_model_us_per_sample"] / res["block27_model_us_per_sample"], 2),
            "block27_emg_objective": round(ref["block27_emg_objective_us_per_block"]
                                           / res["block27_emg_objective_us_per_block"], 2),
        }
    return res


def _fmt(value: float | None) -> str:
    return (
        "missing"
        if value is None or (isinstance(value, float) and math.isnan(value))
        else f"{value:8.2f}"
    )


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--json", action="store_true", help="print one JSON object")
    parser.add_argument("--seconds", type=float, default=10.0, help="signal length per repeat (s)")
    parser.add_argument("--repeats", type=int, default=3, help="repeats (the best median is kept)")
    args = parser.parse_args(argv)
    if args.seconds <= 0 or args.repeats < 1:
        parser.error("--seconds must be > 0 and --repeats >= 1")
    res = run_both(args.seconds, args.repeats)
    if args.json:
        print(json.dumps(res, indent=2))
        return 0
    comp = res["components_us"]
    print(f"control tick benchmark ({res['samples']} samples x {res['repeats']} repeats, GC off)")
    if res["esc"] != "ok":
        print(f"  ESC missing: {res['esc_error']} (left out, theta held at 0)")
    print(f"  {'mode':<40} {'median us':>9} {'p99 us':>9} {'target':>8}")
    print(
        f"  {'per-sample (chain+obj+ESC+traj)':<40} {_fmt(res['per_sample_us']):>9} "
        f"{_fmt(res['per_sample_p99_us']):>9} {TARGET_PER_SAMPLE_US:>8.1f}"
    )
    print(
        f"  {'per-sample, model seeker':<40} {_fmt(res['per_sample_model_us']):>9} "
        f"{_fmt(res['per_sample_model_p99_us']):>9} {TARGET_PER_SAMPLE_US:>8.1f}"
    )
    print(
        f"  {'blocks of 27, classic ESC, per sample':<40} {_fmt(res['block27_us_per_sample']):>9} "
        f"{_fmt(res['block27_p99_us_per_sample']):>9} {TARGET_BLOCK_US:>8.1f}"
    )
    print(
        f"  {'blocks of 27, model seeker, per sample':<40} {_fmt(res['block27_model_us_per_sample']):>9} "
        f"{_fmt(res['block27_model_p99_us_per_sample']):>9} {TARGET_BLOCK_US:>8.1f}"
    )
    print("  components, per-sample mode (median us):")
    for name, value in comp.items():
        print(f"    {name:<34} {_fmt(value):>9}")
    print(
        f"  EMG chain + objective per 27-block:  {res['block27_emg_objective_us_per_block']:8.2f} us"
    )
    print("  seekers alone, step(J, θ) per sample (us):   median      p99     mean  rev. end")
    for name, v in res["seekers_us"].items():
        end = v["revolution_end_median_us"]
        print(f"    {name:<34} {v['median_us']:8.2f} {v['p99_us']:8.2f} {v['mean_us']:8.2f} {_fmt(end)}")
    print("  objectives alone, step(act) per sample (us):  median      p99")
    for name, v in res["objectives_us"].items():
        print(f"    {name:<34} {v['median_us']:8.2f} {v['p99_us']:8.2f}")
    print(f"  meets targets: {res['meets_targets']}")
    if "reference" in res:
        ref, rat = res["reference"], res["reference_vs_kernel"]
        print(f"  reference path (kernels off): per-sample {_fmt(ref['per_sample_us'])} us, "
              f"blocks {_fmt(ref['block27_us_per_sample'])} (model {_fmt(ref['block27_model_us_per_sample'])}) "
              f"us/sample, EMG+objective "
              f"{ref['block27_emg_objective_us_per_block']:.2f} us/block")
        print(f"  reference / kernels: per-sample x{rat['per_sample']}, blocks x{rat['block27']} "
              f"(model x{rat['block27_model']}), "
              f"EMG+objective x{rat['block27_emg_objective']}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
