"""Trials through the REST API on the fake RT (virtual clock): the issue's Contract, bad input,
e-stop, restart and RT-death semantics, export, subjects and sessions."""

from __future__ import annotations

import csv
import io
import json
import math

import pytest

from core.constants import MUSCLES
from tests.api.conftest import FakeRtClient, Server, VirtualClock

PRIORITIES = {"lateral_deltoid": "low", "anterior_deltoid": "high", "biceps_brachii": "medium",
              "pectoralis_major": "high"}
CONTRACT_FIELDS = {"id", "status", "weights", "theta_deg", "solution_deg", "convergence_time_s",
                   "converged", "rms_tracking_error_cm", "started_at", "ended_at"}


def start(srv: Server, h: dict[str, str], **body) -> dict:
    r = srv.client.post("/api/trials", json=body or {"weights": [1, 5, 3, 5]}, headers=h)
    assert r.status_code == 201, r.text
    return r.json()


def test_start_with_weights_contract(server: Server) -> None:
    h = server.headers()
    body = start(server, h, weights=[1, 5, 3, 5])
    assert body["status"] == "running" and isinstance(body["id"], int)
    assert set(body) >= CONTRACT_FIELDS
    cmd = [c for c in server.fake.commands if c["type"] == "start_trial"][-1]
    assert cmd["config"]["trial_id"] == body["id"]
    assert cmd["config"]["weights"] == [1, 5, 3, 5]
    assert cmd["config"]["stop_on_convergence"] is True
    assert cmd["config"]["esc"] == {"a": 0.1, "omega": 1.0, "omega_l": 0.1, "omega_h": 0.5, "k": 1000.0, "phase": 0.0}


def test_start_with_priorities_maps_low_medium_high_to_1_3_5(server: Server) -> None:
    body = start(server, server.headers(), priorities=PRIORITIES, theta0_deg=-30, max_duration_s=60,
                 stop_on_convergence=False, esc={"k": 500, "phase": 0.5})
    assert body["weights"] == [1.0, 5.0, 3.0, 5.0]
    cfg = server.fake.commands[-1]["config"] if server.fake.commands[-1]["type"] == "start_trial" else \
        [c for c in server.fake.commands if c["type"] == "start_trial"][-1]["config"]
    assert cfg["theta0_rad"] == pytest.approx(math.radians(-30))
    assert cfg["max_duration_s"] == 60 and cfg["stop_on_convergence"] is False
    assert cfg["esc"]["k"] == 500 and cfg["esc"]["phase"] == 0.5 and cfg["esc"]["a"] == 0.1


def test_trial_converges_is_stored_and_exported(server: Server) -> None:
    h = server.headers()
    tid = start(server, h)["id"]
    server.advance(5.0)
    mid = server.client.get(f"/api/trials/{tid}", headers=h).json()
    assert mid["status"] == "running" and mid["t_s"] == pytest.approx(5.0, abs=1e-3)
    assert mid["theta_deg"] is not None
    server.advance(8.0)  # the fake declares convergence 12 s into the trial
    t = server.client.get(f"/api/trials/{tid}", headers=h).json()
    assert t["status"] == "converged" and t["converged"] is True
    assert t["solution_deg"] == pytest.approx(35.0)
    assert t["convergence_time_s"] == pytest.approx(12.0)
    assert t["rms_tracking_error_cm"] == pytest.approx(1.0)
    assert t["ended_at"] is not None and t["started_at"] <= t["ended_at"]
    assert t["duration_s"] == pytest.approx(12.0)
    assert t["n_samples"] == 24000
    r = server.client.get(f"/api/trials/{tid}/samples?format=csv", headers=h)
    assert r.status_code == 200 and r.headers["content-type"].startswith("text/csv")
    rows = list(csv.reader(io.StringIO(r.text)))
    header, data = rows[0], rows[1:]
    for col in ("t_s", "theta_rad", "theta_hat_rad", "J", "J_f", "p_u_m", "p_v_m", "p_des_u_m", "p_des_v_m"):
        assert col in header
    assert [c for c in header if c.startswith("act_")] == [f"act_{m}" for m in MUSCLES]
    assert [c for c in header if c.startswith("emg_")] == [f"emg_{m}_v" for m in MUSCLES]
    assert len(data) == 12.0 * 2000  # duration x EMG rate
    t_col = [float(x[0]) for x in data[:5]]
    assert t_col == pytest.approx([0.0, 0.0005, 0.001, 0.0015, 0.002])
    # θ̂ of the fake relaxes from θ0 = 0 towards 35°: the export is in radians (SI)
    th = header.index("theta_hat_rad")
    assert float(data[-1][th]) == pytest.approx(math.radians(35 * (1 - math.exp(-11.9995 / 3.0))), abs=1e-6)


def test_json_export_and_decimation(server: Server) -> None:
    h = server.headers()
    tid = start(server, h)["id"]
    server.advance(3.0)
    server.client.post(f"/api/trials/{tid}/stop", headers=h)
    r = server.client.get(f"/api/trials/{tid}/samples?format=json&step=100", headers=h)
    doc = json.loads(r.text)
    assert doc["fs_hz"] == 20.0 and doc["columns"][0] == "t_s"
    assert len(doc["rows"]) == 60
    assert doc["rows"][1][0] == pytest.approx(0.05)


def test_matlab_export_has_one_vector_per_signal(server: Server) -> None:
    from scipy.io import loadmat

    h = server.headers()
    tid = start(server, h)["id"]
    server.advance(2.0)
    server.client.post(f"/api/trials/{tid}/stop", headers=h)
    r = server.client.get(f"/api/trials/{tid}/samples?format=mat&step=10", headers=h)
    assert r.status_code == 200
    doc = loadmat(io.BytesIO(r.content))
    assert float(doc["fs_hz"].squeeze()) == 200.0
    assert doc["t_s"].shape == (400, 1)
    assert doc["t_s"][1, 0] == pytest.approx(0.005)
    for m in MUSCLES:
        assert doc[f"act_{m}"].shape == (400, 1)


def test_second_trial_is_409_while_one_runs(server: Server) -> None:
    h = server.headers()
    start(server, h)
    r = server.client.post("/api/trials", json={"weights": [1, 1, 1, 1]}, headers=h)
    assert r.status_code == 409 and "running" in r.json()["detail"]


def test_estop_blocks_start_until_reset_and_reset_resumes_nothing(server: Server) -> None:
    h = server.headers()
    tid = start(server, h)["id"]
    server.advance(1.0)
    r = server.client.post("/api/estop", json={"reason": "test"}, headers=h)
    assert r.status_code == 200 and r.json()["estop"] is True
    server.live.pump_once()  # the trial's end is stored by the pump, after the e-stop's answer
    t = server.client.get(f"/api/trials/{tid}", headers=h).json()
    assert t["status"] == "aborted" and "test" in t["fault"]
    r = server.client.post("/api/trials", json={"weights": [1, 5, 3, 5]}, headers=h)
    assert r.status_code == 409 and "e-stop" in r.json()["detail"]
    assert server.client.get("/api/status", headers=h).json()["estop"] is True
    server.fake.reset_blocked = "robot still faulted"
    r = server.client.post("/api/estop/reset", headers=h)
    assert r.status_code == 409 and "robot still faulted" in r.json()["detail"]
    server.fake.reset_blocked = None
    assert server.client.post("/api/estop/reset", headers=h).json()["estop"] is False
    server.advance(1.0)
    assert server.fake.trial is None  # nothing resumed
    assert server.client.get(f"/api/trials/{tid}", headers=h).json()["status"] == "aborted"
    start(server, h)


def test_estop_refusal_by_rt_is_409_and_leaves_no_trial(server: Server) -> None:
    h = server.headers()
    server.fake.estop = True  # latched on the RT side, not yet seen by the server
    r = server.client.post("/api/trials", json={"weights": [1, 5, 3, 5]}, headers=h)
    assert r.status_code == 409
    assert server.client.get("/api/trials", headers=h).json()["total"] == 0


def test_weights_change_mid_trial(server: Server) -> None:
    h = server.headers()
    tid = start(server, h)["id"]
    server.advance(2.0)
    r = server.client.put(f"/api/trials/{tid}/weights", json={"priorities": {**PRIORITIES, "lateral_deltoid": "high"}},
                          headers=h)
    assert r.status_code == 200
    assert r.json()["weights"] == [5.0, 5.0, 3.0, 5.0]
    assert r.json()["initial_weights"] == [1.0, 5.0, 3.0, 5.0]
    change = r.json()["weight_changes"][0]
    assert change["by"] == "admin" and change["t_s"] == pytest.approx(2.0, abs=1e-3)
    assert server.fake.commands[-1] == {"type": "set_weights", "weights": [5.0, 5.0, 3.0, 5.0]}
    server.advance(1.0)
    csv_text = server.client.get(f"/api/trials/{tid}/samples", headers=h).text
    last = csv_text.strip().splitlines()[-1].split(",")
    assert [float(x) for x in last[-4:]] == [5, 5, 3, 5]  # W_m in force is recorded per sample


def test_weights_and_stop_on_a_finished_trial_are_409(server: Server) -> None:
    h = server.headers()
    tid = start(server, h)["id"]
    r = server.client.post(f"/api/trials/{tid}/stop", headers=h)
    assert r.status_code == 200 and r.json()["status"] == "stopped"
    assert server.client.post(f"/api/trials/{tid}/stop", headers=h).status_code == 409
    assert server.client.put(f"/api/trials/{tid}/weights", json={"weights": [1, 1, 1, 1]},
                             headers=h).status_code == 409


@pytest.mark.parametrize(("body", "loc", "text"), [
    ({"weights": [1, 5, 3]}, ["body", "weights"], "exactly 4"),
    ({"weights": [1, 5, 3, 5, 1]}, ["body", "weights"], "exactly 4"),
    ({"weights": [1, -5, 3, 5]}, ["body", "weights"], ">= 0"),
    ({"weights": [0, 0, 0, 0]}, ["body", "weights"], "zero"),
    ({"weights": ["a", 1, 1, 1]}, ["body", "weights"], "numbers"),
    ({"priorities": {**PRIORITIES, "biceps_brachii": "extreme"}}, ["body", "priorities"], "extreme"),
    ({"priorities": {"lateral_deltoid": "low", "anterior_deltoid": "high", "biceps": "medium",
                     "pectoralis_major": "high"}}, ["body", "priorities"], "biceps"),
    ({"priorities": {"lateral_deltoid": "low"}}, ["body", "priorities"], "missing"),
    ({"weights": [1, 5, 3, 5], "priorities": PRIORITIES}, ["body"], "exactly one"),
    ({}, ["body"], "exactly one"),
    ({"weights": [1, 5, 3, 5], "esc": {"a": -0.1}}, ["body", "esc", "a"], "greater than 0"),
    ({"weights": [1, 5, 3, 5], "esc": {"omega": 0.05}}, ["body", "esc"], "omega"),
    ({"weights": [1, 5, 3, 5], "esc": {"k": 1e9}}, ["body", "esc", "k"], "less than or equal"),
    ({"weights": [1, 5, 3, 5], "esc": {"gain": 1}}, ["body", "esc", "gain"], "Extra"),
    ({"weights": [1, 5, 3, 5], "theta0_deg": 120}, ["body", "theta0_deg"], "90"),
    ({"weights": [1, 5, 3, 5], "max_duration_s": 0}, ["body", "max_duration_s"], "greater than 0"),
    ({"weights": [1, 5, 3, 5], "subject_id": 77}, ["body", "subject_id"], "no subject"),
    ({"weights": [1, 5, 3, 5], "session_id": 77}, ["body", "session_id"], "no session"),
])
def test_bad_trial_input_is_422_naming_the_field(server: Server, body: dict, loc: list, text: str) -> None:
    r = server.client.post("/api/trials", json=body, headers=server.headers())
    assert r.status_code == 422, r.text
    errs = r.json()["detail"]
    assert any(e["loc"] == loc and text in e["msg"] for e in errs), errs
    assert server.fake.trial is None


def test_nan_weights_are_422(server: Server) -> None:
    r = server.client.post("/api/trials", content='{"weights": [1, NaN, 3, 5]}',
                           headers={**server.headers(), "content-type": "application/json"})
    assert r.status_code == 422
    assert r.json()["detail"][0]["loc"] == ["body", "weights"]
    assert "finite" in r.json()["detail"][0]["msg"]


def test_trial_list_filters_and_pagination(server: Server) -> None:
    h = server.headers()
    sid = server.client.post("/api/subjects", json={"code": "S001"}, headers=h).json()["id"]
    sess = server.client.post("/api/sessions", json={"subject_id": sid}, headers=h).json()["id"]
    first = start(server, h, weights=[1, 5, 3, 5], session_id=sess)["id"]
    server.advance(13.0)  # converges
    second = start(server, h, weights=[3, 5, 1, 1])["id"]
    server.client.post(f"/api/trials/{second}/stop", headers=h)
    third = start(server, h, weights=[1, 1, 5, 5], subject_id=sid)["id"]

    def ids(q: str) -> list[int]:
        r = server.client.get(f"/api/trials{q}", headers=h)
        assert r.status_code == 200, r.text
        return [t["id"] for t in r.json()["items"]]

    assert ids("") == [third, second, first]
    assert ids("?status=converged") == [first]
    assert ids("?converged=false") == [third, second]
    assert ids(f"?subject_id={sid}") == [third, first]  # the session's subject is inherited
    assert ids(f"?session_id={sess}") == [first]
    assert ids("?limit=1&offset=1") == [second]
    assert ids("?since=2000-01-01T00:00:00Z") == [third, second, first]
    assert ids("?until=2000-01-01T00:00:00Z") == []
    assert server.client.get("/api/trials?status=bogus", headers=h).status_code == 422
    assert server.client.get(f"/api/sessions/{sess}", headers=h).json()["trial_ids"] == [first]


def test_restart_marks_running_trials_interrupted_and_keeps_chunks(make_server) -> None:
    clock = VirtualClock()
    with make_server(fake=FakeRtClient(clock=clock), clock=clock) as srv:
        h = srv.headers()
        tid = start(srv, h)["id"]
        srv.advance(3.0)
        stored = srv.client.get(f"/api/trials/{tid}", headers=h).json()["n_samples"]
        assert stored == 6000
        # the server goes away while the trial runs (the injected RT is not shut down with it)
    with make_server() as srv2:
        h = srv2.headers()
        t = srv2.client.get(f"/api/trials/{tid}", headers=h).json()
        assert t["status"] == "interrupted" and t["fault"]
        assert t["n_samples"] == 6000
        rows = srv2.client.get(f"/api/trials/{tid}/samples", headers=h).text.strip().splitlines()
        assert len(rows) - 1 == 6000
        events = srv2.client.get("/api/audit?action=trial.interrupted", headers=h).json()["items"]
        assert events[0]["details"]["trial_ids"] == [tid]


def test_rt_death_aborts_the_trial_and_reports_the_fault(server: Server) -> None:
    h = server.headers()
    tid = start(server, h)["id"]
    server.advance(1.0)
    server.fake.kill(-9)
    server.live.pump_once()
    t = server.client.get(f"/api/trials/{tid}", headers=h).json()
    assert t["status"] == "aborted" and "-9" in t["fault"]
    st = server.client.get("/api/status", headers=h).json()
    assert st["rt"]["alive"] is False and "-9" in st["fault"]
    r = server.client.post("/api/trials", json={"weights": [1, 5, 3, 5]}, headers=h)
    assert r.status_code == 503


def test_lost_ring_rows_are_counted_on_the_trial(make_server) -> None:
    clock = VirtualClock()
    with make_server(fake=FakeRtClient(clock=clock, capacity=4000), clock=clock) as srv:
        h = srv.headers()
        tid = start(srv, h, weights=[1, 5, 3, 5], stop_on_convergence=False)["id"]
        clock.advance(3.0)  # 6000 rows into a 4000-row ring before the recorder reads
        srv.live.pump_once()
        srv.advance(0.5)
        t = srv.client.get(f"/api/trials/{tid}", headers=h).json()
        assert t["lost_samples"] == 2000
        assert t["n_samples"] == 5000


def test_status_reports_rig_timing_trial_and_display(server: Server) -> None:
    h = server.headers()
    tid = start(server, h)["id"]
    server.advance(1.0)
    assert server.client.post("/api/display", json={"message": "Get ready"}, headers=h).status_code == 200
    server.advance(0.5)
    st = server.client.get("/api/status", headers=h).json()
    assert st["rig"] == "fake" and st["simulated"] is True
    assert st["rt"]["alive"] is True and st["rt"]["timing"]["lateness_p99_us"] == 80.0
    assert st["trial"]["id"] == tid and st["trial"]["status"] == "running"
    assert st["display_message"] == "Get ready"
    assert st["viser"] == {"enabled": False, "port": None, "url": None}
    assert st["estop"] is False


def test_subjects_create_search_get_update(server: Server) -> None:
    h = server.headers()
    a = server.client.post("/api/subjects", json={"code": "s001", "sex": "female", "birth_year": 1980,
                                                  "height_cm": 170, "mass_kg": 65, "handedness": "right"}, headers=h)
    assert a.status_code == 201 and a.json()["code"] == "S001"
    server.client.post("/api/subjects", json={"code": "P-2024_7"}, headers=h)
    assert server.client.post("/api/subjects", json={"code": "S001"}, headers=h).status_code == 409
    r = server.client.post("/api/subjects", json={"code": "JohnSmith"}, headers=h)
    assert r.status_code == 422 and "pseudonymous" in r.json()["detail"][0]["msg"]
    assert server.client.post("/api/subjects", json={"code": "S9", "height_cm": 400}, headers=h).status_code == 422
    found = server.client.get("/api/subjects?q=001", headers=h).json()
    assert [s["code"] for s in found["items"]] == ["S001"] and found["total"] == 1
    assert server.client.get("/api/subjects?q=_", headers=h).json()["total"] == 1  # '_' is literal
    sid = a.json()["id"]
    up = server.client.patch(f"/api/subjects/{sid}", json={"notes": "left shoulder", "mass_kg": 66}, headers=h)
    assert up.json()["notes"] == "left shoulder" and up.json()["mass_kg"] == 66 and up.json()["height_cm"] == 170
    assert server.client.get(f"/api/subjects/{sid}", headers=h).json()["code"] == "S001"


def test_sessions_and_calibrations(server: Server) -> None:
    h = server.headers()
    sid = server.client.post("/api/subjects", json={"code": "S001"}, headers=h).json()["id"]
    assert server.client.post("/api/sessions", json={"subject_id": 99}, headers=h).json()["detail"][0]["loc"] == \
        ["body", "subject_id"]
    s = server.client.post("/api/sessions", json={"subject_id": sid, "notes": "visit 1"}, headers=h).json()
    assert s["started_by"] == 1 and s["trial_ids"] == []
    assert server.client.get(f"/api/sessions?subject_id={sid}", headers=h).json()["total"] == 1
    rest = dict.fromkeys(MUSCLES, 1e-5)
    bad = server.client.post(f"/api/sessions/{s['id']}/calibrations", json={"rest_v": rest, "mvc_v": rest}, headers=h)
    assert bad.status_code == 422 and "above rest" in bad.text
    ok = server.client.post(f"/api/sessions/{s['id']}/calibrations",
                            json={"rest_v": rest, "mvc_v": dict.fromkeys(MUSCLES, 2e-4)}, headers=h)
    assert ok.status_code == 201
    assert len(server.client.get(f"/api/sessions/{s['id']}/calibrations", headers=h).json()) == 1
    other = server.client.post("/api/subjects", json={"code": "S002"}, headers=h).json()["id"]
    r = server.client.post("/api/trials", json={"weights": [1, 5, 3, 5], "subject_id": other, "session_id": s["id"]},
                           headers=h)
    assert r.status_code == 422 and r.json()["detail"][0]["loc"] == ["body", "session_id"]


def test_mvc_units_need_a_calibration_and_rescale_the_gain(server: Server) -> None:
    h = server.headers()
    r = server.client.post("/api/trials", json={"weights": [1, 5, 3, 5], "objective_units": "mvc"}, headers=h)
    assert r.status_code == 422 and r.json()["detail"][0]["loc"][-1] == "objective_units"
    sid = server.client.post("/api/subjects", json={"code": "S-MVC-1"}, headers=h).json()["id"]
    sess = server.client.post("/api/sessions", json={"subject_id": sid}, headers=h).json()["id"]
    rest = {m: 1e-5 for m in MUSCLES}
    mvc = {m: 1e-5 + span for m, span in zip(MUSCLES, (1e-3, 2e-3, 1e-3, 2e-3), strict=True)}
    r = server.client.post(f"/api/sessions/{sess}/calibrations", json={"rest_v": rest, "mvc_v": mvc}, headers=h)
    assert r.status_code in (200, 201), r.text
    body = start(server, h, weights=[1, 5, 3, 5], session_id=sess, objective_units="mvc")
    cmd = [c for c in server.fake.commands if c.get("type") == "start_trial"][-1]["config"]
    # k_mvc = k_volts · Σ w (mvc − rest) / Σ w = 1000 · (1·1 + 5·2 + 3·1 + 5·2) mV / 14
    assert cmd["esc"]["k"] == pytest.approx(1000 * 24e-3 / 14)
    assert cmd["objective_units"] == "mvc"
    assert cmd["normalization"]["mvc_v"] == pytest.approx([mvc[m] for m in MUSCLES])
    assert body["status"] == "running"
