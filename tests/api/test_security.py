"""Security and bad input across the whole API, enumerated from the OpenAPI document so a new
route cannot slip through: 401 without a token, 403 for observers on state-changing routes,
every state-changing route audited, 404 for unknown ids, 413 for oversized bodies."""

from __future__ import annotations

import re
from typing import Any

from fastapi.routing import APIRoute

from tests.api.conftest import ADMIN_PASSWORD, Server

PUBLIC = {("GET", "/api/health"), ("POST", "/api/auth/token")}
STATE_CHANGING = {"POST", "PUT", "PATCH", "DELETE"}
#: POST routes that change nothing (so nothing to audit); they still need a controlling role.
CHANGES_NOTHING = {("POST", "/api/protocols/validate")}
MUSCLE_V = {"lateral_deltoid": 1e-5, "anterior_deltoid": 1e-5, "biceps_brachii": 1e-5, "pectoralis_major": 1e-5}
MVC_V = {k: 1e-3 for k in MUSCLE_V}


def operations(app: Any) -> set[tuple[str, str]]:
    spec = app.openapi()
    return {(m.upper(), p) for p, item in spec["paths"].items() for m in item
            if m.upper() in {"GET", "POST", "PUT", "PATCH", "DELETE"}}


def concrete(path: str, value: int = 1) -> str:
    return re.sub(r"\{[^}]+\}", str(value), path)


def test_every_route_is_in_the_openapi_document(server: Server) -> None:
    ops = operations(server.app)
    for route in server.app.routes:
        if isinstance(route, APIRoute):
            for m in (route.methods or set()) - {"HEAD", "OPTIONS"}:
                assert (m, route.path) in ops, f"{m} {route.path} hidden from the OpenAPI document"
    assert len(ops) >= 30


def test_every_route_but_health_and_login_needs_a_token(server: Server) -> None:
    checked = 0
    for method, path in sorted(operations(server.app) - PUBLIC):
        r = server.client.request(method, concrete(path), json={} if method in STATE_CHANGING else None)
        assert r.status_code == 401, f"{method} {path} -> {r.status_code} without a token"
        assert r.headers.get("www-authenticate") == "Bearer"
        checked += 1
    assert checked >= 30
    assert server.client.get("/api/health").json() == {"status": "ok"}


def test_observers_get_403_on_every_state_changing_route(server: Server) -> None:
    obs = server.add_user("screen", "observer")
    ops = sorted((m, p) for m, p in operations(server.app) - PUBLIC if m in STATE_CHANGING)
    assert len(ops) >= 15
    for method, path in ops:
        r = server.client.request(method, concrete(path), json={}, headers=obs)
        assert r.status_code == 403, f"{method} {path} -> {r.status_code} for an observer"
    assert server.client.get("/api/status", headers=obs).status_code == 200
    assert server.client.get("/api/trials", headers=obs).status_code == 200
    assert server.client.get("/api/audit", headers=obs).status_code == 403
    assert server.client.get("/api/users", headers=obs).status_code == 403


def test_observer_api_token_is_read_only_too(server: Server) -> None:
    server.add_user("screen", "observer")
    tok = server.client.post("/api/tokens", json={"name": "display", "user_id": 2},
                             headers=server.headers()).json()["token"]
    h = {"Authorization": f"Bearer {tok}"}
    assert server.client.post("/api/estop", json={}, headers=h).status_code == 403
    assert server.client.post("/api/trials", json={"weights": [1, 5, 3, 5]}, headers=h).status_code == 403


# (method, path template, concrete path, json body, form, expected audit action), in order
AUDITED: list[tuple[str, str, str, Any, Any, str]] = [
    ("POST", "/api/auth/token", "/api/auth/token", None, {"username": "admin", "password": ADMIN_PASSWORD}, "auth.login"),
    ("POST", "/api/users", "/api/users", {"username": "thera", "password": "password-1234"}, None, "user.create"),
    ("PATCH", "/api/users/{user_id}", "/api/users/2", {"role": "observer"}, None, "user.update"),
    ("POST", "/api/tokens", "/api/tokens", {"name": "t"}, None, "token.create"),
    ("DELETE", "/api/tokens/{token_id}", "/api/tokens/1", None, None, "token.revoke"),
    ("POST", "/api/display/link", "/api/display/link", {}, None, "token.create"),
    ("POST", "/api/subjects", "/api/subjects", {"code": "S001"}, None, "subject.create"),
    ("PATCH", "/api/subjects/{subject_id}", "/api/subjects/1", {"notes": "n"}, None, "subject.update"),
    ("POST", "/api/sessions", "/api/sessions", {"subject_id": 1}, None, "session.create"),
    ("PATCH", "/api/sessions/{session_id}", "/api/sessions/1", {"notes": "n"}, None, "session.update"),
    ("POST", "/api/sessions/{session_id}/calibrations", "/api/sessions/1/calibrations",
     {"rest_v": MUSCLE_V, "mvc_v": MVC_V}, None, "calibration.create"),
    ("POST", "/api/trials", "/api/trials", {"weights": [1, 5, 3, 5], "session_id": 1}, None, "trial.start"),
    ("PUT", "/api/trials/{trial_id}/weights", "/api/trials/1/weights", {"weights": [3, 5, 1, 1]}, None, "trial.weights"),
    ("POST", "/api/trials/{trial_id}/stop", "/api/trials/1/stop", None, None, "trial.stop"),
    ("POST", "/api/protocol-runs", "/api/protocol-runs", {"protocol": "paper-2021", "session_id": 1}, None,
     "protocol_run.start"),
    ("POST", "/api/protocol-runs/{run_id}/pause", "/api/protocol-runs/1/pause", None, None, "protocol_run.pause"),
    ("POST", "/api/protocol-runs/{run_id}/resume", "/api/protocol-runs/1/resume", None, None, "protocol_run.resume"),
    ("POST", "/api/protocol-runs/{run_id}/abort", "/api/protocol-runs/1/abort", None, None, "protocol_run.abort"),
    ("POST", "/api/sessions/{session_id}/calibration", "/api/sessions/1/calibration", None, None,
     "calibration.capture"),
    ("POST", "/api/display", "/api/display", {"message": "Rest"}, None, "display"),
    ("POST", "/api/estop", "/api/estop", {}, None, "estop"),
    ("POST", "/api/estop/reset", "/api/estop/reset", None, None, "estop.reset"),
    ("DELETE", "/api/users/{user_id}", "/api/users/2", None, None, "user.delete"),
]


def test_every_state_changing_route_is_audited(server: Server) -> None:
    state_changing = {(m, p) for m, p in operations(server.app) if m in STATE_CHANGING} - CHANGES_NOTHING
    assert {(m, p) for m, p, *_ in AUDITED} == state_changing, "add new routes to AUDITED"
    h = server.headers()
    for method, _tpl, path, body, form, action in AUDITED:
        r = server.client.request(method, path, json=body, data=form, headers=h)
        assert 200 <= r.status_code < 300, f"{method} {path}: {r.status_code} {r.text}"
        server.live.pump_once()  # the e-stop's audit entry is stored by the pump, after delivery
        items = server.client.get("/api/audit?limit=5", headers=h).json()["items"]
        # the newest entry by a person (the RT's own consequences, e.g. rt.estop, may follow)
        last = next(e for e in items if e["username"] not in ("rt", "server"))
        assert last["action"] == action, f"{method} {path} audited as {last['action']}"
        assert last["username"] == "admin"
        assert "password" not in str(last["details"]).replace("'password': 'changed'", "")


UNKNOWN_ID_BODIES: dict[tuple[str, str], Any] = {
    ("PATCH", "/api/users/{user_id}"): {"role": "observer"},
    ("PATCH", "/api/subjects/{subject_id}"): {"notes": "x"},
    ("PATCH", "/api/sessions/{session_id}"): {"notes": "x"},
    ("POST", "/api/sessions/{session_id}/calibrations"): {"rest_v": MUSCLE_V, "mvc_v": MVC_V},
    ("PUT", "/api/trials/{trial_id}/weights"): {"weights": [1, 1, 1, 1]},
}


def test_unknown_ids_are_404(server: Server) -> None:
    h = server.headers()
    templated = sorted(op for op in operations(server.app) if "{" in op[1])
    assert len(templated) >= 12
    for method, path in templated:
        r = server.client.request(method, concrete(path, 9999), json=UNKNOWN_ID_BODIES.get((method, path)),
                                  headers=h)
        assert r.status_code == 404, f"{method} {path} -> {r.status_code} {r.text}"
        assert "9999" in r.json()["detail"]


def test_oversized_bodies_are_refused_before_parsing(make_server) -> None:
    with make_server(max_body_bytes=2048) as srv:
        h = srv.headers()
        big = '{"code": "S001", "notes": "' + "x" * 3000 + '"}'
        r = srv.client.post("/api/subjects", content=big, headers={**h, "content-type": "application/json"})
        assert r.status_code == 413
        assert "2048" in r.json()["detail"]

        def chunks():
            for _ in range(10):
                yield b"x" * 500

        r = srv.client.post("/api/subjects", content=chunks(), headers={**h, "content-type": "application/json"})
        assert r.status_code == 413
        ok = srv.client.post("/api/subjects", json={"code": "S002", "notes": "x" * 100}, headers=h)
        assert ok.status_code == 201
        # before auth too: an anonymous client cannot make the server read a huge body
        assert srv.client.post("/api/trials", content=big, headers={"content-type": "application/json"}).status_code == 413


def test_malformed_json_is_422(server: Server) -> None:
    r = server.client.post("/api/subjects", content="{not json",
                           headers={**server.headers(), "content-type": "application/json"})
    assert r.status_code == 422


def test_unknown_fields_are_rejected_by_name(server: Server) -> None:
    r = server.client.post("/api/subjects", json={"code": "S001", "name": "John Smith"}, headers=server.headers())
    assert r.status_code == 422
    assert ["body", "name"] in [e["loc"] for e in r.json()["detail"]]
