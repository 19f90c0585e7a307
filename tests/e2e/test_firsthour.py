"""The therapist's first hour (issue 17) in Chromium against the real server: the Live page
knows about protocol runs, choices are remembered per user across signing in again, Esc in a
text field is for the field, RT health reads the recent window, a fault's recovery hint is
shown live, and a stopped trial shows the stored convergence verdict.

Where the server cannot be made to show a state on demand (a healthy loop after a bad start,
a fault that blocks the reset), the status the console polls is rewritten in flight with
Playwright's routing and the live socket is held silent, so the test checks the rendering of
exactly the fields the server sends.
"""

from __future__ import annotations

import json
import re
import secrets
from collections.abc import Callable, Iterator
from typing import Any

import pytest

pytest.importorskip("playwright.sync_api", reason="browser tests need the playwright package")
from playwright.sync_api import expect  # noqa: E402

from tests.e2e.conftest import ADMIN_USER, SCREENSHOTS, Server, login  # noqa: E402

MUSCLES = ("lateral_deltoid", "anterior_deltoid", "biceps_brachii", "pectoralis_major")
LONG_REST = """\
name: e2e-long-rest
description: A 2 s warm-up and a long rest, to watch a run in progress.
steps:
  - warmup: {duration_s: 2, theta_deg: 0, message: "Warm-up"}
  - rest: {duration_s: 3000, message: "Rest"}
"""
THERAPIST = ("therapist-e2e", "therapist-Passw0rd")
LIVE_WS = re.compile(r"/ws/live(\?|$)")  # the socket URL carries ?token=


def _subject(server: Server) -> tuple[int, str]:
    code = f"F{secrets.randbelow(10**6):06d}"
    with server.admin as c:
        r = c.post("/api/subjects", json={"code": code})
        r.raise_for_status()
        return int(r.json()["id"]), code


def _end_runs(server: Server) -> None:
    with server.admin as c:
        for status in ("running", "paused"):
            for run in c.get("/api/protocol-runs", params={"status": status}).json()["items"]:
                c.post(f"/api/protocol-runs/{run['id']}/abort")


@pytest.fixture
def no_run(server: Server) -> Iterator[None]:
    _end_runs(server)
    yield
    _end_runs(server)


def test_live_page_shows_the_protocol_run_and_refuses_start(page: Any, server: Server, no_run: None) -> None:
    subject_id, _ = _subject(server)
    login(page, server)
    start = page.get_by_test_id("trial-start")
    expect(start).to_be_enabled()
    with server.admin as c:
        r = c.post("/api/protocol-runs", json={"protocol_yaml": LONG_REST, "subject_id": subject_id})
        assert r.status_code == 201, r.text
        run_id = r.json()["id"]
    note = page.get_by_test_id("live-run")
    expect(note).to_be_visible(timeout=15_000)
    expect(note).to_contain_text(f"Study run #{run_id}")
    expect(note).to_contain_text("step")
    expect(note).to_contain_text("of 2")
    expect(start).to_be_disabled()
    expect(page.locator("#page-live")).to_contain_text(f"Study run #{run_id} is running")
    # the step shown is the server's current step
    with server.admin as c:
        cur = c.get(f"/api/protocol-runs/{run_id}").json()["current_step"]
    expect(note).to_contain_text(f"step {cur + 1} of 2", timeout=10_000)
    page.screenshot(path=str(SCREENSHOTS / "live-during-run.png"))
    # the Studies page: Start run disabled while the run is active, with the reason
    page.get_by_test_id("runs-nav").click()
    expect(page.get_by_test_id("run-start")).to_be_disabled()
    expect(page.locator("#page-other")).to_contain_text(f"Run #{run_id} is running")
    with server.admin as c:
        c.post(f"/api/protocol-runs/{run_id}/abort").raise_for_status()
    expect(page.get_by_test_id("run-start")).to_be_enabled(timeout=10_000)
    page.get_by_role("link", name="Live", exact=True).click()
    expect(note).to_be_hidden(timeout=10_000)
    expect(start).to_be_enabled()


def test_choices_are_remembered_per_user(page: Any, server: Server) -> None:
    subject_id, code = _subject(server)
    with server.admin as c:
        r = c.post("/api/users", json={"username": THERAPIST[0], "password": THERAPIST[1], "role": "therapist"})
        assert r.status_code in (201, 409), r.text
    login(page, server)
    page.get_by_test_id("trial-subject").select_option(str(subject_id))
    levels = ("low", "high", "medium", "high")
    for m, lvl in zip(MUSCLES, levels, strict=True):
        page.get_by_test_id(f"priority-{m}").select_option(lvl)
    expect(page.get_by_test_id("weights-preview")).to_have_text("[1, 5, 3, 5]")
    page.get_by_role("button", name="Sign out").click()
    # signed out: sign in again as the same user
    page.get_by_test_id("login-username").fill(ADMIN_USER)
    page.get_by_test_id("login-password").fill(server.admin_password)
    page.get_by_test_id("login-submit").click()
    expect(page.get_by_test_id("trial-subject")).to_have_value(str(subject_id))
    for m, lvl in zip(MUSCLES, levels, strict=True):
        expect(page.get_by_test_id(f"priority-{m}")).to_have_value(lvl)
    expect(page.get_by_test_id("weights-preview")).to_have_text("[1, 5, 3, 5]")
    # another user has their own choices (none yet: the defaults)
    page.get_by_role("button", name="Sign out").click()
    page.get_by_test_id("login-username").fill(THERAPIST[0])
    page.get_by_test_id("login-password").fill(THERAPIST[1])
    page.get_by_test_id("login-submit").click()
    page.get_by_test_id("estop").wait_for()
    expect(page.get_by_test_id("weights-preview")).to_have_text("[3, 3, 3, 3]")
    expect(page.get_by_test_id("trial-subject")).to_have_value("")
    # and a new tab of the first user gets theirs back
    other = page.context.new_page()
    try:
        login(other, server)
        expect(other.get_by_test_id("trial-subject")).to_have_value(str(subject_id))
        expect(other.get_by_test_id("weights-preview")).to_have_text("[1, 5, 3, 5]")
    finally:
        other.close()


def test_escape_in_a_text_field_does_not_latch_the_estop(page: Any, server: Server) -> None:
    login(page, server)
    field = page.get_by_test_id("trial-theta0_deg")
    field.click()
    field.press("Escape")
    page.wait_for_timeout(1500)  # an e-stop would have been posted by now
    expect(page.get_by_test_id("estop")).to_have_attribute("data-state", "armed")
    assert server.status()["estop"] is False
    # outside a text field Esc still presses the e-stop (the documented shortcut)
    page.locator("#h-current").click()
    page.keyboard.press("Escape")
    expect(page.get_by_test_id("estop")).to_have_attribute("data-state", "latched")
    assert server.status()["estop"] is True
    server.make_idle()


def _fake_status(page: Any, patch: Callable[[], dict[str, Any]]) -> None:
    """Rewrite every /api/status answer with ``patch()`` (deep-merged one level) and keep the
    live socket silent, so only the faked status drives the header and banners."""
    page.route_web_socket(LIVE_WS, lambda ws: None)

    def handle(route: Any) -> None:
        resp = route.fetch()
        body = resp.json()
        for k, v in patch().items():
            if isinstance(v, dict) and isinstance(body.get(k), dict):
                body[k] = {**body[k], **v}
            else:
                body[k] = v
        route.fulfill(response=resp, body=json.dumps(body), headers={**resp.headers, "content-type": "application/json"})

    page.route("**/api/status", handle)


def test_rt_health_is_green_when_the_recent_window_is_clean(page: Any, server: Server) -> None:
    timing = {"ticks": 20_000_000, "misses": 30_000, "lateness_p99_us": 9000.0, "window_s": 60.0,
              "window_ticks": 120_000, "window_misses": 0, "window_miss_rate": 0.0,
              "window_lateness_p99_us": 45.0}
    state = {"timing": timing}

    _fake_status(page, lambda: {"time_scale": 1, "rt": {"timing": state["timing"]}})
    login(page, server)
    dot = page.locator("#hdr-rt-dot")
    expect(dot).to_have_attribute("data-health", "ok", timeout=10_000)
    expect(page.locator("#hdr-rt")).to_contain_text("0 miss/60 s")
    # 300 misses in the last minute (0.25 %): red, whatever happened at start-up
    state["timing"] = {**timing, "window_misses": 300, "window_miss_rate": 0.0025, "window_lateness_p99_us": 1500.0}
    expect(dot).to_have_attribute("data-health", "bad", timeout=10_000)
    expect(page.locator("#hdr-rt")).to_contain_text("300 miss/60 s")


def test_recovery_hint_of_a_fault_is_shown_live(page: Any, server: Server) -> None:
    state = {"recovery": {"message": "guide the arm back to the plane, 0.48 m to go", "distance_m": 0.48}}
    fault = "end-effector left the workspace (0.40 m from centre, -0.48 m off plane)"
    page.route_web_socket(LIVE_WS, lambda ws: None)

    def handle(route: Any) -> None:
        resp = route.fetch()
        body = resp.json()
        body.update(estop=True, estop_reason=f"fault: {fault}", fault=fault, recovery=state["recovery"])
        route.fulfill(response=resp, body=json.dumps(body), headers={**resp.headers, "content-type": "application/json"})

    page.route("**/api/status", handle)
    login(page, server)
    hint = page.get_by_test_id("estop-recovery")
    expect(hint).to_have_text("To reset: guide the arm back to the plane, 0.48 m to go", timeout=10_000)
    page.get_by_test_id("estop-reset").click()
    in_dialog = page.get_by_test_id("reset-recovery")
    expect(in_dialog).to_contain_text("0.48 m to go")
    state["recovery"] = {"message": "guide the arm back to the plane", "distance_m": 0.12}
    expect(in_dialog).to_have_text("To reset: guide the arm back to the plane (0.12 m to go)", timeout=10_000)
    page.screenshot(path=str(SCREENSHOTS / "reset-recovery.png"))
    page.locator("#reset-dialog").get_by_role("button", name="Cancel").click()
    state["recovery"] = None  # the cause is gone: no hint
    expect(hint).to_be_hidden(timeout=10_000)


def test_a_stopped_trial_shows_the_stored_convergence_verdict(page: Any, server: Server) -> None:
    login(page, server)
    page.get_by_test_id("trial-stop-on-convergence").uncheck()
    page.get_by_test_id("trial-start").click()
    expect(page.get_by_test_id("trial-status")).to_have_text("running")
    # a stale "converged" from the frames must not outlive the stored result
    page.evaluate("() => { window.myoseek.live.trial.converged = true; }")
    page.get_by_test_id("trial-stop").click()
    expect(page.get_by_test_id("trial-status")).to_have_text("stopped")
    tid = page.evaluate("() => window.myoseek.live.trial.id")
    with server.admin as c:
        stored = c.get(f"/api/trials/{tid}").json()
    conv = page.get_by_test_id("trial-convergence")
    if stored["converged"]:
        expect(conv).to_contain_text("Converged")
        expect(conv).to_contain_text("then stopped")
    else:
        expect(conv).to_contain_text("Not converged")
        expect(conv).to_contain_text("stopped by hand")


def test_plot_ticks_read_in_volts_with_a_prefix_and_idle_axes_are_sane(page: Any, server: Server) -> None:
    login(page, server)
    got = page.evaluate("""async () => {
        const { siTick } = await import('/js/plot.js');
        const v = siTick('V');
        return [v(0.000001, 0.0000002), v(0.00012, 0.00002), v(0.0015, 0.0005), v(0, 0.0002), v(2, 0.5)];
    }""")
    assert got == ["1.0 µV", "120 µV", "1.5 mV", "0.0 mV", "2.0 V"], got
    # an empty chart (idle) spans its emptySpan, not the 1e-6 V minimum span of live data
    spans = page.evaluate("() => { const l = window.myoseek.live;"
                          " return [l.jChart, l.actChart].map((c) => c.ring.len ? null : c.yRange(0, 0)); }")
    for span in spans:
        if span is not None:
            assert span[0] == 0 and span[1] >= 1e-3, span


def test_api_docs_render_with_no_network_but_the_server(page: Any, server: Server) -> None:
    """/docs (Swagger UI) draws the API from the server's own assets with everything else
    blocked, as on a lab network without internet."""
    outside: list[str] = []

    def only_the_server(route: Any) -> None:
        if route.request.url.startswith(server.base_url):
            route.continue_()
        else:
            outside.append(route.request.url)
            route.abort()

    page.route("**/*", only_the_server)
    page.goto(server.base_url + "/docs")
    expect(page.locator(".swagger-ui .opblock").first).to_be_visible(timeout=20_000)
    assert page.locator(".swagger-ui .opblock").count() >= 30
    assert outside == [], f"/docs asked the network for {outside}"
