"""The protocol engine: one interpreter of a protocol, for the server and the CLI alike.

A run executes a protocol file (:mod:`backend.protocols.schema`) on a rig. The engine knows
nothing of HTTP or of where the rig is: it talks to the loop through a :class:`LoopPort` (send a
command, read telemetry rows since a cursor, the rig's status and clock, start/stop/read a
trial) and keeps its records in a :class:`RunStore`. Two adapters exist:

* :class:`backend.api.protocol_runs.LivePort` — the server's RT process through
  :class:`backend.api.live.LiveService` (trials stored like ``POST /api/trials``), with
  :class:`backend.protocols.store.DbRunStore` (the ``protocol_runs`` tables);
* :class:`backend.protocols.headless.HeadlessPort` — a :class:`backend.rt.runner.HeadlessSession`
  on a virtual clock (``myoseek protocol run``), with :class:`backend.protocols.store.MemoryRunStore`.

The caller drives :meth:`RunEngine.poll`: the server every 0.1 s of wall time, the headless
driver after advancing the virtual clock by a poll interval. A protocol means the same in both.

The plan
--------
The protocol is expanded into steps (:func:`plan_steps`): ``warmup``, ``calibration``, ``rest``
and one ``trial`` step per trial of every ``set`` (a set's ``rest_between_trials_s`` > 0 adds a
``rest`` step between its trials); a probe (its own step, or a set's ``probe``) is a ``trial``
step of mode ``probe``.

- **warmup**: a fixed-orientation run of the tick (``mode: "fixed"``, ``stop_on_convergence``
  false) for ``duration_s`` with the step's message on the subject display. It is sent to the RT
  loop directly with trial id :data:`WARMUP_TRIAL_ID` (-1): it is no ESC trial, so it is not
  stored as one (the recorder keeps rows of ids > 0 only); its result (tracking error, mean
  activations) is computed from the telemetry rows.
- **calibration**: see :class:`_CalibrationRunner` — "Relax" for ``rest_s`` (rest baseline = mean
  envelope), then per muscle ``repetitions`` × "Push: <muscle> — maximal effort" for
  ``contraction_s`` with a counted-down rest of ``rest_between_s`` between them; MVC = the
  largest ``window_s`` moving average of the envelope over that muscle's efforts
  (:func:`backend.control.emg.mvc_from_envelope`). A complete capture stores a calibration.
- **rest**: a countdown on the subject display (``{"type": "display", "message": "Rest 0:45"}``),
  updated every second of rig time; ``full_recovery`` tells a simulated subject to recover fully.
- **trial**: started through the port (:meth:`LoopPort.start_trial`) with the configuration
  :func:`rt_trial_config` builds; the server stores it like any trial, linked to the run and step.

All durations are rig time (the tick's loop clock, read with the ``status`` command): on the
simulated rig at ``--time-scale 10`` a 300 s rest takes 30 s of wall time.

Control
-------
``pause`` holds the run before the next step starts (a running step continues to its end; the
display then shows "Paused"); ``abort`` stops a running trial or warm-up, marks the step
``aborted``, the steps not started ``skipped`` and the run ``aborted``. A latched e-stop pauses
the run before its next step; a trial it aborted leaves its step ``failed``. When the loop is
gone the run is aborted. A trial started by hand during a rest makes the next step wait.

Objective units
---------------
``objective_units`` is ``"volts"`` (the paper: J from envelopes in volts) or ``"mvc"``
(activations normalised with the session's calibration). With normalised activations the ESC
gain must be rescaled to keep the same adaptation speed: J_mvc ≈ (J_volts − Σ w_i·rest_i) / S
where S is the weighted mean MVC span, so the gradient shrinks by S and

    k_mvc = k_volts × S,    S = Σ_i w_i (mvc_v_i − rest_v_i) / Σ_i w_i   (volts)

(:func:`esc_gain_for_mvc`); the tick applies the normalisation for the trial only
(:func:`mvc_trial_payload` builds its ``start_trial`` config).
"""

from __future__ import annotations

import contextlib
import logging
import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any, Protocol

import numpy as np
from numpy.typing import ArrayLike

from backend.control.emg import mvc_from_envelope, rest_from_envelope
from backend.protocols.schema import Protocol as ProtocolDoc
from core.constants import EMG_RATE_HZ, MUSCLE_LABELS, MUSCLES
from core.errors import DeviceError
from core.telemetry import DEFAULT_LAYOUT, FIELDS

log = logging.getLogger(__name__)

#: Trial id of the warm-up's fixed-orientation run on the tick: negative, so the recorder (which
#: keeps rows of ids > 0) and the trial bookkeeping (ids are database keys) ignore it.
WARMUP_TRIAL_ID = -1
#: The rig's command that drives the simulated subject (effort for MVC, full recovery).
SUBJECT_COMMAND = "subject"
NO_EFFORT_HOOK = (
    "MVC capture needs the subject to contract; simulated subject has no effort hook "
    "(the tick does not accept {'type': 'subject', 'action': 'effort'})"
)
#: A maximal effort must lift a muscle's envelope above this multiple of its rest level (sEMG at
#: rest is a few µV, at MVC hundreds): below it the electrode or the effort failed.
MIN_MVC_OVER_REST = 2.0

# the fields before the joints sit where the WAM's layout has them; trial_id follows the joints
_T = FIELDS["t_s"].start
_ACT = FIELDS["act_v"]
_P = FIELDS["p_m"]
_PD = FIELDS["p_des_m"]


# ------------------------------------------------------------------------------------ the ports
class StepWait(Exception):
    """The step cannot start yet (another trial runs); try again at the next poll."""


class RunPause(Exception):
    """The run must hold (e-stop latched); the message says why."""


class RunAbort(DeviceError, RuntimeError):
    """The run cannot go on (the loop is gone, a step cannot run at all)."""


class LoopPort(Protocol):
    """What the engine needs of the real-time loop (see the module docstring for the adapters).

    ``status()`` is the tick's ``status`` answer (``t_loop_s``, ``trial``, ``estop``, ``fault``…)
    or None when the loop did not answer; ``rows_since(cursor)`` the telemetry rows written since
    ``cursor`` (a count of rows), the new cursor and how many rows were lost in between."""

    @property
    def alive(self) -> bool: ...

    @property
    def simulated(self) -> bool: ...

    def send(self, cmd: dict[str, Any]) -> dict[str, Any]: ...

    def status(self) -> dict[str, Any] | None: ...

    def cursor(self) -> int: ...

    def rows_since(self, cursor: int) -> tuple[np.ndarray, int, int]: ...

    def start_trial(self, spec: dict[str, Any], ctx: RunContext, step_index: int) -> int:
        """Start a trial step (``spec`` of :func:`plan_steps`); its id. Raises
        :class:`StepWait`, :class:`RunPause` or :class:`RunAbort` when it cannot start."""
        ...

    def trial_outcome(self, trial_id: int) -> tuple[str, dict[str, Any]]:
        """(status, summary) of a trial: status ``running`` until it ends (see
        :func:`trial_summary` for the summary's keys)."""
        ...

    def stop_trial(self, trial_id: int, who: Any) -> None: ...


class RunStore(Protocol):
    """Where a run keeps its state: steps, captures, calibrations (:mod:`backend.protocols.store`)."""

    def run_status(self, run_id: int) -> str: ...

    def step_started(self, run_id: int, index: int, trial_id: int | None) -> None: ...

    def step_ended(self, run_id: int, index: int, status: str, result: dict[str, Any],
                   trial_id: int | None, n_steps: int) -> None: ...

    def auto_pause(self, run_id: int, reason: str) -> None: ...

    def complete(self, run_id: int, n_steps: int) -> None: ...

    def abort(self, run_id: int, error: str, index: int, step_result: dict[str, Any] | None,
              trial_id: int | None, who: Any) -> None: ...

    def interrupt(self, run_id: int, reason: str) -> None: ...

    def capture_open(self, ctx: RunContext, params: dict[str, Any]) -> int: ...

    def capture_finish(self, ctx: RunContext, capture_id: int, result: dict[str, Any],
                       rest: dict[str, float] | None, errors: list[str], notes: str) -> int | None:
        """Store the capture's end; a calibration when ``errors`` is empty (its id)."""
        ...

    def capture_close(self, capture_id: int, status: str, error: str) -> None: ...


class RunContext:
    """What a step runner needs: the port, the store, the run's identity and the display."""

    def __init__(self, port: LoopPort, store: RunStore, run_id: int, who: Any,
                 subject_id: int | None, session_id: int | None, objective_units: str) -> None:
        self.port = port
        self.store = store
        self.run_id = run_id
        self.who = who
        self.subject_id = subject_id
        self.session_id = session_id
        self.objective_units = objective_units
        self._display: str | None | object = object()  # unknown: the first call always sends

    @property
    def simulated(self) -> bool:
        return bool(self.port.simulated)

    def send(self, cmd: dict[str, Any]) -> dict[str, Any]:
        return self.port.send(cmd)

    def display(self, message: str | None) -> None:
        """Subject display overlay; sent only when the text changes (no audit: a countdown
        changes it every second)."""
        if message == self._display:
            return
        ack = self.send({"type": "display", "message": message})
        if ack.get("ok"):
            self._display = message


def rig_time_s(st: Mapping[str, Any]) -> float:
    """The rig's loop clock from a ``status`` answer (s)."""
    return float(st.get("t_loop_s") or 0.0)


# ------------------------------------------------------------------------------------ the plan
@dataclass
class PlannedStep:
    kind: str
    label: str
    spec: dict[str, Any]


def _fmt_countdown(remaining_s: float) -> str:
    s = max(0, math.ceil(remaining_s - 1e-9))
    return f"{s // 60}:{s % 60:02d}"


def plan_steps(protocol: ProtocolDoc) -> list[PlannedStep]:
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
                    "objective": item.get("objective", "weighted"),
                    "objective_params": item.get("objective_params") or {},
                    "exercise": item.get("exercise")}))
                if item["rest_after_s"] > 0:
                    out.append(PlannedStep("rest", "Rest", {
                        "protocol_step": i, "duration_s": item["rest_after_s"], "message": "Rest",
                        "full_recovery": False}))
    return out


def rt_trial_config(spec: Mapping[str, Any], trial_id: int) -> dict[str, Any]:
    """The RT ``start_trial`` configuration of a trial step: the same conversion
    (:func:`backend.control.settings.rt_trial_config`) the server's
    :meth:`backend.api.live.LiveService.start_trial` applies to a ``POST /api/trials`` body
    (volts; :func:`mvc_trial_payload` turns it into a %MVC one)."""
    from backend.control.exercise import resolve_exercise
    from backend.control.settings import rt_trial_config as settings_rt_config

    weights = [float(w) for w in spec["weights"]]
    exercise = resolve_exercise(spec.get("exercise")).to_dict()
    out = settings_rt_config(trial_id, weights, spec, spec["esc"], exercise=exercise,
                             seeker=spec.get("seeker"), seeker_params=spec.get("seeker_params"),
                             objective=spec.get("objective"), objective_params=spec.get("objective_params"))
    if spec.get("mode", "esc") == "probe":
        from backend.probe import probe_trial_config

        out.update(probe_trial_config(weights, exercise, int(spec.get("probe_orientations", 6)),
                                      int(spec.get("probe_revolutions", 3))))
    return out


def finite_or_none(x: Any) -> float | None:
    """``x`` as a float, or None when it is missing, not a number or not finite (a trial result's
    values as stored and reported: NaN and inf never reach JSON or the database)."""
    try:
        v = float(x)
    except (TypeError, ValueError):
        return None
    return v if math.isfinite(v) else None


def deg_or_none(x_rad: Any) -> float | None:
    """An angle in radians as degrees, or None (see :func:`finite_or_none`)."""
    v = finite_or_none(x_rad)
    return None if v is None else math.degrees(v)


def trial_summary(trial_id: int | None, status: str, weights: list[float],
                  solution_deg: float | None, convergence_time_s: float | None, converged: bool,
                  rms_tracking_error_cm: float | None, mean_J: float | None,
                  duration_s: float | None, final_theta_deg: float | None, fault: str | None,
                  **extra: Any) -> dict[str, Any]:
    """A trial step's result: the same keys from both adapters (``extra``: the seeker's verdict
    ``seeker``/``evidence`` and a probe's ``probe_result`` where known)."""
    return {"trial_id": trial_id, "status": status, "weights": [float(x) for x in weights],
            "solution_deg": solution_deg, "convergence_time_s": convergence_time_s,
            "converged": bool(converged), "rms_tracking_error_cm": rms_tracking_error_cm,
            "mean_J": mean_J, "duration_s": duration_s, "final_theta_deg": final_theta_deg,
            "fault": fault, **{k: v for k, v in extra.items() if v is not None}}


def probe_report(result: dict[str, Any], status: str = "completed",
                 fault: str | None = None) -> dict[str, Any]:
    """A probe trial's fitted landscape (an error text if it cannot fit; a probe that ended early
    says how it ended, since that is why it has too few revolutions)."""
    from backend.control.landscape_fit import LandscapeFitError
    from backend.probe import analyse_probe

    try:
        return analyse_probe(result)
    except LandscapeFitError as exc:
        why = str(exc)
        if status != "completed":
            why = f"the probe trial was {status}" + (f" ({fault})" if fault else "") + f": {why}"
        return {"error": why, "J": (result.get("probe") or {}).get("J", [])}


# ------------------------------------------------------------------------------------ objective units
def esc_gain_for_mvc(k_volts: float, weights: ArrayLike, rest_v: ArrayLike, mvc_v: ArrayLike) -> float:
    """The ESC gain for J from %MVC activations that adapts like ``k_volts`` does on volts:
    ``k_mvc = k_volts × S`` with ``S`` from :func:`backend.control.settings.mvc_k_scale`."""
    from backend.control.settings import mvc_k_scale

    return float(k_volts) * mvc_k_scale(np.asarray(weights, dtype=float).tolist(),
                                        np.asarray(rest_v, dtype=float).tolist(),
                                        np.asarray(mvc_v, dtype=float).tolist())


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


class _Ring:
    """Our own cursor into the telemetry rows of the port."""

    def __init__(self, port: LoopPort) -> None:
        self.port = port
        #: the rows' layout (a port without one has the WAM's)
        self.layout = getattr(port, "layout", DEFAULT_LAYOUT)
        self.tid = self.layout.fields["trial_id"].start
        try:
            self.cursor = int(port.cursor())
        except Exception:
            self.cursor = 0
        self.lost = 0

    def read(self) -> np.ndarray:
        try:
            rows, self.cursor, lost = self.port.rows_since(self.cursor)
        except Exception:
            return np.empty((0, self.layout.width))
        self.lost += int(lost)
        return np.asarray(rows)


class _Runner:
    phase: str | None = None
    remaining_s: float | None = None
    trial_id: int | None = None

    def start(self, st: dict[str, Any]) -> None:
        raise NotImplementedError

    def poll(self, st: dict[str, Any]) -> StepOutcome | None:
        raise NotImplementedError

    def abort(self, who: Any) -> dict[str, Any]:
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
        self.start_s = rig_time_s(st)
        self.end_s = self.start_s + float(self.spec["duration_s"])
        self.phase = "rest"
        self._show(self.start_s)

    def _show(self, now: float) -> None:
        self.remaining_s = max(0.0, self.end_s - now)
        self.ctx.display(f"{self.spec.get('message') or 'Rest'} {_fmt_countdown(self.remaining_s)}")

    def poll(self, st: dict[str, Any]) -> StepOutcome | None:
        now = rig_time_s(st)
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
            raise StepWait(f"trial {tr.get('id')} is running")
        self.ring = _Ring(self.ctx.port)
        self.ctx.display(self.spec.get("message") or "Warm-up")
        ack = self.ctx.send({"type": "start_trial", "config": {
            "trial_id": WARMUP_TRIAL_ID, "weights": [1.0, 1.0, 1.0, 1.0],
            "theta0_rad": math.radians(float(self.spec["theta_deg"])),
            "max_duration_s": float(self.spec["duration_s"]), "stop_on_convergence": False,
            "t_rev_s": float(self.spec["t_rev_s"]), "mode": "fixed"}})
        if not ack.get("ok"):
            err = str(ack.get("error"))
            if ack.get("unavailable"):
                raise RunAbort(err)
            if "e-stop" in err:
                raise RunPause(f"e-stop latched; reset it, then resume ({err})")
            raise StepWait(err)
        self.start_s = rig_time_s(st)
        self.phase = "warm-up"

    def _consume(self) -> None:
        assert self.ring is not None
        rows = self.ring.read()
        if len(rows) == 0:
            return
        mine = rows[rows[:, self.ring.tid] == WARMUP_TRIAL_ID]
        if len(mine) == 0:
            return
        d = mine[:, _P] - mine[:, _PD]
        self.track_sq += float(np.sum(d * d))
        self.act_sum += mine[:, _ACT].sum(axis=0)
        self.n += len(mine)
        self.t_max = max(self.t_max, float(mine[-1, _T]))

    def poll(self, st: dict[str, Any]) -> StepOutcome | None:
        self._consume()
        self.remaining_s = max(0.0, float(self.spec["duration_s"]) - (rig_time_s(st) - self.start_s))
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

    def abort(self, who: Any) -> dict[str, Any]:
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
    """Guided rest + isometric MVC capture (module docstring). On a simulated rig the subject
    is asked to contract with ``{"type": "subject", "action": "effort", "muscle": m, "level":
    1.0}`` (released with ``"muscle": null``); without that hook only the rest baseline is
    captured and the capture ends ``incomplete`` saying so. On a real rig the person follows the
    display. A muscle whose MVC is not above :data:`MIN_MVC_OVER_REST` × its rest level makes
    the capture ``incomplete`` too (electrode or effort failed); only a complete capture stores
    a calibration."""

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
            raise RunAbort("a calibration needs a session")
        tr = st.get("trial")
        if tr is not None:
            raise StepWait(f"trial {tr.get('id')} is running")
        if self.ctx.simulated:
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
        params = {**{k: sp[k] for k in ("rest_s", "repetitions", "contraction_s", "rest_between_s",
                                        "window_s")}, "muscles": self.muscles}
        self.capture_id = self.ctx.store.capture_open(self.ctx, params)
        self.ring = _Ring(self.ctx.port)
        self._begin_phase(rig_time_s(st))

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
        idle = rows[rows[:, self.ring.tid] == 0]  # no trial: t_s is the loop clock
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
        now = rig_time_s(st)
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
        if not complete and not errors:  # cannot normally happen: say so rather than store it
            errors.append("no rest baseline or no MVC")
        notes = (f"captured by protocol run {self.ctx.run_id}: {self.spec['repetitions']} x "
                 f"{self.spec['contraction_s']:g} s per muscle, MVC = max {window_s:g} s moving average")
        assert self.capture_id is not None
        cal_id = self.ctx.store.capture_finish(self.ctx, self.capture_id, result, rest, errors, notes)
        if cal_id is not None:
            result["calibration_id"] = cal_id
        if not complete:
            result["error"] = "; ".join(errors)
        return StepOutcome("completed" if complete else "incomplete", result)

    def _close_capture(self, status: str, error: str) -> None:
        if self.capture_id is None:
            return
        self.ctx.store.capture_close(self.capture_id, status, error)

    def abort(self, who: Any) -> dict[str, Any]:
        self._release()
        self.ctx.display(None)
        self._close_capture("aborted", f"aborted by {getattr(who, 'username', who)}")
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
        tr = st.get("trial")
        if tr is not None:
            raise StepWait(f"trial {tr.get('id')} is running")
        self.ctx.display(None)
        self.trial_id = self.ctx.port.start_trial(self.spec, self.ctx, self.step_index)
        self.start_s = rig_time_s(st)
        self.phase = "trial"

    def poll(self, st: dict[str, Any]) -> StepOutcome | None:
        self.remaining_s = max(0.0, float(self.spec["max_duration_s"]) - (rig_time_s(st) - self.start_s))
        assert self.trial_id is not None
        status, res = self.ctx.port.trial_outcome(self.trial_id)
        if status == "running":
            return None
        return StepOutcome(_TRIAL_STEP_STATUS.get(status, "failed"), res, self.trial_id)

    def abort(self, who: Any) -> dict[str, Any]:
        if self.trial_id is None:
            return {}
        self.ctx.port.stop_trial(self.trial_id, who)
        return self.ctx.port.trial_outcome(self.trial_id)[1]


# ------------------------------------------------------------------------------------ one run
@dataclass
class Progress:
    step: int | None
    phase: str | None
    remaining_s: float | None
    waiting: str | None


class RunEngine:
    """Steps one run through its plan; :meth:`poll` does whatever is due now and returns."""

    def __init__(self, ctx: RunContext, steps: list[PlannedStep]) -> None:
        self.ctx = ctx
        self.steps = steps
        self.index = 0
        self.runner: _Runner | None = None
        self.waiting: str | None = None
        self.done = False

    @property
    def store(self) -> RunStore:
        return self.ctx.store

    def _runner_for(self, index: int) -> _Runner:
        st = self.steps[index]
        if st.kind == "warmup":
            return _WarmupRunner(self.ctx, st.spec)
        if st.kind == "calibration":
            return _CalibrationRunner(self.ctx, st.spec, index)
        if st.kind == "rest":
            return _RestRunner(self.ctx, st.spec)
        return _TrialRunner(self.ctx, st.spec, index)

    def progress(self) -> Progress:
        r = self.runner
        return Progress(step=self.index if not self.done else None,
                        phase=None if r is None else r.phase,
                        remaining_s=None if r is None or r.remaining_s is None else round(r.remaining_s, 1),
                        waiting=self.waiting)

    # -- the state machine
    def poll(self) -> None:
        if self.done:
            return
        st = self.ctx.port.status()
        if st is None:
            if not self.ctx.port.alive:
                self.abort_run("the real-time process is not running", None)
            return
        if self.runner is not None:
            try:
                out = self.runner.poll(st)
            except RunAbort as exc:
                self.abort_run(str(exc), None)
                return
            if out is None:
                return
            self._end_step(out)
        self._maybe_start(st)

    def _maybe_start(self, st: dict[str, Any]) -> None:
        if self.index >= len(self.steps):
            self._complete()
            return
        if self.store.run_status(self.ctx.run_id) == "paused":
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
        except StepWait as exc:
            self.waiting = str(exc)
            return
        except RunPause as exc:
            self._auto_pause(str(exc))
            return
        except RunAbort as exc:
            self.abort_run(str(exc), None)
            return
        self.waiting = None
        self.runner = runner
        self.store.step_started(self.ctx.run_id, self.index, runner.trial_id)

    def _end_step(self, out: StepOutcome) -> None:
        self.store.step_ended(self.ctx.run_id, self.index, out.status, jsonable(out.result),
                              out.trial_id, len(self.steps))
        self.index += 1
        self.runner = None

    def _auto_pause(self, reason: str) -> None:
        self.store.auto_pause(self.ctx.run_id, reason)
        self.waiting = reason
        self.ctx.display("Paused")

    def _complete(self) -> None:
        self.store.complete(self.ctx.run_id, len(self.steps))
        self.ctx.display(None)
        self.done = True

    def abort_run(self, error: str, who: Any | None) -> None:
        """End the run ``aborted``: the running step ``aborted``, the rest ``skipped``."""
        partial: dict[str, Any] = {}
        if self.runner is not None:
            try:
                partial = self.runner.abort(who or self.ctx.who)
            except Exception:  # the run must end even when stopping its step fails
                log.exception("protocol run %d: stopping the step failed", self.ctx.run_id)
        with contextlib.suppress(Exception):
            self.ctx.display(None)
        step_result = None if self.runner is None else jsonable({**partial, "error": error})
        trial_id = None if self.runner is None else self.runner.trial_id
        self.store.abort(self.ctx.run_id, error, self.index, step_result, trial_id, who)
        self.runner = None
        self.done = True

    def interrupt(self) -> None:
        """The server stops: the run and its running step become ``interrupted``."""
        if self.runner is not None:
            with contextlib.suppress(Exception):
                self.runner.interrupt()
        self.store.interrupt(self.ctx.run_id, "the server stopped during the run")
        self.done = True


def jsonable(x: Any) -> Any:
    """``x`` with numpy scalars as Python numbers and non-finite floats as None (JSON columns)."""
    if isinstance(x, dict):
        return {str(k): jsonable(v) for k, v in x.items()}
    if isinstance(x, list | tuple):
        return [jsonable(v) for v in x]
    if isinstance(x, float | np.floating):
        v = float(x)
        return v if math.isfinite(v) else None
    if isinstance(x, np.integer):
        return int(x)
    return x
