"""The tick: one pass of the loop, read → process → decide → write → publish.

The same :class:`Tick` runs in the real-time process (paced by the wall clock, one EMG period per
call) and headless (a virtual clock, as fast as the machine allows, usually one robot period per
call). Real time is a pacing policy, not a different code path.

Rates: EMG, objective and ESC at the EMG rate (2 kHz); robot I/O at the robot rate (500 Hz, every
``decimation``-th sample). A call of :meth:`Tick.step` processes ``block`` EMG periods; ``block``
is 1 or the decimation, so robot I/O falls on the first sample of a block.

Everything the loop obeys arrives through :meth:`Tick.command` (between steps); everything it
produces goes into ``rows`` (telemetry, see :mod:`core.telemetry`) and the event list
(:meth:`Tick.drain_events`). Nothing in :meth:`step` logs, blocks or touches a database.
"""

from __future__ import annotations

import contextlib
import math
import time
from dataclasses import dataclass, field, fields, replace
from typing import Any

import numpy as np

from backend.control import settings as trial_settings
from backend.control.convergence import ConvergenceDetector
from backend.control.emg import EmgChain, EmgChainConfig, Normalization
from backend.control.esc import EscParams
from backend.control.evidence import RevolutionLog, trial_evidence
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
from backend.control.robot import InteractionLaw, PdGravityController
from backend.control.seekers import (
    DEFAULT_SEEKER,
    SeekerContext,
    SeekerParamError,
    build_seeker,
    get_spec,
    validate_params,
)
from backend.control.trajectory import Ellipse, EllipseTrajectory
from backend.rt.safety import SafetyLimits, SafetySupervisor
from core.constants import EMG_RATE_HZ, ROBOT_RATE_HZ, T_REV_S
from core.errors import ConfigurationError, InputError
from core.geometry import DisplayPlane
from core.telemetry import FIELDS, ROW_WIDTH, SafetyFlag, TelemetryLayout, layout
from hardware.interfaces import DeviceState, IoStatus, Rig, SubjectHooks

HALF_PI = 0.5 * math.pi

# Plain ints for the flag bits: IntFlag arithmetic costs microseconds per operation in the loop.
_F_SAT = int(SafetyFlag.TORQUE_SATURATED)
_F_EMG_TIMEOUT = int(SafetyFlag.EMG_TIMEOUT)
_F_EMG_INVALID = int(SafetyFlag.EMG_INVALID)
_F_EMG_FAULT = int(SafetyFlag.EMG_FAULT)
_F_ESC_HOLD = int(SafetyFlag.ESC_HOLD)
_F_RATE = int(SafetyFlag.THETA_RATE_LIMITED)
# Tick.step builds every telemetry row as one tuple in this field order (see core.telemetry).
_ROW_ORDER = ("t_s", "emg_v", "act_v", "J", "J_f", "theta_rad", "theta_hat_rad", "p_m", "p_des_m",
              "q_rad", "dq_rad_s", "tau_nm", "flags", "trial_id", "converged", "weights")
assert list(FIELDS) == list(_ROW_ORDER) and FIELDS["weights"].stop == ROW_WIDTH
assert all(FIELDS[a].stop == FIELDS[b].start for a, b in zip(_ROW_ORDER, _ROW_ORDER[1:], strict=False))
assert FIELDS["emg_v"].stop - FIELDS["emg_v"].start == 4 and FIELDS["p_m"].stop - FIELDS["p_m"].start == 2

def _joint_count(rig: Rig, model: Any) -> int:
    """The robot's joint count: its model's (``RobotModel.n_joints``), which the driver's
    (``Robot.n_joints``) must equal."""
    n_model = getattr(model, "n_joints", None)
    n_robot = getattr(rig.robot, "n_joints", None)
    if not isinstance(n_model, int) or n_model < 1:
        raise ConfigurationError(f"rig.robot_model.n_joints must be an integer >= 1, got {n_model!r}")
    if n_robot != n_model:
        raise ConfigurationError(
            f"rig.robot.n_joints ({n_robot!r}, {type(rig.robot).__name__}) differs from "
            f"rig.robot_model.n_joints ({n_model}, {type(model).__name__})")
    return n_model


def _jdq(j0: list[float], j1: list[float], j2: list[float], dq: list[float]) -> tuple[float, float, float]:
    """``J · dq`` for any joint count, summed in joint order (the 4-joint path's terms and order)."""
    vx = j0[0] * dq[0]
    vy = j1[0] * dq[0]
    vz = j2[0] * dq[0]
    for i in range(1, len(dq)):
        d = dq[i]
        vx += j0[i] * d
        vy += j1[i] * d
        vz += j2[i] * d
    return vx, vy, vz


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
    #: "settle_revolutions": S}; see Tick._probe_sample.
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


@dataclass
class TickSettings:
    """Loop-wide settings (rates, ellipse, filters, limits)."""

    emg_rate_hz: float = EMG_RATE_HZ
    robot_rate_hz: float = ROBOT_RATE_HZ
    ellipse: Ellipse = field(default_factory=Ellipse)
    emg: EmgChainConfig | None = None
    output_cutoff_hz: float = 1.0
    #: The cursor's speed ramps up (trial start) and down (trial end) smoothly over this time (s).
    cursor_ramp_s: float = 1.0
    #: Bound on how fast the subject sees θ change (our default where the paper is silent: 30°/s).
    theta_rate_limit_rad_s: float = trial_settings.THETA_RATE_LIMIT_RAD_S
    #: ESC warm-up: the seeker starts after this many revolutions at θ0 (the objective's window
    #: must hold whole revolutions of motion before J means anything).
    esc_start_revolutions: float = 1.0
    #: Arm the convergence criterion one ESC low-pass time constant (1/ω_l) after the seeker
    #: starts (see Tick._trial_sample); False arms it at once.
    convergence_arm_after_lpf: bool = True
    convergence_band_rad: float = math.radians(10.0)
    convergence_hold_s: float = 10.0
    safety: SafetyLimits = field(default_factory=SafetyLimits)
    #: PD gains (libbarrett defaults) with J1, J2 free (paper: PD holds J3, J4 only).
    kp: tuple[float, ...] = (0.0, 0.0, 600.0, 500.0)
    kd: tuple[float, ...] = (0.0, 0.0, 10.0, 2.5)
    #: Objective extra-output columns (``obj_extra``) at the end of every telemetry row: the
    #: running objective's outputs beyond J, J_f fill them in declared order (0: none, the rows
    #: are ``core.telemetry.layout(n_joints, 0)``).
    obj_extra_slots: int = 0
    #: After a reset (and at the first robot read), the held posture is blended from where the
    #: arm is to ``q_des`` over this time (s, quintic profile) instead of snapping back under the
    #: full PD gains; 0 switches the soft engagement off.
    engage_s: float = 2.0
    #: Optional Cartesian pull toward P_des (N/m, N·s/m); 0 = the paper's passive robot.
    assist_k_n_m: float = 0.0
    assist_b_n_s_m: float = 0.0

    def __post_init__(self) -> None:
        if not (math.isfinite(self.engage_s) and self.engage_s >= 0.0):
            raise ValueError(f"engage_s must be a finite number of seconds >= 0 (0 = off), got {self.engage_s!r}")
        n = self.obj_extra_slots
        if isinstance(n, bool) or not isinstance(n, int) or not 0 <= n <= 16:
            raise ConfigurationError(f"obj_extra_slots must be an integer in [0, 16], got {n!r}")


class Tick:
    """The loop body. See the module docstring."""

    # per-trial accumulators (set by _reset_trial_stats)
    t_trial: float
    J: float
    J_f: float
    _track_sq: float
    _track_n: int
    _j_sum: float
    _j_n: int
    _samples: int
    _emg_flagged: int
    _converged_sent: bool

    def __init__(self, rig: Rig, settings: TickSettings | None = None, block: int = 1) -> None:
        self.rig = rig
        self.settings = s = settings or TickSettings()
        self.dt = 1.0 / s.emg_rate_hz
        ratio = s.emg_rate_hz / s.robot_rate_hz
        self.decimation = int(round(ratio))
        if abs(ratio - self.decimation) > 1e-9 or self.decimation < 1:
            raise ValueError(
                f"EMG rate {s.emg_rate_hz} Hz must be an integer multiple of the robot rate "
                f"{s.robot_rate_hz} Hz"
            )
        if block not in (1, self.decimation):
            raise ValueError(f"block must be 1 or {self.decimation} (the decimation), got {block}")
        self.block = block

        model: Any = rig.robot_model
        if model is None:
            from hardware.wam.model import WamModel

            model = WamModel()
        self.model: Any = model
        n_joints = _joint_count(rig, model)
        self.n_joints = n_joints
        for name, vals in (("kp", s.kp), ("kd", s.kd), ("safety.tau_limit_nm", s.safety.tau_limit_nm),
                           ("safety.dq_fault_rad_s", s.safety.dq_fault_rad_s)):
            if len(vals) != n_joints:
                raise ConfigurationError(
                    f"TickSettings.{name} has {len(vals)} values but the robot {type(rig.robot).__name__} "
                    f"has {n_joints} joints (one value per joint)")
        #: the telemetry row's fields for this robot and the objective extra-output slots
        self.layout: TelemetryLayout = layout(n_joints, s.obj_extra_slots)
        plane: Any = rig.display_plane
        if plane is None:
            from hardware.wam.model import ellipse_center_w

            plane = DisplayPlane(center_w=ellipse_center_w())
        self.plane: DisplayPlane = plane
        self._u = np.asarray(plane.u_w, dtype=np.float64)
        self._v = np.asarray(plane.v_w, dtype=np.float64)
        self._c = np.asarray(plane.center_w, dtype=np.float64)
        self._n = np.cross(self._u, self._v)
        q_des: Any = rig.q_des
        if q_des is None:
            from hardware.wam.model import NOMINAL_Q

            q_des = NOMINAL_Q
        self.q_des = np.asarray(q_des, dtype=float)
        if self.q_des.shape != (n_joints,):
            raise ConfigurationError(f"rig.q_des has shape {self.q_des.shape}, the robot has {n_joints} joints")
        subject = rig.subject
        if subject is not None and not isinstance(subject, SubjectHooks):
            missing = [h for h in ("set_effort_override", "set_fatigue_enabled", "rest", "clear_fatigue")
                       if not callable(getattr(subject, h, None))]
            raise ConfigurationError(f"rig.subject lacks the subject hooks {missing} (SubjectHooks)")
        self._subject: SubjectHooks | None = subject
        self.controller = PdGravityController(
            kp=np.asarray(s.kp, float),
            kd=np.asarray(s.kd, float),
            q_des=self.q_des,
            gravity=model.gravity,
            tau_limit_nm=np.asarray(s.safety.tau_limit_nm, float),
            assist_stiffness_n_m=s.assist_k_n_m,
            assist_damping_n_s_m=s.assist_b_n_s_m,
        )
        emg_cfg = s.emg or EmgChainConfig(fs_hz=s.emg_rate_hz, n_channels=rig.emg.n_channels)
        self.chain = EmgChain(emg_cfg)
        self.safety = SafetySupervisor(s.safety)
        self.trajectory = EllipseTrajectory(s.ellipse)

        self._theta_step_max = s.theta_rate_limit_rad_s * self.dt
        self._emg_sat_v = s.safety.emg_saturation_v
        self._emg_timeout_s = s.safety.emg_timeout_s
        self._ramp_rate = self.dt / s.cursor_ramp_s if s.cursor_ramp_s > 0 else 1.0
        self._cursor_x = 0.0  # cursor speed as a fraction of the revolution speed
        self.rows = np.zeros((block, self.layout.width), dtype=np.float64)
        self.row = self.rows[-1]
        self.events: list[dict[str, Any]] = []

        # loop state
        self.k = 0  # EMG samples processed since start
        self.t_loop = 0.0
        self.q = self.q_des.copy()
        self.dq = np.zeros(n_joints)
        self._engage_pending = s.engage_s > 0.0  # soft engagement at the next good robot read
        self._engage_k = 0  # robot cycles into the engagement
        self._engage_n = max(1, int(round(s.engage_s * s.robot_rate_hz)))
        self.tau = np.zeros(n_joints)
        self._robot_part_l: list[float] = [0.0] * (3 * n_joints)  # q, dq, τ as published in every row
        self.depth_m = 0.0  # end-effector distance from the display plane (m)
        self.p_uv = np.zeros(2)
        self._p_uv_l: list[float] = [0.0, 0.0]
        self.p_des = self.trajectory.position(0.0)
        self._p_des_l: list[float] = self.p_des.tolist()
        self.act = np.zeros(rig.emg.n_channels)
        self._act_l: list[float] = self.act.tolist()
        self.emg_last = np.zeros(rig.emg.n_channels)
        self._emg_last_l: list[float] = self.emg_last.tolist()
        self.theta = 0.0  # orientation shown to the subject (rate-limited), rad
        self.flags = 0
        self.display_message: str | None = None
        self.fault: str | None = None
        self.shutdown_requested = False
        self._sat_this_cycle = False

        # trial state
        self.trial: TrialConfig | None = None
        self.objective: TrialObjective | None = None
        self.esc: Any = None  # the running seeker (backend.control.seekers.Seeker)
        self._seek_raw = False  # the seeker takes the unfiltered revolution mean J
        self._revlog: RevolutionLog | None = None
        self.detector: ConvergenceDetector | None = None
        self.theta_hat = 0.0
        # exercise interaction (resist/assist): the law, its fade in [0, 1] and fade step per
        # robot cycle (+ fading in, - fading out), the force delivered last cycle (display plane)
        self._ilaw = InteractionLaw(hard_cap_n=s.safety.interaction_force_max_n)
        self._u_l: list[float] = self._u.tolist()
        self._v_l: list[float] = self._v.tolist()
        self._ifade = 0.0
        self._ifade_step = 0.0
        self.interaction_force_uv = [0.0, 0.0]
        self._probe_theta: list[float] = []
        self._probe_targets: list[float] = []
        self._probe_done = False
        self._reset_trial_stats()
        self._esc_pending = False
        self._esc_start_s = 0.0
        self._conv_arm_s = 0.0
        self.last_result: dict[str, Any] | None = None
        self._extra_names: tuple[str, ...] = ()  # objective outputs in the obj_extra slots
        self._extra_idle: tuple[float, ...] = (math.nan,) * self.layout.extra_slots

        self._activate_devices()

    # ------------------------------------------------------------------ devices
    def _activate_devices(self) -> None:
        robot, emg = self.rig.robot, self.rig.emg
        if robot.state is DeviceState.UNCONFIGURED:
            robot.configure()
        if robot.state is DeviceState.INACTIVE:
            robot.activate()
        if emg.state in (DeviceState.UNCONFIGURED, DeviceState.INACTIVE):
            emg.start()

    def close(self) -> None:
        """Stop the EMG source and put the robot to rest; closing never raises."""
        with contextlib.suppress(Exception):
            self.rig.emg.stop()
        with contextlib.suppress(Exception):
            self.rig.robot.deactivate()
        with contextlib.suppress(Exception):
            self.rig.robot.close()

    # ------------------------------------------------------------------ the loop body
    def step(self) -> None:
        """Process ``block`` EMG periods: read → process → decide → write → publish."""
        rig = self.rig
        dt = self.dt
        block = self.block
        rows = self.rows
        trial = self.trial

        # -- robot cycle (read, safety, control law, write) on the first sample of the block
        if self.k % self.decimation == 0:
            self._robot_cycle()
            if rig.display is not None:
                rig.display.show(self.t_loop, self.p_des, self.theta)
            trial = self.trial  # a safety trip in the robot cycle may have ended the trial

        # -- EMG read
        status, samples = rig.emg.read(block)
        n_new = samples.shape[0] if status is IoStatus.OK else 0
        flags_emg = 0
        if status is not IoStatus.OK:
            flags_emg |= _F_EMG_FAULT
            if self.fault is None:
                self.fault = f"EMG source: {rig.emg.fault_reason() or status.name}"
        env = None
        valid: np.ndarray | None = None  # per-sample validity, computed only when one is invalid
        samples_l: list[list[float]] = samples.tolist() if n_new else []
        if n_new:
            # NaN fails the comparisons, so this also rejects non-finite samples
            lim = self._emg_sat_v
            all_valid = True
            for sample in samples_l:
                for v in sample:
                    if not -lim < v < lim:
                        all_valid = False
                        break
                if not all_valid:
                    break
            if all_valid:
                env = self.chain.step(samples[0]) if n_new == 1 else self.chain.process(samples)
            else:
                valid = (np.abs(samples) < lim).all(axis=1)
                flags_emg |= _F_EMG_INVALID
                self.safety.emg_invalid_count += int((~valid).sum())
                good = samples[valid]
                if good.shape[0]:
                    env_good = self.chain.process(good)
                    env = np.empty((n_new, samples.shape[1]))
                    env[valid] = env_good
                    env[~valid] = np.nan
                else:
                    env = np.full((n_new, samples.shape[1]), np.nan)

        safety = self.safety
        base_flags = safety.latched_flags | flags_emg | (_F_SAT if self._sat_this_cycle else 0)
        emg_timeout = self._emg_timeout_s
        # Rows are built as plain-float tuples and written in one assignment at the end: numpy
        # item and slice writes cost far more per value than building the tuples.
        env_l: list[list[float]] = []
        if env is not None:
            env_l = env.tolist() if env.ndim == 2 else [env.tolist()]
        rp_l = self._robot_part_l
        p_uv0, p_uv1 = self._p_uv_l
        emg_l = self._emg_last_l
        act_l = self._act_l
        j_act = -1  # the last sample whose envelope was taken
        if trial is not None:
            # _check_trial_end's tests, evaluated here to skip the call on all other samples
            t_end = trial.max_duration_s - 0.5 * dt
            det = self.detector if trial.stop_on_convergence else None
            probe_on = bool(self._probe_targets)
        out: list[tuple[float, ...]] = []
        nx = self.layout.extra_slots  # objective extra-output slots (0: the rows end at weights)
        if nx:
            x_idle = self._extra_idle
            x_names = self._extra_names
            x_pad = x_idle[len(x_names):]
        k = self.k
        for j in range(block):
            k += 1
            self.k = k
            self.t_loop = t_loop = k * dt
            # one EMG sample per period; missing ones leave the envelope where it was
            sample_ok = False
            if j < n_new:
                emg_l = samples_l[j]
                if env is not None and (valid is None or valid[j]):
                    act_l = env_l[j]
                    j_act = j
                    safety.last_emg_t = t_loop
                    sample_ok = True
            flags = base_flags
            if t_loop - safety.last_emg_t > emg_timeout:
                flags |= _F_EMG_TIMEOUT
            # The cursor speeds up smoothly when a trial starts and slows down smoothly when it
            # ends: a dot that starts or stops dead jerks the subject's hand (and the robot).
            x = self._cursor_x
            if trial is not None:
                if x < 1.0:
                    x = min(1.0, x + self._ramp_rate)
            elif x > 0.0:
                x = max(0.0, x - self._ramp_rate)
            if x > 0.0:
                self._cursor_x = x
                self.p_des = self.trajectory.step(dt * x * x * (3.0 - 2.0 * x), self.theta)
                self._p_des_l = self.p_des.tolist()
            p_des0, p_des1 = self._p_des_l
            if trial is not None:
                self._trial_sample(sample_ok and not (flags & (_F_EMG_TIMEOUT | _F_EMG_FAULT)), act_l)
                flags |= self.flags
                esc = self.esc
                if esc is not None and esc.holding:
                    flags |= _F_ESC_HOLD
                    self._emg_flagged += 1
                if j == 0:
                    # tracking error at the robot rate (P is updated there)
                    ex = p_uv0 - p_des0
                    ey = p_uv1 - p_des1
                    self._track_sq += ex * ex + ey * ey
                    self._track_n += 1
                if nx:
                    obj = self.objective
                    out.append((self.t_trial, *emg_l, *act_l, self.J, self.J_f,
                                self.theta, self.theta_hat, p_uv0, p_uv1, p_des0, p_des1, *rp_l,
                                flags, trial.trial_id, 1.0 if self._converged_sent else 0.0,
                                *trial.weights, *[getattr(obj, n) for n in x_names], *x_pad))
                else:
                    out.append((self.t_trial, *emg_l, *act_l, self.J, self.J_f,
                                self.theta, self.theta_hat, p_uv0, p_uv1, p_des0, p_des1, *rp_l,
                                flags, trial.trial_id, 1.0 if self._converged_sent else 0.0,
                                *trial.weights))
                if self.t_trial >= t_end or (det is not None and det.converged) or (probe_on and self._probe_done):
                    self._check_trial_end()
                    trial = self.trial
            else:
                out.append((t_loop, *emg_l, *act_l, self.J, self.J_f,
                            self.theta, self.theta_hat, p_uv0, p_uv1, p_des0, p_des1, *rp_l,
                            flags, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, *x_idle) if nx else
                           (t_loop, *emg_l, *act_l, self.J, self.J_f,
                            self.theta, self.theta_hat, p_uv0, p_uv1, p_des0, p_des1, *rp_l,
                            flags, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0))
        if n_new:
            self.emg_last = samples[n_new - 1]
            self._emg_last_l = emg_l
        if j_act >= 0:
            assert env is not None
            self.act = env[j_act] if env.ndim == 2 else env
            self._act_l = act_l
        rows[:] = out

    # ------------------------------------------------------------------ pieces of the step
    def _robot_cycle(self) -> None:
        rig = self.rig
        safety = self.safety
        status, st = rig.robot.read()
        if status is IoStatus.OK:
            safety.robot_read_ok()
            self.q[:] = st.q_rad
            self.dq[:] = st.dq_rad_s
            if self._engage_pending and not safety.latched:
                self._begin_engage()
        elif not safety.latched:
            safety.robot_read_failed(status is IoStatus.FAULT, rig.robot.fault_reason())
            if safety.latched:
                self._on_safety_trip()
        # P in the display plane and the depth off it
        p_w = self.model.fk(self.q)
        d = p_w - self._c
        self.p_uv[0] = d @ self._u
        self.p_uv[1] = d @ self._v
        self._p_uv_l = self.p_uv.tolist()
        depth = float(d @ self._n)
        self.depth_m = depth
        if not safety.latched:
            safety.check_motion(self.dq, self.p_uv, depth)
            if safety.latched:
                self._on_safety_trip()
        if safety.latched:
            # Safe state: gravity support only, no active torques (no interaction force either,
            # from this very cycle on; a reset does not bring it back).
            tau = self.model.gravity(self.q)
            self._sat_this_cycle = safety.saturate(tau)
            self.tau[:] = tau
            if self._ifade_step or self._ifade:
                self._ifade = self._ifade_step = 0.0
                self.interaction_force_uv = [0.0, 0.0]
        elif self._ifade_step or self._ifade > 0.0:
            self._interaction_cycle(p_w, p_des_uv=self._p_des_l)
        elif self.controller.assist_enabled:
            p_des_w = self._c + self.p_des[0] * self._u + self.p_des[1] * self._v
            tau, sat = self.controller.compute(self.q, self.dq, jac=self.model.jacobian(self.q),
                                               p_w=p_w, p_des_w=p_des_w)
            self._sat_this_cycle = bool(sat.any())
            self.tau[:] = tau
        else:
            self._sat_this_cycle = self.controller.compute_into(self.q, self.dq, self.tau)
        if self._engage_k:
            self._engage_step()
        self._robot_part_l = [*self.q.tolist(), *self.dq.tolist(), *self.tau.tolist()]
        rig.robot.write(self.tau)

    def _interaction_cycle(self, p_w: np.ndarray, p_des_uv: list[float]) -> None:
        """The exercise's interaction force this robot cycle (fade, law, Jᵀ F within the limits)."""
        f = self._ifade + self._ifade_step
        if f >= 1.0:
            f, self._ifade_step = 1.0, 0.0
        elif f <= 0.0:
            f, self._ifade_step = 0.0, 0.0
        self._ifade = f
        j0, j1, j2 = self.model.jacobian(self.q).tolist()
        if self.n_joints == 4:  # the WAM: unrolled (same terms, same order as the generic path)
            d0, d1, d2, d3 = self.dq.tolist()
            vx = j0[0] * d0 + j0[1] * d1 + j0[2] * d2 + j0[3] * d3
            vy = j1[0] * d0 + j1[1] * d1 + j1[2] * d2 + j1[3] * d3
            vz = j2[0] * d0 + j2[1] * d1 + j2[2] * d2 + j2[3] * d3
        else:
            vx, vy, vz = _jdq(j0, j1, j2, self.dq.tolist())
        ux, uy, uz = self._u_l
        wx, wy, wz = self._v_l
        vu = vx * ux + vy * uy + vz * uz
        vv = vx * wx + vy * wy + vz * wz
        pu, pv = self._p_uv_l
        # work of last cycle's (held) force over the displacement since: ∫ F·v dt exactly
        fu0, fv0 = self.interaction_force_uv
        if fu0 or fv0:
            self._iwork += fu0 * (pu - self._ip_prev[0]) + fv0 * (pv - self._ip_prev[1])
        self._ip_prev = (pu, pv)
        fu, fv = self._ilaw.force(pu, pv, vu, vv, p_des_uv[0], p_des_uv[1], f * f * (3.0 - 2.0 * f))
        if fu == 0.0 and fv == 0.0:
            self.interaction_force_uv = [0.0, 0.0]
            self._sat_this_cycle = self.controller.compute_into(self.q, self.dq, self.tau)
            return
        fx = fu * ux + fv * wx
        fy = fu * uy + fv * wy
        fz = fu * uz + fv * wz
        ex = [j0[i] * fx + j1[i] * fy + j2[i] * fz for i in range(self.n_joints)]  # Jᵀ F
        sat, scale = self.controller.compute_with_torque(self.q, self.dq, ex, self.tau)
        self._sat_this_cycle = sat
        fu *= scale
        fv *= scale
        self.interaction_force_uv = [fu, fv]
        m = math.sqrt(fu * fu + fv * fv)
        if m > self._iforce_max:
            self._iforce_max = m

    def _begin_engage(self) -> None:
        self._engage_pending = False
        err = np.abs(self.q - self.q_des)[np.asarray(self.settings.kp) > 0.0]
        if err.size and float(err.max()) > 1e-3:  # already at the posture: nothing to blend
            self.controller.engage_from(self.q)
            self._engage_k = 1

    def _engage_step(self) -> None:
        """Advance the held posture in force one robot cycle along a quintic (zero velocity and
        acceleration at both ends)."""
        if self.safety.latched:  # the safe state takes over; a reset starts a new engagement
            self._engage_k = 0
            return
        x = self._engage_k / self._engage_n
        if x >= 1.0:
            self.controller.set_engage_fraction(1.0)
            self._engage_k = 0
            return
        self.controller.set_engage_fraction(x * x * x * (10.0 + x * (-15.0 + 6.0 * x)))
        self._engage_k += 1

    def _trial_sample(self, sample_ok: bool, act: list[float]) -> None:
        """One EMG period of the running trial; ``act`` the sample's activations (plain floats)."""
        esc = self.esc
        obj = self.objective
        assert obj is not None and self.detector is not None
        self.t_trial = t_trial = self.t_trial + self.dt
        self._samples += 1
        if sample_ok:
            self.J, self.J_f = j, j_f = obj.step(act)
            if obj.window_full:
                self._j_sum += j
                self._j_n += 1
                if self._revlog is not None:
                    self._revlog.add(t_trial, self.theta, j, self.theta_hat)
        elif self._revlog is not None:
            self._revlog.drop_partial()
        if esc is None and self._esc_pending and t_trial >= self._esc_start_s and obj.window_full:
            # The seeker starts once the window holds a whole revolution of motion: its
            # filters then start at the steady state of a meaningful J (no start-up kick).
            assert self.trial is not None
            tr = self.trial
            self.esc = esc = build_seeker(tr.seeker, SeekerContext(self.dt, tr.theta0_rad, tr.t_rev_s, tr.esc,
                                                                   tr.seeker_seed), tr.seeker_params)
            self._seek_raw = not esc.uses_filtered_j
            self._esc_pending = False
        if self._probe_targets:
            theta_cmd = self._probe_sample(t_trial)
        elif esc is None:  # fixed orientation, or the seeker has not started yet
            theta_cmd = self.theta_hat
        else:
            # a missing or invalid sample holds the seeker: adaptation frozen, dither continues
            theta_cmd = esc.step((self.J if self._seek_raw else self.J_f) if sample_ok else math.nan, self.theta)
            self.theta_hat = esc.theta_hat
        # θ shown to the subject: rate-limited, on the π-periodic circle
        diff = theta_cmd - self.theta
        diff -= math.pi * round(diff / math.pi)
        lim = self._theta_step_max
        if diff > lim:
            diff = lim
            self.flags = _F_RATE
        elif diff < -lim:
            diff = -lim
            self.flags = _F_RATE
        else:
            self.flags = 0
        th = self.theta + diff
        if th > HALF_PI:
            th -= math.pi
        elif th <= -HALF_PI:
            th += math.pi
        self.theta = th
        # The criterion watches the seeker once its gradient estimate has had one low-pass time
        # constant (1/ω_l) to respond: before that, θ̂ standing still says nothing about an optimum.
        if (esc is not None and t_trial >= self._conv_arm_s
                and self.detector.update(t_trial, self.theta_hat) and not self._converged_sent):
            self._converged_sent = True
            det = self.detector
            self._event(
                "converged",
                trial_id=self.trial.trial_id if self.trial else 0,
                t_s=self.t_trial,
                solution_rad=det.solution_rad,
                declared_at_s=det.declared_at_s,
                window_start_s=det.window_start_s,
            )

    def _probe_init(self, cfg: TrialConfig) -> None:
        """Mode "probe": hold θ at each orientation in turn; measure whole revolutions of J."""
        self._probe_theta = []
        self._probe_t: list[float] = []
        self._probe_j: list[float] = []
        self._probe_i = 0
        self._probe_phase = 0  # 0 moving to the target, 1 settling, 2 measuring
        self._probe_mark = 0.0
        self._probe_count = 0
        self._probe_done = False
        if cfg.mode != "probe" or not cfg.probe:
            self._probe_targets: list[float] = []
            return
        self._probe_targets = list(cfg.probe["orientations_rad"])
        self._probe_revs = int(cfg.probe["revolutions"])
        self._probe_settle_s = float(cfg.probe["settle_revolutions"]) * cfg.t_rev_s
        self._probe_done = False
        self.theta_hat = self._probe_targets[0]

    def _probe_sample(self, t_trial: float) -> float:
        """θ command of the probe at ``t_trial``; records one (θ, t, J) per measured revolution.

        An orientation is reached when the rate-limited θ shown equals it; the subject then
        tracks ``settle_revolutions`` there (the objective's window then holds only this
        orientation) before ``revolutions`` whole revolutions are each recorded as the window's
        mean J at the revolution's end."""
        i = self._probe_i
        targets = self._probe_targets
        if i >= len(targets):
            return self.theta_hat
        target = targets[i]
        ph = self._probe_phase
        if ph == 0:
            d = target - self.theta
            d -= math.pi * round(d / math.pi)
            if abs(d) < 1e-9:
                self._probe_phase = 1
                self._probe_mark = t_trial + self._probe_settle_s
        elif ph == 1:
            if t_trial >= self._probe_mark - 0.5 * self.dt:
                self._probe_phase = 2
                self._probe_mark = t_trial + self.trial.t_rev_s if self.trial else t_trial
                self._probe_count = 0
        elif t_trial >= self._probe_mark - 0.5 * self.dt:
            obj = self.objective
            if obj is not None and obj.window_full and math.isfinite(self.J):
                self._probe_theta.append(target)
                self._probe_t.append(t_trial)
                self._probe_j.append(self.J)
            self._probe_count += 1
            self._probe_mark += self.trial.t_rev_s if self.trial else 0.0
            if self._probe_count >= self._probe_revs:
                self._probe_i = i = i + 1
                self._probe_phase = 0
                if i >= len(targets):
                    self._probe_done = True
                    return self.theta_hat
                self.theta_hat = targets[i]
                return targets[i]
        return target

    def _check_trial_end(self) -> None:
        trial = self.trial
        if trial is None:
            return
        det = self.detector
        if trial.stop_on_convergence and det is not None and det.converged:
            self._end_trial("converged")
        elif (self._probe_targets and self._probe_i >= len(self._probe_targets)) or (
            self.t_trial >= trial.max_duration_s - 0.5 * self.dt
        ):
            self._end_trial("completed")

    # ------------------------------------------------------------------ trial lifecycle
    def _start_trial(self, cfg: TrialConfig) -> None:
        s = self.settings
        self.trial = cfg
        self.chain.set_normalization(cfg.emg_normalization())
        self.objective = build_objective(cfg.objective, ObjectiveContext(
            cfg.weights, s.emg_rate_hz, cfg.t_rev_s, s.output_cutoff_hz, cfg.objective_units), cfg.objective_params)
        self.esc = None
        self._esc_pending = cfg.mode == "esc"
        self._esc_start_s = cfg.t_rev_s * self.settings.esc_start_revolutions
        self._conv_arm_s = self._esc_start_s + (
            get_spec(cfg.seeker).arm_delay_s(cfg.esc, cfg.seeker_params) if self.settings.convergence_arm_after_lpf else 0.0
        )
        self._revlog = RevolutionLog(int(round(cfg.t_rev_s * s.emg_rate_hz)), cfg.theta0_rad) \
            if cfg.mode == "esc" else None
        self.detector = ConvergenceDetector(band_rad=s.convergence_band_rad, hold_s=s.convergence_hold_s)
        ex = cfg.exercise_settings()
        ellipse = replace(s.ellipse, period_s=cfg.t_rev_s)
        old_law = self._ilaw
        if ex is not None:
            ellipse = Ellipse(ex.semi_major_m, ex.semi_minor_m, ex.period_s, ex.direction)
            self._ilaw = InteractionLaw(ex.interaction, ex.damping_n_s_m, ex.stiffness_n_m, ex.force_cap_n,
                                        ex.far_m, hard_cap_n=s.safety.interaction_force_max_n)
        else:
            self._ilaw = InteractionLaw(hard_cap_n=s.safety.interaction_force_max_n)
        fade_s = max(ex.fade_s if ex is not None else 0.5, 0.5)
        self._ifade_dt = 1.0 / (fade_s * s.robot_rate_hz)
        # Fading out takes at least the cursor's slow-down: the subject's learned push along the
        # cursor's velocity then dies away with the force it was pushing against.
        self._ifade_dt_out = 1.0 / (max(fade_s, s.cursor_ramp_s) * s.robot_rate_hz)
        law_key = lambda w: (w.kind, w.damping, w.stiffness, w.cap_n, w.far_m)  # noqa: E731
        if law_key(old_law) != law_key(self._ilaw):
            # A different law fades in from nothing (the previous one, if still fading out, is
            # replaced at once); the same law (back-to-back trials) carries on from where its
            # fade is: dropping a resistance the subject pushes against would make the hand lurch.
            self._ifade = 0.0
            self.interaction_force_uv = [0.0, 0.0]
        self._ifade_step = self._ifade_dt if self._ilaw.active else 0.0
        self._probe_init(cfg)
        self._extra_names = self._extra_columns(cfg.objective)
        self.trajectory = self.trajectory.continued(ellipse, morph_s=2.0)
        # self.theta (what the subject sees) is not set: the rate limiter turns the ellipse to θ0,
        # so the cursor never jumps under the subject's hand
        self.theta_hat = cfg.theta0_rad
        self._reset_trial_stats()
        self.flags = 0
        self._event("trial_started", trial_id=cfg.trial_id, config=cfg.to_dict())

    def _extra_columns(self, objective: str) -> tuple[str, ...]:
        """The objective's outputs beyond J, J_f that the row's ``obj_extra`` slots carry (in
        declared order, as many as there are slots)."""
        n = self.layout.extra_slots
        if not n:
            return ()
        return tuple(o.name for o in get_objective_spec(objective).outputs[2:])[:n]

    def telemetry_layout(self) -> dict[str, Any]:
        """The layout of this tick's rows (:meth:`core.telemetry.TelemetryLayout.to_dict`) and, while
        a trial runs, which objective output each ``obj_extra`` slot holds (NaN: none)."""
        d = self.layout.to_dict()
        d["obj_extra"] = list(self._extra_names) if self.trial is not None else []
        return d

    def _reset_trial_stats(self) -> None:
        """Per-trial accumulators (time, J, tracking, convergence event) back to zero."""
        self.t_trial = 0.0
        self.J = self.J_f = 0.0
        self._track_sq = 0.0
        self._track_n = 0
        self._j_sum = 0.0
        self._j_n = 0
        self._samples = 0
        self._emg_flagged = 0
        self._converged_sent = False
        self._iwork = 0.0
        self._iforce_max = 0.0
        self._ip_prev = (0.0, 0.0)

    def _end_trial(self, status: str) -> None:
        cfg = self.trial
        if cfg is None:
            return
        det = self.detector
        converged = bool(det is not None and det.converged)
        result: dict[str, Any] = {
            "solution_rad": det.solution_rad if converged and det is not None else None,
            "convergence_time_s": det.declared_at_s if converged and det is not None else None,
            "converged": converged,
            "final_theta_rad": self.theta_hat,
            "rms_tracking_error_m": math.sqrt(self._track_sq / self._track_n) if self._track_n else None,
            "mean_J": self._j_sum / self._j_n if self._j_n else None,
            "duration_s": self.t_trial,
            "samples": self._samples,
            "esc_hold_samples": self._emg_flagged,
            "objective": cfg.objective,
        }
        result["telemetry"] = self.telemetry_layout()
        extra = get_objective_spec(cfg.objective).outputs[2:]  # outputs beyond J, J_f: last values
        if extra and self.objective is not None:
            result["objective_outputs"] = {o.name: float(getattr(self.objective, o.name, math.nan)) for o in extra}
        if self._revlog is not None:
            result["seeker"] = cfg.seeker
            result["evidence"] = trial_evidence(self._revlog, cfg.theta0_rad, result["solution_rad"],
                                                self.theta_hat, converged)
            est = self.esc.estimate() if self.esc is not None else None
            if est is not None:
                result["seeker_estimate"] = est
            self._revlog = None
        if cfg.exercise is not None:
            result["exercise"] = cfg.exercise
            result["interaction_work_j"] = self._iwork
            result["interaction_force_max_n"] = self._iforce_max
        if cfg.mode == "probe":
            result["probe"] = {
                "theta_rad": list(self._probe_theta),
                "t_s": list(self._probe_t),
                "J": list(self._probe_j),
                "orientations_rad": list(cfg.probe["orientations_rad"]) if cfg.probe else [],
                "complete": self._probe_i >= len(self._probe_targets),
            }
        if self._ifade_step > 0.0 or self._ifade > 0.0:
            self._ifade_step = -self._ifade_dt_out  # fade the interaction out after the trial
        self._event("trial_ended", trial_id=cfg.trial_id, status=status, result=result)
        if cfg.objective_units != "volts":
            self.chain.set_normalization(None)  # idle rows and calibrations stay in volts
        self.trial = None
        self.objective = None
        self.esc = None
        self.last_result = {"trial_id": cfg.trial_id, "status": status, **result}
        self.flags = 0

    def _on_safety_trip(self) -> None:
        self._event("fault" if self.safety.latched_flags & ~SafetyFlag.ESTOP else "estop",
                    reason=self.safety.reason, flags=int(self.safety.latched_flags))
        if self.fault is None:
            self.fault = self.safety.reason
        if self.trial is not None:
            self._end_trial("aborted")

    def _event(self, type_: str, **kw: Any) -> None:
        kw["type"] = type_
        kw["t_wall"] = time.time()
        kw["t_loop"] = self.t_loop
        self.events.append(kw)

    def drain_events(self) -> list[dict[str, Any]]:
        ev, self.events = self.events, []
        return ev

    # ------------------------------------------------------------------ commands
    def command(self, cmd: dict[str, Any]) -> dict[str, Any]:
        """Apply one command between steps; never raises (errors are returned)."""
        try:
            return self._command(cmd)
        except TrialConfigError as exc:
            return {"ok": False, "error": str(exc), "field": exc.field}
        except (ValueError, TypeError, KeyError) as exc:
            return {"ok": False, "error": f"invalid command: {exc}"}

    def _command(self, cmd: dict[str, Any]) -> dict[str, Any]:
        kind = cmd.get("type")
        if kind == "start_trial":
            if self.trial is not None:
                return {"ok": False, "error": f"trial {self.trial.trial_id} is running"}
            if self.safety.latched:
                return {"ok": False, "error": f"e-stop latched ({self.safety.reason}); reset first"}
            if self.rig.emg.state is DeviceState.FAULT:
                return {"ok": False, "error": f"EMG source faulted ({self.rig.emg.fault_reason() or 'unknown'}); "
                        "fix it and reset first"}
            cfg = TrialConfig.from_dict(dict(cmd.get("config") or {}))
            self._start_trial(cfg)
            return {"ok": True, "trial_id": cfg.trial_id}
        if kind == "stop":
            if self.trial is None:
                return {"ok": False, "error": "no trial running"}
            tid = cmd.get("trial_id")
            if tid is not None and int(tid) != self.trial.trial_id:
                return {"ok": False, "error": f"trial {tid} is not the running trial ({self.trial.trial_id})"}
            tid = self.trial.trial_id
            self._end_trial("stopped")
            return {"ok": True, "trial_id": tid}
        if kind == "set_weights":
            if self.trial is None or self.objective is None:
                return {"ok": False, "error": "no trial running"}
            try:
                w = validate_weights(cmd.get("weights"))
            except ValueError as exc:
                raise TrialConfigError("weights", str(exc)) from exc
            self.objective.set_weights(w)
            self.trial.weights = tuple(float(x) for x in w)
            self._event("weights", trial_id=self.trial.trial_id, weights=list(self.trial.weights))
            return {"ok": True, "weights": list(self.trial.weights)}
        if kind == "estop":
            reason = str(cmd.get("reason") or "e-stop")
            # the RT loop's own overrun e-stop is told apart from a user's by its flag
            flag = SafetyFlag.OVERRUN_FAULT if cmd.get("cause") == "overrun" else SafetyFlag.ESTOP
            if self.safety.trip(reason, flag):
                self._on_safety_trip()
            return {"ok": True, "estop": True}
        if kind == "reset":
            causes = self._causes_present()
            ok, err = self.safety.reset(causes)
            if not ok:
                return {"ok": False, "error": err}
            self.fault = None
            self.flags = 0
            if self.rig.robot.state is DeviceState.INACTIVE:
                self.rig.robot.activate()
            # the arm has drifted under gravity support: take it back to the posture softly
            self._engage_pending = self.settings.engage_s > 0.0
            self._engage_k = 0
            self._event("reset")
            return {"ok": True, "estop": False}
        if kind == "display":
            msg = cmd.get("message")
            self.display_message = None if msg is None else str(msg)[:200]
            return {"ok": True, "message": self.display_message}
        if kind == "status":
            return {"ok": True, "status": self.status}
        if kind == "subject":
            return self._subject_command(cmd)
        if kind == "shutdown":
            if self.trial is not None:
                self._end_trial("aborted")
            self.safety.trip("shutdown", SafetyFlag.ESTOP)
            self.shutdown_requested = True
            return {"ok": True}
        return {
            "ok": False,
            "error": f"unknown command type {kind!r}; accepted: start_trial, stop, set_weights, "
            "estop, reset, display, status, subject, shutdown",
        }

    def _subject_command(self, cmd: dict[str, Any]) -> dict[str, Any]:
        """Simulated rigs only: ask the simulated subject to do something a real person is asked
        to do (contract a muscle for an MVC capture, rest, come back rested the next day)."""
        subj = self._subject
        if subj is None:
            return {"ok": False, "error": "this rig has no simulated subject; ask the person"}
        action = cmd.get("action")
        if action == "effort":
            muscle = cmd.get("muscle")
            level = float(cmd.get("level", 1.0))
            if not (0.0 <= level <= 1.0):
                raise TrialConfigError("level", f"must be in [0, 1], got {level}")
            subj.set_effort_override(muscle, level)
            return {"ok": True, "muscle": muscle, "level": level}
        if action == "clear_fatigue":
            subj.clear_fatigue()
            return {"ok": True}
        if action == "rest":
            subj.rest(float(cmd.get("duration_s", 0.0)))
            return {"ok": True}
        return {"ok": False, "error": f"unknown subject action {action!r}; accepted: effort, clear_fatigue, rest"}

    def _causes_present(self) -> str | None:
        robot = self.rig.robot
        if robot.state is DeviceState.FAULT:
            return f"robot still faulted ({robot.fault_reason() or 'unknown'})"
        if self.rig.emg.state is DeviceState.FAULT:
            return f"EMG source still faulted ({self.rig.emg.fault_reason() or 'unknown'})"
        if np.any(np.abs(self.dq) > np.asarray(self.settings.safety.dq_fault_rad_s)):
            return "a joint still moves faster than its limit"
        r = math.hypot(self.p_uv[0], self.p_uv[1])
        if r > self.settings.safety.workspace_radius_m:
            return f"end-effector still outside the workspace ({r:.2f} m from centre)"
        if abs(self.depth_m) > self.settings.safety.workspace_depth_m:
            return f"end-effector still {self.depth_m:+.2f} m off the display plane"
        return None

    def _recovery(self) -> dict[str, Any] | None:
        """What the person must do to get out of the safe state: ``{"message": str, "distance_m":
        float | None}`` (distance still to cover before a reset is accepted), None when nothing is
        latched. Computed from the latest robot read, so it is live; the same causes, in the same
        order, as :meth:`_causes_present` refuses a reset for."""
        if not self.safety.latched:
            return None
        limits = self.settings.safety
        sim = " (the simulated subject is bringing it back)" if self.rig.simulated else ""
        robot = self.rig.robot
        if robot.state is DeviceState.FAULT:
            return {"message": f"the robot reports a fault ({robot.fault_reason() or 'unknown'}): "
                    "release the pendant stop or power-cycle the arm, then reset", "distance_m": None}
        if self.rig.emg.state is DeviceState.FAULT:
            return {"message": f"the EMG source reports a fault ({self.rig.emg.fault_reason() or 'unknown'}): "
                    "reconnect the sensors, then reset", "distance_m": None}
        dq_lim = np.asarray(limits.dq_fault_rad_s)
        if np.any(np.abs(self.dq) > dq_lim):
            return {"message": "the arm is still moving fast: let it come to rest, then reset",
                    "distance_m": None}
        r = math.hypot(self.p_uv[0], self.p_uv[1])
        if r > limits.workspace_radius_m:
            to_go = r - limits.workspace_radius_m
            return {"message": f"guide the handle back towards the centre of the ellipse, {to_go:.2f} m "
                    f"to go ({r:.2f} m from centre, reset allowed within {limits.workspace_radius_m:.2f} m)"
                    + sim, "distance_m": to_go}
        depth = abs(self.depth_m)
        if depth > limits.workspace_depth_m:
            to_go = depth - limits.workspace_depth_m
            return {"message": f"guide the arm back to the plane, {to_go:.2f} m to go ({self.depth_m:+.2f} m "
                    f"off the plane, reset allowed within {limits.workspace_depth_m:.2f} m)" + sim,
                    "distance_m": to_go}
        return {"message": f"safe state ({self.safety.reason}): check the subject and the arm, then "
                "reset", "distance_m": None}

    @property
    def status(self) -> dict[str, Any]:
        tr = self.trial
        return {
            "rig": self.rig.name,
            "simulated": self.rig.simulated,
            "estop": self.safety.latched,
            "estop_reason": self.safety.reason,
            "engaging": self.controller.engaging,
            "fault": self.fault,
            "recovery": self._recovery(),
            "flags": int(self.safety.latched_flags | self.flags),
            "trial": None
            if tr is None
            else {
                "id": tr.trial_id,
                "t_s": self.t_trial,
                "weights": list(tr.weights),
                "converged": bool(self.detector is not None and self.detector.converged),
            },
            "display_message": self.display_message,
            "t_loop_s": self.t_loop,
            "theta_rad": self.theta,
        }


def build_tick(rig: str = "sim", clock: Any = None, time_scale: float = 1.0, block: int = 1,
               **settings: Any) -> Tick:
    """Build a tick on the rig named by ``rig`` (see :mod:`hardware.registry`)."""
    from hardware.registry import make_rig

    rig_obj = make_rig(rig, clock=clock)
    if time_scale != 1.0 and not rig_obj.simulated:
        raise ValueError("time_scale other than 1 is only allowed on a simulated rig")
    ts = TickSettings(**settings) if settings else TickSettings()
    return Tick(rig_obj, ts, block=block)
