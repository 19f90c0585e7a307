"""One vocabulary of column names across the machine formats: the REST export (CSV and JSON,
the console's download) and ``myoseek simulate --out`` write the same name for the same signal,
in SI units, and docs/units-and-columns.md names every one of them."""

from __future__ import annotations

import csv
import io
import re
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from backend import cli
from backend.columns import EXPORT_COLUMNS, ROW_COLUMNS, field_columns
from core.telemetry import FIELDS, ROW_WIDTH
from tests.api.conftest import make_sqlite_server as make_sqlite_server  # noqa: F401 - the fixture

DOC = Path(__file__).resolve().parents[1] / "docs" / "units-and-columns.md"


def test_every_name_has_its_unit_or_is_documented_unitless() -> None:
    assert len(ROW_COLUMNS) == ROW_WIDTH and len(set(ROW_COLUMNS)) == ROW_WIDTH
    assert set(EXPORT_COLUMNS) <= set(ROW_COLUMNS)
    unitless = {"J", "J_f", "flags", "converged", "trial_id"}
    for name in ROW_COLUMNS:
        if name in unitless or name.startswith(("act_", "w_")):
            continue
        assert re.search(r"_(s|rad|rad_s|m|v|nm)$", name), f"{name} does not say its unit"
    assert not any("[" in c or "deg" in c for c in ROW_COLUMNS), "machine formats are SI, no deg"
    with pytest.raises(KeyError, match="no telemetry field"):
        field_columns("theta_deg")


def test_docs_name_every_column() -> None:
    text = DOC.read_text()
    named = set(re.findall(r"`([A-Za-z_0-9]+)`", text))
    for lo, hi, prefix, unit in (("q1_rad", "q4_rad", "q", "_rad"), ("dq1_rad_s", "dq4_rad_s", "dq", "_rad_s"),
                                 ("tau1_nm", "tau4_nm", "tau", "_nm")):
        if lo in named and hi in named:  # "q1_rad … q4_rad" names the range
            named |= {f"{prefix}{j}{unit}" for j in range(1, 5)}
    missing = [c for c in ROW_COLUMNS if c not in named]
    assert not missing, f"{DOC.name} does not name {missing}"


def test_cli_csv_and_rest_export_share_the_names(tmp_path: Path,
                                                 make_sqlite_server: Callable[..., Any]) -> None:
    out = tmp_path / "sim.csv"
    assert cli.main(["simulate", "--max-duration-s", "0.2", "--out", str(out)]) == 0
    with open(out, newline="") as fh:
        cli_header = next(csv.reader(fh))
    assert tuple(cli_header) == ROW_COLUMNS
    rows = np.loadtxt(out, delimiter=",", skiprows=1)
    # SI: θ in radians, positions in metres (the ellipse is 0.15 m × 0.06 m), EMG in volts
    theta = rows[:, cli_header.index("theta_rad")]
    assert np.all(np.abs(theta) <= np.pi / 2 + 1e-9)
    assert np.all(np.abs(rows[:, cli_header.index("p_des_u_m")]) <= 0.2)
    assert np.all(np.abs(rows[:, cli_header.index("emg_lateral_deltoid_v")]) < 0.1)

    with make_sqlite_server() as srv:
        h = srv.headers()
        tid = srv.client.post("/api/trials", json={"weights": [1, 5, 3, 5]}, headers=h).json()["id"]
        srv.advance(1.0)
        srv.client.post(f"/api/trials/{tid}/stop", headers=h)
        r = srv.client.get(f"/api/trials/{tid}/samples?format=csv&step=100", headers=h)
        rest_header = next(csv.reader(io.StringIO(r.text)))
        doc = srv.client.get(f"/api/trials/{tid}/samples?format=json&step=100", headers=h).json()
    assert tuple(rest_header) == EXPORT_COLUMNS == tuple(doc["columns"])
    # every exported column is in the CLI file under the same name (the CLI adds the robot's
    # joint state and trial_id), and both are made from the same telemetry fields
    assert set(rest_header) <= set(cli_header), set(rest_header) - set(cli_header)
    assert set(cli_header) - set(rest_header) == {
        c for f in ("q_rad", "dq_rad_s", "tau_nm", "trial_id") for c in field_columns(f)}
    assert all(any(n in field_columns(f) for f in FIELDS) for n in rest_header)
