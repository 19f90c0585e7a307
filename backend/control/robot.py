"""The robot control law: joint PD on chosen joints + gravity compensation, saturated per joint.

Paper (§3.1): ``τ = P e + D ė + g(q)``, ``e = q_des − q``, with diagonal gains that are zero on the
free joints (J1, J2 on the WAM: the subject moves them) and non-zero on the held ones (J3, J4);
gravity compensation on all joints. The target is at rest, so ``ė = −q̇``.

Optional assistance (off by default): a Cartesian spring-damper pulling the end-effector toward
P_des, ``τ += Jᵀ (K (p_des − p) − B v)``, with ``J`` the (3, n) linear Jacobian in the world
frame, ``p``/``v`` the end-effector position (m) and velocity (m/s), ``K`` (N/m) and ``B``
(N·s/m) scalars or per-axis (3,) diagonals.

Every joint torque is then clipped to ±``tau_limit_nm``; :meth:`PdGravityController.compute`
returns the clipped torques and a mask of the joints that were clipped. A non-finite torque
(bad state or gravity model output) is replaced by 0 N·m and flagged in the mask, and
:attr:`PdGravityController.nonfinite` is set, so nothing non-finite reaches the motors.

Exercise interaction (:class:`InteractionLaw`, :meth:`PdGravityController.compute_with_force`):
a Cartesian force in the display plane — ``resist``, ``F = −B v``; ``assist``, ``F = K (P_des − p)``
capped, faded in/out and faded out when the hand is far — added as ``Jᵀ F`` and scaled down as
a whole (never clipped joint by joint) where the torque limits would cut it, so the force the
robot delivers is always a non-negative multiple of the law's (``resist`` stays passive).

Units: rad, rad/s, N·m, m, m/s. ``compute`` does not raise on bad *values*; it raises
:class:`RobotControlError` only for a programming error (assist enabled without its inputs).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import Any

import numpy as np

from core.errors import ConfigurationError

__all__ = ["InteractionLaw", "PdGravityController", "RobotControlError", "paper_controller",
           "sampled_loop_spectral_radius"]


class RobotControlError(ConfigurationError, ValueError):
    """Bad controller gains, targets, limits or gravity model."""


def _vector(
    value: object, n: int | None, name: str, *, positive: bool = False, nonneg: bool = True
) -> np.ndarray:
    try:
        arr = np.array(value, dtype=np.float64)
    except (TypeError, ValueError):
        raise RobotControlError(f"{name} must be numbers, got {value!r}") from None
    if n is not None and arr.ndim == 0:
        arr = np.full(n, float(arr))
    if arr.ndim != 1 or arr.size == 0 or (n is not None and arr.shape != (n,)):
        want = f"({n},)" if n is not None else "(n_joints,)"
        raise RobotControlError(f"{name} must have shape {want}, got {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise RobotControlError(f"{name} must be finite, got {arr.tolist()}")
    if positive and np.any(arr <= 0.0):
        raise RobotControlError(f"{name} must be > 0 for every joint, got {arr.tolist()}")
    if nonneg and np.any(arr < 0.0):
        raise RobotControlError(f"{name} must be >= 0 for every entry, got {arr.tolist()}")
    return arr


def _cartesian_gain(value: object, name: str) -> np.ndarray:
    arr = np.array(value, dtype=np.float64)
    if arr.ndim == 0:
        arr = np.full(3, float(arr))
    if arr.shape != (3,) or not np.all(np.isfinite(arr)) or np.any(arr < 0.0):
        raise RobotControlError(
            f"{name} must be a finite number >= 0 or 3 such numbers (x, y, z), got {value!r}"
        )
    return arr


class PdGravityController:
    """``τ = sat(kp (q_des − q) − kd q̇ + g(q) [+ Jᵀ(K (p_des − p) − B v)])``.

    ``kp`` (N·m/rad) and ``kd`` (N·m·s/rad): per-joint gains >= 0 (zero on free joints);
    ``q_des`` (rad): the held posture; ``gravity``: callable ``q -> g(q)`` (N·m, one per joint),
    e.g. ``WamModel.gravity``; ``tau_limit_nm``: per-joint (or one common) limit > 0;
    ``assist_stiffness_n_m`` / ``assist_damping_n_s_m``: the optional Cartesian pull (0 = off).
    """

    def __init__(
        self,
        kp: object,
        kd: object,
        q_des: object,
        gravity: Callable[[np.ndarray], np.ndarray],
        tau_limit_nm: object,
        assist_stiffness_n_m: object = 0.0,
        assist_damping_n_s_m: object = 0.0,
    ) -> None:
        self._kp = _vector(kp, None, "kp")
        n = int(self._kp.shape[0])
        self._n = n
        self._kd = _vector(kd, n, "kd")
        self._q_des = _vector(q_des, n, "q_des", nonneg=False)
        self._limit = _vector(tau_limit_nm, n, "tau_limit_nm", positive=True)
        self._cache_values()
        if not callable(gravity):
            raise RobotControlError(f"gravity must be a callable q -> g(q) (N·m), got {gravity!r}")
        self._gravity = gravity
        self._k_assist = np.zeros(3)
        self._b_assist = np.zeros(3)
        self.set_assist(assist_stiffness_n_m, assist_damping_n_s_m)
        self.nonfinite = False
        # Soft engagement: the held posture in force is q_from + α (q_des − q_from); α = 1 is off.
        self._from_l: list[float] = self._q_des_l
        self._alpha = 1.0

    @property
    def n_joints(self) -> int:
        return self._n

    @property
    def kp(self) -> np.ndarray:
        return self._kp.copy()

    @property
    def kd(self) -> np.ndarray:
        return self._kd.copy()

    @property
    def q_des(self) -> np.ndarray:
        return self._q_des.copy()

    @property
    def tau_limit_nm(self) -> np.ndarray:
        return self._limit.copy()

    @property
    def assist_enabled(self) -> bool:
        return self._assist_on

    def set_q_des(self, q_des: object) -> None:
        """Change the held posture (rad)."""
        self._q_des = _vector(q_des, self._n, "q_des", nonneg=False)
        self._cache_values()

    @property
    def engaging(self) -> bool:
        """True while the held posture in force is still being blended toward ``q_des``."""
        return self._alpha < 1.0

    @property
    def q_des_in_force(self) -> np.ndarray:
        """The posture the law pulls toward now (``q_des`` unless engaging)."""
        return np.asarray(self._qd_now(), dtype=np.float64)

    def engage_from(self, q_now: object) -> None:
        """Start a soft engagement from the posture ``q_now`` (rad): the held posture in force is
        ``q_now`` until :meth:`set_engage_fraction` moves it toward ``q_des``. Without it, switching
        the law on with the arm away from ``q_des`` (after an e-stop, at power-up) saturates the
        torques and snaps the arm back."""
        self._from_l = _vector(q_now, self._n, "q_now", nonneg=False).tolist()
        self._alpha = 0.0

    def set_engage_fraction(self, alpha: float) -> None:
        """Where the held posture in force sits between the engagement start (0) and ``q_des`` (1)."""
        if not math.isfinite(alpha):
            raise RobotControlError(f"engage fraction must be a finite number in [0, 1], got {alpha!r}")
        self._alpha = 1.0 if alpha >= 1.0 else max(0.0, float(alpha))

    def _qd_now(self) -> list[float]:
        if self._alpha >= 1.0:
            return self._q_des_l
        a = self._alpha
        return [f + a * (d - f) for f, d in zip(self._from_l, self._q_des_l, strict=True)]

    def _cache_values(self) -> None:
        # Plain-float copies for compute_into (the robot-rate path): per-element float arithmetic
        # in the same term order as compute gives bit-identical torques without numpy overhead.
        self._kp_l: list[float] = self._kp.tolist()
        self._kd_l: list[float] = self._kd.tolist()
        self._q_des_l: list[float] = self._q_des.tolist()
        self._limit_l: list[float] = self._limit.tolist()

    def set_assist(self, stiffness_n_m: object = 0.0, damping_n_s_m: object = 0.0) -> None:
        """Set the Cartesian pull toward P_des: K (N/m) and B (N·s/m), scalars or (3,); 0 switches it off."""
        self._k_assist = _cartesian_gain(stiffness_n_m, "assist_stiffness_n_m")
        self._b_assist = _cartesian_gain(damping_n_s_m, "assist_damping_n_s_m")
        # cached: compute() runs at the robot rate
        self._assist_on = bool(np.any(self._k_assist > 0.0) or np.any(self._b_assist > 0.0))

    def reset(self) -> None:
        """Clear the non-finite flag (the law itself is memoryless)."""
        self.nonfinite = False

    def compute_into(self, q: np.ndarray, dq: np.ndarray, out: np.ndarray) -> bool:
        """Without assistance: write the saturated τ (N·m) for ``q`` (rad), ``dq`` (rad/s) into
        ``out`` ``(n_joints,)`` and return True when any joint was saturated (or non-finite).

        The same torques as :meth:`compute`; with assistance enabled use :meth:`compute`.
        """
        if self._assist_on:
            raise RobotControlError("assistance is enabled: use compute() with jac, p_w and p_des_w")
        g = self._gravity(q)
        gl = g.tolist() if isinstance(g, np.ndarray) else [float(v) for v in g]
        ql = q.tolist()
        dql = dq.tolist()
        kp, kd, lim = self._kp_l, self._kd_l, self._limit_l
        qd = self._q_des_l if self._alpha >= 1.0 else self._qd_now()
        taus = [0.0] * self._n
        sat = False
        for i in range(self._n):
            t = kp[i] * (qd[i] - ql[i]) - kd[i] * dql[i] + gl[i]
            if not math.isfinite(t):
                break
            li = lim[i]
            if t > li:
                t = li
                sat = True
            elif t < -li:
                t = -li
                sat = True
            taus[i] = t
        else:
            self.nonfinite = False
            out[:] = taus
            return sat
        # A non-finite torque: the general path replaces it by 0 N·m and flags it.
        tau, mask = self.compute(q, dq)
        out[:] = tau
        return bool(mask.any())

    def compute_with_force(
        self, q: np.ndarray, dq: np.ndarray, jac: np.ndarray, force_w: np.ndarray, out: np.ndarray
    ) -> tuple[bool, float]:
        """The law without assistance plus ``Jᵀ F`` for a Cartesian force ``force_w`` (3,) N.

        The force's torque is scaled by one factor ``s`` in [0, 1] so that no joint torque leaves
        its limit (or, on a joint the posture law already saturates, so that the force does not
        push it further); the rest is saturated as in :meth:`compute_into`. Writes τ into ``out``
        and returns ``(saturated, s)``: the force actually delivered is ``s · force_w``.
        """
        ex = (np.asarray(jac, dtype=np.float64).T @ np.asarray(force_w, dtype=np.float64)).tolist()
        return self.compute_with_torque(q, dq, ex, out)

    def compute_with_torque(
        self, q: np.ndarray, dq: np.ndarray, ex: list[float], out: np.ndarray
    ) -> tuple[bool, float]:
        """:meth:`compute_with_force` with the force's joint torque ``ex = Jᵀ F`` (plain floats)
        already computed (the robot-rate path)."""
        sat = self.compute_into(q, dq, out)
        if self.nonfinite:
            return True, 0.0
        base = out.tolist()
        # Unsaturated base torques: compute_into clipped them; recompute where it did.
        if sat:
            g = self._gravity(q)
            gl = g.tolist() if isinstance(g, np.ndarray) else [float(v) for v in g]
            qd = self._q_des_l if self._alpha >= 1.0 else self._qd_now()
            ql, dql = q.tolist(), dq.tolist()
            base = [self._kp_l[i] * (qd[i] - ql[i]) - self._kd_l[i] * dql[i] + gl[i] for i in range(self._n)]
        scale = 1.0
        lim = self._limit_l
        for i in range(self._n):
            e = ex[i]
            if e == 0.0 or not math.isfinite(e):
                if not math.isfinite(e):
                    scale = 0.0
                continue
            b = base[i]
            li = lim[i]
            ab = b if b >= 0.0 else -b
            room = li if li > ab else ab
            # largest s with |b + s e| <= room
            s_i = (room - b) / e if e > 0.0 else (-room - b) / e
            if s_i < scale:
                scale = s_i if s_i > 0.0 else 0.0
        sat_any = False
        taus = [0.0] * self._n
        for i in range(self._n):
            t = base[i] + scale * ex[i]
            li = lim[i]
            if t > li:
                t = li
                sat_any = True
            elif t < -li:
                t = -li
                sat_any = True
            taus[i] = t
        out[:] = taus
        return sat_any, scale

    def compute(
        self,
        q: np.ndarray,
        dq: np.ndarray,
        jac: np.ndarray | None = None,
        p_w: np.ndarray | None = None,
        v_w: np.ndarray | None = None,
        p_des_w: np.ndarray | None = None,
    ) -> tuple[np.ndarray, np.ndarray]:
        """Joint angles (rad) and velocities (rad/s) -> (saturated τ (N·m), saturated mask).

        With assistance enabled, ``jac`` (3, n), ``p_w`` and ``p_des_w`` (3,) are needed;
        ``v_w`` defaults to ``jac @ dq``.
        """
        q_arr = np.asarray(q, dtype=np.float64)
        dq_arr = np.asarray(dq, dtype=np.float64)
        q_des = self._q_des if self._alpha >= 1.0 else np.asarray(self._qd_now(), dtype=np.float64)
        tau = self._kp * (q_des - q_arr) - self._kd * dq_arr
        tau = tau + np.asarray(self._gravity(q_arr), dtype=np.float64)
        if self._assist_on:
            if jac is None or p_w is None or p_des_w is None:
                raise RobotControlError(
                    "assistance is enabled: compute() needs jac (3, n_joints), p_w (3,) and p_des_w (3,)"
                )
            jac_arr = np.asarray(jac, dtype=np.float64)
            vel = jac_arr @ dq_arr if v_w is None else np.asarray(v_w, dtype=np.float64)
            force = self._k_assist * (
                np.asarray(p_des_w, dtype=np.float64) - np.asarray(p_w, dtype=np.float64)
            )
            force = force - self._b_assist * vel
            tau = tau + jac_arr.T @ force
        lim = self._limit
        if np.isfinite(tau).all():
            self.nonfinite = False
            mask = np.abs(tau) > lim
            # minimum/maximum: np.clip's wrapper costs several µs at the robot rate
            return np.maximum(np.minimum(tau, lim, out=tau), -lim, out=tau), mask
        finite = np.isfinite(tau)
        self.nonfinite = True
        safe = np.where(finite, tau, 0.0)
        mask = ~finite | (np.abs(safe) > self._limit)
        return np.clip(safe, -self._limit, self._limit), mask


class InteractionLaw:
    """The exercise's force on the hand in the display plane (N), from plain floats (robot rate).

    ``kind``: ``"none"``, ``"resist"`` (``damping`` N·s/m) or ``"assist"`` (``stiffness`` N/m,
    ``cap_n`` N, ``far_m`` m). ``hard_cap_n`` is the safety supervisor's limit on any interaction
    force: the law never returns more, whatever the exercise asks. :meth:`force` takes the hand's
    position and velocity and the cursor in display coordinates (m, m/s) and ``fade`` in [0, 1]
    (the trial's fade-in/out, set by the tick); it returns ``(fu, fv)``.
    """

    __slots__ = ("kind", "damping", "stiffness", "cap_n", "far_m", "hard_cap_n", "_resist", "_assist")

    def __init__(
        self,
        kind: str = "none",
        damping: float = 0.0,
        stiffness: float = 0.0,
        cap_n: float = 20.0,
        far_m: float = 0.10,
        hard_cap_n: float = 20.0,
    ) -> None:
        if kind not in ("none", "resist", "assist"):
            raise RobotControlError(f"interaction must be none, resist or assist, got {kind!r}")
        for name, v in (("damping", damping), ("stiffness", stiffness)):
            if not (math.isfinite(v) and v >= 0.0):
                raise RobotControlError(f"interaction {name} must be finite and >= 0, got {v!r}")
        for name, v in (("cap_n", cap_n), ("far_m", far_m), ("hard_cap_n", hard_cap_n)):
            if not (math.isfinite(v) and v > 0.0):
                raise RobotControlError(f"interaction {name} must be finite and > 0, got {v!r}")
        self.kind = kind
        self.damping = float(damping)
        self.stiffness = float(stiffness)
        self.cap_n = min(float(cap_n), float(hard_cap_n))
        self.far_m = float(far_m)
        self.hard_cap_n = float(hard_cap_n)
        self._resist = kind == "resist" and self.damping > 0.0
        self._assist = kind == "assist" and self.stiffness > 0.0

    @property
    def active(self) -> bool:
        return self._resist or self._assist

    def force(self, pu: float, pv: float, vu: float, vv: float, du: float, dv: float, fade: float) -> tuple[float, float]:
        """Force (N) on the hand at ``(pu, pv)`` moving at ``(vu, vv)`` with the cursor at ``(du, dv)``."""
        if fade <= 0.0:
            return 0.0, 0.0
        if self._resist:
            fu = -self.damping * vu
            fv = -self.damping * vv
        elif self._assist:
            eu = du - pu
            ev = dv - pv
            dist = math.sqrt(eu * eu + ev * ev)
            far = self.far_m
            if dist >= 2.0 * far:
                return 0.0, 0.0
            if dist > far:  # fade out linearly between far_m and 2 far_m
                fade *= (2.0 * far - dist) / far
            fu = self.stiffness * eu
            fv = self.stiffness * ev
            mag = self.stiffness * dist
            if mag > self.cap_n:
                r = self.cap_n / mag
                fu *= r
                fv *= r
        else:
            return 0.0, 0.0
        fu *= fade
        fv *= fade
        # The hard limit, whatever the law computed (resist at high hand speed included).
        mag = math.sqrt(fu * fu + fv * fv)
        if mag > self.hard_cap_n:
            r = self.hard_cap_n / mag
            fu *= r
            fv *= r
        return fu, fv


def paper_controller(model: Any, q_des: np.ndarray | None = None, **overrides: Any) -> PdGravityController:
    """The paper's robot controller: PD holding J3, J4 at ``q_des`` (default NOMINAL_Q) with
    libbarrett's gains (kp 600/500, kd 10/2.5; zero on J1, J2), gravity compensation of
    ``model`` (anything with ``gravity(q)``) on all joints, libbarrett's output limits
    25/20/15/15 N·m. ``overrides`` replace any of ``kp``, ``kd``, ``tau_limit_nm``.

    The gains are the WAM's (:mod:`hardware.sim.wam`); the control law is ours, so the simulated
    WAM does not build its own controller: whoever drives it (the tick, a test) brings one."""
    from hardware.sim.wam import LIBBARRETT_TAU_LIMIT_NM, PAPER_KD, PAPER_KP
    from hardware.wam.model import NOMINAL_Q

    params: dict[str, Any] = {
        "kp": np.array(PAPER_KP),
        "kd": np.array(PAPER_KD),
        "tau_limit_nm": np.array(LIBBARRETT_TAU_LIMIT_NM),
    }
    unknown = set(overrides) - set(params)
    if unknown:
        raise RobotControlError(
            f"paper_controller got unknown override(s) {sorted(unknown)}; accepted: {sorted(params)}"
        )
    params.update(overrides)
    return PdGravityController(
        kp=params["kp"],
        kd=params["kd"],
        q_des=np.array(NOMINAL_Q if q_des is None else q_des, dtype=float),
        gravity=model.gravity,
        tau_limit_nm=params["tau_limit_nm"],
    )


def sampled_loop_spectral_radius(
    mass: object, stiffness: object, damping: object, period_s: float, viscous: object = None
) -> float:
    """Spectral radius of the sampled joint-space loop linearised about a posture.

    The arm ``M q̈ = −B_c q̇ + τ`` (``mass`` M (n, n) kg·m², ``viscous`` B_c (n, n) or None:
    the continuous joint friction) under a torque computed once per period from the sampled
    state and held (zero-order hold, as the 500-Hz tick applies it): ``τ_k = −K q_k − D q̇_k``,
    with ``stiffness`` K and ``damping`` D (n, n) the joint-space sum of everything sampled:
    the posture PD and, through ``Jᵀ … J``, the ``resist`` law's damping and the (simulated)
    hand's impedance. The loop is asymptotically stable iff the result is < 1.

    For one inertia ``I`` with damping ``b`` only, the map is ``v_{k+1} = (1 − bT/I) v_k``:
    stable exactly for ``b < 2I/T``. Raises :class:`RobotControlError` on bad shapes or values.
    """
    from scipy.linalg import expm  # lazy: analysis only, never on the robot-rate path

    m = np.atleast_2d(np.asarray(mass, dtype=np.float64))
    n = m.shape[0]
    mats = []
    for name, val in (("stiffness", stiffness), ("damping", damping), ("viscous", viscous)):
        a = np.zeros((n, n)) if val is None else np.atleast_2d(np.asarray(val, dtype=np.float64))
        if a.shape != (n, n) or not np.all(np.isfinite(a)):
            raise RobotControlError(f"{name} must be a finite ({n}, {n}) matrix, got shape {a.shape}")
        mats.append(a)
    if m.shape != (n, n) or not np.all(np.isfinite(m)):
        raise RobotControlError(f"mass must be a finite square matrix, got shape {m.shape}")
    if not (math.isfinite(period_s) and period_s > 0.0):
        raise RobotControlError(f"period_s must be a finite number > 0 (s), got {period_s!r}")
    k, d, bc = mats
    mi = np.linalg.inv(m)
    z = np.zeros((n, n))
    # [q̇; q̈] = A [q; q̇] + Bu τ, held τ: one matrix exponential of the augmented system.
    aug = np.block([[z, np.eye(n), z], [z, -mi @ bc, mi], [z, z, z]]) * period_s
    e = expm(aug)
    phi, gam = e[: 2 * n, : 2 * n], e[: 2 * n, 2 * n :]
    closed = phi - gam @ np.hstack([k, d])
    return float(np.max(np.abs(np.linalg.eigvals(closed))))
