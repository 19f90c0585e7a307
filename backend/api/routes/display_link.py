"""The subject display link: an observer token for the second screen, its URL and a QR code.

``POST /api/display/link`` (therapist or admin) makes a read-only API token of the built-in
observer user ``subject-display`` (created on first use with a random password nobody knows,
so it can sign in only through such tokens), valid for ``expires_in_s`` (default 12 h), and
answers the display URL carrying it and a QR code of that URL (SVG data URI, drawn on the
server by ``segno``, so a tablet can open the display by pointing its camera at the console).
"""

from __future__ import annotations

import contextlib
import ipaddress
import secrets
import socket
from datetime import datetime, timedelta

from fastapi import APIRouter, Request, status
from pydantic import BaseModel, Field
from sqlalchemy import select

from backend.api.auth import new_api_token
from backend.api.deps import ClientIp, Controller, DbSession, Live
from backend.api.live import add_audit
from backend.db.models import ApiToken, User, utcnow

router = APIRouter(prefix="/display", tags=["control"])

DISPLAY_USERNAME = "subject-display"
TOKEN_NAME = "subject display"


class DisplayLinkCreate(BaseModel):
    expires_in_s: int = Field(default=12 * 3600, ge=60, le=7 * 24 * 3600,
                              description="lifetime of the display token in seconds (1 min to 7 days)")


class DisplayLink(BaseModel):
    url: str = Field(description="display.html with the observer token; opens the subject display")
    token: str = Field(description="the observer (read-only) API token, shown only in this response")
    expires_at: datetime
    qr_svg: str = Field(description="QR code of url, as an SVG data URI for an <img>")
    local_only: bool = Field(description="url names this computer's loopback address: another "
                             "device cannot open it (start the server with --host 0.0.0.0)")


def _lan_address() -> str | None:
    """This machine's address on its default route (no packet is sent), or None."""
    with contextlib.suppress(OSError), socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.connect(("10.255.255.255", 1))
        addr = str(s.getsockname()[0])
        return None if ipaddress.ip_address(addr).is_loopback else addr
    return None


def _is_loopback(host: str) -> bool:
    if host == "localhost":
        return True
    try:
        return ipaddress.ip_address(host.strip("[]")).is_loopback
    except ValueError:
        return False


def display_base_url(request: Request, bind_host: str) -> tuple[str, bool]:
    """The server's address as another device on the network would use it, and whether it is
    loopback only. The console's own address is kept unless it is loopback while the server
    listens on every interface: then this machine's network address is used instead."""
    url = request.base_url
    host = url.hostname or "127.0.0.1"
    if _is_loopback(host) and bind_host in ("0.0.0.0", "::"):
        lan = _lan_address()
        if lan is not None:
            port = f":{url.port}" if url.port else ""
            return f"{url.scheme}://{lan}{port}/", False
    return str(url), _is_loopback(host)


def _display_user(db: DbSession, live: Live, who: Controller, ip: str | None) -> User:
    user = db.scalar(select(User).where(User.username == DISPLAY_USERNAME))
    if user is None:
        user = User(username=DISPLAY_USERNAME, role="observer",
                    password_hash=live.passwords.hash(secrets.token_urlsafe(32)))
        db.add(user)
        db.flush()
        add_audit(db, who, "user.create", f"user:{user.id}",
                  {"username": DISPLAY_USERNAME, "role": "observer", "for": "subject display"}, ip)
    return user


@router.post("/link", response_model=DisplayLink, status_code=status.HTTP_201_CREATED)
def create_display_link(request: Request, db: DbSession, live: Live, who: Controller, ip: ClientIp,
                        body: DisplayLinkCreate | None = None) -> DisplayLink:
    """A subject display link with a fresh observer token (read-only: it sees the live state
    and the display message, it cannot start, stop or change anything)."""
    import segno

    body = body or DisplayLinkCreate()
    user = _display_user(db, live, who, ip)
    plain, digest, prefix = new_api_token()
    expires = utcnow() + timedelta(seconds=body.expires_in_s)
    row = ApiToken(user_id=user.id, name=TOKEN_NAME, token_hash=digest, prefix=prefix,
                   expires_at=expires)
    db.add(row)
    db.flush()
    add_audit(db, who, "token.create", f"token:{row.id}",
              {"name": TOKEN_NAME, "user_id": user.id, "prefix": prefix}, ip)
    db.commit()
    base, local_only = display_base_url(request, live.settings.host)
    url = f"{base}display.html?token={plain}"
    qr = segno.make(url, error="m").svg_data_uri(scale=4, border=2)
    return DisplayLink(url=url, token=plain, expires_at=expires, qr_svg=qr, local_only=local_only)
