"""REST: the trial body's objective and its settings reach the RT process; 422 naming the field;
GET /api/objectives lists the registry with bounds and declared outputs."""

from __future__ import annotations

import pytest

from tests.api.conftest import Server


@pytest.mark.parametrize(("body", "text"), [
    ({"weights": [1, 5, 3, 5], "objective": "heart-rate"}, "objective: unknown objective 'heart-rate'"),
    ({"weights": [1, 5, 3, 5], "objective": "cocontraction", "objective_params": {"lambda": 11}},
     "objective_params.lambda: 11.0 out of range; accepted: a number in [0, 10]"),
    ({"weights": [1, 5, 3, 5], "objective_params": {"lambda": 1}}, "objective_params.lambda: unknown setting"),
])
def test_bad_objective_is_422_naming_the_field(server: Server, body: dict, text: str) -> None:
    r = server.client.post("/api/trials", json=body, headers=server.headers())
    assert r.status_code == 422, r.text
    errs = r.json()["detail"]
    assert any(text in e["msg"] for e in errs), errs
    assert server.fake.trial is None


def test_the_objective_reaches_the_rt_process(server: Server) -> None:
    r = server.client.post("/api/trials", json={"weights": [1, 5, 3, 5], "objective": "cocontraction",
                                                "objective_params": {"lambda": 2.5}}, headers=server.headers())
    assert r.status_code in (200, 201), r.text
    tr = server.fake.trial
    assert tr is not None and tr["config"]["objective"] == "cocontraction"
    assert tr["config"]["objective_params"] == {"lambda": 2.5}


def test_objectives_are_listed_with_bounds_and_outputs(server: Server) -> None:
    r = server.client.get("/api/objectives", headers=server.headers())
    assert r.status_code == 200, r.text
    body = r.json()
    assert body["default"] == "weighted"
    by_name = {o["name"]: o for o in body["objectives"]}
    assert set(by_name) == {"weighted", "cocontraction"}
    assert by_name["cocontraction"]["params"][0] | {"description": ""} == {
        "name": "lambda", "default": 1.0, "min": 0.0, "max": 10.0, "unit": "", "description": ""}
    assert [o["name"] for o in by_name["cocontraction"]["outputs"]] == ["J", "J_f", "cocontraction"]
