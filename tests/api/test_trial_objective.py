"""REST: the trial body's objective and its settings reach the RT process; 422 naming the field;
GET /api/objectives lists the registry with bounds and declared outputs; the trial record names
its objective, its settings (defaults filled in) and, once ended, its extra outputs by name."""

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
    # located at the field the message names, so a form shows it there
    assert any(e["loc"] == ["body", *text.split(":")[0].split(".")] for e in errs), errs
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


def test_the_trial_record_names_its_objective_and_outputs(server: Server) -> None:
    h = server.headers()
    server.fake.extra_result = {"objective_outputs": {"cocontraction": 2.5e-4}}
    r = server.client.post("/api/trials", json={"weights": [1, 5, 3, 5], "objective": "cocontraction"},
                           headers=h)
    assert r.status_code in (200, 201), r.text
    body = r.json()
    assert body["objective"] == "cocontraction"
    assert body["objective_params"] == {"lambda": 1.0}  # the default, filled in
    assert body["objective_outputs"] is None  # not before the end
    assert server.fake.trial is not None and server.fake.trial["config"]["objective_params"] == {"lambda": 1.0}
    tid = body["id"]
    assert server.client.post(f"/api/trials/{tid}/stop", headers=h).status_code in (200, 202)
    server.advance(0.5)
    got = server.client.get(f"/api/trials/{tid}", headers=h).json()
    assert got["status"] == "stopped"
    assert got["objective_outputs"] == {"cocontraction": 2.5e-4}
    # a trial of the paper's objective: no settings, no extra outputs
    server.fake.extra_result = {}
    r = server.client.post("/api/trials", json={"weights": [1, 5, 3, 5]}, headers=h)
    assert r.status_code in (200, 201), r.text
    assert (r.json()["objective"], r.json()["objective_params"], r.json()["objective_outputs"]) == ("weighted", {}, None)
