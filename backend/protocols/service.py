"""Protocol runs on the server: the run manager behind ``/api/protocol-runs``.

A run executes a protocol file (:mod:`backend.protocols.schema`) on the server's rig, for one
session, one run at a time. It lives in the server process — an asyncio task polls the active
run every ``poll_interval_s`` — so it survives any browser closing. Its state is in the
database (``protocol_runs``, ``protocol_steps``, ``calibration_captures``,
:mod:`backend.db.study_models`); the in-memory part is only the running step's bookkeeping.

The plan
--------
The protocol is expanded into steps (:func:`plan_steps`): ``warmup``, ``calibration``, ``rest``
and one ``trial`` step per trial of every ``set`` (a set's ``rest_between_trials_s`` > 0 adds a
``rest`` step between its trials).

- **warmup**: a fixed-orientation run of the tick (``mode: "fixed"``, ``stop_on_convergence``
  false) for ``duration_s`` with the step's message on the subject display. It is sent to the RT
  process directly with trial id :data:`WARMUP_TRIAL_ID` (-1): it is no ESC trial, so it is not
  stored as one (the recorder keeps rows of ids > 0 only); its result (tracking error, mean
  activations) is computed from the telemetry ring.
- **calibration**: see :class:`_CalibrationRunner` — "Relax" for ``rest_s`` (rest baseline = mean
  envelope), then per muscle ``repetitions`` × "Push: <muscle> — maximal effort" for
  ``contraction_s`` with a counted-down rest of ``rest_between_s`` between them; MVC = the
  largest ``window_s`` moving average of the envelope over that muscle's efforts
  (:func:`backend.control.emg.mvc_from_envelope`). A complete capture writes the session's
  ``calibrations`` row.
- **rest**: a countdown on the subject display (``{"type": "display", "message": "Rest 0:45"}``),
  updated every second of rig time.
- **trial**: through :meth:`backend.api.live.LiveService.start_trial`, the code path of
  ``POST /api/trials``: stored like any trial (chunks, events, audit), linked to the run and step
  (``protocol_steps.trial_id``; the trial's ``config`` gets ``protocol_run_id``,
  ``protocol_step_index`` and ``objective_units``).

All durations are rig time (the tick's loop clock, read with the ``status`` command): on the
simulated rig at ``--time-scale 10`` a 300 s rest takes 30 s of wall time.

Control
-------
``pause`` holds the run before the next step starts (a running step, trial or rest, continues to
its end; the display then shows "Paused"); ``resume`` goes on; ``abort`` stops a running trial
(status ``stopped``) or warm-up, marks the step ``aborted``, the steps not started ``skipped`` and
the run ``aborted``. A latched e-stop pauses the run before its next step (reset it, then
resume); a trial it aborted leaves its step ``failed``. When the RT process dies the run is
aborted. A trial started by hand (``POST /api/trials``) during a rest makes the next step wait
until it ends. On server start, runs left running or paused become ``interrupted`` with their
finished steps kept (:func:`mark_interrupted_runs`); a server stopping cleanly does the same.

Objective units
---------------
``objective_units`` is ``"volts"`` (the paper: J from envelopes in volts) or ``"mvc"``
(activations normalised with the session's calibration). With normalised activations the ESC
gain must be rescaled to keep the same adaptation speed: J_mvc ≈ (J_volts − Σ w_i·rest_i) / S
where S is the weighted mean MVC span, so the gradient shrinks by S and

    k_mvc = k_volts × S,    S = Σ_i w_i (mvc_v_i − rest_v_i) / Σ_i w_i   (volts)

(:func:`esc_gain_for_mvc`); the tick applies the normalisation for the trial only
(:func:`mvc_trial_payload` builds its ``start_trial`` config). An "mvc" trial needs a session
calibration: without one it is refused with 422 naming ``objective_units``.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import math
import threading
from collections.abc import AsyncIterator, Sequence
from contextlib import asynccontextmanager
from dataclasses import dataclass, field
from datetime import datetime
from typing import Any, Literal

import numpy as np
import yaml
from numpy.typing import ArrayLike
from pydantic import BaseModel, ConfigDict, Field, ValidationError, field_validator
from sqlalchemy import func, select, update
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
from backend.api.schemas import TrialCreate
from backend.control.emg import mvc_from_envelope, rest_from_envelope
from backend.db.models import Calibration, Subject, TrainingSession, Trial, utcnow
from backend.db.session import Database
from backend.db.study_models import (
    RUN_FINAL_STATUSES,
    CalibrationCapture,
    ProtocolRun,
    ProtocolStep,
)
from backend.protocols.schema import (
    CalibrationStep,
    Protocol,
    ProtocolError,
    list_protocols,
    load_protocol,
    load_yaml,
    parse_protocol,
)
from core.constants import EMG_RATE_HZ, MUSCLE_LABELS, MUSCLES
from core.telemetry import FIELDS, ROW_WIDTH

log = logging.getLogger(__name__)

#: Trial id of the warm-up's fixed-orientation run on the tick: negative, so the recorder (which
#: keeps rows of ids > 0) and the trial bookkeeping (ids are database keys) ignore it.
WARMUP_TRIAL_ID = -1
#: How often the manager's task looks at the active run (wall seconds).
POLL_INTERVAL_S = 0.1
#: The rig's command that drives the simulated subject (not in the tick yet, see the module doc).
SUBJECT_COMMAND = "subject"
NO_EFFORT_HOOK = (
    "MVC capture needs the subject to contract; simulated subject has no effort hook "
    "(the tick does not accept {'type': 'subject', 'action': 'effort'})"
)
MAX_PROTOCOL_YAML_CHARS = 200_000
#: A maximal effort must lift a muscle's envelope above this multiple of its rest level (sEMG at
#: rest is a few µV, at MVC hundreds): below it the electrode or the effort failed.
MIN_MVC_OVER_REST = 2.0

_T = FIELDS["t_s"].start
_TID = FIELDS["trial_id"].start
_ACT = FIELDS["act_v"]
_P = FIELDS["p_m"]
_PD = FIELDS["p_des_m"]


# ------------------------------------------------------------------------------------ errors
class InvalidInput(FieldError):
    """422 for a request field, with its full location under the body (``loc``), e.g.
    ``("protocol_yaml", "steps[2].set.weights")``."""

    def __init__(self, message: str, loc: Sequence[str],
                 more: Sequence[tuple[Sequence[str], str]] = ()) -> None:
        super().__init__(message, ".".join(loc))
        self.loc = tuple(loc)
        #: every problem found, the first being (loc, message): all are reported at once
        self.problems: list[tuple[tuple[str, ...], str]] = [(self.loc, message)] + [
            (tuple(lc), m) for lc, m in more]


# ------------------------------------------------------------------------------------ schemas
class ProtocolRunCreate(BaseModel):
    """Start a protocol: a built-in file by name (``protocol``) or an uploaded YAML document."""

    model_config = ConfigDict(extra="forbid")

    protocol: str | None = Field(default=None, description="built-in protocol name, e.g. paper-2021")
    protocol_yaml: str | None = Field(default=None, max_length=MAX_PROTOCOL_YAML_CHARS,
                                      description="a protocol document (YAML), validated like the CLI")
    subject_id: int | None = Field(default=None, description="the subject; a session is created for it")
    session_id: int | None = Field(default=None, description="an existing session (its subject is used)")
    objective_units: Literal["volts", "mvc"] = Field(
        default="volts", description="J from envelopes in volts (paper) or from %MVC activations")
    time_compression: Any = Field(default=None, description="not accepted (see the message)")

    @field_validator("time_compression")
    @classmethod
    def _no_time_compression(cls, v: Any) -> Any:
        if v is not None:
            raise ValueError(
                "not accepted: a protocol runs in rig time; on the simulated rig the server's "
                "--time-scale sets how fast that passes"
            )
        return v


class CalibrationCaptureCreate(CalibrationStep):
    """A calibration capture on its own (same fields and limits as a protocol's calibration step)."""


class StepPublic(BaseModel):
    index: int
    kind: str
    label: str
    status: str
    spec: dict[str, Any]
    started_at: datetime | None
    ended_at: datetime | None
    result: dict[str, Any] | None
    trial_id: int | None


class RunTrialPublic(BaseModel):
    step: int
    set: str | None
    trial: int
    weights: list[float]
    trial_id: int | None
    status: str | None
    solution_deg: float | None
    convergence_time_s: float | None
    converged: bool
    rms_tracking_error_cm: float | None
    mean_J: float | None
    duration_s: float | None


class RunProgress(BaseModel):
    step: int | None
    phase: str | None
    remaining_s: float | None
    waiting: str | None


class ProtocolRunSummary(BaseModel):
    id: int
    status: str
    protocol: str
    source: str
    subject_id: int | None
    session_id: int | None
    objective_units: str
    current_step: int | None
    n_steps: int
    pause_reason: str | None
    error: str | None
    created_by: int | None
    created_at: datetime
    ended_at: datetime | None


class ProtocolRunPublic(ProtocolRunSummary):
    protocol_yaml: str
    steps: list[StepPublic]
    trials: list[RunTrialPublic]
    progress: RunProgress | None


class CapturePublic(BaseModel):
    id: int
    run_id: int | None
    status: str
    params: dict[str, Any]
    result: dict[str, Any]
    error: str | None
    calibration_id: int | None
    started_at: datetime
    ended_at: datetime | None


class SessionCalibrationPublic(BaseModel):
    """What the console needs for %MVC: the latest complete calibration (V per muscle,
    %MVC = 100·(envelope − rest_v)/(mvc_v − rest_v)) and the latest capture's state."""

    session_id: int
    rest_v: dict[str, float] | None
    mvc_v: dict[str, float] | None
    calibration_id: int | None
    calibrated_at: datetime | None
    capture: CapturePublic | None
    objective_units: list[str]


# ------------------------------------------------------------------------------------ the plan
@dataclass
class PlannedStep:
    kind: str
    label: str
    spec: dict[str, Any]


def _fmt_countdown(remaining_s: float) -> str:
    s = max(0, math.ceil(remaining_s - 1e-9))
    return f"{s // 60}:{s % 60:02d}"


def plan_steps(protocol: Protocol) -> list[PlannedStep]:
    """The run's steps, in order (see the module docstring)."""
    out: list[PlannedStep] = []
    plan = protocol.trial_plan()
    probes = protocol.probe_plan()
    by_step: dict[int, list[dict[str, Any]]] = {}
    for item in plan:
        by_step.setdefault(int(item["step"]), []).append(item)
    for i, step in enumerate(protocol.steps):
        body = step.body
        if step.kind == "warmup":
            out.append(PlannedStep("warmup", body.message or "Warm-up", {
                "protocol_step": i, "duration_s": body.duration_s, "theta_deg": body.theta_deg,
                "message": body.message, "t_rev_s": protocol.defaults.t_rev_s}))
        elif step.kind == "calibration":
            out.append(PlannedStep("calibration", "Calibration", {
                "protocol_step": i, **body.model_dump(), "muscles": list(MUSCLES)}))
        elif step.kind == "rest":
            out.append(PlannedStep("rest", body.message or "Rest", {
                "protocol_step": i, "duration_s": body.duration_s, "message": body.message,
                "full_recovery": body.full_recovery}))
        else:
            if i in probes:  # a landscape probe (its own step, or before the set's trials)
                pr = probes[i]
                out.append(PlannedStep("trial", pr["name"], {
                    "protocol_step": i, "set": pr["name"], "trial": 0, "weights": pr["weights"],
                    "theta0_deg": 0.0, "t_rev_s": pr["exercise"]["period_s"], "max_duration_s": 3600.0,
                    "stop_on_convergence": False, "esc": protocol.defaults.esc.model_dump(),
                    "exercise": pr["exercise"], "mode": "probe", "probe_orientations": pr["orientations"],
                    "probe_revolutions": pr["revolutions"]}))
            for item in by_step.get(i, []):
                out.append(PlannedStep("trial", f"{item['set']} · trial {item['trial']}", {
                    "protocol_step": i, "set": item["set"], "trial": item["trial"],
                    "weights": item["weights"], "theta0_deg": item["theta0_deg"],
                    "t_rev_s": item["t_rev_s"], "max_duration_s": item["max_duration_s"],
                    "stop_on_convergence": item["stop_on_convergence"], "esc": item["esc"],
                    "seeker": item.get("seeker", "model"), "seeker_params": item.get("seeker_params") or {},
                    "exercise": item.get("exercise")}))
                if item["rest_after_s"] > 0:
                    out.append(PlannedStep("rest", "Rest", {
                        "protocol_step": i, "duration_s": item["rest_after_s"], "message": "Rest",
                        "full_recovery": False}))
    return out


def trial_create(spec: dict[str, Any], subject_id: int | None, session_id: int | None,
                 objective_units: str = "volts") -> TrialCreate:
    """The ``POST /api/trials`` body of a trial step (raises pydantic ``ValidationError``)."""
    return TrialCreate.model_validate({
        "weights": list(spec["weights"]), "theta0_deg": spec["theta0_deg"],
        "max_duration_s": spec["max_duration_s"], "stop_on_convergence": spec["stop_on_convergence"],
        "t_rev_s": spec["t_rev_s"], "esc": dict(spec["esc"]), "subject_id": subject_id,
        "seeker": spec.get("seeker", "model"), "seeker_params": dict(spec.get("seeker_params") or {}),
        "session_id": session_id, "objective_units": objective_units,
        "exercise": spec.get("exercise"), "mode": spec.get("mode", "esc"),
        "probe_orientations": spec.get("probe_orientations", 6), "probe_revolutions": spec.get("probe_revolutions", 3),
    })


def _check_trials_fit_the_api(steps: list[PlannedStep], root: str) -> None:
    """Every trial must pass ``POST /api/trials`` validation (its ESC limits are tighter than the
    protocol schema's); the error names the protocol field."""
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


# ------------------------------------------------------------------------------------ objective units
def esc_gain_for_mvc(k_volts: float, weights: ArrayLike, rest_v: ArrayLike, mvc_v: ArrayLike) -> float:
    """The ESC gain for J from %MVC activations that adapts like ``k_volts`` does on volts:
    ``k_mvc = k_volts × S`` with ``S = Σ w_i (mvc_v_i − rest_v_i) / Σ w_i`` (volts)."""
    w = np.asarray(weights, dtype=float)
    span = np.asarray(mvc_v, dtype=float) - np.asarray(rest_v, dtype=float)
    if w.shape != (len(MUSCLES),) or span.shape != w.shape:
        raise ValueError(f"weights, rest_v and mvc_v need {len(MUSCLES)} values each")
    if not np.all(np.isfinite(span)) or np.any(span <= 0):
        raise ValueError("mvc_v must be above rest_v for every muscle")
    if not np.isfinite(w).all() or np.any(w < 0) or w.sum() <= 0:
        raise ValueError("weights must be >= 0 and not all zero")
    return float(k_volts) * float(w @ span / w.sum())


def mvc_trial_payload(config: dict[str, Any], rest_v: dict[str, float],
                      mvc_v: dict[str, float]) -> dict[str, Any]:
    """The ``start_trial`` config of a trial on %MVC activations: the ``normalization`` the tick's
    EMG chain is to apply and the rescaled gain (:func:`esc_gain_for_mvc`)."""
    r = [float(rest_v[m]) for m in MUSCLES]
    m_ = [float(mvc_v[m]) for m in MUSCLES]
    out = dict(config)
    esc = dict(out.get("esc") or {})
    esc["k"] = esc_gain_for_mvc(float(esc.get("k", 1000.0)), out["weights"], r, m_)
    out["esc"] = esc
    out["objective_units"] = "mvc"
    out["normalization"] = {"rest_v": r, "mvc_v": m_}
    return out


# ------------------------------------------------------------------------------------ runners
@dataclass
class StepOutcome:
    status: str
    result: dict[str, Any]
    trial_id: int | None = None


class _Wait(Exception):
    """The step cannot start yet (another trial runs); try again at the next poll."""


class _PauseRun(Exception):
    """The run must hold (e-stop latched); the message says why."""


class _AbortRun(Exception):
    """The run cannot go on (RT process gone)."""


class _Ring:
    """Our own cursor into the telemetry ring (reads need no lock; the pump has its own)."""

    def __init__(self, client: Any) -> None:
        self.client = client
        try:
            self.cursor = int(client.write_count)
        except Exception:
            self.cursor = 0
        self.lost = 0

    def read(self) -> np.ndarray:
        try:
            rows, self.cursor, lost = self.client.read_new(self.cursor)
        except Exception:
            return np.empty((0, ROW_WIDTH))
        self.lost += int(lost)
        return np.asarray(rows)


class RunContext:
    """What a step runner needs: the live service, the run's identity, display and commands."""

    def __init__(self, live: LiveService, run_id: int, who: Principal, subject_id: int | None,
                 session_id: int | None, objective_units: str) -> None:
        self.live = live
        self.run_id = run_id
        self.who = who
        self.subject_id = subject_id
        self.session_id = session_id
        self.objective_units = objective_units
        self._display: str | None | object = object()  # unknown: the first call always sends

    @property
    def db(self) -> Database:
        return self.live.db

    @property
    def simulated(self) -> bool:
        return bool(self.live.snapshot().simulated)

    def send(self, cmd: dict[str, Any]) -> dict[str, Any]:
        return self.live.rt.send(cmd)

    def display(self, message: str | None) -> None:
        """Subject display overlay; sent only when the text changes (no audit: a countdown
        changes it every second)."""
        if message == self._display:
            return
        ack = self.send({"type": "display", "message": message})
        if ack.get("ok"):
            self._display = message

    def status(self) -> dict[str, Any] | None:
        ack = self.live.rt.send({"type": "status"}, timeout_s=1.0)
        st = ack.get("status") if ack.get("ok") else None
        return st if isinstance(st, dict) else None


def _now(st: dict[str, Any]) -> float:
    return float(st.get("t_loop_s") or 0.0)


class _Runner:
    phase: str | None = None
    remaining_s: float | None = None

    def start(self, st: dict[str, Any]) -> None:
        raise NotImplementedError

    def poll(self, st: dict[str, Any]) -> StepOutcome | None:
        raise NotImplementedError

    def abort(self, who: Principal) -> dict[str, Any]:
        return {}

    def interrupt(self) -> None:
        """The server stops while this step runs."""


class _RestRunner(_Runner):
    def __init__(self, ctx: RunContext, spec: dict[str, Any]) -> None:
        self.ctx = ctx
        self.spec = spec
        self.end_s = 0.0
        self.start_s = 0.0

    def start(self, st: dict[str, Any]) -> None:
        self.start_s = _now(st)
        self.end_s = self.start_s + float(self.spec["duration_s"])
        self.phase = "rest"
        self._show(self.start_s)

    def _show(self, now: float) -> None:
        self.remaining_s = max(0.0, self.end_s - now)
        self.ctx.display(f"{self.spec.get('message') or 'Rest'} {_fmt_countdown(self.remaining_s)}")

    def poll(self, st: dict[str, Any]) -> StepOutcome | None:
        now = _now(st)
        if now < self.end_s:
            self._show(now)
            return None
        result: dict[str, Any] = {"duration_s": round(now - self.start_s, 3),
                                  "full_recovery": bool(self.spec.get("full_recovery"))}
        if self.spec.get("full_recovery") and self.ctx.simulated:
            ack = self.ctx.send({"type": SUBJECT_COMMAND, "action": "clear_fatigue"})
            result["fatigue_cleared"] = bool(ack.get("ok"))
            if not ack.get("ok"):
                result["note"] = ("the simulated subject could not be told to recover fully "
                                  f"({ack.get('error')}); it rested for duration_s")
        self.ctx.display(None)
        return StepOutcome("completed", result)


class _WarmupRunner(_Runner):
    def __init__(self, ctx: RunContext, spec: dict[str, Any]) -> None:
        self.ctx = ctx
        self.spec = spec
        self.ring: _Ring | None = None
        self.n = 0
        self.track_sq = 0.0
        self.act_sum = np.zeros(len(MUSCLES))
        self.t_max = 0.0
        self.start_s = 0.0

    def start(self, st: dict[str, Any]) -> None:
        tr = st.get("trial")
        if tr is not None:
            raise _Wait(f"trial {tr.get('id')} is running")
        self.ring = _Ring(self.ctx.live.rt.client)
        self.ctx.display(self.spec.get("message") or "Warm-up")
        ack = self.ctx.send({"type": "start_trial", "config": {
            "trial_id": WARMUP_TRIAL_ID, "weights": [1.0, 1.0, 1.0, 1.0],
            "theta0_rad": math.radians(float(self.spec["theta_deg"])),
            "max_duration_s": float(self.spec["duration_s"]), "stop_on_convergence": False,
            "t_rev_s": float(self.spec["t_rev_s"]), "mode": "fixed"}})
        if not ack.get("ok"):
            err = str(ack.get("error"))
            if ack.get("unavailable"):
                raise _AbortRun(err)
            if "e-stop" in err:
                raise _PauseRun(f"e-stop latched; reset it, then resume ({err})")
            raise _Wait(err)
        self.start_s = _now(st)
        self.phase = "warm-up"

    def _consume(self) -> None:
        assert self.ring is not None
        rows = self.ring.read()
        if len(rows) == 0:
            return
        mine = rows[rows[:, _TID] == WARMUP_TRIAL_ID]
        if len(mine) == 0:
            return
        d = mine[:, _P] - mine[:, _PD]
        self.track_sq += float(np.sum(d * d))
        self.act_sum += mine[:, _ACT].sum(axis=0)
        self.n += len(mine)
        self.t_max = max(self.t_max, float(mine[-1, _T]))

    def poll(self, st: dict[str, Any]) -> StepOutcome | None:
        self._consume()
        self.remaining_s = max(0.0, float(self.spec["duration_s"]) - (_now(st) - self.start_s))
        tr = st.get("trial")
        if tr is not None and int(tr.get("id", 0)) == WARMUP_TRIAL_ID:
            return None
        self._consume()
        self.ctx.display(None)
        status = "failed" if st.get("estop") or st.get("fault") else "completed"
        return StepOutcome(status, self._result(st))

    def _result(self, st: dict[str, Any]) -> dict[str, Any]:
        res: dict[str, Any] = {"duration_s": round(self.t_max, 3), "samples": self.n,
                               "theta_deg": float(self.spec["theta_deg"])}
        if self.n:
            res["rms_tracking_error_cm"] = round(100.0 * math.sqrt(self.track_sq / self.n), 4)
            res["mean_activation_v"] = {m: float(v) for m, v in zip(MUSCLES, self.act_sum / self.n, strict=True)}
        if self.ring is not None and self.ring.lost:
            res["lost_samples"] = self.ring.lost
        if st.get("estop") or st.get("fault"):
            res["error"] = f"ended by {st.get('estop_reason') or st.get('fault') or 'a fault'}"
        return res

    def abort(self, who: Principal) -> dict[str, Any]:
        self.ctx.send({"type": "stop", "trial_id": WARMUP_TRIAL_ID})
        self.ctx.display(None)
        return {"duration_s": round(self.t_max, 3), "samples": self.n}


@dataclass
class _Phase:
    kind: str  # relax | contract | rest
    duration_s: float
    muscle: str | None = None
    rep: int = 0
    start_s: float = 0.0
    end_s: float = 0.0
    t: list[np.ndarray] = field(default_factory=list)
    act: list[np.ndarray] = field(default_factory=list)


class _CalibrationRunner(_Runner):
    """Guided rest + isometric MVC capture (module docstring). On the simulated rig the subject
    is asked to contract with ``{"type": "subject", "action": "effort", "muscle": m, "level":
    1.0}`` (released with ``"muscle": null``); without that hook only the rest baseline is
    captured and the capture ends ``incomplete`` saying so. On a real rig the person follows the
    display. A muscle whose MVC is not above :data:`MIN_MVC_OVER_REST` × its rest level makes
    the capture ``incomplete`` too (electrode or effort failed); only a complete capture writes
    the ``calibrations`` row."""

    def __init__(self, ctx: RunContext, spec: dict[str, Any], step_index: int | None) -> None:
        self.ctx = ctx
        self.spec = spec
        self.step_index = step_index
        self.muscles = [m for m in spec.get("muscles") or MUSCLES]
        self.phases: list[_Phase] = []
        self.i = 0
        self.ring: _Ring | None = None
        self.buf_t: list[np.ndarray] = []
        self.buf_a: list[np.ndarray] = []
        self.hook_error: str | None = None
        self.hook_answer: str | None = None  # what the rig said to the effort command
        self.capture_id: int | None = None
        self.effort_on = False

    # -- setup
    def start(self, st: dict[str, Any]) -> None:
        if self.ctx.session_id is None:
            raise _AbortRun("a calibration needs a session")
        tr = st.get("trial")
        if tr is not None:
            raise _Wait(f"trial {tr.get('id')} is running")
        simulated = self.ctx.simulated
        if simulated:
            ack = self.ctx.send({"type": SUBJECT_COMMAND, "action": "effort", "muscle": None, "level": 0.0})
            if not ack.get("ok"):
                self.hook_error = NO_EFFORT_HOOK
                self.hook_answer = str(ack.get("error"))
        sp = self.spec
        self.phases = [_Phase("relax", float(sp["rest_s"]))]
        if self.hook_error is None:
            reps = int(sp["repetitions"])
            pairs = [(m, r) for m in self.muscles for r in range(1, reps + 1)]
            for k, (m, r) in enumerate(pairs):
                self.phases.append(_Phase("contract", float(sp["contraction_s"]), m, r))
                if k + 1 < len(pairs) and float(sp["rest_between_s"]) > 0:
                    self.phases.append(_Phase("rest", float(sp["rest_between_s"])))
        with self.ctx.db.session() as s:
            cap = CalibrationCapture(session_id=self.ctx.session_id, run_id=self.ctx.run_id,
                                     status="running", params={**{k: sp[k] for k in (
                                         "rest_s", "repetitions", "contraction_s", "rest_between_s",
                                         "window_s")}, "muscles": self.muscles},
                                     result={}, created_by=self.ctx.who.user_id)
            s.add(cap)
            s.flush()
            self.capture_id = cap.id
        self.ring = _Ring(self.ctx.live.rt.client)
        self._begin_phase(_now(st))

    def _begin_phase(self, now: float) -> None:
        ph = self.phases[self.i]
        ph.start_s = now
        ph.end_s = now + ph.duration_s
        self.phase = ph.kind if ph.muscle is None else f"contract {ph.muscle} #{ph.rep}"
        if ph.kind == "relax":
            self.ctx.display("Relax")
        elif ph.kind == "contract":
            assert ph.muscle is not None
            self.ctx.display(f"Push: {MUSCLE_LABELS.get(ph.muscle, ph.muscle)} — maximal effort")
            if self.ctx.simulated:
                self.ctx.send({"type": SUBJECT_COMMAND, "action": "effort", "muscle": ph.muscle,
                               "level": 1.0})
                self.effort_on = True
        else:
            self.ctx.display(f"Rest {_fmt_countdown(ph.duration_s)}")

    def _release(self) -> None:
        if self.effort_on:
            self.ctx.send({"type": SUBJECT_COMMAND, "action": "effort", "muscle": None, "level": 0.0})
            self.effort_on = False

    # -- data
    def _read(self) -> None:
        assert self.ring is not None
        rows = self.ring.read()
        if len(rows) == 0:
            return
        idle = rows[rows[:, _TID] == 0]  # no trial: t_s is the loop clock
        if len(idle):
            self.buf_t.append(idle[:, _T].copy())
            self.buf_a.append(idle[:, _ACT].copy())

    def _take(self, ph: _Phase, until_s: float) -> None:
        """Move buffered rows with t < until_s into ``ph`` (if it keeps data), drop them."""
        if not self.buf_t:
            return
        t = np.concatenate(self.buf_t)
        a = np.concatenate(self.buf_a)
        sel = t < until_s
        if ph.kind in ("relax", "contract"):
            keep = sel & (t >= ph.start_s)
            ph.t.append(t[keep])
            ph.act.append(a[keep])
        self.buf_t = [t[~sel]]
        self.buf_a = [a[~sel]]

    def poll(self, st: dict[str, Any]) -> StepOutcome | None:
        now = _now(st)
        self._read()
        while True:
            ph = self.phases[self.i]
            self.remaining_s = max(0.0, ph.end_s - now) + sum(p.duration_s for p in self.phases[self.i + 1:])
            if now < ph.end_s:
                if ph.kind == "rest":
                    self.ctx.display(f"Rest {_fmt_countdown(ph.end_s - now)}")
                return None
            if ph.kind == "contract":
                self._release()
            self._take(ph, now)
            self.i += 1
            if self.i >= len(self.phases):
                self.ctx.display(None)
                return self._finish(now - self.phases[0].start_s)
            self._begin_phase(now)
            # the next phase starts now: the loop re-checks it (durations may be 0)

    def _finish(self, duration_s: float) -> StepOutcome:
        fs = EMG_RATE_HZ
        window_s = float(self.spec["window_s"])
        result: dict[str, Any] = {"capture_id": self.capture_id, "window_s": window_s,
                                  "duration_s": round(duration_s, 3), "rest_v": None, "mvc_v": None}
        errors: list[str] = []
        relax = self.phases[0]
        act = np.concatenate(relax.act) if relax.act else np.empty((0, len(MUSCLES)))
        good = np.all(np.isfinite(act), axis=1) if len(act) else np.zeros(0, bool)
        act = act[good]
        result["rest_samples"] = len(act)
        rest: dict[str, float] | None = None
        if len(act):
            rv = np.atleast_1d(rest_from_envelope(act))
            rest = {m: float(rv[MUSCLES.index(m)]) for m in MUSCLES}
            result["rest_v"] = rest
        else:
            errors.append("no EMG samples during the rest baseline")
        if self.hook_error is not None:
            errors.append(self.hook_error)
            result["effort_command_answer"] = self.hook_answer
        else:
            reps: dict[str, list[float | None]] = {m: [] for m in self.muscles}
            for ph in self.phases:
                if ph.kind != "contract" or ph.muscle is None:
                    continue
                ch = MUSCLES.index(ph.muscle)
                env = np.concatenate(ph.act)[:, ch] if ph.act else np.empty(0)
                env = env[np.isfinite(env)]
                try:
                    reps[ph.muscle].append(float(mvc_from_envelope(env, fs, window_s)))
                except ValueError:
                    reps[ph.muscle].append(None)
            result["repetitions_mvc_v"] = reps
            mvc: dict[str, float] = {}
            for m in self.muscles:
                vals = [v for v in reps[m] if v is not None]
                if not vals:
                    errors.append(f"{m}: no contraction recorded (shorter than one {window_s:g} s window)")
                    continue
                mvc[m] = max(vals)
            result["mvc_v"] = mvc or None
            if rest is not None:
                low = [m for m, v in mvc.items() if not v > MIN_MVC_OVER_REST * rest[m]]
                if low:
                    errors.append(f"no contraction above {MIN_MVC_OVER_REST:g} x the rest level for "
                                  + ", ".join(low) + ": check the electrodes and repeat")
            missing = [m for m in MUSCLES if m not in mvc]
            if missing and not errors:
                errors.append("no MVC for " + ", ".join(missing))
        if self.ring is not None and self.ring.lost:
            result["lost_samples"] = self.ring.lost
        complete = not errors and rest is not None and result["mvc_v"] is not None
        with self.ctx.db.session() as s:
            cap = s.get(CalibrationCapture, self.capture_id)
            assert cap is not None
            if complete:
                assert rest is not None
                cal = Calibration(session_id=cap.session_id, rest_v=rest, mvc_v=dict(result["mvc_v"]),
                                  notes=f"captured by protocol run {self.ctx.run_id}: "
                                        f"{self.spec['repetitions']} x {self.spec['contraction_s']:g} s "
                                        f"per muscle, MVC = max {window_s:g} s moving average",
                                  created_by=self.ctx.who.user_id)
                s.add(cal)
                s.flush()
                cap.calibration_id = cal.id
                result["calibration_id"] = cal.id
            cap.status = "completed" if complete else "incomplete"
            cap.error = None if complete else "; ".join(errors)
            cap.result = result
            cap.ended_at = utcnow()
            add_audit(s, "protocol", "calibration.captured", f"session:{cap.session_id}",
                      {"capture_id": cap.id, "status": cap.status, "run_id": self.ctx.run_id})
        if not complete:
            result["error"] = "; ".join(errors)
        return StepOutcome("completed" if complete else "incomplete", result)

    def _close_capture(self, status: str, error: str) -> None:
        if self.capture_id is None:
            return
        with self.ctx.db.session() as s:
            cap = s.get(CalibrationCapture, self.capture_id)
            if cap is not None and cap.status == "running":
                cap.status = status
                cap.error = error
                cap.ended_at = utcnow()

    def abort(self, who: Principal) -> dict[str, Any]:
        self._release()
        self.ctx.display(None)
        self._close_capture("aborted", f"aborted by {who.username}")
        return {"capture_id": self.capture_id}

    def interrupt(self) -> None:
        self._close_capture("interrupted", "the server stopped during the capture")


_TRIAL_STEP_STATUS = {"converged": "completed", "completed": "completed", "stopped": "completed",
                      "aborted": "failed", "interrupted": "interrupted"}


class _TrialRunner(_Runner):
    def __init__(self, ctx: RunContext, spec: dict[str, Any], step_index: int) -> None:
        self.ctx = ctx
        self.spec = spec
        self.step_index = step_index
        self.trial_id: int | None = None
        self.start_s = 0.0

    def start(self, st: dict[str, Any]) -> None:
        body = trial_create(self.spec, self.ctx.subject_id, self.ctx.session_id,
                            self.ctx.objective_units)
        tr = st.get("trial")
        if tr is not None:
            raise _Wait(f"trial {tr.get('id')} is running")
        self.ctx.display(None)
        try:
            pub = self.ctx.live.start_trial(self.ctx.who, body)
        except Unavailable as exc:
            raise _AbortRun(exc.message) from None
        except Conflict as exc:
            if "e-stop" in exc.message:
                raise _PauseRun(f"e-stop latched; reset it, then resume ({exc.message})") from None
            raise _Wait(exc.message) from None
        self.trial_id = pub.id
        self.start_s = _now(st)
        self.phase = "trial"
        with self.ctx.db.session() as s:
            trial = s.get(Trial, pub.id)
            if trial is not None:
                trial.config = {**(trial.config or {}), "protocol_run_id": self.ctx.run_id,
                                "protocol_step_index": self.step_index,
                                "objective_units": self.ctx.objective_units,
                                "set": self.spec.get("set"), "set_trial": self.spec.get("trial")}

    def _summary(self, s: Session) -> tuple[str, dict[str, Any]]:
        t = s.get(Trial, self.trial_id)
        if t is None:
            return "failed", {"trial_id": self.trial_id, "error": "the trial row is gone"}
        return t.status, {
            "trial_id": t.id, "status": t.status, "weights": [float(x) for x in t.weights],
            "solution_deg": t.solution_deg, "convergence_time_s": t.convergence_time_s,
            "converged": bool(t.converged), "rms_tracking_error_cm": t.rms_tracking_error_cm,
            "mean_J": t.mean_J, "duration_s": t.duration_s, "final_theta_deg": t.final_theta_deg,
            "fault": t.fault,
        }

    def poll(self, st: dict[str, Any]) -> StepOutcome | None:
        self.remaining_s = max(0.0, float(self.spec["max_duration_s"]) - (_now(st) - self.start_s))
        with self.ctx.db.sessionmaker() as s:
            status, res = self._summary(s)
        if status == "running":
            return None
        return StepOutcome(_TRIAL_STEP_STATUS.get(status, "failed"), res, self.trial_id)

    def abort(self, who: Principal) -> dict[str, Any]:
        if self.trial_id is None:
            return {}
        with contextlib.suppress(ApiError):
            self.ctx.live.stop_trial(who, self.trial_id)
        with self.ctx.db.sessionmaker() as s:
            return self._summary(s)[1]


# ------------------------------------------------------------------------------------ one run
class RunEngine:
    """Steps one run through its plan; :meth:`poll` does whatever is due now and returns."""

    def __init__(self, ctx: RunContext, steps: list[PlannedStep]) -> None:
        self.ctx = ctx
        self.steps = steps
        self.index = 0
        self.runner: _Runner | None = None
        self.waiting: str | None = None
        self.done = False

    # -- persistence helpers
    def _run(self, s: Session) -> ProtocolRun:
        run = s.get(ProtocolRun, self.ctx.run_id)
        assert run is not None
        return run

    def _step(self, s: Session, index: int) -> ProtocolStep:
        step = s.scalar(select(ProtocolStep).where(ProtocolStep.run_id == self.ctx.run_id,
                                                   ProtocolStep.step_index == index))
        assert step is not None
        return step

    def _runner_for(self, index: int) -> _Runner:
        st = self.steps[index]
        if st.kind == "warmup":
            return _WarmupRunner(self.ctx, st.spec)
        if st.kind == "calibration":
            return _CalibrationRunner(self.ctx, st.spec, index)
        if st.kind == "rest":
            return _RestRunner(self.ctx, st.spec)
        return _TrialRunner(self.ctx, st.spec, index)

    def progress(self) -> RunProgress:
        r = self.runner
        return RunProgress(step=self.index if not self.done else None,
                           phase=None if r is None else r.phase,
                           remaining_s=None if r is None or r.remaining_s is None else round(r.remaining_s, 1),
                           waiting=self.waiting)

    # -- the state machine
    def poll(self) -> None:
        if self.done:
            return
        st = self.ctx.status()
        if st is None:
            if not self.ctx.live.rt.alive:
                self._abort_run("the real-time process is not running", None)
            return
        if self.runner is not None:
            try:
                out = self.runner.poll(st)
            except _AbortRun as exc:
                self._abort_run(str(exc), None)
                return
            if out is None:
                return
            self._end_step(out)
        self._maybe_start(st)

    def _maybe_start(self, st: dict[str, Any]) -> None:
        if self.index >= len(self.steps):
            self._complete()
            return
        with self.ctx.db.sessionmaker() as s:
            run = self._run(s)
            status = run.status
        if status == "paused":
            self.waiting = "paused"
            self.ctx.display("Paused")
            return
        if st.get("estop"):
            self._auto_pause(f"e-stop latched ({st.get('estop_reason') or 'no reason'}); "
                             "reset it, then resume")
            return
        runner = self._runner_for(self.index)
        try:
            runner.start(st)
        except _Wait as exc:
            self.waiting = str(exc)
            return
        except _PauseRun as exc:
            self._auto_pause(str(exc))
            return
        except _AbortRun as exc:
            self._abort_run(str(exc), None)
            return
        self.waiting = None
        self.runner = runner
        trial_id = runner.trial_id if isinstance(runner, _TrialRunner) else None
        with self.ctx.db.session() as s:
            step = self._step(s, self.index)
            step.status = "running"
            step.started_at = utcnow()
            step.trial_id = trial_id
            self._run(s).current_step = self.index

    def _end_step(self, out: StepOutcome) -> None:
        with self.ctx.db.session() as s:
            step = self._step(s, self.index)
            step.status = out.status
            step.ended_at = utcnow()
            step.result = _jsonable(out.result)
            if out.trial_id is not None:
                step.trial_id = out.trial_id
            self.index += 1
            self._run(s).current_step = self.index if self.index < len(self.steps) else None
        self.runner = None

    def _auto_pause(self, reason: str) -> None:
        with self.ctx.db.session() as s:
            run = self._run(s)
            if run.status == "running":
                run.status = "paused"
                run.pause_reason = reason
                add_audit(s, "protocol", "protocol_run.paused", f"protocol_run:{run.id}",
                          {"reason": reason})
        self.waiting = reason
        self.ctx.display("Paused")

    def _complete(self) -> None:
        with self.ctx.db.session() as s:
            run = self._run(s)
            run.status = "completed"
            run.current_step = None
            run.ended_at = utcnow()
            add_audit(s, "protocol", "protocol_run.completed", f"protocol_run:{run.id}",
                      {"steps": len(self.steps)})
        self.ctx.display(None)
        self.done = True

    def _abort_run(self, error: str, who: Principal | None) -> None:
        """End the run ``aborted``: the running step ``aborted``, the rest ``skipped``."""
        partial: dict[str, Any] = {}
        if self.runner is not None:
            try:
                partial = self.runner.abort(who or self.ctx.who)
            except Exception:  # the run must end even when stopping its step fails
                log.exception("protocol run %d: stopping the step failed", self.ctx.run_id)
        with contextlib.suppress(Exception):
            self.ctx.display(None)
        with self.ctx.db.session() as s:
            run = self._run(s)
            if self.runner is not None:
                step = self._step(s, self.index)
                step.status = "aborted"
                step.ended_at = utcnow()
                step.result = _jsonable({**partial, "error": error})
                if isinstance(self.runner, _TrialRunner) and self.runner.trial_id is not None:
                    step.trial_id = self.runner.trial_id
            s.execute(update(ProtocolStep).where(ProtocolStep.run_id == run.id,
                                                 ProtocolStep.status == "pending")
                      .values(status="skipped"))
            run.status = "aborted"
            run.error = error
            run.current_step = None
            run.ended_at = utcnow()
            add_audit(s, who or "protocol", "protocol_run.aborted" if who is None else "protocol_run.abort",
                      f"protocol_run:{run.id}", {"error": error, "step": self.index})
        self.runner = None
        self.done = True

    def interrupt(self) -> None:
        """The server stops: the run and its running step become ``interrupted``."""
        if self.runner is not None:
            with contextlib.suppress(Exception):
                self.runner.interrupt()
        mark_interrupted_runs(self.ctx.db, [self.ctx.run_id], "the server stopped during the run")
        self.done = True


def _jsonable(x: Any) -> Any:
    if isinstance(x, dict):
        return {str(k): _jsonable(v) for k, v in x.items()}
    if isinstance(x, list | tuple):
        return [_jsonable(v) for v in x]
    if isinstance(x, float | np.floating):
        v = float(x)
        return v if math.isfinite(v) else None
    if isinstance(x, np.integer):
        return int(x)
    return x


# ------------------------------------------------------------------------------------ restart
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
        add_audit(s, "server", "protocol_run.interrupted", None, {"run_ids": ids, "reason": reason})
    return ids


# ------------------------------------------------------------------------------------ the manager
class ProtocolRunManager:
    """Creates, controls and advances protocol runs (one active at a time). Thread-safe: REST
    handlers call it from the threadpool, :meth:`run` polls from a worker thread."""

    def __init__(self, live: LiveService) -> None:
        self.live = live
        self._lock = threading.RLock()
        self._engine: RunEngine | None = None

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
                eng._abort_run(f"internal error: {type(exc).__name__}: {exc}", None)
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
                run = ProtocolRun(protocol_name=protocol.name, protocol_yaml=text, source=source,
                                  subject_id=subj, session_id=sess, status="running",
                                  current_step=0, objective_units=objective_units,
                                  created_by=who.user_id)
                s.add(run)
                s.flush()
                for i, st in enumerate(steps):
                    s.add(ProtocolStep(run_id=run.id, step_index=i, kind=st.kind, label=st.label,
                                       spec=_jsonable(st.spec), status="pending"))
                add_audit(s, who, action, f"protocol_run:{run.id}",
                          {"protocol": protocol.name, "source": source, "steps": len(steps),
                           "subject_id": subj, "session_id": sess,
                           "objective_units": objective_units}, ip)
                run_id = run.id
            ctx = RunContext(self.live, run_id, who, subj, sess, objective_units)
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
                eng._abort_run(f"aborted by {who.username}", who)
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
        return eng.progress()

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


# ------------------------------------------------------------------------------------ wiring
def install(app: Any, poll_interval_s: float = POLL_INTERVAL_S) -> None:
    """Add the study routes (``/api/protocol-runs``, ``/api/sessions/{id}/calibration``,
    ``/api/sessions/{id}/report``) and the run manager to a MyoSeek app made by
    ``backend.api.app.create_app``: the manager starts after the app's own start-up (it needs
    ``app.state.live``), marks runs left active as interrupted, polls in a background task and
    interrupts an active run when the server stops. A catch-all static mount stays last."""
    from starlette.routing import Mount

    from backend.api.routes import calibration, protocol_runs

    app.include_router(protocol_runs.router, prefix="/api")
    app.include_router(calibration.router, prefix="/api")
    routes = app.router.routes
    for m in [r for r in routes if isinstance(r, Mount) and r.path in ("", "/")]:
        routes.remove(m)
        routes.append(m)
    inner = app.router.lifespan_context

    @asynccontextmanager
    async def lifespan(a: Any) -> AsyncIterator[Any]:
        async with inner(a) as state:
            mgr = ProtocolRunManager(a.state.live)
            ids = await asyncio.to_thread(mgr.mark_interrupted)
            if ids:
                log.warning("protocol runs %s were active when the server stopped: marked interrupted", ids)
            a.state.protocol_runs = mgr
            task = asyncio.create_task(mgr.run(poll_interval_s), name="myoseek-protocol-runs")
            try:
                yield state
            finally:
                task.cancel()
                with contextlib.suppress(asyncio.CancelledError, Exception):
                    await task
                await asyncio.to_thread(mgr.shutdown)

    app.router.lifespan_context = lifespan
