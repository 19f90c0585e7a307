"""Safety and integrity (issue 10): the e-stop without the database, late commands, retried
trial ends and reconciliation, identities, the signing key, login throttling, websocket token
re-checks. Every test here failed before its fix."""

from __future__ import annotations

import contextlib
import os
import threading
import time
from collections.abc import Iterator
from typing import Any

import pytest
from sqlalchemy import create_engine, delete, select
from starlette.websockets import WebSocketDisconnect

from backend.db.models import AuditEvent, ServerSecret, Trial
from tests.api.conftest import ADMIN_PASSWORD, PASSWORD, FakeRtClient, Server


# ----------------------------------------------------------------------------- helpers
@contextlib.contextmanager
def database_unreachable(srv: Server, tmp_path: Any) -> Iterator[None]:
    """Every session of the server fails to connect (as during a PostgreSQL restart)."""
    maker = srv.live.db.sessionmaker
    bad = create_engine(f"sqlite:///{tmp_path}/no/such/dir/x.db")
    maker.configure(bind=bad)
    try:
        yield
    finally:
        maker.configure(bind=srv.live.db.engine)
        bad.dispose()


def _auth(tok: str) -> dict[str, str]:
    return {"Authorization": f"Bearer {tok}"}


def _trial(srv: Server, tid: int) -> Trial:
    with srv.live.db.sessionmaker() as s:
        t = s.get(Trial, tid)
        assert t is not None
        return t


def _audit(srv: Server, action: str) -> list[AuditEvent]:
    with srv.live.db.sessionmaker() as s:
        return list(s.scalars(select(AuditEvent).where(AuditEvent.action == action)))


# ----------------------------------------------------------------------------- e-stop
def test_estop_is_answered_and_latched_with_the_database_unreachable(server: Server, tmp_path) -> None:
    tok = server.token()
    r = server.client.post("/api/trials", json={"weights": [1, 5, 3, 5]}, headers=_auth(tok))
    assert r.status_code == 201
    server.advance(1.0)
    reason = "pedal " + "x" * 494  # 500 characters, and a field the schema does not know
    with database_unreachable(server, tmp_path):
        r = server.client.post("/api/estop", json={"reason": reason, "source": "foot pedal"},
                               headers=_auth(tok))
        assert r.status_code == 200, r.text
        assert r.json()["estop"] is True
        assert server.fake.estop and server.fake.trial is None  # latched, trial ended on the RT
        assert server.fake.estops[-1].startswith("pedal xxx") and len(server.fake.estops[-1]) < 260
        server.advance(1.0)  # pumps: the trial_ended event and the audit entry wait
        assert server.live.pending_writes["audit"] >= 1
        assert server.live.pending_writes["events"] >= 1
    server.advance(0.5)
    assert server.live.pending_writes == {"audit": 0, "events": 0}
    assert _trial(server, 1).status == "aborted"
    stored = [e for e in _audit(server, "estop") if e.username == "admin"]
    assert len(stored) == 1 and stored[0].details["reason"] == reason  # the whole reason kept
    assert stored[0].details["ok"] is True


@pytest.mark.parametrize("body", [b"", b"not json at all", b"[1, 2]", b'{"reason": 5}',
                                  b'{"source": "foot pedal"}', b'"a plain string"', b"\xff\xfe"])
def test_estop_accepts_any_body(make_sqlite_server, body: bytes) -> None:
    with make_sqlite_server() as srv:
        r = srv.client.post("/api/estop", content=body, headers=srv.headers())
        assert r.status_code == 200, r.text
        assert r.json()["estop"] is True


def test_estop_needs_a_controller_token_even_from_memory(server: Server) -> None:
    assert server.client.post("/api/estop").status_code == 401
    assert server.client.post("/api/estop", headers=_auth("v1.forged.token")).status_code == 401
    obs = server.add_user("screen", "observer")
    assert server.client.post("/api/estop", headers=obs).status_code == 403
    assert server.fake.estops == []


def test_estop_never_waits_behind_a_command_in_flight(server: Server) -> None:
    h = server.headers()
    held = threading.Event()
    release = threading.Event()

    def in_flight() -> None:  # a command waiting for its answer holds the gateway
        with server.live.rt._lock:
            held.set()
            release.wait(5.0)

    th = threading.Thread(target=in_flight)
    th.start()
    try:
        assert held.wait(2.0)
        t0 = time.monotonic()
        r = server.client.post("/api/estop", json={"reason": "now"}, headers=h)
        elapsed = time.monotonic() - t0
    finally:
        release.set()
        th.join(5.0)
    assert r.status_code == 200 and elapsed < 3.0, elapsed  # the held command lasts 5 s


def test_websocket_estop_with_the_database_unreachable(server: Server, tmp_path) -> None:
    tok = server.token()
    server.client.post("/api/trials", json={"weights": [1, 1, 1, 1]}, headers=_auth(tok))
    server.advance(0.5)
    with server.client.websocket_connect(f"/ws/live?token={tok}") as ws:
        assert ws.receive_json()["type"] == "hello"
        with database_unreachable(server, tmp_path):
            ws.send_json({"type": "estop", "id": 7, "reason": "r" * 1000, "source": "foot pedal"})
            for _ in range(200):
                m = ws.receive_json()
                if m["type"] in ("ack", "error"):
                    break
            assert m["type"] == "ack" and m["id"] == 7 and m["estop"] is True, m
            assert server.fake.estop and server.fake.trial is None
            server.advance(0.5)
    server.advance(0.5)
    assert _trial(server, 1).status == "aborted"
    assert [e.details["reason"] for e in _audit(server, "estop")] == ["r" * 1000]


def _control_reply(ws: Any) -> dict[str, Any]:
    for _ in range(2000):
        m = ws.receive_json()
        if m["type"] in ("ack", "error"):
            return m
    raise AssertionError("no ack or error")


def test_websocket_estop_is_answered_before_a_control_message_that_waits(server: Server) -> None:
    tok = server.token()
    server.client.post("/api/trials", json={"weights": [1, 1, 1, 1]}, headers=_auth(tok))
    lock = server.live._control_lock
    with server.client.websocket_connect(f"/ws/live?token={tok}") as ws:
        lock.acquire()  # a control action in progress: the stop below waits for it
        unblock = threading.Timer(10.0, lock.release)  # only if the e-stop never came first
        unblock.start()
        try:
            ws.send_json({"type": "stop", "id": 1})
            ws.send_json({"type": "estop", "id": 2, "reason": "pedal"})
            first = _control_reply(ws)
            assert first["id"] == 2 and first["type"] == "ack" and first["estop"] is True, first
        finally:
            if unblock.is_alive():
                unblock.cancel()
                lock.release()
        second = _control_reply(ws)
        assert second["id"] == 1
    assert server.fake.estop


def test_an_oversize_websocket_estop_still_latches(server: Server) -> None:
    tok = server.token()
    with server.client.websocket_connect(f"/ws/live?token={tok}") as ws:
        ws.send_json({"type": "set_weights", "id": 1, "weights": [1, 1, 1, 1], "pad": "x" * 20_000})
        err = _control_reply(ws)
        assert err["type"] == "error" and "too long" in err["error"]
        ws.send_json({"reason": "r" * 20_000, "type": "estop", "id": 2})  # type after the long text
        ack = _control_reply(ws)
        assert ack["type"] == "ack" and ack["id"] == 2 and ack["estop"] is True, ack
    assert server.fake.estop


def test_an_api_token_e_stops_after_a_restart_with_the_database_down(server: Server, tmp_path) -> None:
    from backend.api.auth import UserCache

    tok = server.client.post("/api/tokens", json={"name": "pedal"}, headers=server.headers()).json()["token"]
    revoked = server.client.post("/api/tokens", json={"name": "old"}, headers=server.headers()).json()
    assert server.client.delete(f"/api/tokens/{revoked['id']}", headers=server.headers()).status_code < 300
    server.live.users = UserCache()  # a restarted server: only what start-up loads
    server.live.load_users()
    with database_unreachable(server, tmp_path):
        assert server.client.post("/api/estop", json={}, headers=_auth(tok)).status_code == 200
        assert server.client.post("/api/estop", json={}, headers=_auth(revoked["token"])).status_code == 503
    assert server.fake.estop


def test_a_hung_token_look_up_does_not_hold_up_a_cached_e_stop(server: Server, monkeypatch) -> None:
    import backend.api.deps as deps

    release = threading.Event()
    entered = threading.Semaphore(0)

    def hung(live: Any, token: str | None) -> None:
        entered.release()
        release.wait(30)
        return None

    monkeypatch.setattr(deps, "resolve_token", hung)
    h = server.headers()  # cached: answered from memory
    threads = [threading.Thread(target=lambda: server.client.post(
        "/api/estop", json={}, headers=_auth("not-a-known-token"))) for _ in range(8)]
    for t in threads:
        t.start()
    try:
        for _ in range(2):  # the look-up threads are all stuck
            assert entered.acquire(timeout=10)
        got: dict[str, Any] = {}
        cached = threading.Thread(target=lambda: got.update(r=server.client.post(
            "/api/estop", json={"reason": "cached"}, headers=h)))
        cached.start()
        cached.join(10)  # generous; the stuck look-ups hold out for 30 s
        assert "r" in got and got["r"].status_code == 200
        assert server.fake.estop
    finally:
        release.set()
        for t in threads:
            t.join(30)


def test_postgresql_connects_time_out(monkeypatch) -> None:
    import backend.db.session as session_mod

    seen: dict[str, Any] = {}
    monkeypatch.setattr(session_mod, "create_engine", lambda url, **kw: seen.update(kw) or object())
    session_mod.make_engine("postgresql+psycopg://u@127.0.0.1:1/x")
    assert seen["connect_args"] == {"connect_timeout": 3}


def test_a_permanently_refused_audit_entry_is_dropped_not_retried_forever(server: Server, caplog) -> None:
    server.live.audit_later("ghost", "ghost.action")
    server.live._outbox[-1]["user_id"] = 999_999  # no such user: a foreign-key violation
    server.live.audit_later("server", "kept.action")
    with caplog.at_level("ERROR", logger="backend.api.live"):
        server.advance(0.5)
    assert server.live.pending_writes["audit"] == 0
    assert [e.action for e in _audit(server, "kept.action")] == ["kept.action"]
    assert _audit(server, "ghost.action") == []
    assert any("ghost.action" in r.getMessage() and "dropped" in r.getMessage() for r in caplog.records)


def test_retries_back_off_and_warn_once_while_the_database_is_down(server: Server, tmp_path, caplog) -> None:
    attempts = 0
    real = server.live.db.session

    def counting() -> Any:
        nonlocal attempts
        attempts += 1
        return real()

    server.live.db.session = counting  # type: ignore[method-assign]
    server.live.audit_later("server", "waits")
    with database_unreachable(server, tmp_path), caplog.at_level("WARNING", logger="backend.api.live"):
        server.advance(3.0, step_s=0.1)  # 30 pumps, 10 per second
        warnings = [r for r in caplog.records if "audit" in r.getMessage()]
        assert len(warnings) == 1, [r.getMessage() for r in warnings]
        assert attempts <= 6, attempts  # 0.25, 0.5, 1, 2 s waits: not one attempt per pump
        assert server.live.pending_writes["audit"] == 1
    server.advance(2.5)
    assert server.live.pending_writes["audit"] == 0 and _audit(server, "waits")


# ----------------------------------------------------------------------------- late commands
class TimingOutStart(FakeRtClient):
    """Takes a start_trial, but its answer arrives after the server gave up (CommandTimeout)."""

    def send(self, cmd: dict[str, Any], timeout_s: float = 2.0) -> dict[str, Any]:
        ack = super().send(cmd, timeout_s)
        if cmd.get("type") == "start_trial":
            from backend.rt.channel import CommandTimeout

            raise CommandTimeout(f"no answer to command 'start_trial' within {timeout_s:g} s")
        return ack


def test_a_start_whose_answer_timed_out_is_cancelled_never_a_ghost_trial(make_sqlite_server) -> None:
    from tests.api.conftest import VirtualClock

    clock = VirtualClock()
    with make_sqlite_server(fake=TimingOutStart(clock=clock), clock=clock) as srv:
        h = srv.headers()
        r = srv.client.post("/api/trials", json={"weights": [1, 5, 3, 5]}, headers=h)
        assert r.status_code == 503, r.text
        srv.advance(1.0)
        assert srv.fake.trial is None  # cancelled on the RT side: the robot does not move
        with srv.live.db.sessionmaker() as s:
            assert list(s.scalars(select(Trial))) == []
        srv.fake.__class__ = FakeRtClient  # answers arrive again: the next start works
        assert srv.client.post("/api/trials", json={"weights": [1, 5, 3, 5]}, headers=h).status_code == 201


class LateStart(FakeRtClient):
    """The RT process answers a start_trial: it arrived after its deadline and was dropped."""

    def send(self, cmd: dict[str, Any], timeout_s: float = 2.0) -> dict[str, Any]:
        if cmd.get("type") == "start_trial":
            self.commands.append(cmd)
            return {"ok": False, "late": True, "error": "command 'start_trial' reached the RT "
                    "process after its deadline and was dropped"}
        return super().send(cmd, timeout_s)


def test_a_start_the_rt_dropped_as_late_is_503_not_409(make_sqlite_server) -> None:
    with make_sqlite_server(fake=LateStart()) as srv:
        r = srv.client.post("/api/trials", json={"weights": [1, 5, 3, 5]}, headers=srv.headers())
        assert r.status_code == 503, r.text


def test_a_trial_the_rt_runs_without_a_database_row_is_stopped(make_sqlite_server) -> None:
    with make_sqlite_server(status_interval_s=1e-3) as srv:
        h = srv.headers()
        assert srv.client.post("/api/trials", json={"weights": [1, 5, 3, 5]}, headers=h).status_code == 201
        srv.advance(1.0)
        assert srv.fake.trial is not None
        with srv.live.db.session() as s:  # e.g. a timed-out start whose cancel was lost
            s.execute(delete(Trial).where(Trial.id == 1))
        srv.advance(1.0)
        assert srv.fake.trial is None
        assert {"type": "stop", "trial_id": 1} in srv.fake.commands
        assert [e.target for e in _audit(srv, "trial.reconciled")] == ["trial:1"]


class StampedResets(FakeRtClient):
    """Numbers its e-stops like the e-stop word and refuses a reset older than the newest."""

    seq = 0

    def estop_seq(self) -> int:
        return self.seq

    def latch_estop(self, reason: str, timeout_s: float = 0.5) -> bool:
        self.seq += 1
        return super().latch_estop(reason, timeout_s)

    def send(self, cmd: dict[str, Any], timeout_s: float = 2.0) -> dict[str, Any]:
        if cmd.get("type") == "reset" and int(cmd.get("estop_seq", self.seq)) < self.seq:
            return {"ok": False, "error": "an e-stop was posted after this reset was sent"}
        return super().send(cmd, timeout_s)


def test_a_reset_waiting_for_the_control_lock_does_not_undo_a_later_e_stop(make_sqlite_server) -> None:
    with make_sqlite_server(fake=StampedResets()) as srv:
        h = srv.headers()
        assert srv.client.post("/api/estop", json={"reason": "first"}, headers=h).status_code == 200
        result: dict[str, Any] = {}
        stamped = threading.Event()
        real_seq = srv.live.rt.estop_seq
        srv.live.rt.estop_seq = lambda: (real_seq(), stamped.set())[0]  # type: ignore[method-assign]
        with srv.live._control_lock:  # the reset is accepted, then waits behind a control action
            t = threading.Thread(target=lambda: result.update(
                r=srv.client.post("/api/estop/reset", headers=h)))
            t.start()
            assert stamped.wait(10)  # the reset took its stamp ...
            # ... and an e-stop is pressed (and reported latched) while it waits
            assert srv.client.post("/api/estop", json={"reason": "second"}, headers=h).status_code == 200
        t.join(10)
        assert result["r"].status_code == 409, result["r"].text
        assert srv.fake.estop and srv.live.snapshot().estop


# ----------------------------------------------------------------------------- trial ends
def test_a_trial_end_that_could_not_be_stored_is_retried_with_its_result(server: Server, tmp_path) -> None:
    h = server.headers()
    r = server.client.post("/api/trials", json={"weights": [1, 5, 3, 5], "max_duration_s": 5,
                                                "stop_on_convergence": False}, headers=h)
    assert r.status_code == 201
    server.advance(1.0)
    with database_unreachable(server, tmp_path):
        server.advance(5.0)  # the trial completes on the RT while nothing can be stored
        assert server.fake.trial is None
    server.advance(2.5)  # the next retry, after the back-off
    t = _trial(server, 1)
    assert t.status == "completed" and t.duration_s == pytest.approx(5.0, abs=0.01)
    assert server.client.post("/api/trials", json={"weights": [1, 1, 1, 1]}, headers=h).status_code == 201


def test_reconciliation_closes_a_trial_the_rt_no_longer_runs(make_server) -> None:
    with make_server(status_interval_s=1e-3) as server:
        _reconciliation_closes(server)


def _reconciliation_closes(server: Server) -> None:
    h = server.headers()
    assert server.client.post("/api/trials", json={"weights": [1, 5, 3, 5]}, headers=h).status_code == 201
    server.advance(1.0)
    server.live.reconcile_grace_s = 0.0
    server.fake.trial = None  # the RT forgot the trial and said nothing (a lost event)
    # a few pumps: the status the comparison reads is refreshed on the pump's own (wall) interval
    for _ in range(20):
        server.advance(0.5)
        t = _trial(server, 1)
        if t.status != "running":
            break
    assert t.status == "aborted" and "no longer runs" in (t.fault or "")
    assert [e.target for e in _audit(server, "trial.reconciled")] == ["trial:1"]
    assert server.client.post("/api/trials", json={"weights": [1, 1, 1, 1]}, headers=h).status_code == 201


def test_reconciliation_leaves_a_trial_the_rt_still_runs(make_sqlite_server) -> None:
    with make_sqlite_server(status_interval_s=1e-3) as server:
        h = server.headers()
        server.client.post("/api/trials", json={"weights": [1, 5, 3, 5]}, headers=h)
        server.live.reconcile_grace_s = 0.0
        server.advance(3.0)
        assert _trial(server, 1).status == "running"


# ----------------------------------------------------------------------------- identity
def test_a_deleted_users_token_never_logs_in_as_a_later_user_with_the_same_id(make_sqlite_server) -> None:
    with make_sqlite_server() as srv:
        admin = srv.headers()
        old = srv.add_user("alice", "therapist")
        assert srv.client.get("/api/auth/me", headers=old).json()["id"] == 2
        assert srv.client.delete("/api/users/2", headers=admin).status_code == 204
        r = srv.client.post("/api/users", json={"username": "bob", "password": PASSWORD, "role": "admin"},
                            headers=admin)
        assert r.status_code == 201 and r.json()["id"] == 2  # SQLite reused the id
        assert srv.client.get("/api/auth/me", headers=old).status_code == 401
        assert srv.client.post("/api/estop", headers=old).status_code == 401


def test_signing_key_lives_in_a_0600_file_not_in_the_database(make_server) -> None:
    with make_server() as srv:
        path = os.path.join(srv.live.settings.data_dir, "secret_key")
        assert os.stat(path).st_mode & 0o777 == 0o600
        with srv.live.db.sessionmaker() as s:
            assert list(s.scalars(select(ServerSecret))) == []


def test_a_key_kept_in_the_database_by_an_older_install_moves_to_the_file(make_server) -> None:
    from backend.api.app import SECRET_NAME
    from backend.api.auth import TokenSigner

    legacy_hex = "ab" * 32
    with make_server() as srv:
        path = os.path.join(srv.live.settings.data_dir, "secret_key")
        with srv.live.db.session() as s:
            s.add(ServerSecret(name=SECRET_NAME, value=legacy_hex))
        os.remove(path)
    with make_server() as srv2:
        with open(path) as f:
            assert f.read().strip() == legacy_hex
        with srv2.live.db.sessionmaker() as s:
            assert s.get(ServerSecret, SECRET_NAME) is None
        from backend.db.models import User

        with srv2.live.db.sessionmaker() as s:
            admin = s.get(User, 1)
            tok = TokenSigner(bytes.fromhex(legacy_hex), 3600).issue(1, admin.token_epoch, salt=admin.token_salt)
        assert srv2.client.get("/api/auth/me", headers=_auth(tok)).status_code == 200


def test_a_key_file_readable_by_others_is_refused(make_sqlite_server, tmp_path) -> None:
    with make_sqlite_server() as srv:
        path = os.path.join(srv.live.settings.data_dir, "secret_key")
    os.chmod(path, 0o644)
    try:
        with pytest.raises(ValueError, match="chmod 600"), make_sqlite_server():
            pass
    finally:
        os.chmod(path, 0o600)


# ----------------------------------------------------------------------------- login guard
def test_guard_backs_off_exponentially_per_address() -> None:
    from backend.api.auth import LoginGuard

    now = [0.0]
    g = LoginGuard(address_free=3, account_free=100, base_delay_s=1.0, max_delay_s=60.0,
                   clock=lambda: now[0])
    for _ in range(3):
        assert g.retry_after_s("admin", "10.0.0.9") is None
        g.failure("admin", "10.0.0.9")
    assert g.retry_after_s("admin", "10.0.0.9") == pytest.approx(1.0)
    now[0] = 1.0
    assert g.retry_after_s("admin", "10.0.0.9") is None
    g.failure("admin", "10.0.0.9")
    assert g.retry_after_s("admin", "10.0.0.9") == pytest.approx(2.0)
    for _ in range(20):
        g.failure("admin", "10.0.0.9")
    assert g.retry_after_s("admin", "10.0.0.9") == pytest.approx(60.0)  # capped
    assert g.retry_after_s("admin", "10.0.0.7") is None  # another address is not slowed
    assert g.retry_after_s("admin", "127.0.0.1") is None  # nor the machine itself


def test_guard_never_lets_strangers_lock_out_a_known_address_or_loopback() -> None:
    from backend.api.auth import LoginGuard

    now = [0.0]
    g = LoginGuard(address_free=5, account_free=10, clock=lambda: now[0])
    g.success("thera", "192.168.1.20")  # the therapist's workstation signed in before
    for i in range(200):  # a distributed guess: many addresses, a few tries each
        ip = f"10.1.{i // 250}.{i % 250}"
        if g.retry_after_s("thera", ip) is None:
            g.failure("thera", ip)
    assert g.retry_after_s("thera", "10.9.9.9") is not None  # strangers now wait
    assert g.retry_after_s("thera", "192.168.1.20") is None
    assert g.retry_after_s("thera", "127.0.0.1") is None
    assert g.retry_after_s("thera", "::1") is None


def test_guard_counts_loopback_per_username_with_a_short_cap() -> None:
    from backend.api.auth import LoginGuard

    now = [0.0]
    g = LoginGuard(address_free=2, loopback_max_delay_s=5.0, clock=lambda: now[0])
    for _ in range(30):
        g.failure("mallory", "127.0.0.1")  # a local process hammering another name
    assert g.retry_after_s("admin", "127.0.0.1") is None
    for _ in range(30):
        g.failure("admin", "127.0.0.1")
    assert g.retry_after_s("admin", "127.0.0.1") == pytest.approx(5.0)


def test_guard_limits_attempts_per_address() -> None:
    from backend.api.auth import LoginGuard

    now = [0.0]
    g = LoginGuard(attempts_per_min=3, clock=lambda: now[0])
    assert [g.retry_after_s(f"u{i}", "10.0.0.1") for i in range(3)] == [None] * 3
    assert g.retry_after_s("u9", "10.0.0.1") == pytest.approx(60.0)
    now[0] = 60.0
    assert g.retry_after_s("u9", "10.0.0.1") is None


def test_seven_wrong_passwords_do_not_lock_the_admin_out_for_minutes(server: Server) -> None:
    from tests.api.conftest import VirtualClock

    clock = VirtualClock()
    clock.t_s = 1000.0
    server.live.throttle._clock = clock  # the guard's waits pass on a virtual clock, not in sleeps
    for _ in range(7):
        r = server.client.post("/api/auth/token", data={"username": "admin", "password": "wrong-pass"})
        if r.status_code == 429:
            assert int(r.headers["retry-after"]) <= 5
            clock.advance(float(r.headers["retry-after"]))
    r = server.client.post("/api/auth/token", data={"username": "admin", "password": ADMIN_PASSWORD})
    if r.status_code == 429:
        wait = int(r.headers["retry-after"])
        assert wait <= 8
        clock.advance(wait)
        r = server.client.post("/api/auth/token", data={"username": "admin", "password": ADMIN_PASSWORD})
    assert r.status_code == 200


def test_an_anonymous_caller_cannot_keep_the_admin_out_of_the_machine(make_sqlite_server) -> None:
    from fastapi.testclient import TestClient

    with make_sqlite_server() as srv:
        attacker = TestClient(srv.app, client=("203.0.113.7", 40000))
        for _ in range(30):
            attacker.post("/api/auth/token", data={"username": "admin", "password": "guess-guess"})
        local = TestClient(srv.app, client=("127.0.0.1", 40001))
        r = local.post("/api/auth/token", data={"username": "admin", "password": ADMIN_PASSWORD})
        assert r.status_code == 200, r.text
        assert attacker.post("/api/auth/token",
                             data={"username": "admin", "password": ADMIN_PASSWORD}).status_code == 429


def test_a_huge_username_is_refused_before_hashing_and_not_stored(server: Server) -> None:
    r = server.client.post("/api/auth/token", data={"username": "u" * 500_000, "password": "x"})
    assert r.status_code == 422
    assert "at most 64" in r.json()["detail"][0]["msg"]
    assert _audit(server, "auth.login_failed") == []


def test_concurrent_hashes_are_capped() -> None:
    from backend.api.auth import HashBusy, Passwords

    pw = Passwords(time_cost=1, memory_kib=1024, max_concurrent=1, busy_timeout_s=0.05)
    h = pw.hash("secret-secret")
    pw._slots.acquire()  # another login is hashing
    try:
        with pytest.raises(HashBusy):
            pw.verify(h, "secret-secret")
    finally:
        pw._slots.release()
    assert pw.verify(h, "secret-secret")


def test_login_is_503_with_retry_after_while_every_hash_slot_is_busy(server: Server) -> None:
    slots = server.live.passwords._slots
    server.live.passwords.busy_timeout_s = 0.05
    taken = 0
    while slots.acquire(blocking=False):
        taken += 1
    try:
        r = server.client.post("/api/auth/token", data={"username": "admin", "password": ADMIN_PASSWORD})
    finally:
        for _ in range(taken):
            slots.release()
    assert r.status_code == 503 and r.headers["retry-after"] == "1"


# ----------------------------------------------------------------------------- websocket tokens
def test_websocket_of_a_disabled_user_is_closed_4401(server: Server, monkeypatch) -> None:
    import backend.api.ws as ws_mod

    monkeypatch.setattr(ws_mod, "TOKEN_RECHECK_S", 0.1)
    admin = server.headers()
    server.add_user("thera", "therapist")
    tok = server.token("thera", PASSWORD)
    with server.client.websocket_connect(f"/ws/live?token={tok}") as ws:
        assert ws.receive_json()["type"] == "hello"
        assert server.client.patch("/api/users/2", json={"disabled": True}, headers=admin).status_code == 200
        with pytest.raises(WebSocketDisconnect) as exc:
            for _ in range(1000):
                ws.receive_json()
        assert exc.value.code == 4401


# ----------------------------------------------------------------------------- CLI
def test_myoseek_host_and_ports_are_not_overridden_by_cli_defaults(monkeypatch) -> None:
    import uvicorn

    import backend.api.app as app_mod
    from backend.cli import main

    seen: dict[str, Any] = {}
    monkeypatch.setattr(app_mod, "create_app", lambda settings: seen.setdefault("settings", settings))
    monkeypatch.setattr(uvicorn, "run", lambda app, **kw: seen.update(kw))
    monkeypatch.setenv("MYOSEEK_HOST", "0.0.0.0")
    monkeypatch.setenv("MYOSEEK_PORT", "8123")
    monkeypatch.setenv("MYOSEEK_VISER_PORT", "0")
    assert main(["serve"]) in (0, None)
    assert seen["host"] == "0.0.0.0" and seen["port"] == 8123
    assert seen["settings"].viser_port == 0
    main(["serve", "--host", "127.0.0.2", "--port", "9000"])
    assert seen["host"] == "127.0.0.2" and seen["port"] == 9000


def test_websocket_connects_and_streams_while_the_database_is_unreachable(server: Server, tmp_path) -> None:
    tok = server.token()
    with database_unreachable(server, tmp_path), server.client.websocket_connect(f"/ws/live?token={tok}") as ws:
        assert ws.receive_json()["type"] == "hello"
        ws.send_json({"type": "stop", "id": 1})
        for _ in range(200):
            m = ws.receive_json()
            if m["type"] == "error":
                break
        assert m["status"] == 503 and "e-stop" in m["error"]
        assert ws.receive_json()["type"] in ("telemetry", "pong")  # still streaming


def test_creating_a_user_while_every_hash_slot_is_busy_is_503_not_500(server: Server) -> None:
    h = server.headers()
    slots = server.live.passwords._slots
    server.live.passwords.busy_timeout_s = 0.05
    taken = 0
    while slots.acquire(blocking=False):
        taken += 1
    try:
        r = server.client.post("/api/users", json={"username": "new1", "password": PASSWORD, "role": "observer"},
                               headers=h)
    finally:
        for _ in range(taken):
            slots.release()
    assert r.status_code == 503 and r.headers["retry-after"] == "1", r.text


# ----------------------------------------------------------------------------- deployment
def test_the_data_dir_follows_the_database_file_not_the_working_directory(tmp_path, monkeypatch) -> None:
    from backend.settings import Settings

    monkeypatch.delenv("MYOSEEK_DATA_DIR", raising=False)
    (tmp_path / "elsewhere").mkdir()
    monkeypatch.chdir(tmp_path / "elsewhere")
    s = Settings(database_url=f"sqlite:///{tmp_path / 'lab' / 'myoseek.db'}")
    assert s.data_dir == tmp_path / "lab"
    monkeypatch.setenv("XDG_DATA_HOME", str(tmp_path / "xdg"))
    assert Settings(database_url="postgresql+psycopg://u@h/db").data_dir == tmp_path / "xdg" / "myoseek"
    assert Settings(database_url="postgresql+psycopg://u@h/db", data_dir=tmp_path).data_dir == tmp_path


def test_the_container_image_makes_viser_reachable_through_its_port_mapping() -> None:
    from pathlib import Path

    root = Path(__file__).resolve().parents[2]
    docker = (root / "Dockerfile").read_text()
    assert "MYOSEEK_VISER_HOST=0.0.0.0" in docker
    assert "-p 127.0.0.1:8080:8080" in docker.splitlines()[1]
    compose = (root / "docker-compose.yml").read_text()
    lines = compose.splitlines()
    at = next(i for i, line in enumerate(lines) if line.strip() == "cap_add:")
    assert "SCHED_FIFO" in lines[at - 1]  # the comment sits on the capability it explains
