"""Simulated WAM: the 4-DOF rigid-body dynamics integrated at the robot rate.

``M(q)·ddq + C(q, dq)·dq + g(q) = τ − τ_f(dq) + τ_stop(q, dq) + J(q)ᵀ·F_ext`` (the paper's robot
model plus joint friction and hard stops), integrated with classic fourth-order Runge-Kutta over
each robot period (default 2 ms, optional substeps). The commanded torque ``τ`` and the hand's
force ``F_ext`` are held over the period (zero-order hold, as a 500 Hz controller and a sampled
subject deliver them); friction and the stops are re-evaluated at every RK4 stage.

Why RK4: the energy test (free arm, gravity on, no friction) needs < 0.1 % drift in 1 s. Measured
on free swings of the arm over 1 s at 2 ms, semi-implicit Euler errs by 0.2–0.5 % of the peak
kinetic energy, RK4 by ~1e-10. Four ABA calls per period keep the step at 15-25 µs (see
``benchmarks/wam_model.py``): away from the stops the stage algebra runs on Python floats, which
for four joints costs less than the numpy calls it replaces (same arithmetic, term by term).

Friction (the WAM is cable-driven, no gears, backdrivable). No identified values for this arm
are public in our references, so the defaults are an engineering estimate made on the motor
side and reflected through the transmission :data:`~hardware.wam.model.J2MP` (viscous terms
scale with the square of the ratio, Coulomb terms with the ratio, as for any reduction):
a motor-side Coulomb torque of 0.015 N·m and viscous coefficient 3e-4 N·m·s/rad per motor (the
order of a small brushless servomotor's bearing and cogging losses plus a capstan) give
Coulomb (0.63, 0.85, 0.50, 0.27) N·m and viscous (0.53, 0.48, 0.17, 0.10) N·m·s/rad at the joints.
At the hand, 0.73 m from J1/J2, that is about 1 N of dry drag: the paper's "almost negligible
interaction resistance". The Coulomb term is smoothed, ``f_c·tanh(dq/v_s)`` with
``v_s = 0.05 rad/s`` (3.7 cm/s at the hand, a tenth of the exercise speed), which keeps RK4 stable
at 2 ms even without armature.

Hard stops: beyond a joint limit a stiff spring-damper (1000 N·m/rad, 5 N·m·s/rad) pushes back,
never pulls; 25 N·m (the largest libbarrett output limit) then presses 1.4° into a stop.
Inside the limits the stops exert nothing, so the energy balance there is exact.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
import pinocchio as pin

from core import jit
from core.errors import ConfigurationError
from hardware.wam.model import J2MP, WamModel

__all__ = [
    "DEFAULT_FRICTION_COULOMB_NM",
    "DEFAULT_FRICTION_VISCOUS_NMS_RAD",
    "LIBBARRETT_KD",
    "LIBBARRETT_KP",
    "LIBBARRETT_TAU_LIMIT_NM",
    "PAPER_KD",
    "PAPER_KP",
    "SimWam",
    "SimWamError",
    "WamSimState",
]

_MOTOR_COULOMB_NM = 0.015
_MOTOR_VISCOUS_NMS_RAD = 3.0e-4

#: Joint-side Coulomb friction (N·m): motor-side 0.015 N·m times the column sums of |J2MP|.
DEFAULT_FRICTION_COULOMB_NM: tuple[float, ...] = tuple(
    float(v) for v in _MOTOR_COULOMB_NM * np.sum(np.abs(J2MP), axis=0)
)
#: Joint-side viscous friction (N·m·s/rad): motor-side 3e-4 times the squared column norms of J2MP.
DEFAULT_FRICTION_VISCOUS_NMS_RAD: tuple[float, ...] = tuple(
    float(v) for v in _MOTOR_VISCOUS_NMS_RAD * np.sum(J2MP * J2MP, axis=0)
)

#: libbarrett's default joint PD gains and output limits for the 4-DOF WAM.
LIBBARRETT_KP: tuple[float, ...] = (900.0, 2500.0, 600.0, 500.0)
LIBBARRETT_KD: tuple[float, ...] = (10.0, 20.0, 10.0, 2.5)
LIBBARRETT_TAU_LIMIT_NM: tuple[float, ...] = (25.0, 20.0, 15.0, 15.0)
#: The paper's controller: PD on J3, J4 only (zero gains on J1, J2), gravity compensation on all.
PAPER_KP: tuple[float, ...] = (0.0, 0.0, LIBBARRETT_KP[2], LIBBARRETT_KP[3])
PAPER_KD: tuple[float, ...] = (0.0, 0.0, LIBBARRETT_KD[2], LIBBARRETT_KD[3])


#: ``hardware.sim._kernels.rk4_free_steps_from`` and ``rk4_free_steps_kin`` once loaded (the
#: module imports numba; the first compiled step loads them).
_rk4_from: Any = None
_rk4_kin: Any = None


class SimWamError(ConfigurationError, ValueError):
    """Bad parameter or input given to the simulated WAM."""


@dataclass(slots=True)
class WamSimState:
    """Joint angles ``q`` (4,) rad and velocities ``dq`` (4,) rad/s. Steps return new arrays."""

    q: np.ndarray
    dq: np.ndarray


def _param_vec(x: object, name: str, lo: float = 0.0) -> np.ndarray:
    try:
        arr = np.array(x, dtype=float).reshape(-1)
    except (TypeError, ValueError) as exc:
        raise SimWamError(f"{name} must be 4 numbers >= {lo}, got {x!r}") from exc
    if arr.size == 1:
        arr = np.repeat(arr, 4)
    if arr.shape != (4,) or not np.all(np.isfinite(arr)) or np.any(arr < lo):
        raise SimWamError(f"{name} must be 4 finite numbers >= {lo} (or one for all), got {x!r}")
    return arr


def _positive(x: object, name: str) -> float:
    if not (isinstance(x, int | float) and math.isfinite(x) and x > 0):
        raise SimWamError(f"{name} must be a finite number > 0, got {x!r}")
    return float(x)


class SimWam:
    """Forward dynamics of the WAM at the robot rate.

    Parameters
    ----------
    model:
        The :class:`~hardware.wam.model.WamModel` (its armature and gravity settings apply).
    friction_viscous, friction_coulomb:
        Per-joint viscous (N·m·s/rad) and Coulomb (N·m) friction, 4 values >= 0 or one for all.
    dt_s:
        Default step (s): one robot period, 1/500.
    coulomb_velocity_scale_rad_s:
        ``v_s`` of the smooth Coulomb term ``f_c·tanh(dq/v_s)``.
    joint_stops, stop_stiffness_nm_rad, stop_damping_nms_rad:
        The one-sided spring-damper beyond the joint limits (see the module docstring).
    substeps:
        RK4 steps per call (1 is enough at 2 ms; raise it for stiffer stops or larger dt).
    """

    def __init__(
        self,
        model: WamModel,
        friction_viscous: Sequence[float] | float = DEFAULT_FRICTION_VISCOUS_NMS_RAD,
        friction_coulomb: Sequence[float] | float = DEFAULT_FRICTION_COULOMB_NM,
        dt_s: float = 1.0 / 500.0,
        coulomb_velocity_scale_rad_s: float = 0.05,
        joint_stops: bool = True,
        stop_stiffness_nm_rad: float = 1000.0,
        stop_damping_nms_rad: float = 5.0,
        substeps: int = 1,
    ) -> None:
        if not isinstance(model, WamModel):
            raise SimWamError(f"model must be a WamModel, got {type(model).__name__}")
        self.model = model
        self.friction_viscous = _param_vec(friction_viscous, "friction_viscous")
        self.friction_coulomb = _param_vec(friction_coulomb, "friction_coulomb")
        self.dt_s = _positive(dt_s, "dt_s")
        self.coulomb_velocity_scale_rad_s = _positive(
            coulomb_velocity_scale_rad_s, "coulomb_velocity_scale_rad_s"
        )
        self.joint_stops = bool(joint_stops)
        self.stop_stiffness_nm_rad = _positive(stop_stiffness_nm_rad, "stop_stiffness_nm_rad")
        if not (isinstance(stop_damping_nms_rad, int | float) and stop_damping_nms_rad >= 0):
            raise SimWamError(
                f"stop_damping_nms_rad must be a finite number >= 0, got {stop_damping_nms_rad!r}"
            )
        self.stop_damping_nms_rad = float(stop_damping_nms_rad)
        if not (isinstance(substeps, int) and substeps >= 1):
            raise SimWamError(f"substeps must be an integer >= 1, got {substeps!r}")
        self.substeps = substeps
        self._pm = model.pin_model
        self._pd = model.pin_data
        self._inv_vs = 1.0 / self.coulomb_velocity_scale_rad_s
        self._has_coulomb = bool(np.any(self.friction_coulomb > 0))
        self._q_min = np.array(model.q_min)
        self._q_max = np.array(model.q_max)
        self._q_min_list: list[float] = self._q_min.tolist()
        self._b_list: list[float] = self.friction_viscous.tolist()
        self._fc_list: list[float] = self.friction_coulomb.tolist()
        self._q_max_list: list[float] = self._q_max.tolist()

    # --- pieces of the right-hand side (also used by tests and the energy bookkeeping) -------
    def friction_torque(self, dq: np.ndarray) -> np.ndarray:
        """Friction torque (4,) N·m the joints must overcome, same sign as ``dq``:
        ``b·dq + f_c·tanh(dq/v_s)``. The dynamics subtract it."""
        tau = self.friction_viscous * dq
        if self._has_coulomb:
            tau = tau + self.friction_coulomb * np.tanh(dq * self._inv_vs)
        return tau

    def stop_torque(self, q: np.ndarray, dq: np.ndarray) -> np.ndarray:
        """Torque (4,) N·m of the hard stops: zero inside the limits, pushes back beyond them."""
        tau = np.zeros(4)
        if not self.joint_stops:
            return tau
        k, c = self.stop_stiffness_nm_rad, self.stop_damping_nms_rad
        below = self._q_min - q
        above = q - self._q_max
        for j in range(4):
            if below[j] > 0.0:
                tau[j] = max(k * below[j] - c * dq[j], 0.0)
            elif above[j] > 0.0:
                tau[j] = min(-k * above[j] - c * dq[j], 0.0)
        return tau

    def acceleration(self, q: np.ndarray, dq: np.ndarray, tau_nm: np.ndarray) -> np.ndarray:
        """ddq (4,) rad/s² for generalized input torque ``tau_nm`` (friction and stops added)."""
        tau = tau_nm - self.friction_torque(dq) + self.stop_torque(q, dq)
        return pin.aba(self._pm, self._pd, q, dq, tau)

    # --- stepping ----------------------------------------------------------------------------
    def step(
        self,
        state: WamSimState,
        tau_nm: np.ndarray,
        f_ext_w: np.ndarray | None = None,
        dt_s: float | None = None,
    ) -> WamSimState:
        """Advance one period (``dt_s``, default the robot period) and return the new state.

        ``tau_nm`` (4,) is the commanded joint torque, ``f_ext_w`` (3,) the force (N, world
        frame) the subject's hand applies at the end-effector, entering as ``J(q)ᵀ·F``; both are
        held over the period. Raises :class:`SimWamError` on wrong shapes or non-finite input.
        """
        tau = np.asarray(tau_nm, dtype=float)
        if tau.shape != (4,) or not np.isfinite(tau).all():
            raise SimWamError(f"tau_nm must be 4 finite values (N·m), got {tau_nm!r}")
        if f_ext_w is not None:
            f = np.asarray(f_ext_w, dtype=float)
            if f.shape != (3,) or not np.isfinite(f).all():
                raise SimWamError(f"f_ext_w must be 3 finite values (N, world), got {f_ext_w!r}")
            tau = tau + self.model.jacobian(state.q).T @ f
        return self.step_generalized(state, tau, dt_s)

    def step_generalized(
        self, state: WamSimState, tau_total_nm: np.ndarray, dt_s: float | None = None
    ) -> WamSimState:
        """Like :meth:`step` with the generalized torque ``τ + JᵀF`` already summed (4,), N·m.
        No input checks on ``tau_total_nm``: this is the fast path for validated inputs."""
        h_total = self.dt_s if dt_s is None else dt_s
        if not (h_total > 0.0 and math.isfinite(h_total)):
            raise SimWamError(f"dt_s must be a finite number > 0, got {dt_s!r}")
        h = h_total / self.substeps
        if jit.ENABLED:
            done = self._step_compiled(state, tau_total_nm, h)
            if done is not None:
                return done
        q = np.asarray(state.q, dtype=float)
        v = np.asarray(state.dq, dtype=float)
        ql: list[float] = q.tolist()
        vl: list[float] = v.tolist()
        tl: list[float] = np.asarray(tau_total_nm, dtype=float).tolist()
        for _ in range(self.substeps):
            if self.joint_stops and self._near_limits(ql, vl, h):
                q, v = self._rk4_general(np.array(ql), np.array(vl), np.array(tl), h)
                ql, vl = q.tolist(), v.tolist()
            else:
                ql, vl = self._rk4_free(ql, vl, tl, h)
        return WamSimState(q=np.array(ql), dq=np.array(vl))

    def step_with_force(
        self, state: WamSimState, tau_nm: np.ndarray, force_w: np.ndarray, jac: np.ndarray,
        dt_s: float | None = None,
    ) -> WamSimState:
        """:meth:`step_generalized` with ``τ + Fᵀ·J`` (``force_w`` (3,) N world, ``jac`` the
        end-effector Jacobian (3, 4) at ``state.q``) summed here: the simulated rig's period.
        With the kernels on, the sum and the RK4 step are one compiled call (the sum in index
        order, the reference's ``force.dot(jac)`` to rounding). No input checks: ``state`` and
        ``jac`` as the rig has them (float64 arrays: ``WamModel.fk_jacobian``'s, a step's)."""
        return self.step_rig(state, tau_nm, force_w, jac, dt_s)[0]

    def step_rig(
        self, state: WamSimState, tau_nm: np.ndarray, force_w: np.ndarray, jac: np.ndarray,
        dt_s: float | None = None,
    ) -> tuple[WamSimState, np.ndarray | None]:
        """:meth:`step_with_force`, plus the end-effector kinematics of the new state when the
        compiled step ran (else None): ``[p (3), J (3x4 row-major), J·dq (3)]``, what
        ``WamModel.fk_jacobian`` and ``J·dq`` give, to rounding (``_kernels.ee_kinematics``)."""
        if jit.ENABLED and _rk4_kin is not None and self.__dict__.get("_kconst") is not None:
            h_total = self.dt_s if dt_s is None else dt_s
            if h_total > 0.0 and math.isfinite(h_total):
                qv = np.empty((2, 4))
                tau_total = np.empty(4)
                kin = np.empty(18)
                if _rk4_kin(self._kconst, self._kee, state.q, state.dq,
                            jit.kernel_array(tau_nm), jit.kernel_array(force_w), jac,
                            h_total / self.substeps, self.substeps, qv, tau_total, kin):
                    return WamSimState(q=qv[0], dq=qv[1]), kin
                return self.step_generalized(state, tau_total, dt_s), None
        return self.step_generalized(state, tau_nm + force_w.dot(jac), dt_s), None

    def _step_compiled(
        self, state: WamSimState, tau_total_nm: np.ndarray, h: float
    ) -> WamSimState | None:
        """:meth:`step_generalized` through ``hardware.sim._kernels.rk4_free_steps`` (equal to
        the reference to rounding); None near the joint stops, where the reference path runs."""
        global _rk4_from, _rk4_kin
        fn = _rk4_from
        if fn is None:
            from hardware.sim import _kernels as kn

            fn = _rk4_from = kn.rk4_free_steps_from
            _rk4_kin = kn.rk4_free_steps_kin
        par = self.__dict__.get("_kconst")
        if par is None:
            from hardware.sim import _kernels as kn

            par = self._kconst = kn.integrator_params(
                self._pm, self.friction_viscous, self.friction_coulomb,
                self.coulomb_velocity_scale_rad_s, self.joint_stops, self._q_min, self._q_max,
            )
            self._kee = kn.ee_point(self._pm, self.model.ee_frame_id)
        qv = np.empty((2, 4))
        if fn(par, jit.kernel_array(state.q), jit.kernel_array(state.dq),
              jit.kernel_array(tau_total_nm), h, self.substeps, qv):
            return WamSimState(q=qv[0], dq=qv[1])
        return None

    def _near_limits(self, q: list[float], v: list[float], h: float) -> bool:
        """True unless every joint stays clear of its limits during a step of ``h`` s.

        The margin is |dq|·h plus 0.01 rad: covering 0.01 rad in one 2 ms step by acceleration
        alone takes 5000 rad/s², far beyond what 25 N·m or a hand force can give this arm.
        """
        lo, hi = self._q_min_list, self._q_max_list
        for j in range(4):
            qj = q[j]
            reach = abs(v[j]) * h + 0.01
            if qj - lo[j] < reach or hi[j] - qj < reach:
                return True
        return False

    def _rk4_free(
        self, q: list[float], v: list[float], tau: list[float], h: float
    ) -> tuple[list[float], list[float]]:
        """One RK4 step away from the stops, on Python floats (the per-tick hot path: the
        four-element vector algebra costs less this way than as numpy calls); friction inlined.
        Same arithmetic, term by term, as the array form in :meth:`_rk4_general`."""
        pm, pd, aba, arr, tanh = self._pm, self._pd, pin.aba, np.array, math.tanh
        b0, b1, b2, b3 = self._b_list
        c0, c1, c2, c3 = self._fc_list
        inv = self._inv_vs
        q0, q1, q2, q3 = q
        v0, v1, v2, v3 = v
        t0, t1, t2, t3 = tau
        half = 0.5 * h

        def acc(
            x0: float, x1: float, x2: float, x3: float, w0: float, w1: float, w2: float, w3: float
        ) -> list[float]:
            f = [
                t0 - b0 * w0 - c0 * tanh(w0 * inv),
                t1 - b1 * w1 - c1 * tanh(w1 * inv),
                t2 - b2 * w2 - c2 * tanh(w2 * inv),
                t3 - b3 * w3 - c3 * tanh(w3 * inv),
            ]
            out: list[float] = aba(pm, pd, arr((x0, x1, x2, x3)), arr((w0, w1, w2, w3)), arr(f)).tolist()
            return out

        a10, a11, a12, a13 = acc(q0, q1, q2, q3, v0, v1, v2, v3)
        v20, v21, v22, v23 = v0 + half * a10, v1 + half * a11, v2 + half * a12, v3 + half * a13
        a20, a21, a22, a23 = acc(
            q0 + half * v0, q1 + half * v1, q2 + half * v2, q3 + half * v3, v20, v21, v22, v23
        )
        v30, v31, v32, v33 = v0 + half * a20, v1 + half * a21, v2 + half * a22, v3 + half * a23
        a30, a31, a32, a33 = acc(
            q0 + half * v20, q1 + half * v21, q2 + half * v22, q3 + half * v23, v30, v31, v32, v33
        )
        v40, v41, v42, v43 = v0 + h * a30, v1 + h * a31, v2 + h * a32, v3 + h * a33
        a40, a41, a42, a43 = acc(
            q0 + h * v30, q1 + h * v31, q2 + h * v32, q3 + h * v33, v40, v41, v42, v43
        )
        sixth = h / 6.0
        return (
            [
                q0 + sixth * (v0 + 2.0 * (v20 + v30) + v40),
                q1 + sixth * (v1 + 2.0 * (v21 + v31) + v41),
                q2 + sixth * (v2 + 2.0 * (v22 + v32) + v42),
                q3 + sixth * (v3 + 2.0 * (v23 + v33) + v43),
            ],
            [
                v0 + sixth * (a10 + 2.0 * (a20 + a30) + a40),
                v1 + sixth * (a11 + 2.0 * (a21 + a31) + a41),
                v2 + sixth * (a12 + 2.0 * (a22 + a32) + a42),
                v3 + sixth * (a13 + 2.0 * (a23 + a33) + a43),
            ],
        )

    def _rk4_general(
        self, q: np.ndarray, v: np.ndarray, tau: np.ndarray, h: float
    ) -> tuple[np.ndarray, np.ndarray]:
        acc = self.acceleration
        half = 0.5 * h
        a1 = acc(q, v, tau)
        q2 = q + half * v
        v2 = v + half * a1
        a2 = acc(q2, v2, tau)
        q3 = q + half * v2
        v3 = v + half * a2
        a3 = acc(q3, v3, tau)
        q4 = q + h * v3
        v4 = v + h * a3
        a4 = acc(q4, v4, tau)
        sixth = h / 6.0
        return q + sixth * (v + 2.0 * (v2 + v3) + v4), v + sixth * (a1 + 2.0 * (a2 + a3) + a4)

    def total_energy(self, state: WamSimState) -> float:
        """Kinetic (armature included) plus gravitational potential energy (J)."""
        return self.model.kinetic_energy(state.q, state.dq) + self.model.potential_energy(state.q)
