"""POST /api/display/link: a read-only display token, the display URL carrying it, a QR code of
exactly that URL; observers cannot make one, and the token cannot control anything."""

from __future__ import annotations

from collections.abc import Callable
from typing import Any
from urllib.parse import parse_qs, urlparse

import segno


def test_display_link_gives_an_observer_token_in_the_url_and_its_qr_code(
        make_sqlite_server: Callable[..., Any]) -> None:
    with make_sqlite_server() as srv:
        assert srv.client.post("/api/display/link").status_code == 401
        r = srv.client.post("/api/display/link", headers=srv.headers())
        assert r.status_code == 201, r.text
        link = r.json()
        url = urlparse(link["url"])
        assert url.path == "/display.html"
        assert parse_qs(url.query)["token"] == [link["token"]]
        assert link["token"] != "OBSERVER_TOKEN" and len(link["token"]) > 30
        assert link["local_only"] is False  # "testserver" is a name another device may resolve
        # the QR code is the URL's, not some other text
        assert link["qr_svg"].startswith("data:image/svg+xml")
        assert link["qr_svg"] == segno.make(link["url"], error="m").svg_data_uri(scale=4, border=2)
        display = {"Authorization": f"Bearer {link['token']}"}
        me = srv.client.get("/api/auth/me", headers=display).json()
        assert me["role"] == "observer" and me["username"] == "subject-display"
        assert srv.client.get("/api/status", headers=display).status_code == 200
        assert srv.client.post("/api/estop/reset", headers=display).status_code == 403
        assert srv.client.post("/api/display", json={"message": "x"}, headers=display).status_code == 403
        # a second link reuses the display user and makes another token
        again = srv.client.post("/api/display/link", headers=srv.headers()).json()
        assert again["token"] != link["token"]
        # opened as http://127.0.0.1:8000 on a server bound to 127.0.0.1: this computer only
        local = srv.client.post("/api/display/link", headers={**srv.headers(), "host": "127.0.0.1:8000"})
        assert local.json()["url"].startswith("http://127.0.0.1:8000/display.html?token=")
        assert local.json()["local_only"] is True


def test_observers_cannot_make_display_links_and_bad_lifetimes_are_named(
        make_sqlite_server: Callable[..., Any]) -> None:
    with make_sqlite_server() as srv:
        obs = srv.add_user("watcher", "observer")
        assert srv.client.post("/api/display/link", headers=obs).status_code == 403
        r = srv.client.post("/api/display/link", json={"expires_in_s": 5}, headers=srv.headers())
        assert r.status_code == 422
        assert r.json()["detail"][0]["loc"][-1] == "expires_in_s"
