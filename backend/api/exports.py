"""Bounded-memory exports: a limit on concurrent exports and a streaming MATLAB 5 writer.

A 1 h trial is 7.2 M samples; loading it whole costs ~1.3 GB per copy. Exports therefore read
the trial chunk by chunk. CSV/JSON stream rows as they are read. A MATLAB file holds one
column vector per signal (column-major: every value of a signal before the next signal), so
the rows are first spooled, chunk by chunk, to an anonymous temporary file laid out column by
column (``np.memmap``, order F), then streamed from it variable by variable in 1 MiB pieces:
the process's memory stays at about one chunk plus one piece, whatever the trial's length.

:class:`ExportSlots` caps how many exports (samples, reports) run at once; beyond the cap a
request gets 429 with Retry-After instead of queueing more memory and CPU.
"""

from __future__ import annotations

import contextlib
import struct
import tempfile
import threading
from collections.abc import Iterable, Iterator
from typing import TypeVar

import numpy as np
from fastapi import HTTPException, status

__all__ = ["ExportSlots", "mat5_stream"]

T = TypeVar("T")

#: Bytes of one piece of a streamed MATLAB variable.
PIECE_BYTES = 1 << 20


class ExportSlots:
    """At most ``limit`` exports at once (``retry_after_s`` is suggested to the others)."""

    def __init__(self, limit: int, retry_after_s: int = 5) -> None:
        if limit < 1:
            raise ValueError(f"the export limit must be >= 1, got {limit}")
        self.limit = limit
        self.retry_after_s = retry_after_s
        self._sem = threading.BoundedSemaphore(limit)

    def acquire(self) -> None:
        """Take a slot or raise 429 (never waits)."""
        if not self._sem.acquire(blocking=False):
            raise HTTPException(
                status.HTTP_429_TOO_MANY_REQUESTS,
                f"{self.limit} exports are already running; try again in {self.retry_after_s} s",
                headers={"Retry-After": str(self.retry_after_s)},
            )

    def release(self) -> None:
        self._sem.release()

    @contextlib.contextmanager
    def hold(self) -> Iterator[None]:
        """A slot for the duration of the ``with`` block (429 if none is free)."""
        self.acquire()
        try:
            yield
        finally:
            self.release()

    def stream(self, it: Iterable[T]) -> Iterator[T]:
        """Iterate ``it`` holding a slot taken *before* this call (by :meth:`acquire`); the slot
        is released when the stream ends, fails or is dropped by a client that went away."""
        try:
            yield from it
        finally:
            self.release()


# ------------------------------------------------------------------------------ MATLAB 5
_MI_INT8, _MI_INT32, _MI_UINT32, _MI_DOUBLE, _MI_UINT16, _MI_MATRIX = 1, 5, 6, 9, 4, 14
_MX_CELL, _MX_CHAR, _MX_DOUBLE = 1, 4, 6


def _pad(n: int) -> bytes:
    return b"\0" * (-n % 8)


def _element(mi_type: int, payload: bytes) -> bytes:
    return struct.pack("<II", mi_type, len(payload)) + payload + _pad(len(payload))


def _matrix_head(mx_class: int, dims: tuple[int, ...], name: str, body_bytes: int) -> bytes:
    """The miMATRIX tag, array flags, dimensions and name; ``body_bytes``: what follows them."""
    sub = (_element(_MI_UINT32, struct.pack("<II", mx_class, 0))
           + _element(_MI_INT32, struct.pack(f"<{len(dims)}i", *dims))
           + _element(_MI_INT8, name.encode("ascii")))
    return struct.pack("<II", _MI_MATRIX, len(sub) + body_bytes) + sub


def _double_matrix(name: str, values: np.ndarray) -> bytes:
    data = np.ascontiguousarray(values, dtype="<f8").tobytes()
    body = _element(_MI_DOUBLE, data)
    dims = (values.shape[0], 1) if values.ndim == 1 else tuple(int(d) for d in values.shape)
    return _matrix_head(_MX_DOUBLE, dims, name, len(body)) + body


def _char_matrix_full(name: str, text: str) -> bytes:
    raw = text.encode("utf-16-le")
    body = _element(_MI_UINT16, raw)
    return _matrix_head(_MX_CHAR, (1, len(raw) // 2), name, len(body)) + body


def _cell_column(name: str, texts: list[str]) -> bytes:
    cells = b"".join(_char_matrix_full("", t) for t in texts)
    return _matrix_head(_MX_CELL, (len(texts), 1), name, len(cells)) + cells


def mat5_stream(columns: list[str], n_rows: int, chunks: Iterable[np.ndarray],
                scalars: dict[str, float | str], description: str = "MyoSeek trial export") -> Iterator[bytes]:
    """A MATLAB 5 (``.mat``, uncompressed) file, as bytes pieces: one ``n_rows`` × 1 double
    vector per name in ``columns`` (filled from ``chunks``, arrays of shape (k, len(columns))
    whose k add up to ``n_rows``), each of ``scalars`` as a 1 × 1 double (or a char row for a
    ``str``), and ``columns`` as a
    cell array of the names. Memory: one chunk plus one piece (:data:`PIECE_BYTES`)."""
    width = len(columns)
    header = f"MATLAB 5.0 MAT-file, {description}".encode("ascii")[:116].ljust(116, b" ")
    yield header + b"\0" * 8 + struct.pack("<H", 0x0100) + b"IM"
    with tempfile.TemporaryFile(prefix="myoseek-mat-") as spool:
        spool.truncate(max(1, n_rows * width * 8))
        store = np.memmap(spool, dtype="<f8", mode="r+", shape=(max(n_rows, 1), width), order="F")
        at = 0
        for chunk in chunks:
            k = min(len(chunk), n_rows - at)
            if k <= 0:
                continue
            store[at:at + k] = chunk[:k]
            at += k
        if at < n_rows:
            store[at:n_rows] = np.nan  # rows that went missing while exporting
        store.flush()
        per_piece = max(1, PIECE_BYTES // 8)
        for j, name in enumerate(columns):
            nbytes = n_rows * 8
            body_tag = struct.pack("<II", _MI_DOUBLE, nbytes)
            yield _matrix_head(_MX_DOUBLE, (n_rows, 1), name, 8 + nbytes + len(_pad(nbytes))) + body_tag
            for i in range(0, n_rows, per_piece):
                yield np.asarray(store[i:min(n_rows, i + per_piece), j], dtype="<f8").tobytes()
            yield _pad(nbytes)
        del store  # the mapping goes before the file
    for name, value in scalars.items():
        if isinstance(value, str):
            yield _char_matrix_full(name, value)
        else:
            yield _double_matrix(name, np.array([[float(value)]]))
    yield _cell_column("columns", list(columns))
