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

The last bits also depend on the machine: numpy dispatches its SIMD loops (exp, sin, sums) and
OpenBLAS its kernels by the CPU's features, so the same code gives rows that differ in the last
bits on another CPU (measured on an AVX2-only machine against the reference from an earlier one:
every column within 1.2e-13 of its scale, flags and events' decisions identical). A reference
therefore records the machine it came from (:func:`machine_class`) and is stored under a name
carrying that class; where this machine's class has a reference, the comparison is bit for bit;
where it has none, the test compares with the other references within a tolerance (1e-9 of each
column's scale on the stored rows, the flags, trial ids, convergence and weights exactly, events'
floats to 1e-9 relative) and says so in a warning, so that a test run shows which check it made.

Regenerate only when a change of behaviour is intended (or numpy/numba change the last bits),
from the code whose behaviour is the reference: ``python tests/rt/test_tick_golden.py --write``
(kernels on) and again with ``MYOSEEK_KERNELS=0``; to record from another checkout of the code,
``MYOSEEK_GOLDEN_BASE=1 PYTHONPATH=<that checkout> python tests/rt/test_tick_golden.py --write``.
A machine of a class with no reference yet gets its own by the same commands, from code that
passes the tolerance comparison against the existing references (the code whose behaviour is
the reference), not from changed code.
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


#: the tolerance comparison (a machine with no reference of its class): of each column's scale
TOLERANCE = 1e-9
#: fields compared exactly even then (decisions and bookkeeping, not arithmetic)
EXACT_FIELDS = ("t_s", "flags", "trial_id", "converged", "weights")


def machine_class() -> str:
    """What decides the last bits of the rows besides the code: the processor architecture, the
    SIMD extensions numpy's dispatch finds, and the CPU model (OpenBLAS picks its kernels by it)."""
    import platform

    from numpy._core._multiarray_umath import __cpu_dispatch__, __cpu_features__

    simd = "+".join(f for f in __cpu_dispatch__ if __cpu_features__.get(f))
    model = platform.processor()
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                model = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    return f"{platform.machine()} | numpy {np.__version__} | {simd} | {model}"


def _class_tag(cls: str) -> str:
    return hashlib.sha256(cls.encode()).hexdigest()[:10]


def _path(kind: str, cls: str | None = None) -> Path:
    """This path's reference for machine class ``cls`` (None: the one recorded before references
    carried their machine, on a machine of unrecorded class)."""
    tag = "kernels" if _jit.ENABLED else "reference"
    suffix = "" if cls is None else f".{_class_tag(cls)}"
    return DATA / f"tick_golden_{tag}{suffix}.{kind}"


def _references() -> list[Path]:
    """Every reference of this path (kernels or reference), this machine class's first if any."""
    tag = "kernels" if _jit.ENABLED else "reference"
    own = _path("json", machine_class())
    found = sorted(p for p in DATA.glob(f"tick_golden_{tag}*.json") if p != own)
    return ([own] if own.exists() else []) + found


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
    """Record this path's reference for this machine's class."""
    rows, log = run_script()
    DATA.mkdir(exist_ok=True)
    cls = machine_class()
    sub = {f"rows_{name}": rows[::SUBSAMPLE, sl] for name, sl in FIELDS.items()}
    np.savez_compressed(_path("npz", cls), n_rows=np.array(rows.shape[0]), **sub)
    _path("json", cls).write_text(json.dumps({"machine": cls, "digest": _digest(rows), "log": log},
                                             indent=0) + "\n")
    print(f"wrote {_path('npz', cls)} and {_path('json', cls)}: {rows.shape[0]} rows, machine {cls}")


def test_rows_events_and_replies_are_bit_identical_to_the_reference() -> None:
    import warnings

    import pytest

    refs = _references()
    if not refs:
        pytest.skip(f"no reference recorded for this path ({_path('json').name})")
    cls = machine_class()
    rows, log = run_script()
    assert set(CORE_FIELDS) <= set(FIELDS), "the reference's fields left the telemetry layout"
    # JSON round trip of today's log so that both sides compare as the same types
    got_log = json.loads(json.dumps(log))
    ref = json.loads(refs[0].read_text())
    ref_rows = np.load(refs[0].with_suffix(".npz"))
    assert rows.shape[0] == int(ref_rows["n_rows"])
    if ref.get("machine") == cls:
        digest = _digest(rows)
        for name in CORE_FIELDS:
            if digest[name] != ref["digest"][name]:
                got = rows[::SUBSAMPLE, FIELDS[name]]
                want = ref_rows[f"rows_{name}"]
                bad = np.argwhere(~((got == want) | (np.isnan(got) & np.isnan(want))))
                where = f"first subsampled difference at row {bad[0][0] * SUBSAMPLE}" if bad.size else \
                    "between the subsampled rows"
                raise AssertionError(f"telemetry field {name!r} differs from the reference ({where})")
        assert len(got_log) == len(ref["log"])
        for i, (g, w) in enumerate(zip(got_log, ref["log"], strict=True)):
            assert _contains(g, w), f"log entry {i} differs: {g!r} != {w!r}"
        return
    # No reference of this machine's class: every reference within the tolerance.
    worst = 0.0
    for path in refs:
        ref = json.loads(path.read_text())
        ref_rows = np.load(path.with_suffix(".npz"))
        assert rows.shape[0] == int(ref_rows["n_rows"])
        for name in CORE_FIELDS:
            got = rows[::SUBSAMPLE, FIELDS[name]]
            want = ref_rows[f"rows_{name}"]
            same = (got == want) | (np.isnan(got) & np.isnan(want))
            if name in EXACT_FIELDS:
                assert same.all(), f"telemetry field {name!r} differs from {path.name} (compared exactly)"
                continue
            scale = 1.0 + np.nanmax(np.abs(want), axis=0)
            err = np.where(same, 0.0, np.abs(got - want) / scale)  # NaN against a number: NaN, fails
            assert not np.isnan(err).any() and err.max() <= TOLERANCE, (
                f"telemetry field {name!r} differs from {path.name} by {np.nanmax(err):.3g} of its scale "
                f"(tolerance {TOLERANCE:g}; this machine has no reference of its own class)")
            worst = max(worst, float(err.max()))
        assert len(got_log) == len(ref["log"])
        for i, (g, w) in enumerate(zip(got_log, ref["log"], strict=True)):
            assert _contains(g, w, TOLERANCE), f"log entry {i} differs from {path.name}: {g!r} != {w!r}"
    warnings.warn(f"test_tick_golden: no reference recorded on this machine's class ({cls}); compared "
                  f"with {', '.join(p.name for p in refs)} within {TOLERANCE:g} of each column's scale "
                  f"(largest difference {worst:.3g}), not bit for bit", stacklevel=1)


def _contains(got: Any, want: Any, rel: float = 0.0) -> bool:
    """``got`` equals ``want`` exactly, except that dicts in ``got`` may hold keys ``want`` has not
    (fields added to events and results later); NaN equals NaN; with ``rel`` > 0, floats within
    ``rel`` of ``1 + |want|``."""
    if isinstance(want, dict):
        return isinstance(got, dict) and all(k in got and _contains(got[k], v, rel) for k, v in want.items())
    if isinstance(want, list):
        return isinstance(got, list) and len(got) == len(want) and all(
            _contains(g, w, rel) for g, w in zip(got, want, strict=True))
    if isinstance(want, float) and math.isnan(want):
        return isinstance(got, float) and math.isnan(got)
    if rel and isinstance(want, float):
        return isinstance(got, float) and abs(got - want) <= rel * (1.0 + abs(want))
    return type(got) is type(want) and got == want

def test_the_tolerance_comparison_of_log_entries_accepts_rounding_and_refuses_more() -> None:
    """The comparison a machine without a reference of its class makes of events and replies."""
    want = {"type": "trial_ended", "result": {"final_theta_rad": 0.7, "samples": 12, "evidence": [1.0, math.nan]}}
    near = {"type": "trial_ended", "result": {"final_theta_rad": 0.7 + 1e-13, "samples": 12,
                                              "evidence": [1.0, math.nan], "added_later": 1}}
    assert not _contains(near, want)  # bit for bit
    assert _contains(near, want, TOLERANCE)
    far = json.loads(json.dumps(near).replace("0.7000000000001", "0.7001"))
    assert not _contains(far, want, TOLERANCE)
    assert not _contains({**near, "result": {**near["result"], "samples": 13}}, want, TOLERANCE)  # ints exactly
    assert not _contains({**near, "type": "trial_started"}, want, TOLERANCE)
    assert _class_tag(machine_class()) == _path("json", machine_class()).name.split(".")[1]


if __name__ == "__main__":
    if "--write" in sys.argv:
        write()
    else:
        rows, log = run_script()
        print(rows.shape, json.dumps(log)[:2000])
