"""Engine, sessions and migrations.

SQLite connections get ``journal_mode=WAL``, ``foreign_keys=ON`` and a busy timeout (the
recorder thread and request threads write concurrently); any other SQLAlchemy URL
(PostgreSQL: ``postgresql+psycopg://user@host/db``) is used as given.
"""

from __future__ import annotations

from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

from sqlalchemy import Engine, create_engine, event
from sqlalchemy.engine import make_url
from sqlalchemy.orm import Session, sessionmaker

from core.errors import ConfigurationError

MIGRATIONS_DIR = Path(__file__).resolve().parent / "migrations"
#: seconds a PostgreSQL connect may take (libpq ``connect_timeout``)
CONNECT_TIMEOUT_S = 3


class DatabaseError(ConfigurationError, ValueError):
    """Bad database configuration (URL, migrations)."""


def _sqlite_pragmas(dbapi_conn: Any, _record: Any) -> None:
    cur = dbapi_conn.cursor()
    try:
        cur.execute("PRAGMA journal_mode=WAL")
        cur.execute("PRAGMA foreign_keys=ON")
        cur.execute("PRAGMA busy_timeout=10000")
        cur.execute("PRAGMA synchronous=NORMAL")
    finally:
        cur.close()


def default_url() -> str:
    from backend.settings import Settings

    return Settings().database_url


def make_engine(url: str) -> Engine:
    """An engine for ``url``; SQLite gets WAL, foreign keys and a busy timeout on connect."""
    try:
        parsed = make_url(url)
    except Exception:
        # not echoing the URL: it may hold a password
        raise DatabaseError(
            "database_url is not a SQLAlchemy URL; accepted e.g. sqlite:///./myoseek.db or "
            "postgresql+psycopg://user:password@host/db"
        ) from None
    if parsed.get_backend_name() == "sqlite":
        if parsed.database in (None, "", ":memory:"):
            raise DatabaseError(
                "database_url: an in-memory SQLite database cannot be shared by the recorder "
                "and the request threads; give a file, e.g. sqlite:///./myoseek.db"
            )
        engine = create_engine(url, connect_args={"check_same_thread": False, "timeout": 10})
        event.listen(engine, "connect", _sqlite_pragmas)
        return engine
    connect_args: dict[str, Any] = {}
    if parsed.get_backend_name() == "postgresql":
        # a hung connect (a PostgreSQL host gone from the network) fails in 3 s, not minutes
        connect_args["connect_timeout"] = CONNECT_TIMEOUT_S
    return create_engine(url, pool_pre_ping=True, connect_args=connect_args)


class Database:
    """An engine plus its session factory."""

    def __init__(self, url: str) -> None:
        self.url = url
        self.engine = make_engine(url)
        self.sessionmaker: sessionmaker[Session] = sessionmaker(self.engine, expire_on_commit=False)

    @contextmanager
    def session(self) -> Iterator[Session]:
        """A session that commits on success and rolls back on error."""
        s = self.sessionmaker()
        try:
            yield s
            s.commit()
        except BaseException:
            s.rollback()
            raise
        finally:
            s.close()

    def dispose(self) -> None:
        self.engine.dispose()


def alembic_config(url: str) -> Any:
    """An Alembic ``Config`` pointing at the packaged migrations, for ``url``."""
    from alembic.config import Config

    cfg = Config()
    cfg.set_main_option("script_location", str(MIGRATIONS_DIR))
    # Config values go through ConfigParser interpolation: escape '%' in URLs.
    cfg.set_main_option("sqlalchemy.url", url.replace("%", "%%"))
    return cfg


def upgrade(url: str | None = None, revision: str = "head") -> None:
    """Apply the Alembic migrations to ``url`` (default: ``MYOSEEK_DATABASE_URL`` / settings)."""
    from alembic import command

    url = url or default_url()
    make_engine(url).dispose()  # validates the URL with a clear message
    command.upgrade(alembic_config(url), revision)


def current_revision(url: str) -> str | None:
    """The revision the database at ``url`` is at (None if never migrated)."""
    from alembic.runtime.migration import MigrationContext

    engine = make_engine(url)
    try:
        with engine.connect() as conn:
            return MigrationContext.configure(conn).get_current_revision()
    finally:
        engine.dispose()
