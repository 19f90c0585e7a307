"""REST: the trial body's seeker and its settings; 422 naming the field; the verdict in the detail."""

from __future__ import annotations

import pytest

from tests.api.conftest import Server


@pytest.mark.parametrize(("body", "loc", "text"), [
    ({"weights": [1, 5, 3, 5], "seeker": "newton-magic"}, ["body", "seeker"], "unknown seeker"),
    # a whole-body check's error is located at the setting it names (backend/api/errors.py)
    ({"weights": [1, 5, 3, 5], "seeker_params": {"probe_max_deg": 90}}, ["body", "seeker_params", "probe_max_deg"],
     "seeker_params.probe_max_deg"),
    ({"weights": [1, 5, 3, 5], "seeker_params": {"bogus": 1}}, ["body", "seeker_params", "bogus"], "seeker_params.bogus"),
])
def test_bad_seeker_is_422_naming_the_field(server: Server, body: dict, loc: list, text: str) -> None:
    r = server.client.post("/api/trials", json=body, headers=server.headers())
    assert r.status_code == 422, r.text
    errs = r.json()["detail"]
    assert any(e["loc"] == loc and text in e["msg"] for e in errs), errs
    assert server.fake.trial is None


def test_the_seeker_reaches_the_rt_process(server: Server) -> None:
    r = server.client.post("/api/trials", json={"weights": [1, 5, 3, 5], "seeker": "classic"},
                           headers=server.headers())
    assert r.status_code in (200, 201), r.text
    tr = server.fake.trial
    assert tr is not None and tr["config"]["seeker"] == "classic" and tr["config"]["seeker_params"] == {}
    assert server.client.get(f"/api/trials/{r.json()['id']}", headers=server.headers()).json()["seeker"] == "classic"


def test_the_verdict_is_stored_with_the_trial_and_exported(server: Server) -> None:
    fake = server.fake
    evidence = {"significant": False, "p_value": 0.6, "gain_pct": 0.2, "gain_ci_pct": [-1.0, 1.4],
                "ci_deg": None, "travel_deg": 0.0, "verdict": "converged_not_significant",
                "label": "criterion met without significant evidence"}
    emit = fake._event

    def with_evidence(kind: str, **kw: object) -> None:  # the tick's trial_ended carries these
        if kind == "trial_ended":
            kw["result"] = {**kw["result"], "seeker": "classic", "evidence": evidence}  # type: ignore[dict-item]
        emit(kind, **kw)

    fake._event = with_evidence  # type: ignore[method-assign]
    h = server.headers()
    tid = server.client.post("/api/trials", json={"weights": [1, 5, 3, 5], "seeker": "classic"}, headers=h).json()["id"]
    server.advance(1.0)
    assert server.client.post(f"/api/trials/{tid}/stop", headers=h).status_code == 200
    detail = server.client.get(f"/api/trials/{tid}", headers=h).json()
    assert detail["seeker"] == "classic" and detail["evidence"] == evidence
    exported = server.client.get(f"/api/trials/{tid}/samples?format=json&step=100", headers=h).json()
    assert exported["evidence"]["label"] == "criterion met without significant evidence"
