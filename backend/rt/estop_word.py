"""The e-stop word: a path from the server to the RT process that no command can hold up.

A small shared-memory segment holds ``[request_seq, ack_seq, reason_len]`` (int64) and up to
:data:`REASON_BYTES` bytes of UTF-8 reason text. The server (:meth:`EstopWord.request`)
writes the reason, then bumps ``request_seq``; the RT process reads ``request_seq`` on every
loop pass (one int64 load: :meth:`EstopWord.pending`), latches the e-stop when it changed, and
publishes the sequence number it handled in ``ack_seq``. The server waits for that
acknowledgement with :meth:`EstopWord.wait_ack` (no lock shared with the command channel, no
database).

Requests from several server threads are serialised by a lock held for a few microseconds (the
copy of the reason); a reason written while the RT process reads a previous one can at worst
mix the two texts, never lose the e-stop itself (the sequence number is what counts).
"""

from __future__ import annotations

import contextlib
import threading
import time
from multiprocessing import shared_memory

import numpy as np

from backend.rt.ring import _attach, _new_name

__all__ = ["REASON_BYTES", "EstopWord"]

#: Longest reason carried to the RT process, bytes of UTF-8 (longer ones are truncated).
REASON_BYTES = 256
_HEADER = 3  # int64 slots: request_seq, ack_seq, reason_len


class EstopWord:
    """One e-stop word; the creator (server) owns and unlinks it, the RT process attaches."""

    def __init__(self, name: str | None = None) -> None:
        size = 8 * _HEADER + REASON_BYTES
        self._owner = name is None
        if self._owner:
            self._shm = shared_memory.SharedMemory(name=_new_name("myo_stop_"), create=True, size=size)
        else:
            assert name is not None
            self._shm = _attach(name)
        self.name: str = self._shm.name
        self._hdr: np.ndarray | None = np.ndarray((_HEADER,), dtype=np.int64, buffer=self._shm.buf)
        self._text: np.ndarray | None = np.ndarray(
            (REASON_BYTES,), dtype=np.uint8, buffer=self._shm.buf, offset=8 * _HEADER
        )
        if self._owner:
            self._hdr[:] = 0
        self._lock = threading.Lock()
        #: the last request sequence number the RT side handled (RT side only)
        self.seen = 0 if self._hdr is None else int(self._hdr[0])

    # ------------------------------------------------------------------ server side
    def request(self, reason: str) -> int:
        """Post an e-stop with ``reason`` (truncated to :data:`REASON_BYTES`); returns its
        sequence number, to pass to :meth:`wait_ack`. Never blocks on the RT process."""
        hdr, text = self._need()
        data = reason.encode("utf-8", "replace")[:REASON_BYTES]
        with self._lock:
            text[: len(data)] = np.frombuffer(data, dtype=np.uint8)
            hdr[2] = len(data)
            seq = int(hdr[0]) + 1
            hdr[0] = seq
        return seq

    def acked(self, seq: int) -> bool:
        """True once the RT process has latched request ``seq`` (or a later one)."""
        hdr, _ = self._need()
        return int(hdr[1]) >= seq

    def wait_ack(self, seq: int, timeout_s: float, poll_s: float = 2e-4) -> bool:
        """Wait up to ``timeout_s`` (s) for the RT process to acknowledge ``seq``."""
        deadline = time.monotonic() + timeout_s
        while not self.acked(seq):
            if time.monotonic() >= deadline:
                return False
            time.sleep(poll_s)
        return True

    # ------------------------------------------------------------------ RT side
    def pending(self) -> bool:
        """True when a request arrived since the last :meth:`take` (one shared-memory load)."""
        hdr = self._hdr
        return hdr is not None and int(hdr[0]) != self.seen

    def take(self) -> tuple[int, str]:
        """The newest request ``(seq, reason)``; marks it seen (acknowledge with :meth:`ack`
        once the e-stop is latched)."""
        hdr, text = self._need()
        seq = int(hdr[0])
        n = max(0, min(int(hdr[2]), REASON_BYTES))
        reason = bytes(text[:n]).decode("utf-8", "replace") or "e-stop"
        self.seen = seq
        return seq, reason

    def ack(self, seq: int) -> None:
        """Publish that request ``seq`` is latched."""
        hdr, _ = self._need()
        hdr[1] = seq

    # ------------------------------------------------------------------ lifecycle
    def _need(self) -> tuple[np.ndarray, np.ndarray]:
        if self._hdr is None or self._text is None:
            raise RuntimeError(f"e-stop word {self.name!r} is closed")
        return self._hdr, self._text

    def close(self) -> None:
        """Release the views and the mapping; the owner also unlinks the segment. Idempotent."""
        if self._hdr is None:
            return
        self._hdr = None
        self._text = None
        self._shm.close()
        if self._owner:
            with contextlib.suppress(FileNotFoundError):
                self._shm.unlink()
