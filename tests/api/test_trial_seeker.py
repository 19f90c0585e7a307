"""REST: the trial body's seeker and its settings; 422 naming the field; the verdict in the detail."""

from __future__ import annotations

import pytest

from tests.api.conftest import Server


@pytest.mark.parametrize(("body", "loc", "text"), [
    ({"weights": [1, 5, 3, 5], "seeker": "newton-magic"}, ["body", "seeker"], "unknown seeker"),
    ({"weights": [1, 5, 3, 5], "seeker_params": {"probe_max_deg": 90}}, ["body"], "seeker_params.probe_max_deg"),
    ({"weights": [1, 5, 3, 5], "seeker_params": {"bogus": 1}}, ["body"], "seeker_params.bogus"),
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
