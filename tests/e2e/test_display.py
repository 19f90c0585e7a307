"""The subject display (second screen) in Chromium, with an observer token only.

The paper's display is a blue ellipse, a blue target dot P_des and a red dot P; the screenshot
must contain exactly those colours on a calm background, and the overlay must show the
message the therapist sets between trials.
"""

from __future__ import annotations

import io
from pathlib import Path
from typing import Any

import numpy as np
import pytest

pytest.importorskip("playwright.sync_api", reason="browser tests need the playwright package")
from PIL import Image  # noqa: E402
from playwright.sync_api import expect  # noqa: E402

from tests.e2e.conftest import Server, login  # noqa: E402

OBSERVER = ("display-e2e", "observer-Passw0rd")
VIEW = {"width": 1280, "height": 800}


def _observer_token(server: Server) -> str:
    with server.admin as c:
        r = c.post("/api/users", json={"username": OBSERVER[0], "password": OBSERVER[1], "role": "observer"})
        assert r.status_code in (201, 409), r.text
    return server.token(*OBSERVER)


def _colour_masks(png: bytes) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    img = np.asarray(Image.open(io.BytesIO(png)).convert("RGB")).astype(int)
    r, g, b = img[..., 0], img[..., 1], img[..., 2]
    red = (r > 200) & (g < 110) & (b < 110)
    blue = (b > 200) & (r < 110) & (g > 70) & (g < 190)
    dark = (r < 40) & (g < 40) & (b < 50)
    return red, blue, dark


@pytest.fixture
def running_trial(server: Server) -> Any:
    server.make_idle()
    with server.admin as c:
        r = c.post("/api/trials", json={"weights": [1, 5, 3, 5], "stop_on_convergence": False,
                                        "max_duration_s": 120})
        assert r.status_code == 201, r.text
        trial = r.json()
    yield trial
    server.make_idle()
    with server.admin as c:
        c.post("/api/display", json={"message": None})


def test_subject_display_shows_ellipse_and_both_dots(browser: Any, server: Server, running_trial: Any,
                                                     screenshots: Path) -> None:
    token = _observer_token(server)
    context = browser.new_context(viewport=VIEW)
    page = context.new_page()
    errors: list[str] = []
    page.on("pageerror", lambda exc: errors.append(str(exc)))
    try:
        page.goto(f"{server.base_url}/display.html?token={token}")
        page.wait_for_function(
            "() => { const v = window.myoseekDisplay && window.myoseekDisplay.view;"
            " return !!(v && v.p && v.pDes); }", timeout=20_000)
        assert "token=" not in page.url, "the token must not stay in the address bar"
        expect(page.get_by_test_id("display-overlay")).to_be_hidden()
        expect(page.get_by_test_id("display-notice")).to_be_hidden()
        # two animation frames: the latest positions are painted
        page.evaluate("() => new Promise(r => requestAnimationFrame(() => requestAnimationFrame(r)))")
        png = page.screenshot(path=str(screenshots / "subject-display.png"))
        red, blue, dark = _colour_masks(png)
        h, w = red.shape
        assert red.sum() > 100, f"red P dot: {int(red.sum())} red pixels"
        assert blue.sum() > 1000, f"blue ellipse and P_des: {int(blue.sum())} blue pixels"
        ys, xs = np.nonzero(blue)
        assert xs.max() - xs.min() > 0.3 * min(w, h), "the blue ellipse spans the screen centre"
        assert dark.mean() > 0.8, "nothing else on screen: a dark, calm background"

        # the overlay between trials, set by the therapist, seen by the subject
        with server.admin as c:
            c.post("/api/display", json={"message": "Rest"}).raise_for_status()
        overlay = page.get_by_test_id("display-overlay")
        expect(overlay).to_be_visible()
        expect(overlay).to_have_text("Rest")
        page.screenshot(path=str(screenshots / "subject-display-rest.png"))
        with server.admin as c:
            c.post("/api/display", json={"message": None}).raise_for_status()
        expect(overlay).to_be_hidden()
    finally:
        context.close()
    assert not errors, f"JavaScript errors on the display: {errors}"


def test_subject_display_without_token_explains_what_it_needs(browser: Any, server: Server) -> None:
    context = browser.new_context(viewport=VIEW)
    page = context.new_page()
    try:
        page.goto(f"{server.base_url}/display.html")
        notice = page.get_by_test_id("display-notice")
        expect(notice).to_contain_text("token")
        expect(notice).to_contain_text("Subject display")  # where to get one: the console's button
    finally:
        context.close()


def test_console_subject_display_button_opens_the_display_with_a_display_token(
        page: Any, server: Server) -> None:
    login(page, server)
    page.get_by_test_id("subject-display").click()
    dialog = page.get_by_test_id("display-dialog")
    expect(dialog).to_be_visible()
    url = page.get_by_test_id("display-link-url").input_value()
    assert "/display.html?token=" in url and "OBSERVER_TOKEN" not in url
    qr = page.get_by_test_id("display-qr")
    expect(qr).to_be_visible()
    page.wait_for_function("() => { const i = document.querySelector('[data-testid=display-qr]');"
                           " return i && i.complete && i.naturalWidth > 100; }")
    with page.context.expect_page() as popup_info:
        page.get_by_test_id("display-open").click()
    display = popup_info.value
    display.wait_for_function(
        "() => { const v = window.myoseekDisplay && window.myoseekDisplay.view;"
        " return !!(v && v.p && v.pDes); }", timeout=20_000)
    assert "token=" not in display.url
    expect(display.get_by_test_id("display-notice")).to_be_hidden()
    # the display's token is the observer one of the link, not the therapist's
    role = display.evaluate(
        "async () => (await (await fetch('/api/auth/me', {headers: {Authorization: 'Bearer '"
        " + sessionStorage.getItem('myoseek.display.token')}})).json()).role")
    assert role == "observer"
    display.close()


def test_start_up_line_says_where_the_display_link_is(server: Server) -> None:
    if server.log_path is None:
        pytest.skip("the server was started elsewhere (MYOSEEK_E2E_BASE_URL): its start-up line is not ours to read")
    line = next((ln for ln in server.log_path.read_text(errors="replace").splitlines()
                 if ln.startswith("MyoSeek server on rig")), None)
    assert line is not None, server.log_tail()
    assert "OBSERVER_TOKEN" not in line and "Subject display" in line, line
