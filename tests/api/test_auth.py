"""Authentication: login tokens, API tokens, roles, throttling, bootstrap, users CLI."""

from __future__ import annotations

import io
import logging

import pytest

from backend.api.app import RedactSecretsFilter
from backend.api.auth import TokenSigner, hash_api_token, new_api_token
from backend.api.usercmd import main as users_main
from tests.api.conftest import ADMIN_PASSWORD, PASSWORD, Server

KEY = b"k" * 32


def test_signed_token_round_trip_and_tampering() -> None:
    s = TokenSigner(KEY, ttl_s=100)
    tok = s.issue(7, epoch=2, now_s=1000)
    c = s.verify(tok, now_s=1050)
    assert c is not None and (c.user_id, c.epoch, c.expires_at_s) == (7, 2, 1100)
    assert s.verify(tok, now_s=1100) is None  # expired at iat + ttl
    head, payload, sig = tok.split(".")
    admin_payload = s.issue(1, epoch=2, now_s=1000).split(".")[1]
    assert s.verify(f"{head}.{admin_payload}.{sig}", now_s=1050) is None  # payload swapped
    assert s.verify(TokenSigner(b"x" * 32, 100).issue(7, 2, now_s=1000), now_s=1050) is None  # other key
    assert s.verify(f"{head}.{payload}.{sig[:-2]}AA", now_s=1050) is None
    assert s.verify("garbage", now_s=1050) is None


def test_signer_refuses_short_keys() -> None:
    with pytest.raises(ValueError, match="at least 16 bytes"):
        TokenSigner(b"short", 60)


def test_api_tokens_are_random_and_stored_as_sha256() -> None:
    import hashlib

    plain, digest, prefix = new_api_token()
    assert plain.startswith("mys_") and len(plain) >= 40
    assert digest == hashlib.sha256(plain.encode()).hexdigest() == hash_api_token(plain)
    assert plain.startswith(prefix) and len(prefix) < 16
    assert new_api_token()[0] != plain


def test_login_contract_and_me(server: Server) -> None:
    r = server.client.post("/api/auth/token", data={"username": "admin", "password": ADMIN_PASSWORD})
    assert r.status_code == 200
    body = r.json()
    assert body["token_type"] == "bearer" and body["access_token"]
    me = server.client.get("/api/auth/me", headers={"Authorization": f"Bearer {body['access_token']}"})
    assert me.json() == {"id": 1, "username": "admin", "role": "admin", "token_kind": "login"}


def test_wrong_password_and_unknown_user_are_401(server: Server) -> None:
    for user, pw in (("admin", "wrong-password"), ("nobody", "whatever-123")):
        r = server.client.post("/api/auth/token", data={"username": user, "password": pw})
        assert r.status_code == 401
        assert r.headers["www-authenticate"] == "Bearer"


def test_repeated_bad_logins_are_throttled_with_retry_after(server: Server) -> None:
    for _ in range(5):
        assert server.client.post("/api/auth/token",
                                  data={"username": "admin", "password": "nope-nope"}).status_code == 401
    r = server.client.post("/api/auth/token", data={"username": "admin", "password": ADMIN_PASSWORD})
    assert r.status_code == 429  # even the right password: the key is locked for the window
    assert 1 <= int(r.headers["retry-after"]) <= 300


def test_bad_token_kinds_are_401(server: Server) -> None:
    for tok in ("v1.abc.def", "mys_notarealtoken", "nonsense"):
        r = server.client.get("/api/status", headers={"Authorization": f"Bearer {tok}"})
        assert r.status_code == 401


def test_api_token_lifecycle_and_revocation(server: Server) -> None:
    h = server.headers()
    r = server.client.post("/api/tokens", json={"name": "study script"}, headers=h)
    assert r.status_code == 201
    created = r.json()
    plain = created["token"]
    api = {"Authorization": f"Bearer {plain}"}
    assert server.client.get("/api/auth/me", headers=api).json()["token_kind"] == "api"
    listed = server.client.get("/api/tokens", headers=h).json()["items"]
    assert [t["prefix"] for t in listed] == [created["prefix"]]
    assert all("token" not in t and "token_hash" not in t for t in listed)  # plaintext only once
    assert server.client.delete(f"/api/tokens/{created['id']}", headers=h).status_code == 200
    assert server.client.get("/api/auth/me", headers=api).status_code == 401
    assert server.client.get("/api/tokens", headers=h).json()["items"] == []


def test_expired_api_token_fails(server: Server) -> None:
    from datetime import timedelta

    from backend.db.models import ApiToken, utcnow

    h = server.headers()
    created = server.client.post("/api/tokens", json={"name": "short", "expires_in_s": 60}, headers=h).json()
    api = {"Authorization": f"Bearer {created['token']}"}
    assert server.client.get("/api/status", headers=api).status_code == 200
    with server.live.db.session() as s:
        s.get(ApiToken, created["id"]).expires_at = utcnow() - timedelta(seconds=1)
    assert server.client.get("/api/status", headers=api).status_code == 401


def test_admin_creates_tokens_for_others_therapists_only_for_themselves(server: Server) -> None:
    therapist = server.add_user("thera", "therapist")
    server.add_user("screen", "observer")
    r = server.client.post("/api/tokens", json={"name": "display", "user_id": 3}, headers=server.headers())
    assert r.status_code == 201 and r.json()["user_id"] == 3
    obs = {"Authorization": f"Bearer {r.json()['token']}"}
    assert server.client.get("/api/auth/me", headers=obs).json()["role"] == "observer"
    assert server.client.post("/api/tokens", json={"name": "x", "user_id": 1},
                              headers=therapist).status_code == 403
    # a therapist sees only their own tokens and cannot revoke the admin-made one
    assert server.client.get("/api/tokens", headers=therapist).json()["items"] == []
    assert server.client.delete(f"/api/tokens/{r.json()['id']}", headers=therapist).status_code == 404


def test_password_change_and_disable_end_existing_logins(server: Server) -> None:
    h = server.headers()
    tok = server.add_user("thera", "therapist")
    assert server.client.get("/api/status", headers=tok).status_code == 200
    server.client.patch("/api/users/2", json={"password": "another-pass-1"}, headers=h)
    assert server.client.get("/api/status", headers=tok).status_code == 401
    tok2 = server.headers("thera", "another-pass-1")
    server.client.patch("/api/users/2", json={"disabled": True}, headers=h)
    assert server.client.get("/api/status", headers=tok2).status_code == 401
    r = server.client.post("/api/auth/token", data={"username": "thera", "password": "another-pass-1"})
    assert r.status_code == 401


def test_admin_cannot_lock_themselves_out(server: Server) -> None:
    h = server.headers()
    assert server.client.patch("/api/users/1", json={"disabled": True}, headers=h).status_code == 409
    assert server.client.patch("/api/users/1", json={"role": "observer"}, headers=h).status_code == 409
    assert server.client.delete("/api/users/1", headers=h).status_code == 409


def test_user_crud_validation(server: Server) -> None:
    h = server.headers()
    r = server.client.post("/api/users", json={"username": "x", "password": "short", "role": "boss"}, headers=h)
    assert r.status_code == 422
    fields = {tuple(e["loc"]) for e in r.json()["detail"]}
    assert {("body", "username"), ("body", "password"), ("body", "role")} <= fields
    assert all("input" not in e for e in r.json()["detail"])  # the password is not echoed
    server.add_user("thera", "therapist")
    dup = server.client.post("/api/users", json={"username": "THERA", "password": PASSWORD}, headers=h)
    assert dup.status_code == 409
    assert server.client.delete("/api/users/2", headers=h).status_code == 204
    assert server.client.get("/api/users/2", headers=h).status_code == 404


def test_tokens_survive_a_restart_with_a_generated_key(make_server) -> None:
    with make_server() as srv:
        h = srv.headers()
    with make_server() as srv2:
        assert srv2.client.get("/api/auth/me", headers=h).status_code == 200


def test_admin_created_once_with_random_password_printed(make_server, capsys) -> None:
    with make_server(admin_password=None) as srv:
        out = capsys.readouterr().out
        line = [ln for ln in out.splitlines() if "created user 'admin'" in ln]
        assert len(line) == 1
        password = line[0].split("password: ")[1].strip()
        assert len(password) >= 12
        assert srv.client.post("/api/auth/token", data={"username": "admin", "password": password}).status_code == 200
    with make_server(admin_password=None):
        assert "created user" not in capsys.readouterr().out


def test_log_filter_redacts_tokens() -> None:
    rec = logging.LogRecord("uvicorn.error", logging.INFO, __file__, 1,
                            '%s - "WebSocket %s" [accepted]', ("1.2.3.4", "/ws/live?token=mys_SECRET&x=1"), None)
    RedactSecretsFilter().filter(rec)
    assert "SECRET" not in rec.getMessage() and "token=***" in rec.getMessage()


def test_users_cli_add_list_passwd_disable(db_url: str, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("MYOSEEK_ARGON2_TIME_COST", "1")
    monkeypatch.setenv("MYOSEEK_ARGON2_MEMORY_KIB", "1024")
    out = io.StringIO()
    assert users_main(["--database-url", db_url, "add", "Alice", "--role", "observer"],
                      stdin=io.StringIO("secret-pass-1\n"), stdout=out) == 0
    assert users_main(["--database-url", db_url, "add", "alice"], stdin=io.StringIO("secret-pass-1\n"),
                      stdout=out) == 1
    assert users_main(["--database-url", db_url, "add", "bob"], stdin=io.StringIO("short\n"), stdout=out) == 2
    assert users_main(["--database-url", db_url, "passwd", "alice"], stdin=io.StringIO("secret-pass-2\n"),
                      stdout=out) == 0
    assert users_main(["--database-url", db_url, "disable", "alice"], stdout=out) == 0
    listing = io.StringIO()
    assert users_main(["--database-url", db_url, "list"], stdout=listing) == 0
    assert "alice" in listing.getvalue() and "observer" in listing.getvalue() and "disabled" in listing.getvalue()
    assert users_main(["--database-url", db_url, "passwd", "nobody"], stdin=io.StringIO("x" * 10 + "\n"),
                      stdout=out) == 1
    from backend.api import users_cli

    assert users_cli(["--database-url", db_url, "enable", "alice"]) == 0
