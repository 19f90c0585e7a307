"""Database layer: migrations match the models, SQLite pragmas, chunk codec, recorder."""

from __future__ import annotations

import zlib
from datetime import UTC, datetime

import numpy as np
import pytest
from alembic.autogenerate import compare_metadata
from alembic.runtime.migration import MigrationContext
from sqlalchemy import inspect, select, text
from sqlalchemy.exc import DBAPIError, IntegrityError

from backend.db.models import Base, Subject, Trial, TrialChunk, User, load_all_models
from backend.db.recorder import (
    CHUNK_SLICES,
    CHUNK_WIDTH,
    ChunkFormatError,
    TrialRecorder,
    decode_chunk,
    encode_rows,
    iter_trial_samples,
)
from backend.db.session import Database, DatabaseError, current_revision, make_engine, upgrade
from core.telemetry import FIELDS, ROW_WIDTH, SafetyFlag


@pytest.fixture
def db(db_url: str):
    upgrade(db_url)
    d = Database(db_url)
    yield d
    d.dispose()


def _rows(n: int, trial_id: int, t0: float = 0.0, flags: int = 0) -> np.ndarray:
    rows = np.zeros((n, ROW_WIDTH))
    rows[:, FIELDS["t_s"].start] = t0 + np.arange(n) / 2000.0
    rows[:, FIELDS["trial_id"].start] = trial_id
    rows[:, FIELDS["theta_rad"].start] = np.linspace(0, 1, n)
    rows[:, FIELDS["emg_v"]] = np.arange(n)[:, None] * 1e-6 + np.arange(4)
    rows[:, FIELDS["flags"].start] = flags
    rows[:, FIELDS["q_rad"]] = 7.0  # not exported: must not appear in chunks
    return rows


def _trial(db: Database) -> int:
    with db.session() as s:
        t = Trial(config={}, weights=[1, 5, 3, 5], esc={}, max_duration_s=60.0)
        s.add(t)
        s.flush()
        return t.id


def test_migrations_create_exactly_the_models(db_url: str) -> None:
    load_all_models()
    upgrade(db_url)
    assert current_revision(db_url) is not None
    engine = make_engine(db_url)
    with engine.connect() as conn:
        diff = compare_metadata(MigrationContext.configure(conn, opts={"compare_type": True}), Base.metadata)
        tables = set(inspect(conn).get_table_names())
    engine.dispose()
    assert diff == [], f"models and migrations differ (write an Alembic revision): {diff}"
    assert {"users", "api_tokens", "subjects", "sessions", "trials", "trial_chunks", "calibrations",
            "audit_events"} <= tables
    upgrade(db_url)  # idempotent


def test_sqlite_connections_use_wal_and_foreign_keys(tmp_path) -> None:
    url = f"sqlite:///{tmp_path / 'w.db'}"
    upgrade(url)
    d = Database(url)
    with d.engine.connect() as conn:
        assert conn.exec_driver_sql("PRAGMA journal_mode").scalar() == "wal"
        assert conn.exec_driver_sql("PRAGMA foreign_keys").scalar() == 1
    with pytest.raises(IntegrityError), d.session() as s:
        s.add(TrialChunk(trial_id=999, seq=1, t0_s=0, n_rows=0, layout_version=1, codec="zlib-f8", data=b""))
    d.dispose()


def test_in_memory_sqlite_is_refused_with_reason() -> None:
    with pytest.raises(DatabaseError, match="in-memory"):
        make_engine("sqlite://")


def test_datetimes_come_back_aware_utc(db: Database) -> None:
    with db.session() as s:
        s.add(User(username="u1", password_hash="x", role="observer"))
    with db.session() as s:
        u = s.scalar(select(User).where(User.username == "u1"))
        assert u is not None and u.created_at.tzinfo is not None
        assert abs((datetime.now(UTC) - u.created_at).total_seconds()) < 60


def test_role_and_unique_code_constraints(db: Database) -> None:
    with pytest.raises(IntegrityError), db.session() as s:
        s.add(User(username="bad", password_hash="x", role="superuser"))
    with db.session() as s:
        s.add(Subject(code="S001"))
    with pytest.raises(IntegrityError), db.session() as s:
        s.add(Subject(code="S001"))


def test_chunk_round_trip_keeps_export_columns_bit_exact() -> None:
    rows = _rows(500, 3)
    rows[10, FIELDS["J"].start] = np.nan
    data = encode_rows(rows)
    out = decode_chunk(data, 500)
    assert out.shape == (500, CHUNK_WIDTH)
    for name, sl in CHUNK_SLICES.items():
        np.testing.assert_array_equal(out[:, sl], rows[:, FIELDS[name]])
    assert not np.any(out == 7.0)  # q_rad not stored
    # stored as zlib-compressed little-endian float64
    assert len(zlib.decompress(data)) == 500 * CHUNK_WIDTH * 8


def test_decode_refuses_unknown_layout_and_wrong_size() -> None:
    data = encode_rows(_rows(10, 1))
    with pytest.raises(ChunkFormatError, match="layout"):
        decode_chunk(data, 10, layout_version=99)
    with pytest.raises(ChunkFormatError, match="expected 11 rows"):
        decode_chunk(data, 11)


def test_recorder_writes_only_trial_rows_and_counts(db: Database) -> None:
    tid = _trial(db)
    rec = TrialRecorder(db.sessionmaker, max_chunk_rows=300)
    idle = _rows(100, 0)
    rec.ingest(np.concatenate([idle, _rows(700, tid, flags=int(SafetyFlag.TORQUE_SATURATED))]))
    assert rec.pending_rows == 700
    assert rec.flush() == 700
    rec.ingest(_rows(50, tid, t0=0.35, flags=int(SafetyFlag.EMG_TIMEOUT)), lost=25)
    rec.flush()
    with db.session() as s:
        trial = s.get(Trial, tid)
        assert trial is not None
        assert trial.n_samples == 750
        assert trial.lost_samples == 25
        assert trial.flags_seen == int(SafetyFlag.TORQUE_SATURATED | SafetyFlag.EMG_TIMEOUT)
        chunks = list(s.scalars(select(TrialChunk).where(TrialChunk.trial_id == tid).order_by(TrialChunk.seq)))
        assert [c.n_rows for c in chunks] == [300, 300, 100, 50]
        assert [c.seq for c in chunks] == [1, 2, 3, 4]
        assert chunks[1].t0_s == pytest.approx(300 / 2000.0)
        t = np.concatenate([a[:, CHUNK_SLICES["t_s"]] for a in iter_trial_samples(s, tid)]).ravel()
    assert len(t) == 750 and t[0] == 0.0 and t[-1] == pytest.approx(0.35 + 49 / 2000.0)


def test_recorder_drops_rows_of_unknown_trials(db: Database) -> None:
    rec = TrialRecorder(db.sessionmaker)
    rec.ingest(_rows(10, 4242))
    assert rec.flush() == 0
    assert rec.dropped_rows == 10


def test_recorder_keeps_rows_when_the_write_fails(db: Database) -> None:
    tid = _trial(db)
    rec = TrialRecorder(db.sessionmaker)
    rec.ingest(_rows(20, tid))
    with db.engine.begin() as conn:  # the chunk table disappears: the insert must fail
        conn.execute(text("ALTER TABLE trial_chunks RENAME TO trial_chunks_away"))
    with pytest.raises(DBAPIError):
        rec.flush()
    assert rec.pending_rows == 20
    with db.engine.begin() as conn:
        conn.execute(text("ALTER TABLE trial_chunks_away RENAME TO trial_chunks"))
    assert rec.flush() == 20
    with db.session() as s:
        assert s.get(Trial, tid).n_samples == 20  # type: ignore[union-attr]


def test_bad_url_is_refused_without_echoing_it() -> None:
    with pytest.raises(DatabaseError, match="not a SQLAlchemy URL") as exc:
        make_engine("postgres ql://user:hunter2@host/db")
    assert "hunter2" not in str(exc.value)


#: a chunk of 3 rows (row r, column c = 0.25·(36·r + c)) encoded by the recorder before the
#: telemetry layout existed (layout version 1): stored chunks must keep decoding
_OLD_CHUNK_V1 = (
    "eAFNyz1qgkEYhdGLiIgEcQNiYvyvNJqANn5Lm6XNErKElJYWKSxSpJhTOM3heS+TPL/va6sf3njnLx/8Y7r2r8c+BxxyxBeOOeGUM742C/Ommblm3jWz0MxSMyvNrDWz0cxWM7vW3b5ZmYM7CyvzYWdhZY52FlbmZGdhZT7tLKzMl/3crMzFnYX10v0Dv/Ew3g=="
)


def test_a_chunk_stored_before_the_layout_decodes_and_is_written_the_same() -> None:
    import base64

    old = base64.b64decode(_OLD_CHUNK_V1)
    rows = np.arange(3 * 36, dtype=float).reshape(3, 36) * 0.25
    out = decode_chunk(old, 3, layout_version=1)
    for name, sl in CHUNK_SLICES.items():
        np.testing.assert_array_equal(out[:, sl], rows[:, FIELDS[name]])
    assert zlib.decompress(encode_rows(rows)) == zlib.decompress(old)  # today's rows, today's bytes


def test_recorder_reads_rows_of_another_layout_and_stores_the_extra_slots(db: Database) -> None:
    from backend.api.routes.trials import export_columns, export_matrix
    from backend.db.recorder import CHUNK_LAYOUT_EXTRA
    from core.telemetry import layout

    lay = layout(3, 2)  # a 3-joint robot, two objective extra-output slots
    tid = _trial(db)
    rows = np.zeros((40, lay.width))
    f = lay.fields
    rows[:, f["t_s"].start] = np.arange(40) / 2000.0
    rows[:, f["trial_id"].start] = tid
    rows[:, f["flags"].start] = int(SafetyFlag.ESC_HOLD)
    rows[:, f["weights"]] = [1.0, 5.0, 3.0, 5.0]
    rows[:, f["q_rad"]] = 7.0
    rows[:, f["obj_extra"].start] = np.arange(40) * 1e-3
    rows[:, f["obj_extra"].start + 1] = np.nan
    rec = TrialRecorder(db.sessionmaker, layout=lay)
    rec.ingest(np.concatenate([np.zeros((5, lay.width)), rows]))
    assert rec.flush() == 40
    with db.session() as s:
        trial = s.get(Trial, tid)
        assert trial is not None and trial.n_samples == 40 and trial.flags_seen == int(SafetyFlag.ESC_HOLD)
        chunks = list(s.scalars(select(TrialChunk).where(TrialChunk.trial_id == tid)))
        assert [c.layout_version for c in chunks] == [CHUNK_LAYOUT_EXTRA]
        (got,) = list(iter_trial_samples(s, tid))
    assert got.shape == (40, CHUNK_WIDTH + 2)
    np.testing.assert_array_equal(got[:, CHUNK_SLICES["weights"]], rows[:, f["weights"]])
    np.testing.assert_array_equal(got[:, CHUNK_SLICES["t_s"]].ravel(), rows[:, 0])
    np.testing.assert_array_equal(got[:, CHUNK_WIDTH], rows[:, f["obj_extra"].start])
    assert not np.any(got == 7.0)  # joints not stored, whatever their count
    # the export names the slot by the objective output it holds
    header = [c for c, _ in export_columns(("cocontraction",))]
    m = export_matrix(got, 1)
    assert header[-1] == "cocontraction" and m.shape == (40, len(header))
    np.testing.assert_array_equal(m[:, -1], rows[:, f["obj_extra"].start])
    # a version-1 chunk exported with an extra column gives NaN there
    assert np.isnan(export_matrix(decode_chunk(encode_rows(_rows(4, 1)), 4), 1)[:, -1]).all()
    with pytest.raises(ChunkFormatError, match="layout 2"):
        decode_chunk(encode_rows(_rows(4, 1)), 5, layout_version=CHUNK_LAYOUT_EXTRA)
