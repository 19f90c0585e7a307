"""GET /api/settings/schema: every trial and seeker setting with default, bounds and unit; the
served bounds are the ones POST /api/trials enforces."""

from __future__ import annotations

from tests.api.conftest import Server


def test_schema_serves_the_paper_defaults_and_bounds(server: Server) -> None:
    r = server.client.get("/api/settings/schema", headers=server.headers())
    assert r.status_code == 200, r.text
    d = r.json()
    esc = {s["name"]: s for s in d["esc"]}
    # the paper's ESC: a = 0.1 rad, ω = 1 rad/s, ω_l = 0.1 rad/s, ω_h = 0.5 rad/s, k = 1000
    assert {k: v["default"] for k, v in esc.items()} == {
        "a": 0.1, "omega": 1.0, "omega_l": 0.1, "omega_h": 0.5, "k": 1000.0, "phase": 0.0}
    assert (esc["a"]["max"], esc["a"]["max_exclusive"], esc["a"]["unit"]) == (0.5, False, "rad")
    assert esc["k"]["max"] == 1e6 and esc["k"]["min_exclusive"] is True
    trial = {s["name"]: s for s in d["trial"]}
    assert (trial["theta0_deg"]["min"], trial["theta0_deg"]["max"], trial["theta0_deg"]["unit"]) == (-90.0, 90.0, "deg")
    assert trial["objective_units"]["choices"] == ["volts", "mvc"]
    seekers = {s["name"]: s for s in d["seekers"]["items"]}
    assert d["seekers"]["default"] == "model" and "classic" in seekers
    assert any(s["name"] == "horizon_revs" for s in seekers["model"]["settings"])
    assert {s["name"] for s in d["exercise"]["settings"]} >= {"damping_n_s_m", "period_s"}
    assert any(rule["rule"] == "omega > omega_l" for rule in d["rules"])


def test_served_bounds_are_enforced(server: Server) -> None:
    d = server.client.get("/api/settings/schema", headers=server.headers()).json()
    a_max = next(s for s in d["esc"] if s["name"] == "a")["max"]
    h = server.headers()
    bad = server.client.post("/api/trials", json={"weights": [1, 5, 3, 5], "esc": {"a": a_max * 1.01}}, headers=h)
    assert bad.status_code == 422 and bad.json()["detail"][0]["loc"][-1] == "a"
    ok = server.client.post("/api/trials", json={"weights": [1, 5, 3, 5], "esc": {"a": a_max, "omega": 1.0}}, headers=h)
    assert ok.status_code == 201, ok.text
    assert server.fake.trial["config"]["esc"]["a"] == a_max


def test_schema_needs_a_login(server: Server) -> None:
    assert server.client.get("/api/settings/schema").status_code == 401
