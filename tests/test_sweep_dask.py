"""``myoseek sweep`` on Dask: a LocalCluster run, the worker column, CSV/Parquet, resume, errors."""

from __future__ import annotations

import csv
import json
import math
from pathlib import Path

import pytest

pytest.importorskip("distributed")
pq = pytest.importorskip("pyarrow.parquet")

from backend.sweep import (  # noqa: E402
    build_grid,
    build_parser,
    join_negative_values,
    open_client,
    row_key,
    run_grid,
    run_one,
)
from backend.sweep import main as sweep_main  # noqa: E402

#: columns that depend on where and how fast a trial ran, not on what it computed
_RUN_COLUMNS = ("wall_s", "worker")
_ARGS = ["--seeds", "0-2", "--theta0-deg", "-30", "--max-duration-s", "2.5", "--no-progress",
         "--json"]


def _read(path: Path) -> list[dict[str, str]]:
    with path.open(newline="") as fh:
        return list(csv.DictReader(fh))


def _computed(rows: list[dict[str, str]]) -> dict[tuple, dict[str, str]]:
    return {row_key(r): {k: v for k, v in r.items() if k not in _RUN_COLUMNS} for r in rows}


def _doc(capsys: pytest.CaptureFixture[str]) -> dict:
    return json.loads(capsys.readouterr().out.strip().splitlines()[-1])


@pytest.fixture(scope="module")
def sweep_dir(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return tmp_path_factory.mktemp("sweep")


def test_sweep_on_a_local_cluster_streams_rows_with_their_worker(sweep_dir: Path, capsys) -> None:
    out = sweep_dir / "full.csv"
    assert sweep_main([*_ARGS, "--workers", "2", "--out", str(out)]) == 0
    doc = _doc(capsys)
    assert doc["trials"] == doc["ran"] == 3 and doc["skipped"] == 0
    rows = _read(out)
    assert sorted(int(r["seed"]) for r in rows) == [0, 1, 2]
    assert all(r["status"] == "completed" and r["worker"].startswith("tcp://") for r in rows)
    # the Parquet file holds the same rows, typed
    table = pq.read_table(out.with_suffix(".parquet")).to_pylist()
    assert sorted(r["seed"] for r in table) == [0, 1, 2]
    by_seed = {r["seed"]: r for r in table}
    for r in rows:
        assert by_seed[int(r["seed"])]["worker"] == r["worker"]
        assert math.isclose(by_seed[int(r["seed"])]["mean_J"], float(r["mean_J"]))
    # the same seeds give the same rows as a trial run here, without Dask
    grid = build_grid(build_parser().parse_args(join_negative_values(_ARGS)))
    job = next(j for j in grid if j["seed"] == 1)
    here = run_one(job)
    there = next(r for r in rows if r["seed"] == "1")
    assert there["mean_J"] not in ("", None)
    for k in ("final_theta_deg", "rms_tracking_error_cm", "mean_J", "duration_s"):
        assert float(there[k]) == here[k], k


def test_an_interrupted_sweep_resumes_where_it_stopped(sweep_dir: Path, capsys) -> None:
    full = _read(sweep_dir / "full.csv")
    out = sweep_dir / "resumed.csv"
    # what an interrupted run leaves: the header and the rows finished so far (one here)
    with (sweep_dir / "full.csv").open() as src:
        lines = src.readlines()
    out.write_text("".join(lines[:2]))
    assert sweep_main([*_ARGS, "--workers", "1", "--out", str(out)]) == 0
    doc = _doc(capsys)
    assert doc["skipped"] == 1 and doc["ran"] == 2 and doc["trials"] == 3
    resumed = _read(out)
    assert len(resumed) == 3
    assert resumed[0] == full[0]  # the finished row is kept as it was
    assert _computed(resumed) == _computed(full)
    assert len(pq.read_table(out.with_suffix(".parquet"))) == 3
    # nothing left to do: a third run runs nothing and starts no cluster
    assert sweep_main([*_ARGS, "--out", str(out)]) == 0
    assert _doc(capsys)["ran"] == 0
    assert len(_read(out)) == 3


def test_a_failing_grid_point_is_an_error_row() -> None:
    good = {"subject": "default", "seed": 0, "theta0_deg": 0.0, "weights": [1.0, 5.0, 3.0, 5.0],
            "esc": {"a": 0.1, "omega": 1.0, "omega_l": 0.1, "omega_h": 0.5, "k": 1000.0, "phase": 0.0},
            "max_duration_s": 0.5}
    bad = {**good, "subject": "nobody-by-this-name", "seed": 1}
    client, cluster = open_client(workers=1)
    try:
        rows = {r["seed"]: r for r in run_grid([bad, good], client)}
    finally:
        client.close()
        cluster.close()
    assert rows[1]["status"] == "error" and "nobody-by-this-name" in rows[1]["error"]
    assert rows[1]["worker"].startswith("tcp://")
    assert rows[0]["status"] == "completed" and rows[0]["error"] is None
