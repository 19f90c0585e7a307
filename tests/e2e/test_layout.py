"""The E-STOP is in view and clickable at every console width from 768 px up and on a tablet
in both orientations, on every page, scrolled to the bottom, with the e-stop banner showing.

"In view" is measured, not assumed: the button's bounding box lies inside the viewport, the
element at its centre is the button itself (nothing covers it), and the page does not scroll
sideways (a header wider than the window is what hid it at 1280 and 1366 px).
"""

from __future__ import annotations

from typing import Any

import pytest

pytest.importorskip("playwright.sync_api", reason="browser tests need the playwright package")

from tests.e2e.conftest import ADMIN_USER, SCREENSHOTS, Server  # noqa: E402

DESKTOPS = [(768, 1024), (1024, 768), (1280, 800), (1366, 768), (1920, 1080)]
# iPad (768×1024) and a 10.9" tablet (820×1180), portrait and landscape, touch
TABLETS = [(768, 1024), (1024, 768), (820, 1180), (1180, 820)]
PAGES = ["#/live", "#/subjects", "#/runs", "#/trials"]


def _open(browser: Any, server: Server, width: int, height: int, tablet: bool) -> tuple[Any, Any]:
    token = server.token()
    ctx = browser.new_context(viewport={"width": width, "height": height}, has_touch=tablet,
                              is_mobile=tablet, device_scale_factor=2 if tablet else 1)
    # signed in as a tab of the console would be (the login form itself is tested elsewhere)
    ctx.add_init_script(
        f"sessionStorage.setItem('myoseek.token', {token!r});"
        f"sessionStorage.setItem('myoseek.user', {ADMIN_USER!r});")
    page = ctx.new_page()
    page.set_default_timeout(15_000)
    return ctx, page


def _assert_estop_in_view(page: Any, where: str) -> None:
    vw, vh = page.evaluate("[window.innerWidth, window.innerHeight]")
    box = page.get_by_test_id("estop").bounding_box()
    assert box is not None, f"{where}: the e-stop is not rendered"
    assert box["x"] >= 0 and box["y"] >= 0, f"{where}: e-stop at {box}, viewport {vw}×{vh}"
    assert box["x"] + box["width"] <= vw and box["y"] + box["height"] <= vh, (
        f"{where}: e-stop {box} reaches outside the viewport {vw}×{vh}")
    assert box["width"] >= 44 and box["height"] >= 44, f"{where}: e-stop too small to hit: {box}"
    hit = page.evaluate(
        "([x, y]) => { const el = document.elementFromPoint(x, y);"
        " return !!el && !!el.closest('[data-testid=estop]'); }",
        [box["x"] + box["width"] / 2, box["y"] + box["height"] / 2])
    assert hit, f"{where}: something covers the e-stop at its centre"
    scroll_w = page.evaluate("document.documentElement.scrollWidth")
    assert scroll_w <= vw, f"{where}: the page is {scroll_w} px wide in a {vw} px window"


@pytest.mark.parametrize(("width", "height", "tablet"),
                         [(w, h, False) for w, h in DESKTOPS] + [(w, h, True) for w, h in TABLETS],
                         ids=[f"{w}x{h}" for w, h in DESKTOPS] + [f"tablet-{w}x{h}" for w, h in TABLETS])
def test_estop_is_in_view_at_every_width(browser: Any, server: Server, width: int, height: int,
                                          tablet: bool) -> None:
    server.make_idle()
    ctx, page = _open(browser, server, width, height, tablet)
    try:
        page.goto(server.base_url + "/#/live")
        page.get_by_test_id("estop").wait_for()
        for route in PAGES:
            page.evaluate("(h) => { window.location.hash = h; }", route)
            page.wait_for_timeout(300)
            _assert_estop_in_view(page, f"{width}×{height} {route} top")
            page.evaluate("window.scrollTo(0, document.documentElement.scrollHeight)")
            page.wait_for_timeout(100)
            _assert_estop_in_view(page, f"{width}×{height} {route} scrolled to the bottom")
        SCREENSHOTS.mkdir(parents=True, exist_ok=True)
        page.evaluate("window.scrollTo(0, 0)")
        page.screenshot(path=str(SCREENSHOTS / f"estop-{'tablet-' if tablet else ''}{width}x{height}.png"))
    finally:
        ctx.close()


def test_estop_stays_in_view_while_latched(browser: Any, server: Server) -> None:
    """With the e-stop banner shown (header + banner taller), at the narrowest width."""
    server.make_idle()
    ctx, page = _open(browser, server, 768, 1024, False)
    try:
        page.goto(server.base_url + "/#/live")
        page.get_by_test_id("estop").click()
        page.get_by_test_id("estop-banner").wait_for()
        page.evaluate("window.scrollTo(0, document.documentElement.scrollHeight)")
        _assert_estop_in_view(page, "768×1024 latched, scrolled")
        banner = page.get_by_test_id("estop-banner").bounding_box()
        assert banner is not None and 0 <= banner["y"] < 1024, f"the e-stop banner scrolled away: {banner}"
    finally:
        ctx.close()
        server.make_idle()
