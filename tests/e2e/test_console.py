"""The therapist console in Chromium against the real server (simulated rig, time scale 10).

What is checked is what a therapist sees and what the server then holds: the priorities set
with the controls become W_m = [1, 5, 3, 5] on the server, the solution shown is the one stored,
the exported CSV has the documented header and one row per stored sample, the e-stop latches
until a confirmed reset, bad input is reported next to the field it concerns.
"""

from __future__ import annotations

import csv
import re
import secrets
from pathlib import Path
from typing import Any

import pytest

pytest.importorskip("playwright.sync_api", reason="browser tests need the playwright package")
from playwright.sync_api import expect  # noqa: E402

from tests.e2e.conftest import ADMIN_USER, Server, login  # noqa: E402

MUSCLES = ("lateral_deltoid", "anterior_deltoid", "biceps_brachii", "pectoralis_major")
PAPER_SET_1 = ("low", "high", "medium", "high")  # W_m = [1, 5, 3, 5]
CONVERGE_WALL_S = 90  # the paper's trials converge in ~25 s of trial time: 2.5 s at time scale 10
SOLUTION_TEXT = re.compile(r"^-?\d+(\.\d)?°$")


def _unique_code() -> str:
    return f"E{secrets.randbelow(10**6):06d}"


def _set_priorities(page: Any, levels: tuple[str, ...]) -> None:
    for muscle, level in zip(MUSCLES, levels, strict=True):
        page.get_by_test_id(f"priority-{muscle}").select_option(level)


def _trial_id_shown(page: Any) -> int:
    m = re.search(r"#(\d+)", page.get_by_test_id("trial-id").inner_text())
    assert m, "the live view shows no trial id"
    return int(m.group(1))


def _create_subject(page: Any, code: str) -> None:
    page.get_by_role("link", name="Subjects", exact=True).click()
    page.get_by_test_id("subject-code").fill(code)
    page.get_by_test_id("subject-height_cm").fill("180.4")
    page.get_by_test_id("subject-mass_kg").fill("93.2")
    page.get_by_test_id("subject-handedness").select_option("right")
    page.get_by_test_id("subject-create").click()
    expect(page.get_by_test_id("subject-list")).to_contain_text(code)


def test_bad_login_is_reported_and_good_login_opens_the_console(page: Any, server: Server) -> None:
    page.goto(server.base_url + "/")
    page.get_by_test_id("login-username").fill(ADMIN_USER)
    page.get_by_test_id("login-password").fill("not-the-password")
    page.get_by_test_id("login-submit").click()
    expect(page.locator(".login-card .form-err")).to_contain_text("Wrong user name or password")
    expect(page.get_by_test_id("estop")).to_have_count(0)
    page.get_by_test_id("login-password").fill(server.admin_password)
    page.get_by_test_id("login-submit").click()
    expect(page.get_by_test_id("estop")).to_be_visible()
    expect(page.get_by_test_id("connection-state")).to_have_text("live")


def test_subject_create_validation_and_search(page: Any, server: Server) -> None:
    login(page, server, "/#/subjects")
    # a name instead of a pseudonymous code: refused by the server, message next to the field
    page.get_by_test_id("subject-code").fill("Smith")
    page.get_by_test_id("subject-create").click()
    expect(page.locator("[data-field=code] .err")).to_contain_text("Code")
    expect(page.get_by_test_id("subject-code")).to_have_attribute("aria-invalid", "true")
    code_a, code_b = _unique_code(), _unique_code()
    for code in (code_a, code_b):
        page.get_by_test_id("subject-code").fill(code)
        page.get_by_test_id("subject-create").click()
        expect(page.get_by_test_id("subject-list")).to_contain_text(code)
    page.get_by_test_id("subject-search").fill(code_a)
    rows = page.get_by_test_id("subject-list").locator("tbody tr")
    expect(rows).to_have_count(1)
    expect(rows.first).to_contain_text(code_a)


def test_trial_runs_converges_and_is_reported(page: Any, server: Server, screenshots: Path) -> None:
    login(page, server)
    code = _unique_code()
    _create_subject(page, code)
    page.get_by_test_id("subject-use").click()
    expect(page.get_by_test_id("trial-subject").locator("option:checked")).to_have_text(code)

    _set_priorities(page, PAPER_SET_1)
    expect(page.get_by_test_id("weights-preview")).to_have_text("[1, 5, 3, 5]")

    # bad input first: θ0 outside (−90°, 90°] and a dither amplitude of 0 are refused by the
    # server; each message sits next to its field and names it, the advanced section opens
    page.get_by_test_id("trial-theta0_deg").fill("120")
    page.get_by_test_id("trial-advanced").locator("summary").click()
    page.get_by_test_id("trial-esc-a").fill("0")
    page.get_by_test_id("trial-advanced").locator("summary").click()
    page.get_by_test_id("trial-start").click()
    expect(page.locator("[data-field=theta0_deg] .err")).to_contain_text("Initial orientation θ0")
    expect(page.locator("[data-field='esc.a'] .err")).to_contain_text("Dither amplitude a")
    expect(page.get_by_test_id("trial-esc-a")).to_be_visible()
    # the summary names both fields as the form does, not by their internal paths
    summary = page.get_by_test_id("trial-form-error")
    expect(summary).to_contain_text("Initial orientation θ0")
    expect(summary).to_contain_text("Dither amplitude a")
    expect(summary).not_to_contain_text("theta0_deg")
    expect(summary).not_to_contain_text("esc.a")
    expect(page.get_by_test_id("trial-status")).to_have_text("idle")
    page.get_by_test_id("trial-theta0_deg").fill("0")
    page.get_by_test_id("trial-esc-a").fill("0.1")

    page.get_by_test_id("trial-start").click()
    status = page.get_by_test_id("trial-status")
    expect(status).to_have_text(re.compile("running|converged"))
    trial_id = _trial_id_shown(page)
    expect(status).to_have_text("converged", timeout=CONVERGE_WALL_S * 1000)
    solution = page.get_by_test_id("trial-solution")
    expect(solution).to_have_text(SOLUTION_TEXT)
    expect(page.get_by_test_id("theta-plot")).to_have_attribute("data-points", re.compile(r"^[1-9]\d+$"))
    page.evaluate("window.scrollTo(0, 0)")
    page.screenshot(path=str(screenshots / "console-live.png"), full_page=True)

    with server.admin as c:
        stored = c.get(f"/api/trials/{trial_id}").json()
    assert stored["status"] == "converged"
    assert stored["weights"] == [1.0, 5.0, 3.0, 5.0]
    assert solution.inner_text() == f"{stored['solution_deg']:.1f}°"

    # the report of that trial: stored numbers, plots from the samples, CSV export
    page.get_by_test_id("trial-report-link").click()
    expect(page.get_by_test_id("report-status")).to_have_text("converged")
    expect(page.get_by_test_id("report-solution")).to_contain_text(f"{stored['solution_deg']:.1f}")
    expect(page.locator("#samples-state")).to_have_text(re.compile(r"^\d[\d,]* samples"))
    expect(page.get_by_test_id("report-theta-plot")).to_have_attribute("data-points", re.compile(r"^[1-9]\d+$"))
    page.evaluate("window.scrollTo(0, 0)")
    page.screenshot(path=str(screenshots / "report.png"), full_page=True)
    page.emulate_media(media="print")  # the print stylesheet: no console chrome on paper
    expect(page.locator(".app-header")).to_be_hidden()
    expect(page.get_by_test_id("export-csv")).to_be_hidden()
    page.screenshot(path=str(screenshots / "report-print.png"), full_page=True)
    page.emulate_media(media="screen")
    with page.expect_download() as dl:
        page.get_by_test_id("export-csv").click()
    path = dl.value.path()
    with open(path, newline="") as fh:
        reader = csv.reader(fh)
        header = next(reader)
        n_rows = sum(1 for _ in reader)
    for col in ("t_s", "theta_rad", "theta_hat_rad", "J"):  # SI in machine formats
        assert col in header, f"CSV header {header} lacks {col}"
    for muscle in MUSCLES:
        assert any(muscle in h and not h.startswith(("emg", "w_")) for h in header), \
            f"CSV header {header} has no activation column for {muscle}"
    assert n_rows == stored["n_samples"], "one CSV row per stored sample"


def test_priorities_change_mid_trial_and_stop(page: Any, server: Server, screenshots: Path) -> None:
    login(page, server)
    _set_priorities(page, PAPER_SET_1)
    stop_on_conv = page.get_by_test_id("trial-stop-on-convergence")
    if stop_on_conv.is_checked():
        stop_on_conv.uncheck()
    page.get_by_test_id("trial-start").click()
    status = page.get_by_test_id("trial-status")
    expect(status).to_have_text("running")
    trial_id = _trial_id_shown(page)
    # about 2 s of frames on the plots before the screenshot of a running trial
    page.wait_for_function(
        "() => Number(document.querySelector('[data-testid=theta-plot]').dataset.samples || 0) >= 60")
    page.evaluate("window.scrollTo(0, 0)")
    page.screenshot(path=str(screenshots / "console-live-running.png"), full_page=True)

    page.get_by_test_id("priority-biceps_brachii").select_option("high")
    apply = page.get_by_test_id("priority-apply")
    expect(apply).to_be_enabled()
    apply.click()
    expect(apply).to_have_text("Priorities in force")
    with server.admin as c:
        assert c.get(f"/api/trials/{trial_id}").json()["weights"] == [1.0, 5.0, 5.0, 5.0]

    page.get_by_test_id("trial-stop").click()
    expect(status).to_have_text("stopped")
    expect(page.get_by_test_id("trial-stop")).to_be_disabled()
    with server.admin as c:
        assert c.get(f"/api/trials/{trial_id}").json()["status"] == "stopped"


def test_estop_latches_until_a_confirmed_reset(page: Any, server: Server, screenshots: Path) -> None:
    login(page, server)
    page.get_by_test_id("trial-stop-on-convergence").uncheck()
    page.get_by_test_id("trial-start").click()
    expect(page.get_by_test_id("trial-status")).to_have_text("running")

    page.keyboard.press("Escape")  # the documented shortcut
    banner = page.get_by_test_id("estop-banner")
    expect(banner).to_be_visible()
    expect(page.get_by_test_id("estop")).to_have_attribute("data-state", "latched")
    expect(page.get_by_test_id("trial-status")).to_have_text("aborted")
    expect(page.get_by_test_id("trial-start")).to_be_disabled()
    assert server.status()["estop"] is True
    page.screenshot(path=str(screenshots / "console-estop.png"))

    # reset needs a confirmation: cancelling keeps the latch
    page.get_by_test_id("estop-reset").click()
    dialog = page.locator("#reset-dialog")
    expect(dialog).to_be_visible()
    dialog.get_by_role("button", name="Cancel").click()
    expect(dialog).to_be_hidden()
    assert server.status()["estop"] is True
    expect(banner).to_be_visible()

    page.get_by_test_id("estop-reset").click()
    page.get_by_test_id("estop-reset-confirm").click()
    expect(banner).to_be_hidden()
    expect(page.get_by_test_id("estop")).to_have_attribute("data-state", "armed")
    st = server.status()
    assert st["estop"] is False
    assert st["trial"] is None or st["trial"]["status"] != "running", "nothing resumes after a reset"
    expect(page.get_by_test_id("trial-start")).to_be_enabled()

    # the button latches it too
    page.get_by_test_id("estop").click()
    expect(banner).to_be_visible()
    assert server.status()["estop"] is True


def test_expired_token_returns_to_login_without_losing_the_form(page: Any, server: Server) -> None:
    login(page, server, "/#/subjects")
    page.get_by_test_id("subject-code").fill("S4242")
    page.get_by_test_id("subject-notes").fill("typed before the token expired")
    page.evaluate("sessionStorage.setItem('myoseek.token', 'expired-or-revoked-token')")
    page.get_by_test_id("subject-search").fill("S")  # any API call now answers 401
    overlay = page.locator(".login-overlay")
    expect(overlay).to_be_visible()
    expect(page.get_by_test_id("subject-code")).to_have_value("S4242")
    overlay.get_by_test_id("login-password").fill(server.admin_password)
    overlay.get_by_test_id("login-submit").click()
    expect(overlay).to_be_hidden()
    expect(page.get_by_test_id("subject-code")).to_have_value("S4242")
    page.reload()  # the form state also survives a reload of the tab
    expect(page.get_by_test_id("subject-code")).to_have_value("S4242")
    expect(page.get_by_test_id("subject-notes")).to_have_value("typed before the token expired")


def test_lost_connection_shows_a_banner_and_reconnects(page: Any, server: Server) -> None:
    state: dict[str, Any] = {"down": False, "routes": []}

    def route(ws: Any) -> None:
        if state["down"]:
            ws.close(code=1011, reason="test: server unreachable")
            return
        state["routes"].append(ws)
        ws.connect_to_server()

    page.route_web_socket(re.compile(r"/ws/live"), route)
    login(page, server)
    link = page.get_by_test_id("connection-state")
    expect(link).to_have_text("live")
    banner = page.get_by_test_id("connection-banner")
    expect(banner).to_be_hidden()

    state["down"] = True
    state["routes"][-1].close(code=1011, reason="test: connection dropped")
    expect(banner).to_be_visible()
    expect(banner).to_contain_text("reconnecting")
    state["down"] = False
    expect(link).to_have_text("live", timeout=20_000)
    expect(banner).to_be_hidden()
