"""Shared-memory telemetry ring: one writer (the RT process), any number of readers.

Layout of the segment (all little-endian, native alignment)::

    header  int64[8]   MAGIC, capacity_rows, width, committed, claimed, writer_pid, 0, 0
    rows    float64[capacity_rows, width]

Row ``i`` (0-based, counted since the ring was created) lives in slot ``i % capacity_rows``.
The writer publishes rows seqlock-style with two monotonically increasing counters:

1. ``claimed`` := index one past the last row it is about to write,
2. it writes the row(s),
3. ``committed`` := ``claimed``.

A reader loads ``committed`` (c), copies rows ``[max(cursor, c - capacity), c)``, then loads
``claimed`` (w). The writer may have been overwriting any slot of a row with index ``< w -
capacity`` during the copy, so those rows are discarded and counted as *lost*, together with
the rows that had already been overwritten before the copy began. Rows that are returned are
therefore never torn. Plain aligned 8-byte stores/loads and x86-64/arm64 store ordering
(numpy writes the row before the counter store) make this correct without locks.

The process that *creates* a segment owns it and is the only one that unlinks it
(:meth:`close` on the owner). Readers and a writer that attaches to a segment created by
someone else (the server creates the ring, the RT child writes it) never unlink it.

:class:`SharedRecord` is a small seqlock-protected record of named float64 values in its own
segment, used by the RT process to publish its timing figures.
"""

from __future__ import annotations

import contextlib
import os
import secrets
import sys
import threading
from collections.abc import Sequence
from multiprocessing import resource_tracker, shared_memory
from typing import Any, Self

import numpy as np

from core.errors import ConfigurationError
from core.telemetry import ROW_WIDTH

__all__ = ["RingError", "RingReader", "RingWriter", "SharedRecord"]

_MAGIC = 0x4D59_4F52_494E_4731  # "MYORING1"
_RECORD_MAGIC = 0x4D59_4F53_5441_5431  # "MYOSTAT1"
_HEADER_WORDS = 8
_H_MAGIC, _H_CAPACITY, _H_WIDTH, _H_COMMITTED, _H_CLAIMED, _H_WRITER_PID = range(6)
_HEADER_BYTES = _HEADER_WORDS * 8

_attach_lock = threading.Lock()


class RingError(ConfigurationError, ValueError):
    """Bad ring parameters, or a shared-memory segment that is not a ring of this kind."""


def _new_name(prefix: str) -> str:
    # Short names: macOS limits POSIX shm names to 31 characters.
    return f"{prefix}{os.getpid() % 100000}_{secrets.token_hex(4)}"


def _attach(name: str) -> shared_memory.SharedMemory:
    """Open an existing segment without registering it with this process's resource tracker.

    Python < 3.13 registers *attached* segments too, so a tracker of an unrelated process would
    unlink the segment when that process exits (CPython gh-82300); only the creator may unlink.
    """
    if sys.version_info >= (3, 13):
        return shared_memory.SharedMemory(name=name, track=False)  # type: ignore[call-arg]
    with _attach_lock:
        original = resource_tracker.register
        resource_tracker.register = lambda *_args, **_kwargs: None
        try:
            return shared_memory.SharedMemory(name=name)
        finally:
            resource_tracker.register = original


def _check_positive_int(value: Any, name: str) -> int:
    if isinstance(value, bool) or not isinstance(value, int | np.integer) or int(value) < 1:
        raise RingError(f"{name} must be an integer >= 1, got {value!r}")
    return int(value)


class _Segment:
    """A ring segment, created (owned) or attached."""

    def __init__(self, name: str | None, capacity_rows: int | None, width: int,
                 create: bool) -> None:
        self._owner = create
        if create:
            cap = _check_positive_int(capacity_rows, "capacity_rows")
            width = _check_positive_int(width, "width")
            size = _HEADER_BYTES + cap * width * 8
            self._shm = shared_memory.SharedMemory(
                name=name or _new_name("myo_ring_"), create=True, size=size
            )
            hdr = np.ndarray((_HEADER_WORDS,), dtype=np.int64, buffer=self._shm.buf)
            hdr[:] = 0
            hdr[_H_CAPACITY] = cap
            hdr[_H_WIDTH] = width
            hdr[_H_MAGIC] = _MAGIC  # last: a segment with the magic is fully initialised
        else:
            if not isinstance(name, str) or not name:
                raise RingError(f"name must be the name of an existing ring segment, got {name!r}")
            self._shm = _attach(name)
            if self._shm.size < _HEADER_BYTES:
                self._shm.close()
                raise RingError(f"shared memory {name!r} is too small to be a telemetry ring")
            hdr = np.ndarray((_HEADER_WORDS,), dtype=np.int64, buffer=self._shm.buf)
            magic, cap, width = int(hdr[_H_MAGIC]), int(hdr[_H_CAPACITY]), int(hdr[_H_WIDTH])
            del hdr
            if magic != _MAGIC or cap < 1 or width < 1 or (
                self._shm.size < _HEADER_BYTES + cap * width * 8
            ):
                self._shm.close()
                raise RingError(
                    f"shared memory {name!r} is not an initialised telemetry ring "
                    f"(magic {magic:#x}, capacity {cap}, width {width})"
                )
        self.name: str = self._shm.name
        self.capacity_rows: int = int(
            np.ndarray((_HEADER_WORDS,), dtype=np.int64, buffer=self._shm.buf)[_H_CAPACITY]
        )
        self.width: int = int(
            np.ndarray((_HEADER_WORDS,), dtype=np.int64, buffer=self._shm.buf)[_H_WIDTH]
        )
        self._hdr: np.ndarray | None = np.ndarray(
            (_HEADER_WORDS,), dtype=np.int64, buffer=self._shm.buf
        )
        self._rows: np.ndarray | None = np.ndarray(
            (self.capacity_rows, self.width), dtype=np.float64, buffer=self._shm.buf,
            offset=_HEADER_BYTES,
        )
        self._closed = False

    @property
    def owner(self) -> bool:
        """True for the process that created the segment (and will unlink it)."""
        return self._owner

    @property
    def write_count(self) -> int:
        """Rows committed since the ring was created (a cursor that reads nothing old)."""
        return int(self._header()[_H_COMMITTED])

    @property
    def closed(self) -> bool:
        return self._closed

    def _header(self) -> np.ndarray:
        if self._hdr is None:
            raise RingError(f"ring {self.name!r} is closed")
        return self._hdr

    def close(self) -> None:
        """Detach; the owner also unlinks the segment (exactly once). Idempotent."""
        if self._closed:
            return
        self._closed = True
        # Views into the buffer must be gone before SharedMemory.close() (BufferError otherwise).
        self._hdr = None
        self._rows = None
        self._shm.close()
        if self._owner:
            with contextlib.suppress(FileNotFoundError):
                self._shm.unlink()

    def __enter__(self) -> Self:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def __del__(self) -> None:
        # Detach only; unlinking is an explicit act of the owner.
        if not getattr(self, "_closed", True):
            self._hdr = None
            self._rows = None
            # Interpreter shutdown may already have torn the mapping down.
            with contextlib.suppress(Exception):
                self._shm.close()


class RingWriter(_Segment):
    """The single writer of a ring.

    ``RingWriter(capacity_rows=N)`` creates a new segment (owned, random name unless ``name``
    is given with ``create=True``); ``RingWriter(name)`` attaches to a segment created by
    :meth:`RingReader.create` (the server owns the ring, the RT child writes it).
    """

    def __init__(self, name: str | None = None, capacity_rows: int | None = None,
                 width: int = ROW_WIDTH, create: bool | None = None) -> None:
        if create is None:
            create = name is None
        super().__init__(name, capacity_rows, width, create)
        hdr = self._header()
        hdr[_H_WRITER_PID] = os.getpid()
        self._count = int(hdr[_H_COMMITTED])
        # Hot-path locals: bound once so push() does no attribute chasing beyond these.
        rows = self._rows
        assert rows is not None
        self._buf = rows
        self._hdr_w = hdr

    def push(self, row: np.ndarray) -> None:
        """Append one row (``width`` float64 values). O(1), no allocation of row data."""
        n = self._count
        hdr = self._hdr_w
        hdr[_H_CLAIMED] = n + 1
        self._buf[n % self.capacity_rows] = row
        hdr[_H_COMMITTED] = n + 1
        self._count = n + 1

    def push_block(self, rows: np.ndarray) -> None:
        """Append ``k`` rows, shape (k, width), in order; readers see them all at once."""
        k = rows.shape[0]
        if k == 0:
            return
        cap = self.capacity_rows
        n = self._count
        hdr = self._hdr_w
        hdr[_H_CLAIMED] = n + k
        if k > cap:
            # Only the newest `cap` rows can survive; the older ones count as lost for readers.
            rows = rows[k - cap:]
            first = n + k - cap
        else:
            first = n
        m = rows.shape[0]
        start = first % cap
        head = min(m, cap - start)
        self._buf[start:start + head] = rows[:head]
        if head < m:
            self._buf[: m - head] = rows[head:]
        hdr[_H_COMMITTED] = n + k
        self._count = n + k


class RingReader(_Segment):
    """A reader of a ring; many may attach, at any time (late attachment is fine).

    ``RingReader(name)`` attaches; :meth:`create` makes a new, owned segment (for a server that
    wants to own the ring while a child process writes it).
    """

    def __init__(self, name: str) -> None:
        super().__init__(name, None, 0, create=False)

    @classmethod
    def create(cls, capacity_rows: int, width: int = ROW_WIDTH) -> RingReader:
        """Create a new ring segment owned by the caller (it unlinks it on :meth:`close`)."""
        reader = cls.__new__(cls)
        _Segment.__init__(reader, None, capacity_rows, width, create=True)
        return reader

    def read_new(self, cursor: int, max_rows: int | None = None) -> tuple[np.ndarray, int, int]:
        """Rows written since ``cursor``.

        Returns ``(rows, new_cursor, lost)``: ``rows`` is a copy, shape (n, width), oldest first;
        ``new_cursor`` is the cursor to pass next time; ``lost`` counts rows after ``cursor``
        that were overwritten before they could be read. ``max_rows`` bounds ``n`` (the oldest
        available rows are returned first). A fresh reader starts from ``0`` (everything still
        in the ring) or from :attr:`write_count` (only new rows).
        """
        hdr = self._header()
        rows_buf = self._rows
        assert rows_buf is not None
        if isinstance(cursor, bool) or not isinstance(cursor, int | np.integer) or cursor < 0:
            raise RingError(f"cursor must be an integer >= 0, got {cursor!r}")
        cursor = int(cursor)
        committed = int(hdr[_H_COMMITTED])
        if cursor > committed:
            raise RingError(
                f"cursor {cursor} is ahead of the ring's write count {committed}; "
                "a cursor must come from this ring"
            )
        cap = self.capacity_rows
        start = max(cursor, committed - cap)
        end = committed
        if max_rows is not None:
            if max_rows < 0:
                raise RingError(f"max_rows must be >= 0 or None, got {max_rows!r}")
            end = min(end, start + int(max_rows))
        n = end - start
        out = np.empty((n, self.width), dtype=np.float64)
        if n:
            s = start % cap
            head = min(n, cap - s)
            out[:head] = rows_buf[s:s + head]
            if head < n:
                out[head:] = rows_buf[: n - head]
        claimed = int(hdr[_H_CLAIMED])
        valid_from = claimed - cap
        if valid_from > start:
            drop = min(valid_from, end) - start
            out = out[drop:]
            start += drop
        lost = start - cursor
        return out, end, lost

    def latest(self) -> np.ndarray | None:
        """A copy of the newest committed row, or None if nothing was written yet."""
        hdr = self._header()
        rows_buf = self._rows
        assert rows_buf is not None
        for _ in range(100):
            committed = int(hdr[_H_COMMITTED])
            if committed == 0:
                return None
            row = rows_buf[(committed - 1) % self.capacity_rows].copy()
            if int(hdr[_H_CLAIMED]) - self.capacity_rows < committed:
                return row
        return None

    @property
    def writer_pid(self) -> int:
        """PID of the process that last opened the ring for writing (0 if none yet)."""
        return int(self._header()[_H_WRITER_PID])


class SharedRecord:
    """A fixed set of named float64 values in shared memory, published seqlock-style.

    One writer calls :meth:`write`; readers call :meth:`read` and always get a consistent
    snapshot (they retry while a write is in progress). The creator owns and unlinks it.
    """

    def __init__(self, fields: Sequence[str], name: str | None = None,
                 create: bool | None = None) -> None:
        fields = tuple(fields)
        if not fields or not all(isinstance(f, str) and f for f in fields):
            raise RingError(f"fields must be a non-empty sequence of names, got {fields!r}")
        if len(set(fields)) != len(fields):
            raise RingError(f"fields must be unique, got {fields!r}")
        if create is None:
            create = name is None
        self.fields = fields
        self._index = {f: i for i, f in enumerate(fields)}
        n = len(fields)
        size = 16 + 8 * n
        self._owner = create
        if create:
            self._shm = shared_memory.SharedMemory(
                name=name or _new_name("myo_stat_"), create=True, size=size
            )
            np.ndarray((2,), dtype=np.int64, buffer=self._shm.buf)[:] = (0, _RECORD_MAGIC)
        else:
            if not isinstance(name, str) or not name:
                raise RingError(f"name must name an existing record segment, got {name!r}")
            self._shm = _attach(name)
            magic = (
                int(np.ndarray((2,), dtype=np.int64, buffer=self._shm.buf)[1])
                if self._shm.size >= 16 else 0
            )
            if magic != _RECORD_MAGIC or self._shm.size < size:
                self._shm.close()
                raise RingError(
                    f"shared memory {name!r} is not a record with {n} fields (magic {magic:#x})"
                )
        self.name: str = self._shm.name
        self._seq: np.ndarray | None = np.ndarray((2,), dtype=np.int64, buffer=self._shm.buf)
        self._vals: np.ndarray | None = np.ndarray(
            (n,), dtype=np.float64, buffer=self._shm.buf, offset=16
        )
        self._closed = False

    def write(self, values: dict[str, float]) -> None:
        """Publish ``values`` (a subset of the fields; others keep their last value)."""
        seq, vals = self._seq, self._vals
        if seq is None or vals is None:
            raise RingError(f"record {self.name!r} is closed")
        s = int(seq[0])
        seq[0] = s + 1  # odd: write in progress
        for key, value in values.items():
            vals[self._index[key]] = value
        seq[0] = s + 2

    def write_array(self, values: np.ndarray) -> None:
        """Publish every field at once from ``values`` (one float per field, in field order): one
        vectorised copy, for records too wide for :meth:`write`'s per-name loop."""
        seq, vals = self._seq, self._vals
        if seq is None or vals is None:
            raise RingError(f"record {self.name!r} is closed")
        s = int(seq[0])
        seq[0] = s + 1  # odd: write in progress
        vals[:] = values
        seq[0] = s + 2

    def read(self) -> dict[str, float] | None:
        """A consistent snapshot, or None when no write ever completed."""
        seq, vals = self._seq, self._vals
        if seq is None or vals is None:
            raise RingError(f"record {self.name!r} is closed")
        for _ in range(1000):
            s0 = int(seq[0])
            if s0 & 1:
                continue
            snap = vals.copy()
            if int(seq[0]) == s0:
                if s0 == 0:
                    return None
                return dict(zip(self.fields, snap.tolist(), strict=True))
        return None

    def close(self) -> None:
        """Detach; the creator also unlinks. Idempotent."""
        if self._closed:
            return
        self._closed = True
        self._seq = None
        self._vals = None
        self._shm.close()
        if self._owner:
            with contextlib.suppress(FileNotFoundError):
                self._shm.unlink()

    def __del__(self) -> None:
        if not getattr(self, "_closed", True):
            self._seq = None
            self._vals = None
            # Interpreter shutdown may already have torn the mapping down.
            with contextlib.suppress(Exception):
                self._shm.close()
