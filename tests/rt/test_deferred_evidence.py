"""The RT process defers a trial's evidence fit to the server (Tick.defer_evidence): the completed
result must be the one the tick computes itself, key order included (stored as JSON)."""

from __future__ import annotations

import json
import math

from backend.control.evidence import DEFERRED_KEY, complete_evidence
from backend.rt.process import _complete_trial_result
from backend.rt.tick import TickSettings
from backend.rt.trial import RunningTrial, TrialConfig


def _ended_run() -> RunningTrial:
    cfg = TrialConfig.from_dict({"trial_id": 7, "max_duration_s": 60.0, "exercise": {"preset": "paper"}})
    run = RunningTrial(cfg, TickSettings(), lambda *a, **k: None)
    theta = 0.0
    for _ in range(int(40.0 / run.dt)):
        # activations peaked at θ = 0.3 rad: a landscape the seeker climbs
        a = 0.2 + 0.05 * math.cos(2.0 * (theta - 0.3))
        theta = run.sample(True, [a, a, a, a], theta)
    return run


def test_deferred_evidence_completes_to_the_tick_s_own() -> None:
    run = _ended_run()
    direct = run.result(interaction=(1.0, 2.0))
    deferred = run.result(interaction=(1.0, 2.0), defer_evidence=True)
    assert set(deferred["evidence"]) == {DEFERRED_KEY}
    assert direct["evidence"]["revolutions"] >= 5  # the fit ran on real data
    assert complete_evidence(deferred)
    assert json.dumps(deferred) == json.dumps(direct)
    assert not complete_evidence(deferred)  # nothing left to complete


def test_the_server_side_completes_trial_ended_events() -> None:
    run = _ended_run()
    direct = run.result()
    event = {"type": "trial_ended", "trial_id": 7, "result": run.result(defer_evidence=True)}
    _complete_trial_result(event)
    assert event["result"] == direct
    broken = {"type": "trial_ended", "trial_id": 7,
              "result": {"evidence": {DEFERRED_KEY: {"blocks": "not blocks"}}}}
    _complete_trial_result(broken)  # never raises: the trial's end must still be stored
    assert "failed" in broken["result"]["evidence"]["reason"]
