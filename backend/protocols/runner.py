"""Run a protocol headless on the simulated rig (``myoseek protocol run``).

Steps run in order on one :class:`~backend.rt.runner.HeadlessSession`, so the simulated subject's
fatigue carries from trial to trial as in the lab: the second trial of a set starts fatigued.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import Any

import numpy as np

from backend.protocols.schema import Protocol
from backend.rt.runner import HeadlessSession
from core.telemetry import FIELDS


def run_protocol_headless(
    protocol: Protocol,
    subject: str = "default",
    seed: int = 0,
    on_step: Callable[[str, dict[str, Any]], None] | None = None,
) -> dict[str, Any]:
    """Run every step; returns ``{"trials": [...], "probes": [...], "calibration": {...} | None}``."""
    from backend.probe import run_probe

    sess = HeadlessSession(subject=subject, seed=seed)
    trials: list[dict[str, Any]] = []
    probes: list[dict[str, Any]] = []
    probe_plan = protocol.probe_plan()
    d = protocol.defaults
    warm_exercise = protocol._exercise(d.exercise, d.t_rev_s if "t_rev_s" in d.model_fields_set else None)

    def probe(i: int) -> None:
        spec = probe_plan[i]
        rep = run_probe(spec["weights"], exercise=spec["exercise"], orientations=spec["orientations"],
                        revolutions=spec["revolutions"], session=sess)
        row = {"name": spec["name"], "step": i, **rep}
        probes.append(row)
        note("probe", row)

    calibration: dict[str, Any] | None = None
    plan = iter(protocol.trial_plan())
    n = 0

    def note(kind: str, info: dict[str, Any]) -> None:
        if on_step is not None:
            on_step(kind, info)

    try:
        for step_i, step in enumerate(protocol.steps):
            kind = step.kind
            body = step.body
            if kind == "warmup":
                sess.tick.command({"type": "display", "message": body.message})
                warm = sess.run_trial(
                    {
                        "weights": [1, 1, 1, 1],
                        "theta0_rad": math.radians(body.theta_deg),
                        "max_duration_s": body.duration_s,
                        "stop_on_convergence": False,
                        "mode": "fixed",
                        "exercise": warm_exercise,
                    },
                    record=False,
                )
                sess.tick.command({"type": "display", "message": None})
                note("warmup", {"duration_s": body.duration_s})
                if warm.status == "aborted":
                    reason = sess.tick.safety.reason or sess.tick.fault or "aborted"
                    return {"protocol": protocol.name, "subject": subject, "seed": seed,
                            "trials": trials, "probes": probes, "calibration": calibration,
                            "aborted": f"warm-up: {reason}"}
            elif kind == "calibration":
                calibration = _calibrate_rest(sess, body.rest_s)
                note("calibration", calibration)
            elif kind == "rest":
                sess.tick.command({"type": "display", "message": body.message})
                subj = sess.subject
                if subj is not None and hasattr(subj, "clear_fatigue") and hasattr(subj, "rest"):
                    # Recovery is integrated analytically (the subject sits still); simulating
                    # minutes of idle loop would only cost time. A day's break clears fatigue.
                    if body.full_recovery:
                        subj.clear_fatigue()
                    else:
                        subj.rest(body.duration_s)
                    sess.idle(min(body.duration_s, 2.0))
                else:
                    sess.idle(body.duration_s)
                sess.tick.command({"type": "display", "message": None})
                note("rest", {"duration_s": body.duration_s, "full_recovery": body.full_recovery})
            elif kind == "probe":
                probe(step_i)
            elif kind == "set":
                if body.probe:
                    probe(step_i)
                for _ in range(body.trials):
                    item = next(plan)
                    n += 1
                    run = sess.run_trial(
                        {
                            "trial_id": n,
                            "weights": item["weights"],
                            "theta0_rad": math.radians(item["theta0_deg"]),
                            "max_duration_s": item["max_duration_s"],
                            "stop_on_convergence": item["stop_on_convergence"],
                            "t_rev_s": item["t_rev_s"],
                            "exercise": item["exercise"],
                            "esc": item["esc"],
                            "seeker": item.get("seeker", "model"),
                            "seeker_params": item.get("seeker_params") or {},
                        },
                        record=False,
                    )
                    row = {"set": item["set"], **run.summary(), "trial": item["trial"], "index": n}
                    trials.append(row)
                    note("trial", row)
                    if run.status == "aborted":
                        reason = sess.tick.safety.reason or sess.tick.fault or "aborted"
                        return {"protocol": protocol.name, "subject": subject, "seed": seed,
                                "trials": trials, "probes": probes, "calibration": calibration,
                                "aborted": f"{item['set']} trial {item['trial']}: {reason}"}
                    if item["rest_after_s"] > 0:
                        sess.idle(item["rest_after_s"])
    finally:
        sess.close()
    return {"protocol": protocol.name, "subject": subject, "seed": seed, "trials": trials,
            "probes": probes, "calibration": calibration, "aborted": None}


def _calibrate_rest(sess: HeadlessSession, rest_s: float) -> dict[str, Any]:
    """Rest baseline of the envelopes while the subject holds the handle still."""
    tick = sess.tick
    n = int(round(rest_s / (tick.block * tick.dt)))
    acc = np.zeros(len(tick.act))
    for _ in range(n):
        sess._advance()
        acc += tick.rows[-1, FIELDS["act_v"]]
    rest = acc / max(n, 1)
    return {"rest_v": [float(x) for x in rest], "mvc_v": None,
            "note": "MVC capture needs the calibration workflow (server); raw volts are used, as in the paper"}
