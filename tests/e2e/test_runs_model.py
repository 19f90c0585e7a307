"""The Studies page's view model (frontend/js/runs_model.js) run in Chromium: no DOM, so it is
checked by value (the project has no JavaScript test runner; the browser is the runtime)."""

from __future__ import annotations

from typing import Any

import pytest

pytest.importorskip("playwright.sync_api", reason="browser tests need the playwright package")

from tests.e2e.conftest import Server  # noqa: E402

SCRIPT = """async () => {
  const m = await import('/js/runs_model.js');
  const out = {};
  out.countdown = [m.countdown(0), m.countdown(59.2), m.countdown(61), m.countdown(3600)];
  out.span = [m.span(4.25), m.span(42), m.span(185), m.span(3720)];
  // calibration: rest 5 s, 4 muscles x 3 repetitions of 4 s, 30 s between the 12 contractions
  out.calib = m.plannedSeconds('calibration', {rest_s: 5, repetitions: 3, contraction_s: 4, rest_between_s: 30});
  out.plan = m.planSummary({steps: [{kind: 'warmup', spec: {duration_s: 120}}, {kind: 'trial', spec: {max_duration_s: 90}},
                                   {kind: 'rest', spec: {duration_s: 60}}]}, 10);
  out.noSubject = m.startBody({protocol: 'paper-2021', session_id: 'new', subject_id: ''});
  out.withSession = m.startBody({protocol: 'paper-2021', session_id: '7', subject_id: '3', objective_units: 'mvc'});
  out.upload = m.startBody({protocol: m.UPLOAD, upload: null, subject_id: '3'});
  out.observer = m.controlsState(null, {canControl: false, latched: false, activeRun: null});
  out.latched = m.controlsState(null, {canControl: true, latched: true, activeRun: null});
  // the countdown between answers: 10 s left, then 8 s left 1 s later -> 2 rig s per wall s
  const steps = [{index: 0, kind: 'warmup', status: 'completed'}, {index: 1, kind: 'rest', status: 'running', spec: {duration_s: 20}}];
  const vm = new m.RunViewModel(5);
  out.other = vm.apply({id: 6, status: 'running', steps}, 0);
  out.first = vm.apply({id: 5, status: 'running', steps, progress: {step: 1, remaining_s: 10}}, 0);
  out.second = vm.apply({id: 5, status: 'running', steps, progress: {step: 1, remaining_s: 8}}, 1000);
  out.rate = vm.rigRate;
  const p = vm.progress(1500);
  out.progress = {remaining: p.remaining, text: p.text, resting: p.resting, fill: p.fillPct, done: p.done};
  // a later answer that says more time is left does not make the countdown go up
  vm.apply({id: 5, status: 'running', steps, progress: {step: 1, remaining_s: 9}}, 1600);
  out.never_up = vm.progress(1600).remaining;
  out.paused = vm.apply({id: 5, status: 'paused', steps, progress: {step: 1, remaining_s: 6}}, 2000);
  out.pausedControls = m.controlsState(vm.run, {canControl: true, latched: false, activeRun: null});
  return out;
}"""


def test_run_view_model_values(page: Any, server: Server) -> None:
    page.goto(server.base_url + "/")
    o = page.evaluate(SCRIPT)
    assert o["countdown"] == ["0:00", "1:00", "1:01", "60:00"]
    assert o["span"] == ["4.3 s", "42 s", "3 min 05 s", "1 h 02 min"]
    assert o["calib"] == 5 + 12 * 4 + 11 * 30
    assert o["plan"]["trials"] == 1 and o["plan"]["rigS"] == 270
    assert o["plan"]["timeText"] == "≤ 4 min 30 s (≈ 27 s at ×10)"
    assert "subject_id" in o["noSubject"]["errors"] and o["noSubject"]["body"]["protocol"] == "paper-2021"
    assert o["withSession"] == {"body": {"objective_units": "mvc", "protocol": "paper-2021", "session_id": 7},
                                "errors": {}}
    assert "protocol_yaml" in o["upload"]["errors"] and o["upload"]["body"]["subject_id"] == 3
    assert o["observer"]["startDisabled"] and o["observer"]["hint"] == "Observers cannot start runs."
    assert o["latched"]["startDisabled"] and o["latched"]["hint"].startswith("E-stop latched")
    assert o["other"] is False
    assert o["first"] == {"statusChanged": False} and o["second"] == {"statusChanged": False}
    assert o["rate"] == 2.0
    assert o["progress"]["remaining"] == 7.0  # 8 s - 0.5 wall s x 2 rig s/s
    assert o["progress"]["resting"] is True and o["progress"]["done"] == 1
    assert o["progress"]["fill"] == 65.0  # 13 of 20 s of the rest
    assert o["progress"]["text"] == "Step 2 of 2: Rest · 0:07 left"
    assert o["never_up"] <= 7.0
    assert o["paused"] == {"statusChanged": True}
    pc = o["pausedControls"]
    assert pc["pauseDisabled"] and not pc["resumeDisabled"] and not pc["abortDisabled"] and pc["startDisabled"]
