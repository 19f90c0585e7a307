"""One trial: its configuration (:class:`TrialConfig`, validated field by field) and its state
while it runs (:class:`RunningTrial`): the objective, the seeker, the convergence detector, the
revolution log, the statistics and, in mode ``probe``, the probe schedule (:class:`ProbeSchedule`).

The tick (:mod:`backend.rt.tick`) builds a :class:`RunningTrial` when a trial starts, calls
:meth:`RunningTrial.sample` once per EMG sample (it returns the orientation the seeker or the
probe commands; the tick rate-limits it into the θ shown), asks :meth:`RunningTrial.end_status`
whether the trial is over and takes :meth:`RunningTrial.result` when it ends. Everything here is
plain state and arithmetic; the run emits one event (``converged``) through the callable it is
given.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field, fields
from typing import Any, Protocol

import numpy as np

from backend.control import settings as trial_settings
from backend.control.convergence import ConvergenceDetector
from backend.control.emg import Normalization
from backend.control.esc import EscParams
from backend.control.evidence import RevolutionLog, deferred_evidence, trial_evidence
from backend.control.exercise import Exercise, ExerciseError, resolve_exercise
from backend.control.objective import validate_weights
from backend.control.objectives import (
    DEFAULT_OBJECTIVE,
    ObjectiveContext,
    ObjectiveParamError,
    TrialObjective,
    build_objective,
)
from backend.control.objectives import get_spec as get_objective_spec
from backend.control.objectives import validate_params as validate_objective_params
from backend.control.seekers import (
    DEFAULT_SEEKER,
    SeekerContext,
    SeekerParamError,
    build_seeker,
    get_spec,
    validate_params,
)
from core.constants import EMG_RATE_HZ, T_REV_S
from core.errors import InputError

__all__ = [
    "ESC_FIELDS",
    "PAPER_ESC",
    "ProbeSchedule",
    "RunSettings",
    "RunningTrial",
    "TrialConfig",
    "TrialConfigError",
]

HALF_PI = 0.5 * math.pi

#: Paper's ESC parameters (a, ω1, ω_l, ω_h, k); the demodulation phase is ours (paper: none).
#: Declared, with their bounds, in the settings model (backend.control.settings).
PAPER_ESC: dict[str, float] = trial_settings.esc_defaults()

ESC_FIELDS = trial_settings.ESC_NAMES


class TrialConfigError(InputError, ValueError):
    """A trial configuration field is invalid; ``field`` names it."""

    def __init__(self, field_name: str, message: str) -> None:
        super().__init__(f"{field_name}: {message}")
        self.field = field_name


@dataclass
class TrialConfig:
    """What one trial runs with. Angles in radians, times in seconds."""

    trial_id: int = 1
    weights: tuple[float, ...] = (1.0, 5.0, 3.0, 5.0)
    theta0_rad: float = 0.0
    max_duration_s: float = 120.0
    stop_on_convergence: bool = True
    t_rev_s: float = T_REV_S
    esc: dict[str, float] = field(default_factory=lambda: dict(PAPER_ESC))
    #: "esc" optimises θ; "fixed" holds θ = theta0 (no dither): landscape and calibration runs.
    mode: str = "esc"
    #: "volts": J from envelopes in volts (the paper); "mvc": from activations normalised by the
    #: session's calibration (``normalization`` = {"rest_v": [4], "mvc_v": [4]}), with the ESC gain
    #: already rescaled by the caller (k_mvc = k_volts · Σw(mvc − rest)/Σw).
    objective_units: str = "volts"
    normalization: dict[str, Any] | None = None
    #: The exercise (backend.control.exercise): a preset name or a dict of fields; stored fully
    #: resolved. None = the paper's ellipse with ``t_rev_s`` and no interaction (the tick's own
    #: default; entry points resolve None to the default preset before building a config).
    exercise: dict[str, Any] | str | None = None
    #: mode "probe": {"orientations_rad": [...] in visiting order, "revolutions": R,
    #: "settle_revolutions": S}; see ProbeSchedule.
    probe: dict[str, Any] | None = None
    #: The seeker that optimises θ (registry backend.control.seekers) and its settings; ``esc``
    #: holds the classic seeker's parameters. ``seeker_seed``: a landscape probe's result.
    seeker: str = DEFAULT_SEEKER
    seeker_params: dict[str, Any] = field(default_factory=dict)
    seeker_seed: dict[str, Any] | None = None
    #: What the seeker maximises (registry backend.control.objectives; default the paper's J)
    #: and its settings.
    objective: str = DEFAULT_OBJECTIVE
    objective_params: dict[str, Any] = field(default_factory=dict)

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> TrialConfig:
        known = {f.name for f in fields(cls)}
        unknown = set(d) - known
        if unknown:
            raise TrialConfigError(
                sorted(unknown)[0], f"unknown field; accepted: {', '.join(sorted(known))}"
            )
        cfg = cls(**{k: v for k, v in d.items() if k != "esc"})
        esc = dict(d.get("esc") or {})
        for k in esc:
            if k not in ESC_FIELDS:
                raise TrialConfigError(f"esc.{k}", f"unknown ESC field; accepted: {', '.join(ESC_FIELDS)}")
        cfg.esc = esc  # defaults filled in and checked by validate (the settings model)
        cfg.validate()
        return cfg

    def validate(self) -> None:
        try:
            self.weights = tuple(float(w) for w in validate_weights(self.weights))
        except ValueError as exc:
            raise TrialConfigError("weights", str(exc)) from exc
        try:
            trial_settings.setting("theta0_deg").check(self.theta0_rad, rt=True)
            trial_settings.setting("max_duration_s").check(self.max_duration_s)
        except trial_settings.SettingError as exc:
            raise TrialConfigError(exc.field, exc.message) from exc
        if self.objective_units not in ("volts", "mvc"):
            raise TrialConfigError(
                "objective_units", f"must be 'volts' or 'mvc', got {self.objective_units!r}"
            )
        if self.objective_units == "mvc":
            self.emg_normalization()
        if self.mode not in ("esc", "fixed", "probe"):
            raise TrialConfigError("mode", f"must be 'esc', 'fixed' or 'probe', got {self.mode!r}")
        if self.exercise is not None:
            try:
                ex = resolve_exercise(self.exercise)
            except ExerciseError as exc:
                raise TrialConfigError(exc.field, str(exc).split(": ", 1)[1]) from exc
            self.exercise = ex.to_dict()
            self.t_rev_s = ex.period_s
        if self.mode == "probe":
            self._validate_probe()
        try:
            trial_settings.setting("t_rev_s").check(self.t_rev_s)
            self.esc = trial_settings.check_esc(self.esc, self.t_rev_s, k_scale=self._k_scale())
        except trial_settings.SettingError as exc:
            raise TrialConfigError(exc.field, exc.message) from exc
        self.esc_params(1.0 / EMG_RATE_HZ)  # raises on invalid ESC parameters
        try:
            self.seeker_params = validate_params(self.seeker, self.seeker_params)
        except SeekerParamError as exc:
            raise TrialConfigError(exc.field, str(exc).split(": ", 1)[1]) from exc
        try:
            self.objective_params = validate_objective_params(self.objective, self.objective_params)
        except ObjectiveParamError as exc:
            raise TrialConfigError(exc.field, str(exc).split(": ", 1)[1]) from exc

    def _k_scale(self) -> float:
        """S of a %MVC trial (its k is k_volts · S, S = Σw(mvc − rest)/Σw), 1 for volts."""
        n = self.emg_normalization()
        if n is None:
            return 1.0
        return trial_settings.mvc_k_scale(self.weights, n.rest_v, n.mvc_v)

    def _validate_probe(self) -> None:
        p = self.probe
        if not isinstance(p, dict) or "orientations_rad" not in p:
            raise TrialConfigError("probe", "mode 'probe' needs {'orientations_rad': [...], 'revolutions': R}")
        try:
            ths = [float(x) for x in p["orientations_rad"]]
        except (TypeError, ValueError):
            raise TrialConfigError("probe.orientations_rad", "must be a list of angles (rad)") from None
        if not (5 <= len(ths) <= 36) or not all(math.isfinite(x) and -HALF_PI < x <= HALF_PI for x in ths):
            raise TrialConfigError("probe.orientations_rad", "must hold 5..36 angles in (-pi/2, pi/2]")
        revs = p.get("revolutions", 3)
        settle = p.get("settle_revolutions", 1)
        if isinstance(revs, bool) or not isinstance(revs, int) or not 1 <= revs <= 50:
            raise TrialConfigError("probe.revolutions", f"must be an integer in 1..50, got {revs!r}")
        if isinstance(settle, bool) or not isinstance(settle, int | float) or not 1 <= settle <= 10:
            raise TrialConfigError("probe.settle_revolutions", f"must be in [1, 10] revolutions, got {settle!r}")
        self.probe = {"orientations_rad": ths, "revolutions": int(revs), "settle_revolutions": float(settle)}

    def exercise_settings(self) -> Exercise | None:
        """The resolved exercise, or None (the paper's ellipse, no interaction)."""
        return None if self.exercise is None else resolve_exercise(self.exercise)

    def emg_normalization(self) -> Normalization | None:
        """The EMG chain's normalisation for ``objective_units == "mvc"`` (None for volts)."""
        if self.objective_units != "mvc":
            return None
        n = self.normalization
        if not isinstance(n, dict) or "rest_v" not in n or "mvc_v" not in n:
            raise TrialConfigError(
                "normalization", "objective_units 'mvc' needs {'rest_v': [4 volts], 'mvc_v': [4 volts]}"
            )
        try:
            return Normalization(np.asarray(n["rest_v"], dtype=float), np.asarray(n["mvc_v"], dtype=float))
        except (ValueError, TypeError) as exc:
            raise TrialConfigError("normalization", str(exc)) from exc

    def esc_params(self, dt_s: float) -> EscParams:
        try:
            return EscParams(
                a=self.esc["a"],
                omega=self.esc["omega"],
                omega_l=self.esc["omega_l"],
                omega_h=self.esc["omega_h"],
                k=self.esc["k"],
                dt=dt_s,
                theta0=self.theta0_rad,
                phase=self.esc.get("phase", 0.0),
                warmup_s=0.0,  # the tick starts the seeker only after its warm-up revolution(s)
            )
        except ValueError as exc:
            raise TrialConfigError("esc", str(exc)) from exc

    def to_dict(self) -> dict[str, Any]:
        return {
            "trial_id": self.trial_id,
            "weights": list(self.weights),
            "theta0_rad": self.theta0_rad,
            "max_duration_s": self.max_duration_s,
            "stop_on_convergence": self.stop_on_convergence,
            "t_rev_s": self.t_rev_s,
            "esc": dict(self.esc),
            "mode": self.mode,
            "objective_units": self.objective_units,
            "normalization": self.normalization,
            "exercise": self.exercise,
            "probe": self.probe,
            "seeker": self.seeker,
            "seeker_params": dict(self.seeker_params),
            "seeker_seed": self.seeker_seed,
            "objective": self.objective,
            "objective_params": dict(self.objective_params),
        }



class RunSettings(Protocol):
    """The loop-wide settings a run reads (:class:`backend.rt.tick.TickSettings` has them)."""

    emg_rate_hz: float
    output_cutoff_hz: float
    esc_start_revolutions: float
    convergence_arm_after_lpf: bool
    convergence_band_rad: float
    convergence_hold_s: float


class ProbeSchedule:
    """Mode "probe": θ held at each orientation in turn; whole revolutions of J measured there.

    An orientation is reached when the rate-limited θ shown equals it; the subject then tracks
    ``settle_revolutions`` there (the objective's window then holds only this orientation) before
    ``revolutions`` whole revolutions are each recorded as the window's mean J at the
    revolution's end. :attr:`theta_hat` is the orientation reported as the estimate: θ0 until the
    first orientation is done, then the orientation being measured."""

    def __init__(self, cfg: TrialConfig, dt: float) -> None:
        assert cfg.probe is not None
        self.targets: list[float] = list(cfg.probe["orientations_rad"])
        self.revolutions = int(cfg.probe["revolutions"])
        self.settle_s = float(cfg.probe["settle_revolutions"]) * cfg.t_rev_s
        self.t_rev_s = cfg.t_rev_s
        self._half_dt = 0.5 * dt
        self.theta_hat = cfg.theta0_rad
        self.i = 0  # orientation being visited
        self.phase = 0  # 0 moving to the target, 1 settling, 2 measuring
        self.mark = 0.0  # time the current phase (or revolution) ends
        self.count = 0  # revolutions measured at this orientation
        self.done = False
        self.theta: list[float] = []  # one (θ, t, J) per measured revolution
        self.t: list[float] = []
        self.J: list[float] = []

    @property
    def complete(self) -> bool:
        return self.i >= len(self.targets)

    def step(self, t: float, theta: float, j: float, window_full: bool) -> float:
        """θ command at trial time ``t``, with ``theta`` shown and ``j`` the latest J."""
        i = self.i
        targets = self.targets
        if i >= len(targets):
            return self.theta_hat
        target = targets[i]
        ph = self.phase
        if ph == 0:
            d = target - theta
            d -= math.pi * round(d / math.pi)
            if abs(d) < 1e-9:
                self.phase = 1
                self.mark = t + self.settle_s
        elif ph == 1:
            if t >= self.mark - self._half_dt:
                self.phase = 2
                self.mark = t + self.t_rev_s
                self.count = 0
        elif t >= self.mark - self._half_dt:
            if window_full and math.isfinite(j):
                self.theta.append(target)
                self.t.append(t)
                self.J.append(j)
            self.count += 1
            self.mark += self.t_rev_s
            if self.count >= self.revolutions:
                self.i = i = i + 1
                self.phase = 0
                if i >= len(targets):
                    self.done = True
                    return self.theta_hat
                self.theta_hat = targets[i]
                return targets[i]
        return target

    def result(self, orientations_rad: list[float]) -> dict[str, Any]:
        return {
            "theta_rad": list(self.theta),
            "t_s": list(self.t),
            "J": list(self.J),
            "orientations_rad": list(orientations_rad),
            "complete": self.complete,
        }


class RunningTrial:
    """The state of one running trial (see the module docstring).

    Read by the tick on every sample: :attr:`t` (trial time, s), :attr:`J`, :attr:`J_f`,
    :attr:`theta_hat`, :attr:`esc` (the seeker once it has started, else None),
    :attr:`converged_sent`, :attr:`probe`, :attr:`detector`; the tick adds to :attr:`esc_hold`
    (samples the seeker held) and to the tracking sums :attr:`track_sq`, :attr:`track_n`."""

    def __init__(self, cfg: TrialConfig, settings: RunSettings,
                 emit: Callable[..., None]) -> None:
        s = settings
        self.cfg = cfg
        self.dt = dt = 1.0 / s.emg_rate_hz
        self._emit = emit
        self.objective: TrialObjective = build_objective(cfg.objective, ObjectiveContext(
            cfg.weights, s.emg_rate_hz, cfg.t_rev_s, s.output_cutoff_hz, cfg.objective_units), cfg.objective_params)
        self.esc: Any = None  # the running seeker (backend.control.seekers.Seeker)
        self._seek_raw = False  # the seeker takes the unfiltered revolution mean J
        # The seeker starts after its warm-up revolution(s) at θ0; the convergence criterion is
        # armed one low-pass time constant (1/ω_l, per seeker) after that.
        self._esc_pending = cfg.mode == "esc"
        self._esc_start_s = cfg.t_rev_s * s.esc_start_revolutions
        self._conv_arm_s = self._esc_start_s + (
            get_spec(cfg.seeker).arm_delay_s(cfg.esc, cfg.seeker_params) if s.convergence_arm_after_lpf else 0.0
        )
        self.revlog: RevolutionLog | None = RevolutionLog(int(round(cfg.t_rev_s * s.emg_rate_hz)), cfg.theta0_rad) \
            if cfg.mode == "esc" else None
        self.detector = ConvergenceDetector(band_rad=s.convergence_band_rad, hold_s=s.convergence_hold_s)
        # the longest stretch before a declaration, so no sample in the loop grows the rings
        self.detector.reserve(int(math.ceil(s.convergence_hold_s / dt)) + 2)
        self.probe: ProbeSchedule | None = ProbeSchedule(cfg, dt) if cfg.mode == "probe" and cfg.probe else None
        # θ shown is not set here: the tick's rate limiter turns the ellipse to θ0, so the cursor
        # never jumps under the subject's hand
        self.theta_hat = cfg.theta0_rad
        # statistics
        self.t = 0.0
        self.J = self.J_f = 0.0
        self.track_sq = 0.0
        self.track_n = 0
        self.j_sum = 0.0
        self.j_n = 0
        self.samples = 0
        self.esc_hold = 0
        self.converged_sent = False

    def sample(self, sample_ok: bool, act: list[float], theta: float) -> float:
        """One EMG period: the objective on ``act`` (the sample's activations, plain floats; not
        used when ``sample_ok`` is False), the seeker or the probe, the convergence criterion.
        ``theta`` is the orientation shown (before this sample's limiting); returns the
        orientation commanded."""
        esc = self.esc
        obj = self.objective
        self.t = t = self.t + self.dt
        self.samples += 1
        if sample_ok:
            self.J, self.J_f = j, j_f = obj.step(act)
            if obj.window_full:
                self.j_sum += j
                self.j_n += 1
                if self.revlog is not None:
                    self.revlog.add(t, theta, j, self.theta_hat)
        elif self.revlog is not None:
            self.revlog.drop_partial()
        if esc is None and self._esc_pending and t >= self._esc_start_s and obj.window_full:
            # The seeker starts once the window holds a whole revolution of motion: its
            # filters then start at the steady state of a meaningful J (no start-up kick).
            tr = self.cfg
            self.esc = esc = build_seeker(tr.seeker, SeekerContext(self.dt, tr.theta0_rad, tr.t_rev_s, tr.esc,
                                                                   tr.seeker_seed), tr.seeker_params)
            self._seek_raw = not esc.uses_filtered_j
            self._esc_pending = False
        probe = self.probe
        if probe is not None:
            theta_cmd = probe.step(t, theta, self.J, obj.window_full)
            self.theta_hat = probe.theta_hat
        elif esc is None:  # fixed orientation, or the seeker has not started yet
            theta_cmd = self.theta_hat
        else:
            # a missing or invalid sample holds the seeker: adaptation frozen, dither continues
            theta_cmd = esc.step((self.J if self._seek_raw else self.J_f) if sample_ok else math.nan, theta)
            self.theta_hat = esc.theta_hat
        # The criterion watches the seeker once its gradient estimate has had one low-pass time
        # constant (1/ω_l) to respond: before that, θ̂ standing still says nothing about an optimum.
        if (esc is not None and t >= self._conv_arm_s
                and self.detector.update(t, self.theta_hat) and not self.converged_sent):
            self.converged_sent = True
            det = self.detector
            self._emit(
                "converged",
                trial_id=self.cfg.trial_id,
                t_s=t,
                solution_rad=det.solution_rad,
                declared_at_s=det.declared_at_s,
                window_start_s=det.window_start_s,
            )
        return theta_cmd

    def end_status(self) -> str | None:
        """"converged" (when the trial stops on convergence), "completed" (the probe is done or
        the maximum duration reached), or None while it goes on."""
        cfg = self.cfg
        if cfg.stop_on_convergence and self.detector.converged:
            return "converged"
        if (self.probe is not None and self.probe.complete) or self.t >= cfg.max_duration_s - 0.5 * self.dt:
            return "completed"
        return None

    def result(self, interaction: tuple[float, float] | None = None, *,
               defer_evidence: bool = False) -> dict[str, Any]:
        """The trial's result; ``interaction`` = (work J, peak force N) of the exercise's
        interaction over the trial (measured by the tick's robot cycle), reported with the exercise.
        ``defer_evidence``: the ``evidence`` block holds the fit's inputs only
        (:func:`backend.control.evidence.deferred_evidence`), for the consumer of the result to
        complete (:func:`~backend.control.evidence.complete_evidence`); the RT process uses it."""
        cfg = self.cfg
        det = self.detector
        converged = bool(det.converged)
        result: dict[str, Any] = {
            "solution_rad": det.solution_rad if converged else None,
            "convergence_time_s": det.declared_at_s if converged else None,
            "converged": converged,
            "final_theta_rad": self.theta_hat,
            "rms_tracking_error_m": math.sqrt(self.track_sq / self.track_n) if self.track_n else None,
            "mean_J": self.j_sum / self.j_n if self.j_n else None,
            "duration_s": self.t,
            "samples": self.samples,
            "esc_hold_samples": self.esc_hold,
            "objective": cfg.objective,
        }
        extra = get_objective_spec(cfg.objective).outputs[2:]  # outputs beyond J, J_f: last values
        if extra:
            result["objective_outputs"] = {o.name: float(getattr(self.objective, o.name, math.nan)) for o in extra}
        if self.revlog is not None:
            result["seeker"] = cfg.seeker
            result["evidence"] = (deferred_evidence if defer_evidence else trial_evidence)(
                self.revlog, cfg.theta0_rad, result["solution_rad"], self.theta_hat, converged)
            est = self.esc.estimate() if self.esc is not None else None
            if est is not None:
                result["seeker_estimate"] = est
        if cfg.exercise is not None:
            result["exercise"] = cfg.exercise
            work, force_max = interaction if interaction is not None else (0.0, 0.0)
            result["interaction_work_j"] = work
            result["interaction_force_max_n"] = force_max
        if cfg.mode == "probe":
            orientations = list(cfg.probe["orientations_rad"]) if cfg.probe else []
            result["probe"] = self.probe.result(orientations) if self.probe is not None else {
                "theta_rad": [], "t_s": [], "J": [], "orientations_rad": orientations, "complete": True}
        return result
