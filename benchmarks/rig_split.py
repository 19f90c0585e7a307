"""Where the simulated rig's time goes per robot period, in a headless trial with the full chain.

    python benchmarks/rig_split.py [--duration-s 20] [--no-reference] [--json]

Wraps the rig's calls with ``time.perf_counter`` (each wrapper adds ~0.2 µs) and prints µs per
2 ms robot period: ``SimRobot.write`` (which runs the subject and the WAM), ``SimRobot.read``
and ``read_into`` (the tick's read, under ``robot_read``),
``SimEmg.read``, and inside write the subject's ``step`` (with its muscle update, also shown
alone) and ``emg`` (on the fused path, ``hardware.sim.rig.SimRobot._fused_period``, the subject's step is
inside write's compiled call and not counted under ``subject_step``, nor the EMG the chunk
serves there under ``subject_emg``; the muscle update is, under ``muscle_fused``, the subject's
compiled update, which there also writes the EMG of a muscle-update period into the ring, and
``muscle_update``, its caller, which the fused path skips). ``rig_total`` = write + both reads: what the issue-12 budget counts (target
<= 25 µs). ``display_show`` (``SimDisplay.show``, the subject's ``see`` inside; on the fused path
the view's stores are deferred to the next write's compiled call) is printed beside it, and
``rig_total_show`` = ``rig_total`` + ``display_show``: all the rig's calls of a period. The unwrapped trial's speed factor is printed too. With the kernels (the default),
then, in the same run, the kernels without the rig's fused period (``hardware.sim.rig.FUSED``
off: ``compiled_unfused``, ``fused_ratio``) and the pure-Python reference paths
(``core.jit.ENABLED`` off), so the ratios are measured under one machine load.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from backend.kernels import warm_up  # noqa: E402
from backend.rt.runner import HeadlessSession  # noqa: E402
from core import jit  # noqa: E402
from hardware.sim import rig, subject  # noqa: E402

_ACC: dict[str, float] = {}
_WRAPPED: list[tuple[type, str, Callable[..., Any]]] = []


_DEPTH: dict[str, int] = {}


def _wrap(cls: type, name: str, key: str) -> None:
    """Time ``cls.name`` under ``key``; calls of methods wrapped under one key are timed only
    at the outermost (``SimRobot.read_into``, which the tick calls, falls back to ``read``)."""
    f = getattr(cls, name)
    pc = time.perf_counter

    def timed(*a: Any, **k: Any) -> Any:
        depth = _DEPTH.get(key, 0)
        _DEPTH[key] = depth + 1
        t0 = pc()
        try:
            return f(*a, **k)
        finally:
            _DEPTH[key] = depth
            if depth == 0:
                _ACC[key] = _ACC.get(key, 0.0) + pc() - t0

    _WRAPPED.append((cls, name, f))
    setattr(cls, name, timed)


def _unwrap() -> None:
    while _WRAPPED:
        cls, name, f = _WRAPPED.pop()
        setattr(cls, name, f)


def _trial(duration_s: float) -> float:
    sess = HeadlessSession(subject="default", seed=0)
    try:
        run = sess.run_trial({"weights": [1, 5, 3, 5], "max_duration_s": duration_s,
                              "stop_on_convergence": False}, record=False)
    finally:
        sess.close()
    return float(run.sim_speed_factor)


def split(duration_s: float) -> dict[str, float]:
    """µs per robot period of each wrapped call, plus the unwrapped speed factor."""
    _trial(2.0)  # warm: first-use imports, caches
    speed = _trial(duration_s)
    _ACC.clear()
    _wrap(rig.SimRobot, "write", "robot_write")
    _wrap(rig.SimRobot, "read", "robot_read")
    _wrap(rig.SimRobot, "read_into", "robot_read")  # the tick's read (Robot.read_into)
    _wrap(rig.SimEmg, "read", "emg_read")
    _wrap(subject.SimSubject, "step", "subject_step")
    _wrap(subject.SimSubject, "_muscle_update", "muscle_update")
    _wrap(subject.SimSubject, "_muscle_fused", "muscle_fused")
    _wrap(subject.SimSubject, "emg", "subject_emg")
    _wrap(rig.SimDisplay, "show", "display_show")
    try:
        _trial(duration_s)
    finally:
        _unwrap()
    periods = duration_s * 500.0
    out = {k: round(v / periods * 1e6, 2) for k, v in sorted(_ACC.items())}
    out["rig_total"] = round(out["robot_write"] + out["robot_read"] + out["emg_read"], 2)
    out["rig_total_show"] = round(out["rig_total"] + out.get("display_show", 0.0), 2)
    out["speed_factor_unwrapped"] = round(speed, 2)
    return out


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--duration-s", type=float, default=20.0)
    ap.add_argument("--no-reference", action="store_true", help="skip the reference-path run")
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args()
    load_s = warm_up()
    res: dict[str, Any] = {"kernels_load_s": round(load_s, 3), "kernels": jit.ENABLED}
    res["compiled"] = split(args.duration_s)
    if jit.ENABLED:
        rig.FUSED = False
        try:
            res["compiled_unfused"] = split(args.duration_s)
        finally:
            rig.FUSED = True
        res["fused_ratio"] = round(res["compiled"]["rig_total"]
                                   / res["compiled_unfused"]["rig_total"], 3)
    if jit.ENABLED and not args.no_reference:
        jit.ENABLED = False
        try:
            res["reference"] = split(args.duration_s)
        finally:
            jit.ENABLED = True
        res["rig_total_ratio"] = round(res["compiled"]["rig_total"]
                                       / res["reference"]["rig_total"], 3)
    res["target"] = "rig_total <= 25 µs per robot period"
    if args.json:
        print(json.dumps(res))
    else:
        for k, v in res.items():
            print(f"{k}: {v}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
