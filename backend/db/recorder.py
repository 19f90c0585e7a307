"""Trial recorder: turns telemetry rows into compressed chunks in ``trial_chunks``.

A chunk holds ``n_rows`` consecutive samples of one trial (rows whose ``trial_id`` column is
that trial), restricted to the columns of :data:`CHUNK_FIELDS` (layout version
:data:`CHUNK_LAYOUT_VERSION`), as little-endian float64, row-major, zlib-compressed.
Decoding needs only this module: :func:`decode_chunk`.

The recorder is fed by the server's pump thread (:meth:`TrialRecorder.ingest`, cheap, no I/O)
and flushed from the same thread (:meth:`TrialRecorder.flush`, one transaction), never on the
event loop.
"""

from __future__ import annotations

import logging
import threading
import zlib
from collections import defaultdict
from collections.abc import Iterator
from dataclasses import dataclass, field

import numpy as np
from sqlalchemy import func, select, update
from sqlalchemy.orm import Session, sessionmaker

from backend.db.models import Trial, TrialChunk
from core.errors import InputError
from core.telemetry import DEFAULT_LAYOUT, EXTRA_FIELD, FIELDS, TelemetryLayout

log = logging.getLogger(__name__)

CHUNK_LAYOUT_VERSION = 1
#: layout version 2: the version-1 columns, then the ``obj_extra`` slots (their count follows from
#: the chunk's size; which objective output each holds is stored with the trial)
CHUNK_LAYOUT_EXTRA = 2
CHUNK_CODEC = "zlib-f8"
#: telemetry fields stored per sample (layout version 1), in this column order
CHUNK_FIELDS: tuple[str, ...] = (
    "t_s",
    "emg_v",
    "act_v",
    "J",
    "J_f",
    "theta_rad",
    "theta_hat_rad",
    "p_m",
    "p_des_m",
    "flags",
    "converged",
    "weights",
)
#: column slices inside a decoded chunk
CHUNK_SLICES: dict[str, slice] = {}
_src: list[int] = []
for _name in CHUNK_FIELDS:
    _s = FIELDS[_name]
    CHUNK_SLICES[_name] = slice(len(_src), len(_src) + (_s.stop - _s.start))
    _src.extend(range(_s.start, _s.stop))
#: ring-row column index of every chunk column
CHUNK_SOURCE_COLUMNS: np.ndarray = np.asarray(_src, dtype=np.intp)
CHUNK_WIDTH: int = len(_src)
MAX_CHUNK_ROWS = 4000  # 2 s at 2 kHz: bounds the size of one blob

_T = FIELDS["t_s"].start
_TRIAL = FIELDS["trial_id"].start
_FLAGS = FIELDS["flags"].start


def chunk_source_columns(layout: TelemetryLayout = DEFAULT_LAYOUT) -> np.ndarray:
    """Row column of every chunk column for rows of ``layout`` (the version-1 fields, then the
    ``obj_extra`` slots when the layout has them: version 2)."""
    f = layout.fields
    src = [c for name in CHUNK_FIELDS for c in range(f[name].start, f[name].stop)]
    if layout.extra_slots:
        src.extend(range(f[EXTRA_FIELD].start, f[EXTRA_FIELD].stop))
    return np.asarray(src, dtype=np.intp)


def chunk_layout_version(layout: TelemetryLayout = DEFAULT_LAYOUT) -> int:
    return CHUNK_LAYOUT_EXTRA if layout.extra_slots else CHUNK_LAYOUT_VERSION


class ChunkFormatError(InputError, ValueError):
    """A stored chunk cannot be decoded (unknown layout or codec, wrong size)."""


def encode_rows(rows: np.ndarray, source_columns: np.ndarray = CHUNK_SOURCE_COLUMNS) -> bytes:
    """Compress full telemetry rows ``(n, ROW_WIDTH)`` to chunk bytes (layout v1; with the
    ``source_columns`` of another layout, :func:`chunk_source_columns`)."""
    sel = np.ascontiguousarray(rows[:, source_columns], dtype="<f8")
    return zlib.compress(sel.tobytes(), 1)


def decode_chunk(data: bytes, n_rows: int, layout_version: int = CHUNK_LAYOUT_VERSION,
                 codec: str = CHUNK_CODEC) -> np.ndarray:
    """Decoded chunk ``(n_rows, CHUNK_WIDTH [+ slots])`` float64; columns per :data:`CHUNK_SLICES`,
    then (version 2) the ``obj_extra`` slots."""
    if layout_version not in (CHUNK_LAYOUT_VERSION, CHUNK_LAYOUT_EXTRA) or codec != CHUNK_CODEC:
        raise ChunkFormatError(
            f"chunk layout {layout_version}/{codec!r} unknown; this build reads "
            f"{CHUNK_LAYOUT_VERSION} and {CHUNK_LAYOUT_EXTRA}/{CHUNK_CODEC!r}"
        )
    raw = zlib.decompress(data)
    if layout_version == CHUNK_LAYOUT_EXTRA:
        width = len(raw) // (8 * n_rows) if n_rows > 0 else 0
        if n_rows < 1 or width <= CHUNK_WIDTH or len(raw) != n_rows * width * 8:
            raise ChunkFormatError(
                f"chunk (layout 2) holds {len(raw)} bytes, not {n_rows} rows x ({CHUNK_WIDTH} + slots) x 8")
        return np.frombuffer(raw, dtype="<f8").reshape(n_rows, width)
    if len(raw) != n_rows * CHUNK_WIDTH * 8:
        raise ChunkFormatError(
            f"chunk holds {len(raw)} bytes, expected {n_rows} rows x {CHUNK_WIDTH} x 8"
        )
    return np.frombuffer(raw, dtype="<f8").reshape(n_rows, CHUNK_WIDTH)


def iter_trial_samples(session: Session, trial_id: int) -> Iterator[np.ndarray]:
    """Decoded chunks of one trial in recording order (one array per chunk)."""
    stmt = (
        select(TrialChunk.data, TrialChunk.n_rows, TrialChunk.layout_version, TrialChunk.codec)
        .where(TrialChunk.trial_id == trial_id)
        .order_by(TrialChunk.seq)
        .execution_options(yield_per=16)
    )
    for data, n, layout, codec in session.execute(stmt):
        yield decode_chunk(data, n, layout, codec)


@dataclass
class _Pending:
    parts: list[np.ndarray] = field(default_factory=list)
    n: int = 0
    lost: int = 0


class TrialRecorder:
    """Buffers the running trial's rows and writes them as chunks.

    ``ingest`` keeps copies of the rows that belong to a trial (``trial_id`` > 0); ``flush``
    writes everything buffered in one transaction and updates the trial's ``n_samples``,
    ``lost_samples`` and ``flags_seen``. Rows of a trial id absent from the database are
    dropped (counted in :attr:`dropped_rows`).
    """

    def __init__(self, sessions: sessionmaker[Session], max_chunk_rows: int = MAX_CHUNK_ROWS,
                 layout: TelemetryLayout = DEFAULT_LAYOUT) -> None:
        if max_chunk_rows < 1:
            raise ValueError(f"max_chunk_rows must be >= 1, got {max_chunk_rows}")
        #: the ring rows' layout (the robot's joint count moves the columns after the joints)
        self.layout = layout
        self._src = chunk_source_columns(layout)
        self._version = chunk_layout_version(layout)
        self._col_t = layout.fields["t_s"].start
        self._col_trial = layout.fields["trial_id"].start
        self._col_flags = layout.fields["flags"].start
        self._sessions = sessions
        self._max_rows = max_chunk_rows
        self._pending: dict[int, _Pending] = defaultdict(_Pending)
        self._next_seq: dict[int, int] = {}
        self._last_trial = 0
        self._lock = threading.Lock()
        self.dropped_rows = 0
        self.rows_written = 0

    @property
    def pending_rows(self) -> int:
        with self._lock:
            return sum(p.n for p in self._pending.values())

    def ingest(self, rows: np.ndarray, lost: int = 0) -> None:
        """Take new ring rows ``(n, ROW_WIDTH)``; ``lost`` rows were overwritten before them."""
        with self._lock:
            if lost > 0:
                # The gap precedes these rows: charge it to the trial that was running then.
                col = self._col_trial
                tid = int(rows[0, col]) if len(rows) and rows[0, col] > 0 else self._last_trial
                if tid > 0:
                    self._pending[tid].lost += int(lost)
            if len(rows) == 0:
                return
            ids = rows[:, self._col_trial]
            self._last_trial = int(ids[-1])
            active = ids > 0
            if not np.any(active):
                return
            if np.all(ids[active] == ids[active][0]):
                tid = int(ids[active][0])
                part = rows[active] if not np.all(active) else rows
                p = self._pending[tid]
                p.parts.append(np.array(part, dtype=np.float64, copy=True))
                p.n += len(part)
                return
            for tid_f in np.unique(ids[active]):
                part = rows[ids == tid_f]
                p = self._pending[int(tid_f)]
                p.parts.append(np.array(part, dtype=np.float64, copy=True))
                p.n += len(part)

    def has_pending(self, trial_id: int) -> bool:
        with self._lock:
            p = self._pending.get(trial_id)
            return p is not None and (p.n > 0 or p.lost > 0)

    def flush(self) -> int:
        """Write all buffered rows; returns the number of rows written. DB errors propagate
        and the rows stay buffered for the next attempt."""
        with self._lock:
            work = {tid: p for tid, p in self._pending.items() if p.n or p.lost}
            self._pending = defaultdict(_Pending)
        if not work:
            return 0
        written = 0
        try:
            with self._sessions() as s, s.begin():
                for tid, p in work.items():
                    if s.get(Trial, tid) is None:
                        self.dropped_rows += p.n
                        log.warning("recorder: rows for unknown trial %d dropped (%d rows)", tid, p.n)
                        continue
                    seq = self._next_seq.get(tid)
                    if seq is None:
                        seq = (s.scalar(select(func.max(TrialChunk.seq)).where(
                            TrialChunk.trial_id == tid)) or 0) + 1
                    flags = 0
                    if p.n:
                        rows = np.concatenate(p.parts) if len(p.parts) > 1 else p.parts[0]
                        flags = int(np.bitwise_or.reduce(rows[:, self._col_flags].astype(np.int64)))
                        for start in range(0, len(rows), self._max_rows):
                            block = rows[start:start + self._max_rows]
                            s.add(TrialChunk(
                                trial_id=tid, seq=seq, t0_s=float(block[0, self._col_t]), n_rows=len(block),
                                layout_version=self._version, codec=CHUNK_CODEC,
                                data=encode_rows(block, self._src),
                            ))
                            seq += 1
                    s.execute(
                        update(Trial).where(Trial.id == tid).values(
                            n_samples=Trial.n_samples + p.n,
                            lost_samples=Trial.lost_samples + p.lost,
                            flags_seen=Trial.flags_seen.op("|")(flags),
                        )
                    )
                    self._next_seq[tid] = seq
                    written += p.n
        except BaseException:
            with self._lock:  # put the rows back in front of anything newer
                for tid, p in work.items():
                    q = self._pending[tid]
                    q.parts[:0] = p.parts
                    q.n += p.n
                    q.lost += p.lost
            self._next_seq = {}
            raise
        self.rows_written += written
        return written
