"""Safety supervisor run inside the tick.

Per robot cycle it saturates joint torques, faults on joint-velocity and workspace limits, and
holds a latched e-stop that only an explicit :meth:`SafetySupervisor.reset` clears (and only once
its cause is gone). Per EMG sample it runs the EMG watchdog (no samples for longer than
``emg_timeout_s``, non-finite or saturated values), which freezes the ESC and flags the trial but
does not stop the robot; the tick evaluates the watchdog inline (it is on the per-sample path) and
keeps its state here. Nothing here allocates or logs: it runs at the loop rate.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from core.errors import ConfigurationError
from core.telemetry import SafetyFlag


class SafetyConfigError(ConfigurationError, ValueError):
    """Invalid safety limits."""


def _default_tau_limits() -> tuple[float, ...]:
    # libbarrett's default output limits for the 4-DOF WAM (N·m).
    return (25.0, 20.0, 15.0, 15.0)


def _default_dq_limits() -> tuple[float, ...]:
    # Exercise speeds are well under 1 rad/s (0.3 m ellipse in 2 s); 3 rad/s is a runaway.
    return (3.0, 3.0, 4.0, 4.0)


@dataclass(frozen=True)
class SafetyLimits:
    """Limits the supervisor enforces. Torques N·m, velocities rad/s, distances m, volts, seconds."""

    tau_limit_nm: tuple[float, ...] = field(default_factory=_default_tau_limits)
    dq_fault_rad_s: tuple[float, ...] = field(default_factory=_default_dq_limits)
    #: Fault when the end-effector leaves this radius around the ellipse centre in the display plane.
    workspace_radius_m: float = 0.40
    #: Fault when the end-effector is further than this from the display plane (depth).
    workspace_depth_m: float = 0.25
    #: EMG watchdog: no sample for longer than this freezes the ESC.
    emg_timeout_s: float = 0.05
    #: |EMG| at or above this counts as saturated (Trigno range is about ±11 mV).
    emg_saturation_v: float = 0.0109
    #: Consecutive robot read errors tolerated before the robot is declared faulted.
    max_robot_errors: int = 3
    #: Hard limit (N) on the exercise's interaction force at the hand (resist or assist),
    #: whatever the exercise asks; the robot law never exceeds it.
    interaction_force_max_n: float = 20.0

    def __post_init__(self) -> None:
        for name in ("tau_limit_nm", "dq_fault_rad_s"):
            vals = getattr(self, name)
            if len(vals) < 1 or not all(math.isfinite(v) and v > 0 for v in vals):
                raise SafetyConfigError(f"{name} must be one finite value > 0 per joint, got {vals!r}")
        if len(self.tau_limit_nm) != len(self.dq_fault_rad_s):
            raise SafetyConfigError(
                f"tau_limit_nm ({len(self.tau_limit_nm)} values) and dq_fault_rad_s "
                f"({len(self.dq_fault_rad_s)} values) must have one value per joint each")
        for name in ("workspace_radius_m", "workspace_depth_m", "emg_timeout_s", "emg_saturation_v",
                     "interaction_force_max_n"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v > 0):
                raise SafetyConfigError(f"{name} must be a finite value > 0, got {v!r}")
        if self.max_robot_errors < 1:
            raise SafetyConfigError(f"max_robot_errors must be >= 1, got {self.max_robot_errors}")


class SafetySupervisor:
    """Latched e-stop, per-cycle limits and the EMG watchdog.

    ``flags`` holds the :class:`SafetyFlag` bits of the current sample (latched bits stay set until
    :meth:`reset`); ``latched`` is True while the rig must stay in its safe state.
    """

    _LATCHING = (
        SafetyFlag.ESTOP
        | SafetyFlag.VELOCITY_FAULT
        | SafetyFlag.WORKSPACE_FAULT
        | SafetyFlag.OVERRUN_FAULT
        | SafetyFlag.ROBOT_FAULT
    )

    def __init__(self, limits: SafetyLimits | None = None) -> None:
        self.limits = limits or SafetyLimits()
        self._tau_lim = np.asarray(self.limits.tau_limit_nm, dtype=float)
        self._dq_lim = np.asarray(self.limits.dq_fault_rad_s, dtype=float)
        self._dq_lim_l: list[float] = self._dq_lim.tolist()
        self._nj = len(self._dq_lim)  # joints
        self._r2 = self.limits.workspace_radius_m**2
        self.reset_all()

    def reset_all(self) -> None:
        self.latched = False
        self.reason: str | None = None
        self.latched_flags = 0
        self.flags = 0
        self.robot_errors = 0
        # EMG watchdog state; the tick runs the checks inline on its per-sample path
        self.last_emg_t = 0.0
        self.emg_invalid_count = 0
        self.saturation_count = 0

    # -- latched e-stop ---------------------------------------------------------------------
    def trip(self, reason: str, flag: int = SafetyFlag.ESTOP) -> bool:
        """Latch the safe state. Returns True when this call latched it (first cause wins)."""
        self.latched_flags |= int(flag) | int(SafetyFlag.ESTOP)
        if self.latched:
            return False
        self.latched = True
        self.reason = reason
        return True

    def reset(self, causes_present: str | None = None) -> tuple[bool, str | None]:
        """Clear the latch if nothing still calls for it. ``causes_present`` is the caller's own
        check (e.g. the robot is still faulted); a non-empty string refuses the reset."""
        if causes_present:
            return False, f"cannot reset: {causes_present}"
        self.latched = False
        self.reason = None
        self.latched_flags = 0
        self.robot_errors = 0
        return True, None

    # -- robot cycle --------------------------------------------------------------------------
    def check_motion(self, dq: np.ndarray, p_uv: np.ndarray, depth_m: float) -> None:
        """Fault on joint-velocity or workspace limits (latching)."""
        # plain floats: the same comparisons and products as on numpy scalars, at a fraction of the cost
        dql = dq.tolist() if isinstance(dq, np.ndarray) else [float(x) for x in dq]
        lim = self._dq_lim_l
        for i in range(self._nj):
            v = dql[i]
            if abs(v) > lim[i] or not math.isfinite(v):
                self.trip(
                    f"joint {i + 1} velocity {v:.2f} rad/s beyond limit {lim[i]:.2f}",
                    SafetyFlag.VELOCITY_FAULT,
                )
                return
        pu, pv = p_uv.tolist() if isinstance(p_uv, np.ndarray) else (float(p_uv[0]), float(p_uv[1]))
        r2 = pu * pu + pv * pv
        if not (math.isfinite(r2) and math.isfinite(depth_m)):
            # a NaN joint angle: no position, no gravity model; never run on it
            self.trip("robot reported non-finite joint angles", SafetyFlag.ROBOT_FAULT)
            return
        if r2 > self._r2 or abs(depth_m) > self.limits.workspace_depth_m:
            self.trip(
                f"end-effector left the workspace ({math.sqrt(r2):.2f} m from centre, "
                f"{depth_m:+.2f} m off plane)",
                SafetyFlag.WORKSPACE_FAULT,
            )

    def robot_read_failed(self, fault: bool, reason: str | None) -> None:
        self.robot_errors += 1
        if fault or self.robot_errors >= self.limits.max_robot_errors:
            self.trip(f"robot fault: {reason or 'no response'}", SafetyFlag.ROBOT_FAULT)

    def robot_read_ok(self) -> None:
        self.robot_errors = 0

    def saturate(self, tau: np.ndarray) -> bool:
        """Clip ``tau`` in place to the per-joint limits; True when any joint was clipped."""
        lim = self._tau_lim
        hit = False
        for i in range(self._nj):
            v = tau[i]
            if v > lim[i]:
                tau[i] = lim[i]
                hit = True
            elif v < -lim[i]:
                tau[i] = -lim[i]
                hit = True
            elif v != v:  # NaN torque: never send it
                tau[i] = 0.0
                hit = True
        if hit:
            self.saturation_count += 1
        return hit
