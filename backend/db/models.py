"""SQLAlchemy 2 models of the MyoSeek database.

Tables: users, api_tokens, subjects, sessions, trials, trial_chunks, calibrations,
audit_events, server_secrets. Times are timezone-aware UTC datetimes. Subjects carry a
pseudonymous code only: no names or other identities are stored anywhere.

Changing a model needs a new Alembic revision in ``backend/db/migrations/versions``.
"""

from __future__ import annotations

from datetime import UTC, datetime
from typing import Any

from sqlalchemy import (
    JSON,
    Boolean,
    CheckConstraint,
    DateTime,
    Float,
    ForeignKey,
    Index,
    Integer,
    LargeBinary,
    MetaData,
    String,
    Text,
    UniqueConstraint,
)
from sqlalchemy.engine import Dialect
from sqlalchemy.orm import DeclarativeBase, Mapped, mapped_column, relationship
from sqlalchemy.types import TypeDecorator

ROLES: tuple[str, ...] = ("admin", "therapist", "observer")
TRIAL_STATUSES: tuple[str, ...] = (
    "running",
    "converged",
    "completed",
    "stopped",
    "aborted",
    "interrupted",
)
#: statuses of a trial that has ended
TRIAL_FINAL_STATUSES: tuple[str, ...] = TRIAL_STATUSES[1:]
SEXES: tuple[str, ...] = ("female", "male", "other", "unknown")
HANDEDNESS: tuple[str, ...] = ("right", "left", "ambidextrous", "unknown")


def load_all_models() -> None:
    """Import every ``backend.db.*_models`` module, so that :data:`Base.metadata` holds all
    tables (Alembic autogenerate and the schema test need the complete set)."""
    import importlib
    import pkgutil

    import backend.db as pkg

    for info in pkgutil.iter_modules(pkg.__path__):
        if info.name.endswith("_models"):
            importlib.import_module(f"{pkg.__name__}.{info.name}")


def utcnow() -> datetime:
    """Current time, timezone-aware UTC."""
    return datetime.now(UTC)


def _new_salt() -> str:
    import secrets

    return secrets.token_hex(8)


def _in(values: tuple[str, ...]) -> str:
    return "(" + ", ".join(f"'{v}'" for v in values) + ")"


class UtcDateTime(TypeDecorator[datetime]):
    """A datetime stored as UTC and always returned timezone-aware (SQLite keeps no zone)."""

    impl = DateTime(timezone=True)
    cache_ok = True

    def process_bind_param(self, value: datetime | None, dialect: Dialect) -> datetime | None:
        if value is None:
            return None
        if value.tzinfo is None:
            raise ValueError("naive datetime given to a UTC column; pass a timezone-aware datetime")
        value = value.astimezone(UTC)
        if dialect.name == "sqlite":
            return value.replace(tzinfo=None)
        return value

    def process_result_value(self, value: datetime | None, dialect: Dialect) -> datetime | None:
        if value is None:
            return None
        if value.tzinfo is None:
            return value.replace(tzinfo=UTC)
        return value.astimezone(UTC)


NAMING = {
    "ix": "ix_%(column_0_label)s",
    "uq": "uq_%(table_name)s_%(column_0_name)s",
    "ck": "ck_%(table_name)s_%(constraint_name)s",
    "fk": "fk_%(table_name)s_%(column_0_name)s_%(referred_table_name)s",
    "pk": "pk_%(table_name)s",
}


class Base(DeclarativeBase):
    metadata = MetaData(naming_convention=NAMING)
    type_annotation_map = {datetime: UtcDateTime(), dict[str, Any]: JSON, list[Any]: JSON}


class User(Base):
    __tablename__ = "users"
    __table_args__ = (CheckConstraint(f"role IN {_in(ROLES)}", name="role"),)

    id: Mapped[int] = mapped_column(primary_key=True)
    username: Mapped[str] = mapped_column(String(64), unique=True)
    password_hash: Mapped[str] = mapped_column(String(255))
    role: Mapped[str] = mapped_column(String(16))
    disabled: Mapped[bool] = mapped_column(Boolean, default=False)
    #: bumped on password change / disable: login tokens carry it and die with it
    token_epoch: Mapped[int] = mapped_column(Integer, default=0)
    #: random per user, carried by login tokens: a later user under a reused id (SQLite reuses
    #: the highest id after a delete) has another salt, so old tokens never log in as them
    token_salt: Mapped[str | None] = mapped_column(String(32), default=_new_salt)
    created_at: Mapped[datetime] = mapped_column(default=utcnow)
    last_login_at: Mapped[datetime | None] = mapped_column(default=None)

    tokens: Mapped[list[ApiToken]] = relationship(
        back_populates="user", cascade="all, delete-orphan", passive_deletes=True
    )


class ApiToken(Base):
    """A long-lived bearer token for study automation; only its SHA-256 is stored."""

    __tablename__ = "api_tokens"

    id: Mapped[int] = mapped_column(primary_key=True)
    user_id: Mapped[int] = mapped_column(ForeignKey("users.id", ondelete="CASCADE"), index=True)
    name: Mapped[str] = mapped_column(String(100))
    token_hash: Mapped[str] = mapped_column(String(64), unique=True)
    prefix: Mapped[str] = mapped_column(String(16))
    created_at: Mapped[datetime] = mapped_column(default=utcnow)
    last_used_at: Mapped[datetime | None] = mapped_column(default=None)
    expires_at: Mapped[datetime | None] = mapped_column(default=None)
    revoked_at: Mapped[datetime | None] = mapped_column(default=None)

    user: Mapped[User] = relationship(back_populates="tokens")


class Subject(Base):
    __tablename__ = "subjects"
    __table_args__ = (
        CheckConstraint(f"sex IS NULL OR sex IN {_in(SEXES)}", name="sex"),
        CheckConstraint(f"handedness IS NULL OR handedness IN {_in(HANDEDNESS)}", name="handedness"),
    )

    id: Mapped[int] = mapped_column(primary_key=True)
    code: Mapped[str] = mapped_column(String(32), unique=True)
    sex: Mapped[str | None] = mapped_column(String(16), default=None)
    birth_year: Mapped[int | None] = mapped_column(Integer, default=None)
    height_cm: Mapped[float | None] = mapped_column(Float, default=None)
    mass_kg: Mapped[float | None] = mapped_column(Float, default=None)
    handedness: Mapped[str | None] = mapped_column(String(16), default=None)
    notes: Mapped[str] = mapped_column(Text, default="")
    created_at: Mapped[datetime] = mapped_column(default=utcnow)


class TrainingSession(Base):
    """One visit of a subject (a series of trials)."""

    __tablename__ = "sessions"

    id: Mapped[int] = mapped_column(primary_key=True)
    subject_id: Mapped[int] = mapped_column(ForeignKey("subjects.id", ondelete="RESTRICT"), index=True)
    started_by: Mapped[int | None] = mapped_column(
        ForeignKey("users.id", ondelete="SET NULL"), default=None
    )
    notes: Mapped[str] = mapped_column(Text, default="")
    created_at: Mapped[datetime] = mapped_column(default=utcnow)


class Trial(Base):
    """One ESC run: configuration, status and result (signals live in :class:`TrialChunk`)."""

    __tablename__ = "trials"
    __table_args__ = (
        CheckConstraint(f"status IN {_in(TRIAL_STATUSES)}", name="status"),
        Index("ix_trials_status_started", "status", "started_at"),
    )

    id: Mapped[int] = mapped_column(primary_key=True)
    session_id: Mapped[int | None] = mapped_column(
        ForeignKey("sessions.id", ondelete="SET NULL"), index=True, default=None
    )
    subject_id: Mapped[int | None] = mapped_column(
        ForeignKey("subjects.id", ondelete="SET NULL"), index=True, default=None
    )
    created_by: Mapped[int | None] = mapped_column(
        ForeignKey("users.id", ondelete="SET NULL"), default=None
    )
    #: the full request as accepted (weights, theta0_deg, esc, durations ...)
    config: Mapped[dict[str, Any]] = mapped_column(JSON)
    #: W_m in force (updated by mid-trial changes; the initial ones are in config)
    weights: Mapped[list[Any]] = mapped_column(JSON)
    #: [{"t_s", "weights", "by"}] mid-trial weight changes
    weight_changes: Mapped[list[Any]] = mapped_column(JSON, default=list)
    status: Mapped[str] = mapped_column(String(16), default="running")
    theta0_deg: Mapped[float] = mapped_column(Float, default=0.0)
    esc: Mapped[dict[str, Any]] = mapped_column(JSON)
    max_duration_s: Mapped[float] = mapped_column(Float)
    stop_on_convergence: Mapped[bool] = mapped_column(Boolean, default=True)

    solution_deg: Mapped[float | None] = mapped_column(Float, default=None)
    convergence_time_s: Mapped[float | None] = mapped_column(Float, default=None)
    converged: Mapped[bool] = mapped_column(Boolean, default=False)
    final_theta_deg: Mapped[float | None] = mapped_column(Float, default=None)
    rms_tracking_error_cm: Mapped[float | None] = mapped_column(Float, default=None)
    mean_J: Mapped[float | None] = mapped_column(Float, default=None)
    duration_s: Mapped[float | None] = mapped_column(Float, default=None)

    started_at: Mapped[datetime] = mapped_column(default=utcnow)
    ended_at: Mapped[datetime | None] = mapped_column(default=None)
    fault: Mapped[str | None] = mapped_column(Text, default=None)

    #: rows stored in chunks, rows lost by the recorder (ring overrun), OR of all safety flags seen
    n_samples: Mapped[int] = mapped_column(Integer, default=0)
    lost_samples: Mapped[int] = mapped_column(Integer, default=0)
    flags_seen: Mapped[int] = mapped_column(Integer, default=0)


class TrialChunk(Base):
    """A slice of a trial's full-rate signals: ``n_rows`` rows, compressed (see recorder)."""

    __tablename__ = "trial_chunks"
    __table_args__ = (UniqueConstraint("trial_id", "seq", name="uq_trial_chunks_trial_seq"),)

    id: Mapped[int] = mapped_column(primary_key=True)
    trial_id: Mapped[int] = mapped_column(ForeignKey("trials.id", ondelete="CASCADE"), index=True)
    seq: Mapped[int] = mapped_column(Integer)
    t0_s: Mapped[float] = mapped_column(Float)
    n_rows: Mapped[int] = mapped_column(Integer)
    layout_version: Mapped[int] = mapped_column(Integer)
    codec: Mapped[str] = mapped_column(String(16))
    data: Mapped[bytes] = mapped_column(LargeBinary)
    created_at: Mapped[datetime] = mapped_column(default=utcnow)


class Calibration(Base):
    """EMG normalisation values of one session: rest and MVC envelope per muscle (V)."""

    __tablename__ = "calibrations"

    id: Mapped[int] = mapped_column(primary_key=True)
    session_id: Mapped[int] = mapped_column(ForeignKey("sessions.id", ondelete="CASCADE"), index=True)
    rest_v: Mapped[dict[str, Any]] = mapped_column(JSON)
    mvc_v: Mapped[dict[str, Any]] = mapped_column(JSON)
    notes: Mapped[str] = mapped_column(Text, default="")
    created_by: Mapped[int | None] = mapped_column(
        ForeignKey("users.id", ondelete="SET NULL"), default=None
    )
    created_at: Mapped[datetime] = mapped_column(default=utcnow)


class AuditEvent(Base):
    """Who changed what, when. ``username`` is copied so the trail survives user deletion."""

    __tablename__ = "audit_events"

    id: Mapped[int] = mapped_column(primary_key=True)
    at: Mapped[datetime] = mapped_column(default=utcnow, index=True)
    user_id: Mapped[int | None] = mapped_column(
        ForeignKey("users.id", ondelete="SET NULL"), default=None
    )
    username: Mapped[str | None] = mapped_column(String(64), default=None)
    action: Mapped[str] = mapped_column(String(64), index=True)
    target: Mapped[str | None] = mapped_column(String(128), default=None)
    details: Mapped[dict[str, Any]] = mapped_column(JSON, default=dict)
    ip: Mapped[str | None] = mapped_column(String(64), default=None)


class ServerSecret(Base):
    """Server-generated secrets that must survive restarts (the token signing key)."""

    __tablename__ = "server_secrets"

    name: Mapped[str] = mapped_column(String(64), primary_key=True)
    value: Mapped[str] = mapped_column(Text)
    created_at: Mapped[datetime] = mapped_column(default=utcnow)
