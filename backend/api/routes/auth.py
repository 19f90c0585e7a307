"""Login (OAuth2 password flow) and the caller's identity."""

from __future__ import annotations

import math
from typing import Annotated

from fastapi import APIRouter, Depends, HTTPException, status
from fastapi.security import OAuth2PasswordRequestForm
from sqlalchemy import func, select

from backend.api.auth import HashBusy, Principal
from backend.api.deps import ClientIp, CurrentUser, DbSession, Live
from backend.api.live import add_audit
from backend.api.schemas import Me, TokenResponse
from backend.db.models import User, utcnow

router = APIRouter(prefix="/auth", tags=["auth"])

#: Longest username accepted at login (the column holds 64 characters); checked before any hash.
MAX_USERNAME_CHARS = 64
#: Longest password accepted at login (argon2 takes any length; this bounds the work and body).
MAX_PASSWORD_CHARS = 1024


def _too_long(field: str, n: int, limit: int) -> HTTPException:
    return HTTPException(status.HTTP_422_UNPROCESSABLE_CONTENT, [{
        "loc": ["body", field], "type": "string_too_long",
        "msg": f"{field} is {n} characters long; at most {limit} are accepted"}])


@router.post("/token", response_model=TokenResponse)
def login(form: Annotated[OAuth2PasswordRequestForm, Depends()], live: Live, db: DbSession,
          ip: ClientIp) -> TokenResponse:
    """Exchange username + password (form fields) for a bearer token.

    Repeated failures slow the failing address down (exponential back-off) and, for a username
    attacked from many addresses, addresses that never signed in to it: 429 with Retry-After.
    The account's owner at a known address, and anyone on the machine itself (loopback), are
    never kept out by someone else's failures. Usernames over 64 characters are 422."""
    if len(form.username) > MAX_USERNAME_CHARS:
        raise _too_long("username", len(form.username), MAX_USERNAME_CHARS)
    if len(form.password) > MAX_PASSWORD_CHARS:
        raise _too_long("password", len(form.password), MAX_PASSWORD_CHARS)
    username = form.username.strip().lower()
    wait_s = live.throttle.retry_after_s(username, ip)
    if wait_s is not None:
        raise HTTPException(
            status.HTTP_429_TOO_MANY_REQUESTS,
            f"too many failed logins; try again in {math.ceil(wait_s)} s",
            headers={"Retry-After": str(max(1, math.ceil(wait_s)))},
        )
    user = db.scalar(select(User).where(func.lower(User.username) == username))
    try:
        ok = live.passwords.verify(user.password_hash if user else None, form.password)
    except HashBusy as exc:
        raise HTTPException(status.HTTP_503_SERVICE_UNAVAILABLE, str(exc),
                            headers={"Retry-After": str(HashBusy.retry_after_s)}) from None
    if not ok or user is None or user.disabled:
        live.throttle.failure(username, ip)
        add_audit(db, None, "auth.login_failed", f"user:{username}", {}, ip)
        db.commit()
        raise HTTPException(status.HTTP_401_UNAUTHORIZED, "wrong username or password",
                            headers={"WWW-Authenticate": "Bearer"})
    live.throttle.success(username, ip)
    user.last_login_at = utcnow()
    add_audit(db, Principal(user.id, user.username, user.role, "login"), "auth.login",
              f"user:{user.id}", {}, ip)
    db.commit()
    live.users.remember(user)
    return TokenResponse(access_token=live.signer.issue(user.id, user.token_epoch, salt=user.token_salt or "",
                                                        role=user.role),
                         expires_in_s=live.signer.ttl_s)


@router.get("/me", response_model=Me)
def me(who: CurrentUser) -> Me:
    """The authenticated user."""
    return Me(id=who.user_id, username=who.username, role=who.role,  # type: ignore[arg-type]
              token_kind=who.token_kind)  # type: ignore[arg-type]
