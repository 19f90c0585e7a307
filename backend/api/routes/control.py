"""E-stop, reset and the subject display message."""

from __future__ import annotations

import json
from typing import Any

from fastapi import APIRouter, Request

from backend.api.deps import ClientIp, Controller, CurrentUser, EstopCaller, Live, run_estop_thread
from backend.api.schemas import DisplayRequest, EstopRequest, EstopState

router = APIRouter(tags=["safety"])

#: Bytes of an e-stop body looked at (the rest is ignored; the body limit still applies).
ESTOP_BODY_BYTES = 65_536


def estop_reason(raw: bytes | str | None) -> str | None:
    """The reason in an e-stop body, leniently: a JSON object's ``reason`` (any other field is
    ignored), a JSON string, or plain text; None for anything else. Never raises: an e-stop is
    never refused for its body."""
    if not raw:
        return None
    text = raw[:ESTOP_BODY_BYTES].decode("utf-8", "replace") if isinstance(raw, bytes) else raw
    try:
        data: Any = json.loads(text)
    except ValueError:
        return text.strip() or None
    if isinstance(data, dict):
        data = data.get("reason")
    if isinstance(data, str):
        return data.strip() or None
    if isinstance(data, int | float) and not isinstance(data, bool):
        return str(data)
    return None


@router.get("/estop", response_model=EstopState)
def estop_state(live: Live, _: CurrentUser) -> dict[str, Any]:
    return live.estop_state()


_ESTOP_BODY_DOC = {
    "requestBody": {
        "required": False,
        "content": {"application/json": {"schema": {
            "type": "object",
            "properties": {"reason": {"type": ["string", "null"],
                                      "description": "why (truncated to 200 characters)"}},
            "description": "any body is accepted: unknown fields are ignored, a long reason is "
            "truncated, a body that is not JSON is taken as the reason",
        }}},
    }
}


@router.post("/estop", response_model=EstopState, openapi_extra=_ESTOP_BODY_DOC)
async def estop(request: Request, live: Live, who: EstopCaller, ip: ClientIp) -> dict[str, Any]:
    """Latch the e-stop now: the running trial ends ``aborted``, the robot goes safe. Starting a
    trial is refused (409) until a reset.

    Authenticated from the signed token and the server's memory (the database is not needed),
    delivered to the RT process before anything is written; 200 once the RT process has it,
    503 if it could not be delivered. The audit entry is written afterwards."""
    try:
        raw = await request.body()
    except Exception:  # a client that hangs up mid-body still gets its e-stop
        raw = b""
    return await run_estop_thread(live.estop, who, estop_reason(raw), ip)


@router.post("/estop/reset", response_model=EstopState)
def reset(live: Live, who: Controller, ip: ClientIp) -> dict[str, Any]:
    """Clear the e-stop latch (409 if its cause is still present). Nothing resumes by itself."""
    return live.reset(who, ip)


@router.post("/display", response_model=DisplayRequest)
def display(body: DisplayRequest, live: Live, who: Controller, ip: ClientIp) -> dict[str, Any]:
    """Overlay text on the subject display ("Rest", "Get ready"); null clears it."""
    return {"message": live.display(who, body.message, ip)["display_message"]}


__all__ = ["EstopRequest", "estop_reason", "router"]
