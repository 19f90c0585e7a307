"""Session report: self-contained HTML and PDF from a session stored the way the server stores it
(trial rows, chunks written by the recorder, a protocol run, a calibration)."""

from __future__ import annotations

import base64
import math
import re
import struct
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from core.telemetry import FIELDS, ROW_WIDTH
from tests.api.conftest import db_url as db_url  # noqa: F401 - the fixture (SQLite, PostgreSQL)

FS = 2000.0
# (weights, trial within set, solution deg, convergence time s, duration s) — the paper's table
PAPER_ROWS = [([1, 5, 3, 5], 1, 39.50, 24.6, 30.0), ([1, 5, 3, 5], 2, 27.60, 25.6, 31.0),
              ([3, 5, 1, 1], 1, -44.09, 27.3, 32.0)]
REST_V = {"lateral_deltoid": 2e-5, "anterior_deltoid": 3e-5, "biceps_brachii": 4e-5, "pectoralis_major": 5e-5}
MVC_V = {"lateral_deltoid": 4e-4, "anterior_deltoid": 5e-4, "biceps_brachii": 6e-4, "pectoralis_major": 7e-4}


def _rows(trial_id: int, weights: Sequence[float], sol_deg: float, t_conv: float, dur: float) -> np.ndarray:
    n = int(dur * FS)
    t = np.arange(n) / FS
    rows = np.zeros((n, ROW_WIDTH))
    sol = math.radians(sol_deg)
    th_hat = sol * (1 - np.exp(-t / 6.0))
    rows[:, FIELDS["t_s"].start] = t
    rows[:, FIELDS["theta_hat_rad"].start] = th_hat
    rows[:, FIELDS["theta_rad"].start] = th_hat + 0.1 * np.sin(t)
    act = 1e-4 * (1.5 + np.cos(2 * np.pi * t / 2.0)[:, None] * np.array([0.2, 0.4, 0.3, 0.5]))
    rows[:, FIELDS["act_v"]] = act
    rows[:, FIELDS["J"].start] = act @ np.asarray(weights, float)
    rows[:, FIELDS["J_f"].start] = act @ np.asarray(weights, float)
    rows[:, FIELDS["trial_id"].start] = trial_id
    rows[:, FIELDS["converged"].start] = (t >= t_conv).astype(float)
    rows[:, FIELDS["weights"]] = weights
    return rows


def seed_session(db: Any, with_samples: bool = True) -> int:
    """A session like one protocol run leaves: run + steps, calibration + capture, trials with chunks."""
    from backend.db.models import Calibration, Subject, TrainingSession, Trial
    from backend.db.recorder import TrialRecorder
    from backend.db.study_models import CalibrationCapture, ProtocolRun, ProtocolStep

    with db.session() as s:
        subj = Subject(code="S042", sex="female", birth_year=1990)
        s.add(subj)
        s.flush()
        sess = TrainingSession(subject_id=subj.id, notes="report test")
        s.add(sess)
        s.flush()
        run = ProtocolRun(protocol_name="paper-2021", protocol_yaml="name: paper-2021\nsteps: []\n",
                          source="builtin", subject_id=subj.id, session_id=sess.id, status="completed")
        s.add(run)
        s.flush()
        cal = Calibration(session_id=sess.id, rest_v=REST_V, mvc_v=MVC_V, notes="test")
        s.add(cal)
        s.flush()
        s.add(CalibrationCapture(session_id=sess.id, run_id=run.id, status="completed",
                                 params={"rest_s": 5, "repetitions": 3, "contraction_s": 4,
                                         "rest_between_s": 30, "window_s": 0.5},
                                 result={"rest_v": REST_V, "mvc_v": MVC_V,
                                         "repetitions_mvc_v": {m: [v, v * 0.9, v * 0.95] for m, v in MVC_V.items()}},
                                 calibration_id=cal.id))
        s.add(ProtocolStep(run_id=run.id, step_index=0, kind="warmup", label="Warm-up", spec={},
                           status="completed", result={"duration_s": 60.0, "rms_tracking_error_cm": 2.5}))
        s.add(ProtocolStep(run_id=run.id, step_index=1, kind="calibration", label="Calibration", spec={},
                           status="completed", result={"calibration_id": cal.id}))
        ids = []
        for k, (w, n, sol, tc, dur) in enumerate(PAPER_ROWS):
            t = Trial(session_id=sess.id, subject_id=subj.id,
                      config={"weights": w, "set": f"Set {1 + k // 2}", "set_trial": n},
                      weights=w, esc={"k": 1000.0}, max_duration_s=120.0, status="converged",
                      solution_deg=sol, convergence_time_s=tc, converged=True, rms_tracking_error_cm=2.87,
                      mean_J=1.4e-3, duration_s=dur, theta0_deg=0.0)
            s.add(t)
            s.flush()
            ids.append(t.id)
            s.add(ProtocolStep(run_id=run.id, step_index=2 + k, kind="trial", label=f"trial {k}", spec={},
                               status="completed", result={"converged": True, "solution_deg": sol,
                                                           "convergence_time_s": tc}, trial_id=t.id))
        # a trial that was stopped before it stored anything
        s.add(Trial(session_id=sess.id, subject_id=subj.id, config={"weights": [1, 1, 5, 5]},
                    weights=[1, 1, 5, 5], esc={}, max_duration_s=120.0, status="stopped", duration_s=0.0))
        sid = sess.id
    if with_samples:
        rec = TrialRecorder(db.sessionmaker)
        for tid, (w, _n, sol, tc, dur) in zip(ids, PAPER_ROWS, strict=True):
            rows = _rows(tid, w, sol, tc, dur)
            for start in range(0, len(rows), 1000):
                rec.ingest(rows[start:start + 1000])
            rec.flush()
    return int(sid)


@pytest.fixture
def db(db_url: str):
    from backend.db.session import Database, upgrade

    upgrade(db_url)
    d = Database(db_url)
    yield d
    d.dispose()


def _png_size(png: bytes) -> tuple[int, int]:
    assert png[:8] == b"\x89PNG\r\n\x1a\n"
    w, h = struct.unpack(">II", png[16:24])
    return int(w), int(h)


def test_html_report_is_one_self_contained_file_with_every_part(db: Any, tmp_path: Path) -> None:
    from backend.session_report import render_session_report

    sid = seed_session(db)
    with db.sessionmaker() as s:
        out = render_session_report(s, sid, tmp_path / "r.html", fmt="html")
    text = out.read_text()
    # self-contained: no external asset of any kind
    for pattern in (r"<link\b", r"<script\b", r"@import", r"url\(", r"(src|href)\s*=\s*[\"']?(https?:)?//"):
        assert not re.search(pattern, text, re.I), pattern
    imgs = re.findall(r'<img alt="([^"]*)" src="data:image/png;base64,([A-Za-z0-9+/=]+)"', text)
    assert len(imgs) == 1 + len(PAPER_ROWS)  # the convergence figure + one per trial with samples
    assert len(re.findall(r"<img\b", text)) == len(imgs)
    for _alt, b64 in imgs:
        width, height = _png_size(base64.b64decode(b64))
        assert width >= 800 and height >= 400
    # the paper-like table: weight factor, trial, solution, convergence time
    for w, n, sol, tc, _ in PAPER_ROWS:
        wtxt = "[" + ", ".join(str(x) for x in w) + "]"
        row = re.search(re.escape(wtxt) + r"</td><td class='num'>" + str(n) + r"</td><td class='num'>"
                        + re.escape(f"{sol:.2f}") + r"</td><td class='num'>" + re.escape(f"{tc:.1f}"), text)
        assert row, (wtxt, n, sol, tc)
    assert "2.87" in text and "1.400" in text  # RMS tracking (cm), mean J (mV)
    assert "3 of 4 trials converged" in text
    # calibration in µV, the protocol run and its steps, the subject's code only
    assert "20.0" in text and "700.0" in text and "Capture 1" in text
    assert "paper-2021" in text and "Warm-up" in text and "S042" in text
    assert "No stored samples" in text  # the stopped trial


def test_pdf_report_has_a_summary_the_convergence_page_and_a_page_per_trial(db: Any, tmp_path: Path) -> None:
    from backend.session_report import render_session_report

    sid = seed_session(db)
    with db.sessionmaker() as s:
        out = render_session_report(s, sid, tmp_path / "r.pdf", fmt="pdf")
    data = out.read_bytes()
    assert data[:5] == b"%PDF-"
    pages = len(re.findall(rb"/Type\s*/Page\b", data))
    assert pages == 1 + 1 + len(PAPER_ROWS)


def test_trial_samples_are_decimated_evenly_across_chunks(db: Any) -> None:
    from backend.db.models import Trial
    from backend.db.recorder import MAX_CHUNK_ROWS, TrialRecorder
    from backend.session_report import trial_rows

    with db.session() as s:
        t = Trial(config={}, weights=[1, 1, 1, 1], esc={}, max_duration_s=60.0)
        s.add(t)
        s.flush()
        tid = t.id
    rows = _rows(tid, [1, 1, 1, 1], 30.0, 10.0, 25.0)  # 50 000 samples, chunks of MAX_CHUNK_ROWS
    rec = TrialRecorder(db.sessionmaker)
    rec.ingest(rows)
    rec.flush()
    assert len(rows) % MAX_CHUNK_ROWS != 0
    with db.sessionmaker() as s:
        trial = s.get(Trial, tid)
        out = trial_rows(s, trial, max_rows=6000)
    stride = math.ceil(50_000 / 6000)
    assert out is not None and len(out) == math.ceil(50_000 / stride)
    dt = np.diff(out[:, FIELDS["t_s"].start])
    assert np.allclose(dt, stride / FS)
    np.testing.assert_array_equal(out[:, FIELDS["theta_hat_rad"].start], rows[::stride, FIELDS["theta_hat_rad"].start])
    np.testing.assert_array_equal(out[:, FIELDS["act_v"]], rows[::stride, FIELDS["act_v"]])


def test_bad_requests_name_what_is_accepted(db: Any, tmp_path: Path) -> None:
    from backend.session_report import ReportError, render_session_report

    sid = seed_session(db, with_samples=False)
    with db.sessionmaker() as s:
        with pytest.raises(ReportError, match="no session with id 999"):
            render_session_report(s, 999, tmp_path / "x.html")
        with pytest.raises(ReportError, match="'html' or 'pdf'"):
            render_session_report(s, sid, tmp_path / "x.doc", fmt="doc")


def test_report_over_rest(db_url: str) -> None:
    from tests.api.test_protocol_runs import study_server

    with study_server(db_url) as srv:
        sid = seed_session(srv.live.db)
        obs = srv.add_user("screen", "observer")
        r = srv.client.get(f"/api/sessions/{sid}/report", headers=obs)
        assert r.status_code == 200 and r.headers["content-type"].startswith("text/html")
        assert f'session-{sid}-report.html' in r.headers["content-disposition"]
        assert r.text.count("data:image/png;base64,") == 1 + len(PAPER_ROWS)
        r = srv.client.get(f"/api/sessions/{sid}/report?format=pdf", headers=obs)
        assert r.status_code == 200 and r.headers["content-type"] == "application/pdf"
        assert r.content[:5] == b"%PDF-"
        r = srv.client.get(f"/api/sessions/{sid}/report?format=docx", headers=obs)
        assert r.status_code == 422 and r.json()["detail"][0]["loc"] == ["query", "format"]
        r = srv.client.get("/api/sessions/9999/report", headers=obs)
        assert r.status_code == 404 and "9999" in r.json()["detail"]
        assert srv.client.get(f"/api/sessions/{sid}/report").status_code == 401
