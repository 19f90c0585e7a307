"""FastAPI dependencies: database session, the live service, the authenticated principal.

Role rules enforced here for every route that depends on :data:`CurrentUser` (all but health
and login): no valid token -> 401; an observer on any state-changing method (anything but
GET/HEAD/OPTIONS) -> 403, whatever the route itself asks for.
"""

from __future__ import annotations

import asyncio
from collections.abc import Callable, Iterator
from concurrent.futures import ThreadPoolExecutor
from datetime import timedelta
from typing import Annotated, Any, TypeVar

from fastapi import Depends, HTTPException, Request, status
from fastapi.security import OAuth2PasswordBearer
from sqlalchemy import select
from sqlalchemy.exc import SQLAlchemyError
from sqlalchemy.orm import Session

from backend.api.auth import Principal, hash_api_token, is_api_token
from backend.api.live import LiveService
from backend.db.models import ApiToken, User, utcnow
from backend.settings import Settings

T = TypeVar("T")

SAFE_METHODS = frozenset({"GET", "HEAD", "OPTIONS"})
_LAST_USED_GRANULARITY = timedelta(seconds=60)

oauth2_scheme = OAuth2PasswordBearer(tokenUrl="/api/auth/token", auto_error=False)


def get_live(request: Request) -> LiveService:
    return request.app.state.live


def get_settings(request: Request) -> Settings:
    return request.app.state.settings


def get_db(request: Request) -> Iterator[Session]:
    s: Session = request.app.state.live.db.sessionmaker()
    try:
        yield s
    finally:
        s.close()


def client_ip(request: Request) -> str | None:
    return request.client.host if request.client else None


def resolve_token(live: LiveService, token: str | None) -> Principal | None:
    """The principal behind a bearer token (login or API token), or None if it is not valid."""
    if not token:
        return None
    with live.db.sessionmaker() as s:
        if is_api_token(token):
            row = s.scalar(select(ApiToken).where(ApiToken.token_hash == hash_api_token(token)))
            token_hash = hash_api_token(token)
            if row is None or row.revoked_at is not None:
                live.users.forget_api_token(token_hash)
                return None
            now = utcnow()
            if row.expires_at is not None and row.expires_at <= now:
                return None
            user = s.get(User, row.user_id)
            if user is None or user.disabled:
                live.users.forget_api_token(token_hash)
                return None
            if row.last_used_at is None or now - row.last_used_at > _LAST_USED_GRANULARITY:
                row.last_used_at = now
                s.commit()
            principal = Principal(user.id, user.username, user.role, "api", row.id)
            live.users.remember_api_token(
                token_hash, principal, None if row.expires_at is None else row.expires_at.timestamp())
            return principal
        claims = live.signer.verify(token)
        if claims is None:
            return None
        user = s.get(User, claims.user_id)
        if user is None:
            live.users.forget(claims.user_id)
            return None
        live.users.remember(user)
        # the salt tells a user apart from a later one under a reused id
        if user.disabled or user.token_epoch != claims.epoch or (user.token_salt or "") != claims.salt:
            return None
        return Principal(user.id, user.username, user.role, "login")


def _unauthorized(detail: str = "not authenticated: send 'Authorization: Bearer <token>'") -> HTTPException:
    return HTTPException(status.HTTP_401_UNAUTHORIZED, detail, headers={"WWW-Authenticate": "Bearer"})


def current_principal(
    request: Request, token: Annotated[str | None, Depends(oauth2_scheme)]
) -> Principal:
    """The caller; 401 without a valid token, 403 for observers on state-changing methods."""
    if not token:
        raise _unauthorized()
    principal = resolve_token(get_live(request), token)
    if principal is None:
        raise _unauthorized("invalid, expired or revoked token")
    if request.method not in SAFE_METHODS and not principal.can_control:
        raise HTTPException(status.HTTP_403_FORBIDDEN, "observers are read-only")
    request.state.principal = principal
    return principal


#: Threads reserved for the e-stop path (its rare database look-up, its delivery wait): the
#: request threadpool may be full of calls stuck on an unreachable database.
ESTOP_EXECUTOR = ThreadPoolExecutor(max_workers=4, thread_name_prefix="myoseek-estop")


async def run_estop_thread(fn: Callable[..., T], *args: Any) -> T:
    """Run ``fn(*args)`` on the e-stop's own threads."""
    return await asyncio.get_running_loop().run_in_executor(ESTOP_EXECUTOR, fn, *args)


async def principal_for_estop(live: LiveService, token: str | None) -> Principal:
    """The caller of an e-stop, authenticated without the database when possible: the signed
    token and the in-memory user cache first, the database only for a token memory cannot
    place (a database failure is then 503, not 500). 401 without a valid token, 403 for
    observers."""
    if not token:
        raise _unauthorized()
    principal = live.users.principal(token, live.signer)
    if principal is None:
        try:
            principal = await run_estop_thread(resolve_token, live, token)
        except (SQLAlchemyError, OSError) as exc:
            raise HTTPException(status.HTTP_503_SERVICE_UNAVAILABLE,
                                "cannot check this token: the database is unreachable and the "
                                f"token is not known to the server ({type(exc).__name__}); "
                                "sign in again or use the rig's hardware stop") from None
    if principal is None:
        raise _unauthorized("invalid, expired or revoked token")
    if not principal.can_control:
        raise HTTPException(status.HTTP_403_FORBIDDEN,
                            "observers are read-only: the e-stop needs the therapist or admin role")
    return principal


async def estop_principal(
    request: Request, token: Annotated[str | None, Depends(oauth2_scheme)]
) -> Principal:
    """:func:`principal_for_estop` as a dependency (runs on the event loop, not a pool thread)."""
    principal = await principal_for_estop(get_live(request), token)
    request.state.principal = principal
    return principal


def require_control(principal: Annotated[Principal, Depends(current_principal)]) -> Principal:
    if not principal.can_control:
        raise HTTPException(status.HTTP_403_FORBIDDEN, "needs the therapist or admin role")
    return principal


def require_admin(principal: Annotated[Principal, Depends(current_principal)]) -> Principal:
    if not principal.is_admin:
        raise HTTPException(status.HTTP_403_FORBIDDEN, "needs the admin role")
    return principal


Live = Annotated[LiveService, Depends(get_live)]
DbSession = Annotated[Session, Depends(get_db)]
CurrentUser = Annotated[Principal, Depends(current_principal)]
Controller = Annotated[Principal, Depends(require_control)]
EstopCaller = Annotated[Principal, Depends(estop_principal)]
Admin = Annotated[Principal, Depends(require_admin)]
ClientIp = Annotated[str | None, Depends(client_ip)]
