"""The FastAPI application: wiring, start-up, background tasks, ``serve()``.

Start-up (lifespan): run the Alembic migrations; load or create the token signing key; create
the ``admin`` user if the database has no user (random password printed once to stdout, or
``MYOSEEK_ADMIN_PASSWORD``); mark trials left ``running`` as ``interrupted``; start the RT
process (unless a client was injected); start the pump task (recorder + events + status, every
``recorder_interval_s``, in a worker thread), the websocket broadcaster, and the viser subject
display (``viser_port`` 0 disables it). One uvicorn worker only: every worker would run all of
this (and its own RT process).
"""

from __future__ import annotations

import asyncio
import contextlib
import json
import logging
import re
import secrets
from collections.abc import AsyncIterator, Awaitable, Callable, MutableMapping
from contextlib import asynccontextmanager
from typing import Any

from fastapi import FastAPI, Request
from fastapi.exceptions import RequestValidationError
from fastapi.responses import JSONResponse
from fastapi.staticfiles import StaticFiles
from sqlalchemy import func, select

from backend.api import users_cli as users_cli  # re-exported for backend.cli
from backend.api.auth import Passwords, TokenSigner
from backend.api.live import ApiError, FieldError, LiveService
from backend.api.routes import (
    audit,
    auth,
    control,
    exercises,
    health,
    sessions,
    subjects,
    tokens,
    trials,
    users,
)
from backend.api.viser_scene import SceneSample, SubjectScene
from backend.api.ws import Broadcaster
from backend.api.ws import router as ws_router
from backend.db.models import ServerSecret, User
from backend.db.session import Database, upgrade
from backend.rt.telemetry import FIELDS
from backend.settings import Settings

log = logging.getLogger(__name__)

SECRET_NAME = "token_signing_key"
ADMIN_USERNAME = "admin"

Scope = MutableMapping[str, Any]
Message = MutableMapping[str, Any]
Receive = Callable[[], Awaitable[Message]]
Send = Callable[[Message], Awaitable[None]]
ASGIApp = Callable[[Scope, Receive, Send], Awaitable[None]]


# ------------------------------------------------------------------------------ log hygiene
_SECRET_RE = re.compile(r"((?:token|access_token|password|secret)=)[^&\s\"']+", re.IGNORECASE)


class RedactSecretsFilter(logging.Filter):
    """Replaces ``token=...``/``password=...`` values in log records (uvicorn logs websocket
    paths with their query string, which carries the token)."""

    def filter(self, record: logging.LogRecord) -> bool:
        try:
            text = record.getMessage()
        except Exception:
            return True
        if _SECRET_RE.search(text):
            record.msg = _SECRET_RE.sub(r"\1***", text)
            record.args = ()
        return True


def install_log_redaction() -> None:
    """Attach :class:`RedactSecretsFilter` to uvicorn's loggers (idempotent)."""
    for name in ("uvicorn.access", "uvicorn.error", "uvicorn"):
        lg = logging.getLogger(name)
        if not any(isinstance(f, RedactSecretsFilter) for f in lg.filters):
            lg.addFilter(RedactSecretsFilter())


# ------------------------------------------------------------------------------ body limit
class BodyLimitMiddleware:
    """Refuses request bodies above ``max_bytes`` with 413, before the app reads them.

    A declared Content-Length is checked up front; a body without one (chunked) is read up to
    the limit and replayed to the app.
    """

    def __init__(self, app: ASGIApp, max_bytes: int) -> None:
        self.app = app
        self.max_bytes = max_bytes

    async def _reply(self, send: Send, status: int, detail: str) -> None:
        body = json.dumps({"detail": detail}).encode()
        await send({"type": "http.response.start", "status": status,
                    "headers": [(b"content-type", b"application/json"),
                                (b"content-length", str(len(body)).encode()),
                                (b"connection", b"close")]})
        await send({"type": "http.response.body", "body": body})

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] != "http":
            await self.app(scope, receive, send)
            return
        headers = dict(scope.get("headers") or [])
        declared = headers.get(b"content-length")
        too_big = f"request body larger than {self.max_bytes} bytes"
        if declared is not None:
            try:
                n = int(declared)
            except ValueError:
                await self._reply(send, 400, "invalid Content-Length")
                return
            if n > self.max_bytes:
                await self._reply(send, 413, too_big)
                return
            await self.app(scope, receive, send)
            return
        if scope.get("method") in ("GET", "HEAD", "OPTIONS", "DELETE") and b"transfer-encoding" not in headers:
            await self.app(scope, receive, send)
            return
        buffered: list[Message] = []
        total = 0
        while True:
            msg = await receive()
            if msg["type"] != "http.request":
                buffered.append(msg)
                break
            total += len(msg.get("body", b""))
            if total > self.max_bytes:
                await self._reply(send, 413, too_big)
                return
            buffered.append(msg)
            if not msg.get("more_body", False):
                break

        async def replay() -> Message:
            if buffered:
                return buffered.pop(0)
            return await receive()

        await self.app(scope, replay, send)


# ------------------------------------------------------------------------------ bootstrap
def ensure_secret_key(db: Database, settings: Settings) -> bytes:
    """The token signing key: ``MYOSEEK_SECRET_KEY`` if set, else the one kept in the
    database (created on first start), so login tokens survive restarts."""
    if settings.secret_key is not None:
        key = settings.secret_key.get_secret_value().encode("utf-8")
        if len(key) < 16:
            raise ValueError("MYOSEEK_SECRET_KEY must be at least 16 characters")
        return key
    with db.session() as s:
        row = s.get(ServerSecret, SECRET_NAME)
        if row is None:
            row = ServerSecret(name=SECRET_NAME, value=secrets.token_hex(32))
            s.add(row)
        value = row.value
    return bytes.fromhex(value)


def ensure_admin(db: Database, settings: Settings, passwords: Passwords) -> str | None:
    """Create ``admin`` when the database has no user. Returns the generated password (also
    printed once to stdout), or None when nothing was generated."""
    with db.session() as s:
        if (s.scalar(select(func.count()).select_from(User)) or 0) > 0:
            return None
        generated = None
        if settings.admin_password is not None:
            password = settings.admin_password.get_secret_value()
        else:
            password = generated = secrets.token_urlsafe(12)
        s.add(User(username=ADMIN_USERNAME, password_hash=passwords.hash(password), role="admin"))
    if generated is not None:
        print(
            f"MyoSeek: created user '{ADMIN_USERNAME}' with password: {generated}\n"
            "         (shown only now; change it with `myoseek users passwd admin`)",
            flush=True,
        )
    return generated


def make_rt_client(settings: Settings) -> Any:
    from backend.rt.process import RtClient

    return RtClient(rig=settings.rig, time_scale=settings.time_scale, ring_seconds=settings.ring_seconds,
                    block=settings.rt_block)


def _scene_source(live: LiveService) -> Callable[[], SceneSample | None]:
    th, p, pd = FIELDS["theta_rad"].start, FIELDS["p_m"].start, FIELDS["p_des_m"].start

    def source() -> SceneSample | None:
        row = live.rt.latest()
        msg = live.snapshot().display_message or None
        if row is None:
            return SceneSample(None, None, None, msg)
        return SceneSample(theta_rad=float(row[th]), p_m=(float(row[p]), float(row[p + 1])),
                           p_des_m=(float(row[pd]), float(row[pd + 1])), message=msg)

    return source


# ------------------------------------------------------------------------------ the app
def create_app(settings: Settings | None = None, rt_client: Any = None) -> FastAPI:
    """The MyoSeek server app. ``rt_client``: an object following the ``RtClient`` contract
    (tests inject a fake); default: a real RT process on ``settings.rig``, owned by the app."""
    settings = settings or Settings()
    install_log_redaction()

    @asynccontextmanager
    async def lifespan(app: FastAPI) -> AsyncIterator[None]:
        await asyncio.to_thread(upgrade, settings.database_url)
        db = Database(settings.database_url)
        passwords = Passwords(settings.argon2_time_cost, settings.argon2_memory_kib)
        key = await asyncio.to_thread(ensure_secret_key, db, settings)
        await asyncio.to_thread(ensure_admin, db, settings, passwords)
        owned = rt_client is None
        client = make_rt_client(settings) if owned else rt_client
        live = LiveService(settings, db, client, TokenSigner(key, settings.token_ttl_s), passwords)
        interrupted = await asyncio.to_thread(live.mark_interrupted)
        if interrupted:
            log.warning("trials %s were running when the server stopped: marked interrupted", interrupted)
        if owned or not live.rt.alive:
            await asyncio.to_thread(client.start)
        broadcaster = Broadcaster(live, settings.ws_rate_hz)
        app.state.live = live
        app.state.broadcaster = broadcaster
        scene: SubjectScene | None = None
        if settings.viser_port:
            scene = SubjectScene(settings.viser_host or settings.host, settings.viser_port,
                                 _scene_source(live), live.ellipse_a_m, live.ellipse_b_m,
                                 settings.viser_rate_hz)
            live.viser_port = await asyncio.to_thread(scene.start)
        app.state.scene = scene

        async def pump_loop() -> None:
            while True:
                try:
                    await asyncio.to_thread(live.pump_once)
                except Exception:
                    log.exception("pump failed")
                await asyncio.sleep(settings.recorder_interval_s)

        tasks = [asyncio.create_task(pump_loop(), name="myoseek-pump"),
                 asyncio.create_task(broadcaster.run(), name="myoseek-broadcaster")]
        host = "localhost" if settings.host in ("0.0.0.0", "::") else settings.host
        print(f"MyoSeek server on rig {settings.rig!r}: console http://{host}:{settings.port}/ - "
              f"subject display http://{host}:{settings.port}/display.html?token=OBSERVER_TOKEN"
              + (f" (viser scene http://{host}:{live.viser_port}/)" if live.viser_port else ""),
              flush=True)
        try:
            yield
        finally:
            for t in tasks:
                t.cancel()
            for t in tasks:
                with contextlib.suppress(asyncio.CancelledError, Exception):
                    await t
            if scene is not None:
                await asyncio.to_thread(scene.stop)
            live.stopping = True
            if owned:
                await asyncio.to_thread(client.shutdown)
            await asyncio.to_thread(live.pump_once)
            await asyncio.to_thread(live.shutdown)
            db.dispose()

    app = FastAPI(
        title="MyoSeek control server",
        version="0.1.0",
        description="Trials, subjects and live telemetry of the MyoSeek rig. Bearer tokens from "
        "POST /api/auth/token (or API tokens); observers are read-only.",
        lifespan=lifespan,
    )
    app.state.settings = settings

    @app.exception_handler(ApiError)
    async def _api_error(_: Request, exc: ApiError) -> JSONResponse:
        if isinstance(exc, FieldError) and exc.field:
            loc = ["body", *exc.field.split(".")]
            return JSONResponse({"detail": [{"loc": loc, "msg": exc.message, "type": "value_error"}]},
                                status_code=exc.status)
        return JSONResponse({"detail": exc.message}, status_code=exc.status)

    @app.exception_handler(RequestValidationError)
    async def _invalid(_: Request, exc: RequestValidationError) -> JSONResponse:
        # loc/msg/type only: the echoed input may hold a password or a non-JSON NaN.
        detail = [{"loc": list(e.get("loc", ())), "msg": str(e.get("msg", "")),
                   "type": str(e.get("type", "value_error"))} for e in exc.errors()]
        return JSONResponse({"detail": detail}, status_code=422)

    for r in (health.router, auth.router, users.router, tokens.router, subjects.router,
              sessions.router, trials.router, control.router, audit.router, exercises.router):
        app.include_router(r, prefix="/api")
    app.include_router(ws_router)
    # study automation: /api/protocol-runs, session calibration and report, the run manager
    from backend.protocols.service import install as install_study

    install_study(app)
    frontend = settings.resolved_frontend_dir()
    if frontend is not None:
        app.mount("/", StaticFiles(directory=frontend, html=True), name="frontend")
    app.add_middleware(BodyLimitMiddleware, max_bytes=settings.max_body_bytes)
    return app


def serve(rig: str = "sim", host: str = "127.0.0.1", port: int = 8000, viser_port: int = 8080,
          time_scale: float = 1.0) -> None:
    """Run the server (one uvicorn worker) until interrupted. Other settings from ``MYOSEEK_*``."""
    import uvicorn

    settings = Settings(rig=rig, host=host, port=port, viser_port=viser_port, time_scale=time_scale)
    app = create_app(settings)
    install_log_redaction()
    uvicorn.run(app, host=host, port=port, workers=1, log_level="info", ws_max_size=1 << 20,
                # frames are small and go to many clients: no per-connection compression
                ws_per_message_deflate=False)
