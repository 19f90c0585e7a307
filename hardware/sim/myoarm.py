"""A simulated subject whose body is MuJoCo's MyoArm (MoBL, Holzbaur et al. 2005) musculoskeletal model.

:class:`MyoArmSubject` is a :class:`~hardware.sim.subject.SimSubject` with another body: the
tracking behaviour (delay, prediction, hand impedance, motor noise), the effort override, the
activation dynamics, the fatigue model and the EMG synthesis are the built-in subject's code,
unchanged; only :meth:`_build_body` and :meth:`_solve` differ. The body is
:class:`MyoArmBody`, which gives ``SimSubject`` the same four calls the built-in
:class:`~hardware.sim.arm.Arm` gives it (``ik``, ``ik_xyz``, ``gravity_torque``,
``joint_torques``), in MoBL's four independent coordinates ``elv_angle``, ``shoulder_elv``,
``shoulder_rot``, ``elbow_flexion`` (rad). Choices and sources: docs/myoarm.md.

Kinematics. MyoArm's shoulder girdle (sternoclavicular, acromioclavicular, scapulothoracic and
the "unrotated" humeral frames) is driven by ``shoulder_elv`` and ``elv_angle`` through the
model's own joint-coupling equalities (linear in this version; MoBL's scapulohumeral rhythm).
We impose them kinematically: ``q_full = q_fixed + G·q`` with the constant (38, 4) coupling
matrix ``G`` read from the model. Generalised forces and moment arms on the independent
coordinates are then ``Gᵀ τ_full`` and ``R_full·G`` (virtual work). Forearm rotation, wrist and
fingers are held at 0 (neutral; the fixation — the grip on the handle, a rigid wrist — takes
whatever torque they see). MuJoCo's constraint solver, contacts and joint damping are disabled.

Placement. The same rules as the built-in subject (``Arm.place_shoulder``): the hand at the
ellipse centre at ``reach_fraction`` of the full reach (gleno-humeral centre to grip, elbow
straight), the GH centre ``shoulder_above_hand_m`` above it and in front; the elbow swivel about
the GH-grip line held at ``elbow_swivel_deg`` from its lowest point. Because MoBL's GH centre
moves with the scapulohumeral rhythm, the rule holds at the centre posture (the model is
translated until the GH centre there is where the rule puts it); elsewhere on the ellipse the
GH centre moves with the girdle.

Muscles. Every MyoArm muscle that spans the shoulder or elbow and no wrist or finger joint
(26 of 63). Their moment arms are MuJoCo's ``actuator_moment`` (tendon paths with wrapping);
their capacities the model's own force-length-velocity curves (``actuator_force`` at
activation 1 minus at 0, which is the passive force), scaled by strength, residual capacity
``1 − M_F``. Static optimisation (``min Σ a²``, ``C a = τ − τ_passive``, ``0 ≤ a ≤ 1``) is the
built-in subject's warm-started solver.
"""

from __future__ import annotations

import functools
import math
import warnings
from collections.abc import Sequence
from types import SimpleNamespace
from typing import Any

import numpy as np

from core.constants import MUSCLES
from core.errors import ConfigurationError
from hardware.sim.arm import Arm, ArmError
from hardware.sim.profiles import SubjectProfile
from hardware.sim.subject import SimSubject

__all__ = [
    "CHANNEL_MUSCLES",
    "INDEPENDENT_COORDS",
    "MyoArmBody",
    "MyoArmSubject",
    "MyoArmUnavailable",
    "myoarm_model",
]

#: MoBL's independent arm coordinates (MyoArm joint names), the order of ``q``.
INDEPENDENT_COORDS: tuple[str, ...] = (
    "elv_angle_r",
    "shoulder_elv_r",
    "shoulder_rot_r",
    "elbow_flexion_r",
)
#: Joints whose muscles are left out (the wrist and fingers are fixed; a muscle that crosses
#: them would have its wrist/finger torque unbalanced).
_FIXED_DISTAL = (
    "deviation_r",
    "flexion_r",
    "cmc_flexion",
    "cmc_abduction",
    "mp_flexion_r",
    "ip_flexion_r",
)
#: EMG channels (the protocol's MUSCLES order) as weights of MyoArm muscles: one electrode over
#: each muscle; the biceps electrode sees both heads equally, the pectoralis electrode the
#: clavicular part (PECM1) and the sternocostal part (PECM2 + PECM3) equally, as the built-in
#: subject's channel matrix does.
CHANNEL_MUSCLES: dict[str, dict[str, float]] = {
    "lateral_deltoid": {"DELT2": 1.0},
    "anterior_deltoid": {"DELT1": 1.0},
    "biceps_brachii": {"BIClong": 0.5, "BICshort": 0.5},
    "pectoralis_major": {"PECM1": 0.5, "PECM2": 0.25, "PECM3": 0.25},
}
#: The same manual-muscle-test synergists as the built-in subject, in MyoArm's names.
_EFFORT_SYNERGISTS: dict[str, tuple[str, ...]] = {
    "lateral_deltoid": ("DELT1", "SUPSP"),
    "anterior_deltoid": ("DELT2", "PECM1", "CORB"),
    "biceps_brachii": ("BRA", "BRD"),
    "pectoralis_major": ("DELT1", "CORB"),
}
_EFFORT_COMPARTMENTS: dict[str, tuple[str, ...]] = {
    m: tuple(ws) for m, ws in CHANNEL_MUSCLES.items()
}
#: MuJoCo world → WAM world: MyoArm's thorax faces −y_mj with its right along −x_mj, z up; the
#: subject faces −x_w with his right along +y_w (docs/subject-model.md "Frames").
_R_WM = np.array([[0.0, 1.0, 0.0], [-1.0, 0.0, 0.0], [0.0, 0.0, 1.0]])
#: Bodies whose origins are the gleno-humeral centre, the elbow centre and the grip (the
#: third metacarpal's origin in MyoArm, at the centre of the palm; docs/myoarm.md).
_GH_BODY, _ELBOW_BODY, _GRIP_BODY = "humerus_r", "ulna_r", "thirdmc_r"
_IK_TOL_M = 1e-6
_IK_MAX_ITER = 30
_IK_MAX_STEP_RAD = 0.3
#: A centre posture to start the placement's IK from (flexion plane, arm forward, elbow bent).
_Q_START = (math.radians(80.0), math.radians(40.0), 0.0, math.radians(90.0))


class MyoArmUnavailable(ConfigurationError, ImportError):
    """MuJoCo or myo-sim is not installed (the ``myoarm`` extra)."""


@functools.lru_cache(maxsize=1)
def myoarm_model() -> Any:
    """The compiled MyoArm ``MjModel`` (right arm), shared read-only by every subject: built once
    per process with ``myo_sim.build.compose.build_spec("myoarm_r")`` (about 1 s). Contacts,
    constraints (the coupling is imposed kinematically) and passive joint damping are disabled."""
    try:
        import mujoco
        from myo_sim.build.compose import build_spec
    except ImportError as exc:  # pragma: no cover - exercised only without the extra
        raise MyoArmUnavailable(
            "the MyoArm subject needs MuJoCo and myo-sim: pip install 'myoseek[myoarm]' "
            f"(the 'myoarm' extra); import failed: {exc}"
        ) from exc
    # myo-sim attaches specs with an empty prefix, and MuJoCo warns about that on every build:
    # to stderr and into MUJOCO_LOG.TXT in the working directory. Swallow that one notice (and
    # only while building); any other MuJoCo warning still reaches the previous handler.
    previous = mujoco.get_mju_user_warning()

    def _warning(msg: str) -> None:
        if "empty prefix" in msg:
            return
        if previous is not None:
            previous(msg)
        else:
            warnings.warn(f"MuJoCo: {msg}", RuntimeWarning, stacklevel=2)

    mujoco.set_mju_user_warning(_warning)
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")  # the same notice, raised again as a Python warning
            model = build_spec("myoarm_r").compile()
    finally:
        mujoco.set_mju_user_warning(previous)
    # MoBL's massless "phantom" bodies (the girdle's intermediate frames) carry a placeholder
    # inertia of 1 kg·m² in MyoArm (a converter's stand-in for zero); through the coupling that
    # would add ~1.3 kg·m² to elv_angle and shoulder_elv, ten times the whole arm's. Zero them
    # (to MuJoCo's smallest positive value); their 1 g masses stay.
    for b in range(model.nbody):
        if "phant" in model.body(b).name:
            model.body_inertia[b] = 1e-9
    dis = mujoco.mjtDisableBit
    model.opt.disableflags |= int(
        dis.mjDSBL_CONTACT | dis.mjDSBL_CONSTRAINT | dis.mjDSBL_DAMPER | dis.mjDSBL_SPRING
    )
    return model


def _coupling(model: Any) -> tuple[np.ndarray, list[int]]:
    """(nv, 4) matrix ``G`` with ``q_full = G q`` (plus fixed joints at 0) from the model's
    joint-coupling equalities, and the dof index of each independent coordinate."""
    import mujoco

    jid = {model.joint(i).name: i for i in range(model.njnt)}
    ind = [jid[n] for n in INDEPENDENT_COORDS]
    dof = [int(model.jnt_dofadr[j]) for j in ind]
    g = np.zeros((model.nv, len(ind)))
    for k, d in enumerate(dof):
        g[d, k] = 1.0
    for e in range(model.neq):
        if model.eq_type[e] != mujoco.mjtEq.mjEQ_JOINT:
            continue
        a, b = int(model.eq_obj1id[e]), int(model.eq_obj2id[e])
        coef = model.eq_data[e, :5]
        if b not in ind:
            raise ArmError(f"MyoArm coupling {model.eq(e).name} is driven by a dependent joint")
        if (
            abs(coef[0]) > 1e-12
            or np.any(np.abs(coef[2:]) > 1e-12)
            or model.qpos0[model.jnt_qposadr[a]] != 0.0
        ):
            raise ArmError(f"MyoArm coupling {model.eq(e).name} is not linear: {coef}")
        g[model.jnt_dofadr[a], ind.index(b)] = coef[1]
    return g, dof


def _swivel(s: Sequence[float], e: Sequence[float], h: Sequence[float]) -> float:
    """Elbow swivel (rad) about the shoulder-hand line, MuJoCo frame: 0 at the lowest point of the
    elbow circle, positive lateral (the right arm's lateral is −x_mj). Scalar arithmetic: it runs
    five times per IK iteration."""
    nx, ny, nz = h[0] - s[0], h[1] - s[1], h[2] - s[2]
    inv = 1.0 / math.sqrt(nx * nx + ny * ny + nz * nz)
    nx, ny, nz = nx * inv, ny * inv, nz * inv
    wx, wy, wz = e[0] - s[0], e[1] - s[1], e[2] - s[2]
    k = wx * nx + wy * ny + wz * nz
    wx, wy, wz = wx - k * nx, wy - k * ny, wz - k * nz
    # "down" = −z made normal to n
    dx, dy, dz = nz * nx, nz * ny, nz * nz - 1.0
    inv = 1.0 / math.sqrt(dx * dx + dy * dy + dz * dz)
    dx, dy, dz = dx * inv, dy * inv, dz * inv
    # "out" = n × down, turned to the lateral side (−x_mj)
    ox, oy, oz = ny * dz - nz * dy, nz * dx - nx * dz, nx * dy - ny * dx
    if ox > 0.0:
        ox, oy, oz = -ox, -oy, -oz
    return math.atan2(wx * ox + wy * oy + wz * oz, wx * dx + wy * dy + wz * dz)


class MyoArmBody:
    """MyoArm kinematics and dynamics in the WAM world frame, with the built-in :class:`Arm`'s
    interface (see the module docstring). ``left`` mirrors the right-arm model through the
    sagittal plane of the ellipse centre (``y → 2 y_c − y``), on the way in and out, as the
    built-in subject does."""

    def __init__(
        self,
        center_w: np.ndarray,
        reach_fraction: float,
        shoulder_above_hand_m: float,
        shoulder_lateral_m: float,
        *,
        left: bool = False,
        swivel_rad: float = math.radians(20.0),
    ) -> None:
        import mujoco

        self._mj = mujoco
        self.model = m = myoarm_model()
        self.data = mujoco.MjData(m)
        self.left = bool(left)
        self.swivel_rad = float(swivel_rad)
        self._G, self._dof = _coupling(m)
        self._GT = np.ascontiguousarray(self._G.T)
        self._qlo = np.array([m.jnt_range[m.joint(n).id][0] for n in INDEPENDENT_COORDS])
        self._qhi = np.array([m.jnt_range[m.joint(n).id][1] for n in INDEPENDENT_COORDS])
        self._b_gh = m.body(_GH_BODY).id
        self._b_el = m.body(_ELBOW_BODY).id
        self._b_gr = m.body(_GRIP_BODY).id
        self._jac = np.zeros((3, m.nv))
        self._jac2 = np.zeros((3, m.nv))
        self._jac3 = np.zeros((3, m.nv))
        self._moment = np.zeros((m.nu, m.nv))
        self._mirror_y = float(center_w[1])
        c = np.asarray(center_w, dtype=float)
        # Full reach: GH centre to grip, elbow straight, arm hanging.
        self._set_q(np.zeros(4))
        mujoco.mj_kinematics(m, self.data)
        self.full_reach_m = float(
            np.linalg.norm(self.data.xpos[self._b_gr] - self.data.xpos[self._b_gh])
        )
        shoulder = Arm.place_shoulder(
            c,
            SimpleNamespace(full_reach_m=self.full_reach_m),  # type: ignore[arg-type]  # only field read
            reach_fraction,
            shoulder_above_hand_m,
            shoulder_lateral_m,
            left=False,  # the right-arm model; a left subject is its mirror image
        )
        # Translate the model until its GH centre, at the posture that holds the centre, is there.
        self._o = shoulder - _R_WM @ self.data.xpos[self._b_gh]
        self._q_ik = np.array(_Q_START)
        for _ in range(20):
            self._solve_ik(_R_WM.T @ (c - self._o))
            gh = _R_WM @ self.data.xpos[self._b_gh] + self._o
            self._o = self._o + (shoulder - gh)
            if float(np.linalg.norm(shoulder - gh)) < 1e-7:
                break
        self.shoulder_w = shoulder if not self.left else self._mirror(shoulder)
        self.q_center = self._solve_ik(_R_WM.T @ (c - self._o)).copy()
        self._q_ik_prev = self.q_center.copy()

    # --- the Arm interface used by SimSubject ----------------------------------------------
    def ik(self, p_w: np.ndarray) -> np.ndarray:
        """Independent coordinates (4,) rad that put the grip at ``p_w`` (world, m)."""
        p = np.asarray(p_w, dtype=float)
        return np.array(self.ik_xyz(float(p[0]), float(p[1]), float(p[2])))

    def ik_xyz(self, x: float, y: float, z: float) -> tuple[float, ...]:
        if self.left:
            y = 2.0 * self._mirror_y - y
        o = self._o
        # _R_WM.T applied by hand: p_mj = (−(y − o_y), x − o_x, z − o_z).
        t = np.array([-(y - o[1]), x - o[0], z - o[2]])
        # The hand moves smoothly between muscle updates: start from the linear extrapolation of
        # the last two solutions (one Newton step instead of two, typically).
        q_last = self._q_ik
        self._q_ik = np.minimum(np.maximum(2.0 * q_last - self._q_ik_prev, self._qlo), self._qhi)
        try:
            q = self._solve_ik(t)
        except ArmError:
            self._q_ik = q_last
            q = self._solve_ik(t)
        self._q_ik_prev = q_last
        return tuple(q.tolist())

    def gravity_torque(self, q: np.ndarray) -> np.ndarray:
        """Torques (4,) N·m that hold the arm still at ``q``."""
        z = np.zeros(4)
        return self.joint_torques(q, z, z, np.zeros(3))

    def joint_torques(
        self, q: np.ndarray, dq: np.ndarray, ddq: np.ndarray, force_w: np.ndarray
    ) -> np.ndarray:
        """Torques (4,) N·m on the independent coordinates for the motion ``q, dq, ddq`` with
        the hand pushing the robot with ``force_w`` (N, world): MuJoCo inverse dynamics of the
        whole coupled chain plus the grip Jacobian's transpose times the force, projected with
        ``Gᵀ``. Leaves the model data at this state (muscle lengths, velocities, moments)."""
        mj, m, d = self._mj, self.model, self.data
        g = self._G
        d.qpos[:] = g.dot(np.asarray(q, dtype=float))
        d.qvel[:] = g.dot(np.asarray(dq, dtype=float))
        d.qacc[:] = g.dot(np.asarray(ddq, dtype=float))
        mj.mj_inverse(m, d)
        f = np.asarray(force_w, dtype=float)
        fx, fy, fz = float(f[0]), float(f[1]), float(f[2])
        if self.left:
            fy = -fy
        tau = d.qfrc_inverse.copy()
        if fx or fy or fz:
            mj.mj_jacBody(m, d, self._jac, None, self._b_gr)
            # Force in the MuJoCo frame: _R_WM.T @ (fx, fy, fz) = (−fy, fx, fz).
            tau += self._jac.T.dot(np.array([-fy, fx, fz]))
        self.state_q = tuple(float(v) for v in q)
        return self._GT.dot(tau)

    # --- muscles ------------------------------------------------------------------------------
    def muscle_state(self, sel: np.ndarray, with_velocity: bool) -> tuple[np.ndarray, ...]:
        """At the state of the last :meth:`joint_torques`: moment arms (n, 4) m of the muscles
        ``sel`` on the independent coordinates (∂length/∂q, MuJoCo's sign), their active force at
        full activation (n,) N (the model's force-length-velocity curve, ≤ 0: tension) and their
        passive force (n,) N. ``with_velocity=False`` evaluates the force-velocity factor at 0."""
        mj, m, d = self._mj, self.model, self.data
        mj.mju_sparse2dense(
            self._moment, d.actuator_moment, d.moment_rownnz, d.moment_rowadr, d.moment_colind
        )
        r = self._moment[sel].dot(self._G)
        if not with_velocity:
            d.actuator_velocity[:] = 0.0
        d.act[:] = 1.0
        mj.mj_fwdActuation(m, d)
        full = d.actuator_force[sel]
        d.act[:] = 0.0
        mj.mj_fwdActuation(m, d)
        passive = d.actuator_force[sel]
        return r, full - passive, passive.copy()

    def points_w(self, q: Sequence[float]) -> dict[str, np.ndarray]:
        """GH centre, elbow centre and grip (world, m) at ``q``."""
        self._set_q(np.asarray(q, dtype=float))
        self._mj.mj_kinematics(self.model, self.data)
        out = {}
        for key, b in (("shoulder", self._b_gh), ("elbow", self._b_el), ("grip", self._b_gr)):
            p = _R_WM @ self.data.xpos[b] + self._o
            out[key] = self._mirror(p) if self.left else p
        return out

    def swivel_at(self, q: Sequence[float]) -> float:
        """The elbow swivel (rad) at ``q`` (the rule holds it at :attr:`swivel_rad`)."""
        self._set_q(np.asarray(q, dtype=float))
        self._mj.mj_kinematics(self.model, self.data)
        xp = self.data.xpos
        return _swivel(xp[self._b_gh], xp[self._b_el], xp[self._b_gr])

    def restart(self) -> None:
        """Forget the IK warm start (back to the centre posture): a new trial repeats exactly."""
        self._q_ik = self.q_center.copy()
        self._q_ik_prev = self.q_center.copy()

    # --- internals ---------------------------------------------------------------------------
    def _mirror(self, p: np.ndarray) -> np.ndarray:
        return np.array([p[0], 2.0 * self._mirror_y - p[1], p[2]])

    def _set_q(self, q: np.ndarray) -> None:
        self.data.qpos[:] = self._G.dot(q)

    def _solve_ik(self, target_mj: np.ndarray) -> np.ndarray:
        """Newton on (grip − target, swivel − rule), warm-started from the last solution."""
        mj, m, d = self._mj, self.model, self.data
        q = self._q_ik.copy()
        g = self._G
        xp = d.xpos
        for _ in range(_IK_MAX_ITER):
            d.qpos[:] = g.dot(q)
            mj.mj_kinematics(m, d)
            s, e, h = xp[self._b_gh].copy(), xp[self._b_el].copy(), xp[self._b_gr].copy()
            rp = h - target_mj
            phi = _swivel(s, e, h)
            rs = math.remainder(phi - self.swivel_rad, math.tau)
            if float(rp @ rp) < _IK_TOL_M * _IK_TOL_M and abs(rs) < 1e-5:
                self._q_ik = q
                return q
            mj.mj_comPos(m, d)
            mj.mj_jacBody(m, d, self._jac, None, self._b_gh)
            mj.mj_jacBody(m, d, self._jac2, None, self._b_el)
            mj.mj_jacBody(m, d, self._jac3, None, self._b_gr)
            js, je, jh = self._jac.dot(g), self._jac2.dot(g), self._jac3.dot(g)
            jac = np.empty((4, 4))
            jac[:3] = jh
            eps = 1e-6
            for k in range(4):
                jac[3, k] = (
                    math.remainder(
                        _swivel(s + eps * js[:, k], e + eps * je[:, k], h + eps * jh[:, k]) - phi,
                        math.tau,
                    )
                    / eps
                )
            try:
                step = np.linalg.solve(jac, -np.concatenate((rp, [rs])))
            except np.linalg.LinAlgError as exc:
                raise ArmError("MyoArm IK: singular posture") from exc
            big = float(np.max(np.abs(step)))
            if big > _IK_MAX_STEP_RAD:
                step *= _IK_MAX_STEP_RAD / big
            q = np.minimum(np.maximum(q + step, self._qlo), self._qhi)
        raise ArmError(
            f"MyoArm IK did not converge for the grip at {target_mj.round(4).tolist()} (MuJoCo frame)"
        )


def _muscle_selection(body: MyoArmBody) -> list[int]:
    """Actuators that span an independent coordinate and no fixed wrist/finger joint, judged
    from their moment arms at the centre posture and at a few others (1 mm threshold)."""
    m, d = body.model, body.data
    distal = [int(m.jnt_dofadr[m.joint(n).id]) for n in _FIXED_DISTAL]
    finger = [int(m.jnt_dofadr[j]) for j in range(m.njnt) if int(m.jnt_dofadr[j]) > max(distal)]
    span_ind = np.zeros(m.nu, dtype=bool)
    span_distal = np.zeros(m.nu, dtype=bool)
    postures = [body.q_center, np.array([1.5, 0.3, 0.0, 0.3]), np.array([0.3, 1.2, 0.5, 1.8])]
    for q in postures:
        body.joint_torques(q, np.zeros(4), np.zeros(4), np.zeros(3))
        body._mj.mju_sparse2dense(
            body._moment, d.actuator_moment, d.moment_rownnz, d.moment_rowadr, d.moment_colind
        )
        span_ind |= np.abs(body._moment.dot(body._G)).max(axis=1) > 1e-3
        span_distal |= np.abs(body._moment[:, distal + finger]).max(axis=1) > 1e-4
    return [i for i in range(m.nu) if span_ind[i] and not span_distal[i]]


class MyoArmSubject(SimSubject):
    """A :class:`~hardware.sim.subject.SimSubject` whose arm and muscles are MyoArm's (see the
    module docstring); same constructor and protocol. ``muscle_names`` are MyoArm's actuator
    names, the four measured muscles first (DELT2, DELT1, BIClong, PECM1 — the first muscle of
    each channel, :data:`CHANNEL_MUSCLES`)."""

    effort_synergists = _EFFORT_SYNERGISTS
    effort_compartments = _EFFORT_COMPARTMENTS
    #: Include MyoArm's passive muscle forces in the torque balance (the model as shipped). False
    #: is a diagnostic (docs/myoarm.md: MyoArm's DELT2 is stretched past its length range with the
    #: arm at the side and pulls 565 N passively), not a subject.
    passive_forces: bool = True

    def _build_body(self, profile: SubjectProfile) -> None:
        an = profile.anthropometrics
        self.left_handed = an.handedness == "left"
        pl = profile.placement
        body = MyoArmBody(
            self.center_w,
            pl.reach_fraction,
            pl.shoulder_above_hand_m,
            pl.shoulder_lateral_m,
            left=self.left_handed,
            swivel_rad=math.radians(pl.elbow_swivel_deg),
        )
        self.body = body
        # SimSubject calls the built-in Arm's four methods on self.arm; MyoArmBody has them.
        self.arm = body  # type: ignore[assignment]
        m = body.model
        sel = _muscle_selection(body)
        names = [m.actuator(i).name for i in sel]
        first = [next(iter(CHANNEL_MUSCLES[c])) for c in MUSCLES]
        order = [names.index(n) for n in first] + [i for i, n in enumerate(names) if n not in first]
        self._sel = np.array([sel[i] for i in order])
        self.muscle_names = tuple(names[i] for i in order)
        n = len(self.muscle_names)
        self._mix = np.zeros((4, n))
        for c, ch in enumerate(MUSCLES):
            for name, w in CHANNEL_MUSCLES[ch].items():
                self._mix[c, self.muscle_names.index(name)] = w
        self._strength = float(profile.strength_scale)
        self._build_dynamics(profile, n)
        self.last_residual_nm = np.zeros(4)

    def reset(self, hand_w: np.ndarray, seed: int, *, clear_fatigue: bool = False) -> None:
        """:meth:`SimSubject.reset`, with the body's IK warm start forgotten too, so that a trial
        after ``reset`` with the same seed repeats the first one exactly."""
        self.body.restart()
        super().reset(hand_w, seed, clear_fatigue=clear_fatigue)

    def _solve(
        self,
        q: Sequence[float],
        tau: np.ndarray,
        dq: Sequence[float] | None = None,
        residual_capacity: np.ndarray | None = None,
    ) -> np.ndarray:
        body = self.body
        if getattr(body, "state_q", None) != tuple(float(v) for v in q):
            # The model data is not at q (a direct call): put it there, at rest.
            z = np.zeros(4)
            body.joint_torques(
                np.asarray(q, dtype=float),
                z if dq is None else np.asarray(dq, dtype=float),
                z,
                np.zeros(3),
            )
        r, active, passive = body.muscle_state(self._sel, dq is not None and self._use_fv)
        rc = self._fatigue.residual_capacity if residual_capacity is None else residual_capacity
        cap = active * (self._strength * rc)
        rt = r.T
        rhs = np.asarray(tau, dtype=float)
        if self.passive_forces:
            rhs = rhs - rt.dot(passive)
        res = self._opt.solve(rt * cap, rhs)
        self.last_residual_nm = res.residual_nm
        if not res.feasible:
            self.infeasible_count += 1
        return res.activations

    def moment_arms(self, q: Sequence[float]) -> dict[str, np.ndarray]:
        """Moment arms (4,) m of each selected muscle on the independent coordinates at ``q``, with
        the anatomical sign (positive = the muscle's tension drives the coordinate positive)."""
        self.body.joint_torques(np.asarray(q, dtype=float), np.zeros(4), np.zeros(4), np.zeros(3))
        r, _, _ = self.body.muscle_state(self._sel, False)
        return {n: -r[i] for i, n in enumerate(self.muscle_names)}
