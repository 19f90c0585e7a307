"""/docs and /redoc work without internet: every script, stylesheet and icon they reference is
served by the app itself (from the fastapi-offline package), none comes from another host."""

from __future__ import annotations

import re
from collections.abc import Callable
from typing import Any

import pytest

ASSET_RE = re.compile(r"""(?:src|href)\s*=\s*["']([^"']+)["']|url\s*:\s*["']([^"']+)["']""")


def _assets(html: str) -> list[str]:
    return [a or b for a, b in ASSET_RE.findall(html)]


@pytest.mark.parametrize("page", ["/docs", "/redoc"])
def test_api_docs_reference_only_local_assets_and_they_are_served(
        make_sqlite_server: Callable[..., Any], page: str) -> None:
    with make_sqlite_server() as srv:
        r = srv.client.get(page)
        assert r.status_code == 200, r.text
        refs = _assets(r.text)
        scripts = [u for u in refs if u.endswith(".js")]
        assert scripts, f"{page} references no script: {r.text[:400]}"
        for url in refs:
            assert not re.match(r"^(https?:)?//", url), f"{page} loads {url} from another host"
            assert url.startswith("/"), url
            got = srv.client.get(url)
            assert got.status_code == 200, f"{page}: {url} -> HTTP {got.status_code}"
            if url.endswith(".js"):
                assert len(got.content) > 100_000, f"{url} is not a real bundle ({len(got.content)} B)"
        assert srv.client.get("/openapi.json").status_code == 200


def test_docs_page_names_the_openapi_document(make_sqlite_server: Callable[..., Any]) -> None:
    with make_sqlite_server() as srv:
        html = srv.client.get("/docs").text
        assert "/openapi.json" in html
        assert "cdn" not in html.lower() and "googleapis" not in html.lower()
