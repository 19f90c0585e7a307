"""Per-session study routes: the guided EMG calibration capture and the session report."""

from __future__ import annotations

from typing import Literal

from fastapi import APIRouter, status
from fastapi.responses import Response

from backend.api.deps import ClientIp, Controller, CurrentUser, DbSession, Live
from backend.api.live import NotFound
from backend.api.protocol_schemas import CalibrationCaptureCreate, SessionCalibrationPublic
from backend.api.routes.protocol_runs import Manager
from backend.db.models import TrainingSession

router = APIRouter(tags=["calibration", "reports"])


@router.post("/sessions/{session_id}/calibration", response_model=SessionCalibrationPublic,
             status_code=status.HTTP_202_ACCEPTED)
def start_capture(session_id: int, mgr: Manager, who: Controller, ip: ClientIp,
                  body: CalibrationCaptureCreate | None = None) -> SessionCalibrationPublic:
    """Start a guided capture now: "Relax" for ``rest_s`` (rest baseline), then for each muscle
    ``repetitions`` maximal isometric efforts of ``contraction_s`` with ``rest_between_s`` rests
    (MVC = max ``window_s`` moving average). It runs as a one-step protocol run (follow or abort
    it under ``/api/protocol-runs/{capture.run_id}``). 409 while a run or a trial is active."""
    return mgr.create_capture(who, session_id, body or CalibrationCaptureCreate(), ip)


@router.get("/sessions/{session_id}/calibration", response_model=SessionCalibrationPublic)
def get_calibration(session_id: int, mgr: Manager, _: CurrentUser) -> SessionCalibrationPublic:
    """The session's latest complete calibration — ``rest_v`` and ``mvc_v`` per muscle (V), for
    %MVC = 100·(envelope − rest_v)/(mvc_v − rest_v) — and the latest capture (status, values per
    repetition, why it is incomplete)."""
    return mgr.session_calibration(session_id)


@router.get("/sessions/{session_id}/report", response_model=None,
            responses={200: {"content": {"text/html": {}, "application/pdf": {}}}})
def session_report(session_id: int, db: DbSession, live: Live, _: CurrentUser,
                   format: Literal["html", "pdf"] = "html") -> Response:
    """The session report: protocol, calibration, every trial's θ/J/activation plots, the
    results table and the convergence scatter; one self-contained HTML file or a PDF."""
    import tempfile
    from pathlib import Path

    from backend.session_report import render_session_report

    if db.get(TrainingSession, session_id) is None:
        raise NotFound(f"no session with id {session_id}")
    with live.exports.hold(), tempfile.TemporaryDirectory(prefix="myoseek-report-") as tmp:
        out = render_session_report(db, session_id, Path(tmp) / f"report.{format}", fmt=format)
        data = out.read_bytes()
    media = "text/html; charset=utf-8" if format == "html" else "application/pdf"
    return Response(data, media_type=media, headers={
        "Content-Disposition": f'attachment; filename="session-{session_id}-report.{format}"'})
