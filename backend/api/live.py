"""The server's live side: RT access, trial control, event handling, recording.

:class:`LiveService` owns the connection to the RT process (through :class:`RtGateway`), the
:class:`~backend.db.recorder.TrialRecorder`, and the in-memory live state (current trial,
e-stop, RT status). Its methods are synchronous and thread-safe: REST routes run them in the
threadpool, the websocket handler through ``asyncio.to_thread``, and the app's background
task calls :meth:`LiveService.pump_once` every ``recorder_interval_s`` in a worker thread, so
neither the database nor the RT command channel ever blocks the event loop.

Trial control (start, stop, weights, e-stop, reset, display) lives here once and is shared by
the REST routes and the websocket control messages.
"""

from __future__ import annotations

import contextlib
import logging
import math
import threading
import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np
from sqlalchemy import delete, select, update
from sqlalchemy.exc import DBAPIError, OperationalError, SQLAlchemyError
from sqlalchemy.orm import Session

from backend.api.auth import LoginGuard, Passwords, Principal, TokenSigner, UserCache
from backend.api.exports import ExportSlots
from backend.api.rt_health import MissWindow
from backend.api.schemas import (
    LiveTrial,
    TrialCreate,
    TrialPublic,
    WeightChange,
    WeightsUpdate,
)
from backend.control.settings import rt_trial_config
from backend.db.models import (
    TRIAL_FINAL_STATUSES,
    ApiToken,
    AuditEvent,
    Calibration,
    Subject,
    TrainingSession,
    Trial,
    User,
    utcnow,
)
from backend.db.recorder import TrialRecorder
from backend.db.session import Database
from backend.protocols.engine import deg_or_none, finite_or_none, probe_report
from backend.settings import Settings
from core.errors import DeviceError, InputError, MyoSeekError
from core.telemetry import DEFAULT_LAYOUT, FIELDS, SafetyFlag, TelemetryLayout

log = logging.getLogger(__name__)

_T = FIELDS["t_s"].start  # the fields before the joints sit where the WAM's layout has them
_THETA_HAT = FIELDS["theta_hat_rad"].start

#: Longest e-stop reason passed on to the RT process and the live state (characters); the audit
#: entry keeps up to ESTOP_REASON_STORED_CHARS. Longer reasons are truncated, never refused.
ESTOP_REASON_CHARS = 200
ESTOP_REASON_STORED_CHARS = 2000
#: How long (s) the server's "running" trial may be missing from the RT status before the
#: reconciliation closes it (the RT answers a status before it forwards the trial_ended event).
RECONCILE_GRACE_S = 1.0
#: Audit entries and RT events kept for retry while the database is unreachable.
MAX_PENDING = 10_000


# ------------------------------------------------------------------------------------ errors
class ApiError(MyoSeekError):
    """A request that cannot be served; ``status`` is its HTTP code, ``field`` the bad input.
    The app's error edge (:mod:`backend.api.errors`) answers it with that code."""

    status = 400

    def __init__(self, message: str, field: str | None = None) -> None:
        super().__init__(message)
        self.message = message
        self.field = field


class NotFound(ApiError, InputError):
    """An id given by the client names nothing: 404."""

    status = 404


class Forbidden(ApiError, InputError):
    """The caller's role does not allow the request: 403."""

    status = 403


class Conflict(ApiError, InputError):
    """The request is valid but the state of the rig or a run does not allow it now: 409."""

    status = 409


class Unavailable(ApiError, DeviceError):
    """The real-time process (the rig) is not there or does not answer: 503."""

    status = 503


class FieldError(ApiError, InputError):
    """Input that passed the schema but is wrong in context (unknown subject...): 422."""

    status = 422


#: waits (s) between database retries while it is down: doubled per failure up to the last
DB_RETRY_BACKOFF_S = (0.25, 2.0)
#: a "the database is down" warning at most this often (s)
DB_WARN_EVERY_S = 30.0


def transient_db_error(exc: BaseException) -> bool:
    """True for a failure worth retrying (the database unreachable, a dropped connection);
    False for a permanent one (an IntegrityError: the same write would fail forever)."""
    if isinstance(exc, OperationalError | OSError):
        return True
    return isinstance(exc, DBAPIError) and bool(exc.connection_invalidated)


def flag_names(flags: int) -> list[str]:
    """Names of the :class:`SafetyFlag` bits set in ``flags``."""
    return [f.name for f in SafetyFlag if f.value and flags & f.value and f.name]


def add_audit(s: Session, actor: Principal | str | None, action: str, target: str | None = None,
              details: dict[str, Any] | None = None, ip: str | None = None) -> None:
    """Append an audit event (committed with the caller's transaction). Never put secrets in
    ``details``."""
    if isinstance(actor, Principal):
        user_id: int | None = actor.user_id
        username: str | None = actor.username
    else:
        user_id, username = None, actor
    s.add(AuditEvent(user_id=user_id, username=username, action=action, target=target,
                     details=details or {}, ip=ip))




# ------------------------------------------------------------------------------------ RT access
class RtGateway:
    """Thread-safe wrapper of an ``RtClient`` (docs/INTERFACES.md): commands are serialised,
    a dead or failing RT process turns into ``{"ok": False, "unavailable": True}``."""

    def __init__(self, client: Any) -> None:
        self.client = client
        self._lock = threading.Lock()
        self._timing: dict[str, Any] = {}
        self._timing_t = -math.inf
        self._misses = MissWindow()  # the console's RT health: recent misses, not since start-up

    @property
    def alive(self) -> bool:
        try:
            return bool(self.client.alive)
        except Exception:
            return False

    @property
    def exitcode(self) -> int | None:
        code = getattr(self.client, "exitcode", None)
        return code if isinstance(code, int) else None

    @property
    def pid(self) -> int | None:
        pid = getattr(self.client, "pid", None)
        return pid if isinstance(pid, int) else None

    def estop(self, reason: str, timeout_s: float = 1.0) -> tuple[bool, str | None]:
        """Latch the e-stop on the RT process without waiting for any command in flight (the
        client's e-stop word when it has one; else its command channel, bypassing this
        gateway's lock). Returns ``(delivered, error)``; never raises."""
        if not self.alive:
            return False, "the real-time process is not running"
        fn = getattr(self.client, "latch_estop", None)
        try:
            if callable(fn):
                if fn(reason, timeout_s=timeout_s):
                    return True, None
                return False, f"the real-time process did not acknowledge the e-stop within {timeout_s:g} s"
            ack = self.client.send({"type": "estop", "reason": reason}, timeout_s=timeout_s)
        except Exception as exc:
            return False, f"real-time process did not answer: {exc}"
        if isinstance(ack, dict) and ack.get("ok"):
            return True, None
        return False, str(ack.get("error") if isinstance(ack, dict) else ack)

    def estop_seq(self) -> int | None:
        """The client's e-stop request number (see ``RtClient.estop_seq``), None without one."""
        fn = getattr(self.client, "estop_seq", None)
        try:
            seq = fn() if callable(fn) else None
        except Exception:
            return None
        return seq if isinstance(seq, int) else None

    def send(self, cmd: dict[str, Any], timeout_s: float = 2.0) -> dict[str, Any]:
        if not self.alive:
            return {"ok": False, "error": "the real-time process is not running", "unavailable": True}
        with self._lock:
            try:
                ack = self.client.send(cmd, timeout_s=timeout_s)
            except Exception as exc:
                return {"ok": False, "error": f"real-time process did not answer: {exc}",
                        "unavailable": True}
        return ack if isinstance(ack, dict) else {"ok": False, "error": f"bad ack {ack!r}"}

    def latest(self) -> np.ndarray | None:
        try:
            row = self.client.latest()
        except Exception:
            return None
        return None if row is None else np.asarray(row)

    def timing(self, max_age_s: float = 1.0) -> dict[str, Any]:
        now = time.monotonic()
        if now - self._timing_t >= max_age_s:
            try:
                t = self.client.timing()
                self._timing = self._misses.update(now, t) if isinstance(t, dict) else {}
            except Exception:
                self._timing = {}
            self._timing_t = now
        return dict(self._timing)


# ------------------------------------------------------------------------------------ live state
@dataclass
class LiveTrialInfo:
    id: int
    status: str
    weights: list[float]
    converged: bool = False
    solution_deg: float | None = None
    declared_at_s: float | None = None
    t_s: float | None = None


@dataclass
class LiveSnapshot:
    """What status, websocket frames and the subject display show (a copy)."""

    rig: str
    simulated: bool
    rt_alive: bool
    rt_exitcode: int | None
    estop: bool
    estop_reason: str | None
    fault: str | None
    flags: int
    trial: LiveTrialInfo | None
    display_message: str | None
    rt_status: dict[str, Any] = field(default_factory=dict)


def _ellipse_axes_m() -> tuple[float, float]:
    from backend.control.trajectory import Ellipse

    e = Ellipse()
    return float(e.semi_major_m), float(e.semi_minor_m)


def _keep_cache_current(maker: Any, users: UserCache) -> None:
    """Update ``users`` whenever a transaction of this process that changed a user or an API
    token commits (any route: user edits, deletions, token revocations), so the e-stop's
    database-free authentication never trusts what the database no longer does."""
    from sqlalchemy import event

    from backend.db.models import ApiToken

    key = "myoseek_user_cache"

    @event.listens_for(maker, "after_flush")
    def _collect(session: Session, _ctx: Any) -> None:
        pending = session.info.setdefault(key, [])
        for obj in (*session.new, *session.dirty):
            if isinstance(obj, User | ApiToken):
                pending.append(("changed", obj))
        for obj in session.deleted:
            if isinstance(obj, User | ApiToken):
                pending.append(("deleted", obj))

    @event.listens_for(maker, "after_commit")
    def _apply(session: Session) -> None:
        for kind, obj in session.info.pop(key, []):
            try:
                if isinstance(obj, User):
                    if kind == "deleted":
                        users.forget(obj.id)
                    else:
                        users.remember(obj)
                elif kind == "deleted" or obj.revoked_at is not None:
                    users.forget_api_token(obj.token_hash)
            except Exception:  # an expired attribute: the next database check refreshes it
                if isinstance(obj, User) and obj.__dict__.get("id") is not None:
                    users.forget(obj.__dict__["id"])

    @event.listens_for(maker, "after_rollback")
    def _discard(session: Session) -> None:
        session.info.pop(key, None)


class LiveService:
    """See the module docstring. ``rt_client`` follows the ``RtClient`` contract."""

    def __init__(self, settings: Settings, db: Database, rt_client: Any, signer: TokenSigner,
                 passwords: Passwords) -> None:
        self.settings = settings
        self.db = db
        self.rt = RtGateway(rt_client)
        self.signer = signer
        self.passwords = passwords
        self.throttle = LoginGuard(address_free=settings.login_max_failures,
                                   account_free=settings.login_account_max_failures,
                                   window_s=settings.login_window_s,
                                   attempts_per_min=settings.login_attempts_per_min)
        #: the ring rows' layout (the rig's joint count, objective extra-output slots)
        self.layout: TelemetryLayout = getattr(rt_client, "layout", DEFAULT_LAYOUT)
        self.recorder = TrialRecorder(db.sessionmaker, layout=self.layout)
        self._tid = self.layout.fields["trial_id"].start  # moves with the joint count
        #: concurrent exports (trial samples, session reports)
        self.exports = ExportSlots(settings.max_concurrent_exports)
        #: users (and API tokens) as last seen in the database: the e-stop's authentication
        self.users = UserCache()
        _keep_cache_current(db.sessionmaker, self.users)
        #: audit entries not yet stored (the database was unreachable), oldest first
        self._outbox: deque[dict[str, Any]] = deque(maxlen=MAX_PENDING)
        #: RT events whose database write failed, re-applied by every pump until stored
        self._retry_events: list[dict[str, Any]] = []
        #: trial id -> monotonic s since which the RT status no longer shows it running
        self._missing_since: dict[int, float] = {}
        self.reconcile_grace_s = RECONCILE_GRACE_S
        self.ellipse_a_m, self.ellipse_b_m = _ellipse_axes_m()
        self.viser_port: int | None = None
        self._lock = threading.RLock()  # live state
        self._pump_lock = threading.Lock()
        self._control_lock = threading.Lock()
        self._cursor = 0
        self._last_flush = time.monotonic()
        #: the clock of the database retry back-off (tests inject a virtual one)
        self.clock: Callable[[], float] = time.monotonic
        self._db_retry_at = -math.inf
        self._db_backoff_s = 0.0
        self._db_warned_at = -math.inf
        self._last_status = -math.inf
        self._rt_status: dict[str, Any] = {}
        self._estop = False
        self._estop_reason: str | None = None
        self._fault: str | None = None
        self._last_fault_reason: str | None = None
        self._rt_dead_handled = False
        #: set by the app before it shuts the RT process down: its exit is then expected
        self.stopping = False
        self._trial: LiveTrialInfo | None = None
        self._display_message: str | None = None
        self.on_change: Callable[[], None] | None = None
        self.lsl_outlet: Any = None
        if settings.lsl_outlet:
            try:
                from hardware.lsl import LslTelemetryOutlet

                self.lsl_outlet = LslTelemetryOutlet(name="MyoSeek", layout=self.layout)
            except Exception as exc:  # liblsl missing or the network stack refuses
                log.warning("LSL telemetry outlet not available: %s", exc)

    # ------------------------------------------------------------------ startup
    def load_users(self) -> None:
        """Fill the user cache from the database (start-up): the users and their usable API
        tokens (not revoked, not expired, user enabled), so a pedal's e-stop is answered from
        memory after a restart with the database down."""
        with self.db.sessionmaker() as s:
            users = {}
            for user in s.scalars(select(User)):
                self.users.remember(user)
                users[user.id] = user
            now = utcnow()
            for row in s.scalars(select(ApiToken).where(ApiToken.revoked_at.is_(None))):
                user = users.get(row.user_id)
                if user is None or user.disabled or (row.expires_at is not None and row.expires_at <= now):
                    continue
                self.users.remember_api_token(
                    row.token_hash, Principal(user.id, user.username, user.role, "api", row.id),
                    None if row.expires_at is None else row.expires_at.timestamp())

    # ------------------------------------------------------------------ deferred audit
    def audit_later(self, actor: Principal | str | None, action: str, target: str | None = None,
                    details: dict[str, Any] | None = None, ip: str | None = None) -> None:
        """Queue an audit entry; the pump stores it (and retries while the database is down).
        For paths that must not touch the database (the e-stop)."""
        if isinstance(actor, Principal):
            user_id: int | None = actor.user_id
            username: str | None = actor.username
        else:
            user_id, username = None, actor
        self._outbox.append({"user_id": user_id, "username": username, "action": action,
                             "target": target, "details": details or {}, "ip": ip,
                             "at": utcnow()})

    def _db_backing_off(self) -> bool:
        return self.clock() < self._db_retry_at

    def _db_failed(self, what: str, exc: BaseException) -> None:
        """A transient database failure: back off (no retry before the wait ends), warn at most
        every :data:`DB_WARN_EVERY_S`."""
        first, cap = DB_RETRY_BACKOFF_S
        self._db_backoff_s = min(cap, max(first, 2 * self._db_backoff_s))
        now = self.clock()
        self._db_retry_at = now + self._db_backoff_s
        if now - self._db_warned_at >= DB_WARN_EVERY_S:
            self._db_warned_at = now
            log.warning("%s failed (%s); retried with back-off up to %g s (%s)", what,
                        type(exc).__name__, cap, self.pending_writes)

    def _db_ok(self) -> None:
        self._db_backoff_s = 0.0
        self._db_retry_at = -math.inf

    def _flush_outbox(self) -> None:
        if not self._outbox or self._db_backing_off():
            return
        batch = list(self._outbox)
        try:
            with self.db.session() as s:
                for entry in batch:
                    s.add(AuditEvent(**entry))
        except Exception as exc:
            if transient_db_error(exc):
                self._db_failed(f"audit: storing {len(batch)} entries", exc)
                return
            self._drop_audit(batch, exc)
        else:
            self._db_ok()
            for _ in batch:
                self._outbox.popleft()

    def _drop_audit(self, batch: list[dict[str, Any]], exc: BaseException) -> None:
        """A batch that fails for good: stored one by one, the entries the database refuses are
        dropped with a log line (never retried forever)."""
        for entry in batch:
            try:
                with self.db.session() as s:
                    s.add(AuditEvent(**entry))
            except Exception as one:
                if transient_db_error(one):
                    self._db_failed("audit: storing an entry", one)
                    return
                log.error("audit: entry %r dropped: the database refuses it (%s: %s)",
                          entry.get("action"), type(one).__name__, str(one)[:200])
            self._outbox.popleft()

    @property
    def pending_writes(self) -> dict[str, int]:
        """What waits for the database: audit entries, RT events."""
        return {"audit": len(self._outbox), "events": len(self._retry_events)}

    def mark_interrupted(self) -> list[int]:
        """Trials left ``running`` by a previous server become ``interrupted`` (chunks kept)."""
        with self.db.session() as s:
            ids = list(s.scalars(select(Trial.id).where(Trial.status == "running")))
            if ids:
                s.execute(
                    update(Trial).where(Trial.id.in_(ids)).values(
                        status="interrupted",
                        fault="the server stopped while the trial ran",
                    )
                )
                add_audit(s, "server", "trial.interrupted", None, {"trial_ids": ids})
        return ids

    # ------------------------------------------------------------------ snapshot
    def snapshot(self) -> LiveSnapshot:
        with self._lock:
            st = self._rt_status
            trial = replace(self._trial) if self._trial is not None else None
            fault = self._fault if self._fault is not None else st.get("fault")
            return LiveSnapshot(
                rig=str(st.get("rig", self.settings.rig)),
                simulated=bool(st.get("simulated", self.settings.simulated)),
                rt_alive=self.rt.alive,
                rt_exitcode=self.rt.exitcode,
                estop=self._estop,
                estop_reason=self._estop_reason,
                fault=fault,
                flags=int(st.get("flags", 0) or 0),
                trial=trial,
                display_message=self._display_message,
                rt_status=dict(st),
            )

    def live_trial(self) -> LiveTrial | None:
        t = self.snapshot().trial
        if t is None:
            return None
        return LiveTrial(id=t.id, status=t.status, t_s=t.t_s, weights=t.weights,  # type: ignore[arg-type]
                         converged=t.converged, solution_deg=t.solution_deg)

    # ------------------------------------------------------------------ pump
    def pump_once(self) -> None:
        """Read new ring rows into the recorder, handle RT events, flush chunks when due,
        refresh the RT status. Called every ``recorder_interval_s`` and before control actions."""
        with self._pump_lock:
            now = time.monotonic()
            alive = self.rt.alive
            events: list[dict[str, Any]] = []
            try:
                self._read_rows()
                events = list(self.rt.client.poll_events() or [])
                if events:
                    self._read_rows()  # rows published before the events arrived
            except Exception as exc:
                if alive:
                    log.warning("pump: reading from the RT process failed: %s", exc)
            ending = any(e.get("type") == "trial_ended" for e in events)
            if ending or not alive or now - self._last_flush >= self.settings.commit_interval_s:
                self._flush()
                self._last_flush = now
            retry, self._retry_events = self._retry_events, []
            db_up = not (retry and self._db_backing_off())
            for ev in [*retry, *events]:
                if not db_up:  # kept, in order, for after the back-off (first failure stops)
                    self._keep_event(ev)
                    continue
                try:
                    self._apply_event(ev)
                except (SQLAlchemyError, OSError) as exc:
                    if transient_db_error(exc):
                        # kept, in order, until the database takes it: a lost trial_ended
                        # would leave the trial "running" forever
                        self._keep_event(ev)
                        db_up = False
                        self._db_failed(f"pump: storing RT event {ev.get('type')!r}", exc)
                    else:
                        log.error("pump: RT event %r dropped: the database refuses it (%s: %s)",
                                  ev.get("type"), type(exc).__name__, str(exc)[:200])
                        self.audit_later("server", "rt_event.dropped", None,
                                         {"type": ev.get("type"), "error": type(exc).__name__})
                except Exception:
                    log.exception("pump: could not apply RT event %r", ev.get("type"))
            if not alive and not self.stopping:
                try:
                    self._on_rt_dead()
                except Exception as exc:
                    log.warning("pump: recording the RT death failed (%s); retried", type(exc).__name__)
            elif now - self._last_status >= self.settings.status_interval_s:
                if self._refresh_status():
                    try:
                        self._reconcile()
                    except Exception as exc:
                        log.warning("pump: reconciliation failed (%s)", type(exc).__name__)
                self._last_status = now
            self._flush_outbox()
            if events and self.on_change is not None:
                self.on_change()

    def _keep_event(self, ev: dict[str, Any]) -> None:
        if len(self._retry_events) < MAX_PENDING:
            self._retry_events.append(ev)
        if ev.get("type") == "trial_ended" and ev.get("trial_id") is not None:
            with self._lock:  # the live view ends now, even while the database write waits
                t = self._trial
                if t is not None and t.id == int(ev["trial_id"]) and t.status == "running":
                    st = str(ev.get("status"))
                    t.status = st if st in TRIAL_FINAL_STATUSES else "aborted"

    def _read_rows(self) -> None:
        rows, self._cursor, lost = self.rt.client.read_new(self._cursor)
        rows = np.asarray(rows)
        if lost:
            log.warning("recorder: %d telemetry rows lost (ring overrun)", lost)
        if len(rows) or lost:
            self.recorder.ingest(rows, int(lost))
        if len(rows) and self.lsl_outlet is not None:
            # off the RT path: the server forwards the ring's rows, the tick never waits for LSL
            try:
                self.lsl_outlet.push_rows(rows)
            except Exception as exc:
                log.warning("LSL outlet: %s; publishing stopped", exc)
                self.lsl_outlet = None
        if len(rows):
            last = rows[-1]
            with self._lock:
                t = self._trial
                if t is not None and t.status == "running" and int(last[self._tid]) == t.id:
                    t.t_s = float(last[_T])

    def _flush(self) -> None:
        try:
            self.recorder.flush()
        except Exception:
            log.exception("recorder: writing chunks failed; rows kept for the next attempt")

    def _refresh_status(self) -> bool:
        """Ask the RT process for its status; True when it answered."""
        ack = self.rt.send({"type": "status"}, timeout_s=1.0)
        if ack.get("ok") and isinstance(ack.get("status"), dict):
            st = ack["status"]
            with self._lock:
                self._rt_status = st
                self._estop = bool(st.get("estop", self._estop))
                self._estop_reason = st.get("estop_reason") if self._estop else None
                self._display_message = st.get("display_message")
            return True
        return False

    def _reconcile(self) -> None:
        """Close trials the database calls running but the RT process no longer runs (for
        longer than ``reconcile_grace_s``, with no trial_ended waiting for retry): ``aborted``,
        with the reason in ``fault``. Skipped while a control action is in progress (a trial
        being started is running in the database before the RT process has it)."""
        if not self._control_lock.acquire(blocking=False):
            return
        try:
            st = self._rt_status
            rt_trial = st.get("trial") if isinstance(st.get("trial"), dict) else None
            rt_tid = int(rt_trial["id"]) if rt_trial and rt_trial.get("id") is not None else None
            waiting = {int(e["trial_id"]) for e in self._retry_events
                       if e.get("type") == "trial_ended" and e.get("trial_id") is not None}
            with self.db.sessionmaker() as s:
                running = list(s.scalars(select(Trial.id).where(Trial.status == "running")))
            # ids <= 0 are the server's own runs with no row (a protocol's warm-up, id -1)
            if rt_tid is not None and rt_tid > 0 and rt_tid not in running:
                self._stop_orphan(rt_tid)
            now = time.monotonic()
            for tid in list(self._missing_since):
                if tid not in running:
                    del self._missing_since[tid]
            for tid in running:
                if tid == rt_tid or tid in waiting:
                    self._missing_since.pop(tid, None)
                    continue
                since = self._missing_since.setdefault(tid, now)
                if now - since < self.reconcile_grace_s:
                    continue
                reason = self._last_fault_reason or "the real-time process no longer runs this trial"
                with self.db.session() as s:
                    s.execute(update(Trial).where(Trial.id == tid, Trial.status == "running").values(
                        status="aborted", ended_at=utcnow(), fault=reason))
                    add_audit(s, "server", "trial.reconciled", f"trial:{tid}",
                              {"status": "aborted", "rt_trial_id": rt_tid, "fault": reason})
                del self._missing_since[tid]
                log.warning("trial %s was running in the database only: closed as aborted", tid)
                with self._lock:
                    if self._trial is not None and self._trial.id == tid and self._trial.status == "running":
                        self._trial.status = "aborted"
        finally:
            self._control_lock.release()

    def _stop_orphan(self, rt_tid: int) -> None:
        """RT -> database: the RT process runs a trial with no running row (a start whose
        cancel was lost, a row deleted): stop it there, the robot must not move for nothing."""
        ack = self.rt.send({"type": "stop", "trial_id": rt_tid}, timeout_s=1.0)
        log.warning("trial %s ran on the RT process with no running trial row: stopped (%s)",
                    rt_tid, "ok" if ack.get("ok") else ack.get("error"))
        self.audit_later("server", "trial.reconciled", f"trial:{rt_tid}",
                         {"status": "stopped on the RT process", "reason": "no running trial row",
                          "ok": bool(ack.get("ok")), "error": ack.get("error")})

    def _on_rt_dead(self) -> None:
        with self._lock:
            if self._rt_dead_handled:
                return
            code = self.rt.exitcode
            self._fault = f"real-time process died (exit code {code})"
            if self._trial is not None and self._trial.status == "running":
                self._trial.status = "aborted"
        log.error("the real-time process died (exit code %s)", code)
        with self.db.session() as s:
            ids = list(s.scalars(select(Trial.id).where(Trial.status == "running")))
            for tid in ids:
                s.execute(update(Trial).where(Trial.id == tid).values(
                    status="aborted", ended_at=utcnow(), fault=self._fault))
            add_audit(s, "server", "rt.died", None, {"exitcode": code, "aborted_trials": ids})
        with self._lock:
            self._rt_dead_handled = True  # only once stored: a failed write is retried

    def _apply_event(self, ev: dict[str, Any]) -> None:
        kind = ev.get("type")
        if kind == "converged":
            tid = int(ev["trial_id"])
            sol = deg_or_none(ev.get("solution_rad"))
            tconv = finite_or_none(ev.get("declared_at_s", ev.get("t_s")))
            with self.db.session() as s:
                s.execute(update(Trial).where(Trial.id == tid).values(
                    converged=True, solution_deg=sol, convergence_time_s=tconv))
            with self._lock:
                if self._trial is not None and self._trial.id == tid:
                    self._trial.converged = True
                    self._trial.solution_deg = sol
                    self._trial.declared_at_s = tconv
        elif kind == "trial_ended":
            self._on_trial_ended(ev)
        elif kind in ("fault", "estop"):
            reason = str(ev.get("reason") or kind)
            self._last_fault_reason = reason
            with self._lock:
                if kind == "estop" or int(ev.get("flags", 0) or 0) & SafetyFlag.ESTOP:
                    self._estop = True
                    self._estop_reason = reason
                if kind == "fault":
                    self._fault = reason
            self.audit_later("rt", f"rt.{kind}", None,
                             {"reason": reason, "flags": flag_names(int(ev.get("flags", 0) or 0))})
        elif kind == "reset":
            with self._lock:
                self._estop = False
                self._estop_reason = None
                if not self._rt_dead_handled:
                    self._fault = None
        elif kind == "weights":
            tid = int(ev["trial_id"])
            w = [float(x) for x in ev.get("weights", [])]
            if len(w) == 4:
                with self.db.session() as s:
                    s.execute(update(Trial).where(Trial.id == tid).values(weights=w))
                with self._lock:
                    if self._trial is not None and self._trial.id == tid:
                        self._trial.weights = w

    def _on_trial_ended(self, ev: dict[str, Any]) -> None:
        tid = int(ev["trial_id"])
        status = str(ev.get("status"))
        if status not in TRIAL_FINAL_STATUSES:
            status = "aborted"
        r = ev.get("result") or {}
        rms_m = finite_or_none(r.get("rms_tracking_error_m"))
        values: dict[str, Any] = {
            "status": status,
            "ended_at": utcnow(),
            "converged": bool(r.get("converged", False)),
            "final_theta_deg": deg_or_none(r.get("final_theta_rad")),
            "rms_tracking_error_cm": None if rms_m is None else rms_m * 100.0,
            "mean_J": finite_or_none(r.get("mean_J")),
            "duration_s": finite_or_none(r.get("duration_s")),
        }
        if r.get("converged"):
            values["solution_deg"] = deg_or_none(r.get("solution_rad"))
            values["convergence_time_s"] = finite_or_none(r.get("convergence_time_s"))
        if status == "aborted":
            values["fault"] = self._last_fault_reason or "aborted by the real-time process"
        extra = {k: r[k] for k in ("seeker", "evidence") if r.get(k) is not None}
        outs = r.get("objective_outputs")
        if isinstance(outs, dict) and outs:  # the objective's extra outputs, last values, by name
            extra["objective_outputs"] = {str(k): finite_or_none(v) for k, v in outs.items()}
        if r.get("probe") is not None:  # probe trials: the fitted landscape, in the config JSON
            extra["probe_result"] = probe_report(r, status, values.get("fault"))
        with self._lock:  # the live view ends now, even while the database write waits
            if self._trial is not None and self._trial.id == tid:
                self._trial.status = status
        with self.db.session() as s:
            trial = s.get(Trial, tid)
            if trial is None or trial.status != "running":
                return
            for k, v in values.items():
                setattr(trial, k, v)
            if extra:  # the verdict with its evidence is kept in the trial's config JSON
                trial.config = {**(trial.config or {}), **extra}
            add_audit(s, "rt", "trial.ended", f"trial:{tid}", {"status": status})
        with self._lock:
            if self._trial is not None and self._trial.id == tid:
                self._trial.status = status
                self._trial.converged = values["converged"]
                if "solution_deg" in values:
                    self._trial.solution_deg = values["solution_deg"]

    # ------------------------------------------------------------------ control (REST + ws)
    def _require_rt(self) -> None:
        if not self.rt.alive:
            raise Unavailable(self._fault or "the real-time process is not running")

    def _running_trial(self, s: Session) -> Trial | None:
        return s.scalar(select(Trial).where(Trial.status == "running").order_by(Trial.id.desc()))

    def _mvc_config(self, rt_config: dict[str, Any], session_id: int | None, trial_id: int) -> dict[str, Any]:
        """The start_trial config on %MVC activations from the session's latest calibration;
        the trial row gets the normalisation and the rescaled gain it ran with."""
        from backend.protocols.engine import mvc_trial_payload

        with self.db.session() as s:
            cal = None
            if session_id is not None:
                cal = s.scalar(select(Calibration).where(Calibration.session_id == session_id)
                               .order_by(Calibration.id.desc()))
            if cal is None:
                s.execute(delete(Trial).where(Trial.id == trial_id))
                s.commit()
                raise FieldError("objective_units 'mvc' needs a session with a calibration "
                                 "(POST /api/sessions/{id}/calibration); use 'volts' otherwise",
                                 "objective_units")
            out = mvc_trial_payload(rt_config, cal.rest_v, cal.mvc_v)
            trial = s.get(Trial, trial_id)
            if trial is not None:
                trial.config = {**(trial.config or {}), "objective_units": "mvc",
                                "normalization": out["normalization"], "calibration_id": cal.id,
                                "esc_k_rescaled": out["esc"]["k"]}
                trial.esc = dict(out["esc"])
            s.commit()
        return out

    def start_trial(self, who: Principal, body: TrialCreate, ip: str | None = None) -> TrialPublic:
        """Create the trial row and start it on the RT process. 409 while another trial runs
        or the e-stop is latched; 422 for an unknown subject/session."""
        weights = body.resolved_weights()
        with self._control_lock:
            self._require_rt()
            self.pump_once()
            with self.db.session() as s:
                subject_id = body.subject_id
                if subject_id is not None and s.get(Subject, subject_id) is None:
                    raise FieldError(f"no subject with id {subject_id}", "subject_id")
                if body.session_id is not None:
                    sess = s.get(TrainingSession, body.session_id)
                    if sess is None:
                        raise FieldError(f"no session with id {body.session_id}", "session_id")
                    if subject_id is not None and sess.subject_id != subject_id:
                        raise FieldError(
                            f"session {sess.id} belongs to subject {sess.subject_id}, not {subject_id}",
                            "session_id",
                        )
                    subject_id = sess.subject_id
                running = self._running_trial(s)
                if running is not None:
                    raise Conflict(f"trial {running.id} is running; stop it first")
                snap = self.snapshot()
                if snap.estop:
                    raise Conflict(f"e-stop latched ({snap.estop_reason or 'no reason'}); reset it first")
                esc = body.esc.model_dump()
                config = body.model_dump(mode="json")
                config["weights"] = weights
                trial = Trial(
                    session_id=body.session_id, subject_id=subject_id, created_by=who.user_id,
                    config=config, weights=weights, weight_changes=[], status="running",
                    theta0_deg=body.theta0_deg, esc=esc, max_duration_s=body.max_duration_s,
                    stop_on_convergence=body.stop_on_convergence,
                )
                s.add(trial)
                s.flush()
                trial_id = trial.id
            rt_config = rt_trial_config(trial_id, weights, body.model_dump(), esc, exercise=body.exercise,
                                        seeker=body.seeker, seeker_params=body.seeker_params,
                                        objective=body.objective, objective_params=body.objective_params)
            if body.mode == "probe":  # hold N orientations, fit the landscape (backend.probe)
                from backend.probe import probe_trial_config

                rt_config.update(probe_trial_config(weights, body.exercise, body.probe_orientations,
                                                    body.probe_revolutions))
            if body.objective_units == "mvc":
                rt_config = self._mvc_config(rt_config, body.session_id, trial_id)
            cmd = {"type": "start_trial", "config": rt_config}
            ack = self.rt.send(cmd)
            if not ack.get("ok") and ack.get("unavailable") and self.rt.alive:
                # The answer timed out: the RT side drops the command when it arrives late, and
                # a start it took just in time is cancelled here; never a ghost trial.
                self.rt.send({"type": "stop", "trial_id": trial_id}, timeout_s=2.0)
            with self.db.session() as s:
                if not ack.get("ok"):
                    s.execute(delete(Trial).where(Trial.id == trial_id))
                    add_audit(s, who, "trial.start_refused", None,
                              {"error": str(ack.get("error")), "weights": weights}, ip)
                    s.commit()
                    msg = f"the real-time process refused the trial: {ack.get('error')}"
                    if ack.get("unavailable") or ack.get("late"):
                        raise Unavailable(msg)
                    if ack.get("field"):
                        raise FieldError(msg, str(ack["field"]))
                    raise Conflict(msg)
                add_audit(s, who, "trial.start", f"trial:{trial_id}",
                          {"weights": weights, "theta0_deg": body.theta0_deg,
                           "max_duration_s": body.max_duration_s, "esc": esc,
                           "subject_id": subject_id, "session_id": body.session_id}, ip)
            with self._lock:
                self._trial = LiveTrialInfo(id=trial_id, status="running", weights=weights, t_s=0.0)
        if self.on_change is not None:
            self.on_change()
        return self.get_trial(trial_id)

    def _resolve_running(self, s: Session, trial_id: int | None) -> Trial:
        if trial_id is None:
            trial = self._running_trial(s)
            if trial is None:
                raise Conflict("no trial is running")
            return trial
        trial = s.get(Trial, trial_id)
        if trial is None:
            raise NotFound(f"no trial with id {trial_id}")
        if trial.status != "running":
            raise Conflict(f"trial {trial_id} is not running (status {trial.status})")
        return trial

    def stop_trial(self, who: Principal, trial_id: int | None, ip: str | None = None) -> TrialPublic:
        """Stop the running trial (status ``stopped``)."""
        with self._control_lock:
            with self.db.session() as s:
                tid = self._resolve_running(s, trial_id).id
            self._require_rt()
            ack = self.rt.send({"type": "stop", "trial_id": tid})
            self.pump_once()
            with self.db.session() as s:
                add_audit(s, who, "trial.stop", f"trial:{tid}",
                          {"ok": bool(ack.get("ok")), "error": ack.get("error")}, ip)
            if not ack.get("ok"):
                if ack.get("unavailable"):
                    raise Unavailable(str(ack.get("error")))
                trial = self.get_trial(tid)
                if trial.status != "running":
                    return trial  # it ended on its own meanwhile
                raise Conflict(f"the real-time process refused to stop trial {tid}: {ack.get('error')}")
        return self.get_trial(tid)

    def set_weights(self, who: Principal, trial_id: int | None, body: WeightsUpdate,
                    ip: str | None = None) -> TrialPublic:
        """Change W_m of the running trial, effective immediately."""
        weights = body.resolved_weights()
        with self._control_lock:
            with self.db.session() as s:
                tid = self._resolve_running(s, trial_id).id
            self._require_rt()
            ack = self.rt.send({"type": "set_weights", "weights": weights})
            if not ack.get("ok"):
                if ack.get("unavailable"):
                    raise Unavailable(str(ack.get("error")))
                if ack.get("field"):
                    raise FieldError(str(ack.get("error")), str(ack["field"]))
                raise Conflict(f"the real-time process refused the weights: {ack.get('error')}")
            row = self.rt.latest()
            t_s = float(row[_T]) if row is not None and int(row[self._tid]) == tid else None
            with self.db.session() as s:
                trial = s.get(Trial, tid)
                assert trial is not None
                trial.weights = weights
                trial.weight_changes = [*trial.weight_changes,
                                        {"t_s": t_s, "weights": weights, "by": who.username}]
                add_audit(s, who, "trial.weights", f"trial:{tid}",
                          {"weights": weights, "priorities": body.priorities, "t_s": t_s}, ip)
            with self._lock:
                if self._trial is not None and self._trial.id == tid:
                    self._trial.weights = weights
        return self.get_trial(tid)

    def estop(self, who: Principal, reason: str | None, ip: str | None = None) -> dict[str, Any]:
        """Latch the e-stop (the running trial ends ``aborted``): delivered to the RT process
        first, through a path no command in flight can hold up, with no database access; the
        audit entry is queued and stored by the pump (retried while the database is down).
        Raises :class:`Unavailable` (503) only when the RT process did not take it."""
        text = " ".join(str(reason).split()) if reason else ""
        short = text[:ESTOP_REASON_CHARS] + ("…" if len(text) > ESTOP_REASON_CHARS else "")
        why = f"{short} (by {who.username})" if short else f"e-stop by {who.username}"
        delivered, error = self.rt.estop(why)
        with self._lock:
            self._estop = True
            self._estop_reason = why
        details: dict[str, Any] = {"reason": text[:ESTOP_REASON_STORED_CHARS] or None,
                                   "ok": delivered}
        if len(text) > ESTOP_REASON_STORED_CHARS:
            details["reason_truncated_from_chars"] = len(text)
        if error:
            details["error"] = error
        self.audit_later(who, "estop", None, details, ip)
        if self.on_change is not None:
            self.on_change()
        if not delivered:
            raise Unavailable(f"e-stop could not be delivered: {error}; use the rig's hardware stop")
        return self.estop_state()

    def reset(self, who: Principal, ip: str | None = None) -> dict[str, Any]:
        """Clear the e-stop latch and faults if their cause is gone; nothing resumes. The reset
        carries the e-stop word's request number from now: an e-stop posted after this call
        began (while it waits for a lock or the channel) is never undone by it."""
        stamp = self.rt.estop_seq()
        with self._control_lock:
            self._require_rt()
            cmd: dict[str, Any] = {"type": "reset"}
            if stamp is not None:
                cmd["estop_seq"] = stamp
            ack = self.rt.send(cmd)
            with self.db.session() as s:
                add_audit(s, who, "estop.reset", None,
                          {"ok": bool(ack.get("ok")), "error": ack.get("error")}, ip)
            if not ack.get("ok"):
                if ack.get("unavailable"):
                    raise Unavailable(str(ack.get("error")))
                raise Conflict(f"reset refused: {ack.get('error')}")
            with self._lock:
                self._estop = False
                self._estop_reason = None
                self._fault = None
            self.pump_once()
            self._refresh_status()
        return self.estop_state()

    def display(self, who: Principal, message: str | None, ip: str | None = None) -> dict[str, Any]:
        """Set (or clear, with None) the overlay text of the subject display."""
        self._require_rt()
        ack = self.rt.send({"type": "display", "message": message})
        if not ack.get("ok"):
            raise Unavailable(str(ack.get("error")))
        with self._lock:
            self._display_message = message
        with self.db.session() as s:
            add_audit(s, who, "display", None, {"message": message}, ip)
        return {"display_message": message}

    def estop_state(self) -> dict[str, Any]:
        snap = self.snapshot()
        return {"estop": snap.estop, "estop_reason": snap.estop_reason, "fault": snap.fault}

    # ------------------------------------------------------------------ reading trials
    def trial_public(self, trial: Trial) -> TrialPublic:
        theta_deg = trial.final_theta_deg
        t_s: float | None = None
        if trial.status == "running":
            row = self.rt.latest()
            if row is not None and int(row[self._tid]) == trial.id:
                theta_deg = deg_or_none(row[_THETA_HAT])
                t_s = float(row[_T])
        cfg = trial.config or {}
        return TrialPublic(
            id=trial.id,
            status=trial.status,  # type: ignore[arg-type]
            subject_id=trial.subject_id,
            session_id=trial.session_id,
            created_by=trial.created_by,
            weights=[float(x) for x in trial.weights],
            initial_weights=[float(x) for x in cfg.get("weights", trial.weights)],
            priorities=cfg.get("priorities"),
            weight_changes=[WeightChange(**c) for c in trial.weight_changes or []],
            theta0_deg=trial.theta0_deg,
            theta_deg=theta_deg,
            t_s=t_s,
            solution_deg=trial.solution_deg,
            convergence_time_s=trial.convergence_time_s,
            converged=trial.converged,
            rms_tracking_error_cm=trial.rms_tracking_error_cm,
            mean_J=trial.mean_J,
            duration_s=trial.duration_s,
            max_duration_s=trial.max_duration_s,
            stop_on_convergence=trial.stop_on_convergence,
            esc={k: float(v) for k, v in (trial.esc or {}).items()},
            seeker=cfg.get("seeker"),
            evidence=cfg.get("evidence"),
            exercise=cfg.get("exercise"),
            mode=str(cfg.get("mode") or "esc"),
            probe=cfg.get("probe_result"),
            started_at=trial.started_at,
            ended_at=trial.ended_at,
            fault=trial.fault,
            n_samples=trial.n_samples,
            lost_samples=trial.lost_samples,
            flags_seen=flag_names(trial.flags_seen),
            objective_units=cfg.get("objective_units", "volts"),
            objective=str(cfg.get("objective") or "weighted"),
            objective_params={str(k): float(v) for k, v in (cfg.get("objective_params") or {}).items()},
            objective_outputs=cfg.get("objective_outputs"),
        )

    def get_trial(self, trial_id: int) -> TrialPublic:
        with self.db.sessionmaker() as s:
            trial = s.get(Trial, trial_id)
            if trial is None:
                raise NotFound(f"no trial with id {trial_id}")
            return self.trial_public(trial)

    def shutdown(self) -> None:
        """Final flush of anything recorded (the RT client is shut down by its owner)."""
        with self._pump_lock:
            with contextlib.suppress(Exception):
                self._read_rows()
            self._flush()
            if self.lsl_outlet is not None:
                with contextlib.suppress(Exception):
                    self.lsl_outlet.close()
                self.lsl_outlet = None
