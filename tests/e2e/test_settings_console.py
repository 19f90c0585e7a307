"""The console's trial form takes the ESC and trial defaults, bounds and units from the server's
settings schema (GET /api/settings/schema), not from a copy in the JavaScript."""

from __future__ import annotations

from typing import Any

import pytest

pytest.importorskip("playwright.sync_api", reason="browser tests need the playwright package")
from playwright.sync_api import expect  # noqa: E402

from tests.e2e.conftest import Server, login  # noqa: E402

# the paper's ESC (Pozzi et al.): a = 0.1 rad, ω = 1 rad/s, ω_l = 0.1 rad/s, ω_h = 0.5 rad/s, k = 1000
PAPER = {"a": 0.1, "omega": 1.0, "omega_l": 0.1, "omega_h": 0.5, "k": 1000.0, "phase": 0.0}


def _num(text: str) -> float:
    return float(text)


def test_esc_form_shows_the_served_defaults_bounds_and_units(page: Any, server: Server) -> None:
    with server.admin as c:
        schema = c.get("/api/settings/schema").json()
    served = {s["name"]: s for s in schema["esc"]}
    assert {k: s["default"] for k, s in served.items()} == PAPER
    page.goto(server.base_url + "/")
    page.evaluate("localStorage.clear()")  # no saved form: every field shows its default
    login(page, server)
    page.get_by_test_id("trial-advanced").locator("summary").click()
    for key, s in served.items():
        field = page.get_by_test_id(f"trial-esc-{key}")
        expect(field).to_have_attribute("data-max-exclusive", str(s["max_exclusive"]).lower())  # loaded
        assert _num(field.get_attribute("data-default")) == s["default"], key
        assert _num(field.input_value()) == s["default"], key
        assert _num(field.get_attribute("min")) == s["min"], key
        assert _num(field.get_attribute("max")) == s["max"], key
        assert field.get_attribute("data-min-exclusive") == str(s["min_exclusive"]).lower()
        assert field.get_attribute("data-max-exclusive") == str(s["max_exclusive"]).lower()
        expect(page.get_by_test_id(f"trial-esc-{key}-unit")).to_have_text(f"({s['unit']})")
    expect(page.get_by_test_id("trial-esc-defaults")).to_contain_text("a = 0.1 rad")
    # the form's a ≤ 0.5 rad is the server's
    assert _num(page.get_by_test_id("trial-esc-a").get_attribute("max")) == 0.5
    trial = {s["name"]: s for s in schema["trial"]}
    theta0 = page.get_by_test_id("trial-theta0_deg")
    assert _num(theta0.input_value()) == trial["theta0_deg"]["default"] == 0.0
    assert (_num(theta0.get_attribute("min")), _num(theta0.get_attribute("max"))) == (-90.0, 90.0)
    assert _num(page.get_by_test_id("trial-max_duration_s").input_value()) == trial["max_duration_s"]["default"]
    # "Restore paper defaults" puts the served values back
    page.get_by_test_id("trial-esc-k").fill("250")
    page.get_by_role("button", name="Restore paper defaults").click()
    assert _num(page.get_by_test_id("trial-esc-k").input_value()) == 1000.0
    # the seeker picker lists the registered seekers and selects the served default
    seekers = schema["seekers"]
    picker = page.get_by_test_id("trial-seeker")
    expect(picker.locator("option")).to_have_count(len(seekers["items"]))
    values = picker.locator("option").evaluate_all("els => els.map((e) => e.value)")
    assert values == [s["name"] for s in seekers["items"]]
    assert picker.input_value() == seekers["default"] == "model"  # the model-based seeker (issue 14)
