"""Where protocol runs keep their state: the database (the server) or memory (the CLI).

:class:`DbRunStore` is the database work of the engine (:mod:`backend.protocols.engine`) on the
``protocol_runs``, ``protocol_steps``, ``calibration_captures`` and ``calibrations`` tables
(:mod:`backend.db.study_models`), with an audit entry for each thing a person would ask about
later; :func:`mark_interrupted_runs` closes runs a stopped server left active.
:class:`MemoryRunStore` keeps the same records in lists for a headless run.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

from sqlalchemy import select, update
from sqlalchemy.orm import Session

from backend.db.models import AuditEvent, Calibration, utcnow
from backend.db.session import Database
from backend.db.study_models import CalibrationCapture, ProtocolRun, ProtocolStep
from backend.protocols.engine import PlannedStep, RunContext, jsonable


def audit(s: Session, actor: Any, action: str, target: str | None = None,
          details: dict[str, Any] | None = None, ip: str | None = None) -> None:
    """Append an audit event (committed with the caller's transaction). ``actor``: a principal
    (``user_id`` and ``username``), a name such as ``"protocol"``, or None."""
    if actor is None or isinstance(actor, str):
        user_id, username = None, actor
    else:
        user_id, username = getattr(actor, "user_id", None), getattr(actor, "username", None)
    s.add(AuditEvent(user_id=user_id, username=username, action=action, target=target,
                     details=details or {}, ip=ip))


def _user_id(who: Any) -> int | None:
    return getattr(who, "user_id", None)


class DbRunStore:
    """The engine's records in the database (one instance serves every run)."""

    def __init__(self, db: Database) -> None:
        self.db = db

    def create_run(self, who: Any, protocol_name: str, text: str, source: str, subject_id: int,
                   session_id: int, objective_units: str, steps: Sequence[PlannedStep],
                   s: Session) -> int:
        """A ``running`` run with its ``pending`` steps, in the caller's transaction ``s``."""
        run = ProtocolRun(protocol_name=protocol_name, protocol_yaml=text, source=source,
                          subject_id=subject_id, session_id=session_id, status="running",
                          current_step=0, objective_units=objective_units,
                          created_by=_user_id(who))
        s.add(run)
        s.flush()
        for i, st in enumerate(steps):
            s.add(ProtocolStep(run_id=run.id, step_index=i, kind=st.kind, label=st.label,
                               spec=jsonable(st.spec), status="pending"))
        return int(run.id)

    @staticmethod
    def _run(s: Session, run_id: int) -> ProtocolRun:
        run = s.get(ProtocolRun, run_id)
        assert run is not None
        return run

    @staticmethod
    def _step(s: Session, run_id: int, index: int) -> ProtocolStep:
        step = s.scalar(select(ProtocolStep).where(ProtocolStep.run_id == run_id,
                                                   ProtocolStep.step_index == index))
        assert step is not None
        return step

    # -- the engine's calls
    def run_status(self, run_id: int) -> str:
        with self.db.sessionmaker() as s:
            return str(self._run(s, run_id).status)

    def step_started(self, run_id: int, index: int, trial_id: int | None) -> None:
        with self.db.session() as s:
            step = self._step(s, run_id, index)
            step.status = "running"
            step.started_at = utcnow()
            step.trial_id = trial_id
            self._run(s, run_id).current_step = index

    def step_ended(self, run_id: int, index: int, status: str, result: dict[str, Any],
                   trial_id: int | None, n_steps: int) -> None:
        with self.db.session() as s:
            step = self._step(s, run_id, index)
            step.status = status
            step.ended_at = utcnow()
            step.result = result
            if trial_id is not None:
                step.trial_id = trial_id
            self._run(s, run_id).current_step = index + 1 if index + 1 < n_steps else None

    def auto_pause(self, run_id: int, reason: str) -> None:
        with self.db.session() as s:
            run = self._run(s, run_id)
            if run.status == "running":
                run.status = "paused"
                run.pause_reason = reason
                audit(s, "protocol", "protocol_run.paused", f"protocol_run:{run.id}", {"reason": reason})

    def complete(self, run_id: int, n_steps: int) -> None:
        with self.db.session() as s:
            run = self._run(s, run_id)
            run.status = "completed"
            run.current_step = None
            run.ended_at = utcnow()
            audit(s, "protocol", "protocol_run.completed", f"protocol_run:{run.id}", {"steps": n_steps})

    def abort(self, run_id: int, error: str, index: int, step_result: dict[str, Any] | None,
              trial_id: int | None, who: Any) -> None:
        with self.db.session() as s:
            run = self._run(s, run_id)
            if step_result is not None:
                step = self._step(s, run_id, index)
                step.status = "aborted"
                step.ended_at = utcnow()
                step.result = step_result
                if trial_id is not None:
                    step.trial_id = trial_id
            s.execute(update(ProtocolStep).where(ProtocolStep.run_id == run.id,
                                                 ProtocolStep.status == "pending")
                      .values(status="skipped"))
            run.status = "aborted"
            run.error = error
            run.current_step = None
            run.ended_at = utcnow()
            audit(s, who or "protocol", "protocol_run.aborted" if who is None else "protocol_run.abort",
                  f"protocol_run:{run.id}", {"error": error, "step": index})

    def interrupt(self, run_id: int, reason: str) -> None:
        mark_interrupted_runs(self.db, [run_id], reason)

    def capture_open(self, ctx: RunContext, params: dict[str, Any]) -> int:
        with self.db.session() as s:
            cap = CalibrationCapture(session_id=ctx.session_id, run_id=ctx.run_id, status="running",
                                     params=params, result={}, created_by=_user_id(ctx.who))
            s.add(cap)
            s.flush()
            return int(cap.id)

    def capture_finish(self, ctx: RunContext, capture_id: int, result: dict[str, Any],
                       rest: dict[str, float] | None, errors: list[str], notes: str) -> int | None:
        cal_id: int | None = None
        with self.db.session() as s:
            cap = s.get(CalibrationCapture, capture_id)
            assert cap is not None
            complete = not errors
            if complete:
                assert rest is not None and result["mvc_v"] is not None
                cal = Calibration(session_id=cap.session_id, rest_v=rest, mvc_v=dict(result["mvc_v"]),
                                  notes=notes, created_by=_user_id(ctx.who))
                s.add(cal)
                s.flush()
                cap.calibration_id = cal.id
                cal_id = int(cal.id)
            cap.status = "completed" if complete else "incomplete"
            cap.error = None if complete else "; ".join(errors)
            cap.result = jsonable({**result, **({"calibration_id": cal_id} if cal_id else {})})
            cap.ended_at = utcnow()
            audit(s, "protocol", "calibration.captured", f"session:{cap.session_id}",
                  {"capture_id": cap.id, "status": cap.status, "run_id": ctx.run_id})
        return cal_id

    def capture_close(self, capture_id: int, status: str, error: str) -> None:
        with self.db.session() as s:
            cap = s.get(CalibrationCapture, capture_id)
            if cap is not None and cap.status == "running":
                cap.status = status
                cap.error = error
                cap.ended_at = utcnow()


def mark_interrupted_runs(db: Database, run_ids: Sequence[int] | None = None,
                          reason: str = "the server stopped while the run was active") -> list[int]:
    """Runs left ``running``/``paused`` (all, or ``run_ids``) become ``interrupted``; their
    running step too; finished steps are kept as they are, steps not started stay ``pending``.
    Running calibration captures become ``interrupted``. Returns the run ids."""
    with db.session() as s:
        stmt = select(ProtocolRun.id).where(ProtocolRun.status.in_(("running", "paused")))
        if run_ids is not None:
            stmt = stmt.where(ProtocolRun.id.in_(list(run_ids)))
        ids = list(s.scalars(stmt))
        if not ids:
            return []
        now = utcnow()
        s.execute(update(ProtocolStep).where(ProtocolStep.run_id.in_(ids),
                                             ProtocolStep.status == "running")
                  .values(status="interrupted", ended_at=now))
        s.execute(update(CalibrationCapture).where(CalibrationCapture.run_id.in_(ids),
                                                   CalibrationCapture.status == "running")
                  .values(status="interrupted", ended_at=now, error=reason))
        s.execute(update(ProtocolRun).where(ProtocolRun.id.in_(ids))
                  .values(status="interrupted", error=reason, ended_at=now))
        audit(s, "server", "protocol_run.interrupted", None, {"run_ids": ids, "reason": reason})
    return ids


@dataclass
class MemoryRunStore:
    """The same records in memory, for a run without a database (``myoseek protocol run``)."""

    steps: list[PlannedStep]
    status: str = "running"
    error: str | None = None
    pause_reason: str | None = None
    records: list[dict[str, Any]] = field(default_factory=list)
    captures: list[dict[str, Any]] = field(default_factory=list)
    calibrations: list[dict[str, Any]] = field(default_factory=list)

    def __post_init__(self) -> None:
        self.records = [{"index": i, "kind": st.kind, "label": st.label, "spec": st.spec,
                         "status": "pending", "result": None, "trial_id": None}
                        for i, st in enumerate(self.steps)]

    def run_status(self, run_id: int) -> str:
        return self.status

    def step_started(self, run_id: int, index: int, trial_id: int | None) -> None:
        self.records[index].update(status="running", trial_id=trial_id)

    def step_ended(self, run_id: int, index: int, status: str, result: dict[str, Any],
                   trial_id: int | None, n_steps: int) -> None:
        rec = self.records[index]
        rec.update(status=status, result=result)
        if trial_id is not None:
            rec["trial_id"] = trial_id

    def auto_pause(self, run_id: int, reason: str) -> None:
        if self.status == "running":
            self.status = "paused"
            self.pause_reason = reason

    def complete(self, run_id: int, n_steps: int) -> None:
        self.status = "completed"

    def abort(self, run_id: int, error: str, index: int, step_result: dict[str, Any] | None,
              trial_id: int | None, who: Any) -> None:
        if step_result is not None:
            self.records[index].update(status="aborted", result=step_result)
            if trial_id is not None:
                self.records[index]["trial_id"] = trial_id
        for rec in self.records:
            if rec["status"] == "pending":
                rec["status"] = "skipped"
        self.status = "aborted"
        self.error = error

    def interrupt(self, run_id: int, reason: str) -> None:
        for rec in self.records:
            if rec["status"] == "running":
                rec["status"] = "interrupted"
        self.status = "interrupted"
        self.error = reason

    def capture_open(self, ctx: RunContext, params: dict[str, Any]) -> int:
        self.captures.append({"id": len(self.captures) + 1, "status": "running", "params": params,
                              "result": {}, "error": None, "calibration_id": None})
        return len(self.captures)

    def capture_finish(self, ctx: RunContext, capture_id: int, result: dict[str, Any],
                       rest: dict[str, float] | None, errors: list[str], notes: str) -> int | None:
        cap = self.captures[capture_id - 1]
        cal_id: int | None = None
        if not errors:
            assert rest is not None and result["mvc_v"] is not None
            self.calibrations.append({"id": len(self.calibrations) + 1, "rest_v": dict(rest),
                                      "mvc_v": dict(result["mvc_v"]), "notes": notes})
            cal_id = len(self.calibrations)
        cap.update(status="incomplete" if errors else "completed", result=jsonable(result),
                   error="; ".join(errors) or None, calibration_id=cal_id)
        return cal_id

    def capture_close(self, capture_id: int, status: str, error: str) -> None:
        cap = self.captures[capture_id - 1]
        if cap["status"] == "running":
            cap.update(status=status, error=error)
