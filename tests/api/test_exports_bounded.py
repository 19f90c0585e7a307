"""Exports with bounded memory and a limit on concurrent exports (issue 10)."""

from __future__ import annotations

import io
import tracemalloc

import numpy as np
import pytest

from tests.api.conftest import Server


def test_streamed_mat_file_reads_back_like_savemat() -> None:
    from scipy.io import loadmat

    from backend.api.exports import mat5_stream

    cols = ["t_s", "theta_deg", "emg_v0"]
    data = np.arange(30.0).reshape(10, 3)
    data[4, 1] = np.nan
    chunks = [data[:3], data[3:7], data[7:]]
    raw = b"".join(mat5_stream(cols, 10, chunks, {"fs_hz": 2000.0, "trial_id": 7}))
    doc = loadmat(io.BytesIO(raw))
    for j, c in enumerate(cols):
        assert doc[c].shape == (10, 1)
        np.testing.assert_array_equal(doc[c][:, 0], data[:, j])
    assert float(doc["fs_hz"].squeeze()) == 2000.0 and int(doc["trial_id"].squeeze()) == 7
    assert [str(x[0]) for x in doc["columns"].ravel()] == cols
    empty = loadmat(io.BytesIO(b"".join(mat5_stream(cols, 0, [], {"fs_hz": 1.0}))))
    assert empty["t_s"].size == 0


def _long_trial(server: Server, seconds: float) -> int:
    h = server.headers()
    r = server.client.post("/api/trials", json={"weights": [1, 5, 3, 5], "max_duration_s": seconds,
                                                "stop_on_convergence": False}, headers=h)
    assert r.status_code == 201
    server.advance(seconds + 1.0, step_s=1.0)
    return int(r.json()["id"])


@pytest.mark.parametrize("fmt", ["mat", "csv"])
def test_exports_of_a_long_trial_use_bounded_memory(make_sqlite_server, fmt: str) -> None:
    with make_sqlite_server() as server:
        tid = _long_trial(server, 60.0)  # 120 000 samples: the whole matrix is ~40 MB
        h = server.headers()
        tracemalloc.start()
        try:
            with server.client.stream("GET", f"/api/trials/{tid}/samples?format={fmt}", headers=h) as r:
                assert r.status_code == 200
                n = sum(len(piece) for piece in r.iter_bytes())
            _, peak = tracemalloc.get_traced_memory()
        finally:
            tracemalloc.stop()
        assert n > 10_000_000
        assert peak < 16_000_000, f"peak {peak / 1e6:.1f} MB"


def test_concurrent_exports_are_limited_with_retry_after(server: Server) -> None:
    tid = _long_trial(server, 2.0)
    h = server.headers()
    slots = server.live.exports
    for _ in range(slots.limit):
        slots.acquire()
    try:
        r = server.client.get(f"/api/trials/{tid}/samples?format=mat", headers=h)
        assert r.status_code == 429 and int(r.headers["retry-after"]) >= 1
        r = server.client.get(f"/api/trials/{tid}/samples?format=csv", headers=h)
        assert r.status_code == 429
    finally:
        for _ in range(slots.limit):
            slots.release()
    for _ in range(slots.limit + 2):  # every finished export gives its slot back
        assert server.client.get(f"/api/trials/{tid}/samples?format=csv", headers=h).status_code == 200
