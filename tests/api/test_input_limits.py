"""Input limits (issue 10): YAML aliases, depth and size; integers beyond the database's range;
error messages that never echo a large input."""

from __future__ import annotations

import pytest

from backend.protocols.schema import ProtocolError, parse_protocol
from tests.api.conftest import Server

BOMB = "\n".join([
    'a: &a ["lol", "lol", "lol", "lol", "lol", "lol", "lol", "lol", "lol"]',
    "b: &b [*a, *a, *a, *a, *a, *a, *a, *a, *a]",
    "c: &c [*b, *b, *b, *b, *b, *b, *b, *b, *b]",
    "d: &d [*c, *c, *c, *c, *c, *c, *c, *c, *c]",
    "name: bomb",
    "steps: *d",
])


def test_yaml_aliases_are_refused_naming_the_line() -> None:
    from backend.protocols.schema import load_yaml

    with pytest.raises(ProtocolError, match=r"aliases .*line 2"):
        load_yaml(BOMB)


def test_yaml_nesting_is_bounded() -> None:
    from backend.protocols.schema import load_yaml

    deep = "x: " + "[" * 5000 + "]" * 5000
    with pytest.raises(ProtocolError, match="nesting deeper than"):
        load_yaml(deep)
    assert load_yaml("name: ok\nsteps:\n  - rest: {duration_s: 1}\n") == {
        "name": "ok", "steps": [{"rest": {"duration_s": 1}}]}


def test_protocol_step_count_is_bounded_and_errors_quote_little() -> None:
    doc = {"name": "long", "steps": [{"rest": {"duration_s": 1}}] * 501}
    with pytest.raises(ProtocolError, match="at most 500") as exc:
        parse_protocol(doc)
    assert len(str(exc.value)) < 400
    with pytest.raises(ProtocolError) as exc:
        parse_protocol({"name": "x", "steps": [{"rest": {"message": "m" * 100_000}}],
                        "description": ["not", "text"] * 50_000})
    assert len(str(exc.value)) < 400


def _subject(srv: Server, h: dict[str, str]) -> int:
    r = srv.client.post("/api/subjects", json={"code": "S001"}, headers=h)
    assert r.status_code == 201, r.text
    return int(r.json()["id"])


def test_uploaded_yaml_bomb_gets_a_short_422(server: Server) -> None:
    h = server.headers()
    sid = _subject(server, h)
    r = server.client.post("/api/protocol-runs", json={"subject_id": sid, "protocol_yaml": BOMB}, headers=h)
    assert r.status_code == 422, r.text[:300]
    assert len(r.content) < 2000
    assert "aliases" in r.json()["detail"][0]["msg"]
    deep = "name: x\nsteps: " + "[" * 3000 + "]" * 3000
    r = server.client.post("/api/protocol-runs", json={"subject_id": sid, "protocol_yaml": deep}, headers=h)
    assert r.status_code == 422 and "nesting" in r.json()["detail"][0]["msg"]


@pytest.mark.parametrize("path", ["/api/sessions/{id}/calibration", "/api/trials/{id}", "/api/users/{id}",
                                  "/api/subjects/{id}", "/api/trials/{id}/samples",
                                  "/api/protocol-runs/{id}"])
def test_ids_beyond_the_database_range_are_422_naming_the_parameter(server: Server, path: str) -> None:
    h = server.headers()
    for big in (2**31, 2**64 + 1, -(2**63) - 5):
        r = server.client.get(path.replace("{id}", str(big)), headers=h)
        assert r.status_code == 422, f"{path} {big}: {r.status_code} {r.text[:200]}"
        detail = r.json()["detail"][0]
        assert detail["loc"][0] == "path" and "database's integer range" in detail["msg"]
    assert server.client.get(path.replace("{id}", str(2**31 - 1)), headers=h).status_code == 404


def test_query_integers_beyond_the_range_are_422(server: Server) -> None:
    r = server.client.get(f"/api/trials?offset={2**70}", headers=server.headers())
    assert r.status_code == 422 and r.json()["detail"][0]["loc"] == ["query", "offset"]


def test_body_ids_beyond_the_range_are_422_not_500(server: Server) -> None:
    r = server.client.post("/api/trials", json={"weights": [1, 1, 1, 1], "subject_id": 2**70},
                           headers=server.headers())
    assert r.status_code == 422, r.text


def test_openapi_documents_the_integer_range(server: Server) -> None:
    doc = server.client.get("/openapi.json").json()
    prm = next(p for p in doc["paths"]["/api/trials/{trial_id}"]["get"]["parameters"] if p["name"] == "trial_id")
    assert prm["schema"]["maximum"] == 2**31 - 1
