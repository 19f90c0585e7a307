"""The tick's telemetry, events and command replies bit for bit against a recorded reference.

One fixed-seed headless session runs a script that touches every part of the trial state
machine and the motion shaping: an ESC trial with a weight change and convergence, the θ rate
limiter across the ±π/2 wrap, the cursor's speed ramps, resist and assist interaction fades
(in, carried over back to back, out), a stop, a fixed-θ trial in %MVC units, the co-contraction
objective, the classic seeker, a probe, an unknown command, an e-stop with its refused and accepted
resets and the soft re-engagement. Every row the tick produced (idle rows included), every event
(without its wall-clock time) and every command reply are compared with the reference recorded
from the code before the tick was split into ``backend/rt/trial.py`` and ``backend/control/motion.py``
(the split was proven identical to commit db3896d on its branch; the reference was re-recorded from
main just before the split was merged, commit 7daa60c, because main had meanwhile changed the simulated
subject's predictor and the cursor's continuity across exercise changes on purpose).

The reference holds, per telemetry field, a SHA-256 of the field's columns over all rows, and
every 1000th row for a readable first difference; events and replies as JSON (floats written with
``repr``, which round-trips exactly). Keys added to events, replies or results since are allowed;
every value the reference holds must be equal. The compiled kernels and the pure-Python reference
paths differ in the last bits (see test_kernels_trial), so there is one reference per path.

Regenerate only when a change of behaviour is intended (or numpy/numba change the last bits),
from the code whose behaviour is the reference: ``python tests/rt/test_tick_golden.py --write``
(kernels on) and again with ``MYOSEEK_KERNELS=0``; to record from another checkout of the code,
``MYOSEEK_GOLDEN_BASE=1 PYTHONPATH=<that checkout> python tests/rt/test_tick_golden.py --write``.
"""

from __future__ import annotations

import hashlib
import json
import math
import sys
from pathlib import Path
from typing import Any

import numpy as np

if __name__ == "__main__" and "MYOSEEK_GOLDEN_BASE" not in __import__("os").environ:
    sys.path.insert(0, str(Path(__file__).resolve().parents[2]))  # run as a script

from backend.rt.runner import HeadlessSession
from backend.rt.safety import SafetyLimits
from backend.rt.tick import TickSettings
from core import jit as _jit
from core.telemetry import FIELDS
from hardware.interfaces import DeviceState

DATA = Path(__file__).with_name("data")
SUBSAMPLE = 1000
#: Fields the reference must find in today's telemetry (others may be added by later layouts).
CORE_FIELDS = ("t_s", "emg_v", "act_v", "J", "J_f", "theta_rad", "theta_hat_rad", "p_m", "p_des_m",
               "q_rad", "dq_rad_s", "tau_nm", "flags", "trial_id", "converged", "weights")


def _path(kind: str) -> Path:
    tag = "kernels" if _jit.ENABLED else "reference"
    return DATA / f"tick_golden_{tag}.{kind}"


def _clean(x: Any) -> Any:
    """JSON-ready copy: tuples as lists, numpy scalars as Python numbers, t_wall dropped."""
    if isinstance(x, dict):
        return {str(k): _clean(v) for k, v in x.items() if k != "t_wall"}
    if isinstance(x, list | tuple):
        return [_clean(v) for v in x]
    if isinstance(x, np.ndarray):
        return _clean(x.tolist())
    if isinstance(x, np.floating):
        return float(x)
    if isinstance(x, np.integer | np.bool_):
        return x.item()
    return x


def run_script() -> tuple[np.ndarray, list[Any]]:
    """Run the scripted session; returns (all rows, the log of events and replies)."""
    settings = TickSettings(convergence_hold_s=1.5, convergence_band_rad=math.radians(25.0))
    sess = HeadlessSession(subject="default", seed=3, settings=settings, settle_s=1.0)
    tick = sess.tick
    rows: list[np.ndarray] = []
    log: list[Any] = []

    def advance(seconds: float, until_idle: bool = False) -> None:
        n = int(round(seconds / (tick.block * tick.dt)))
        for _ in range(n):
            sess.advance()
            rows.append(tick.rows.copy())
            if tick.events:
                log.append(["events", tick.drain_events()])
            if until_idle and tick.trial is None:
                return

    def cmd(c: dict[str, Any]) -> None:
        log.append(["cmd", c, tick.command(c)])

    def trial(tid: int, **cfg: Any) -> None:
        base = {"trial_id": tid, "weights": [1, 5, 3, 5], "stop_on_convergence": False}
        cmd({"type": "start_trial", "config": {**base, **cfg}})

    try:
        # ESC from far off: the limiter turns the ellipse; a weight change; stops on convergence
        trial(1, theta0_rad=1.2, max_duration_s=14.0, stop_on_convergence=True, exercise="paper")
        advance(4.0)
        cmd({"type": "set_weights", "weights": [2, 4, 3, 5]})
        advance(10.5, until_idle=True)
        log.append(["status", tick.status])
        advance(1.5)  # the cursor slows down; the ellipse stays where it is
        # across the ±π/2 wrap, resist fades in; stopped mid-way
        trial(2, theta0_rad=-1.2, max_duration_s=8.0, exercise="resist")
        advance(5.0)
        cmd({"type": "stop", "trial_id": 2})
        advance(0.2)
        # the same law back to back carries its fade; fixed θ, %MVC units, co-contraction
        trial(3, theta0_rad=0.3, max_duration_s=4.0, mode="fixed", exercise="resist",
              objective_units="mvc", normalization={"rest_v": [0.01, 0.01, 0.01, 0.01],
                                                    "mvc_v": [0.2, 0.3, 0.25, 0.2]},
              esc={"k": 20.0}, objective="cocontraction")
        advance(4.5, until_idle=True)
        advance(1.0)  # fade out
        # assist, the classic seeker
        trial(4, theta0_rad=0.1, max_duration_s=6.0, exercise="assist", seeker="classic")
        advance(6.5, until_idle=True)
        cmd({"type": "frobnicate"})
        cmd({"type": "stop"})
        # a probe
        trial(5, mode="probe", max_duration_s=60.0, exercise="paper",
              probe={"orientations_rad": [-1.0, -0.5, 0.0, 0.5, 1.0], "revolutions": 1,
                     "settle_revolutions": 1})
        advance(60.0, until_idle=True)
        log.append(["last_result", tick.last_result])
        # e-stop mid-trial, the arm drifts, resets refused then accepted, soft re-engagement
        trial(6, theta0_rad=0.4, max_duration_s=20.0, exercise="resist")
        advance(3.0)
        cmd({"type": "estop", "reason": "test"})
        log.append(["status", tick.status])
        cmd({"type": "start_trial", "config": {"trial_id": 7}})
        advance(1.0)
        cmd({"type": "reset"})
        advance(2.0)
        cmd({"type": "reset"})
        log.append(["status", tick.status])
        advance(3.0)
        log.append(["status", tick.status])
        cmd({"type": "start_trial", "config": {"trial_id": 8, "theta0_rad": 9.0}})
        cmd({"type": "display", "message": "hello"})
        # device faults refuse a reset, the robot's first, and each has its advice
        cmd({"type": "estop", "reason": "devices"})
        robot_state, emg_state = tick.rig.robot.state, tick.rig.emg.state
        tick.rig.robot.state = tick.rig.emg.state = DeviceState.FAULT
        for _ in range(2):
            cmd({"type": "reset"})
            log.append(["status", tick.status])
            tick.rig.robot.state = robot_state
        tick.rig.emg.state = emg_state
        cmd({"type": "reset"})
        advance(0.5)
    finally:
        sess.close()
    # limits the subject's motion breaks: the trip, refused resets while the cause is present
    for limits, poll_s in (({"workspace_radius_m": 0.12}, 0.25), ({"workspace_depth_m": 0.004}, 0.25),
                           ({"dq_fault_rad_s": (2.0, 2.0, 0.9, 0.9)}, 0.002)):
        settings = TickSettings(safety=SafetyLimits(**limits))
        sess = HeadlessSession(subject="default", seed=4, settings=settings, settle_s=0.5)
        tick = sess.tick
        try:
            trial(1, theta0_rad=0.2, max_duration_s=6.0, exercise="resist-strong", mode="fixed")
            advance(6.5, until_idle=True)
            for _ in range(8):
                log.append(["status", tick.status])
                cmd({"type": "reset"})
                if log[-1][2]["ok"]:
                    break
                advance(poll_s)
            advance(2.0)  # the soft re-engagement
            log.append(["status", tick.status])
        finally:
            sess.close()
    return np.concatenate(rows), _clean(log)


def _digest(rows: np.ndarray) -> dict[str, str]:
    return {name: hashlib.sha256(np.ascontiguousarray(rows[:, sl]).tobytes()).hexdigest()
            for name, sl in FIELDS.items()}


def write() -> None:
    rows, log = run_script()
    DATA.mkdir(exist_ok=True)
    sub = {f"rows_{name}": rows[::SUBSAMPLE, sl] for name, sl in FIELDS.items()}
    np.savez_compressed(_path("npz"), n_rows=np.array(rows.shape[0]), **sub)
    _path("json").write_text(json.dumps({"digest": _digest(rows), "log": log}, indent=0) + "\n")
    print(f"wrote {_path('npz')} and {_path('json')}: {rows.shape[0]} rows")


def test_rows_events_and_replies_are_bit_identical_to_the_reference() -> None:
    import pytest

    if not _path("json").exists():
        pytest.skip(f"no reference recorded for this path ({_path('json').name})")
    ref = json.loads(_path("json").read_text())
    ref_rows = np.load(_path("npz"))
    rows, log = run_script()
    assert rows.shape[0] == int(ref_rows["n_rows"])
    assert set(CORE_FIELDS) <= set(FIELDS), "the reference's fields left the telemetry layout"
    digest = _digest(rows)
    for name in CORE_FIELDS:
        if digest[name] != ref["digest"][name]:
            got = rows[::SUBSAMPLE, FIELDS[name]]
            want = ref_rows[f"rows_{name}"]
            bad = np.argwhere(~((got == want) | (np.isnan(got) & np.isnan(want))))
            where = f"first subsampled difference at row {bad[0][0] * SUBSAMPLE}" if bad.size else \
                "between the subsampled rows"
            raise AssertionError(f"telemetry field {name!r} differs from the reference ({where})")
    # JSON round trip of today's log so that both sides compare as the same types
    got_log = json.loads(json.dumps(log))
    assert len(got_log) == len(ref["log"])
    for i, (g, w) in enumerate(zip(got_log, ref["log"], strict=True)):
        assert _contains(g, w), f"log entry {i} differs: {g!r} != {w!r}"


def _contains(got: Any, want: Any) -> bool:
    """``got`` equals ``want`` exactly, except that dicts in ``got`` may hold keys ``want`` has not
    (fields added to events and results later); NaN equals NaN."""
    if isinstance(want, dict):
        return isinstance(got, dict) and all(k in got and _contains(got[k], v) for k, v in want.items())
    if isinstance(want, list):
        return isinstance(got, list) and len(got) == len(want) and all(map(_contains, got, want))
    if isinstance(want, float) and math.isnan(want):
        return isinstance(got, float) and math.isnan(got)
    return type(got) is type(want) and got == want

if __name__ == "__main__":
    if "--write" in sys.argv:
        write()
    else:
        rows, log = run_script()
        print(rows.shape, json.dumps(log)[:2000])
