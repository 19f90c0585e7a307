"""Barrett WAM 4-DOF kinematics and rigid-body dynamics, built in code with Pinocchio.

Facts (Barrett WAM manual and libbarrett's 4-DOF WAM configuration): standard (distal) Denavit-Hartenberg table with
``T_i = Rz(q_i)·Tz(d_i)·Tx(a_i)·Rx(α_i)`` and zero joint offsets; frame 0 at the J1/J2 axes
crossing, 0.346 m above the base plate; ``q = 0`` is the arm pointing straight up; link inertial
parameters are given in DH link frame ``i`` (the frame *after* joint ``i``'s DH transform).

World frame = WAM frame 0 (docs/INTERFACES.md): ``z`` up, ``x`` from the robot towards the subject.
Gravity is 9.81 m/s² along ``-z``. Units: rad, m, kg, s, N·m.

How the Pinocchio tree is laid out: joint ``i`` rotates about ``z`` of DH frame ``i-1``, so the
Pinocchio frame of joint ``i`` is DH frame ``i-1`` turned by ``Rz(q_i)``. DH frame ``i`` is that
frame times the fixed part ``L_i = Tz(d_i)·Tx(a_i)·Rx(α_i)``; it is both the placement of joint
``i+1`` in joint ``i``'s frame and the transform that carries link ``i``'s tabulated inertia into
joint ``i``'s frame. The end-effector frame is ``L_4·Tz(tool_offset)`` on joint 4.

Mounting assumption (used by the simulated subject and the display plane): frame 0 sits
:data:`FRAME0_HEIGHT_ABOVE_FLOOR_M` = 1.30 m above the floor, i.e. the base plate on a pedestal
about 0.95 m high. At :data:`NOMINAL_Q` the end-effector is then about 1.31 m above the floor,
sternum height of a 180 cm standing adult (≈ 0.72·height), a little under his shoulder
(≈ 0.82·height ≈ 1.48 m), 0.73 m in front of the J1/J2 crossing.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np
import numpy.typing as npt
import pinocchio as pin

from core.errors import ConfigurationError

__all__ = [
    "BASE_PLATE_BELOW_FRAME0_M",
    "DH_TABLE",
    "FRAME0_HEIGHT_ABOVE_FLOOR_M",
    "GRAVITY_MPS2",
    "HOME_Q",
    "J2MP",
    "LINK_INERTIA",
    "MOTOR_TORQUE_CONSTANT_NM_A",
    "NOMINAL_Q",
    "Q_MAX",
    "Q_MIN",
    "ROTOR_INERTIA_KG_M2",
    "IkError",
    "WamModel",
    "WamModelError",
    "ellipse_center_w",
    "joint_to_motor_angles",
    "joint_to_motor_torques",
    "motor_to_joint_angles",
    "motor_to_joint_torques",
    "reflected_armature",
    "sphere_depth_deviation_m",
]


def _frozen(a: npt.ArrayLike) -> np.ndarray:
    arr = np.array(a, dtype=float)
    arr.setflags(write=False)
    return arr


#: Standard DH rows ``(a_m, alpha_rad, d_m)`` for joints 1..4 (theta offsets all 0).
DH_TABLE: tuple[tuple[float, float, float], ...] = (
    (0.0, -math.pi / 2, 0.0),
    (0.0, math.pi / 2, 0.0),
    (0.045, -math.pi / 2, 0.55),
    (-0.045, math.pi / 2, 0.0),
)

#: Link inertial parameters ``(mass_kg, com_m (x, y, z), (Ixx, Ixy, Ixz, Iyy, Iyz, Izz) kg·m²)``,
#: COM and inertia (about the COM) expressed in DH link frame i. Link 4 is the outer link.
LINK_INERTIA: tuple[
    tuple[float, tuple[float, float, float], tuple[float, float, float, float, float, float]], ...
] = (
    (
        10.7677,
        (-0.00443, 0.12189, -0.00066),
        (0.13488033, -0.00213041, -0.00012485, 0.11328369, 0.00068555, 0.09046330),
    ),
    (
        3.8749,
        (-0.00237, 0.03106, 0.01542),
        (0.02140958, 0.00027172, 0.00002461, 0.01377875, -0.00181920, 0.01558906),
    ),
    (
        1.8023,
        (-0.03826, 0.20751, 0.00003),
        (0.05911077, -0.00249612, 0.00000738, 0.00324550, -0.00001767, 0.05927043),
    ),
    (
        1.0651,
        (0.01095, -0.00003, 0.14054),
        (0.01848577, 0.00000219, -0.00160868, 0.01891658, 0.00000515, 0.00197517),
    ),
)

#: Joint limits (rad).
Q_MIN: np.ndarray = _frozen((-2.6, -2.0, -2.8, -0.9))
Q_MAX: np.ndarray = _frozen((2.6, 2.0, 2.8, 3.1))

#: Barrett's home (folded, resting) pose (rad). Its J4 = 3.13 lies 0.03 rad past the tabulated
#: J4 limit 3.1: folded at home, the elbow rests on its stop.
HOME_Q: np.ndarray = _frozen((0.0, -2.0, 0.0, 3.13))

#: The exercise pose (rad). J3, J4 are held here by the PD; J1, J2 are free. Upper arm tilted
#: 1.0 rad (57°) from vertical towards the subject (+x), elbow bent 1.5 rad (86°): the
#: end-effector is at about (0.733, 0, 0.006) m, level with the J1/J2 crossing, so J1 moves it
#: left/right (±y) and J2 up/down (±z) in the vertical plane in front of the subject. A
#: 0.15 m semi-axis needs about ±0.21 rad of J1 or J2, far inside the limits.
NOMINAL_Q: np.ndarray = _frozen((0.0, 1.0, 0.0, 1.5))

#: Joint to motor angle transmission: ``motor_rad = J2MP @ q_rad`` (J2/J3 share a differential).
J2MP: np.ndarray = _frozen(
    (
        (-42.0, 0.0, 0.0, 0.0),
        (0.0, 28.25, -16.8155, 0.0),
        (0.0, -28.25, -16.8155, 0.0),
        (0.0, 0.0, 0.0, -18.0),
    )
)
_M2JP: np.ndarray = _frozen(np.linalg.inv(J2MP))
_J2MT: np.ndarray = _frozen(_M2JP.T)  # motor torques = inv(j2mp)^T · joint torques

#: Rotor inertia of one WAM motor (kg·m²) and its torque constant (N·m/A).
ROTOR_INERTIA_KG_M2: float = 9.293e-5
MOTOR_TORQUE_CONSTANT_NM_A: float = 0.457

GRAVITY_MPS2: float = 9.81
BASE_PLATE_BELOW_FRAME0_M: float = 0.346
#: Assumed mount: frame 0 this high above the floor (m); see the module docstring.
FRAME0_HEIGHT_ABOVE_FLOOR_M: float = 1.30

_TOOL_OFFSET_RANGE_M = (0.0, 0.6)


class WamModelError(ConfigurationError, ValueError):
    """Bad parameter or input given to the WAM model."""


class IkError(WamModelError):
    """The requested point cannot be reached with the given joints fixed."""


def _vec(x: object, n: int, name: str) -> np.ndarray:
    arr = np.asarray(x, dtype=float)
    if arr.shape != (n,):
        raise WamModelError(f"{name} must have shape ({n},), got shape {arr.shape}")
    return arr


def joint_to_motor_angles(q_rad: Sequence[float] | np.ndarray) -> np.ndarray:
    """Motor shaft angles (rad) for joint angles ``q_rad`` (4,): ``J2MP @ q``."""
    return J2MP @ _vec(q_rad, 4, "q_rad")


def motor_to_joint_angles(motor_rad: Sequence[float] | np.ndarray) -> np.ndarray:
    """Joint angles (rad) for motor shaft angles ``motor_rad`` (4,): ``inv(J2MP) @ motor``."""
    return _M2JP @ _vec(motor_rad, 4, "motor_rad")


def joint_to_motor_torques(tau_nm: Sequence[float] | np.ndarray) -> np.ndarray:
    """Motor torques (N·m) that produce joint torques ``tau_nm`` (4,): ``inv(J2MP)ᵀ @ τ``."""
    return _J2MT @ _vec(tau_nm, 4, "tau_nm")


def motor_to_joint_torques(tau_motor_nm: Sequence[float] | np.ndarray) -> np.ndarray:
    """Joint torques (N·m) produced by motor torques (4,): ``J2MPᵀ @ τ_motor`` (power balance)."""
    return J2MP.T @ _vec(tau_motor_nm, 4, "tau_motor_nm")


def reflected_armature(rotor_inertia_kg_m2: float = ROTOR_INERTIA_KG_M2) -> np.ndarray:
    """Rotor inertia reflected to the joints (kg·m²), one value per joint.

    The rotors' kinetic energy is ``½ ω_mᵀ J_r ω_m`` with ``ω_m = J2MP·dq``, i.e. the joint-space
    inertia ``J_r·J2MPᵀ·J2MP``. The J2 and J3 columns of J2MP are orthogonal (28.25·(−16.8155) +
    (−28.25)·(−16.8155) = 0), so that matrix is exactly diagonal: ``J_r·‖column_j‖²``
    = (0.164, 0.148, 0.053, 0.030) kg·m² for the default rotor.
    """
    if not (math.isfinite(rotor_inertia_kg_m2) and rotor_inertia_kg_m2 >= 0.0):
        raise WamModelError(
            f"rotor_inertia_kg_m2 must be a finite value >= 0, got {rotor_inertia_kg_m2!r}"
        )
    return rotor_inertia_kg_m2 * np.sum(J2MP * J2MP, axis=0)


def sphere_depth_deviation_m(radius_m: float, offset_m: float) -> float:
    """Depth change (m) of a point on a sphere of ``radius_m`` at ``offset_m`` from the tangent
    point, measured along the tangent plane's normal: ``r − sqrt(r² − ρ²)`` (≈ ρ²/2r)."""
    if not (radius_m > 0 and 0 <= offset_m <= radius_m):
        raise WamModelError(
            f"need radius_m > 0 and 0 <= offset_m <= radius_m, got {radius_m!r}, {offset_m!r}"
        )
    return radius_m - math.sqrt(radius_m * radius_m - offset_m * offset_m)


def ellipse_center_w(tool_offset_m: float = 0.35) -> np.ndarray:
    """Centre of the exercise ellipse (3,), m, world frame, for a tool offset (m): the end-effector
    at :data:`NOMINAL_Q`, about (0.733, 0, 0.006) m for 0.35 m. Builds a model; not for a loop."""
    return WamModel(tool_offset_m=tool_offset_m, armature=False).ellipse_center_w()


def _dh_fixed(a_m: float, alpha_rad: float, d_m: float) -> pin.SE3:
    """The constant part ``Tz(d)·Tx(a)·Rx(α)`` of one DH row."""
    ca, sa = math.cos(alpha_rad), math.sin(alpha_rad)
    rot = np.array([[1.0, 0.0, 0.0], [0.0, ca, -sa], [0.0, sa, ca]])
    return pin.SE3(rot, np.array([a_m, 0.0, d_m]))


def _inertia_matrix(i6: Sequence[float]) -> np.ndarray:
    ixx, ixy, ixz, iyy, iyz, izz = i6
    return np.array([[ixx, ixy, ixz], [ixy, iyy, iyz], [ixz, iyz, izz]])


class WamModel:
    """Kinematics and dynamics of the 4-DOF WAM.

    Parameters
    ----------
    tool_offset_m:
        Distance (m) from frame 4 to the end-effector point along frame 4's ``z``: 0.35 (manual,
        blank outer link) or 0.36 (libbarrett tool plate). Accepted: [0, 0.6].
    armature:
        Add the motor rotors' reflected inertia (:func:`reflected_armature`) to the joint-space
        mass matrix (Pinocchio's ``model.armature``; used by CRBA, RNEA and ABA). The rotors turn
        42× / 28× / 17× / 18× faster than the joints, so this is a large share of the inertia
        the subject feels at J1/J2 (0.16 of 0.88 kg·m² at J1, 0.15 of 0.86 kg·m² at J2 in the
        exercise pose). Default on.
    gravity_mps2:
        Magnitude of gravity along ``-z`` (m/s²), 9.81 by default; 0 for gravity-free tests.

    All methods take ``q`` (rad), ``dq`` (rad/s), ``ddq`` (rad/s²), ``tau`` (N·m) as (4,) arrays
    and return new arrays (world frame, metres; Pinocchio's bindings return copies, so results
    stay valid after later calls). Not thread-safe (one shared Pinocchio Data).
    """

    n_joints: int = 4
    HOME_Q: np.ndarray = HOME_Q
    NOMINAL_Q: np.ndarray = NOMINAL_Q

    def __init__(
        self, tool_offset_m: float = 0.35, armature: bool = True, gravity_mps2: float = GRAVITY_MPS2
    ) -> None:
        lo, hi = _TOOL_OFFSET_RANGE_M
        if not (isinstance(tool_offset_m, int | float) and lo <= tool_offset_m <= hi):
            raise WamModelError(
                f"tool_offset_m must be a number in [{lo}, {hi}] m (0.35 manual, 0.36 libbarrett), "
                f"got {tool_offset_m!r}"
            )
        if not (isinstance(gravity_mps2, int | float) and math.isfinite(gravity_mps2)):
            raise WamModelError(f"gravity_mps2 must be a finite number, got {gravity_mps2!r}")
        self.tool_offset_m = float(tool_offset_m)
        self.q_min: np.ndarray = Q_MIN
        self.q_max: np.ndarray = Q_MAX
        self.armature_kg_m2: np.ndarray = (
            _frozen(reflected_armature()) if armature else _frozen(np.zeros(4))
        )

        model = pin.Model()
        model.name = "wam4"
        parent = 0
        placement = pin.SE3.Identity()
        for i, ((a, alpha, d), (mass, com, i6)) in enumerate(
            zip(DH_TABLE, LINK_INERTIA, strict=True), start=1
        ):
            jid = model.addJoint(parent, pin.JointModelRZ(), placement, f"j{i}")
            fixed = _dh_fixed(a, alpha, d)
            inertia_dh = pin.Inertia(mass, np.array(com), _inertia_matrix(i6))
            model.appendBodyToJoint(jid, fixed.act(inertia_dh), pin.SE3.Identity())
            model.addFrame(pin.Frame(f"link{i}", jid, fixed, pin.FrameType.BODY))
            parent = jid
            placement = fixed
        ee_placement = placement * pin.SE3(np.eye(3), np.array([0.0, 0.0, self.tool_offset_m]))
        self.ee_frame_id: int = model.addFrame(
            pin.Frame("end_effector", parent, ee_placement, pin.FrameType.OP_FRAME)
        )
        model.lowerPositionLimit = np.array(Q_MIN)
        model.upperPositionLimit = np.array(Q_MAX)
        model.armature = np.array(self.armature_kg_m2)
        model.gravity = pin.Motion(np.array([0.0, 0.0, -float(gravity_mps2), 0.0, 0.0, 0.0]))
        self.gravity_mps2 = float(gravity_mps2)
        #: The Pinocchio model and its data (read them, do not reshape them).
        self.pin_model: pin.Model = model
        self.pin_data: pin.Data = model.createData()
        self._lwa = pin.ReferenceFrame.LOCAL_WORLD_ALIGNED
        self._lower = np.tril_indices(4, -1)
        self._kin_key = b""
        self._kin_p = np.zeros(3)
        self._kin_j = np.zeros((3, 4))

    # --- kinematics -------------------------------------------------------------------------
    def _kinematics(self, q: np.ndarray) -> None:
        """End-effector position and Jacobian at ``q`` into the one-entry cache: the loop asks
        for both at the same ``q`` several times a tick (the controller, the rig), and one
        Pinocchio pass gives both. Keyed by the bytes of ``q``, so any change recomputes."""
        key = q.tobytes()
        if key != self._kin_key:
            jac = pin.computeFrameJacobian(
                self.pin_model, self.pin_data, q, self.ee_frame_id, self._lwa
            )
            # The joint placements are now those of a forwardKinematics pass at q.
            self._kin_p = pin.updateFramePlacement(
                self.pin_model, self.pin_data, self.ee_frame_id
            ).translation.copy()
            self._kin_j = jac[:3]
            self._kin_key = key

    def fk(self, q: np.ndarray) -> np.ndarray:
        """End-effector position (3,), m, world frame."""
        q = _vec(q, 4, "q")
        self._kinematics(q)
        return self._kin_p.copy()

    def fk_pose(self, q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """End-effector orientation ``R`` (3, 3) and position ``p`` (3,), world frame."""
        q = _vec(q, 4, "q")
        pin.forwardKinematics(self.pin_model, self.pin_data, q)
        m = pin.updateFramePlacement(self.pin_model, self.pin_data, self.ee_frame_id)
        return m.rotation.copy(), m.translation.copy()

    def jacobian(self, q: np.ndarray) -> np.ndarray:
        """Linear Jacobian (3, 4) of the end-effector point, world-aligned axes: ``v = J·dq``."""
        q = _vec(q, 4, "q")
        self._kinematics(q)
        return self._kin_j.copy()

    def fk_jacobian(self, q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """End-effector position (3,) m and linear Jacobian (3, 4), world frame: the same
        values as :meth:`fk` and :meth:`jacobian`, from one kinematics pass."""
        q = _vec(q, 4, "q")
        self._kinematics(q)
        return self._kin_p.copy(), self._kin_j.copy()

    def in_limits(self, q: np.ndarray) -> bool:
        """True when every joint angle is within [q_min, q_max]."""
        q = _vec(q, 4, "q")
        return bool(np.all(q >= self.q_min) and np.all(q <= self.q_max))

    # --- dynamics ---------------------------------------------------------------------------
    def mass_matrix(self, q: np.ndarray) -> np.ndarray:
        """Joint-space inertia matrix M(q) (4, 4), kg·m², armature included when enabled."""
        q = _vec(q, 4, "q")
        m = pin.crba(self.pin_model, self.pin_data, q)
        m[self._lower] = m.T[self._lower]  # CRBA fills the upper triangle only
        return m

    def coriolis_matrix(self, q: np.ndarray, dq: np.ndarray) -> np.ndarray:
        """Coriolis/centrifugal matrix C(q, dq) (4, 4) with ``Ṁ − 2C`` skew-symmetric."""
        q, dq = _vec(q, 4, "q"), _vec(dq, 4, "dq")
        return pin.computeCoriolisMatrix(self.pin_model, self.pin_data, q, dq)

    def gravity(self, q: np.ndarray) -> np.ndarray:
        """Generalized gravity torques g(q) (4,), N·m: the torques that hold the arm still."""
        q = _vec(q, 4, "q")
        return pin.computeGeneralizedGravity(self.pin_model, self.pin_data, q)

    def inverse_dynamics(self, q: np.ndarray, dq: np.ndarray, ddq: np.ndarray) -> np.ndarray:
        """τ = M·ddq + C·dq + g (4,), N·m (RNEA)."""
        q, dq, ddq = _vec(q, 4, "q"), _vec(dq, 4, "dq"), _vec(ddq, 4, "ddq")
        return pin.rnea(self.pin_model, self.pin_data, q, dq, ddq)

    def forward_dynamics(self, q: np.ndarray, dq: np.ndarray, tau: np.ndarray) -> np.ndarray:
        """ddq = M⁻¹(τ − C·dq − g) (4,), rad/s² (ABA)."""
        q, dq, tau = _vec(q, 4, "q"), _vec(dq, 4, "dq"), _vec(tau, 4, "tau")
        return pin.aba(self.pin_model, self.pin_data, q, dq, tau)

    def kinetic_energy(self, q: np.ndarray, dq: np.ndarray) -> float:
        """½·dqᵀ·M(q)·dq (J), rotor armature included when enabled."""
        dq = _vec(dq, 4, "dq")
        return 0.5 * float(dq @ self.mass_matrix(q) @ dq)

    def potential_energy(self, q: np.ndarray) -> float:
        """Gravitational potential energy (J), zero at the height of frame 0."""
        q = _vec(q, 4, "q")
        return float(pin.computePotentialEnergy(self.pin_model, self.pin_data, q))

    # --- exercise geometry ------------------------------------------------------------------
    def ellipse_center_w(self) -> np.ndarray:
        """Centre of the exercise ellipse (3,), m, world frame: the end-effector at NOMINAL_Q."""
        return self.fk(NOMINAL_Q)

    def ik_j1j2(
        self,
        p_w: np.ndarray,
        q3: float | None = None,
        q4: float | None = None,
        normal_w: Sequence[float] | np.ndarray | None = (1.0, 0.0, 0.0),
        q0: np.ndarray | None = None,
        tol_m: float = 1e-7,
        max_iter: int = 50,
    ) -> np.ndarray:
        """Joint angles (4,) that put the end-effector on ``p_w`` moving only J1 and J2.

        With J3, J4 fixed (defaults: their NOMINAL_Q values) the end-effector lies on a sphere
        about frame 0 (the J1 and J2 axes cross there), so a point of a flat display plane is in
        general off that sphere. The solver (Gauss-Newton on J1, J2) matches the components of
        ``p_w`` *in* the plane whose normal is ``normal_w`` (default ``+x``, the display plane's
        normal) and leaves the depth free: the displayed point (orthogonal projection) is then
        exact and the hand sits ``r − sqrt(r² − ρ²)`` behind the plane at in-plane distance ρ from
        the sphere's tangent point. At NOMINAL_Q, r = 0.733 m (tool 0.35 m): 15.5 mm at
        ρ = 0.15 m (the major semi-axis), 2.5 mm at ρ = 0.06 m; the ellipse centre sits 6 mm
        above the tangent point, so over any ellipse orientation the hand is at most 16.7 mm
        behind the centre's depth. ``normal_w=None`` matches all three components instead (only
        points on the sphere are then reachable).

        Raises :class:`IkError` when the residual stays above ``tol_m`` or the answer violates a
        joint limit.
        """
        target = _vec(p_w, 3, "p_w")
        if not np.all(np.isfinite(target)):
            raise WamModelError(f"p_w must be finite, got {target}")
        q = np.array(NOMINAL_Q if q0 is None else _vec(q0, 4, "q0"), dtype=float)
        if q3 is not None:
            q[2] = float(q3)
        if q4 is not None:
            q[3] = float(q4)
        if normal_w is None:
            proj = np.eye(3)
        else:
            n = _vec(normal_w, 3, "normal_w")
            norm = float(np.linalg.norm(n))
            if not (math.isfinite(norm) and norm > 0):
                raise WamModelError(f"normal_w must be a finite non-zero vector, got {n}")
            n = n / norm
            proj = np.eye(3) - np.outer(n, n)
        err = float("inf")
        for _ in range(max_iter):
            e = proj @ (self.fk(q) - target)
            err = float(np.linalg.norm(e))
            if err <= tol_m:
                break
            jac = proj @ self.jacobian(q)[:, :2]
            step, *_ = np.linalg.lstsq(jac, -e, rcond=None)
            # Cap the step: far from the answer a full Gauss-Newton step can jump hemispheres.
            scale = min(1.0, 0.5 / max(float(np.max(np.abs(step))), 1e-12))
            q[:2] += scale * step
        if err > tol_m:
            raise IkError(
                f"p_w={target.tolist()} is not reachable with J3={q[2]:.4f}, J4={q[3]:.4f} rad "
                f"(residual {err:.3g} m after {max_iter} iterations)"
            )
        for j in range(2):
            if not (self.q_min[j] <= q[j] <= self.q_max[j]):
                raise IkError(
                    f"p_w={target.tolist()} needs J{j + 1}={q[j]:.4f} rad, outside "
                    f"[{self.q_min[j]}, {self.q_max[j]}]"
                )
        return q
