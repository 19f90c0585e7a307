"""One engine, two adapters: a small protocol run by the server (the live port over the RT client,
stored in the database) and by the CLI's headless driver (the headless port over a
HeadlessSession) means the same thing — the same steps, the same trial start configurations, a
calibration with rest and MVC in both, the probe as a probe trial — and, on the same simulated
subject and seed, the same numbers.

The server side runs on a real tick: :class:`TickRtClient` is an RT client (the ``RtClient``
contract of docs/INTERFACES.md) over a HeadlessSession whose virtual clock the test advances,
pumping the live service and polling the run manager every 0.1 s of rig time, as the server's
background tasks do every 0.1 s of wall time at ``--time-scale 1``."""

from __future__ import annotations

import math
import threading
from typing import Any

import numpy as np
import pytest
import yaml

from backend.protocols.engine import MIN_MVC_OVER_REST
from backend.protocols.headless import POLL_S, run_protocol
from backend.protocols.schema import parse_protocol
from backend.rt.runner import HeadlessSession
from core.constants import MUSCLES
from core.telemetry import ROW_WIDTH
from tests.api.test_protocol_runs import study_server

SMALL = {
    "name": "adapters",
    "defaults": {"max_duration_s": 12, "seeker": "classic", "exercise": "paper"},
    "steps": [
        {"warmup": {"duration_s": 2, "theta_deg": 10, "message": "Warm-up"}},
        {"calibration": {"rest_s": 2, "repetitions": 1, "contraction_s": 1.5, "rest_between_s": 0.5}},
        {"probe": {"weights": [1, 5, 3, 5], "orientations": 5, "revolutions": 2}},
        {"set": {"name": "Set 1", "weights": [1, 5, 3, 5], "trials": 1}},
        {"rest": {"duration_s": 1, "message": "Rest", "full_recovery": True}},
    ],
}
KINDS = ["warmup", "calibration", "trial", "trial", "rest"]
SEED = 3


class TickRtClient:
    """An RT client over a headless tick: commands go to ``Tick.command``, rows into a ring,
    events are kept for ``poll_events``; time passes only in :meth:`advance`.

    As in the RT process, a command runs between two steps, never during one: the server's
    background tasks send ``status`` from their own threads while the test's thread steps the tick
    (the tick is not thread-safe: a command landing inside a step, e.g. while a compiled block runs
    without the GIL, could see or write back half of that block's state)."""

    def __init__(self, sess: HeadlessSession, capacity: int = 200_000) -> None:
        self._lock = threading.Lock()
        self.sess = sess
        self.capacity = capacity
        self._ring = np.zeros((capacity, ROW_WIDTH))
        self.write_count = 0
        self._events: list[dict[str, Any]] = []
        self.alive = False
        self.exitcode: int | None = None
        self.started: list[dict[str, Any]] = []  # start_trial configs, in order

    def start(self) -> None:
        self.alive = True

    def shutdown(self) -> None:
        self.alive = False
        self.exitcode = 0

    def advance(self, seconds: float) -> None:
        tick = self.sess.tick
        for _ in range(int(round(seconds / (tick.block * tick.dt)))):
            with self._lock:
                self.sess.advance()
            n = len(tick.rows)
            pos = np.arange(self.write_count, self.write_count + n) % self.capacity
            self._ring[pos] = tick.rows
            self.write_count += n
            if tick.events:
                self._events.extend(tick.drain_events())

    def send(self, cmd: dict[str, Any], timeout_s: float = 2.0) -> dict[str, Any]:
        if cmd.get("type") == "start_trial":
            self.started.append(dict(cmd["config"]))
        try:
            with self._lock:
                return dict(self.sess.tick.command(cmd))
        except Exception as exc:
            return {"ok": False, "error": str(exc)}

    def latch_estop(self, reason: str, timeout_s: float = 0.5) -> bool:
        with self._lock:
            self.sess.tick.command({"type": "estop", "reason": reason})
        return True

    def read_new(self, cursor: int, max_rows: int | None = None) -> tuple[np.ndarray, int, int]:
        oldest = max(0, self.write_count - self.capacity)
        lost = max(0, oldest - cursor)
        cursor = max(cursor, oldest)
        end = self.write_count if max_rows is None else min(self.write_count, cursor + max_rows)
        return self._ring[np.arange(cursor, end) % self.capacity].copy(), end, lost

    def latest(self) -> np.ndarray | None:
        return None if self.write_count == 0 else self._ring[(self.write_count - 1) % self.capacity].copy()

    def poll_events(self) -> list[dict[str, Any]]:
        ev, self._events = self._events, []
        return ev

    def timing(self) -> dict[str, Any]:
        return {"ticks": self.write_count, "misses": 0, "alive": self.alive}


def _live_run(db_url: str) -> tuple[dict[str, Any], list[dict[str, Any]], dict[str, Any]]:
    sess = HeadlessSession(subject="default", seed=SEED)
    rt = TickRtClient(sess)
    try:
        with study_server(db_url, fake=rt) as srv:  # type: ignore[arg-type]
            h = srv.headers()
            subject = srv.client.post("/api/subjects", json={"code": "A001"}, headers=h).json()["id"]
            r = srv.client.post("/api/protocol-runs", headers=h, json={
                "protocol_yaml": yaml.safe_dump(SMALL, sort_keys=False), "subject_id": subject})
            assert r.status_code == 201, r.text
            run_id = r.json()["id"]
            t = 0.0
            while srv.mgr.active_run_id is not None:
                assert t < 600.0, "the live run did not end in 600 s of rig time"
                rt.advance(POLL_S)
                srv.live.pump_once()
                srv.mgr.poll_once()
                t += POLL_S
            run = srv.client.get(f"/api/protocol-runs/{run_id}", headers=h).json()
            cal = srv.client.get(f"/api/sessions/{run['session_id']}/calibration", headers=h).json()
    finally:
        sess.close()
    return run, rt.started, cal


@pytest.fixture(scope="module")
def both(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Any]:
    db_url = f"sqlite:///{tmp_path_factory.mktemp('adapters') / 'myoseek.db'}"
    live_run, live_started, live_cal = _live_run(db_url)
    sess = HeadlessSession(subject="default", seed=SEED)
    from backend.protocols.headless import HeadlessPort

    sent: list[dict[str, Any]] = []
    orig = HeadlessPort.start_trial

    def spy(self: HeadlessPort, *a: Any, **kw: Any) -> int:
        tid = orig(self, *a, **kw)
        sent.append(self.sent[-1])
        return tid

    HeadlessPort.start_trial = spy  # type: ignore[method-assign]
    try:
        headless = run_protocol(parse_protocol(SMALL), seed=SEED, session=sess)
    finally:
        HeadlessPort.start_trial = orig  # type: ignore[method-assign]
        sess.close()
    return {"live": live_run, "live_started": live_started, "live_cal": live_cal,
            "headless": headless, "headless_started": sent}


def test_same_steps_and_statuses(both: dict[str, Any]) -> None:
    live, head = both["live"], both["headless"]
    assert live["status"] == "completed", live
    assert head["aborted"] is None, head["aborted"]
    assert [s["kind"] for s in live["steps"]] == KINDS
    assert [s["kind"] for s in head["steps"]] == KINDS
    assert [s["status"] for s in live["steps"]] == ["completed"] * len(KINDS)
    assert [s["status"] for s in head["steps"]] == ["completed"] * len(KINDS)


def test_same_trial_start_configurations(both: dict[str, Any]) -> None:
    """The warm-up is a direct command; the probe and the trial go through each port's
    start_trial: the configurations the tick receives are the same but for the trial id."""
    live = [c for c in both["live_started"] if c["trial_id"] > 0]
    head = both["headless_started"]
    assert len(live) == len(head) == 2
    for a, b in zip(live, head, strict=True):
        a, b = dict(a), dict(b)
        a.pop("trial_id"), b.pop("trial_id")
        assert a == b
    probe, trial = head
    assert probe["mode"] == "probe" and len(probe["probe"]["orientations_rad"]) == 5
    assert trial["seeker"] == "classic" and trial["weights"] == [1.0, 5.0, 3.0, 5.0]
    assert trial["max_duration_s"] == 12.0 and math.isclose(trial["t_rev_s"], 2.0)


def test_calibration_captures_rest_and_mvc_in_both(both: dict[str, Any]) -> None:
    live = both["live"]["steps"][1]["result"]
    head = both["headless"]["calibration"]
    for res in (live, head):
        assert set(res["rest_v"]) == set(MUSCLES) and set(res["mvc_v"]) == set(MUSCLES)
        for m in MUSCLES:  # a maximal effort lifts the envelope well above rest (the step's check)
            assert res["mvc_v"][m] > MIN_MVC_OVER_REST * res["rest_v"][m] > 0
    # the server stores it as the session's calibration
    assert both["live_cal"]["mvc_v"] == pytest.approx(live["mvc_v"])
    # same subject, same seed, same rig times: the same numbers
    for key in ("rest_v", "mvc_v"):
        for m in MUSCLES:
            assert head[key][m] == pytest.approx(live[key][m], rel=1e-9)


def test_same_trial_and_probe_results(both: dict[str, Any]) -> None:
    live_steps, head_steps = both["live"]["steps"], both["headless"]["steps"]
    keys = ("status", "weights", "converged", "solution_deg", "rms_tracking_error_cm", "mean_J",
            "duration_s", "final_theta_deg")
    for i in (2, 3):
        a, b = live_steps[i]["result"], head_steps[i]["result"]
        for k in keys:
            same = a[k] == pytest.approx(b[k], rel=1e-9) if isinstance(b[k], float) else a[k] == b[k]
            assert same, (i, k, a[k], b[k])
    # the probe's fitted landscape is in both step results, with the same optimum
    pa, pb = live_steps[2]["result"]["probe_result"], head_steps[2]["result"]["probe_result"]
    assert "optimum_deg" in pb, pb
    assert pa["optimum_deg"] == pytest.approx(pb["optimum_deg"], rel=1e-9)
    row = both["headless"]["probes"][0]
    assert row["name"] and row["summary"] == pb["summary"]
    # the CLI's trial rows: one per set trial, with its verdict
    (trow,) = both["headless"]["trials"]
    assert trow["set"] == "Set 1" and trow["trial"] == 1 and trow["seeker"] == "classic"
