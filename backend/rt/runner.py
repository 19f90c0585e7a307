"""Headless runs of the tick against a virtual clock, as fast as the machine allows.

This is what ``myoseek simulate``, ``landscape``, protocol runs in simulation, sweeps and most tests
use. A :class:`HeadlessSession` keeps one rig and one tick across trials, so the simulated
subject's fatigue carries from one trial to the next exactly as in a real session.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from backend.rt.tick import Tick, TickSettings
from backend.rt.trial import TrialConfig
from core.clock import VirtualClock
from core.errors import InputError
from core.telemetry import DEFAULT_LAYOUT, FIELDS, TelemetryLayout


class TrialRefused(InputError, RuntimeError):
    """The tick refused to start a trial (e-stop latched after a fault, invalid configuration)."""


@dataclass
class TrialRun:
    """Outcome of one headless trial."""

    trial_id: int
    status: str
    result: dict[str, Any]
    config: dict[str, Any]
    rows: np.ndarray | None
    wall_s: float
    sim_s: float
    events: list[dict[str, Any]] = field(default_factory=list)
    #: the rows' layout (the rig's joint count, the objective extra-output slots)
    layout: TelemetryLayout = DEFAULT_LAYOUT

    def column(self, name: str) -> np.ndarray:
        """The rows of field ``name`` (a telemetry field, or an objective extra output the trial's
        ``obj_extra`` slots carry, e.g. ``"cocontraction"``): (n,) or (n, width)."""
        assert self.rows is not None
        f = self.layout.fields
        if name in f:
            sl = f[name]
            return self.rows[:, sl.start] if sl.stop - sl.start == 1 else self.rows[:, sl]
        extra = list(self.result.get("telemetry", {}).get("obj_extra", []))
        if name in extra:
            return self.rows[:, f["obj_extra"].start + extra.index(name)]
        raise KeyError(f"no telemetry field or objective output {name!r} in this trial's rows; "
                       f"fields: {', '.join(f)}; objective outputs: {extra}")

    @property
    def sim_speed_factor(self) -> float:
        return self.sim_s / self.wall_s if self.wall_s > 0 else math.inf

    def summary(self) -> dict[str, Any]:
        """The fields ``myoseek simulate --json`` prints (degrees, cm at the edge)."""
        r = self.result
        sol = r.get("solution_rad")
        rms = r.get("rms_tracking_error_m")
        return {
            "trial": self.trial_id,
            "status": self.status,
            "weights": list(self.config["weights"]),
            "theta0_deg": math.degrees(self.config["theta0_rad"]),
            "converged": bool(r.get("converged")),
            "solution_deg": None if sol is None else round(math.degrees(sol), 3),
            "convergence_time_s": None
            if r.get("convergence_time_s") is None
            else round(r["convergence_time_s"], 4),
            "final_theta_deg": round(math.degrees(r["final_theta_rad"]), 3),
            "rms_tracking_error_cm": None if rms is None else round(100.0 * rms, 3),
            "mean_J": None if r.get("mean_J") is None else float(f"{r['mean_J']:.6g}"),
            "duration_s": round(r["duration_s"], 4),
            "esc_hold_samples": r.get("esc_hold_samples", 0),
            "seeker": r.get("seeker"),
            "evidence": r.get("evidence"),
            "sim_speed_factor": round(self.sim_speed_factor, 2),
            "exercise": self.config.get("exercise"),
            "objective": self.config.get("objective"),
            **({"objective_outputs": r["objective_outputs"]} if "objective_outputs" in r else {}),
        }


class HeadlessSession:
    """One simulated (or replayed) rig driven by a virtual clock."""

    def __init__(
        self,
        rig: str = "sim",
        subject: str = "default",
        seed: int = 0,
        settings: TickSettings | None = None,
        fatigue: bool = True,
        settle_s: float = 3.0,
    ) -> None:
        from hardware.registry import make_rig

        self.clock = VirtualClock()
        overrides: dict[str, Any] = {}
        if rig == "sim" or rig.startswith("sim:") or rig == "wam-sim":
            overrides = {"subject": subject, "seed": seed}
        self.rig = make_rig(rig, clock=self.clock, **overrides)
        self.settings = settings or TickSettings()
        self.tick = Tick(self.rig, self.settings, block=int(round(self.settings.emg_rate_hz / self.settings.robot_rate_hz)))
        self._next_id = 1
        subj = self.rig.subject
        if subj is not None and not fatigue:
            subj.set_fatigue_enabled(False)
        # The subject takes the handle to the resting cursor before anything starts, and the
        # EMG filters settle, as on the real rig between switching on and the first trial.
        self.idle(settle_s)

    @property
    def subject(self) -> Any:
        """The simulated subject (its :class:`~hardware.interfaces.SubjectHooks` and, on the
        simulated rig, the whole model), None on a real rig."""
        return self.rig.subject

    def advance(self) -> None:
        """One robot cycle: the virtual clock moves by one block of EMG samples and the tick
        steps once (its rows are then ``tick.rows``, its events in ``tick.events``)."""
        tick = self.tick
        self.clock.advance(tick.block * tick.dt)
        tick.step()

    _advance = advance  # the name tests drive it by

    def idle(self, seconds: float) -> None:
        """Run the loop with no trial (the subject holds the handle and rests)."""
        n = int(round(seconds / (self.tick.block * self.tick.dt)))
        for _ in range(n):
            self._advance()
        self.tick.drain_events()

    def run_trial(self, config: TrialConfig | dict[str, Any], record: bool = True) -> TrialRun:
        """Run one trial to its end (convergence, max duration, or a fault)."""
        tick = self.tick
        if isinstance(config, dict):
            config = TrialConfig.from_dict({"trial_id": self._next_id, **config})
        self._next_id = max(self._next_id, config.trial_id) + 1
        ack = tick.command({"type": "start_trial", "config": config.to_dict()})
        if not ack["ok"]:
            raise TrialRefused(f"trial refused: {ack['error']}")
        block = tick.block
        n_max = int(math.ceil(config.max_duration_s / tick.dt)) + block
        lay = tick.layout
        rows = np.empty((n_max, lay.width)) if record else None
        events: list[dict[str, Any]] = []
        n = 0
        # advance, inline: the clock moves by one block and the tick steps (the same calls, two
        # Python calls fewer per robot period)
        clock_advance = self.clock.advance
        step = tick.step
        block_dt = block * tick.dt
        t0 = time.perf_counter()
        while True:
            clock_advance(block_dt)
            step()
            if rows is not None:
                m = min(block, n_max - n)
                rows[n : n + m] = tick.rows[:m]
                n += m
            if tick.events:
                evs = tick.drain_events()
                events.extend(evs)
                if any(e["type"] == "trial_ended" for e in evs):
                    break
        wall = time.perf_counter() - t0
        end = next(e for e in events if e["type"] == "trial_ended")
        if rows is not None:
            # keep only the rows of this trial
            tid = rows[:n, lay.fields["trial_id"].start]
            rows = rows[:n][tid == config.trial_id]
        return TrialRun(
            trial_id=config.trial_id,
            status=end["status"],
            result=end["result"],
            config=config.to_dict(),
            rows=rows,
            wall_s=wall,
            sim_s=end["result"]["duration_s"],
            events=events,
            layout=lay,
        )

    def close(self) -> None:
        self.tick.close()


def landscape(
    weights: tuple[float, ...],
    thetas_rad: np.ndarray,
    subject: str = "default",
    seed: int = 0,
    settle_s: float = 4.0,
    measure_revolutions: int = 3,
    t_rev_s: float = 2.0,
    fatigue: bool = False,
    rig: str = "sim",
    exercise: Any = None,
    return_tracking: bool = False,
) -> Any:
    """Steady-state J at fixed orientations (no ESC): for each θ, settle, then average J over
    whole revolutions. Fatigue is off unless asked, so every orientation sees the same subject.

    ``exercise`` (a preset name, dict or Exercise; None = the paper's task with ``t_rev_s``) sets
    the ellipse, period and interaction. With ``return_tracking`` also the RMS tracking error (m)
    over the measured revolutions of each orientation: ``(J, rms)``. The measurement itself is
    :func:`landscape_detail`."""
    r = landscape_detail(
        [tuple(weights)], thetas_rad, subject=subject, seed=seed, settle_s=settle_s,
        measure_revolutions=measure_revolutions, t_rev_s=t_rev_s, fatigue=fatigue, rig=rig,
        exercise=exercise,
    )
    out = r["J"][0]
    return (out, r["rms_tracking_error_m"]) if return_tracking else out


def landscape_detail(
    weights: Any,
    thetas_rad: np.ndarray,
    subject: str = "default",
    seed: int = 0,
    settle_s: float = 4.0,
    measure_revolutions: int = 3,
    t_rev_s: float = 2.0,
    fatigue: bool = False,
    rig: str = "sim",
    exercise: Any = None,
    session: HeadlessSession | None = None,
) -> dict[str, np.ndarray]:
    """The steady-state landscape measurement, through the real tick and EMG chain: one trial
    per orientation (``mode: fixed``, fatigue off unless asked), settle ``settle_s`` (the rate
    limiter turns the ellipse, a revolution settles), then ``measure_revolutions`` whole
    revolutions.

    ``weights``: one or more weight vectors, ``(k, 4)``. The trials run with the first; J for
    the others is rebuilt from the recorded activations, since the tick's J is ``w · (mean of the
    activations over the last revolution)`` (backend/control/objective.py), linear in ``w``. The
    rebuilt J for the first vector is checked against the tick's own (1e-9 relative), so a change
    of the objective cannot pass unnoticed (RuntimeError).

    Returns ``theta_rad`` (n,), ``J`` (k, n) — the first row is the tick's own J averaged over
    the measured samples —, ``mean_activation`` (n, 4) (the activation envelopes over the
    measured revolutions, volts) and ``rms_tracking_error_m`` (n,).

    ``session``: run on this session instead of a new one (``rig``, ``subject``, ``seed`` and
    ``fatigue`` are then its own; it is left open), e.g. to change or inspect its simulated
    subject around the measurement."""
    w = np.atleast_2d(np.asarray(weights, dtype=float))
    th = np.asarray(thetas_rad, dtype=float).ravel()
    extra: dict[str, Any] = {}
    if exercise is not None:
        from backend.control.exercise import resolve_exercise

        ex = resolve_exercise(exercise)
        extra["exercise"] = ex.to_dict()
        t_rev_s = ex.period_s
    js = np.full((len(w), len(th)), math.nan)
    act_mean = np.full((len(th), FIELDS["act_v"].stop - FIELDS["act_v"].start), math.nan)
    rms = np.full(len(th), math.nan)
    sess = session or HeadlessSession(rig=rig, subject=subject, seed=seed, fatigue=fatigue)
    try:
        for i, theta in enumerate(th):
            duration = settle_s + measure_revolutions * t_rev_s
            run = sess.run_trial(
                {
                    "weights": w[0].tolist(),
                    "theta0_rad": float(theta),
                    "max_duration_s": duration,
                    "stop_on_convergence": False,
                    "t_rev_s": t_rev_s,
                    "mode": "fixed",
                    **extra,
                },
                record=True,
            )
            assert run.rows is not None
            t = run.rows[:, FIELDS["t_s"].start]
            j = run.rows[:, FIELDS["J"].start]
            act = run.rows[:, FIELDS["act_v"]]
            sel = t > settle_s
            if not sel.any():
                continue
            # J is already the mean over the last revolution; average it over the measured ones
            js[0, i] = float(np.mean(j[sel]))
            act_mean[i] = act[sel].mean(axis=0)
            e = run.rows[sel][:, FIELDS["p_m"]] - run.rows[sel][:, FIELDS["p_des_m"]]
            rms[i] = float(np.sqrt(np.mean(np.sum(e * e, axis=1))))
            if len(w) > 1:
                n_win = int(round(t_rev_s / float(np.median(np.diff(t)))))
                c = np.vstack([np.zeros(act.shape[1]), np.cumsum(act, axis=0)])
                k = np.arange(1, len(t) + 1)
                lo = np.maximum(0, k - n_win)
                roll = (c[k] - c[lo]) / (k - lo)[:, None]  # the objective's one-revolution window
                err = np.max(np.abs(roll @ w[0] - j) / np.maximum(np.abs(j), 1e-12))
                if not err < 1e-9:
                    raise RuntimeError(
                        f"J rebuilt from the activations differs from the tick's by {err:.2e}"
                    )
                js[1:, i] = w[1:] @ roll[sel].mean(axis=0)
    finally:
        if session is None:
            sess.close()
    return {"theta_rad": th, "J": js, "mean_activation": act_mean, "rms_tracking_error_m": rms}


def local_maxima_deg(thetas_deg: np.ndarray, j: np.ndarray) -> list[float]:
    """Local maxima of a π-periodic landscape sampled on (−90°, 90°] (wrap-aware), ordered by J."""
    n = len(j)
    idx = [i for i in range(n) if j[i] > j[(i - 1) % n] and j[i] >= j[(i + 1) % n]]
    idx.sort(key=lambda i: -j[i])
    return [float(thetas_deg[i]) for i in idx]
