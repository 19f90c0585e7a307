"""Authentication primitives: password hashing, signed login tokens, API tokens, throttling.

- Passwords: argon2id (argon2-cffi), parameters from settings.
- Passwords: at most ``max_concurrent`` argon2 computations at once (each costs ~64 MiB and a
  core); a caller that cannot get a slot within ``busy_timeout_s`` gets :class:`HashBusy` (503).
- Login tokens: ``v1.<payload>.<sig>``, payload = base64url JSON ``{sub, ep, sl, rl, iat, exp}``,
  sig = HMAC-SHA256(secret, "v1." + payload). ``ep`` is the user's ``token_epoch``: a password
  change or a disable bumps it and kills every login token of that user. ``sl`` is the user's
  random ``token_salt``: a user created later under a reused id has another salt, so tokens of a
  deleted user never log in as someone else. ``rl`` is the role at issue time: the e-stop
  authenticates from the token alone when the database is unreachable.
- API tokens: ``mys_<43 url-safe chars>`` (256 bits); the database keeps only the SHA-256 hex
  and a short display prefix. Revoked or expired ones are refused.
- Login throttling (:class:`LoginGuard`): per client address and per account, with exponential
  back-off, never a lock that an anonymous caller can hold over the account's owner (see there).
"""

from __future__ import annotations

import base64
import hashlib
import hmac
import ipaddress
import json
import math
import secrets
import threading
import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass

from argon2 import PasswordHasher
from argon2.exceptions import InvalidHashError, VerificationError, VerifyMismatchError

from core.errors import ConfigurationError, DeviceError

API_TOKEN_PREFIX = "mys_"
_TOKEN_VERSION = "v1"


class AuthError(ConfigurationError, ValueError):
    """Bad authentication parameters (key, lifetime...)."""


@dataclass(frozen=True, slots=True)
class Principal:
    """Who is calling: the user, and through which kind of token."""

    user_id: int
    username: str
    role: str
    token_kind: str  # "login" | "api"
    token_id: int | None = None

    @property
    def can_control(self) -> bool:
        return self.role in ("admin", "therapist")

    @property
    def is_admin(self) -> bool:
        return self.role == "admin"


class HashBusy(DeviceError, RuntimeError):
    """Every argon2 slot stayed busy for ``busy_timeout_s``: try again shortly (503)."""

    retry_after_s = 1


class Passwords:
    """argon2id hashing with configurable cost and a cap on concurrent hashes."""

    def __init__(self, time_cost: int = 3, memory_kib: int = 65536, max_concurrent: int = 2,
                 busy_timeout_s: float = 5.0) -> None:
        if max_concurrent < 1 or busy_timeout_s <= 0:
            raise AuthError(f"max_concurrent must be >= 1 and busy_timeout_s > 0 s, got "
                            f"{max_concurrent}, {busy_timeout_s}")
        self._ph = PasswordHasher(time_cost=time_cost, memory_cost=memory_kib, parallelism=1)
        self._slots = threading.BoundedSemaphore(max_concurrent)
        self.busy_timeout_s = float(busy_timeout_s)
        # verified against when the user does not exist, so both paths cost the same
        self._dummy = self._ph.hash(secrets.token_urlsafe(16))

    def _slot(self) -> None:
        if not self._slots.acquire(timeout=self.busy_timeout_s):
            raise HashBusy(f"the server is busy checking other passwords; retry in {HashBusy.retry_after_s} s")

    def hash(self, password: str) -> str:
        """An argon2id hash of ``password``; raises :class:`HashBusy` when no slot frees up."""
        self._slot()
        try:
            return self._ph.hash(password)
        finally:
            self._slots.release()

    def verify(self, password_hash: str | None, password: str) -> bool:
        """True if ``password`` matches; raises :class:`HashBusy` when no slot frees up."""
        self._slot()
        try:
            return self._ph.verify(password_hash or self._dummy, password) and password_hash is not None
        except (VerifyMismatchError, VerificationError, InvalidHashError):
            return False
        finally:
            self._slots.release()


def _b64e(b: bytes) -> str:
    return base64.urlsafe_b64encode(b).rstrip(b"=").decode("ascii")


def _b64d(s: str) -> bytes:
    return base64.urlsafe_b64decode(s + "=" * (-len(s) % 4))


@dataclass(frozen=True, slots=True)
class LoginClaims:
    user_id: int
    epoch: int
    issued_at_s: int
    expires_at_s: int
    salt: str = ""
    role: str | None = None


class TokenSigner:
    """Issues and checks HMAC-SHA256 signed login tokens (times in Unix seconds)."""

    def __init__(self, key: bytes, ttl_s: int) -> None:
        if len(key) < 16:
            raise AuthError(f"secret key must be at least 16 bytes, got {len(key)}")
        if ttl_s <= 0:
            raise AuthError(f"token_ttl_s must be > 0 s, got {ttl_s}")
        self._key = key
        self.ttl_s = int(ttl_s)

    def _sig(self, msg: bytes) -> bytes:
        return hmac.new(self._key, msg, hashlib.sha256).digest()

    def issue(self, user_id: int, epoch: int, now_s: float | None = None, salt: str = "",
              role: str | None = None) -> str:
        """A token for ``user_id`` (``epoch``, ``salt``: the user's ``token_epoch`` and
        ``token_salt``; ``role``: carried for the database-free e-stop path)."""
        iat = int(time.time() if now_s is None else now_s)
        payload = _b64e(json.dumps(
            {"sub": user_id, "ep": epoch, "sl": salt, "rl": role, "iat": iat, "exp": iat + self.ttl_s},
            separators=(",", ":"),
        ).encode())
        head = f"{_TOKEN_VERSION}.{payload}"
        return f"{head}.{_b64e(self._sig(head.encode()))}"

    def verify(self, token: str, now_s: float | None = None) -> LoginClaims | None:
        """The claims of a valid, unexpired token; None for anything else."""
        parts = token.split(".")
        if len(parts) != 3 or parts[0] != _TOKEN_VERSION:
            return None
        head = f"{parts[0]}.{parts[1]}"
        try:
            sig = _b64d(parts[2])
            if not hmac.compare_digest(sig, self._sig(head.encode())):
                return None
            data = json.loads(_b64d(parts[1]))
            role = data.get("rl")
            claims = LoginClaims(int(data["sub"]), int(data["ep"]), int(data["iat"]), int(data["exp"]),
                                 str(data.get("sl") or ""), role if isinstance(role, str) else None)
        except (ValueError, KeyError, TypeError, AttributeError):
            return None
        now = time.time() if now_s is None else now_s
        if now >= claims.expires_at_s:
            return None
        return claims


def new_api_token() -> tuple[str, str, str]:
    """A fresh API token: (plaintext, sha256 hex, display prefix)."""
    plain = API_TOKEN_PREFIX + secrets.token_urlsafe(32)
    return plain, hash_api_token(plain), plain[: len(API_TOKEN_PREFIX) + 6]


def hash_api_token(plain: str) -> str:
    return hashlib.sha256(plain.encode("utf-8")).hexdigest()


def is_api_token(token: str) -> bool:
    return token.startswith(API_TOKEN_PREFIX)


def is_loopback(ip: str | None) -> bool:
    """True for 127.0.0.0/8 and ::1 (a caller on the machine itself)."""
    if not ip:
        return False
    try:
        return ipaddress.ip_address(ip).is_loopback
    except ValueError:
        return ip == "localhost"


class LoginGuard:
    """Login throttling that slows guessing without letting anyone lock an account's owner out.

    Three independent limits, each answered with the seconds to wait (429 + Retry-After):

    * **per address, attempts:** at most ``attempts_per_min`` login attempts (right or wrong,
      any username) per client address per minute: a cap on argon2 work one client can cause;
    * **per address, failures:** after ``address_free`` failures within ``window_s`` (any
      username), the address waits ``base_delay_s · 2^(n − address_free)`` after its latest
      failure (at most ``max_delay_s``). Only the address's own failures count, so it only ever
      slows the caller who failed. Loopback callers are counted per (address, username), with
      the wait capped at ``loopback_max_delay_s``: a process on the machine cannot keep the
      admin out, and the admin at the machine can always sign in;
    * **per account, failures:** after ``account_free`` failures on one username from anywhere
      (a distributed guess), attempts on it from *unknown* addresses wait with the same
      back-off. Addresses that signed in to that account before (remembered in memory) and
      loopback never wait on the account limit: an anonymous caller can slow strangers, never
      the therapist at their usual workstation or the admin at the machine.

    Times are ``clock()`` seconds (monotonic by default); memory is bounded (``max_keys``).
    """

    def __init__(self, address_free: int = 5, account_free: int = 10, window_s: float = 900.0,
                 base_delay_s: float = 1.0, max_delay_s: float = 300.0,
                 loopback_max_delay_s: float = 5.0, attempts_per_min: int = 30,
                 max_keys: int = 100_000, clock: Callable[[], float] = time.monotonic) -> None:
        if min(address_free, account_free, attempts_per_min) < 1 or window_s <= 0 or base_delay_s <= 0:
            raise AuthError("login guard needs free failure counts and attempts_per_min >= 1 and "
                            f"window_s, base_delay_s > 0, got {address_free}, {account_free}, "
                            f"{attempts_per_min}, {window_s}, {base_delay_s}")
        self.address_free = address_free
        self.account_free = account_free
        self.window_s = float(window_s)
        self.base_delay_s = float(base_delay_s)
        self.max_delay_s = float(max_delay_s)
        self.loopback_max_delay_s = float(loopback_max_delay_s)
        self.attempts_per_min = attempts_per_min
        self.max_keys = max_keys
        self._clock = clock
        self._lock = threading.Lock()
        self._attempts: dict[str, deque[float]] = {}
        self._addr_fail: dict[str, deque[float]] = {}
        self._acct_fail: dict[str, deque[float]] = {}
        self._known: dict[str, deque[str]] = {}

    # ------------------------------------------------------------------ helpers
    def _addr_key(self, username: str, ip: str | None) -> str:
        ip = ip or "?"
        return f"{ip}|{username}" if is_loopback(ip) else ip

    def _recent(self, table: dict[str, deque[float]], key: str, now: float, span_s: float) -> deque[float] | None:
        q = table.get(key)
        if q is None:
            return None
        while q and q[0] <= now - span_s:
            q.popleft()
        if not q:
            del table[key]
            return None
        return q

    def _push(self, table: dict[str, deque[float]], key: str, now: float) -> None:
        q = table.get(key)
        if q is None:
            if len(table) >= self.max_keys:
                table.pop(next(iter(table)))  # the oldest key: bounded memory under a spray
            q = table[key] = deque()
        q.append(now)
        if len(q) > 64:  # enough to compute any back-off below the cap
            q.popleft()

    def _backoff(self, q: deque[float] | None, free: int, now: float, cap_s: float) -> float:
        if q is None or len(q) < free:
            return 0.0
        n = len(q) - free
        delay = min(cap_s, self.base_delay_s * math.pow(2.0, min(n, 40)))
        return max(0.0, q[-1] + delay - now)

    # ------------------------------------------------------------------ API
    def retry_after_s(self, username: str, ip: str | None) -> float | None:
        """Seconds until ``ip`` may try ``username``, or None to try now (which counts as an
        attempt for the per-address rate)."""
        with self._lock:
            now = self._clock()
            key = self._addr_key(username, ip)
            local = is_loopback(ip)
            waits = [0.0]
            att = self._recent(self._attempts, key, now, 60.0)
            if att is not None and len(att) >= self.attempts_per_min:
                waits.append(att[-self.attempts_per_min] + 60.0 - now)
            cap = self.loopback_max_delay_s if local else self.max_delay_s
            waits.append(self._backoff(self._recent(self._addr_fail, key, now, self.window_s),
                                       self.address_free, now, cap))
            known = self._known.get(username)
            if not local and not (known is not None and (ip or "?") in known):
                waits.append(self._backoff(self._recent(self._acct_fail, username, now, self.window_s),
                                           self.account_free, now, self.max_delay_s))
            wait = max(waits)
            if wait > 0.0:
                return wait
            self._push(self._attempts, key, now)
            return None

    def failure(self, username: str, ip: str | None) -> None:
        """A wrong password (or unknown user) for ``username`` from ``ip``."""
        with self._lock:
            now = self._clock()
            self._push(self._addr_fail, self._addr_key(username, ip), now)
            self._push(self._acct_fail, username, now)

    def success(self, username: str, ip: str | None) -> None:
        """A successful login: the address's failures are forgotten and it becomes known for
        this account (it never waits on the account limit again)."""
        with self._lock:
            self._addr_fail.pop(self._addr_key(username, ip), None)
            known = self._known.get(username)
            if known is None:
                if len(self._known) >= self.max_keys:
                    self._known.pop(next(iter(self._known)))
                known = self._known[username] = deque(maxlen=32)
            if (ip or "?") not in known:
                known.append(ip or "?")


@dataclass(frozen=True, slots=True)
class CachedUser:
    """What the e-stop path needs to know about a user without the database."""

    user_id: int
    username: str
    role: str
    disabled: bool
    epoch: int
    salt: str


class UserCache:
    """In-memory copy of the users (and of API tokens seen), kept current by every token check
    that reaches the database, so the e-stop can authenticate while the database is down.

    A stale entry can only be more permissive for the e-stop (a user disabled during an outage
    can still stop the robot), never for anything else: every other route checks the database.
    """

    def __init__(self) -> None:
        self._users: dict[int, CachedUser] = {}
        self._api: dict[str, tuple[Principal, float | None]] = {}
        self._lock = threading.Lock()

    def remember(self, user: object) -> None:
        """Store the current state of a ``User`` row."""
        entry = CachedUser(int(user.id), str(user.username), str(user.role),  # type: ignore[attr-defined]
                           bool(user.disabled), int(user.token_epoch or 0),  # type: ignore[attr-defined]
                           str(getattr(user, "token_salt", "") or ""))
        with self._lock:
            self._users[entry.user_id] = entry

    def forget(self, user_id: int) -> None:
        """The user is gone: kept as a disabled tombstone, so a token of theirs cannot fall
        back on its role claim."""
        with self._lock:
            self._users[user_id] = CachedUser(user_id, f"user {user_id}", "observer", True, -1, "")

    def remember_api_token(self, token_hash: str, principal: Principal, expires_at_s: float | None) -> None:
        with self._lock:
            if len(self._api) >= 10_000:
                self._api.pop(next(iter(self._api)))
            self._api[token_hash] = (principal, expires_at_s)

    def forget_api_token(self, token_hash: str) -> None:
        with self._lock:
            self._api.pop(token_hash, None)

    def principal(self, token: str, signer: TokenSigner) -> Principal | None:
        """The caller behind ``token`` from memory alone (signature + cache), or None when
        memory cannot tell (then ask the database)."""
        if is_api_token(token):
            with self._lock:
                hit = self._api.get(hash_api_token(token))
            if hit is None:
                return None
            p, exp = hit
            return p if exp is None or time.time() < exp else None
        claims = signer.verify(token)
        if claims is None:
            return None
        with self._lock:
            u = self._users.get(claims.user_id)
        if u is not None:
            if u.disabled or u.epoch != claims.epoch or u.salt != claims.salt:
                return None
            return Principal(u.user_id, u.username, u.role, "login")
        if claims.role is None:
            return None
        return Principal(claims.user_id, f"user {claims.user_id}", claims.role, "login")
