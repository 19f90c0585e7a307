"""The calibration workflow over REST on the fake RT (virtual clock): guided phases, rest and MVC
from the activation envelopes, storage per session, a clear result without an effort hook; and
the %MVC objective's gain rescaling (a fact about gradients, not about the code)."""

from __future__ import annotations

from collections.abc import Iterator
from typing import Any

import numpy as np
import pytest

from core.constants import MUSCLES
from tests.api.conftest import VirtualClock
from tests.api.test_protocol_runs import EffortFake, StudyServer, start_run, study_server
from tests.api.test_protocol_runs import study as study  # noqa: F401 - the fixture

PARAMS = {"rest_s": 2, "repetitions": 2, "contraction_s": 2, "rest_between_s": 3, "window_s": 0.5}


def expected_mvc(ch: int, contraction_s: float, window_s: float) -> float:
    """Max window_s moving average of rest + span·(1 − e^(−t/τ)) over 0 ≤ t < contraction_s: the
    last window, rest + span·(1 − (τ/W)(e^(−(C−W)/τ) − e^(−C/τ)))."""
    tau, c, w = EffortFake.TAU_S, contraction_s, window_s
    rest, span = EffortFake.REST_V[ch], EffortFake.MVC_V[ch] - EffortFake.REST_V[ch]
    return float(rest + span * (1 - tau / w * (np.exp(-(c - w) / tau) - np.exp(-c / tau))))


@pytest.fixture
def effort_study(db_url: str) -> Iterator[StudyServer]:
    clock = VirtualClock()
    with study_server(db_url, fake=EffortFake(clock=clock), clock=clock) as srv:
        yield srv


def _effort(srv: StudyServer) -> tuple[int, int, float] | None:
    assert isinstance(srv.fake, EffortFake)
    return srv.fake.effort


def _session(srv: StudyServer, h: dict[str, str], code: str = "S010") -> int:
    sid = srv.subject(h, code)
    r = srv.client.post("/api/sessions", json={"subject_id": sid}, headers=h)
    assert r.status_code == 201
    return int(r.json()["id"])


def _capture(srv: StudyServer, h: dict[str, str], session_id: int, **params: Any) -> dict[str, Any]:
    r = srv.client.post(f"/api/sessions/{session_id}/calibration", json=params or PARAMS, headers=h)
    assert r.status_code == 202, r.text
    return dict(r.json())


def _done(srv: StudyServer, h: dict[str, str], session_id: int) -> bool:
    cap = srv.client.get(f"/api/sessions/{session_id}/calibration", headers=h).json()["capture"]
    return cap is not None and cap["status"] != "running"


def test_capture_measures_rest_and_mvc_per_muscle_and_stores_them(effort_study: StudyServer) -> None:
    srv = effort_study
    h = srv.headers()
    sess = _session(srv, h)
    first = _capture(srv, h, sess)
    assert first["capture"]["status"] == "running" and first["rest_v"] is None
    run_id = first["capture"]["run_id"]
    srv.drive_until(lambda: _done(srv, h, sess), max_s=120)
    cal = srv.client.get(f"/api/sessions/{sess}/calibration", headers=h).json()
    cap = cal["capture"]
    assert cap["status"] == "completed" and cap["error"] is None, cap
    # rest = mean envelope while relaxed; MVC = max 0.5 s moving average of a 2 s effort whose
    # envelope rises with tau = 0.1 s
    for i, m in enumerate(MUSCLES):
        assert cal["rest_v"][m] == pytest.approx(EffortFake.REST_V[i], rel=1e-9)
        assert cal["mvc_v"][m] == pytest.approx(expected_mvc(i, 2.0, 0.5), rel=1e-6)
        assert len(cap["result"]["repetitions_mvc_v"][m]) == 2
    assert cap["result"]["rest_samples"] == pytest.approx(2 * 2000, abs=2)
    # stored per session in the calibrations table, as the server's own route lists them
    stored = srv.client.get(f"/api/sessions/{sess}/calibrations", headers=h).json()
    assert len(stored) == 1 and stored[0]["id"] == cal["calibration_id"] == cap["calibration_id"]
    assert stored[0]["mvc_v"] == cal["mvc_v"] and stored[0]["rest_v"] == cal["rest_v"]
    # guided: Relax, then per muscle 2 x push with counted-down rests between, then clear
    msgs = srv.displays()
    assert msgs[0] == "Relax"
    pushes = [m for m in msgs if m and m.startswith("Push:")]
    assert pushes == [p for p in ("Push: Lateral deltoid — maximal effort",
                                  "Push: Anterior deltoid — maximal effort",
                                  "Push: Biceps brachii — maximal effort",
                                  "Push: Pectoralis major — maximal effort") for _ in range(2)]
    assert msgs.count("Rest 0:03") == 7 and msgs.count("Rest 0:01") == 7 and msgs[-1] is None
    efforts = [c for c in srv.fake.commands if c.get("type") == "subject"]
    assert [c["muscle"] for c in efforts if c["muscle"]] == [m for m in MUSCLES for _ in range(2)]
    assert efforts[-1]["muscle"] is None and _effort(srv) is None  # released at the end
    run = srv.get_run(run_id, h)
    assert run["source"] == "calibration" and run["status"] == "completed"
    assert run["steps"][0]["kind"] == "calibration" and run["steps"][0]["status"] == "completed"


def test_calibration_step_of_a_protocol_stores_the_session_calibration(effort_study: StudyServer) -> None:
    import yaml

    srv = effort_study
    h = srv.headers()
    doc = {"name": "cal-only", "steps": [{"calibration": {"rest_s": 1, "repetitions": 1, "contraction_s": 1,
                                                          "rest_between_s": 0}}]}
    run = start_run(srv, h, protocol_yaml=yaml.safe_dump(doc), subject_id=srv.subject(h))
    srv.drive_until(lambda: srv.get_run(run["id"], h)["status"] == "completed", max_s=30)
    step = srv.get_run(run["id"], h)["steps"][0]
    assert step["status"] == "completed" and step["result"]["calibration_id"] is not None
    cal = srv.client.get(f"/api/sessions/{run['session_id']}/calibration", headers=h).json()
    assert cal["calibration_id"] == step["result"]["calibration_id"]
    # a 1 s effort: the last 0.5 s window still holds part of the rise (0.13 % below the plateau)
    assert cal["mvc_v"]["pectoralis_major"] == pytest.approx(expected_mvc(3, 1.0, 0.5), rel=1e-5)
    assert cal["mvc_v"]["pectoralis_major"] < EffortFake.MVC_V[3] * (1 - 1e-3)


def test_without_an_effort_hook_the_capture_says_so_and_stores_no_mvc(study: StudyServer) -> None:
    h = study.headers()
    sess = _session(study, h)
    _capture(study, h, sess)
    t = study.drive_until(lambda: _done(study, h, sess), max_s=60)
    assert t <= PARAMS["rest_s"] + 0.5  # only the rest baseline: no pretend contractions
    cal = study.client.get(f"/api/sessions/{sess}/calibration", headers=h).json()
    cap = cal["capture"]
    assert cap["status"] == "incomplete"
    assert "MVC capture needs the subject to contract; simulated subject has no effort hook" in cap["error"]
    assert cap["result"]["mvc_v"] is None and set(cap["result"]["rest_v"]) == set(MUSCLES)
    assert cal["rest_v"] is None and cal["mvc_v"] is None and cal["calibration_id"] is None
    assert study.client.get(f"/api/sessions/{sess}/calibrations", headers=h).json() == []
    assert not [m for m in study.displays() if m and m.startswith("Push")]


def test_a_muscle_that_never_contracts_makes_the_capture_incomplete(db_url: str) -> None:
    clock = VirtualClock()
    with study_server(db_url, fake=EffortFake(clock=clock, dead=(2,)), clock=clock) as srv:
        h = srv.headers()
        sess = _session(srv, h)
        _capture(srv, h, sess, rest_s=1, repetitions=1, contraction_s=1, rest_between_s=1)
        srv.drive_until(lambda: _done(srv, h, sess), max_s=60)
        cap = srv.client.get(f"/api/sessions/{sess}/calibration", headers=h).json()["capture"]
        assert cap["status"] == "incomplete" and "biceps_brachii" in cap["error"]
        assert "lateral_deltoid" not in cap["error"]
        assert srv.client.get(f"/api/sessions/{sess}/calibrations", headers=h).json() == []


def test_capture_input_roles_and_ids(effort_study: StudyServer) -> None:
    srv = effort_study
    h = srv.headers()
    obs = srv.add_user("screen", "observer")
    sess = _session(srv, h)
    r = srv.client.post(f"/api/sessions/{sess}/calibration", json={"contraction_s": 0.5}, headers=h)
    assert r.status_code == 422 and r.json()["detail"][0]["loc"] == ["body", "contraction_s"]
    r = srv.client.post(f"/api/sessions/{sess}/calibration", json={"reps": 3}, headers=h)
    assert r.status_code == 422 and r.json()["detail"][0]["loc"] == ["body", "reps"]
    assert srv.client.post(f"/api/sessions/{sess}/calibration", headers=obs).status_code == 403
    assert srv.client.get(f"/api/sessions/{sess}/calibration", headers=obs).status_code == 200
    r = srv.client.post("/api/sessions/9999/calibration", headers=h)
    assert r.status_code == 404 and "9999" in r.json()["detail"]
    assert srv.client.get("/api/sessions/9999/calibration", headers=h).status_code == 404
    # no body: the defaults (the paper's 3 x 4 s with 30 s rests); one capture at a time
    r = srv.client.post(f"/api/sessions/{sess}/calibration", headers=h)
    assert r.status_code == 202 and r.json()["capture"]["params"]["repetitions"] == 3
    assert srv.client.post(f"/api/sessions/{sess}/calibration", headers=h).status_code == 409


def test_aborting_a_capture_releases_the_effort(effort_study: StudyServer) -> None:
    srv = effort_study
    h = srv.headers()
    sess = _session(srv, h)
    run_id = _capture(srv, h, sess)["capture"]["run_id"]
    srv.drive(2.5)  # into the first contraction
    assert _effort(srv) is not None
    assert srv.client.post(f"/api/protocol-runs/{run_id}/abort", headers=h).status_code == 200
    assert _effort(srv) is None
    cap = srv.client.get(f"/api/sessions/{sess}/calibration", headers=h).json()["capture"]
    assert cap["status"] == "aborted" and cap["error"] == "aborted by admin"


# ---------------------------------------------------------------------------------- units
def test_mvc_gain_keeps_the_gradient_seen_by_the_esc() -> None:
    """J_mvc = Σ w (env − r)/(M − r). With one span S for every channel, dJ_mvc/dθ = dJ_volts/dθ / S,
    so k_mvc = k·S gives the same dθ̂/dt = k·ξ (ξ ∝ gradient)."""
    from backend.protocols.engine import esc_gain_for_mvc

    rng = np.random.default_rng(1)
    w = np.array([1.0, 5.0, 3.0, 5.0])
    rest = rng.uniform(1e-5, 5e-5, 4)
    span = 3e-4
    mvc = rest + span
    shape = rng.uniform(0.2, 1.0, 4)

    def env(theta: float) -> np.ndarray:
        return rest + span * shape * (1 + np.cos(theta - 0.6)) / 2

    def j_volts(th: float) -> float:
        return float(w @ env(th))

    def j_mvc(th: float) -> float:
        return float(w @ ((env(th) - rest) / (mvc - rest)))

    th, d = 0.2, 1e-6
    g_v = (j_volts(th + d) - j_volts(th - d)) / (2 * d)
    g_m = (j_mvc(th + d) - j_mvc(th - d)) / (2 * d)
    k = 1000.0
    k_mvc = esc_gain_for_mvc(k, w, rest, mvc)
    assert k_mvc * g_m == pytest.approx(k * g_v, rel=1e-6)
    # unequal spans: the W_m-weighted mean span
    mvc2 = rest + np.array([1e-4, 2e-4, 3e-4, 4e-4])
    assert esc_gain_for_mvc(k, w, rest, mvc2) == pytest.approx(k * (1e-4 + 10e-4 + 9e-4 + 20e-4) / 14)
    with pytest.raises(ValueError, match="mvc_v must be above rest_v"):
        esc_gain_for_mvc(k, w, rest, rest)
    with pytest.raises(ValueError, match="weights"):
        esc_gain_for_mvc(k, [0, 0, 0, 0], rest, mvc)


def test_mvc_trial_payload_carries_the_normalisation_in_muscle_order() -> None:
    from backend.protocols.engine import mvc_trial_payload

    rest = {m: 1e-5 * (i + 1) for i, m in enumerate(MUSCLES)}
    mvc = {m: 1e-4 * (i + 1) for i, m in enumerate(reversed(MUSCLES))}
    out = mvc_trial_payload({"trial_id": 3, "weights": [1, 5, 3, 5], "esc": {"k": 1000.0}}, rest, mvc)
    assert out["normalization"]["rest_v"] == [rest[m] for m in MUSCLES]
    assert out["normalization"]["mvc_v"] == [mvc[m] for m in MUSCLES]
    assert out["objective_units"] == "mvc" and out["trial_id"] == 3
    spans = np.array(out["normalization"]["mvc_v"]) - np.array(out["normalization"]["rest_v"])
    assert out["esc"]["k"] == pytest.approx(1000.0 * float(np.array([1, 5, 3, 5]) @ spans) / 14)
