"""The console's Studies page and %MVC activations in Chromium against the real server.

The server runs the simulated rig at time scale 10 (``conftest.server``): the short protocol
below (5 s warm-up, one trial of at most 30 s, 3 s rest) takes a few seconds of wall time.
What is checked is what a therapist sees against what the server holds: an invalid upload is
refused with the protocol field named next to the file input and no run is created; the run's
status and every step's status on the page are the server's, also after a reload; pause holds
the run before its next step and resume lets it complete; abort needs a confirmation; the session
report opens as HTML in a new tab; activations read in %MVC are 100·(v − rest)/(mvc − rest) of
the same samples read in volts, with the session's stored calibration.
"""

from __future__ import annotations

import re
import secrets
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest

pytest.importorskip("playwright.sync_api", reason="browser tests need the playwright package")
from playwright.sync_api import expect  # noqa: E402

from tests.e2e.conftest import Server, login  # noqa: E402

MUSCLES = ("lateral_deltoid", "anterior_deltoid", "biceps_brachii", "pectoralis_major")
SHORT_PROTOCOL = """\
name: e2e-short
description: A 5 s warm-up, one set of one trial (at most 30 s), a 3 s rest.
steps:
  - warmup: {duration_s: 5, theta_deg: 0, message: "Warm-up"}
  - set: {name: "Set A", weights: [1, 5, 3, 5], trials: 1, max_duration_s: 30}
  - rest: {duration_s: 3, message: "Rest"}
"""
# the set's weight vector has 2 entries instead of one per muscle (4)
BAD_PROTOCOL = SHORT_PROTOCOL.replace("weights: [1, 5, 3, 5]", "weights: [1, 5]")
RUN_WALL_S = 60  # the short protocol needs ~4 s at time scale 10; margin for 2 busy cores
UPLOAD_LABEL = "Upload a protocol file (YAML)…"
FINAL = ("completed", "aborted", "interrupted")
# a calibration (V per muscle) for the %MVC check; sEMG envelopes are ~1e-5–1e-3 V
REST_V = {"lateral_deltoid": 1.0e-5, "anterior_deltoid": 2.0e-5, "biceps_brachii": 1.0e-5, "pectoralis_major": 5.0e-6}
MVC_V = {"lateral_deltoid": 5.0e-4, "anterior_deltoid": 8.0e-4, "biceps_brachii": 4.0e-4, "pectoralis_major": 1.0e-4}
VOLTS_TEXT = re.compile(r"^(-?\d+(?:\.\d+)?) (µV|mV)$")
PCT_TEXT = re.compile(r"^(-?\d+\.\d) %$")


def _subject(server: Server) -> tuple[int, str]:
    code = f"R{secrets.randbelow(10**6):06d}"
    with server.admin as c:
        r = c.post("/api/subjects", json={"code": code})
        r.raise_for_status()
        return int(r.json()["id"]), code


def _end_active_runs(server: Server) -> None:
    with server.admin as c:
        for status in ("running", "paused"):
            for run in c.get("/api/protocol-runs", params={"status": status}).json()["items"]:
                c.post(f"/api/protocol-runs/{run['id']}/abort")


@pytest.fixture
def idle_rig(server: Server) -> Iterator[None]:
    """No protocol run active and no e-stop latched before the test, no run after it (tests
    share one server)."""
    _end_active_runs(server)
    server.make_idle()
    yield
    _end_active_runs(server)


def _run_total(server: Server) -> int:
    with server.admin as c:
        return int(c.get("/api/protocol-runs", params={"limit": 1}).json()["total"])


def _upload(page: Any, name: str, text: str) -> None:
    page.get_by_test_id("run-protocol").select_option(label=UPLOAD_LABEL)
    page.get_by_test_id("run-protocol-file").set_input_files(
        files=[{"name": name, "mimeType": "text/yaml", "buffer": text.encode()}])
    expect(page.get_by_test_id("run-file-info")).to_contain_text(name)


def _run_id(page: Any) -> int:
    expect(page).to_have_url(re.compile(r"#/runs/\d+$"))
    m = re.search(r"#/runs/(\d+)$", page.url)
    assert m
    return int(m.group(1))


def _step_statuses(page: Any) -> list[str]:
    rows = page.get_by_test_id("run-steps").locator("tbody tr[data-step]")
    return [str(rows.nth(i).get_attribute("data-status")) for i in range(rows.count())]


def test_invalid_upload_names_the_field_and_starts_nothing(page: Any, server: Server, idle_rig: None) -> None:
    _, code = _subject(server)
    login(page, server, "/#/runs")
    page.get_by_test_id("run-subject").select_option(label=code)
    runs_before = _run_total(server)
    _upload(page, "bad-weights.yaml", BAD_PROTOCOL)
    # checked as soon as it is chosen, before Start
    err = page.get_by_test_id("run-protocol-error")
    expect(err).to_contain_text("steps[1].set.weights")
    expect(page.get_by_test_id("run-plan").locator("ol.plan li")).to_have_count(0)
    page.get_by_test_id("run-start").click()
    expect(err).to_contain_text("steps[1].set.weights")
    expect(err).to_contain_text("4 numbers")
    expect(page.get_by_test_id("run-protocol-file")).to_have_attribute("aria-invalid", "true")
    # the summary names the file and the field of it, not the request's internal path
    expect(page.get_by_test_id("run-form-error")).to_contain_text("Protocol file, field steps[1].set.weights")
    expect(page.get_by_test_id("run-form-error")).not_to_contain_text("protocol_yaml")
    assert _run_total(server) == runs_before, "a refused protocol must not create a run"


def test_uploaded_protocol_runs_pauses_resumes_and_reports(
        page: Any, server: Server, idle_rig: None, screenshots: Path) -> None:
    subject_id, code = _subject(server)
    login(page, server)
    page.get_by_test_id("runs-nav").click()
    expect(page.get_by_test_id("runs-nav")).to_have_attribute("aria-current", "page")
    page.get_by_test_id("run-subject").select_option(label=code)
    _upload(page, "e2e-short.yaml", SHORT_PROTOCOL)
    # the server's plan of the uploaded file shows before Start
    with server.admin as c:
        plan = c.post("/api/protocols/validate", json={"protocol_yaml": SHORT_PROTOCOL}).json()["steps"]
    expect(page.get_by_test_id("run-plan").locator("ol.plan li")).to_have_count(len(plan))
    expect(page.get_by_test_id("run-protocol-error")).to_have_text("")
    page.get_by_test_id("run-start").click()
    run_id = _run_id(page)
    status = page.get_by_test_id("run-status")
    expect(status).to_have_text("running")

    # pause: the step under way goes on to its end, then the run holds before the next one
    page.get_by_test_id("run-pause").click()
    expect(status).to_have_text("paused")
    steps = page.get_by_test_id("run-steps")
    expect(steps.locator("tbody tr[data-step]")).to_have_count(3)
    expect(steps.locator("tr[data-status=running]")).to_have_count(0, timeout=RUN_WALL_S * 1000)
    with server.admin as c:
        held = c.get(f"/api/protocol-runs/{run_id}").json()
    assert held["status"] == "paused"
    assert held["subject_id"] == subject_id
    assert "pending" in [s["status"] for s in held["steps"]], "a paused run starts no further step"
    assert _step_statuses(page) == [s["status"] for s in held["steps"]]
    expect(page.get_by_test_id("run-resume")).to_be_enabled()
    expect(page.get_by_test_id("run-pause")).to_be_disabled()

    # the page holds no state of its own: after a reload it shows the server's run again
    page.reload()
    expect(status).to_have_text("paused")
    expect(steps.locator("tbody tr[data-step]")).to_have_count(3)
    assert _step_statuses(page) == [s["status"] for s in held["steps"]]

    page.get_by_test_id("run-resume").focus()
    page.keyboard.press("Enter")  # keyboard-operable
    expect(status).to_have_text("completed", timeout=RUN_WALL_S * 1000)
    expect(steps.locator("tr[data-status=completed]")).to_have_count(3)
    with server.admin as c:
        done = c.get(f"/api/protocol-runs/{run_id}").json()
    assert done["status"] == "completed"
    assert [s["kind"] for s in done["steps"]] == ["warmup", "trial", "rest"]
    trial = done["trials"][0]
    assert trial["weights"] == [1.0, 5.0, 3.0, 5.0]
    assert trial["trial_id"] is not None
    trial_row = steps.locator("tr[data-kind=trial]")
    expect(trial_row).to_contain_text("W_m [1, 5, 3, 5]")
    if trial["solution_deg"] is not None:
        expect(trial_row).to_contain_text(f"{trial['solution_deg']:.1f}")
    expect(page.get_by_test_id("run-list").locator(f"tr[data-run-id='{run_id}']")).to_contain_text("completed")
    page.evaluate("window.scrollTo(0, 0)")
    page.screenshot(path=str(screenshots / "runs.png"), full_page=True)

    # the session report: HTML in a new tab
    session_id = done["session_id"]
    with page.context.expect_page() as new_tab:
        page.get_by_test_id("run-report").click()
    report = new_tab.value
    expect(report).to_have_title(re.compile(rf"^MyoSeek session {session_id}\b"), timeout=30_000)
    assert report.locator("h1").first.inner_text().startswith(f"Session {session_id}")
    report.close()
    with server.admin as c:
        r = c.get(f"/api/sessions/{session_id}/report", params={"format": "html"})
    assert r.status_code == 200
    assert r.headers["content-type"].startswith("text/html")
    assert r.text.lstrip().lower().startswith("<!doctype html")

    # the trial's own report page is one click away
    page.get_by_test_id(f"run-trial-link-{trial['trial_id']}").click()
    expect(page.get_by_test_id("report-status")).to_have_text(trial["status"])


def test_builtin_protocol_shows_its_plan_and_aborts_after_confirmation(
        page: Any, server: Server, idle_rig: None) -> None:
    _, code = _subject(server)
    with server.admin as c:
        plan = c.get("/api/protocols/paper-2021").json()["steps"]
    login(page, server, "/#/runs")
    page.get_by_test_id("run-protocol").select_option("paper-2021")
    items = page.get_by_test_id("run-plan").locator("ol.plan li")
    expect(items).to_have_count(len(plan))
    for i, st in enumerate(plan):
        expect(items.nth(i)).to_contain_text({"warmup": "Warm-up", "calibration": "Calibration",
                                              "rest": "Rest", "trial": "Trial"}[st["kind"]])
    page.get_by_test_id("run-subject").select_option(label=code)
    page.get_by_test_id("run-start").click()
    run_id = _run_id(page)
    status = page.get_by_test_id("run-status")
    expect(status).to_have_text("running")

    page.get_by_test_id("run-abort").click()
    dialog = page.locator("#abort-dialog")
    expect(dialog).to_be_visible()
    page.get_by_test_id("run-abort-cancel").click()
    expect(dialog).to_be_hidden()
    with server.admin as c:
        assert c.get(f"/api/protocol-runs/{run_id}").json()["status"] in ("running", "paused")

    page.get_by_test_id("run-abort").click()
    page.get_by_test_id("run-abort-confirm").click()
    expect(status).to_have_text("aborted")
    with server.admin as c:
        run = c.get(f"/api/protocol-runs/{run_id}").json()
    assert run["status"] == "aborted"
    server_statuses = [s["status"] for s in run["steps"]]
    assert server_statuses.count("aborted") == 1
    first_aborted = server_statuses.index("aborted")
    assert set(server_statuses[first_aborted + 1:]) == {"skipped"}
    expect(page.get_by_test_id("run-steps").locator("tr[data-status=skipped]")).to_have_count(
        len(server_statuses) - first_aborted - 1)
    assert _step_statuses(page) == server_statuses
    for control in ("run-pause", "run-resume", "run-abort"):  # nothing to control any more
        expect(page.get_by_test_id(control)).to_be_hidden()


def _decimals(number: str) -> int:
    return len(number.split(".")[1]) if "." in number else 0


def _readouts(page: Any, pattern: re.Pattern[str]) -> list[re.Match[str]]:
    out = []
    for m in MUSCLES:
        el = page.get_by_test_id(f"act-value-{m}")
        expect(el).to_have_text(pattern)
        match = pattern.match(el.inner_text())
        assert match
        out.append(match)
    return out


def test_activations_as_percent_mvc_with_the_sessions_calibration(
        page: Any, server: Server, idle_rig: None) -> None:
    subject_id, code = _subject(server)
    with server.admin as c:
        sess = c.post("/api/sessions", json={"subject_id": subject_id}).json()["id"]
        bare = c.post("/api/sessions", json={"subject_id": subject_id}).json()["id"]
        c.post(f"/api/sessions/{sess}/calibrations",
               json={"rest_v": REST_V, "mvc_v": MVC_V}).raise_for_status()
    login(page, server)
    page.get_by_test_id("trial-subject").select_option(label=code)
    toggle = page.get_by_test_id("activation-mvc")
    page.get_by_test_id("trial-session").select_option(str(bare))
    expect(toggle).to_be_hidden()  # no calibration in that session: volts only
    page.get_by_test_id("trial-session").select_option(str(sess))
    expect(toggle).to_be_visible()
    if toggle.is_checked():
        toggle.uncheck()

    page.get_by_test_id("trial-stop-on-convergence").uncheck()
    page.get_by_test_id("trial-start").click()
    expect(page.get_by_test_id("trial-status")).to_have_text("running")
    page.wait_for_function(
        "() => Number(document.querySelector('[data-testid=activation-plot]').dataset.samples || 0) >= 30")
    page.get_by_test_id("trial-stop").click()
    expect(page.get_by_test_id("trial-status")).to_have_text("stopped")  # no more samples plotted
    plot = page.get_by_test_id("activation-plot")
    expect(plot).to_have_attribute("data-units", "v")

    volts = _readouts(page, VOLTS_TEXT)
    toggle.check()
    expect(plot).to_have_attribute("data-units", "mvc")
    pct = _readouts(page, PCT_TEXT)
    for muscle, v_m, p_m in zip(MUSCLES, volts, pct, strict=True):
        digits = v_m.group(1)
        scale = 1e-6 if v_m.group(2) == "µV" else 1e-3
        v = float(digits) * scale
        decimals = _decimals(digits)
        # shown with three significant digits: the true value is within half a unit of the last
        v_half_unit = 0.5 * 10.0 ** -decimals * scale
        span_v = MVC_V[muscle] - REST_V[muscle]
        expected = 100.0 * (v - REST_V[muscle]) / span_v
        tolerance = 100.0 * v_half_unit / span_v + 0.05 + 1e-9  # + the 0.1 % display step
        assert abs(float(p_m.group(1)) - expected) <= tolerance, \
            f"{muscle}: {p_m.group(0)} shown for {v_m.group(0)}; 100·(v − rest)/(mvc − rest) = {expected:.2f} %"
    toggle.uncheck()
    expect(plot).to_have_attribute("data-units", "v")
    for before, after in zip(volts, _readouts(page, VOLTS_TEXT), strict=True):
        assert after.group(2) == before.group(2)
        # back in volts: the same samples (up to float32 rounding, one display unit at most)
        assert abs(float(after.group(1)) - float(before.group(1))) <= 10.0 ** -_decimals(before.group(1)) + 1e-12
