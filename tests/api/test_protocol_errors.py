"""A protocol with several mistakes is reported with all of them at once: by the schema (the
CLI's message), by the upload check of the Studies page and by POST /api/protocol-runs."""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import pytest
import yaml

from backend.protocols.schema import ProtocolError, parse_protocol

TWO_MISTAKES = """\
name: two-mistakes
steps:
  - warmup: {duration_s: -5, theta_deg: 0}
  - set: {name: "Set A", weights: [1, 5], trials: 1, max_duration_s: 30}
"""


def test_schema_reports_every_mistake() -> None:
    with pytest.raises(ProtocolError) as info:
        parse_protocol(yaml.safe_load(TWO_MISTAKES))
    paths = [p for p, _ in info.value.errors]
    assert any(p.startswith("steps[0]") and "duration_s" in p for p in paths), paths
    assert any(p.startswith("steps[1]") and "weights" in p for p in paths), paths
    text = str(info.value)
    assert "duration_s" in text and "weights" in text, text  # the CLI prints this line


def test_upload_check_and_start_report_every_mistake(make_sqlite_server: Callable[..., Any]) -> None:
    with make_sqlite_server() as srv:
        hdr = srv.headers()
        subject = srv.client.post("/api/subjects", json={"code": "P001"}, headers=hdr).json()["id"]
        for path, body in (("/api/protocols/validate", {"protocol_yaml": TWO_MISTAKES}),
                           ("/api/protocol-runs", {"protocol_yaml": TWO_MISTAKES, "subject_id": subject})):
            r = srv.client.post(path, json=body, headers=hdr)
            assert r.status_code == 422, r.text
            locs = [".".join(str(x) for x in d["loc"]) for d in r.json()["detail"]]
            assert len(locs) >= 2, locs
            assert any("steps[0]" in loc and "duration_s" in loc for loc in locs), locs
            assert any("steps[1]" in loc and "weights" in loc for loc in locs), locs
            assert all(loc.startswith("body.protocol_yaml") for loc in locs), locs
        assert srv.client.get("/api/protocol-runs", headers=hdr).json()["total"] == 0
