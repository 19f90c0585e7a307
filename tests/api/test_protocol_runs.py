"""Protocol runs over REST on the fake RT (virtual clock): the plan, validation with field paths,
stepping (warm-up, calibration, rests with a countdown, trials stored like POST /api/trials),
pause / resume / abort, e-stop, one run at a time, roles, audit, and restart -> interrupted."""

from __future__ import annotations

import math
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from typing import Any

import numpy as np
import pytest
import yaml
from fastapi.testclient import TestClient

from tests.api.conftest import FS_HZ, FakeRtClient, Server, VirtualClock, settings_for

PAPER_SETS = [[1, 5, 3, 5], [3, 5, 1, 1], [1, 1, 5, 5]]
SHORT = {
    "name": "short-test",
    "defaults": {"max_duration_s": 30, "esc": {"k": 1000}},
    "steps": [
        {"warmup": {"duration_s": 3, "theta_deg": 10, "message": "Warm-up: follow the blue dot"}},
        {"calibration": {"rest_s": 2, "repetitions": 1, "contraction_s": 1, "rest_between_s": 1}},
        {"set": {"name": "Set 1", "weights": [1, 5, 3, 5], "trials": 2, "rest_between_trials_s": 2}},
        {"rest": {"duration_s": 4, "message": "Rest"}},
        {"set": {"name": "Set 2", "priorities": {"lateral_deltoid": "high", "anterior_deltoid": "high",
                                                  "biceps_brachii": "low", "pectoralis_major": "low"},
                 "trials": 1}},
    ],
}
SHORT_KINDS = ["warmup", "calibration", "trial", "rest", "trial", "rest", "trial"]


# ---------------------------------------------------------------------------------- harness
class EffortFake(FakeRtClient):
    """The fake RT plus the proposed ``{"type": "subject", "action": "effort", "muscle", "level"}``
    command: between trials every envelope sits at ``REST_V``; an effort drives that muscle's
    envelope towards ``REST_V + level·(MVC_V − REST_V)`` with a first-order rise (τ = 0.1 s).
    ``dead`` channels never rise (a detached electrode)."""

    REST_V = np.array([2e-5, 3e-5, 4e-5, 5e-5])
    MVC_V = np.array([4e-4, 5e-4, 6e-4, 7e-4])
    TAU_S = 0.1

    def __init__(self, *a: Any, dead: tuple[int, ...] = (), **kw: Any) -> None:
        super().__init__(*a, **kw)
        self.dead = dead
        self.effort: tuple[int, int, float] | None = None  # channel, start sample, level
        self.cleared_fatigue = 0

    def _write_rows(self, start: int, n: int) -> None:
        super()._write_rows(start, n)
        if self.trial is not None:
            return
        from core.constants import MUSCLES  # noqa: F401 - order of REST_V/MVC_V
        from core.telemetry import FIELDS

        idx = np.arange(start, start + n)
        act = np.tile(self.REST_V, (n, 1))
        if self.effort is not None:
            ch, k0, level = self.effort
            if ch not in self.dead:
                rise = 1.0 - np.exp(-np.maximum(idx - k0, 0) / FS_HZ / self.TAU_S)
                act[:, ch] = self.REST_V[ch] + level * (self.MVC_V[ch] - self.REST_V[ch]) * rise
        self._ring[idx % self.capacity, FIELDS["act_v"]] = act

    def send(self, cmd: dict[str, Any], timeout_s: float = 2.0) -> dict[str, Any]:
        if cmd.get("type") != "subject":
            return super().send(cmd, timeout_s)
        from core.constants import MUSCLES

        with self._lock:
            self._generate()
            self.commands.append(cmd)
            if cmd.get("action") == "clear_fatigue":
                self.cleared_fatigue += 1
                return {"ok": True}
            if cmd.get("action") != "effort":
                return {"ok": False, "error": "unknown subject action"}
            m = cmd.get("muscle")
            self.effort = None if m is None else (MUSCLES.index(m), self._sample, float(cmd.get("level", 1.0)))
            return {"ok": True}


class StudyServer(Server):
    @property
    def mgr(self) -> Any:
        return self.client.app.state.protocol_runs  # type: ignore[attr-defined]

    def drive(self, seconds: float, step_s: float = 0.25) -> None:
        """Step rig time by ``seconds``: after each step the recorder pump and the run manager
        look (what the server's background tasks do every 0.1 s of wall time)."""
        assert self.clock is not None
        for _ in range(int(round(seconds / step_s))):
            self.clock.advance(step_s)
            self.live.pump_once()
            self.mgr.poll_once()

    def drive_until(self, done: Callable[[], bool], max_s: float, step_s: float = 0.25) -> float:
        """Drive until ``done()``; returns the rig seconds it took (fails after ``max_s``)."""
        t = 0.0
        while not done():
            assert t < max_s, f"not done after {max_s} s of rig time"
            self.drive(step_s, step_s)
            t += step_s
        return t

    def get_run(self, run_id: int, h: dict[str, str] | None = None) -> dict[str, Any]:
        r = self.client.get(f"/api/protocol-runs/{run_id}", headers=h or self.headers())
        assert r.status_code == 200, r.text
        return dict(r.json())

    def subject(self, h: dict[str, str], code: str = "S001") -> int:
        r = self.client.post("/api/subjects", json={"code": code}, headers=h)
        assert r.status_code == 201, r.text
        return int(r.json()["id"])

    def displays(self) -> list[str | None]:
        return [c.get("message") for c in self.fake.commands if c.get("type") == "display"]


@contextmanager
def study_server(db_url: str, fake: FakeRtClient | None = None, clock: VirtualClock | None = None,
                 **overrides: Any) -> Iterator[StudyServer]:
    """The app on a fake RT with a virtual clock, with the study routes and run manager."""
    from backend.api.app import create_app

    if fake is None:
        clock = clock or VirtualClock()
        fake = FakeRtClient(clock=clock)
    app = create_app(settings_for(db_url, **overrides), rt_client=fake)
    with TestClient(app) as client:
        yield StudyServer(client, fake, clock)


@pytest.fixture
def study(db_url: str) -> Iterator[StudyServer]:
    with study_server(db_url) as srv:
        yield srv


def start_run(srv: StudyServer, h: dict[str, str], **body: Any) -> dict[str, Any]:
    r = srv.client.post("/api/protocol-runs", json=body, headers=h)
    assert r.status_code == 201, r.text
    return dict(r.json())


def short_yaml(**changes: Any) -> str:
    doc = yaml.safe_load(yaml.safe_dump(SHORT))
    doc.update(changes)
    return yaml.safe_dump(doc, sort_keys=False)


def step_status(run: dict[str, Any]) -> list[str]:
    return [s["status"] for s in run["steps"]]


# ---------------------------------------------------------------------------------- plan
def test_paper_protocol_by_name_plans_its_steps_and_creates_a_session(study: StudyServer) -> None:
    h = study.headers()
    sid = study.subject(h)
    run = start_run(study, h, protocol="paper-2021", subject_id=sid)
    assert run["status"] == "running" and run["protocol"] == "paper-2021" and run["source"] == "builtin"
    kinds = [s["kind"] for s in run["steps"]]
    assert kinds == ["warmup", "calibration", "trial", "trial", "rest", "trial", "trial", "rest", "trial", "trial"]
    trials = [s for s in run["steps"] if s["kind"] == "trial"]
    assert [t["spec"]["weights"] for t in trials] == [w for w in PAPER_SETS for _ in range(2)]
    assert [t["spec"]["trial"] for t in trials] == [1, 2] * 3
    assert all(t["spec"]["max_duration_s"] == 120 for t in trials)
    rests = [s for s in run["steps"] if s["kind"] == "rest"]
    assert [r["spec"]["duration_s"] for r in rests] == [300, 300]
    assert "name: paper-2021" in run["protocol_yaml"]
    sess = study.client.get(f"/api/sessions/{run['session_id']}", headers=h)
    assert sess.status_code == 200 and sess.json()["subject_id"] == sid
    # the first step started at once: the warm-up's fixed-orientation run on the tick
    assert run["steps"][0]["status"] == "running"
    cmd = [c for c in study.fake.commands if c["type"] == "start_trial"][-1]["config"]
    assert cmd["trial_id"] == -1 and cmd["mode"] == "fixed" and cmd["stop_on_convergence"] is False
    assert cmd["max_duration_s"] == 60 and cmd["theta0_rad"] == 0.0
    assert study.displays()[-1] == "Warm-up: follow the blue dot"


def test_builtin_protocols_are_listed(study: StudyServer) -> None:
    h = study.headers()
    names = [p["name"] for p in study.client.get("/api/protocols", headers=h).json()]
    assert "paper-2021" in names
    p = study.client.get("/api/protocols/paper-2021", headers=h).json()
    assert len(p["steps"]) == 10 and "warmup" in p["yaml"]
    assert study.client.get("/api/protocols/nope", headers=h).status_code == 404


def _loc(r: Any) -> list[Any]:
    assert r.status_code == 422, r.text
    return list(r.json()["detail"][0]["loc"])


def test_invalid_inputs_get_422_naming_the_field(study: StudyServer) -> None:
    h = study.headers()
    sid = study.subject(h)
    post = lambda **b: study.client.post("/api/protocol-runs", json={"subject_id": sid, **b}, headers=h)  # noqa: E731
    bad = yaml.safe_load(yaml.safe_dump(SHORT))
    bad["steps"][2]["set"]["weights"] = [1, 2, 3]
    assert _loc(post(protocol_yaml=yaml.safe_dump(bad))) == ["body", "protocol_yaml", "steps[2].set.weights"]
    bad = yaml.safe_load(yaml.safe_dump(SHORT))
    bad["steps"][0]["warmup"]["speed"] = 3
    r = post(protocol_yaml=yaml.safe_dump(bad))
    assert _loc(r) == ["body", "protocol_yaml", "steps[0].warmup.speed"]
    assert "unknown field" in r.json()["detail"][0]["msg"]
    # within the protocol schema's limits but beyond POST /api/trials': named like the file's field
    bad = yaml.safe_load(yaml.safe_dump(SHORT))
    bad["steps"][4]["set"]["esc"] = {"k": 5e6}
    assert _loc(post(protocol_yaml=yaml.safe_dump(bad))) == ["body", "protocol_yaml", "steps[4].set.esc.k"]
    assert _loc(post(protocol_yaml="name: x\nsteps: [\n")) == ["body", "protocol_yaml"]
    assert _loc(post(protocol_yaml="- just a list")) == ["body", "protocol_yaml"]
    r = post(protocol="paper-2099")
    assert _loc(r) == ["body", "protocol"] and "paper-2021" in r.json()["detail"][0]["msg"]
    assert _loc(post()) == ["body", "protocol"]
    assert _loc(post(protocol="paper-2021", protocol_yaml=short_yaml())) == ["body", "protocol"]
    r = post(protocol="paper-2021", time_compression=10)
    assert _loc(r) == ["body", "time_compression"] and "--time-scale" in r.json()["detail"][0]["msg"]
    no_cal = yaml.safe_load(yaml.safe_dump(SHORT))
    no_cal["steps"] = [st for st in no_cal["steps"] if "calibration" not in st]
    # %MVC units without any calibration to normalise by
    assert _loc(post(protocol_yaml=yaml.safe_dump(no_cal), objective_units="mvc")) == ["body", "objective_units"]
    assert _loc(post(protocol="paper-2021", objective_units="amps")) == ["body", "objective_units"]
    assert _loc(post(protocol="paper-2021", subject_id=999)) == ["body", "subject_id"]
    r = study.client.post("/api/protocol-runs", json={"protocol": "paper-2021"}, headers=h)
    assert _loc(r) == ["body", "subject_id"]
    assert _loc(post(protocol="paper-2021", session_id=999)) == ["body", "session_id"]
    assert study.client.get("/api/protocol-runs", headers=h).json()["total"] == 0


def test_validate_checks_an_upload_like_a_start_and_starts_nothing(study: StudyServer) -> None:
    h = study.headers()
    check = lambda text: study.client.post("/api/protocols/validate", json={"protocol_yaml": text},  # noqa: E731
                                           headers=h)
    audit_before = study.client.get("/api/audit?limit=1", headers=h).json()["total"]
    r = check(short_yaml())
    assert r.status_code == 200, r.text
    plan = r.json()
    assert plan["name"] == SHORT["name"] and plan["has_calibration"] is True
    kinds = [st["kind"] for st in plan["steps"]]
    assert "trial" in kinds and "calibration" in kinds
    # the same field paths as POST /api/protocol-runs
    bad = yaml.safe_load(yaml.safe_dump(SHORT))
    bad["steps"][2]["set"]["weights"] = [1, 2, 3]
    assert _loc(check(yaml.safe_dump(bad))) == ["body", "protocol_yaml", "steps[2].set.weights"]
    bad = yaml.safe_load(yaml.safe_dump(SHORT))
    bad["steps"][4]["set"]["esc"] = {"k": 5e6}
    assert _loc(check(yaml.safe_dump(bad))) == ["body", "protocol_yaml", "steps[4].set.esc.k"]
    assert _loc(check("name: x\nsteps: [\n")) == ["body", "protocol_yaml"]
    r = study.client.post("/api/protocols/validate", json={"protocol_yaml": "x", "extra": 1}, headers=h)
    assert _loc(r) == ["body", "extra"]
    assert study.client.get("/api/protocol-runs", headers=h).json()["total"] == 0
    assert study.client.get("/api/audit?limit=1", headers=h).json()["total"] == audit_before


# ---------------------------------------------------------------------------------- a whole run
def test_short_protocol_runs_every_step_and_stores_trials_like_post_trials(study: StudyServer) -> None:
    h = study.headers()
    sid = study.subject(h)
    run = start_run(study, h, protocol_yaml=short_yaml(), subject_id=sid)
    rid = run["id"]
    assert [s["kind"] for s in run["steps"]] == SHORT_KINDS
    assert run["source"] == "upload"
    study.drive_until(lambda: study.get_run(rid, h)["status"] != "running", max_s=200)
    run = study.get_run(rid, h)
    assert run["status"] == "completed", run
    # the fake RT has no effort hook: the calibration captured the rest baseline only
    assert step_status(run) == ["completed", "incomplete"] + ["completed"] * 5
    assert run["current_step"] is None and run["ended_at"] is not None
    warm = run["steps"][0]["result"]
    assert warm["duration_s"] == pytest.approx(3.0, abs=0.01)
    assert warm["samples"] == pytest.approx(3 * FS_HZ, abs=2)
    # the fake's hand is 1 cm off the cursor along u: RMS tracking error 1 cm
    assert warm["rms_tracking_error_cm"] == pytest.approx(1.0, abs=1e-6)
    cal = run["steps"][1]["result"]
    assert cal["mvc_v"] is None and "no effort hook" in cal["error"]
    assert set(cal["rest_v"]) == {"lateral_deltoid", "anterior_deltoid", "biceps_brachii", "pectoralis_major"}
    rest = run["steps"][5]
    assert rest["result"]["duration_s"] == pytest.approx(4.0, abs=0.3)
    # trials: the fake converges 12 s in at 35 deg; stored like POST /api/trials, linked to the run
    assert [t["weights"] for t in run["trials"]] == [[1, 5, 3, 5], [1, 5, 3, 5], [5, 5, 1, 1]]
    assert [t["trial"] for t in run["trials"]] == [1, 2, 1]
    ids = [t["trial_id"] for t in run["trials"]]
    assert len(set(ids)) == 3 and all(isinstance(i, int) and i > 0 for i in ids)
    for row in run["trials"]:
        t = study.client.get(f"/api/trials/{row['trial_id']}", headers=h).json()
        assert t["status"] == "converged" and t["session_id"] == run["session_id"] and t["subject_id"] == sid
        for k in ("solution_deg", "convergence_time_s", "converged", "rms_tracking_error_cm", "weights"):
            assert row[k] == t[k], k
        assert t["solution_deg"] == pytest.approx(35.0) and t["convergence_time_s"] == pytest.approx(12.0)
        assert t["n_samples"] == pytest.approx(12 * FS_HZ, abs=2)
        assert t["max_duration_s"] == 30 and t["esc"]["k"] == 1000
    starts = [c["config"] for c in study.fake.commands if c["type"] == "start_trial"]
    assert [c["trial_id"] for c in starts] == [-1, *ids]
    assert math.degrees(starts[0]["theta0_rad"]) == pytest.approx(10.0)
    from backend.db.models import Trial

    with study.live.db.sessionmaker() as s:
        cfg = s.get(Trial, ids[1]).config
    assert cfg["protocol_run_id"] == rid and cfg["protocol_step_index"] == 4
    assert cfg["objective_units"] == "volts" and cfg["set"] == "Set 1" and cfg["set_trial"] == 2
    sess = study.client.get(f"/api/sessions/{run['session_id']}", headers=h).json()
    assert sess["trial_ids"] == ids


def test_rest_countdown_shows_every_second_then_clears(study: StudyServer) -> None:
    h = study.headers()
    doc = {"name": "rests", "steps": [{"rest": {"duration_s": 5, "message": "Rest"}},
                                      {"rest": {"duration_s": 65, "message": "Break"}}]}
    run = start_run(study, h, protocol_yaml=yaml.safe_dump(doc), subject_id=study.subject(h))
    study.drive_until(lambda: study.get_run(run["id"], h)["status"] == "completed", max_s=80, step_s=0.1)
    msgs = study.displays()
    first = msgs[: msgs.index(None)]
    assert first == ["Rest 0:05", "Rest 0:04", "Rest 0:03", "Rest 0:02", "Rest 0:01"]
    second = msgs[msgs.index(None) + 1:]
    assert second[0] == "Break 1:05" and second[1] == "Break 1:04" and second[-2] == "Break 0:01"
    assert second[-1] is None and len(second) == 65 + 1
    assert study.fake.display_message is None


# ---------------------------------------------------------------------------------- control
def _running_trial_step(srv: StudyServer, rid: int, h: dict[str, str]) -> dict[str, Any] | None:
    for s in srv.get_run(rid, h)["steps"]:
        if s["kind"] == "trial" and s["status"] == "running":
            return s
    return None


def test_pause_holds_before_the_next_step_and_resume_goes_on(study: StudyServer) -> None:
    h = study.headers()
    run = start_run(study, h, protocol_yaml=short_yaml(), subject_id=study.subject(h))
    rid = run["id"]
    study.drive_until(lambda: _running_trial_step(study, rid, h) is not None, max_s=60)
    first = _running_trial_step(study, rid, h)
    assert first is not None and first["index"] == 2
    r = study.client.post(f"/api/protocol-runs/{rid}/pause", headers=h)
    assert r.status_code == 200 and r.json()["status"] == "paused"
    assert r.json()["pause_reason"] == "paused by admin"
    assert study.client.post(f"/api/protocol-runs/{rid}/pause", headers=h).status_code == 409
    # the running trial goes on to its end (convergence 12 s in) ...
    study.drive(15.0)
    run = study.get_run(rid, h)
    assert run["steps"][2]["status"] == "completed" and run["trials"][0]["status"] == "converged"
    n_starts = sum(1 for c in study.fake.commands if c["type"] == "start_trial")
    # ... and nothing else starts, however long the pause
    study.drive(60.0)
    run = study.get_run(rid, h)
    assert run["status"] == "paused" and step_status(run)[3:] == ["pending"] * 4
    assert run["current_step"] == 3 and run["progress"]["waiting"] == "paused"
    assert sum(1 for c in study.fake.commands if c["type"] == "start_trial") == n_starts
    assert study.fake.display_message == "Paused"
    r = study.client.post(f"/api/protocol-runs/{rid}/resume", headers=h)
    assert r.status_code == 200 and r.json()["status"] == "running"
    assert r.json()["steps"][3]["status"] == "running"  # the next step starts at once
    assert study.client.post(f"/api/protocol-runs/{rid}/resume", headers=h).status_code == 409
    study.drive_until(lambda: study.get_run(rid, h)["status"] == "completed", max_s=120)


def test_abort_stops_the_running_trial_and_skips_the_rest(study: StudyServer) -> None:
    h = study.headers()
    run = start_run(study, h, protocol_yaml=short_yaml(), subject_id=study.subject(h))
    rid = run["id"]
    study.drive_until(lambda: _running_trial_step(study, rid, h) is not None, max_s=60)
    study.drive(4.0)
    tid = _running_trial_step(study, rid, h)["trial_id"]  # type: ignore[index]
    r = study.client.post(f"/api/protocol-runs/{rid}/abort", headers=h)
    assert r.status_code == 200, r.text
    run = r.json()
    assert run["status"] == "aborted" and run["error"] == "aborted by admin" and run["ended_at"]
    assert step_status(run) == ["completed", "incomplete", "aborted"] + ["skipped"] * 4
    assert run["steps"][2]["trial_id"] == tid and run["steps"][2]["result"]["status"] == "stopped"
    assert study.client.get(f"/api/trials/{tid}", headers=h).json()["status"] == "stopped"
    assert {"type": "stop", "trial_id": tid} in study.fake.commands
    assert study.client.post(f"/api/protocol-runs/{rid}/abort", headers=h).status_code == 409
    study.drive(10.0)  # nothing runs any more
    assert study.fake.trial is None
    # the rig is free for the next run
    run2 = start_run(study, h, protocol_yaml=short_yaml(), subject_id=run["subject_id"])
    assert run2["status"] == "running"


def test_abort_during_the_warmup_stops_it_on_the_tick(study: StudyServer) -> None:
    h = study.headers()
    run = start_run(study, h, protocol="paper-2021", subject_id=study.subject(h))
    study.drive(5.0)
    assert study.fake.trial is not None and study.fake.trial["id"] == -1
    r = study.client.post(f"/api/protocol-runs/{run['id']}/abort", headers=h).json()
    assert r["steps"][0]["status"] == "aborted" and r["steps"][0]["result"]["samples"] > 0
    assert {"type": "stop", "trial_id": -1} in study.fake.commands and study.fake.trial is None
    assert study.fake.display_message is None


def test_estop_fails_the_trial_and_pauses_the_run_until_reset_and_resume(study: StudyServer) -> None:
    h = study.headers()
    run = start_run(study, h, protocol_yaml=short_yaml(), subject_id=study.subject(h))
    rid = run["id"]
    study.drive_until(lambda: _running_trial_step(study, rid, h) is not None, max_s=60)
    study.drive(2.0)
    assert study.client.post("/api/estop", json={"reason": "test"}, headers=h).status_code == 200
    study.drive(2.0)
    run = study.get_run(rid, h)
    assert run["steps"][2]["status"] == "failed" and run["trials"][0]["status"] == "aborted"
    assert run["status"] == "paused" and "e-stop" in run["pause_reason"]
    study.drive(20.0)
    assert study.get_run(rid, h)["steps"][3]["status"] == "pending"
    assert study.client.post("/api/estop/reset", headers=h).status_code == 200
    study.drive(5.0)
    assert study.get_run(rid, h)["status"] == "paused"  # a reset resumes nothing
    assert study.client.post(f"/api/protocol-runs/{rid}/resume", headers=h).status_code == 200
    study.drive_until(lambda: study.get_run(rid, h)["status"] == "completed", max_s=120)
    assert step_status(study.get_run(rid, h))[2:] == ["failed"] + ["completed"] * 4


def test_one_run_at_a_time_and_not_beside_a_trial(study: StudyServer) -> None:
    h = study.headers()
    sid = study.subject(h)
    run = start_run(study, h, protocol_yaml=short_yaml(), subject_id=sid)
    r = study.client.post("/api/protocol-runs", json={"protocol": "paper-2021", "subject_id": sid}, headers=h)
    assert r.status_code == 409 and str(run["id"]) in r.json()["detail"]
    study.client.post(f"/api/protocol-runs/{run['id']}/abort", headers=h)
    t = study.client.post("/api/trials", json={"weights": [1, 1, 1, 1]}, headers=h)
    assert t.status_code == 201
    r = study.client.post("/api/protocol-runs", json={"protocol": "paper-2021", "subject_id": sid}, headers=h)
    assert r.status_code == 409 and "running" in r.json()["detail"]


def test_observers_read_runs_but_change_nothing(study: StudyServer) -> None:
    h = study.headers()
    obs = study.add_user("screen", "observer")
    sid = study.subject(h)
    assert study.client.post("/api/protocol-runs", json={"protocol": "paper-2021", "subject_id": sid},
                             headers=obs).status_code == 403
    run = start_run(study, h, protocol="paper-2021", subject_id=sid)
    for action in ("pause", "resume", "abort"):
        assert study.client.post(f"/api/protocol-runs/{run['id']}/{action}", headers=obs).status_code == 403
    assert study.client.get(f"/api/protocol-runs/{run['id']}", headers=obs).status_code == 200
    page = study.client.get("/api/protocol-runs", headers=obs).json()
    assert page["total"] == 1 and page["items"][0]["id"] == run["id"]
    assert study.client.get("/api/protocol-runs").status_code == 401
    assert study.client.get("/api/protocol-runs/999", headers=h).status_code == 404
    assert study.client.post("/api/protocol-runs/999/pause", headers=h).status_code == 404


def test_state_changes_are_audited(study: StudyServer) -> None:
    h = study.headers()
    run = start_run(study, h, protocol="paper-2021", subject_id=study.subject(h))
    rid = run["id"]
    study.client.post(f"/api/protocol-runs/{rid}/pause", headers=h)
    study.client.post(f"/api/protocol-runs/{rid}/resume", headers=h)
    study.client.post(f"/api/protocol-runs/{rid}/abort", headers=h)
    events = study.client.get("/api/audit?limit=50", headers=h).json()["items"]
    mine = [(e["action"], e["username"]) for e in reversed(events) if e["target"] == f"protocol_run:{rid}"]
    assert mine == [("protocol_run.start", "admin"), ("protocol_run.pause", "admin"),
                    ("protocol_run.resume", "admin"), ("protocol_run.abort", "admin")]


# ---------------------------------------------------------------------------------- restart
def _seed_active_run(db: Any, status: str = "running") -> int:
    from backend.db.models import Subject, TrainingSession, Trial
    from backend.db.study_models import CalibrationCapture, ProtocolRun, ProtocolStep

    with db.session() as s:
        subj = Subject(code="S900")
        s.add(subj)
        s.flush()
        sess = TrainingSession(subject_id=subj.id)
        s.add(sess)
        s.flush()
        trial = Trial(session_id=sess.id, subject_id=subj.id, config={}, weights=[1, 5, 3, 5], esc={},
                      max_duration_s=120.0, status="converged", solution_deg=35.0, converged=True)
        s.add(trial)
        s.flush()
        run = ProtocolRun(protocol_name="paper-2021", protocol_yaml="name: paper-2021", source="builtin",
                          subject_id=subj.id, session_id=sess.id, status=status, current_step=2)
        s.add(run)
        s.flush()
        s.add_all([
            ProtocolStep(run_id=run.id, step_index=0, kind="warmup", label="Warm-up", spec={},
                         status="completed", result={"duration_s": 60.0}),
            ProtocolStep(run_id=run.id, step_index=1, kind="trial", label="Set 1 · trial 1", spec={},
                         status="completed", result={"solution_deg": 35.0}, trial_id=trial.id),
            ProtocolStep(run_id=run.id, step_index=2, kind="calibration", label="Calibration", spec={},
                         status="running"),
            ProtocolStep(run_id=run.id, step_index=3, kind="rest", label="Rest", spec={}, status="pending"),
        ])
        s.add(CalibrationCapture(session_id=sess.id, run_id=run.id, status="running", params={}, result={}))
        return int(run.id)


def test_restart_marks_active_runs_interrupted_keeping_finished_steps(db_url: str) -> None:
    from backend.db.session import Database, upgrade
    from backend.db.study_models import CalibrationCapture, ProtocolRun, ProtocolStep
    from backend.protocols.store import mark_interrupted_runs

    upgrade(db_url)
    db = Database(db_url)
    rid = _seed_active_run(db)
    assert mark_interrupted_runs(db) == [rid]
    with db.sessionmaker() as s:
        run = s.get(ProtocolRun, rid)
        assert run is not None and run.status == "interrupted" and run.ended_at is not None
        steps = {st.step_index: st for st in s.query(ProtocolStep).filter_by(run_id=rid)}
        assert [steps[i].status for i in range(4)] == ["completed", "completed", "interrupted", "pending"]
        assert steps[1].result == {"solution_deg": 35.0} and steps[1].trial_id is not None
        assert s.query(CalibrationCapture).one().status == "interrupted"
    assert mark_interrupted_runs(db) == []  # idempotent
    db.dispose()


def test_server_start_interrupts_runs_left_paused_or_running(db_url: str) -> None:
    from backend.db.session import Database, upgrade

    upgrade(db_url)
    db = Database(db_url)
    rid = _seed_active_run(db, status="paused")
    db.dispose()
    with study_server(db_url) as srv:
        h = srv.headers()
        run = srv.get_run(rid, h)
        assert run["status"] == "interrupted" and run["progress"] is None
        assert step_status(run) == ["completed", "completed", "interrupted", "pending"]
        assert run["steps"][1]["result"] == {"solution_deg": 35.0}
        assert srv.client.post(f"/api/protocol-runs/{rid}/resume", headers=h).status_code == 409
        # the rig is free: a new run starts
        assert start_run(srv, h, protocol="paper-2021", subject_id=run["subject_id"])["status"] == "running"


def test_a_server_stopping_mid_run_leaves_it_interrupted(db_url: str) -> None:
    with study_server(db_url) as srv:
        h = srv.headers()
        run = start_run(srv, h, protocol_yaml=short_yaml(), subject_id=srv.subject(h))
        srv.drive_until(lambda: _running_trial_step(srv, run["id"], h) is not None, max_s=60)
    with study_server(db_url) as srv:
        h = srv.headers()
        after = srv.get_run(run["id"], h)
        assert after["status"] == "interrupted"
        assert step_status(after) == ["completed", "incomplete", "interrupted"] + ["pending"] * 4
        assert after["steps"][0]["result"]["samples"] > 0
