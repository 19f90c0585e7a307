"""Trials: start, list, detail, stop, mid-trial weights, sample export (CSV / JSON)."""

from __future__ import annotations

import math
import re
from collections.abc import Iterator
from datetime import UTC, datetime
from typing import Annotated, Literal

import numpy as np
from fastapi import APIRouter, Query, status
from fastapi.responses import Response, StreamingResponse
from sqlalchemy import func, select

from backend.api.deps import ClientIp, Controller, CurrentUser, DbSession, Live
from backend.api.live import LiveService, NotFound
from backend.api.schemas import Page, TrialCreate, TrialPublic, TrialStatus, WeightsUpdate
from backend.columns import EXPORT_FIELDS, field_columns
from backend.db.models import Trial
from backend.db.recorder import (
    CHUNK_LAYOUT_EXTRA,
    CHUNK_SLICES,
    CHUNK_WIDTH,
    decode_chunk,
    iter_trial_samples,
)
from core.constants import EMG_RATE_HZ

router = APIRouter(prefix="/trials", tags=["trials"])


@router.post("", response_model=TrialPublic, status_code=status.HTTP_201_CREATED)
def start_trial(body: TrialCreate, live: Live, who: Controller, ip: ClientIp) -> TrialPublic:
    """Start a trial now. 409 while another trial runs or the e-stop is latched."""
    return live.start_trial(who, body, ip)


@router.get("", response_model=Page[TrialPublic])
def list_trials(
    db: DbSession, live: Live, _: CurrentUser,
    status_: Annotated[TrialStatus | None, Query(alias="status")] = None,
    subject_id: int | None = None,
    session_id: int | None = None,
    since: Annotated[datetime | None, Query(description="started at or after (ISO 8601)")] = None,
    until: Annotated[datetime | None, Query(description="started before (ISO 8601)")] = None,
    converged: bool | None = None,
    limit: Annotated[int, Query(ge=1, le=500)] = 50,
    offset: Annotated[int, Query(ge=0)] = 0,
) -> Page[TrialPublic]:
    """Trials, newest first, filtered."""
    stmt = select(Trial)
    if status_ is not None:
        stmt = stmt.where(Trial.status == status_)
    if subject_id is not None:
        stmt = stmt.where(Trial.subject_id == subject_id)
    if session_id is not None:
        stmt = stmt.where(Trial.session_id == session_id)
    if since is not None:
        stmt = stmt.where(Trial.started_at >= _aware(since))
    if until is not None:
        stmt = stmt.where(Trial.started_at < _aware(until))
    if converged is not None:
        stmt = stmt.where(Trial.converged.is_(converged))
    total = db.scalar(select(func.count()).select_from(stmt.subquery())) or 0
    rows = db.scalars(stmt.order_by(Trial.id.desc()).limit(limit).offset(offset))
    return Page(items=[live.trial_public(t) for t in rows], total=total, limit=limit, offset=offset)


def _aware(d: datetime) -> datetime:
    return d.replace(tzinfo=UTC) if d.tzinfo is None else d


@router.get("/{trial_id}", response_model=TrialPublic)
def get_trial(trial_id: int, live: Live, _: CurrentUser) -> TrialPublic:
    return live.get_trial(trial_id)


@router.put("/{trial_id}/weights", response_model=TrialPublic)
def set_weights(trial_id: int, body: WeightsUpdate, live: Live, who: Controller,
                ip: ClientIp) -> TrialPublic:
    """Change W_m of the running trial (``weights`` or ``priorities``), effective immediately."""
    return live.set_weights(who, trial_id, body, ip)


@router.post("/{trial_id}/stop", response_model=TrialPublic)
def stop_trial(trial_id: int, live: Live, who: Controller, ip: ClientIp) -> TrialPublic:
    return live.stop_trial(who, trial_id, ip)


# ------------------------------------------------------------------------------- export
#: printf format of each exported field's columns (SI units: backend.columns)
_EXPORT_FORMAT = {"t_s": "%.4f", "theta_rad": "%.7f", "theta_hat_rad": "%.7f", "J": "%.6g",
                  "J_f": "%.6g", "act_v": "%.6g", "p_m": "%.5f", "p_des_m": "%.5f", "emg_v": "%.6g",
                  "flags": "%d", "converged": "%d", "weights": "%g"}


def export_columns(obj_extra: tuple[str, ...] = ()) -> list[tuple[str, str]]:
    """(header, printf format) of every exported column, in order: the shared vocabulary of
    :mod:`backend.columns` (the same names as ``myoseek simulate --out``), SI units; then the
    objective's extra outputs the trial recorded (``obj_extra``: their names, e.g. ``cocontraction``)."""
    return [(c, _EXPORT_FORMAT[f]) for f in EXPORT_FIELDS for c in field_columns(f)] + [
        (name, "%.6g") for name in obj_extra]


_BASE_EXPORT = tuple(c for c, _ in export_columns())


def export_matrix(chunk: np.ndarray, n_extra: int = 0) -> np.ndarray:
    """Decoded chunk -> exported columns (same order as :func:`export_columns`); ``n_extra``
    objective extra outputs from the chunk's ``obj_extra`` slots (layout 2; NaN in a chunk without)."""
    c = CHUNK_SLICES
    cols = [np.nan_to_num(chunk[:, c[f]]) if f in ("flags", "converged") else chunk[:, c[f]]
            for f in EXPORT_FIELDS]
    if n_extra:
        extra = chunk[:, CHUNK_WIDTH:CHUNK_WIDTH + n_extra]
        if extra.shape[1] < n_extra:
            extra = np.column_stack([extra, np.full((len(chunk), n_extra - extra.shape[1]), np.nan)])
        cols.append(extra)
    return np.column_stack(cols)


def trial_extra_outputs(live: LiveService, trial_id: int) -> tuple[str, ...]:
    """The objective outputs beyond J, J_f the trial's chunks carry: the slots of its first chunk
    (layout 2) hold its objective's declared extras in order."""
    from backend.control.objectives import get_spec
    from backend.db.models import TrialChunk

    with live.db.sessionmaker() as s:
        trial = s.get(Trial, trial_id)
        first = s.execute(select(TrialChunk.data, TrialChunk.n_rows, TrialChunk.layout_version)
                          .where(TrialChunk.trial_id == trial_id).order_by(TrialChunk.seq).limit(1)).first()
    if trial is None or first is None or first.layout_version != CHUNK_LAYOUT_EXTRA:
        return ()
    slots = decode_chunk(first.data, first.n_rows, first.layout_version).shape[1] - CHUNK_WIDTH
    try:
        names = [o.name for o in get_spec(str((trial.config or {}).get("objective", "weighted"))).outputs[2:]]
    except Exception:
        return ()
    return tuple(names[:slots])


_NONFINITE = re.compile(r"(?<![\w.])-?(?:nan|inf)(?![\w.])")


def _export_chunks(live: LiveService, trial_id: int, step: int, n_extra: int = 0) -> Iterator[np.ndarray]:
    """The trial's export matrix chunk by chunk, keeping every ``step``-th sample of the whole
    trial (the stride runs on across chunk boundaries)."""
    offset = 0
    with live.db.sessionmaker() as s:
        for chunk in iter_trial_samples(s, trial_id):
            m = export_matrix(chunk, n_extra)
            start = (-offset) % step
            offset += len(m)
            yield m[start::step]


def _rows(live: LiveService, trial_id: int, step: int, fmt: str, n_extra: int = 0) -> Iterator[list[str]]:
    for sel in _export_chunks(live, trial_id, step, n_extra):
        if len(sel):
            yield [fmt % tuple(r) for r in sel.tolist()]


def _check_trial(live: LiveService, trial_id: int) -> None:
    with live.db.sessionmaker() as s:
        if s.get(Trial, trial_id) is None:
            raise NotFound(f"no trial with id {trial_id}")


@router.get("/{trial_id}/samples", response_model=None,
            responses={200: {"content": {"text/csv": {}, "application/json": {},
                                         "application/x-matlab-data": {}}}})
def samples(trial_id: int, live: Live, _: CurrentUser,
            format: Literal["csv", "json", "mat"] = "csv",
            step: Annotated[int, Query(ge=1, le=10_000, description="keep every step-th sample")] = 1,
            ) -> Response:
    """The trial's signals, one row per sample at the EMG rate (2 kHz; every ``step``-th with
    ``step`` > 1), in SI units with the unit in the column name (docs/units-and-columns.md):
    ``t_s``, ``theta_rad``, ``theta_hat_rad``, ``J``, ``J_f``, ``act_<muscle>`` (V, or fraction
    of MVC when the trial's ``objective_units`` is ``mvc``), ``p_u_m`` … ``p_des_v_m`` (display
    plane), ``emg_<muscle>_v``, ``flags``, ``converged``, ``w_<muscle>``. CSV and JSON are
    streamed; ``mat`` is a MATLAB 5 file with one column vector per signal, plus ``fs_hz`` and
    ``columns``."""
    _check_trial(live, trial_id)
    extra = trial_extra_outputs(live, trial_id)
    cols = export_columns(extra)
    header = [c[0] for c in cols]
    live.exports.acquire()  # 429 beyond the concurrent-export limit; released by the stream
    try:
        return _samples_response(live, trial_id, step, format, cols, header)
    except BaseException:
        live.exports.release()
        raise


def _samples_response(live: LiveService, trial_id: int, step: int, format: str,
                      cols: list[tuple[str, str]], header: list[str]) -> Response:
    nx = len(header) - len(_BASE_EXPORT)  # the objective's extra outputs at the end
    if format == "mat":
        return _mat_response(live, trial_id, step, header)
    if format == "csv":
        fmt = ",".join(c[1] for c in cols)

        def gen_csv() -> Iterator[str]:
            yield ",".join(header) + "\n"
            for lines in _rows(live, trial_id, step, fmt, nx):
                yield "\n".join(lines) + "\n"

        return StreamingResponse(live.exports.stream(gen_csv()), media_type="text/csv", headers={
            "Content-Disposition": f'attachment; filename="trial-{trial_id}.csv"'})

    fmt = "[" + ",".join(c[1] for c in cols) + "]"

    verdict = _verdict_json(live, trial_id) + _exercise_json(live, trial_id)

    def gen_json() -> Iterator[str]:
        columns = ",".join(f'"{h}"' for h in header)
        yield (f'{{"trial_id":{trial_id},"fs_hz":{_num(EMG_RATE_HZ / step)},"step":{step},{verdict}'
               f'"columns":[{columns}],"rows":[')
        first = True
        for lines in _rows(live, trial_id, step, fmt, nx):
            text = ",".join(lines)
            if "nan" in text or "inf" in text:
                text = _NONFINITE.sub("null", text)
            yield text if first else "," + text
            first = False
        yield "]}"

    return StreamingResponse(live.exports.stream(gen_json()), media_type="application/json", headers={
        "Content-Disposition": f'attachment; filename="trial-{trial_id}.json"'})


def _mat_response(live: LiveService, trial_id: int, step: int, header: list[str]) -> Response:
    """The .mat export, streamed with bounded memory (see :mod:`backend.api.exports`)."""
    nx = len(header) - len(_BASE_EXPORT)
    from backend.api.exports import mat5_stream
    from backend.db.models import TrialChunk

    with live.db.sessionmaker() as s:
        total = int(s.scalar(select(func.coalesce(func.sum(TrialChunk.n_rows), 0))
                             .where(TrialChunk.trial_id == trial_id)) or 0)
    n_rows = -(-total // step)
    meta: dict[str, float | str] = {"fs_hz": EMG_RATE_HZ / step, "trial_id": trial_id}
    pub = live.get_trial(trial_id)
    ev = pub.evidence or {}
    ex = pub.exercise or {}
    meta["seeker"] = pub.seeker or ""
    meta["exercise"] = str(ex.get("name", ""))
    for key in ("semi_major_m", "semi_minor_m", "period_s", "damping_n_s_m", "stiffness_n_m", "force_cap_n"):
        meta[f"exercise_{key}"] = math.nan if ex.get(key) is None else float(ex[key])
    meta["exercise_interaction"] = str(ex.get("interaction", ""))
    meta["verdict"] = str(ev.get("label", ""))
    meta["evidence_significant"] = float(bool(ev.get("significant")))
    for key in ("gain_pct", "travel_deg", "p_value"):
        meta[f"evidence_{key}"] = math.nan if ev.get(key) is None else float(ev[key])
    body = mat5_stream(header, n_rows, _export_chunks(live, trial_id, step, nx), meta)
    return StreamingResponse(live.exports.stream(body), media_type="application/x-matlab-data", headers={
        "Content-Disposition": f'attachment; filename="trial-{trial_id}.mat"'})


def _verdict_json(live: LiveService, trial_id: int) -> str:
    """``"seeker":...,"evidence":{...},`` for the JSON export header (the trial's verdict)."""
    import json

    pub = live.get_trial(trial_id)
    return f'"seeker":{json.dumps(pub.seeker)},"evidence":{json.dumps(pub.evidence, allow_nan=False, default=str)},'


def _exercise_json(live: LiveService, trial_id: int) -> str:
    """``"exercise":{...},"mode":...,"probe":{...},`` for the JSON export header."""
    import json

    pub = live.get_trial(trial_id)
    return (f'"exercise":{json.dumps(pub.exercise, allow_nan=False, default=str)},"mode":{json.dumps(pub.mode)},'
            f'"probe":{json.dumps(pub.probe, allow_nan=False, default=str)},')


def _num(x: float) -> str:
    return repr(float(x)) if math.isfinite(x) else "null"
