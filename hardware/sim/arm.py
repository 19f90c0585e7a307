"""The subject's holding arm: anthropometric segments, a 4-DOF Pinocchio model, inverse
kinematics with a swivel rule, and inverse dynamics with the hand's force on the robot.

Segments (Winter 2009, *Biomechanics and Motor Control of Human Movement*, 4th ed., Table 4.1,
lengths and masses as fractions of height H and body mass; centres of mass and radii of
gyration from de Leva 1996, *J. Biomech.* 29:1223-1230, Table 4, male):

=========  ========  ======  ================  =========================================
segment    length    mass    COM from proximal  radii of gyration (sag., trans., long.)
=========  ========  ======  ================  =========================================
upper arm  0.186·H   2.8 %   0.5772             0.285, 0.269, 0.158 (of length)
forearm    0.146·H   1.6 %   0.4574             0.276, 0.265, 0.121
hand       0.108·H   0.6 %   0.3600 (the grip)  0.628, 0.513, 0.401 of de Leva's 0.0862/1.741·H
=========  ========  ======  ================  =========================================

The hand holds the end-effector: the grip point is on the forearm axis, 0.36 of the hand length
beyond the wrist (de Leva's hand COM, 0.79 of his wrist-to-3rd-knuckle length 0.0862/1.741·H,
is at 0.36·0.108·H from the wrist: the handle sits in the palm at the hand's centre of mass).
The forearm is kept in its neutral pronation; the wrist is rigid.

Frames. The *anatomical* frame ``T`` is OpenSim's: ``x`` anterior, ``y`` superior, ``z`` to the
right (lateral for the right arm), origin at the gleno-humeral (GH) centre. The subject faces the
robot (world ``-x``), so ``x_T = -x_w``, ``y_T = z_w``, ``z_T = y_w``. Joint angles (rad):

* ``q[0]`` flexion about ``z_T`` (positive raises the arm forward),
* ``q[1]`` abduction about ``-x_T`` (positive raises it sideways, away from the body),
* ``q[2]`` internal rotation about the humerus long axis ``y`` (positive turns the forearm
  medially),
* ``q[3]`` elbow flexion about the humerus ``z`` axis (0 = straight).

With the arm hanging (``q = 0``) the humerus and forearm frames coincide with ``T`` (shaft along
``-y``). The sequence flexion -> abduction -> rotation locks only at ±90° abduction, far from
the exercise workspace (arm forward, abduction < 40°).

A left-handed subject holds the end-effector with the left arm. The model is always built as a
right arm; :class:`Arm` mirrors world positions and forces through the sagittal plane of the
shoulder (``y -> -y``) on the way in and out, so the same muscle geometry serves both sides.

Redundancy (4 joints, 3 hand coordinates): the elbow lies on a circle about the shoulder-hand
line; the *swivel* angle φ places it, φ = 0 at the lowest point of that circle (elbow down),
positive moving it outward (away from the trunk). The rule used: φ constant, from the profile
(``placement.elbow_swivel_deg``). Reaching and holding postures keep the elbow low and a little
abducted; the swivel changes little over small movements (Soechting & Flanders 1989 *J.
Neurophysiol.* 62:582; Kim, Rosen et al. 2012 *IEEE Trans. Robot.* on swivel-angle prediction),
so a constant swivel over a 30 cm ellipse is a fair first-order rule.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import pinocchio as pin

from core.errors import ConfigurationError

__all__ = [
    "Arm",
    "ArmError",
    "ArmGeometry",
    "R_WORLD_FROM_T",
    "segment_parameters",
]

#: Rotation taking anatomical-frame (T) vectors to world vectors: columns are x_T, y_T, z_T in world.
R_WORLD_FROM_T: np.ndarray = np.array([[-1.0, 0.0, 0.0], [0.0, 0.0, 1.0], [0.0, 1.0, 0.0]]).T
R_WORLD_FROM_T.setflags(write=False)

GRAVITY_MPS2 = 9.81

# Winter (2009) Table 4.1: segment length / height and mass / body mass.
_LEN_FRAC = {"upper_arm": 0.186, "forearm": 0.146, "hand": 0.108}
_MASS_FRAC = {"upper_arm": 0.028, "forearm": 0.016, "hand": 0.006}
# de Leva (1996) Table 4 (male): COM from the proximal joint, radii of gyration (sag, trans, long).
_COM_FRAC = {"upper_arm": 0.5772, "forearm": 0.4574}
_RG = {
    "upper_arm": (0.285, 0.269, 0.158),
    "forearm": (0.276, 0.265, 0.121),
    "hand": (0.628, 0.513, 0.401),
}
#: Grip (and hand COM) beyond the wrist as a fraction of Winter's hand length (see docstring).
GRIP_FRAC_OF_HAND = 0.36
_DE_LEVA_HAND_OVER_H = 0.0862 / 1.741


class ArmError(ConfigurationError, ValueError):
    """Bad arm parameters, or a hand position the arm cannot reach."""


@dataclass(frozen=True)
class ArmGeometry:
    """Segment lengths (m), masses (kg) and the grip offset, derived from height and mass."""

    upper_arm_m: float
    forearm_m: float
    hand_m: float
    grip_from_wrist_m: float
    upper_arm_kg: float
    forearm_kg: float
    hand_kg: float

    @property
    def elbow_to_grip_m(self) -> float:
        return self.forearm_m + self.grip_from_wrist_m

    @property
    def full_reach_m(self) -> float:
        """Shoulder (GH) to grip with the elbow straight."""
        return self.upper_arm_m + self.elbow_to_grip_m

    @property
    def total_kg(self) -> float:
        return self.upper_arm_kg + self.forearm_kg + self.hand_kg


def segment_parameters(height_m: float, mass_kg: float) -> ArmGeometry:
    """Arm segment lengths and masses from height (m) and body mass (kg) (Winter 2009)."""
    if not (isinstance(height_m, int | float) and 1.2 <= height_m <= 2.3):
        raise ArmError(f"height_m must be in [1.2, 2.3] m, got {height_m!r}")
    if not (isinstance(mass_kg, int | float) and 30.0 <= mass_kg <= 200.0):
        raise ArmError(f"mass_kg must be in [30, 200] kg, got {mass_kg!r}")
    h = float(height_m)
    m = float(mass_kg)
    hand = _LEN_FRAC["hand"] * h
    return ArmGeometry(
        upper_arm_m=_LEN_FRAC["upper_arm"] * h,
        forearm_m=_LEN_FRAC["forearm"] * h,
        hand_m=hand,
        grip_from_wrist_m=GRIP_FRAC_OF_HAND * hand,
        upper_arm_kg=_MASS_FRAC["upper_arm"] * m,
        forearm_kg=_MASS_FRAC["forearm"] * m,
        hand_kg=_MASS_FRAC["hand"] * m,
    )


def _rod_inertia(mass_kg: float, length_m: float, rg: tuple[float, float, float]) -> np.ndarray:
    """Principal inertia about the COM of a segment along its local y axis: (sagittal about z,
    longitudinal about y, transverse about x) in the humerus-like frame (x anterior, y along
    the segment, z lateral)."""
    sag, trans, lon = rg
    return np.diag(
        [
            mass_kg * (trans * length_m) ** 2,
            mass_kg * (lon * length_m) ** 2,
            mass_kg * (sag * length_m) ** 2,
        ]
    )


class Arm:
    """The holding arm standing in front of the robot.

    Parameters
    ----------
    geometry:
        Segment lengths and masses (:func:`segment_parameters`).
    shoulder_w:
        Gleno-humeral centre in the world frame (m), for the *holding* side (a left shoulder has
        its real, negative-``y`` position here).
    left:
        True for a left arm (mirrored internally, see the module docstring).
    swivel_rad:
        The constant elbow swivel angle φ (rad), 0 = elbow down, positive = elbow out.
    """

    def __init__(
        self,
        geometry: ArmGeometry,
        shoulder_w: np.ndarray,
        left: bool = False,
        swivel_rad: float = math.radians(20.0),
    ) -> None:
        s = np.asarray(shoulder_w, dtype=float)
        if s.shape != (3,) or not np.isfinite(s).all():
            raise ArmError(f"shoulder_w must be 3 finite values (m, world), got {shoulder_w!r}")
        if not (isinstance(swivel_rad, int | float) and abs(swivel_rad) <= math.radians(90.0)):
            raise ArmError(f"swivel_rad must be a number in [-pi/2, pi/2], got {swivel_rad!r}")
        self.geometry = geometry
        self.left = bool(left)
        self._mirror = np.array([1.0, -1.0 if self.left else 1.0, 1.0])
        self.shoulder_w = s.copy()
        # Shoulder in the internal (always right-arm) world frame.
        self._shoulder_i = s * self._mirror
        self._mirror_l: list[float] = self._mirror.tolist()
        self._shoulder_l: list[float] = self._shoulder_i.tolist()
        self._lwa = pin.ReferenceFrame.LOCAL_WORLD_ALIGNED
        self.swivel_rad = float(swivel_rad)
        self._cos_sw = math.cos(self.swivel_rad)
        self._sin_sw = math.sin(self.swivel_rad)
        self._build_pinocchio()

    # --- model ---------------------------------------------------------------------------
    def _build_pinocchio(self) -> None:
        g = self.geometry
        model = pin.Model()
        model.gravity.linear = np.array([0.0, 0.0, -GRAVITY_MPS2])
        base = pin.SE3(np.array(R_WORLD_FROM_T), self._shoulder_i.copy())
        j1 = model.addJoint(0, pin.JointModelRZ(), base, "shoulder_flexion")
        j2 = model.addJoint(
            j1,
            pin.JointModelRevoluteUnaligned(np.array([-1.0, 0.0, 0.0])),
            pin.SE3.Identity(),
            "shoulder_abduction",
        )
        j3 = model.addJoint(j2, pin.JointModelRY(), pin.SE3.Identity(), "shoulder_rotation")
        ua_com = np.array([0.0, -_COM_FRAC["upper_arm"] * g.upper_arm_m, 0.0])
        model.appendBodyToJoint(
            j3,
            pin.Inertia(
                g.upper_arm_kg,
                ua_com,
                _rod_inertia(g.upper_arm_kg, g.upper_arm_m, _RG["upper_arm"]),
            ),
            pin.SE3.Identity(),
        )
        elbow = pin.SE3(np.eye(3), np.array([0.0, -g.upper_arm_m, 0.0]))
        j4 = model.addJoint(j3, pin.JointModelRZ(), elbow, "elbow_flexion")
        fa_com = np.array([0.0, -_COM_FRAC["forearm"] * g.forearm_m, 0.0])
        fa = pin.Inertia(
            g.forearm_kg, fa_com, _rod_inertia(g.forearm_kg, g.forearm_m, _RG["forearm"])
        )
        hand_len = _DE_LEVA_HAND_OVER_H / _LEN_FRAC["hand"] * g.hand_m
        grip = np.array([0.0, -g.elbow_to_grip_m, 0.0])
        hand = pin.Inertia(g.hand_kg, grip, _rod_inertia(g.hand_kg, hand_len, _RG["hand"]))
        model.appendBodyToJoint(j4, fa + hand, pin.SE3.Identity())
        self.grip_frame_id = model.addFrame(
            pin.Frame("grip", j4, 0, pin.SE3(np.eye(3), grip), pin.FrameType.OP_FRAME)
        )
        self.pin_model = model
        self.pin_data = model.createData()
        self.nq = model.nq

    # --- kinematics ------------------------------------------------------------------------
    def fk(self, q: np.ndarray) -> np.ndarray:
        """Grip position (3,), world frame (m)."""
        pin.framesForwardKinematics(self.pin_model, self.pin_data, np.asarray(q, dtype=float))
        return self.pin_data.oMf[self.grip_frame_id].translation * self._mirror

    def elbow_w(self, q: np.ndarray) -> np.ndarray:
        """Elbow centre (3,), world frame (m)."""
        pin.forwardKinematics(self.pin_model, self.pin_data, np.asarray(q, dtype=float))
        return self.pin_data.oMi[4].translation * self._mirror

    def humerus_rotation_t(self, q: np.ndarray) -> np.ndarray:
        """Rotation (3, 3) of the humerus frame in the anatomical frame T (the same for both
        sides: T is the internal right-arm frame): ``Rz(q0)·Rx(−q1)·Ry(q2)``."""
        return np.array(self.shoulder_frames(float(q[0]), float(q[1]), float(q[2]))[0]).reshape(
            3, 3
        )

    @staticmethod
    def shoulder_frames(q0: float, q1: float, q2: float) -> tuple[list[float], list[float]]:
        """The humerus rotation ``Rz(q0)·Rx(−q1)·Ry(q2)`` in T and the three shoulder joint
        axes in T (rows: flexion, abduction, rotation), each as 9 floats, row-major: the
        closed-form products, for the subject's per-update path."""
        c1, s1 = math.cos(q0), math.sin(q0)
        c2, s2 = math.cos(q1), math.sin(q1)
        c3, s3 = math.cos(q2), math.sin(q2)
        s1s2 = s1 * s2
        c1s2 = c1 * s2
        rot = [
            c1 * c3 + s1s2 * s3, -s1 * c2, c1 * s3 - s1s2 * c3,
            s1 * c3 - c1s2 * s3, c1 * c2, s1 * s3 + c1s2 * c3,
            -c2 * s3, -s2, c2 * c3,
        ]  # fmt: skip
        # z; Rz(q0)·(−x); Rz(q0)·Rx(−q1)·y (the humerus long axis)
        axes = [0.0, 0.0, 1.0, -c1, -s1, 0.0, -s1 * c2, c1 * c2, -s2]
        return rot, axes

    def ik(self, hand_w: np.ndarray) -> np.ndarray:
        """Joint angles (4,) rad placing the grip at ``hand_w`` (world, m) with the profile's
        swivel. Raises :class:`ArmError` if the point is out of reach (beyond 99.5 % of the full
        reach or closer than the folded arm allows)."""
        p = np.asarray(hand_w, dtype=float)
        if p.shape != (3,):
            raise ArmError(f"hand_w must be 3 values (m, world), got shape {p.shape}")
        return np.array(self.ik_xyz(*p.tolist()))

    def ik_xyz(self, x_m: float, y_m: float, z_m: float) -> tuple[float, float, float, float]:
        """:meth:`ik` for a grip position given as three floats (world, m); returns the four
        joint angles (rad) as floats."""
        g = self.geometry
        # Internal (right-arm) coordinates, relative to the shoulder, in the anatomical frame T.
        dx = x_m * self._mirror_l[0] - self._shoulder_l[0]
        dy = y_m * self._mirror_l[1] - self._shoulder_l[1]
        dz = z_m - self._shoulder_l[2]
        # world -> T: x_T = -x_w, y_T = z_w, z_T = y_w
        tx, ty, tz = -dx, dz, dy
        d = math.sqrt(tx * tx + ty * ty + tz * tz)
        l1, l2 = g.upper_arm_m, g.elbow_to_grip_m
        if d >= 0.995 * (l1 + l2) or d <= abs(l1 - l2) + 0.05 * l1:
            raise ArmError(
                f"hand position {[x_m, y_m, z_m]} is {d:.3f} m from the shoulder; reachable range is "
                f"({abs(l1 - l2) + 0.05 * l1:.3f}, {0.995 * (l1 + l2):.3f}) m"
            )
        nx, ny, nz = tx / d, ty / d, tz / d
        cos_int = (l1 * l1 + l2 * l2 - d * d) / (2.0 * l1 * l2)
        q4 = math.pi - math.acos(max(-1.0, min(1.0, cos_int)))
        a = (l1 * l1 - l2 * l2 + d * d) / (2.0 * d)
        rho = math.sqrt(max(l1 * l1 - a * a, 0.0))
        # u1: "down" (−y_T) made perpendicular to n; u2 = outward (lateral, +z_T side).
        gx, gy, gz = 0.0, -1.0, 0.0
        gn = gx * nx + gy * ny + gz * nz
        u1x, u1y, u1z = gx - gn * nx, gy - gn * ny, gz - gn * nz
        nu = math.sqrt(u1x * u1x + u1y * u1y + u1z * u1z)
        if nu < 1e-9:
            raise ArmError("hand straight above or below the shoulder: swivel undefined")
        u1x, u1y, u1z = u1x / nu, u1y / nu, u1z / nu
        # u2 = n × u1 or u1 × n: choose the one with a positive lateral (z_T) component.
        u2x = ny * u1z - nz * u1y
        u2y = nz * u1x - nx * u1z
        u2z = nx * u1y - ny * u1x
        if u2z < 0.0:
            u2x, u2y, u2z = -u2x, -u2y, -u2z
        c, s = self._cos_sw, self._sin_sw
        ex = a * nx + rho * (c * u1x + s * u2x)
        ey = a * ny + rho * (c * u1y + s * u2y)
        ez = a * nz + rho * (c * u1z + s * u2z)
        # Humerus shaft direction (shoulder -> elbow) = R_hum · (0, −1, 0).
        sx, sy, sz = ex / l1, ey / l1, ez / l1
        q2 = math.asin(max(-1.0, min(1.0, sz)))
        q1 = math.atan2(sx, -sy)
        # Forearm direction in the frame after flexion and abduction gives the axial rotation.
        fx, fy, fz = (tx - ex) / l2, (ty - ey) / l2, (tz - ez) / l2
        c1, s1 = math.cos(q1), math.sin(q1)
        c2, s2 = math.cos(q2), math.sin(q2)
        # R12 = Rz(q1)·Rx(−q2); f' = R12ᵀ f
        r1x, r1y = c1 * fx + s1 * fy, -s1 * fx + c1 * fy  # Rz(q1)ᵀ f
        fpx = r1x
        fpz = s2 * r1y + c2 * fz  # third row of Rx(−q2)ᵀ = Rx(q2)
        q3 = math.atan2(-fpz, fpx)
        return q1, q2, q3, q4

    def grip_jacobian_w(self, q: np.ndarray) -> np.ndarray:
        """Linear Jacobian (3, 4) of the grip in the world frame (mirrored for a left arm)."""
        qa = np.asarray(q, dtype=float)
        pin.computeJointJacobians(self.pin_model, self.pin_data, qa)
        pin.updateFramePlacements(self.pin_model, self.pin_data)
        j = pin.getFrameJacobian(
            self.pin_model,
            self.pin_data,
            self.grip_frame_id,
            pin.ReferenceFrame.LOCAL_WORLD_ALIGNED,
        )[:3, :]
        return j * self._mirror[:, None]

    # --- dynamics --------------------------------------------------------------------------
    def gravity_torque(self, q: np.ndarray) -> np.ndarray:
        """Joint torques (4,) N·m holding the arm against gravity."""
        return pin.computeGeneralizedGravity(
            self.pin_model, self.pin_data, np.asarray(q, dtype=float)
        ).copy()

    def joint_torques(
        self, q: np.ndarray, dq: np.ndarray, ddq: np.ndarray, force_on_robot_w: np.ndarray
    ) -> np.ndarray:
        """Joint torques (4,) N·m the muscles must produce: ``ID(q, dq, ddq) + J_gripᵀ F`` with
        ``F`` the force (N, world) the hand applies to the robot (the robot pushes back with −F)."""
        pm, pd = self.pin_model, self.pin_data
        tau = pin.rnea(pm, pd, q, dq, ddq)
        f_i = np.asarray(force_on_robot_w, dtype=float)
        if self.left:
            f_i = f_i * self._mirror
        j = pin.computeFrameJacobian(pm, pd, q, self.grip_frame_id, self._lwa)
        tau += f_i.dot(j[:3])
        return tau

    def joint_axes_t(self, q: np.ndarray) -> np.ndarray:
        """Unit axes (3, 3) of the three shoulder joints in the anatomical frame T (rows:
        flexion, abduction, rotation), for turning 3-D shoulder torques into joint torques."""
        return np.array(self.shoulder_frames(float(q[0]), float(q[1]), float(q[2]))[1]).reshape(
            3, 3
        )

    @staticmethod
    def place_shoulder(
        center_w: np.ndarray,
        geometry: ArmGeometry,
        reach_fraction: float,
        shoulder_above_hand_m: float,
        shoulder_lateral_m: float,
        left: bool = False,
    ) -> np.ndarray:
        """Shoulder (GH) position (3,), world, for a hand at ``center_w`` held at
        ``reach_fraction`` of the full reach, the shoulder ``shoulder_above_hand_m`` above the hand
        and ``shoulder_lateral_m`` to the holding side; the subject stands at +x facing −x."""
        c = np.asarray(center_w, dtype=float)
        d = reach_fraction * geometry.full_reach_m
        lat = shoulder_lateral_m
        horiz2 = d * d - shoulder_above_hand_m**2 - lat * lat
        if horiz2 <= 0.0:
            raise ArmError(
                f"placement impossible: reach {d:.3f} m is shorter than the vertical/lateral offsets"
            )
        side = -1.0 if left else 1.0
        return c + np.array([math.sqrt(horiz2), side * lat, shoulder_above_hand_m])
