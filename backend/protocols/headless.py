"""The protocol engine on a headless simulated rig (``myoseek protocol run``).

:class:`HeadlessPort` is the engine's :class:`~backend.protocols.engine.LoopPort` over one
:class:`~backend.rt.runner.HeadlessSession`: commands go to its tick, telemetry rows are kept as
the virtual clock advances, trials are the tick's own. :func:`run_protocol` drives the engine —
poll, then advance the virtual clock by one poll interval — so a protocol means the same here as
on the server (the calibration captures rest and MVC through the simulated subject's effort
hook; trials get the server's start configuration; probes are probe trials). Every step runs in
rig time on one session, so the simulated subject's fatigue carries from trial to trial as in
the lab.
"""

from __future__ import annotations

import math
from collections import deque
from collections.abc import Callable
from typing import Any

import numpy as np

from backend.protocols.engine import (
    PlannedStep,
    RunAbort,
    RunContext,
    RunEngine,
    RunPause,
    deg_or_none,
    finite_or_none,
    mvc_trial_payload,
    plan_steps,
    probe_report,
    rt_trial_config,
    trial_summary,
)
from backend.protocols.schema import Protocol
from backend.protocols.store import MemoryRunStore
from backend.rt.runner import HeadlessSession

#: Rig seconds between two polls of the engine (the server polls every 0.1 s of wall time).
POLL_S = 0.1
#: Rig seconds of telemetry the port keeps for readers (they read at every poll).
KEEP_S = 30.0
_FINAL = ("converged", "completed", "stopped", "aborted", "interrupted")




class HeadlessPort:
    """The engine's port over a :class:`HeadlessSession` (module docstring)."""

    def __init__(self, sess: HeadlessSession, keep_s: float = KEEP_S) -> None:
        self.sess = sess
        tick = sess.tick
        self.layout = tick.layout  # the rows' layout (the engine reads trial_id by it)
        self._block_s = tick.block * tick.dt
        self._blocks: deque[np.ndarray] = deque(maxlen=max(1, int(math.ceil(keep_s / self._block_s))))
        self._written = 0  # rows produced since the port was made
        self._next_id = 1
        self._ended: dict[int, dict[str, Any]] = {}
        self._fault: dict[int, str | None] = {}
        self._configs: dict[int, dict[str, Any]] = {}
        self.sent: list[dict[str, Any]] = []  # start_trial configs, in order (for the record)
        self.closed = False

    # -- time
    def advance(self, seconds: float) -> None:
        """Run the loop for ``seconds`` of rig time, keeping its rows and trial endings."""
        tick = self.sess.tick
        for _ in range(max(1, int(round(seconds / self._block_s)))):
            self.sess.advance()
            self._blocks.append(tick.rows.copy())
            self._written += len(tick.rows)
            if tick.events:
                for ev in tick.drain_events():
                    if ev.get("type") == "trial_ended":
                        tid = int(ev["trial_id"])
                        self._ended[tid] = ev
                        self._fault[tid] = tick.safety.reason or tick.fault

    # -- LoopPort
    @property
    def alive(self) -> bool:
        return not self.closed

    @property
    def simulated(self) -> bool:
        return bool(getattr(self.sess.rig, "simulated", True))

    def send(self, cmd: dict[str, Any]) -> dict[str, Any]:
        try:
            return dict(self.sess.tick.command(cmd))
        except Exception as exc:  # the RT process answers a refused command the same way
            return {"ok": False, "error": str(exc)}

    def status(self) -> dict[str, Any] | None:
        ack = self.send({"type": "status"})
        st = ack.get("status") if ack.get("ok") else None
        return dict(st) if isinstance(st, dict) else None

    def cursor(self) -> int:
        return self._written

    def rows_since(self, cursor: int) -> tuple[np.ndarray, int, int]:
        kept = sum(len(b) for b in self._blocks)
        first = self._written - kept  # index of the oldest row kept
        lost = max(0, first - cursor)
        skip = max(0, cursor - first)
        out: list[np.ndarray] = []
        for b in self._blocks:
            if skip >= len(b):
                skip -= len(b)
                continue
            out.append(b[skip:])
            skip = 0
        rows = np.concatenate(out) if out else np.empty((0, self.layout.width))
        return rows, self._written, lost

    def start_trial(self, spec: dict[str, Any], ctx: RunContext, step_index: int) -> int:
        tid = self._next_id
        cfg = rt_trial_config(spec, tid)
        if ctx.objective_units == "mvc":
            cals = getattr(ctx.store, "calibrations", None)
            if not cals:
                raise RunAbort("'mvc' needs a calibration: add a calibration step or use 'volts'")
            cfg = mvc_trial_payload(cfg, cals[-1]["rest_v"], cals[-1]["mvc_v"])
        ack = self.send({"type": "start_trial", "config": cfg})
        if not ack.get("ok"):
            err = str(ack.get("error"))
            if "e-stop" in err:
                raise RunPause(f"e-stop latched; reset it, then resume ({err})")
            raise RunAbort(f"the tick refused the trial: {err}")
        self._next_id += 1
        self._configs[tid] = cfg
        self.sent.append(cfg)
        return tid

    def trial_outcome(self, trial_id: int) -> tuple[str, dict[str, Any]]:
        ev = self._ended.get(trial_id)
        if ev is None:
            return "running", {}
        status = str(ev.get("status"))
        if status not in _FINAL:
            status = "aborted"
        r = ev.get("result") or {}
        fault = (self._fault.get(trial_id) or "aborted") if status == "aborted" else None
        rms_m = finite_or_none(r.get("rms_tracking_error_m"))
        converged = bool(r.get("converged", False))
        return status, trial_summary(
            trial_id, status, list(self._configs[trial_id]["weights"]),
            deg_or_none(r.get("solution_rad")) if converged else None,
            finite_or_none(r.get("convergence_time_s")) if converged else None, converged,
            None if rms_m is None else rms_m * 100.0, finite_or_none(r.get("mean_J")),
            finite_or_none(r.get("duration_s")), deg_or_none(r.get("final_theta_rad")), fault,
            seeker=r.get("seeker"), evidence=r.get("evidence"),
            probe_result=probe_report(r, status, fault) if r.get("probe") is not None else None)

    def stop_trial(self, trial_id: int, who: Any) -> None:
        self.send({"type": "stop", "trial_id": trial_id})


def _budget_s(steps: list[PlannedStep]) -> float:
    """Rig time a run may take before the driver gives up (a bound, not an estimate)."""
    total = 0.0
    for st in steps:
        sp = st.spec
        if st.kind == "calibration":
            n = len(sp.get("muscles") or ()) * int(sp["repetitions"])
            total += float(sp["rest_s"]) + n * (float(sp["contraction_s"]) + float(sp["rest_between_s"]))
        else:
            total += float(sp.get("duration_s") or sp.get("max_duration_s") or 0.0)
    return 2.0 * total + 600.0


def run_protocol(protocol: Protocol, subject: str = "default", seed: int = 0,
                 on_step: Callable[[str, dict[str, Any]], None] | None = None,
                 objective_units: str = "volts", poll_s: float = POLL_S,
                 session: HeadlessSession | None = None) -> dict[str, Any]:
    """Run every step of ``protocol`` headless; returns ``{"protocol", "subject", "seed",
    "trials": [...], "probes": [...], "calibration": {...} | None, "steps": [...],
    "aborted": None | why}``. ``on_step(kind, info)`` is called as each step ends (``info``:
    a trial's row, a probe's row, or the step's result)."""
    steps = plan_steps(protocol)
    sess = session or HeadlessSession(subject=subject, seed=seed)
    port = HeadlessPort(sess)
    store = MemoryRunStore(steps)
    # one run (id 0) of one session (id 0): the headless session, kept in memory
    engine = RunEngine(RunContext(port, store, 0, None, None, 0, objective_units), steps)
    trials: list[dict[str, Any]] = []
    probes: list[dict[str, Any]] = []
    calibration: dict[str, Any] | None = None
    reported = 0
    budget = _budget_s(steps)
    t = 0.0
    n_trials = 0
    try:
        while True:
            engine.poll()
            while reported < len(steps) and store.records[reported]["status"] not in ("pending", "running"):
                rec, st = store.records[reported], steps[reported]
                res = rec["result"] or {}
                if st.kind == "trial" and st.spec.get("mode") == "probe":
                    row = {"name": st.spec["set"], "step": st.spec["protocol_step"],
                           "status": res.get("status", rec["status"]), "weights": res.get("weights"),
                           "exercise": st.spec.get("exercise"),
                           "rms_tracking_error_cm": res.get("rms_tracking_error_cm"),
                           **(res.get("probe_result") or {})}
                    probes.append(row)
                    if on_step is not None:
                        on_step("probe", row)
                elif st.kind == "trial":
                    n_trials += 1
                    row = {"set": st.spec["set"], **res, "trial": st.spec["trial"], "index": n_trials}
                    trials.append(row)
                    if on_step is not None:
                        on_step("trial", row)
                else:
                    if st.kind == "calibration":
                        calibration = res
                    if on_step is not None:
                        on_step(st.kind, res)
                reported += 1
            if engine.done or store.status == "paused":
                break
            if t > budget:
                engine.abort_run(f"the run took more than {budget:g} s of rig time", None)
                break
            port.advance(poll_s)
            t += poll_s
    finally:
        if session is None:
            sess.close()
        port.closed = True
    aborted: str | None = None
    if store.status == "paused":  # headless, nobody resets an e-stop: the run ends here
        engine.abort_run(store.pause_reason or "paused", None)
    if store.status == "aborted":
        where = next((r for r in store.records if r["status"] in ("failed", "aborted")), None)
        aborted = store.error if where is None else f"{where['label']}: {store.error}"
    else:
        failed = next((r for r in store.records if r["status"] == "failed"), None)
        if failed is not None:
            aborted = f"{failed['label']}: {(failed['result'] or {}).get('fault') or 'failed'}"
    return {"protocol": protocol.name, "subject": subject, "seed": seed, "trials": trials,
            "probes": probes, "calibration": calibration, "steps": store.records,
            "aborted": aborted}
