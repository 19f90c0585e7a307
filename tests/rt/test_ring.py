"""Telemetry ring: ordering, overwrite accounting, torn-row safety, ownership of the segment."""

from __future__ import annotations

import multiprocessing as mp
import os
import subprocess
import sys
import time
from multiprocessing import shared_memory

import numpy as np
import pytest

from backend.rt.ring import RingError, RingReader, RingWriter, SharedRecord
from core.telemetry import ROW_WIDTH

W = ROW_WIDTH
_COLS = np.arange(W, dtype=np.float64)


def _row(seq: int) -> np.ndarray:
    """Row `seq`: column j holds seq * 1000 + j, so a row mixing two writes is detectable."""
    return seq * 1000.0 + _COLS


def _seqs(rows: np.ndarray) -> np.ndarray:
    """Sequence numbers of `rows`, after checking every row is internally consistent."""
    seq = np.floor(rows[:, 0] / 1000.0)
    expected = seq[:, None] * 1000.0 + _COLS[None, :]
    torn = np.flatnonzero(np.any(rows != expected, axis=1))
    assert torn.size == 0, f"torn rows at {torn[:5]}: {rows[torn[:1]]}"
    return seq.astype(np.int64)


def _shm_exists(name: str) -> bool:
    # Linux exposes POSIX shared memory under /dev/shm (opening it would register it with the
    # resource tracker on Python < 3.13).
    return os.path.exists(f"/dev/shm/{name.lstrip('/')}")


# ---------------------------------------------------------------- child processes (spawn)
def _flow_controlled_writer(name: str, n_rows: int, reader_cursor, done) -> None:
    """Writes n_rows (singles and blocks of up to 7), never more than capacity ahead."""
    ring = RingWriter(name)
    cap = ring.capacity_rows
    rng = np.random.default_rng(1)
    i = 0
    while i < n_rows:
        k = min(int(rng.integers(1, 8)), n_rows - i)
        while i + k - reader_cursor.value > cap:
            time.sleep(20e-6)  # flow control: wait for the reader to make room
        if k == 1:
            ring.push(_row(i))
        else:
            ring.push_block(np.stack([_row(j) for j in range(i, i + k)]))
        i += k
    ring.close()
    done.value = 1


def _free_writer(name: str, n_rows: int) -> None:
    ring = RingWriter(name)
    row = np.empty(W)
    for i in range(n_rows):
        np.add(_COLS, i * 1000.0, out=row)
        ring.push(row)
    ring.close()


def _spawn(target, *args):
    ctx = mp.get_context("spawn")
    proc = ctx.Process(target=target, args=args, daemon=True)
    proc.start()
    return proc, ctx


# ---------------------------------------------------------------- two processes
def test_two_processes_every_row_read_exactly_once_in_order() -> None:
    n_rows = 30_000
    reader = RingReader.create(capacity_rows=64)
    ctx = mp.get_context("spawn")
    cursor_shared = ctx.Value("q", 0, lock=False)
    done = ctx.Value("i", 0, lock=False)
    proc = ctx.Process(target=_flow_controlled_writer,
                       args=(reader.name, n_rows, cursor_shared, done), daemon=True)
    proc.start()
    try:
        cursor, got, lost_total = 0, [], 0
        deadline = time.monotonic() + 60.0
        while cursor < n_rows and time.monotonic() < deadline:
            rows, cursor, lost = reader.read_new(cursor)
            cursor_shared.value = cursor
            lost_total += lost
            if rows.shape[0]:
                got.append(_seqs(rows))
            elif not proc.is_alive() and proc.exitcode != 0:
                break
        proc.join(10.0)
        assert proc.exitcode == 0 and done.value == 1
        seqs = np.concatenate(got)
        assert lost_total == 0
        assert seqs.shape == (n_rows,)
        np.testing.assert_array_equal(seqs, np.arange(n_rows))
        assert reader.write_count == n_rows
    finally:
        reader.close()
    assert not _shm_exists(reader.name)


def test_two_processes_lagging_reader_never_sees_a_torn_row_and_accounts_for_every_row() -> None:
    n_rows = 200_000
    reader = RingReader.create(capacity_rows=32)
    proc, _ = _spawn(_free_writer, reader.name, n_rows)
    try:
        cursor, received, lost_total, chunks_with_loss = 0, 0, 0, 0
        last_seq = -1
        deadline = time.monotonic() + 60.0
        while time.monotonic() < deadline:
            rows, new_cursor, lost = reader.read_new(cursor)
            if rows.shape[0]:
                seqs = _seqs(rows)
                # The chunk starts right after the rows it says were lost, and is contiguous.
                assert seqs[0] == cursor + lost
                np.testing.assert_array_equal(np.diff(seqs), 1)
                assert seqs[0] > last_seq
                assert seqs[-1] == new_cursor - 1
                last_seq = int(seqs[-1])
            else:
                assert new_cursor == cursor + lost
            received += rows.shape[0]
            lost_total += lost
            chunks_with_loss += lost > 0
            cursor = new_cursor
            if cursor == n_rows and not proc.is_alive():
                break
        proc.join(10.0)
        assert proc.exitcode == 0
        assert cursor == n_rows
        assert received + lost_total == n_rows
    finally:
        reader.close()


# ---------------------------------------------------------------- one process, exact counts
def test_lost_rows_counted_exactly_when_reader_lags_more_than_capacity() -> None:
    with RingWriter(capacity_rows=8) as w:
        r = RingReader(w.name)
        for i in range(20):
            w.push(_row(i))
        rows, cur, lost = r.read_new(0)
        assert (cur, lost) == (20, 12)
        np.testing.assert_array_equal(_seqs(rows), np.arange(12, 20))

        for i in range(20, 28):  # lag == capacity: nothing lost
            w.push(_row(i))
        rows, cur, lost = r.read_new(cur)
        assert (cur, lost) == (28, 0)
        np.testing.assert_array_equal(_seqs(rows), np.arange(20, 28))

        for i in range(28, 37):  # lag == capacity + 1: exactly one lost
            w.push(_row(i))
        rows, cur, lost = r.read_new(cur)
        assert (cur, lost) == (37, 1)
        np.testing.assert_array_equal(_seqs(rows), np.arange(29, 37))

        rows, cur2, lost = r.read_new(cur)
        assert rows.shape == (0, W) and (cur2, lost) == (37, 0)
        r.close()


def test_push_block_wraps_and_keeps_only_the_newest_capacity_rows() -> None:
    with RingWriter(capacity_rows=8) as w:
        r = RingReader(w.name)
        w.push_block(np.stack([_row(i) for i in range(5)]))
        w.push_block(np.stack([_row(i) for i in range(5, 11)]))  # wraps around slot 7 -> 0
        rows, cur, lost = r.read_new(5)
        assert (cur, lost) == (11, 0)
        np.testing.assert_array_equal(_seqs(rows), np.arange(5, 11))
        w.push_block(np.stack([_row(i) for i in range(11, 31)]))  # 20 rows into 8 slots
        rows, cur, lost = r.read_new(cur)
        assert (cur, lost) == (31, 12)
        np.testing.assert_array_equal(_seqs(rows), np.arange(23, 31))
        rows, cur, lost = r.read_new(11, max_rows=3)
        assert (cur, lost) == (26, 12)
        np.testing.assert_array_equal(_seqs(rows), np.arange(23, 26))
        r.close()


def test_latest_and_late_attachment() -> None:
    with RingWriter(capacity_rows=16) as w:
        early = RingReader(w.name)
        assert early.latest() is None
        for i in range(10):
            w.push(_row(i))
        late = RingReader(w.name)
        assert late.write_count == 10
        rows, cur, lost = late.read_new(late.write_count)
        assert rows.shape[0] == 0 and (cur, lost) == (10, 0)
        rows, cur, lost = late.read_new(0)
        np.testing.assert_array_equal(_seqs(rows), np.arange(10))
        np.testing.assert_array_equal(late.latest(), _row(9))
        w.push_block(np.stack([_row(10), _row(11)]))
        np.testing.assert_array_equal(early.latest(), _row(11))
        assert early.writer_pid == os.getpid()
        early.close()
        late.close()


def test_only_the_creator_unlinks() -> None:
    owner = RingReader.create(capacity_rows=4)
    writer = RingWriter(owner.name)  # attaches: the server owns, the RT child writes
    writer.push(_row(1))
    writer.close()
    assert _shm_exists(owner.name)
    other = RingReader(owner.name)
    np.testing.assert_array_equal(other.latest(), _row(1))
    other.close()
    other.close()  # idempotent
    assert _shm_exists(owner.name)
    owner.close()
    assert not _shm_exists(owner.name)
    with pytest.raises(FileNotFoundError):
        RingReader(owner.name)


def test_an_unrelated_process_attaching_does_not_unlink_the_segment() -> None:
    # Python < 3.13 registers attached segments with the attaching process's resource tracker,
    # which unlinks them when that process exits. A reader started outside our process tree
    # must leave the segment alone.
    with RingWriter(capacity_rows=4) as w:
        w.push(_row(7))
        code = (
            "from backend.rt.ring import RingReader\n"
            f"r = RingReader({w.name!r})\n"
            "print(int(r.latest()[0]))\n"
            "r.close()\n"
        )
        out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                             timeout=60, cwd=os.getcwd(), check=True)
        assert out.stdout.strip() == "7000"
        assert "leaked" not in out.stderr
        assert _shm_exists(w.name)


def test_bad_parameters_and_foreign_segments_are_refused() -> None:
    with pytest.raises(RingError, match="capacity_rows"):
        RingWriter(capacity_rows=0)
    with pytest.raises(RingError, match="capacity_rows"):
        RingReader.create(capacity_rows=2.5)  # type: ignore[arg-type]
    foreign = shared_memory.SharedMemory(create=True, size=4096)
    try:
        with pytest.raises(RingError, match="not an initialised telemetry ring"):
            RingReader(foreign.name)
    finally:
        foreign.close()
        foreign.unlink()
    with RingWriter(capacity_rows=4) as w:
        r = RingReader(w.name)
        with pytest.raises(RingError, match="cursor"):
            r.read_new(1)
        with pytest.raises(RingError, match="cursor"):
            r.read_new(-1)
        r.close()
        with pytest.raises(RingError, match="closed"):
            r.read_new(0)


def test_shared_record_round_trip_between_owner_and_attacher() -> None:
    rec = SharedRecord(("a_us", "b"))
    other = SharedRecord(("a_us", "b"), name=rec.name)
    assert other.read() is None
    rec.write({"a_us": 1.5, "b": 2.0})
    assert other.read() == {"a_us": 1.5, "b": 2.0}
    other.write({"b": -3.0})
    assert rec.read() == {"a_us": 1.5, "b": -3.0}
    with pytest.raises(RingError, match="3 fields"):
        SharedRecord(("a_us", "b", "c"), name=rec.name)
    with pytest.raises(RingError, match="unique"):
        SharedRecord(("x", "x"))
    other.close()
    rec.close()
    assert not _shm_exists(rec.name)
