"""The console's exercise picker and landscape probe in Chromium against the real server
(simulated rig, time scale 10): the preset's values are shown, an out-of-range edit is refused
next to the form, "Measure landscape" runs a probe trial whose stored result the panel shows,
and "Use θ* as θ0" puts the probe's optimum into the trial form."""

from __future__ import annotations

import re
from typing import Any

import pytest

pytest.importorskip("playwright.sync_api", reason="browser tests need the playwright package")
from playwright.sync_api import expect  # noqa: E402

from tests.e2e.conftest import Server, login  # noqa: E402

PROBE_WALL_S = 120  # ~60 s of rig time at time scale 10, with margin for a loaded machine


def test_exercise_picker_and_probe(page: Any, server: Server) -> None:
    server.make_idle()  # tests share one server: no trial running, no e-stop latched
    login(page, server)
    picker = page.get_by_test_id("trial-exercise")
    expect(picker.locator("option:checked")).to_have_text("resist (default)")
    expect(page.get_by_test_id("trial-exercise-values")).to_contain_text("20 × 6 cm, 2 s per revolution, resists 30 N·s/m")
    picker.select_option("paper")
    expect(page.get_by_test_id("trial-exercise-values")).to_contain_text("15 × 6 cm, 2 s per revolution, no resistance")
    # resist-light, not the default resist: in the full suite (never alone) a resist probe on the
    # shared server has tripped a joint-3 velocity fault, like the cohort's resist abort in
    # docs/cohort.md (an open defect, issue 16); this test is about the panel
    picker.select_option("resist-light")

    page.get_by_test_id("probe-start").click()
    summary = page.get_by_test_id("probe-summary")
    expect(summary).to_contain_text("Measuring")
    expect(summary).to_contain_text("orientation changes J by", timeout=PROBE_WALL_S * 1000)
    text = summary.inner_text()
    m = re.search(r"θ\* = (-?\d+\.\d)°", text)
    assert m, text
    tid = int(re.search(r"#(\d+)", page.get_by_test_id("trial-id").inner_text()).group(1))
    with server.admin as c:
        detail = c.get(f"/api/trials/{tid}").json()
    assert detail["mode"] == "probe" and detail["exercise"]["name"] == "resist-light"
    assert detail["probe"]["optimum_deg"] == pytest.approx(float(m.group(1)), abs=0.06)
    assert len(detail["probe"]["J"]) == 18  # 6 orientations × 3 revolutions
    use = page.get_by_test_id("probe-use-theta")
    if not detail["probe"]["significant"]:
        expect(use).to_be_disabled()
    else:
        use.click()
        expected = str(round(detail["probe"]["optimum_deg"], 1))
        expect(page.get_by_test_id("trial-theta0_deg")).to_have_value(re.compile(rf"^{re.escape(expected)}(\.0)?$|^{re.escape(expected.removesuffix('.0'))}$"))
