"""Websocket ``/ws/live``: telemetry fan-out and control messages.

One :class:`Broadcaster` task builds a frame ``ws_rate_hz`` times a second from
``rt.latest()`` and the live state, serialises it once, and drops the text into every
client's :class:`Mailbox` (one slot for the latest frame plus a queue for replies). Each
client has its own sender task; a slow client only ever loses frames, it never holds up the
broadcaster, the other clients or the recorder.

Frames: see docs/INTERFACES.md ("Web contract"); besides those fields a frame carries
``server_time`` (Unix s when it was built) and ``seq``. Control messages from therapists and
admins (``set_weights``, ``stop``, ``estop``) go through the same code and validation as the
REST routes and are answered with ``{"type": "ack", ...}`` or
``{"type": "error", "error": ..., "field": ...}``; an optional ``"id"`` is echoed back.
"""

from __future__ import annotations

import asyncio
import contextlib
import json
import logging
import math
import time
from collections import deque
from typing import Any

from fastapi import APIRouter, HTTPException, WebSocket
from pydantic import ValidationError
from starlette.websockets import WebSocketDisconnect

from backend.api.auth import Principal
from backend.api.deps import principal_for_estop, resolve_token, run_estop_thread
from backend.api.live import ApiError, LiveService, flag_names
from backend.api.schemas import WeightsUpdate, validation_errors_to_field
from core.telemetry import DEFAULT_LAYOUT, EXTRA_FIELD, TelemetryLayout

log = logging.getLogger(__name__)

WS_CLOSE_UNAUTHORIZED = 4401
SEND_TIMEOUT_S = 10.0
MAX_MESSAGE_CHARS = 16_384
#: How often (s) an open connection's token is checked again: revoked, expired or disabled ->
#: closed with 4401. A database failure keeps the connection (the telemetry comes from memory).
TOKEN_RECHECK_S = 5.0



def _field_bounds(lay: TelemetryLayout) -> dict[str, tuple[int, int]]:
    return {k: (s.start, s.stop) for k, s in lay.fields.items()}


_F = _field_bounds(DEFAULT_LAYOUT)


class Mailbox:
    """Latest-frame slot + reply queue of one client (event-loop only, not thread-safe)."""

    def __init__(self) -> None:
        self._frame: str | None = None
        self._replies: deque[str] = deque(maxlen=64)
        self._event = asyncio.Event()
        self.frames_dropped = 0
        self.frames_sent = 0

    def put_frame(self, text: str) -> None:
        if self._frame is not None:
            self.frames_dropped += 1
        self._frame = text
        self._event.set()

    def put_reply(self, text: str) -> None:
        self._replies.append(text)
        self._event.set()

    async def get(self) -> str:
        while True:
            if self._replies:
                return self._replies.popleft()
            if self._frame is not None:
                text, self._frame = self._frame, None
                self.frames_sent += 1
                return text
            self._event.clear()
            await self._event.wait()


def _num(x: float) -> float | None:
    return float(x) if math.isfinite(x) else None


def _deg(x: float) -> float | None:
    return math.degrees(x) if math.isfinite(x) else None


def build_frame(live: LiveService, seq: int) -> dict[str, Any]:
    """One telemetry frame from the latest ring row and the live state (JSON-ready)."""
    snap = live.snapshot()
    row = live.rt.latest()
    timing = live.rt.timing()
    trial = snap.trial
    frame: dict[str, Any] = {"type": "telemetry", "seq": seq, "server_time": time.time()}
    lay: TelemetryLayout = getattr(live, "layout", DEFAULT_LAYOUT)
    F = _F if lay is DEFAULT_LAYOUT else _field_bounds(lay)
    if row is not None and len(row) >= lay.width:
        r = [float(v) for v in row]
        theta = r[F["theta_rad"][0]]
        flags = int(r[F["flags"][0]]) if math.isfinite(r[F["flags"][0]]) else 0
        row_trial = int(r[F["trial_id"][0]])
        frame.update({
            "t_s": _num(r[F["t_s"][0]]),
            "theta_deg": _deg(theta),
            "theta_hat_deg": _deg(r[F["theta_hat_rad"][0]]),
            "J": _num(r[F["J"][0]]),
            "J_f": _num(r[F["J_f"][0]]),
            "activations": [_num(v) for v in r[slice(*F["act_v"])]],
            "p_m": [_num(v) for v in r[slice(*F["p_m"])]],
            "p_des_m": [_num(v) for v in r[slice(*F["p_des_m"])]],
            "converged": bool(r[F["converged"][0]] > 0.5) if row_trial else bool(trial and trial.converged),
        })
        if EXTRA_FIELD in F:
            # the running objective's outputs beyond J, J_f in its declared order (NaN -> null)
            frame["obj_extra"] = [_num(v) for v in r[slice(*F[EXTRA_FIELD])]]
    else:
        theta = math.nan
        flags = snap.flags
        frame.update({"t_s": None, "theta_deg": None, "theta_hat_deg": None, "J": None, "J_f": None,
                      "activations": [None] * 4, "p_m": [None, None], "p_des_m": [None, None],
                      "converged": bool(trial and trial.converged)})
    frame["ellipse"] = {"theta_deg": _deg(theta), "a_m": live.ellipse_a_m, "b_m": live.ellipse_b_m}
    frame["convergence"] = {
        "converged": bool(trial and trial.converged),
        "solution_deg": trial.solution_deg if trial else None,
        "declared_at_s": trial.declared_at_s if trial else None,
    }
    frame["trial"] = None if trial is None else {
        "id": trial.id, "status": trial.status, "weights": trial.weights, "t_s": trial.t_s,
    }
    frame["safety"] = {
        "estop": snap.estop,
        "estop_reason": snap.estop_reason,
        "flags": flag_names(flags | snap.flags),
        "fault": snap.fault,
    }
    frame["rt"] = {
        "alive": snap.rt_alive,
        "lateness_p99_us": timing.get("lateness_p99_us", timing.get("lateness_us_p99")),
        "misses": timing.get("misses"),
    }
    frame["display_message"] = snap.display_message
    return frame


class Broadcaster:
    """Builds one frame per period and fans it out to every registered mailbox."""

    def __init__(self, live: LiveService, rate_hz: float) -> None:
        if not (0 < rate_hz <= 60):
            raise ValueError(f"ws_rate_hz must be in (0, 60] Hz, got {rate_hz}")
        self.live = live
        self.period_s = 1.0 / rate_hz
        self.clients: set[Mailbox] = set()
        self.frames_built = 0

    def add(self, mb: Mailbox) -> None:
        self.clients.add(mb)

    def remove(self, mb: Mailbox) -> None:
        self.clients.discard(mb)

    def tick(self) -> None:
        """Build and distribute one frame now (no-op without clients)."""
        if not self.clients:
            return
        self.frames_built += 1
        text = json.dumps(build_frame(self.live, self.frames_built), separators=(",", ":"))
        for mb in tuple(self.clients):
            mb.put_frame(text)

    async def run(self) -> None:
        loop = asyncio.get_running_loop()
        next_t = loop.time()
        while True:
            try:
                self.tick()
            except Exception:
                log.exception("broadcaster: frame failed")
            next_t += self.period_s
            delay = next_t - loop.time()
            if delay < -self.period_s:  # fell behind (suspended): do not burst to catch up
                next_t = loop.time()
                delay = 0.0
            await asyncio.sleep(max(0.0, delay))


def _error(request: str | None, message: str, field: str | None = None, status: int | None = None,
           msg_id: Any = None) -> dict[str, Any]:
    out: dict[str, Any] = {"type": "error", "request": request, "error": message, "field": field}
    if status is not None:
        out["status"] = status
    if msg_id is not None:
        out["id"] = msg_id
    return out


CONTROL_TYPES = ("set_weights", "stop", "estop")
#: an e-stop message longer than :data:`MAX_MESSAGE_CHARS` (a long reason) still latches, up to
#: this size (its type is read first); anything else that long is refused unparsed
MAX_ESTOP_MESSAGE_CHARS = 1_048_576


def message_kind(text: str) -> str | None:
    """The ``type`` of a message (None when it is not a JSON object or is over
    :data:`MAX_ESTOP_MESSAGE_CHARS`), read before the size check so an e-stop is never refused."""
    if len(text) > MAX_ESTOP_MESSAGE_CHARS:
        return None
    try:
        msg = json.loads(text)
    except ValueError:
        return None
    kind = msg.get("type") if isinstance(msg, dict) else None
    return kind if isinstance(kind, str) else None


async def handle_message(live: LiveService, principal: Principal, text: str, ip: str | None,
                         token: str) -> dict[str, Any]:
    """Answer one client message (ack or error frame); never raises."""
    if len(text) > MAX_MESSAGE_CHARS and message_kind(text) != "estop":
        return _error(None, f"message too long ({len(text)} > {MAX_MESSAGE_CHARS} characters)")
    try:
        msg = json.loads(text)
    except ValueError as exc:
        return _error(None, f"malformed JSON: {exc}")
    if not isinstance(msg, dict):
        return _error(None, "a message must be a JSON object with a 'type'", "type")
    kind = msg.pop("type", None)
    msg_id = msg.pop("id", None)
    if kind == "ping":
        return {"type": "pong", "id": msg_id, "server_time": time.time()}
    if kind not in CONTROL_TYPES:
        return _error(None if not isinstance(kind, str) else kind,
                      f"unknown message type {kind!r}; accepted: ping, {', '.join(CONTROL_TYPES)}",
                      "type", msg_id=msg_id)
    if kind == "estop":
        # the same path as POST /api/estop: token + memory, delivered before any database
        # access, any other field ignored, a long reason truncated
        try:
            who = await principal_for_estop(live, token)
        except HTTPException as exc:
            return _error(kind, str(exc.detail), None, exc.status_code, msg_id)
        reason = msg.get("reason")
        try:
            state = await run_estop_thread(live.estop, who, reason if isinstance(reason, str) else None, ip)
        except ApiError as exc:
            return _error(kind, exc.message, exc.field, exc.status, msg_id)
        return {"type": "ack", "request": kind, "id": msg_id, **state}
    # Re-check the token on every control message: it may have been revoked since connect.
    try:
        current = await asyncio.to_thread(resolve_token, live, token)
    except Exception as exc:
        return _error(kind, f"the database is unavailable ({type(exc).__name__}); only the e-stop "
                      "works now", None, 503, msg_id)
    if current is None:
        return _error(kind, "token no longer valid", None, 401, msg_id)
    if not current.can_control:
        return _error(kind, "observers are read-only", None, 403, msg_id)
    trial_id = msg.pop("trial_id", None)
    if trial_id is not None and (isinstance(trial_id, bool) or not isinstance(trial_id, int)):
        return _error(kind, "trial_id must be an integer", "trial_id", 422, msg_id)
    try:
        if kind == "set_weights":
            body = WeightsUpdate.model_validate(msg)
            trial = await asyncio.to_thread(live.set_weights, current, trial_id, body, ip)
            return {"type": "ack", "request": kind, "id": msg_id, "trial_id": trial.id,
                    "weights": trial.weights}
        if kind == "stop":
            if msg:
                return _error(kind, f"unexpected field {next(iter(msg))!r}", next(iter(msg)), 422, msg_id)
            trial = await asyncio.to_thread(live.stop_trial, current, trial_id, ip)
            return {"type": "ack", "request": kind, "id": msg_id, "trial_id": trial.id,
                    "status": trial.status}
        return _error(kind, f"unhandled message type {kind!r}", "type", 422, msg_id)
    except ValidationError as exc:
        field, message = validation_errors_to_field(exc.errors())
        return _error(kind, message, field or None, 422, msg_id)
    except ApiError as exc:
        return _error(kind, exc.message, exc.field, exc.status, msg_id)
    except Exception as exc:
        log.exception("websocket control message failed")
        return _error(kind, f"internal error: {type(exc).__name__}", None, 500, msg_id)


async def _reply(live: LiveService, principal: Principal, text: str, ip: str | None, token: str,
                 mb: Mailbox) -> None:
    mb.put_reply(json.dumps(await handle_message(live, principal, text, ip, token)))


router = APIRouter()


async def _connect_principal(live: LiveService, token: str) -> Principal | None:
    """The caller of a new connection: the database's answer, or — while the database is
    unreachable — the signed token and the in-memory user cache (telemetry and the e-stop
    come from memory; control messages then get 503)."""
    try:
        return await asyncio.to_thread(resolve_token, live, token)
    except Exception as exc:
        log.warning("websocket: database unavailable at connect (%s); token checked from memory",
                    type(exc).__name__)
        return live.users.principal(token, live.signer)


def _token_from(websocket: WebSocket) -> str | None:
    token = websocket.query_params.get("token")
    if token:
        return token
    auth = websocket.headers.get("authorization", "")
    if auth.lower().startswith("bearer "):
        return auth[7:].strip()
    return None


@router.websocket("/ws/live")
async def live_socket(websocket: WebSocket) -> None:
    """Telemetry frames at ``ws_rate_hz``; auth by ``?token=`` (or a bearer header)."""
    live: LiveService = websocket.app.state.live
    broadcaster: Broadcaster = websocket.app.state.broadcaster
    await websocket.accept()
    token = _token_from(websocket)
    principal = await _connect_principal(live, token) if token else None
    if principal is None or token is None:
        await websocket.close(code=WS_CLOSE_UNAUTHORIZED, reason="authentication required")
        return
    ip = websocket.client.host if websocket.client else None
    mb = Mailbox()
    mb.put_reply(json.dumps({"type": "hello", "user": principal.username, "role": principal.role,
                             "rate_hz": 1.0 / broadcaster.period_s}))
    broadcaster.add(mb)

    async def sender() -> None:
        while True:
            text = await mb.get()
            # asyncio.timeout, not wait_for: no extra task per frame (30 Hz x every client)
            async with asyncio.timeout(SEND_TIMEOUT_S):
                await websocket.send_text(text)

    async def token_watch() -> None:
        while True:
            await asyncio.sleep(TOKEN_RECHECK_S)
            try:
                still = await asyncio.to_thread(resolve_token, live, token)
            except Exception as exc:  # database unreachable: keep streaming, check again later
                log.warning("websocket: token re-check failed (%s)", type(exc).__name__)
                continue
            if still is None:
                return

    control_tasks: set[asyncio.Task[None]] = set()
    send_task = asyncio.create_task(sender())
    watch_task = asyncio.create_task(token_watch())
    try:
        while True:
            recv = asyncio.ensure_future(websocket.receive())
            done, _ = await asyncio.wait({recv, send_task, watch_task},
                                         return_when=asyncio.FIRST_COMPLETED)
            if watch_task in done:  # revoked, expired or disabled since connect
                recv.cancel()
                broadcaster.remove(mb)
                with contextlib.suppress(Exception):
                    await websocket.close(code=WS_CLOSE_UNAUTHORIZED, reason="token no longer valid")
                break
            if send_task in done:  # the client stopped reading (or went away)
                recv.cancel()
                break
            message = recv.result()
            if message["type"] == "websocket.disconnect":
                break
            text = message.get("text")
            if text is None and message.get("bytes") is not None:
                try:
                    text = message["bytes"].decode("utf-8")
                except UnicodeDecodeError:
                    text = "\ufffd"
            text = text or ""
            if len(text) <= MAX_MESSAGE_CHARS and message_kind(text) in ("set_weights", "stop"):
                # run as a task: a control message waiting for the control lock or the RT
                # process never holds up an e-stop sent after it on this socket
                task = asyncio.create_task(_reply(live, principal, text, ip, token, mb))
                control_tasks.add(task)
                task.add_done_callback(control_tasks.discard)
                continue
            # the e-stop (and ping, and errors) answered straight from the receive loop
            mb.put_reply(json.dumps(await handle_message(live, principal, text, ip, token)))
    except WebSocketDisconnect:
        pass
    finally:
        for task in list(control_tasks):
            task.cancel()
        broadcaster.remove(mb)
        send_task.cancel()
        watch_task.cancel()
        for task in (send_task, watch_task):
            with contextlib.suppress(asyncio.CancelledError, Exception):
                await task
        if websocket.client_state.name == "CONNECTED":
            with contextlib.suppress(Exception):
                await websocket.close()
