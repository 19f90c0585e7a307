"""The console's objective picker: the registered objectives from GET /api/objectives with their
settings and bounds; a trial of the co-contraction objective runs on the simulated rig with the
setting typed, the live J card names the objective and its extra output with a value, and the
report names both; an out-of-range setting is the server's 422 on that field."""

from __future__ import annotations

import re
from pathlib import Path
from typing import Any

import pytest

pytest.importorskip("playwright.sync_api", reason="browser tests need the playwright package")
from playwright.sync_api import expect  # noqa: E402

from tests.e2e.conftest import Server, login  # noqa: E402


def _open_advanced(page: Any) -> None:
    adv = page.get_by_test_id("trial-advanced")
    if adv.get_attribute("open") is None:
        adv.locator("summary").click()


def test_objective_picker_runs_a_cocontraction_trial(page: Any, server: Server, screenshots: Path) -> None:
    server.make_idle()
    with server.admin as c:
        listed = c.get("/api/objectives").json()
    page.goto(server.base_url + "/")
    page.evaluate("localStorage.clear()")  # no saved form: the served default is selected
    login(page, server)
    _open_advanced(page)
    picker = page.get_by_test_id("trial-objective")
    expect(picker.locator("option")).to_have_count(len(listed["objectives"]))
    values = picker.locator("option").evaluate_all("els => els.map((e) => e.value)")
    assert values == [o["name"] for o in listed["objectives"]]
    assert picker.input_value() == listed["default"] == "weighted"
    expect(page.get_by_test_id("trial-objective-params").locator("input")).to_have_count(0)

    picker.select_option("cocontraction")
    spec = next(o for o in listed["objectives"] if o["name"] == "cocontraction")
    expect(page.get_by_test_id("trial-objective-formula")).to_have_text(spec["formula"])
    lam = page.get_by_test_id("trial-objective-lambda")
    assert float(lam.input_value()) == spec["params"][0]["default"]
    assert (float(lam.get_attribute("min")), float(lam.get_attribute("max"))) == (0.0, 10.0)

    # out of range: the server's message on the setting's field, no trial started
    lam.fill("11")
    page.get_by_test_id("trial-stop-on-convergence").uncheck()
    page.get_by_test_id("trial-start").click()
    field = page.locator('[data-field="objective_params.lambda"]')
    expect(field.locator(".err")).to_contain_text("out of range")
    expect(page.get_by_test_id("trial-status")).not_to_have_text("running")

    lam.fill("2.5")
    page.get_by_test_id("trial-start").click()
    status = page.get_by_test_id("trial-status")
    expect(status).to_have_text("running")
    live = page.get_by_test_id("trial-objective-live")
    # the extra output by its declared name, with a value from the frames
    expect(live).to_have_text(re.compile(r"^cocontraction \(lambda = 2\.5\) · cocontraction -?\d"), timeout=20_000)
    page.evaluate("window.scrollTo(0, 0)")
    page.screenshot(path=str(screenshots / "console-objective-cocontraction.png"), full_page=True)
    trial_id = int(re.search(r"#(\d+)", page.get_by_test_id("trial-id").inner_text()).group(1))
    page.get_by_test_id("trial-stop").click()
    expect(status).to_have_text("stopped")
    with server.admin as c:
        got = c.get(f"/api/trials/{trial_id}").json()
    assert (got["objective"], got["objective_params"]) == ("cocontraction", {"lambda": 2.5})
    assert set(got["objective_outputs"]) == {"cocontraction"}

    page.goto(server.base_url + f"/#/trials/{trial_id}")
    expect(page.get_by_test_id("report-objective")).to_have_text("cocontraction (lambda = 2.5)")
    expect(page.get_by_test_id("report-objective-outputs")).to_contain_text("cocontraction")
    server.make_idle()
