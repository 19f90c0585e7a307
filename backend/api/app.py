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
import os
import re
import secrets
from collections.abc import AsyncIterator, Awaitable, Callable, MutableMapping
from contextlib import asynccontextmanager
from pathlib import Path
from typing import Any

from fastapi import Depends, FastAPI, HTTPException, Request
from fastapi.openapi.docs import (
    get_redoc_html,
    get_swagger_ui_html,
    get_swagger_ui_oauth2_redirect_html,
)
from fastapi.responses import HTMLResponse
from fastapi.staticfiles import StaticFiles
from sqlalchemy import func, select
from starlette.requests import HTTPConnection

from backend.api import users_cli as users_cli  # re-exported for backend.cli
from backend.api.auth import Passwords, TokenSigner
from backend.api.errors import DB_INT_MAX, DB_INT_MIN, install_error_handlers
from backend.api.live import LiveService
from backend.api.routes import (
    audit,
    auth,
    calibration,
    control,
    display_link,
    exercises,
    health,
    objectives,
    protocol_runs,
    sessions,
    settings_schema,
    subjects,
    tokens,
    trials,
    users,
)
from backend.api.run_manager import ProtocolRunManager
from backend.api.viser_scene import SceneSample, SubjectScene
from backend.api.ws import Broadcaster
from backend.api.ws import router as ws_router
from backend.db.models import ServerSecret, User
from backend.db.session import Database, upgrade
from backend.settings import Settings
from core.telemetry import FIELDS, OBJ_EXTRA_SLOTS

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


# ------------------------------------------------------------------------------ integer range
def _int_or_none(text: str) -> int | None:
    t = text.strip()
    if not t or len(t) > 400 or not (t.lstrip("+-").isdigit()):
        return None
    return int(t)


def check_integer_params(conn: HTTPConnection) -> None:
    """Every path and query parameter that is an integer must fit the database's integer range
    (an id beyond 64 bits once gave a 500): 422 naming the parameter otherwise. Installed as an
    app-wide dependency, so it covers every route, present and future."""
    bad: list[dict[str, Any]] = []
    for where, params in (("path", conn.path_params), ("query", conn.query_params)):
        for name, value in params.items():
            if not isinstance(value, str | int) or isinstance(value, bool):
                continue
            n = value if isinstance(value, int) else _int_or_none(value)
            if n is not None and not (DB_INT_MIN <= n <= DB_INT_MAX):
                bad.append({"loc": [where, name], "type": "less_than_equal" if n > 0 else "greater_than_equal",
                            "msg": f"{name} must be an integer between {DB_INT_MIN} and {DB_INT_MAX} "
                            f"(the database's integer range), got {str(n)[:30]}{'…' if len(str(n)) > 30 else ''}"})
    if bad:
        raise HTTPException(422, bad)


def _bound_integer_params(schema: dict[str, Any]) -> dict[str, Any]:
    """Document :func:`check_integer_params` in the OpenAPI document (min/max on integer
    path and query parameters)."""
    for item in (schema.get("paths") or {}).values():
        for op in item.values():
            if not isinstance(op, dict):
                continue
            for prm in op.get("parameters") or []:
                sch = prm.get("schema") or {}
                variants = sch.get("anyOf") or [sch]
                for v in variants:
                    if v.get("type") == "integer" and prm.get("in") in ("path", "query"):
                        v.setdefault("maximum", DB_INT_MAX)
                        v.setdefault("minimum", DB_INT_MIN)
    return schema


# ------------------------------------------------------------------------------ bootstrap
SECRET_FILE = "secret_key"


def _write_key_file(path: Path, key_hex: str) -> None:
    """Create ``path`` with mode 0600 holding ``key_hex`` (atomically: a temp file, then rename)."""
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600)
    try:
        os.write(fd, (key_hex + "\n").encode("ascii"))
        os.fsync(fd)
    finally:
        os.close(fd)
    os.replace(tmp, path)


def ensure_secret_key(db: Database, settings: Settings) -> bytes:
    """The token signing key, never kept in the database: ``MYOSEEK_SECRET_KEY`` if set, else
    the file ``data_dir/secret_key`` (mode 0600, created on first start). An install that kept
    its key in the database (``server_secrets``) has it moved to the file and the row deleted,
    so its tokens stay valid. A key file readable by others is refused."""
    if settings.secret_key is not None:
        key = settings.secret_key.get_secret_value().encode("utf-8")
        if len(key) < 16:
            raise ValueError("MYOSEEK_SECRET_KEY must be at least 16 characters")
        return key
    path = Path(settings.data_dir) / SECRET_FILE
    with db.session() as s:
        legacy = s.get(ServerSecret, SECRET_NAME)
        if legacy is not None:
            if not path.exists():
                _write_key_file(path, legacy.value)
            s.delete(legacy)
            log.warning("token signing key moved from the database to %s", path)
    if not path.exists():
        _write_key_file(path, secrets.token_hex(32))
    mode = path.stat().st_mode & 0o777
    if mode & 0o077:
        raise ValueError(f"{path} is readable by other users (mode {mode:o}); chmod 600 {path}")
    text = path.read_text().strip()
    try:
        key = bytes.fromhex(text)
    except ValueError:
        key = text.encode("utf-8")
    if len(key) < 16:
        raise ValueError(f"{path} must hold a key of at least 16 bytes (64 hex digits are written)")
    return key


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

    # the objective's extra outputs (e.g. cocontraction) travel in OBJ_EXTRA_SLOTS columns of every
    # row, recorded and exported with the trial (docs/extending.md, "The telemetry layout")
    return RtClient(rig=settings.rig, time_scale=settings.time_scale, ring_seconds=settings.ring_seconds,
                    block=settings.rt_block, obj_extra_slots=OBJ_EXTRA_SLOTS)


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


# ------------------------------------------------------------------------------ API docs
DOCS_ASSETS_URL = "/docs-assets"


def docs_assets_dir() -> str | None:
    """The Swagger UI and ReDoc bundles shipped by the ``fastapi-offline`` package (a
    dependency), or None when it is not installed (then /docs and /redoc are not served)."""
    try:
        import fastapi_offline
    except ImportError:
        return None
    from pathlib import Path

    static = Path(fastapi_offline.__file__).resolve().parent / "static"
    return str(static) if (static / "swagger-ui-bundle.js").is_file() else None


def install_docs(app: FastAPI) -> None:
    """/docs (Swagger UI) and /redoc served with the app's own copies of their scripts, so
    the API documentation works on a lab network without internet access (no CDN)."""
    static = docs_assets_dir()
    if static is None:
        log.warning("fastapi-offline is not installed: /docs and /redoc are not served")
        return
    app.mount(DOCS_ASSETS_URL, StaticFiles(directory=static), name="docs-assets")
    oauth_redirect = app.swagger_ui_oauth2_redirect_url or "/docs/oauth2-redirect"

    # plain Starlette routes, as FastAPI's own /docs and /redoc are: pages, not API operations
    async def swagger_ui(request: Request) -> HTMLResponse:
        root = request.scope.get("root_path", "")
        return get_swagger_ui_html(
            openapi_url=f"{root}{app.openapi_url}", title=f"{app.title} - Swagger UI",
            oauth2_redirect_url=f"{root}{oauth_redirect}",
            swagger_js_url=f"{root}{DOCS_ASSETS_URL}/swagger-ui-bundle.js",
            swagger_css_url=f"{root}{DOCS_ASSETS_URL}/swagger-ui.css",
            swagger_favicon_url=f"{root}{DOCS_ASSETS_URL}/favicon.png",
            swagger_ui_parameters=app.swagger_ui_parameters)

    async def swagger_ui_redirect(_: Request) -> HTMLResponse:
        return get_swagger_ui_oauth2_redirect_html()

    async def redoc(request: Request) -> HTMLResponse:
        root = request.scope.get("root_path", "")
        return get_redoc_html(
            openapi_url=f"{root}{app.openapi_url}", title=f"{app.title} - ReDoc",
            redoc_js_url=f"{root}{DOCS_ASSETS_URL}/redoc.standalone.js",
            redoc_favicon_url=f"{root}{DOCS_ASSETS_URL}/favicon.png", with_google_fonts=False)

    app.add_route("/docs", swagger_ui, include_in_schema=False)
    app.add_route(oauth_redirect, swagger_ui_redirect, include_in_schema=False)
    app.add_route("/redoc", redoc, include_in_schema=False)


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
        passwords = Passwords(settings.argon2_time_cost, settings.argon2_memory_kib,
                              settings.argon2_max_concurrent)
        key = await asyncio.to_thread(ensure_secret_key, db, settings)
        await asyncio.to_thread(ensure_admin, db, settings, passwords)
        owned = rt_client is None
        client = make_rt_client(settings) if owned else rt_client
        live = LiveService(settings, db, client, TokenSigner(key, settings.token_ttl_s), passwords)
        await asyncio.to_thread(live.load_users)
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
            scene = SubjectScene(settings.viser_host or "127.0.0.1", settings.viser_port,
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
        # study automation: the protocol run manager (runs left active become interrupted)
        runs = ProtocolRunManager(live)
        stale = await asyncio.to_thread(runs.mark_interrupted)
        if stale:
            log.warning("protocol runs %s were active when the server stopped: marked interrupted", stale)
        app.state.protocol_runs = runs
        tasks.append(asyncio.create_task(runs.run(), name="myoseek-protocol-runs"))
        host = "localhost" if settings.host in ("0.0.0.0", "::") else settings.host
        print(f"MyoSeek server on rig {settings.rig!r}: console http://{host}:{settings.port}/ - "
              "subject display: in the console, Live page, 'Subject display' (a link and a QR "
              "code with a display token)"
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
            await asyncio.to_thread(runs.shutdown)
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
        dependencies=[Depends(check_integer_params)],
        docs_url=None,  # served by install_docs from local assets
        redoc_url=None,
    )
    app.state.settings = settings

    install_error_handlers(app)

    for r in (health.router, auth.router, users.router, tokens.router, subjects.router,
              sessions.router, trials.router, control.router, display_link.router, audit.router,
              exercises.router, objectives.router, protocol_runs.router, calibration.router,
              settings_schema.router):
        app.include_router(r, prefix="/api")
    app.include_router(ws_router)
    install_docs(app)
    frontend = settings.resolved_frontend_dir()
    if frontend is not None:
        app.mount("/", StaticFiles(directory=frontend, html=True), name="frontend")
    app.add_middleware(BodyLimitMiddleware, max_bytes=settings.max_body_bytes)
    default_openapi = app.openapi

    def openapi() -> dict[str, Any]:
        if app.openapi_schema is None:
            app.openapi_schema = _bound_integer_params(default_openapi())
        return app.openapi_schema

    app.openapi = openapi  # type: ignore[method-assign]
    return app


def serve(rig: str = "sim", host: str | None = None, port: int | None = None,
          viser_port: int | None = None, time_scale: float = 1.0) -> None:
    """Run the server (one uvicorn worker) until interrupted. ``host``, ``port`` and
    ``viser_port`` left None come from ``MYOSEEK_HOST`` / ``MYOSEEK_PORT`` /
    ``MYOSEEK_VISER_PORT`` (or their defaults); other settings from ``MYOSEEK_*``."""
    import uvicorn

    given: dict[str, Any] = {k: v for k, v in (("host", host), ("port", port), ("viser_port", viser_port)) if v is not None}
    settings = Settings(rig=rig, time_scale=time_scale, **given)
    app = create_app(settings)
    install_log_redaction()
    uvicorn.run(app, host=settings.host, port=settings.port, workers=1, log_level="info",
                ws_max_size=1 << 20,
                # frames are small and go to many clients: no per-connection compression
                ws_per_message_deflate=False)
