"""Protocol runs on the server: the run manager behind ``/api/protocol-runs``.

A run executes a protocol file on the server's rig, for one session, one run at a time, with the
protocol engine (:mod:`backend.protocols.engine`, where the steps are described). It lives in the
server process — the app's lifespan polls the active run every :data:`POLL_INTERVAL_S` — so it
survives any browser closing. Its state is in the database (:class:`~backend.protocols.store.DbRunStore`);
the in-memory part is only the running step's bookkeeping. :class:`LivePort` is the engine's port
to the RT process through :class:`~backend.api.live.LiveService`: a trial step goes through
:meth:`LiveService.start_trial`, the code path of ``POST /api/trials`` (stored like any trial,
linked to the run and step: the trial's ``config`` gets ``protocol_run_id``,
``protocol_step_index`` and ``objective_units``).

Control: ``pause`` / ``resume`` / ``abort`` (see the engine). On server start, runs left running
or paused become ``interrupted`` with their finished steps kept
(:func:`~backend.protocols.store.mark_interrupted_runs`); a server stopping cleanly does the same.
An "mvc" run needs a session calibration or a calibration step: without one it is refused with
422 naming ``objective_units``.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import threading
from collections.abc import Sequence
from typing import Any

import numpy as np
import yaml
from pydantic import ValidationError
from sqlalchemy import func, select
from sqlalchemy.orm import Session

from backend.api.auth import Principal
from backend.api.live import (
    ApiError,
    Conflict,
    FieldError,
    LiveService,
    NotFound,
    Unavailable,
    add_audit,
)
from backend.api.protocol_schemas import (
    CalibrationCaptureCreate,
    CapturePublic,
    ProtocolRunCreate,
    ProtocolRunPublic,
    ProtocolRunSummary,
    RunProgress,
    RunTrialPublic,
    SessionCalibrationPublic,
    StepPublic,
)
from backend.api.schemas import TrialCreate
from backend.db.models import Calibration, Subject, TrainingSession, Trial
from backend.db.session import Database
from backend.db.study_models import (
    RUN_FINAL_STATUSES,
    CalibrationCapture,
    ProtocolRun,
    ProtocolStep,
)
from backend.protocols.engine import (
    PlannedStep,
    RunAbort,
    RunContext,
    RunEngine,
    RunPause,
    StepWait,
    plan_steps,
    trial_summary,
)
from backend.protocols.schema import (
    Protocol,
    ProtocolError,
    list_protocols,
    load_protocol,
    load_yaml,
    parse_protocol,
)
from backend.protocols.store import DbRunStore, mark_interrupted_runs
from core.telemetry import DEFAULT_LAYOUT

log = logging.getLogger(__name__)

#: How often the manager's task looks at the active run (wall seconds).
POLL_INTERVAL_S = 0.1


# ------------------------------------------------------------------------------------ errors
class InvalidInput(FieldError):
    """422 for a request field, with its full location under the body (``loc``), e.g.
    ``("protocol_yaml", "steps[2].set.weights")``; every problem found is reported at once."""

    def __init__(self, message: str, loc: Sequence[str],
                 more: Sequence[tuple[Sequence[str], str]] = ()) -> None:
        super().__init__(message, ".".join(loc))
        self.loc = tuple(loc)
        #: every problem found, the first being (loc, message)
        self.problems: list[tuple[tuple[str, ...], str]] = [(self.loc, message)] + [
            (tuple(lc), m) for lc, m in more]


# ------------------------------------------------------------------------------------ the live port
class LivePort:
    """The engine's :class:`~backend.protocols.engine.LoopPort` over the server's RT process."""

    def __init__(self, live: LiveService) -> None:
        self.live = live
        self.layout = getattr(live, "layout", DEFAULT_LAYOUT)  # the ring rows' layout

    @property
    def alive(self) -> bool:
        return bool(self.live.rt.alive)

    @property
    def simulated(self) -> bool:
        return bool(self.live.snapshot().simulated)

    def send(self, cmd: dict[str, Any]) -> dict[str, Any]:
        return self.live.rt.send(cmd)

    def status(self) -> dict[str, Any] | None:
        ack = self.live.rt.send({"type": "status"}, timeout_s=1.0)
        st = ack.get("status") if ack.get("ok") else None
        return st if isinstance(st, dict) else None

    def cursor(self) -> int:
        return int(self.live.rt.client.write_count)

    def rows_since(self, cursor: int) -> tuple[np.ndarray, int, int]:
        rows, cur, lost = self.live.rt.client.read_new(cursor)
        return np.asarray(rows), int(cur), int(lost)

    def start_trial(self, spec: dict[str, Any], ctx: RunContext, step_index: int) -> int:
        body = trial_create(spec, ctx.subject_id, ctx.session_id, ctx.objective_units)
        try:
            pub = self.live.start_trial(ctx.who, body)
        except Unavailable as exc:
            raise RunAbort(exc.message) from None
        except Conflict as exc:
            if "e-stop" in exc.message:
                raise RunPause(f"e-stop latched; reset it, then resume ({exc.message})") from None
            raise StepWait(exc.message) from None
        with self.live.db.session() as s:
            trial = s.get(Trial, pub.id)
            if trial is not None:
                trial.config = {**(trial.config or {}), "protocol_run_id": ctx.run_id,
                                "protocol_step_index": step_index,
                                "objective_units": ctx.objective_units,
                                "set": spec.get("set"), "set_trial": spec.get("trial")}
        return int(pub.id)

    def trial_outcome(self, trial_id: int) -> tuple[str, dict[str, Any]]:
        with self.live.db.sessionmaker() as s:
            t = s.get(Trial, trial_id)
            if t is None:
                return "failed", {"trial_id": trial_id, "error": "the trial row is gone"}
            cfg = t.config or {}
            return t.status, trial_summary(
                t.id, t.status, [float(x) for x in t.weights], t.solution_deg, t.convergence_time_s,
                bool(t.converged), t.rms_tracking_error_cm, t.mean_J, t.duration_s,
                t.final_theta_deg, t.fault, seeker=cfg.get("seeker"),
                evidence=cfg.get("evidence"), probe_result=cfg.get("probe_result"))

    def stop_trial(self, trial_id: int, who: Any) -> None:
        with contextlib.suppress(ApiError):
            self.live.stop_trial(who, trial_id)


# ------------------------------------------------------------------------------------ validation
def trial_create(spec: dict[str, Any], subject_id: int | None, session_id: int | None,
                 objective_units: str = "volts") -> TrialCreate:
    """The ``POST /api/trials`` body of a trial step (raises pydantic ``ValidationError``)."""
    from backend.control.settings import trial_body

    return TrialCreate.model_validate(trial_body(spec, subject_id=subject_id, session_id=session_id,
                                                 objective_units=objective_units))


def _check_trials_fit_the_api(steps: list[PlannedStep], root: str) -> None:
    """Every trial must pass ``POST /api/trials`` validation (the same settings model as the
    protocol schema, plus what only a trial body can check: seeker and exercise together, the
    ESC rules at the trial's revolution period); the error names the protocol field."""
    found: dict[tuple[str, ...], str] = {}  # a set's trials share their settings: once per field
    for st in steps:
        if st.kind != "trial":
            continue
        try:
            trial_create(st.spec, None, None)
        except ValidationError as exc:
            for err in exc.errors():
                loc = [str(p) for p in err.get("loc", ())]
                fld = ".".join(loc) if loc else "esc"
                key = (root, f"steps[{st.spec['protocol_step']}].set.{fld}")
                found.setdefault(key, f"{err.get('msg')} (trial {st.spec['trial']} of "
                                      f"{st.spec['set']}; accepted by POST /api/trials)")
    if found:
        (loc0, msg0), *more = found.items()
        raise InvalidInput(msg0, loc0, more)


def parse_uploaded_protocol(text: str) -> Protocol:
    """Validate an uploaded YAML document exactly like the CLI (``parse_protocol``);
    :class:`InvalidInput` at ``("protocol_yaml", <field path>)``."""
    try:
        data = load_yaml(text)
    except ProtocolError as exc:
        raise InvalidInput(str(exc), ("protocol_yaml",)) from None
    try:
        return parse_protocol(data, "protocol_yaml")
    except ProtocolError as exc:
        problems = [(("protocol_yaml", p) if p else ("protocol_yaml",), m) for p, m in exc.errors]
        (loc, msg), *more = problems
        raise InvalidInput(msg, loc, more) from None


def resolve_protocol(body: ProtocolRunCreate) -> tuple[Protocol, str, str]:
    """(protocol, its YAML text, source) of a create request."""
    if (body.protocol is None) == (body.protocol_yaml is None):
        raise InvalidInput("give exactly one of 'protocol' (a built-in name) or 'protocol_yaml'",
                           ("protocol",))
    if body.protocol is not None:
        name = body.protocol.strip()
        known = list_protocols()
        if name not in known:
            raise InvalidInput(f"no built-in protocol {name!r}; accepted: {', '.join(known) or 'none'}",
                               ("protocol",))
        from backend.protocols.schema import PROTOCOL_DIR

        text = (PROTOCOL_DIR / f"{name}.yaml").read_text()
        try:
            proto = load_protocol(name)
        except ProtocolError as exc:  # a broken built-in file is a server error, not the caller's
            raise ApiError(f"built-in protocol {name!r} is invalid: {exc}") from None
        return proto, text, "builtin"
    assert body.protocol_yaml is not None
    return parse_uploaded_protocol(body.protocol_yaml), body.protocol_yaml, "upload"


# ------------------------------------------------------------------------------------ the manager
class ProtocolRunManager:
    """Creates, controls and advances protocol runs (one active at a time). Thread-safe: REST
    handlers call it from the threadpool, :meth:`run` polls from a worker thread."""

    def __init__(self, live: LiveService) -> None:
        self.live = live
        self._lock = threading.RLock()
        self._engine: RunEngine | None = None
        self.store = DbRunStore(live.db)

    @property
    def db(self) -> Database:
        return self.live.db

    # -- lifecycle
    def mark_interrupted(self) -> list[int]:
        """Startup hook: see :func:`mark_interrupted_runs`."""
        return mark_interrupted_runs(self.db)

    async def run(self, interval_s: float = POLL_INTERVAL_S) -> None:
        """Poll the active run forever (the server's background task)."""
        while True:
            try:
                await asyncio.to_thread(self.poll_once)
            except Exception:
                log.exception("protocol runs: poll failed")
            await asyncio.sleep(interval_s)

    def poll_once(self) -> None:
        with self._lock:
            eng = self._engine
            if eng is None:
                return
            try:
                eng.poll()
            except Exception as exc:
                log.exception("protocol run %d failed", eng.ctx.run_id)
                eng.abort_run(f"internal error: {type(exc).__name__}: {exc}", None)
            if eng.done:
                self._engine = None

    def shutdown(self) -> None:
        with self._lock:
            if self._engine is not None:
                self._engine.interrupt()
                self._engine = None

    @property
    def active_run_id(self) -> int | None:
        with self._lock:
            return None if self._engine is None else self._engine.ctx.run_id

    # -- create
    def _resolve_session(self, s: Session, who: Principal, subject_id: int | None,
                         session_id: int | None, ip: str | None) -> tuple[int, int]:
        if session_id is not None:
            sess = s.get(TrainingSession, session_id)
            if sess is None:
                raise InvalidInput(f"no session with id {session_id}", ("session_id",))
            if subject_id is not None and sess.subject_id != subject_id:
                raise InvalidInput(
                    f"session {sess.id} belongs to subject {sess.subject_id}, not {subject_id}",
                    ("session_id",))
            return sess.subject_id, sess.id
        if subject_id is None:
            raise InvalidInput("give subject_id (a session is created) or session_id: a run's "
                               "trials and calibration belong to a session", ("subject_id",))
        if s.get(Subject, subject_id) is None:
            raise InvalidInput(f"no subject with id {subject_id}", ("subject_id",))
        sess = TrainingSession(subject_id=subject_id, started_by=who.user_id,
                               notes="created for a protocol run")
        s.add(sess)
        s.flush()
        add_audit(s, who, "session.create", f"session:{sess.id}", {"subject_id": subject_id,
                                                                   "for": "protocol_run"}, ip)
        return subject_id, sess.id

    def _check_rig_free(self) -> None:
        if self._engine is not None:
            raise Conflict(f"protocol run {self._engine.ctx.run_id} is active; abort it or wait")
        if not self.live.rt.alive:
            raise Unavailable("the real-time process is not running")
        snap = self.live.snapshot()
        if snap.estop:
            raise Conflict(f"e-stop latched ({snap.estop_reason or 'no reason'}); reset it first")
        with self.db.sessionmaker() as s:
            running = s.scalar(select(Trial.id).where(Trial.status == "running"))
        if running is not None:
            raise Conflict(f"trial {running} is running; stop it first")

    def _start(self, who: Principal, protocol: Protocol, text: str, source: str,
               subject_id: int | None, session_id: int | None, objective_units: str,
               ip: str | None, action: str = "protocol_run.start") -> int:
        steps = plan_steps(protocol)
        with self._lock:
            self._check_rig_free()
            with self.db.session() as s:
                subj, sess = self._resolve_session(s, who, subject_id, session_id, ip)
                run_id = self.store.create_run(who, protocol.name, text, source, subj, sess,
                                               objective_units, steps, s)
                add_audit(s, who, action, f"protocol_run:{run_id}",
                          {"protocol": protocol.name, "source": source, "steps": len(steps),
                           "subject_id": subj, "session_id": sess,
                           "objective_units": objective_units}, ip)
            ctx = RunContext(LivePort(self.live), self.store, run_id, who, subj, sess, objective_units)
            self._engine = RunEngine(ctx, steps)
        return run_id

    def validate_upload(self, text: str) -> dict[str, Any]:
        """Check an uploaded protocol as :meth:`create_run` would (schema and every trial's
        configuration) without starting anything; the plan on success, :class:`InvalidInput`
        naming the field otherwise."""
        protocol = parse_uploaded_protocol(text)
        steps = plan_steps(protocol)
        _check_trials_fit_the_api(steps, "protocol_yaml")
        return {"name": protocol.name, "description": protocol.description.strip(),
                "has_calibration": any(st.calibration is not None for st in protocol.steps),
                "steps": [{"index": i, "kind": st.kind, "label": st.label, "spec": st.spec}
                          for i, st in enumerate(steps)]}

    def create_run(self, who: Principal, body: ProtocolRunCreate, ip: str | None = None) -> ProtocolRunPublic:
        """Validate and start a run (module docstring). 422 names the bad field; 409 while
        another run or a trial is active or the e-stop is latched."""
        protocol, text, source = resolve_protocol(body)
        root = "protocol_yaml" if source == "upload" else "protocol"
        _check_trials_fit_the_api(plan_steps(protocol), root)
        if body.objective_units == "mvc" and not any(st.calibration is not None for st in protocol.steps):
            has_cal = False
            if body.session_id is not None:
                with self.db.sessionmaker() as s:
                    has_cal = session_calibration(s, body.session_id).rest_v is not None
            if not has_cal:
                raise InvalidInput(
                    "'mvc' needs a calibration: the protocol has no calibration step and the "
                    "session has no calibration; add a calibration step or use 'volts'",
                    ("objective_units",))
        run_id = self._start(who, protocol, text, source, body.subject_id, body.session_id,
                             body.objective_units, ip)
        self.poll_once()
        return self.get_run(run_id)

    def create_capture(self, who: Principal, session_id: int, body: CalibrationCaptureCreate,
                       ip: str | None = None) -> SessionCalibrationPublic:
        """A calibration capture on its own: a one-step run of source ``calibration``."""
        with self.db.sessionmaker() as s:
            if s.get(TrainingSession, session_id) is None:
                raise NotFound(f"no session with id {session_id}")
        doc = {"name": "calibration", "description": "calibration capture",
               "steps": [{"calibration": body.model_dump()}]}
        protocol = parse_protocol(doc)
        self._start(who, protocol, yaml.safe_dump(doc, sort_keys=False), "calibration", None,
                    session_id, "volts", ip, action="calibration.capture")
        self.poll_once()
        return self.session_calibration(session_id)

    # -- control
    def _get_run_row(self, s: Session, run_id: int) -> ProtocolRun:
        run = s.get(ProtocolRun, run_id)
        if run is None:
            raise NotFound(f"no protocol run with id {run_id}")
        return run

    def pause(self, who: Principal, run_id: int, ip: str | None = None) -> ProtocolRunPublic:
        with self._lock, self.db.session() as s:
            run = self._get_run_row(s, run_id)
            if run.status != "running":
                raise Conflict(f"protocol run {run_id} is {run.status}; only a running run pauses")
            run.status = "paused"
            run.pause_reason = f"paused by {who.username}"
            add_audit(s, who, "protocol_run.pause", f"protocol_run:{run_id}",
                      {"step": run.current_step}, ip)
        return self.get_run(run_id)

    def resume(self, who: Principal, run_id: int, ip: str | None = None) -> ProtocolRunPublic:
        with self._lock:
            with self.db.session() as s:
                run = self._get_run_row(s, run_id)
                if run.status != "paused":
                    raise Conflict(f"protocol run {run_id} is {run.status}; only a paused run resumes")
                if self._engine is None or self._engine.ctx.run_id != run_id:
                    raise Conflict(f"protocol run {run_id} is not active on this server")
                run.status = "running"
                run.pause_reason = None
                add_audit(s, who, "protocol_run.resume", f"protocol_run:{run_id}",
                          {"step": run.current_step}, ip)
            self._engine.waiting = None
        self.poll_once()
        return self.get_run(run_id)

    def abort(self, who: Principal, run_id: int, ip: str | None = None) -> ProtocolRunPublic:
        with self._lock:
            with self.db.sessionmaker() as s:
                run = self._get_run_row(s, run_id)
                status = run.status
            if status in RUN_FINAL_STATUSES:
                raise Conflict(f"protocol run {run_id} is already {status}")
            eng = self._engine
            if eng is not None and eng.ctx.run_id == run_id:
                eng.abort_run(f"aborted by {who.username}", who)
                self._engine = None
            else:  # a run row without an engine (cannot normally happen): close it
                mark_interrupted_runs(self.db, [run_id], f"aborted by {who.username}")
                with self.db.session() as s:
                    add_audit(s, who, "protocol_run.abort", f"protocol_run:{run_id}", {}, ip)
        return self.get_run(run_id)

    # -- reading
    def _progress(self, run_id: int) -> RunProgress | None:
        eng = self._engine
        if eng is None or eng.ctx.run_id != run_id:
            return None
        p = eng.progress()
        return RunProgress(step=p.step, phase=p.phase, remaining_s=p.remaining_s, waiting=p.waiting)

    def _summary(self, s: Session, run: ProtocolRun) -> ProtocolRunSummary:
        n = s.scalar(select(func.count()).select_from(ProtocolStep).where(ProtocolStep.run_id == run.id)) or 0
        return ProtocolRunSummary(
            id=run.id, status=run.status, protocol=run.protocol_name, source=run.source,
            subject_id=run.subject_id, session_id=run.session_id,
            objective_units=run.objective_units, current_step=run.current_step, n_steps=n,
            pause_reason=run.pause_reason, error=run.error, created_by=run.created_by,
            created_at=run.created_at, ended_at=run.ended_at)

    def get_run(self, run_id: int) -> ProtocolRunPublic:
        with self.db.sessionmaker() as s:
            run = self._get_run_row(s, run_id)
            steps = list(s.scalars(select(ProtocolStep).where(ProtocolStep.run_id == run_id)
                                   .order_by(ProtocolStep.step_index)))
            trial_ids = [st.trial_id for st in steps if st.trial_id is not None]
            trials = {t.id: t for t in s.scalars(select(Trial).where(Trial.id.in_(trial_ids)))} if trial_ids else {}
            rows: list[RunTrialPublic] = []
            for st in steps:
                if st.kind != "trial":
                    continue
                t = trials.get(st.trial_id) if st.trial_id is not None else None
                rows.append(RunTrialPublic(
                    step=st.step_index, set=st.spec.get("set"), trial=int(st.spec.get("trial", 0)),
                    weights=[float(x) for x in (t.weights if t is not None and t.weights else st.spec["weights"])],
                    trial_id=st.trial_id, status=None if t is None else t.status,
                    solution_deg=None if t is None else t.solution_deg,
                    convergence_time_s=None if t is None else t.convergence_time_s,
                    converged=bool(t.converged) if t is not None else False,
                    rms_tracking_error_cm=None if t is None else t.rms_tracking_error_cm,
                    mean_J=None if t is None else t.mean_J,
                    duration_s=None if t is None else t.duration_s))
            summary = self._summary(s, run)
            return ProtocolRunPublic(
                **summary.model_dump(), protocol_yaml=run.protocol_yaml,
                steps=[StepPublic(index=st.step_index, kind=st.kind, label=st.label, status=st.status,
                                  spec=st.spec, started_at=st.started_at, ended_at=st.ended_at,
                                  result=st.result, trial_id=st.trial_id) for st in steps],
                trials=rows, progress=self._progress(run_id))

    def list_runs(self, status: str | None = None, session_id: int | None = None,
                  subject_id: int | None = None, limit: int = 50, offset: int = 0
                  ) -> tuple[list[ProtocolRunSummary], int]:
        with self.db.sessionmaker() as s:
            stmt = select(ProtocolRun)
            if status is not None:
                stmt = stmt.where(ProtocolRun.status == status)
            if session_id is not None:
                stmt = stmt.where(ProtocolRun.session_id == session_id)
            if subject_id is not None:
                stmt = stmt.where(ProtocolRun.subject_id == subject_id)
            total = s.scalar(select(func.count()).select_from(stmt.subquery())) or 0
            runs = list(s.scalars(stmt.order_by(ProtocolRun.id.desc()).limit(limit).offset(offset)))
            return [self._summary(s, r) for r in runs], int(total)

    def session_calibration(self, session_id: int) -> SessionCalibrationPublic:
        with self.db.sessionmaker() as s:
            if s.get(TrainingSession, session_id) is None:
                raise NotFound(f"no session with id {session_id}")
            return session_calibration(s, session_id)


def session_calibration(s: Session, session_id: int) -> SessionCalibrationPublic:
    """The latest complete calibration of a session and its latest capture."""
    cal = s.scalar(select(Calibration).where(Calibration.session_id == session_id)
                   .order_by(Calibration.id.desc()))
    cap = s.scalar(select(CalibrationCapture).where(CalibrationCapture.session_id == session_id)
                   .order_by(CalibrationCapture.id.desc()))
    return SessionCalibrationPublic(
        session_id=session_id,
        rest_v=None if cal is None else {k: float(v) for k, v in cal.rest_v.items()},
        mvc_v=None if cal is None else {k: float(v) for k, v in cal.mvc_v.items()},
        calibration_id=None if cal is None else cal.id,
        calibrated_at=None if cal is None else cal.created_at,
        capture=None if cap is None else CapturePublic(
            id=cap.id, run_id=cap.run_id, status=cap.status, params=cap.params, result=cap.result,
            error=cap.error, calibration_id=cap.calibration_id, started_at=cap.started_at,
            ended_at=cap.ended_at),
        objective_units=["volts", "mvc"] if cal is not None else ["volts"],
    )


