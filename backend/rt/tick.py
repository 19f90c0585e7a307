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

What a trial is and how it runs (configuration, objective, seeker, convergence, statistics, the
probe schedule) lives in :mod:`backend.rt.trial`; the motion shaping (θ rate limiter, cursor
ramp, soft engagement, interaction fade) in :mod:`backend.control.motion`. The tick owns the
devices, the safety supervisor, the robot cycle, the EMG screening, the commands and the rows.

With the compiled kernels on (:data:`core.jit.ENABLED`), a block of a trial the kernel covers runs
in one compiled call (:mod:`backend.rt.fastpath`, :mod:`backend.rt._kernels`: the same operations
in the same order, bit-identical rows), and so does the robot cycle's control law; the per-sample
loop below is the reference and takes every sample the kernel does not cover. After a good robot
read (not latched, no assistance, a Pinocchio revolute-z chain) the whole robot cycle up to the
write is one compiled call (kinematics, projection, motion check, law: ``_cycle_kernel``); its
kinematics agree with Pinocchio's to rounding, not bit for bit (docs/kernels.md).
"""

from __future__ import annotations

import contextlib
import math
import time
from collections.abc import Callable
from dataclasses import dataclass, field, replace
from typing import Any, ClassVar, NamedTuple

import numpy as np

from backend.control import settings as trial_settings
from backend.control.emg import EmgChain, EmgChainConfig
from backend.control.motion import CursorRamp, EngageProfile, InteractionFade
from backend.control.objective import validate_weights
from backend.control.objectives import get_spec as get_objective_spec
from backend.control.robot import InteractionLaw, PdGravityController
from backend.control.trajectory import Ellipse, EllipseTrajectory
from backend.rt.safety import SafetyLimits, SafetySupervisor
from backend.rt.trial import RunningTrial, TrialConfig, TrialConfigError
from core import jit
from core.constants import EMG_RATE_HZ, ROBOT_RATE_HZ
from core.errors import ConfigurationError
from core.geometry import DisplayPlane
from core.jit import kernel_array
from core.telemetry import FIELDS, ROW_WIDTH, SafetyFlag, TelemetryLayout, layout
from hardware.interfaces import DeviceState, IoStatus, Rig, Robot, SubjectHooks

PI = math.pi
HALF_PI = 0.5 * math.pi

#: IoStatus.OK as a module constant: an Enum member looked up on its class costs 150-250 ns (Python 3.11)
_IO_OK = IoStatus.OK
_NDARRAY = np.ndarray
_F64 = np.dtype(np.float64)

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

#: backend.rt._kernels.R_SIZE and O_SIZE (asserted when the kernels load: the tick allocates
#: the compiled cycle's vectors before)
_LAW_STATE_SIZE = 15
_CYCLE_OUT_SIZE = 8
#: and the lengths of the law's and the cycle's constants for n joints: 13 + 4 n (cycle_rp_size),
#: 21 + 17 n (cycle_cp_size)
_LAW_PARAMS_BASE = 13
_CYCLE_PARAMS_BASE = 21


def _load_rt_kernels() -> Any:
    """backend.rt._kernels (imported on first use: it imports numba)."""
    from backend.rt import _kernels as kn

    # the robot law's state vector order, which Tick._law_kernel unpacks in one assignment
    assert tuple(range(15)) == (
        kn.R_FADE_VALUE, kn.R_FADE_RATE, kn.R_FADE_ACTIVE, kn.R_IWORK, kn.R_IFORCE_MAX, kn.R_IP0,
        kn.R_IP1, kn.R_FU, kn.R_FV, kn.R_PU, kn.R_PV, kn.R_PDES0, kn.R_PDES1, kn.R_SAT, kn.R_USE_FADE)
    # the robot cycle's outputs, which Tick._cycle_kernel unpacks in one assignment (P first: the
    # tick's p_uv is a view of them)
    assert (kn.O_PU, kn.O_PV, kn.O_DEPTH, kn.O_SAT, kn.O_FADE, kn.O_SIZE) == (0, 1, 2, 6, 7, _CYCLE_OUT_SIZE)
    assert kn.R_SIZE == _LAW_STATE_SIZE and kn.CYCLE_DONE == 0
    assert kn.cycle_rp_size(0) == _LAW_PARAMS_BASE and kn.cycle_rp_size(1) == _LAW_PARAMS_BASE + 4
    assert kn.cycle_cp_size(0) == _CYCLE_PARAMS_BASE and kn.cycle_cp_size(1) == _CYCLE_PARAMS_BASE + 17
    assert (kn.PACK_NONE, kn.PACK_TARGET, kn.PACK_NO_FADE) == (0, 1, 2)
    return kn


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
    #: starts (see backend.rt.trial.RunningTrial.sample); False arms it at once.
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
        if not (math.isfinite(self.cursor_ramp_s) and self.cursor_ramp_s >= 0.0):
            raise ValueError(f"cursor_ramp_s must be a finite number of seconds >= 0 (0 = no ramp), "
                             f"got {self.cursor_ramp_s!r}")


class Tick:
    """The loop body. See the module docstring."""

    #: With :data:`core.jit.ENABLED`, run the trial's per-sample work and the robot law on the
    #: compiled path (:mod:`backend.rt.fastpath`, :mod:`backend.rt._kernels`); the rows are
    #: bit-identical either way (tests/rt/test_tick_kernel.py flips this to compare).
    compiled_path: ClassVar[bool] = True
    #: With :attr:`compiled_path`, run the robot cycle after a good read (kinematics, projection,
    #: motion check, law) as one compiled call (backend.rt._kernels.robot_cycle); P and the
    #: Jacobian then differ from Pinocchio's in the last bits (docs/kernels.md).
    compiled_cycle: ClassVar[bool] = True
    #: The compiled robot cycle computes the gravity torques itself (backend.rt._kernels._gravity)
    #: for a WamModel whose gravity the controller uses; off: Pinocchio's, passed in (comparisons).
    #: A different formula from Pinocchio's RNEA: equal within 1e-12 N·m (docs/kernels.md).
    compiled_gravity: ClassVar[bool] = True

    # The exercise interaction's state: the fade (backend.control.motion.InteractionFade), the
    # running trial's interaction work and peak force (set by _reset_interaction_stats), the
    # position and the force of the last cycle. After a compiled robot cycle with the fade it is
    # held in the law's state vector (_law_live) and written into these objects only when
    # something reads or writes one of them: every access goes through these properties, which
    # write it back first (_law_sync). The compiled cycle itself reads none of them.
    @property
    def _fade(self) -> InteractionFade:
        if self._law_live:
            self._law_sync()
        return self._fade_obj

    @property
    def _iwork(self) -> float:
        if self._law_live:
            self._law_sync()
        return self._iwork_v

    @_iwork.setter
    def _iwork(self, v: float) -> None:
        if self._law_live:
            self._law_sync()
        self._iwork_v = v

    @property
    def _iforce_max(self) -> float:
        if self._law_live:
            self._law_sync()
        return self._iforce_max_v

    @_iforce_max.setter
    def _iforce_max(self, v: float) -> None:
        if self._law_live:
            self._law_sync()
        self._iforce_max_v = v

    @property
    def _ip_prev(self) -> tuple[float, float]:
        if self._law_live:
            self._law_sync()
        return self._ip_prev_v

    @_ip_prev.setter
    def _ip_prev(self, v: tuple[float, float]) -> None:
        if self._law_live:
            self._law_sync()
        self._ip_prev_v = v

    @property
    def interaction_force_uv(self) -> list[float]:
        """The interaction force (N, display plane u, v) delivered in the last robot cycle."""
        if self._law_live:
            self._law_sync()
        return self._force_uv

    @interaction_force_uv.setter
    def interaction_force_uv(self, v: list[float]) -> None:
        if self._law_live:
            self._law_sync()
        self._force_uv = v

    def _law_sync(self) -> None:
        """The interaction's state from the law's state vector into the objects (what the
        compiled cycle's write-back did after every call before it was made lazy: the same values)."""
        self._law_live = False
        value, rate, active, work, fmax, ip0, ip1, fu, fv, _, _, _, _, _, _ = self._law_state.tolist()
        fade = self._fade_obj
        fade.value = value
        fade.rate = rate
        fade.active = active != 0.0
        self._iwork_v = work
        self._iforce_max_v = fmax
        self._ip_prev_v = (ip0, ip1)
        self._force_uv = [fu, fv]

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
        self._col_theta_hat = self.layout.fields["theta_hat_rad"].start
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

        # θ rate limit per sample (backend.control.motion.limit_theta, inlined in step)
        self._theta_step_max = s.theta_rate_limit_rad_s * self.dt
        self._emg_sat_v = s.safety.emg_saturation_v
        self._emg_timeout_s = s.safety.emg_timeout_s
        self._ramp = CursorRamp(self.dt, s.cursor_ramp_s)  # the cursor's speed (fast path in step)
        self.rows = np.zeros((block, self.layout.width), dtype=np.float64)
        self.row = self.rows[-1]
        self.events: list[dict[str, Any]] = []

        # loop state
        self.k = 0  # EMG samples processed since start
        self.t_loop = 0.0
        # q, dq and τ as of the last robot cycle: views of one vector, which the compiled block
        # takes as one argument for the row's robot part
        self._qdt = np.zeros(3 * n_joints)
        self.q = self._qdt[:n_joints]
        self.q[:] = self.q_des
        self.dq = self._qdt[n_joints:2 * n_joints]
        self._engage_pending = s.engage_s > 0.0  # soft engagement at the next good robot read
        self._engage = EngageProfile(max(1, int(round(s.engage_s * s.robot_rate_hz))))
        self.tau = self._qdt[2 * n_joints:]
        self._kplan: Any = None  # the compiled path's state for the running trial (backend.rt.fastpath)
        # the one-call block's and the robot cycle's compiled functions found for their argument
        # types (backend.rt._kernels.direct_entry), with what they were found for (see their calls)
        self._fused_direct: tuple[Any, Any] = (None, None)
        self._cycle_direct: Any = None
        # the compiled robot law's constants, their key (law, held posture) and its state vector
        self._law_params: np.ndarray | None = None
        self._law_key: tuple[Any, Any] = (None, None)
        self._law_engaging = False
        # the interaction's state is the law state vector's, not yet in the objects (see _fade)
        self._law_live = False
        self._fade_on = False  # while _law_live: the fade is active (the vector's flag)
        self._kn: Any = None  # backend.rt._kernels, imported on first use (it imports numba)
        # the compiled robot cycle's constants (None: not built yet, False: the model is not covered)
        self._cycle_params: np.ndarray | None | bool = None
        self._cycle_key: tuple[Any, Any] = (None, None)
        # The compiled cycle's vectors as views of one (robot_cycle_packed takes it as one
        # argument), allocated once: the law's state vector (also robot_law's), the cycle's
        # outputs (p_uv below is a view of their first two, which the kernel writes), the
        # Jacobian, the kinematics scratch, then the law's constants and the cycle's (written
        # there by _law_pack and _cycle_setup, so that robot_cycle_own takes all in one argument).
        k_jac = _LAW_STATE_SIZE + _CYCLE_OUT_SIZE
        k_rp = k_jac + 16 * n_joints
        k_cp = k_rp + _LAW_PARAMS_BASE + 4 * n_joints
        self._cyc = np.zeros(k_cp + _CYCLE_PARAMS_BASE + 17 * n_joints)
        self._law_state = self._cyc[:_LAW_STATE_SIZE]
        self._cycle_out = self._cyc[_LAW_STATE_SIZE:k_jac]
        self._cycle_jac = self._cyc[k_jac:k_jac + 3 * n_joints].reshape(3, n_joints)
        self._cycle_wk = self._cyc[k_jac + 3 * n_joints:k_rp]
        self._cyc_rp = self._cyc[k_rp:k_cp]
        self._cyc_cp = self._cyc[k_cp:]
        self._cycle_grav = False  # the cycle kernel computes the gravity torques (set by _cycle_setup)
        self._g_kernel = np.zeros(0)  # robot_cycle's "compute g" argument
        # the model's fk_jacobian (fk and jacobian from one pass) when it has one; the cycle's Jacobian
        self._fk_jacobian: Callable[[np.ndarray], tuple[np.ndarray, np.ndarray]] | None = getattr(
            model, "fk_jacobian", None)
        self._jac_now: np.ndarray | None = None
        self._jac_none = np.zeros((3, n_joints))
        self.depth_m = 0.0  # end-effector distance from the display plane (m)
        self.p_uv = self._cycle_out[:2]
        self._p_uv_l: list[float] = [0.0, 0.0]
        # the cursor: p_des (an array, made when read after a compiled block, see the property)
        # and its list; _p_des_src is the compiled plan's cursor slots, of which p_des is a copy
        self._p_des: np.ndarray | None = self.trajectory.position(0.0)
        self._p_des_src: np.ndarray = self._p_des
        self._p_des_l: list[float] = self._p_des.tolist()
        # the last EMG block and its envelopes when a fully compiled block ran (act and emg_last
        # are then made from them when read, see the properties)
        self._blk_samples = self._blk_env = np.zeros((1, rig.emg.n_channels))
        # the one-call block's envelopes: one array for the tick's life, written by every full
        # block (np.empty per block cost ~0.27 us); act hands out copies of its rows, never views
        self._env_blk = np.empty((block, rig.emg.n_channels))
        self._env_shape = self._env_blk.shape
        self.act = np.zeros(rig.emg.n_channels)
        self._act_l: list[float] | None = self.act.tolist()  # None: not made since act changed
        self.emg_last = np.zeros(rig.emg.n_channels)
        self._emg_last_l: list[float] | None = self.emg_last.tolist()  # None: as _act_l
        self.theta = 0.0  # orientation shown to the subject (rate-limited), rad
        self.flags = 0
        self.display_message: str | None = None
        self.fault: str | None = None
        self.shutdown_requested = False
        self._sat_this_cycle = False

        # trial state: the configuration and the run (backend.rt.trial) while a trial runs; the
        # last trial's J, J_f and θ̂ stay in the idle rows
        self.trial: TrialConfig | None = None
        self._run: RunningTrial | None = None  # read from outside through the run property
        self._J_last = self._J_f_last = 0.0
        self._theta_hat_last = 0.0
        # exercise interaction (resist/assist): the law, its fade (per robot cycle, + fading in,
        # - fading out), the force delivered last cycle (display plane)
        self._ilaw = InteractionLaw(hard_cap_n=s.safety.interaction_force_max_n)
        self._u_l: list[float] = self._u.tolist()
        self._v_l: list[float] = self._v.tolist()
        self._fade_obj = InteractionFade()
        self.interaction_force_uv = [0.0, 0.0]
        self._reset_interaction_stats()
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

        # -- robot cycle (read, safety, control law, write) on the first sample of the block
        if self.k % self.decimation == 0:
            self._robot_cycle()
            display = rig.display
            if display is not None:
                # the p_des property inline (a new array after a compiled block: show may keep it)
                p_des = self._p_des
                if p_des is None:
                    p_des = self._p_des = self._p_des_src.copy()
                display.show(self.t_loop, p_des, self.theta)
        run = self._run  # after the robot cycle: a safety trip there may have ended the trial

        # -- EMG read
        status, samples = rig.emg.read(block)
        n_new = samples.shape[0] if status is _IO_OK else 0
        flags_emg = 0
        if status is not _IO_OK:
            flags_emg |= _F_EMG_FAULT
            if self.fault is None:
                self.fault = f"EMG source: {rig.emg.fault_reason() or status.name}"
        env = None
        valid: np.ndarray | None = None  # per-sample validity, computed only when one is invalid
        samples_l: list[list[float]] | None = None  # the samples as lists, when the Python path needs them
        j_fused = -1  # samples the one-call block (chain + trial kernel) ran; -1: it did not run
        kp = None  # the compiled path's plan (backend.rt.fastpath) when it covers this trial and block
        if n_new and jit.ENABLED:
            # the kernel's array type once (the chain and the trial kernel take the same array):
            # kernel_array's tests inline for the steady case (the interned float64 dtype, as
            # every fresh float64 array has; flags.carray, C order and writeable and aligned, in
            # one flag: ~30 ns less than the two), kernel_array itself for anything else (it
            # returns a misaligned array as it is, as before)
            if type(samples) is not _NDARRAY or samples.dtype is not _F64 or not samples.flags.carray:
                samples = kernel_array(samples)
            if (run is not None and n_new == block and self.compiled_path
                    and not (self._extra_names and self.layout.extra_slots)):
                kp = self._kplan
                if (kp is None or kp.run is not run or kp.esc is not run.esc
                        or (run.esc is not None and run.cfg.stop_on_convergence)):
                    kp = self._kernel_ready(run)  # (the plan in force needs no other test)
                # the chain and the trial kernel in one call, when the chain's shortcut applies;
                # the plan keeps the chain's arguments: only the one-call block touches the chain
                # while it holds them (every other chain call below forgets them first)
                args = None
                if kp is not None:
                    args = kp.chain_args
                    if args is None:
                        args = kp.chain_args = self.chain.block_args()
                if args is not None:
                    # the tick's envelope array when the block has its shape (the kernels do not
                    # check bounds: an array of the samples' shape otherwise)
                    env = self._env_blk if samples.shape == self._env_shape else np.empty(samples.shape)
                    j_fused = kp.run_fused(samples, env, self._emg_sat_v, args, self._p_uv_l,
                                           self.safety.latched_flags | (_F_SAT if self._sat_this_cycle else 0))
                    if j_fused < 0:
                        env = None  # a sample out of range: nothing ran; the checks below handle it
                    else:
                        if not kp.conv_in_kernel:
                            self._kernel_after(run, kp, j_fused)
                        if j_fused == block:  # the whole block ran (the steady case): done
                            # emg_last and act are the block's last rows, made when read
                            self._blk_samples = samples
                            self._blk_env = env
                            self._emg_last = self._act = None
                            self._emg_last_l = self._act_l = None  # their lists, when the Python path needs them
                            return
            if env is None:
                kpl = self._kplan
                if kpl is not None:
                    kpl.chain_args = None  # the chain's calls below may leave its shortcut
                # every sample valid: the envelopes in one compiled call that also checks them
                env = self.chain.process_block_checked(samples, self._emg_sat_v)
        if n_new and env is None:
            kpl = self._kplan
            if kpl is not None:
                kpl.chain_args = None
            samples_l = samples.tolist()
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
                if jit.ENABLED:
                    env = self.chain.process_block(samples)
                else:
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
        nx = self.layout.extra_slots  # objective extra-output slots (0: the rows end at weights)

        # -- the compiled path (backend.rt.fastpath): a trial it covers, every sample of the block
        # valid; it runs the samples up to the first it does not cover, the loop below the rest
        j0 = 0
        if j_fused >= 0:
            j0 = j_fused
        elif kp is not None and env is not None and valid is None:
            # the chain ran outside the one-call block (its state was not on its shortcut)
            j0 = self._kernel_block(run, kp, samples, env, base_flags)
        if j0 and j0 == block:
            self.emg_last = samples[n_new - 1]
            self.act = env[n_new - 1] if env.ndim == 2 else env
            self._emg_last_l = self._act_l = None  # their lists, when the Python path needs them
            return
        self._drop_kplan()  # the Python path changes the state the kernel would hold
        if samples_l is None:
            samples_l = samples.tolist() if n_new else []

        emg_timeout = self._emg_timeout_s
        # Rows are built as plain-float tuples and written in one assignment at the end: numpy
        # item and slice writes cost far more per value than building the tuples.
        env_l: list[list[float]] = []
        if env is not None:
            env_l = env.tolist() if env.ndim == 2 else [env.tolist()]
        rp_l = [*self.q.tolist(), *self.dq.tolist(), *self.tau.tolist()]  # as of the last robot cycle
        p_uv0, p_uv1 = self._p_uv_l
        emg_l = self._emg_last_l
        if emg_l is None:
            emg_l = self.emg_last.tolist()
        act_l = self._act_l
        if act_l is None:
            act_l = self.act.tolist()
        j_act = -1  # the last sample whose envelope was taken
        if run is not None:
            # the trial's id and weights change only between steps (commands)
            trial = run.cfg
            trial_id = trial.trial_id
            weights = trial.weights
            # RunningTrial.end_status's tests, evaluated here to skip the call on all other samples
            t_end = trial.max_duration_s - 0.5 * dt
            det = run.detector if trial.stop_on_convergence else None
            probe = run.probe
            run_sample = run.sample
        ramp = self._ramp
        trajectory = self._trajectory  # (not replaced within a step)
        theta_lim = self._theta_step_max
        out: list[tuple[float, ...]] = []
        if nx:
            x_idle = self._extra_idle
            x_names = self._extra_names
            x_pad = x_idle[len(x_names):]
            x_live = bool(x_names)  # the running objective declares extra outputs
        k = self.k
        for j in range(j0, block):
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
            # ends (backend.control.motion.CursorRamp); at full speed in a trial, and at rest
            # between trials, the ramp's step is known without calling it.
            if run is not None and ramp.x >= 1.0:
                self._p_des = p_des = trajectory.step(dt, self.theta)  # (the property's storage)
                self._p_des_l = p_des.tolist()
            elif run is not None or not ramp.stopped:
                adv = ramp.step(run is not None)
                if not ramp.stopped:
                    self._p_des = p_des = trajectory.step(adv, self.theta)
                    self._p_des_l = p_des.tolist()
            p_des0, p_des1 = self._p_des_l
            if run is not None:
                theta = self.theta
                theta_cmd = run_sample(sample_ok and not (flags & (_F_EMG_TIMEOUT | _F_EMG_FAULT)), act_l, theta)
                # θ shown to the subject: rate-limited, on the π-periodic circle
                # (backend.control.motion.limit_theta, inlined: same operations, same numbers)
                diff = theta_cmd - theta
                diff -= PI * round(diff / PI)
                if diff > theta_lim:
                    diff = theta_lim
                    self.flags = rate_flag = _F_RATE
                elif diff < -theta_lim:
                    diff = -theta_lim
                    self.flags = rate_flag = _F_RATE
                else:
                    self.flags = rate_flag = 0
                theta += diff
                if theta > HALF_PI:
                    theta -= PI
                elif theta <= -HALF_PI:
                    theta += PI
                self.theta = theta
                flags |= rate_flag
                esc = run.esc
                if esc is not None and esc.holding:
                    flags |= _F_ESC_HOLD
                    run.esc_hold += 1
                if j == 0:
                    # tracking error at the robot rate (P is updated there)
                    ex = p_uv0 - p_des0
                    ey = p_uv1 - p_des1
                    run.track_sq += ex * ex + ey * ey
                    run.track_n += 1
                if nx:
                    # the slots: the objective's extra outputs, NaN padding; all NaN (a constant,
                    # nothing built per sample) when it declares none, as the paper's J
                    x_vals = (*[getattr(run.objective, n) for n in x_names], *x_pad) if x_live else x_idle
                    out.append((run.t, *emg_l, *act_l, run.J, run.J_f,
                                theta, run.theta_hat, p_uv0, p_uv1, p_des0, p_des1, *rp_l,
                                flags, trial_id, 1.0 if run.converged_sent else 0.0, *weights,
                                *x_vals))
                else:
                    out.append((run.t, *emg_l, *act_l, run.J, run.J_f,
                                theta, run.theta_hat, p_uv0, p_uv1, p_des0, p_des1, *rp_l,
                                flags, trial_id, 1.0 if run.converged_sent else 0.0, *weights))
                if run.t >= t_end or (det is not None and det.converged) or (probe is not None and probe.done):
                    self._check_trial_end()
                    run = self._run
            else:
                out.append((t_loop, *emg_l, *act_l, self._J_last, self._J_f_last,
                            self.theta, self._theta_hat_last, p_uv0, p_uv1, p_des0, p_des1, *rp_l,
                            flags, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, *x_idle) if nx else
                           (t_loop, *emg_l, *act_l, self._J_last, self._J_f_last,
                            self.theta, self._theta_hat_last, p_uv0, p_uv1, p_des0, p_des1, *rp_l,
                            flags, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0))
        if n_new:
            self.emg_last = samples[n_new - 1]
            self._emg_last_l = emg_l
        if j_act >= 0:
            assert env is not None
            if env is self._env_blk:  # a block the kernel began: its rows are written again
                self.act = env[j_act].copy()
            else:
                self.act = env[j_act] if env.ndim == 2 else env
            self._act_l = act_l
        rows[j0:] = out

    def _flush_kplan(self) -> None:
        """All the compiled path's state into the Python objects (see backend.rt.fastpath)."""
        kp = self._kplan
        if kp is not None and kp.dirty:
            kp.flush()

    def _drop_kplan(self) -> None:
        self._flush_kplan()
        self._kplan = None

    def _kernel_ready(self, run: RunningTrial) -> Any:
        """The compiled path's plan for this block (a ``backend.rt.fastpath.TrialKernel``), or
        None when the trial or this block is not covered (the Python path runs it)."""
        kp = self._kplan
        if kp is None or kp.run is not run or kp.esc is not run.esc:
            self._drop_kplan()
            from backend.rt import fastpath

            if not fastpath.supports(run):
                return None
            kp = self._kplan = fastpath.TrialKernel(self, run)
        if run.esc is not None and run.cfg.stop_on_convergence:
            # the criterion could end the trial within this block: its samples after the
            # declaration would be idle rows; the Python path runs the block
            det = run.detector
            t = kp.trial_time()  # run.t as the kernel has it (written back by a flush)
            since = det.settled_since_s
            if since is None:
                since = t  # no stretch yet: the next sample starts one (earlier: on the safe side)
            if det.converged or t + self.block * self.dt - since >= det.hold_s - 1e-6:
                return None
        return kp

    def _kernel_block(self, run: RunningTrial, kp: Any, samples: np.ndarray, env: np.ndarray,
                      base_flags: int) -> int:
        """The block's samples on the compiled path (``kp`` from :meth:`_kernel_ready`), from the
        first up to the first it does not cover; returns how many it ran. Feeds the convergence
        criterion the rows' θ̂ afterwards (it does not feed back into the loop)."""
        n = kp.run_block(self.rows, samples, env if env.ndim == 2 else env[None, :],
                         self._p_uv_l, base_flags, self._qdt)
        self._kernel_after(run, kp, n)
        return n

    def _kernel_after(self, run: RunningTrial, kp: Any, n: int) -> None:
        """After ``n`` samples on the compiled path: the convergence criterion on their rows."""
        det = run.detector
        if n and run.esc is not None and kp.trial_time() >= run._conv_arm_s and not det.converged:
            rows = self.rows
            # RunningTrial.sample's criterion, on the rows' trial time and θ̂
            arm = run._conv_arm_s
            i0 = 0
            while rows[i0, 0] < arm:  # the first sample at t >= arm
                i0 += 1
            j = det.update_rows(rows, i0, n, 0, self._col_theta_hat, True)  # the tick's own rows
            if j >= 0:
                self._kernel_declared(run, kp, n, j)

    def _kernel_note(self, run: RunningTrial, kp: Any, n: int, r: int) -> None:
        """The one-call block's criterion (backend.rt._kernels.tick_block) after ``n`` samples
        returned ``r``: the row of the declaration, or ``-2 - i`` when row ``i`` did not fit in the
        detector's rings (:meth:`ConvergenceDetector.update_rows` grows them and goes on from it)."""
        if r < -1:
            r = run.detector.update_rows(self.rows, -2 - r, n, 0, self._col_theta_hat, True)
        if r >= 0:
            self._kernel_declared(run, kp, n, r)

    def _kernel_declared(self, run: RunningTrial, kp: Any, n: int, j: int) -> None:
        """Convergence declared at row ``j`` of the ``n`` the compiled path ran: the event, and
        the block's rows from ``j`` on say so."""
        if not run.converged_sent:
            det = run.detector
            rows = self.rows
            run.converged_sent = True
            t_loop = self.t_loop
            self.t_loop = (self.k - n + j + 1) * self.dt  # the event's loop time
            self._event("converged", trial_id=run.cfg.trial_id, t_s=float(rows[j, 0]), solution_rad=det.solution_rad,
                        declared_at_s=det.declared_at_s, window_start_s=det.window_start_s)
            self.t_loop = t_loop
            rows[j:n, self.layout.fields["converged"].start] = 1.0
            kp.converged()

    # ------------------------------------------------------------------ pieces of the step
    def _robot_cycle(self) -> None:
        robot = self.rig.robot
        safety = self.safety
        # the state straight into q and dq (Robot.read_into: read() and the copies for any robot;
        # the simulated robot's steady case makes no RobotState)
        read_into = getattr(robot, "read_into", None)
        if read_into is not None:
            status = read_into(self.q, self.dq)
        else:  # a duck-typed robot (not a hardware.interfaces.Robot): the ABC's default on it
            status = Robot.read_into(robot, self.q, self.dq)
        kin = False  # the compiled cycle computed P, the depth and the Jacobian
        p_w: np.ndarray | None = None
        if status is _IO_OK:
            if safety.robot_errors:  # (robot_read_ok zeroes the count: no call when it is zero)
                safety.robot_read_ok()
            if self._engage_pending and not safety.latched:
                self._begin_engage()
            if (not safety.latched and jit.ENABLED and self.compiled_path and self.compiled_cycle
                    and not self.controller._assist_on and self._cycle_params is not False):
                code = self._cycle_kernel()
                if code == 0:  # the whole law ran (the steady case): the write
                    if self._engage.active:
                        self._engage_step()
                    robot.write(self.tau)
                    return
                kin = code >= 0  # P, the depth and the Jacobian are this cycle's
        elif not safety.latched:
            safety.robot_read_failed(status is IoStatus.FAULT, robot.fault_reason())
            if safety.latched:
                self._on_safety_trip()
        if not kin:
            # P in the display plane and the depth off it
            fk_jac = self._fk_jacobian
            if fk_jac is not None:  # P and the Jacobian from one kinematics pass (the same numbers)
                p_w, self._jac_now = fk_jac(self.q)
            else:
                p_w = self.model.fk(self.q)
                self._jac_now = None
            d = p_w - self._c
            # ndarray.dot is matmul's vector-vector product (the same dot routine), with less overhead
            self.p_uv[0] = d.dot(self._u)
            self.p_uv[1] = d.dot(self._v)
            self._p_uv_l = self.p_uv.tolist()
            self.depth_m = float(d.dot(self._n))
        if not safety.latched:
            # after the compiled cycle's CYCLE_TRIP: the same tests on the same values trip here
            safety.check_motion(self.dq, self.p_uv, self.depth_m)
            if safety.latched:
                self._on_safety_trip()
        if safety.latched:
            # Safe state: gravity support only, no active torques (no interaction force either,
            # from this very cycle on; a reset does not bring it back).
            tau = self.model.gravity(self.q)
            self._sat_this_cycle = safety.saturate(tau)
            self.tau[:] = tau
            if self._fade.active:
                self._fade.reset()
                self.interaction_force_uv = [0.0, 0.0]
        elif (not kin and jit.ENABLED and self.compiled_path and not self.controller.assist_enabled
              and self._law_kernel(self._fade.active)):
            pass  # the same torques and interaction state as the two branches below, compiled
        elif self._fade.active:
            self._interaction_cycle(p_des_uv=self._p_des_l)
        elif self.controller.assist_enabled:
            if p_w is None:
                p_w = self.model.fk(self.q)
            p_des_w = self._c + self.p_des[0] * self._u + self.p_des[1] * self._v
            tau, sat = self.controller.compute(self.q, self.dq, jac=self.model.jacobian(self.q),
                                               p_w=p_w, p_des_w=p_des_w)
            self._sat_this_cycle = bool(sat.any())
            self.tau[:] = tau
        else:
            self._sat_this_cycle = self.controller.compute_into(self.q, self.dq, self.tau)
        if self._engage.active:
            self._engage_step()
        robot.write(self.tau)

    def _law_pack(self, kn: Any, use_fade: bool) -> np.ndarray:
        """The compiled robot law's constants (rebuilt when the law or the held posture changes)
        and its state vector packed from the objects; returns the constants. (The compiled
        cycle packs only the target when the state vector still holds what its last call wrote
        back, see _cycle_kernel.)"""
        if self._law_live:
            self._law_sync()  # the objects current before the vector is rebuilt or packed from them
        ctl = self.controller
        law = self._ilaw
        rp = self._law_params
        if rp is None or self._law_key[0] is not law or self._law_key[1] is not ctl._q_des_l:
            n = self.n_joints
            kind = 1.0 if law._resist else 2.0 if law._assist else 0.0
            rp = np.array([n, kind, law.damping, law.stiffness, law.cap_n, law.far_m, law.hard_cap_n,
                           *self._u_l, *self._v_l, *ctl._kp_l, *ctl._kd_l, *ctl._q_des_l, *ctl._limit_l])
            if rp.shape == self._cyc_rp.shape:  # into the cycle's vector (robot_cycle_own reads it there)
                self._cyc_rp[:] = rp
                rp = self._cyc_rp
            self._law_params = rp
            self._law_key = (law, ctl._q_des_l)
            self._law_state[:] = 0.0  # in place: a view of the cycle's vector
            self._law_engaging = False
        if ctl._alpha < 1.0 or self._law_engaging:
            # the held posture in force moves during a soft engagement
            k_qd = kn.P_KP + 2 * self.n_joints
            rp[k_qd:k_qd + self.n_joints] = ctl._qd_now()
            self._law_engaging = ctl._alpha < 1.0
        rs = self._law_state
        if use_fade:
            fade = self._fade
            rs[:15] = (fade.value, fade.rate, 1.0 if fade.active else 0.0, self._iwork, self._iforce_max,
                       *self._ip_prev, *self.interaction_force_uv, *self._p_uv_l, *self._p_des_l, 0.0, 1.0)
        else:
            rs[kn.R_USE_FADE] = 0.0
        return rp

    def _law_unpack(self, use_fade: bool) -> None:
        value, rate, active, work, fmax, ip0, ip1, fu, fv, _, _, _, _, sat, _ = self._law_state.tolist()
        if use_fade:
            fade = self._fade
            fade.value = value
            fade.rate = rate
            fade.active = active != 0.0
            self._iwork = work
            self._iforce_max = fmax
            self._ip_prev = (ip0, ip1)
            self.interaction_force_uv = [fu, fv]
        self._sat_this_cycle = sat != 0.0
        self.controller.nonfinite = False

    def _law_kernel(self, use_fade: bool) -> bool:
        """The robot cycle's torques on the compiled path (backend.rt._kernels.robot_law): the
        exercise's interaction (:meth:`_interaction_cycle`) when ``use_fade``, else the posture law
        alone; False (nothing changed) when a torque is not finite, for the reference to handle."""
        kn = self._kn
        if kn is None:
            kn = self._kn = _load_rt_kernels()
        rp = self._law_pack(kn, use_fade)
        q = self.q
        g = kernel_array(self.controller._gravity(q))
        if use_fade:
            jac = self._jac_now
            jac = kernel_array(self.model.jacobian(q) if jac is None else jac)
        else:
            jac = self._jac_none
        if not kn.robot_law(self._law_state, rp, q, self.dq, g, jac, self.tau):
            return False
        self._law_unpack(use_fade)
        return True

    def _cycle_kernel(self) -> int:
        """The robot cycle after a good read on the compiled path (backend.rt._kernels.robot_cycle:
        kinematics, P in the plane and the depth, the motion check, the law). Sets P, the depth and
        the Jacobian; returns the kernel's code: 0 (CYCLE_DONE) when the law ran too, 1
        (CYCLE_TRIP) when the motion check trips, 2 (CYCLE_LAW) when the law's torques are not
        finite (the reference's check and law then run on the same P and depth); -1, nothing done,
        when the robot's model is not one the kernel covers."""
        kn = self._kn
        if kn is None:
            kn = self._kn = _load_rt_kernels()
        cp = self._cycle_params
        if cp is None or self._cycle_key[0] is not self.safety or self._cycle_key[1] is not self.model:
            cp = self._cycle_setup(kn)
            if cp is None:
                return -1
        live = self._law_live  # the interaction's state is the vector's (see _fade)
        use_fade = self._fade_on if live else self._fade_obj.active
        ctl = self.controller
        rp = self._law_params
        mode = 0  # PACK_NONE: _law_pack packed the whole state
        if (rp is None or self._law_key[0] is not self._ilaw or self._law_key[1] is not ctl._q_des_l
                or ctl._alpha < 1.0 or self._law_engaging):
            rp = self._law_pack(kn, use_fade)  # new constants, or the held posture moves
        elif not use_fade:
            mode = 2  # PACK_NO_FADE
        elif live:
            mode = 1  # PACK_TARGET: the fade goes on from the vector's state, only the target is new
        else:
            rp = self._law_pack(kn, True)
        p0, p1 = self._p_des_l
        # the gravity torques: the kernel's own (an empty g) for the model's gravity, else the controller's
        if self._cycle_grav and self.compiled_gravity:
            if rp is self._cyc_rp and cp is self._cyc_cp:
                # both constants in the cycle's vector: robot_cycle_own, its compiled function
                # for these argument types (kn.direct_entry): the tick's own two vectors, an int
                # and Python floats
                fn = self._cycle_direct
                if fn is not None:
                    code = fn(self._cyc, self._qdt, mode, p0, p1)
                else:
                    args = (self._cyc, self._qdt, mode, p0, p1)
                    code = kn.robot_cycle_own(*args)
                    # found only from floats for the target (a later int converts, not the other way round)
                    ok = type(p0) is float and type(p1) is float
                    self._cycle_direct = kn.direct_entry(kn.robot_cycle_own, args) if ok else kn.robot_cycle_own
            else:  # (constants of another length than the vector's room: the dispatcher)
                code = kn.robot_cycle_packed(self._cyc, rp, cp, self._qdt, self._g_kernel, self._cycle_jac,
                                             mode, p0, p1)
        else:
            g = kernel_array(ctl._gravity(self.q))  # any array a gravity gives: the dispatcher
            code = kn.robot_cycle_packed(self._cyc, rp, cp, self._qdt, g, self._cycle_jac, mode, p0, p1)
        # p_uv is a view of the outputs: the kernel has written it
        pu, pv, depth, _, _, _, sat, fade_on = self._cycle_out.tolist()
        self._p_uv_l = [pu, pv]
        self.depth_m = depth
        self._jac_now = self._cycle_jac
        if code == 0:  # CYCLE_DONE: _law_unpack's writes, the interaction's left in the vector
            self._sat_this_cycle = sat != 0.0
            ctl.nonfinite = False
            if use_fade:
                self._law_live = True
                self._fade_on = fade_on != 0.0
            return 0
        return int(code)

    def _cycle_setup(self, kn: Any) -> np.ndarray | None:
        """The compiled cycle's constants for this robot model and these limits (None, and the
        compiled cycle off for this tick, when its model is not a WamModel whose Pinocchio chain the
        kernel covers: revolute-z joints in series, the end-effector frame on the last joint)."""
        from hardware.wam.model import WamModel

        model = self.model
        pm = getattr(model, "pin_model", None)
        frame_id = getattr(model, "ee_frame_id", None)
        sl = self.safety
        try:
            # the WamModel class exactly: its fk_jacobian is Pinocchio's frame placement and
            # world-aligned linear Jacobian of this chain, which the kernel computes
            if type(model) is not WamModel or pm is None or not isinstance(frame_id, int):
                raise ValueError("not a WamModel")
            cp = kn.cycle_params(pm, frame_id, self._c, self._u, self._v, self._n, sl._r2,
                                 sl.limits.workspace_depth_m, sl._dq_lim_l)
        except (ValueError, AttributeError, TypeError):
            self._cycle_params = False
            return None
        if cp.shape == self._cyc_cp.shape:  # into the cycle's vector (robot_cycle_own reads it there)
            self._cyc_cp[:] = cp
            cp = self._cyc_cp
        self._cycle_params = cp
        self._cycle_key = (sl, model)  # the limits and the model the constants were taken from
        # the kernel's gravity applies when the controller's gravity is this model's WamModel.gravity
        grav = self.controller._gravity
        self._cycle_grav = (getattr(grav, "__func__", None) is WamModel.gravity
                            and getattr(grav, "__self__", None) is model)
        return cp

    def _interaction_cycle(self, p_des_uv: list[float]) -> None:
        """The exercise's interaction force this robot cycle (fade, law, Jᵀ F within the limits)."""
        gain = self._fade.step()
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
        fu, fv = self._ilaw.force(pu, pv, vu, vv, p_des_uv[0], p_des_uv[1], gain)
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
            self._engage.start()

    def _engage_step(self) -> None:
        """Advance the held posture in force one robot cycle along the engagement profile
        (backend.control.motion.EngageProfile: quintic, zero velocity and acceleration at both ends)."""
        if self.safety.latched:  # the safe state takes over; a reset starts a new engagement
            self._engage.stop()
            return
        self.controller.set_engage_fraction(self._engage.step())

    def _check_trial_end(self) -> None:
        run = self._run
        if run is None:
            return
        status = run.end_status()
        if status is not None:
            self._end_trial(status)

    # ------------------------------------------------------------------ trial lifecycle
    def _start_trial(self, cfg: TrialConfig) -> None:
        s = self.settings
        run = RunningTrial(cfg, s, self._event)
        self.trial = cfg
        self._run = run
        self.chain.set_normalization(cfg.emg_normalization())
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
        fade_in = 1.0 / (fade_s * s.robot_rate_hz)
        # Fading out takes at least the cursor's slow-down: the subject's learned push along the
        # cursor's velocity then dies away with the force it was pushing against.
        self._fade_out_rate = 1.0 / (max(fade_s, s.cursor_ramp_s) * s.robot_rate_hz)
        law_key = lambda w: (w.kind, w.damping, w.stiffness, w.cap_n, w.far_m)  # noqa: E731
        if law_key(old_law) != law_key(self._ilaw):
            # A different law fades in from nothing (the previous one, if still fading out, is
            # replaced at once); the same law (back-to-back trials) carries on from where its
            # fade is: dropping a resistance the subject pushes against would make the hand lurch.
            self._fade.reset()
            self.interaction_force_uv = [0.0, 0.0]
        self._fade.set_rate(fade_in if self._ilaw.active else 0.0)
        self._extra_names = self._extra_columns(cfg.objective)
        self.trajectory = self.trajectory.continued(ellipse, morph_s=2.0)
        self._reset_interaction_stats()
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

    def _reset_interaction_stats(self) -> None:
        """The trial's interaction work and peak force (measured by the robot cycle) back to zero."""
        self._iwork = 0.0
        self._iforce_max = 0.0
        self._ip_prev = (0.0, 0.0)

    #: The RT process sets this: a trial's ``evidence`` (a landscape fit with its bootstrap,
    #: milliseconds) is left to the server, which completes it from the inputs the result carries
    #: (backend.control.evidence.complete_evidence); headless runs compute it here.
    defer_evidence: bool = False

    def _end_trial(self, status: str) -> None:
        self._drop_kplan()  # the result reads the trial's whole state
        cfg, run = self.trial, self._run
        if cfg is None or run is None:
            return
        result = run.result(interaction=(self._iwork, self._iforce_max), defer_evidence=self.defer_evidence)
        result["telemetry"] = self.telemetry_layout()
        if self._fade.rate > 0.0 or self._fade.value > 0.0:
            self._fade.set_rate(-self._fade_out_rate)  # fade the interaction out after the trial
        self._event("trial_ended", trial_id=cfg.trial_id, status=status, result=result)
        if cfg.objective_units != "volts":
            self.chain.set_normalization(None)  # idle rows and calibrations stay in volts
        self._J_last, self._J_f_last, self._theta_hat_last = run.J, run.J_f, run.theta_hat
        self.trial = None
        self._run = None
        self.last_result = {"trial_id": cfg.trial_id, "status": status, **result}
        self.flags = 0

    @property
    def p_des(self) -> np.ndarray:
        """The cursor's target in the display plane (m): a new array whenever it changed (the
        display may keep the one it was given)."""
        p = self._p_des
        if p is None:
            # after a compiled block (TrialKernel._unpack): a copy of the plan's cursor slots,
            # which only the plan's next block changes (and that block makes _p_des None again)
            p = self._p_des = self._p_des_src.copy()
        return p

    @p_des.setter
    def p_des(self, v: np.ndarray) -> None:
        self._p_des = v

    @property
    def trajectory(self) -> EllipseTrajectory:
        """The cursor's trajectory (its phase and shape current: the compiled path's written back
        first, see backend.rt.fastpath)."""
        self._flush_kplan()
        return self._trajectory

    @trajectory.setter
    def trajectory(self, tr: EllipseTrajectory) -> None:
        self._trajectory = tr

    @property
    def act(self) -> np.ndarray:
        """The activation envelopes of the last EMG sample (its channels)."""
        a = self._act
        if a is None:
            a = self._act = self._blk_env[-1].copy()  # (a copy: the tick writes _env_blk again)
        return a

    @act.setter
    def act(self, v: np.ndarray) -> None:
        self._act = v

    @property
    def emg_last(self) -> np.ndarray:
        """The last EMG sample (V, its channels)."""
        e = self._emg_last
        if e is None:
            e = self._emg_last = self._blk_samples[-1]
        return e

    @emg_last.setter
    def emg_last(self, v: np.ndarray) -> None:
        self._emg_last = v

    # the running trial's state, for readers outside the loop (the loop reads self._run)
    @property
    def run(self) -> RunningTrial | None:
        """The running trial (None between trials), its whole state current (the compiled path's
        state written back first, see backend.rt.fastpath)."""
        self._flush_kplan()
        return self._run

    @property
    def objective(self) -> Any:
        """The running trial's objective (None between trials)."""
        self._flush_kplan()
        return None if self._run is None else self._run.objective

    @property
    def esc(self) -> Any:
        """The running trial's seeker once it has started (None before and between trials)."""
        self._flush_kplan()
        return None if self._run is None else self._run.esc

    @property
    def detector(self) -> Any:
        """The running trial's convergence detector (None between trials)."""
        return None if self._run is None else self._run.detector

    # (the compiled path's t, J, J_f and θ̂ are the trial's after a flush: see backend.rt.fastpath)
    @property
    def t_trial(self) -> float:
        """Time into the running trial (s); 0 between trials."""
        self._flush_kplan()
        return 0.0 if self._run is None else self._run.t

    @property
    def J(self) -> float:
        """The objective's J: the running trial's, else the last trial's (0 before any)."""
        self._flush_kplan()
        return self._J_last if self._run is None else self._run.J

    @property
    def J_f(self) -> float:
        """The objective's filtered J: the running trial's, else the last trial's."""
        self._flush_kplan()
        return self._J_f_last if self._run is None else self._run.J_f

    @property
    def theta_hat(self) -> float:
        """The seeker's estimate θ̂ (rad): the running trial's, else the last trial's."""
        self._flush_kplan()
        return self._theta_hat_last if self._run is None else self._run.theta_hat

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
        self._drop_kplan()  # a command may read or change what the compiled path holds (weights, the trial)
        try:
            return self._command(cmd)
        except TrialConfigError as exc:
            return {"ok": False, "error": str(exc), "field": exc.field}
        except (ValueError, TypeError, KeyError) as exc:
            return {"ok": False, "error": f"invalid command: {exc}"}

    def _command(self, cmd: dict[str, Any]) -> dict[str, Any]:
        kind = cmd.get("type")
        handler = self.COMMANDS.get(kind) if isinstance(kind, str) else None
        if handler is None:
            return {"ok": False, "error": f"unknown command type {kind!r}; accepted: {', '.join(self.COMMANDS)}"}
        return handler(self, cmd)

    def _cmd_start_trial(self, cmd: dict[str, Any]) -> dict[str, Any]:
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

    def _cmd_stop(self, cmd: dict[str, Any]) -> dict[str, Any]:
        if self.trial is None:
            return {"ok": False, "error": "no trial running"}
        tid = cmd.get("trial_id")
        if tid is not None and int(tid) != self.trial.trial_id:
            return {"ok": False, "error": f"trial {tid} is not the running trial ({self.trial.trial_id})"}
        tid = self.trial.trial_id
        self._end_trial("stopped")
        return {"ok": True, "trial_id": tid}

    def _cmd_set_weights(self, cmd: dict[str, Any]) -> dict[str, Any]:
        if self.trial is None or self._run is None:
            return {"ok": False, "error": "no trial running"}
        try:
            w = validate_weights(cmd.get("weights"))
        except ValueError as exc:
            raise TrialConfigError("weights", str(exc)) from exc
        self._run.objective.set_weights(w)
        self.trial.weights = tuple(float(x) for x in w)
        self._event("weights", trial_id=self.trial.trial_id, weights=list(self.trial.weights))
        return {"ok": True, "weights": list(self.trial.weights)}

    def _cmd_estop(self, cmd: dict[str, Any]) -> dict[str, Any]:
        reason = str(cmd.get("reason") or "e-stop")
        # the RT loop's own overrun e-stop is told apart from a user's by its flag
        flag = SafetyFlag.OVERRUN_FAULT if cmd.get("cause") == "overrun" else SafetyFlag.ESTOP
        if self.safety.trip(reason, flag):
            self._on_safety_trip()
        return {"ok": True, "estop": True}

    def _cmd_reset(self, cmd: dict[str, Any]) -> dict[str, Any]:
        cause = self._cause_present()
        ok, err = self.safety.reset(None if cause is None else cause.refusal)
        if not ok:
            return {"ok": False, "error": err}
        self.fault = None
        self.flags = 0
        if self.rig.robot.state is DeviceState.INACTIVE:
            self.rig.robot.activate()
        # the arm has drifted under gravity support: take it back to the posture softly
        self._engage_pending = self.settings.engage_s > 0.0
        self._engage.reset()
        self._event("reset")
        return {"ok": True, "estop": False}

    def _cmd_display(self, cmd: dict[str, Any]) -> dict[str, Any]:
        msg = cmd.get("message")
        self.display_message = None if msg is None else str(msg)[:200]
        return {"ok": True, "message": self.display_message}

    def _cmd_status(self, cmd: dict[str, Any]) -> dict[str, Any]:
        return {"ok": True, "status": self.status}

    def _cmd_subject(self, cmd: dict[str, Any]) -> dict[str, Any]:
        """Simulated rigs only: ask the simulated subject to do something a real person is asked
        to do (contract a muscle for an MVC capture, rest, come back rested the next day)."""
        subj = self._subject
        if subj is None:
            return {"ok": False, "error": "this rig has no simulated subject; ask the person"}
        action = cmd.get("action")
        handler = _SUBJECT_ACTIONS.get(action) if isinstance(action, str) else None
        if handler is None:
            return {"ok": False, "error": f"unknown subject action {action!r}; accepted: {', '.join(_SUBJECT_ACTIONS)}"}
        return handler(subj, cmd)

    def _cmd_shutdown(self, cmd: dict[str, Any]) -> dict[str, Any]:
        if self.trial is not None:
            self._end_trial("aborted")
        self.safety.trip("shutdown", SafetyFlag.ESTOP)
        self.shutdown_requested = True
        return {"ok": True}

    #: Every command :meth:`command` accepts (``cmd["type"]``) and its handler; the unknown-command
    #: error lists these names, in this order.
    COMMANDS: ClassVar[dict[str, Callable[[Tick, dict[str, Any]], dict[str, Any]]]] = {
        "start_trial": _cmd_start_trial,
        "stop": _cmd_stop,
        "set_weights": _cmd_set_weights,
        "estop": _cmd_estop,
        "reset": _cmd_reset,
        "display": _cmd_display,
        "status": _cmd_status,
        "subject": _cmd_subject,
        "shutdown": _cmd_shutdown,
    }

    # ------------------------------------------------------------------ safe state
    def _cause_present(self) -> ResetCause | None:
        """The first of :data:`RESET_CAUSES` still present (it refuses a reset), or None."""
        for check in RESET_CAUSES:
            cause = check(self)
            if cause is not None:
                return cause
        return None

    def _causes_present(self) -> str | None:
        """Why a reset is refused now (the first cause still present), or None."""
        cause = self._cause_present()
        return None if cause is None else cause.refusal

    def _recovery(self) -> dict[str, Any] | None:
        """What the person must do to get out of the safe state: ``{"message": str, "distance_m":
        float | None}`` (distance still to cover before a reset is accepted), None when nothing is
        latched. Computed from the latest robot read, so it is live; the advice of the cause that
        refuses a reset (:data:`RESET_CAUSES`), or a general one when none is present."""
        if not self.safety.latched:
            return None
        cause = self._cause_present()
        if cause is not None:
            return {"message": cause.advice, "distance_m": cause.distance_m}
        return {"message": f"safe state ({self.safety.reason}): check the subject and the arm, then "
                "reset", "distance_m": None}

    @property
    def status(self) -> dict[str, Any]:
        self._flush_kplan()  # the flags and the trial's time (backend.rt.fastpath)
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


# ---------------------------------------------------------------------- subject actions
def _subject_effort(subj: SubjectHooks, cmd: dict[str, Any]) -> dict[str, Any]:
    muscle = cmd.get("muscle")
    level = float(cmd.get("level", 1.0))
    if not (0.0 <= level <= 1.0):
        raise TrialConfigError("level", f"must be in [0, 1], got {level}")
    subj.set_effort_override(muscle, level)
    return {"ok": True, "muscle": muscle, "level": level}


def _subject_clear_fatigue(subj: SubjectHooks, cmd: dict[str, Any]) -> dict[str, Any]:
    subj.clear_fatigue()
    return {"ok": True}


def _subject_rest(subj: SubjectHooks, cmd: dict[str, Any]) -> dict[str, Any]:
    subj.rest(float(cmd.get("duration_s", 0.0)))
    return {"ok": True}


#: The simulated subject's actions (``{"type": "subject", "action": ...}``) and their handlers.
_SUBJECT_ACTIONS: dict[str, Callable[[SubjectHooks, dict[str, Any]], dict[str, Any]]] = {
    "effort": _subject_effort,
    "clear_fatigue": _subject_clear_fatigue,
    "rest": _subject_rest,
}


# ---------------------------------------------------------------------- causes of the safe state
class ResetCause(NamedTuple):
    """A cause that keeps the safe state: why a reset is refused, what the person must do, and
    the distance (m) still to cover when the cause is a distance."""

    refusal: str
    advice: str
    distance_m: float | None = None


def _robot_fault(tick: Tick) -> ResetCause | None:
    robot = tick.rig.robot
    if robot.state is not DeviceState.FAULT:
        return None
    why = robot.fault_reason() or "unknown"
    return ResetCause(f"robot still faulted ({why})",
                      f"the robot reports a fault ({why}): release the pendant stop or power-cycle the arm, "
                      "then reset")


def _emg_fault(tick: Tick) -> ResetCause | None:
    emg = tick.rig.emg
    if emg.state is not DeviceState.FAULT:
        return None
    why = emg.fault_reason() or "unknown"
    return ResetCause(f"EMG source still faulted ({why})",
                      f"the EMG source reports a fault ({why}): reconnect the sensors, then reset")


def _joint_speed(tick: Tick) -> ResetCause | None:
    if not np.any(np.abs(tick.dq) > np.asarray(tick.settings.safety.dq_fault_rad_s)):
        return None
    return ResetCause("a joint still moves faster than its limit",
                      "the arm is still moving fast: let it come to rest, then reset")


def _sim_note(tick: Tick) -> str:
    return " (the simulated subject is bringing it back)" if tick.rig.simulated else ""


def _workspace_radius(tick: Tick) -> ResetCause | None:
    lim = tick.settings.safety.workspace_radius_m
    r = math.hypot(tick.p_uv[0], tick.p_uv[1])
    if not r > lim:
        return None
    to_go = r - lim
    return ResetCause(f"end-effector still outside the workspace ({r:.2f} m from centre)",
                      f"guide the handle back towards the centre of the ellipse, {to_go:.2f} m to go "
                      f"({r:.2f} m from centre, reset allowed within {lim:.2f} m)" + _sim_note(tick), to_go)


def _depth(tick: Tick) -> ResetCause | None:
    lim = tick.settings.safety.workspace_depth_m
    depth = abs(tick.depth_m)
    if not depth > lim:
        return None
    to_go = depth - lim
    return ResetCause(f"end-effector still {tick.depth_m:+.2f} m off the display plane",
                      f"guide the arm back to the plane, {to_go:.2f} m to go ({tick.depth_m:+.2f} m off the "
                      f"plane, reset allowed within {lim:.2f} m)" + _sim_note(tick), to_go)


#: What refuses a reset, in the order it is checked (the first present one is reported): robot
#: fault, EMG fault, joint speed, workspace radius, depth off the display plane. Each check gives
#: both the refusal text and the recovery advice (:attr:`Tick.status` ``recovery``).
RESET_CAUSES: tuple[Callable[[Tick], ResetCause | None], ...] = (
    _robot_fault,
    _emg_fault,
    _joint_speed,
    _workspace_radius,
    _depth,
)


def build_tick(rig: str = "sim", clock: Any = None, time_scale: float = 1.0, block: int = 1,
               **settings: Any) -> Tick:
    """Build a tick on the rig named by ``rig`` (see :mod:`hardware.registry`)."""
    from hardware.registry import make_rig

    rig_obj = make_rig(rig, clock=clock)
    if time_scale != 1.0 and not rig_obj.simulated:
        raise ValueError("time_scale other than 1 is only allowed on a simulated rig")
    ts = TickSettings(**settings) if settings else TickSettings()
    return Tick(rig_obj, ts, block=block)
