"""Shoulder and elbow muscles: lines of action, moment arms, maximal forces, static optimisation
of activations, and first-order activation dynamics.

Geometry. Each muscle is a straight line of action from its *effective humeral point* ``h``
(fixed in the humerus frame: the insertion, or the last via point on the humerus where the path
leaves the bone towards the trunk) to its *effective proximal point* ``o`` (fixed on the trunk or
shoulder girdle, in the anatomical frame ``T`` of :mod:`hardware.sim.arm`, origin at the
gleno-humeral centre). Its torque about the GH centre per newton of tension is ``h_T × û`` with
``û`` the unit vector from ``h_T`` to ``o``, projected on the three shoulder joint axes. Elbow
moment arms come from the same construction in the elbow's flexion plane, from the last humeral
point to the forearm insertion. Moment arms therefore change with posture (e.g. the lateral
deltoid's abduction moment arm grows from ~1.5 cm with the arm at the side to ~3 cm at 90°
abduction, as in Kuechle et al. 1997 *J. Shoulder Elbow Surg.* 6:429 and Ackland et al. 2008
*J. Anat.* 213:383).

Sources of the numbers (coordinates are facts of published models, rescaled here by the
subject's upper-arm length over the source model's, 0.30 m):

* Shoulder-crossing muscles (deltoids, pectoralis major, latissimus dorsi, teres major,
  rotator cuff, coracobrachialis): attachment and via points of the Wu et al. 2016 shoulder
  model (*J. Biomech.* 49:3626, built on Holzbaur et al. 2005 and Ackland's cadaver data), as
  distributed in biorbd format with the shoulder girdle at its neutral pose; wrapping surfaces
  of that model are replaced by its via points, the scapula is held at the neutral pose (no
  scapulo-humeral rhythm).
* Biceps (both heads), triceps, brachialis: the Holzbaur et al. 2005 arm model
  (*Ann. Biomed. Eng.* 33:829; OpenSim ``arm26``). The short head runs from its origin on the
  coracoid (arm26's thorax-fixed via point below the joint only suits that model's single
  sagittal shoulder DOF). Brachioradialis: estimated from anatomy
  (lateral supracondylar ridge to the radial styloid); its elbow moment arm at 90° comes out
  at ~5.5 cm, within Murray et al. 1995 (*J. Biomech.* 28:513) 4-7 cm.
* Maximal isometric forces: Holzbaur et al. 2005, Table 2 (MoBL model). Compartments merged
  here add their forces: sternocostal pectoralis = PECM2 + PECM3; latissimus = LAT1-3;
  infraspinatus + teres minor; triceps lateral + medial heads.

Static optimisation. Activations ``a`` (fraction of each muscle's *currently available*
maximal force, so fatigue is included by scaling the capacities) solve

    minimise  Σ a_i²   subject to   R(q)·(a ∘ F_cap) = τ,   0 ≤ a ≤ 1

(Crowninshield & Brand 1981's criterion with exponent 2). :class:`StaticOptimizer` solves the
dual: ``a(λ) = clip(Cᵀλ, 0, 1)`` with ``C = R ∘ F_cap``; the equality becomes the piecewise-linear
equation ``C·a(λ) + ε·λ = τ`` (ε tiny), solved by a semi-smooth Newton iteration with backtracking
on the concave dual, warm-started from the previous solution (1-2 iterations between consecutive
robot ticks). The ε term makes it the exact minimiser of ``Σ a² + ‖C a − τ‖²/ε`` under the bounds,
so an infeasible torque (beyond the muscles' strength) returns the best bounded least-squares
fit and is flagged.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from core import jit
from core.errors import ConfigurationError

__all__ = [
    "MUSCLE_TABLE",
    "N_MUSCLES",
    "ActivationDynamics",
    "Muscle",
    "MuscleError",
    "MuscleGeometry",
    "SolveResult",
    "StaticOptimizer",
    "VMAX_LOPT_PER_S",
    "channel_matrix",
    "force_velocity",
    "muscle_names",
]


class MuscleError(ConfigurationError, ValueError):
    """Bad muscle-model parameters or inputs."""


@dataclass(frozen=True)
class Muscle:
    """One muscle (or merged compartment).

    ``humeral_pt``: effective humeral point (humerus frame, source model units m), or None if the
    muscle does not cross the shoulder. ``proximal_pt``: effective proximal point (T frame,
    relative to GH). ``elbow_proximal_pt``: last humeral point before the elbow (humerus frame,
    relative to the source model's elbow centre); ``elbow_distal_pt``: insertion in the forearm
    frame (relative to the elbow centre). ``fmax_n``: maximal isometric force (N).
    """

    name: str
    label: str
    fmax_n: float
    humeral_pt: tuple[float, float, float] | None
    proximal_pt: tuple[float, float, float] | None
    elbow_proximal_pt: tuple[float, float] | None = None
    elbow_distal_pt: tuple[float, float] | None = None
    optimal_fiber_m: float = 0.1


# Source-model conversions (see the module docstring): points relative to the GH centre.
# Wu et al. (2016) biorbd frames at the neutral girdle pose are all aligned with the thorax; the
# GH centre sits at (-0.0105, -0.0355, 0.0093) in the scapula frame, the clavicle frame origin at
# (0.0289, 0.0098, -0.1825) and the thorax origin at (0.0218, 0.0027, -0.2161) from the GH centre.
def _scap(x: float, y: float, z: float) -> tuple[float, float, float]:
    return (x + 0.0105, y + 0.0355, z - 0.0093)


def _clav(x: float, y: float, z: float) -> tuple[float, float, float]:
    return (x + 0.0289, y + 0.0098, z - 0.1825)


def _thor(x: float, y: float, z: float) -> tuple[float, float, float]:
    return (x + 0.0218, y + 0.0027, z - 0.2161)


# Holzbaur arm26: GH at (-0.017545, -0.007, 0.17) in the thorax ("base"); elbow centre at
# (0.0061, -0.2904, -0.0123) in the humerus frame.
def _base26(x: float, y: float, z: float) -> tuple[float, float, float]:
    return (x + 0.017545, y + 0.007, z - 0.17)


def _elb26(x: float, y: float) -> tuple[float, float]:
    return (x - 0.0061, y + 0.2904)


_BIC_ELBOW = _elb26(0.0228, -0.1754)
_BIC_INS = (0.0075, -0.0484)
_TRI_ELBOW = _elb26(-0.01743, -0.26757)
_TRI_INS = (-0.0219, 0.01046)

#: The modelled muscles. The first four are the measured ones (backend MUSCLES order); the
#: biceps' and pectoralis' second compartments follow the other measured channels' partners.
MUSCLE_TABLE: tuple[Muscle, ...] = (
    Muscle(
        "lateral_deltoid",
        "Lateral deltoid (DELT2)",
        1142.6,
        (-0.0037, -0.0619, 0.0245),
        _scap(-0.0305, -0.0050, 0.0189),
        optimal_fiber_m=0.1078,
    ),
    Muscle(
        "anterior_deltoid",
        "Anterior deltoid (DELT1)",
        1142.6,
        (0.0049, -0.1111, 0.0067),
        _clav(-0.0029, 0.0403, 0.1669),
        optimal_fiber_m=0.0976,
    ),
    Muscle(
        "biceps_brachii",
        "Biceps brachii, long head",
        624.3,
        (0.02131, 0.01793, 0.01028),
        _base26(-0.028945, 0.01391, 0.15639),
        _BIC_ELBOW,
        _BIC_INS,
        optimal_fiber_m=0.1157,
    ),
    Muscle(
        "pectoralis_major",
        "Pectoralis major, clavicular (PECM1)",
        364.4,
        (0.0171, -0.0433, 0.0043),
        _clav(-0.0006, 0.0071, 0.0756),
        optimal_fiber_m=0.1443,
    ),
    Muscle(
        "biceps_brachii_short",
        "Biceps brachii, short head",
        435.6,
        (0.01117, -0.07576, -0.01101),
        _base26(0.004675, -0.01231, 0.13475),
        _BIC_ELBOW,
        _BIC_INS,
        optimal_fiber_m=0.1321,
    ),
    Muscle(
        "pectoralis_major_sternal",
        "Pectoralis major, sternocostal (PECM2+3)",
        906.0,
        (0.0171, -0.0379, 0.0043),
        _thor(0.0472, -0.0444, 0.1066),
        optimal_fiber_m=0.1385,
    ),
    Muscle(
        "posterior_deltoid",
        "Posterior deltoid (DELT3)",
        259.9,
        (-0.0199, -0.0531, 0.0051),
        _scap(-0.0795, -0.0247, 0.0062),
        optimal_fiber_m=0.1367,
    ),
    Muscle(
        "latissimus_dorsi",
        "Latissimus dorsi (LAT1-3)",
        1059.9,
        (0.0022, -0.0202, -0.0185),
        _thor(-0.1056, -0.1645, 0.0007),
        optimal_fiber_m=0.254,
    ),
    Muscle(
        "teres_major",
        "Teres major",
        425.4,
        (0.0040, -0.0481, -0.0058),
        _scap(-0.0500, -0.1108, -0.0025),
        optimal_fiber_m=0.1624,
    ),
    Muscle(
        "supraspinatus",
        "Supraspinatus",
        487.8,
        (0.0038, 0.0334, 0.0048),
        _scap(-0.0619, -0.0014, -0.0419),
        optimal_fiber_m=0.0682,
    ),
    Muscle(
        "infraspinatus_teres_minor",
        "Infraspinatus + teres minor",
        1565.1,
        (-0.0054, 0.0086, 0.0228),
        _scap(-0.0470, -0.0506, -0.0225),
        optimal_fiber_m=0.0755,
    ),
    Muscle(
        "subscapularis",
        "Subscapularis",
        1377.8,
        (0.0079, 0.0111, -0.0196),
        _scap(-0.0431, -0.0337, -0.0343),
        optimal_fiber_m=0.0873,
    ),
    Muscle(
        "coracobrachialis",
        "Coracobrachialis",
        242.5,
        (0.0, -0.1368, -0.0101),
        _scap(0.0138, -0.0430, -0.0273),
        optimal_fiber_m=0.0932,
    ),
    Muscle(
        "triceps_long",
        "Triceps brachii, long head",
        798.5,
        (-0.02714, -0.11441, -0.00664),
        _base26(-0.05365, -0.01373, 0.14723),
        _TRI_ELBOW,
        _TRI_INS,
        optimal_fiber_m=0.134,
    ),
    Muscle(
        "triceps_lateral_medial",
        "Triceps brachii, lateral + medial heads",
        1248.6,
        None,
        None,
        _TRI_ELBOW,
        _TRI_INS,
        optimal_fiber_m=0.1138,
    ),
    Muscle(
        "brachialis",
        "Brachialis",
        987.3,
        None,
        None,
        _elb26(0.0068, -0.1739),
        (-0.0032, -0.0239),
        optimal_fiber_m=0.0858,
    ),
    Muscle(
        "brachioradialis",
        "Brachioradialis",
        261.3,
        None,
        None,
        (0.01, 0.055),
        (0.022, -0.225),
        optimal_fiber_m=0.1726,
    ),
)

N_MUSCLES: int = len(MUSCLE_TABLE)
#: Source model upper-arm length (m) the coordinates above belong to.
SOURCE_UPPER_ARM_M = 0.30


def muscle_names() -> tuple[str, ...]:
    return tuple(m.name for m in MUSCLE_TABLE)


def channel_matrix() -> np.ndarray:
    """(4, N_MUSCLES) mixing of muscle activations into the four EMG channels. A surface
    electrode over the biceps picks up both heads, one over the pectoralis major both its
    clavicular and sternocostal parts: those channels average their two compartments."""
    names = muscle_names()
    w = np.zeros((4, N_MUSCLES))
    w[0, names.index("lateral_deltoid")] = 1.0
    w[1, names.index("anterior_deltoid")] = 1.0
    w[2, names.index("biceps_brachii")] = 0.5
    w[2, names.index("biceps_brachii_short")] = 0.5
    w[3, names.index("pectoralis_major")] = 0.5
    w[3, names.index("pectoralis_major_sternal")] = 0.5
    return w


class MuscleGeometry:
    """Moment arms ``R(q)`` (4 joints × N_MUSCLES, metres) for the arm of :mod:`hardware.sim.arm`.

    ``scale`` multiplies every source coordinate (subject upper arm / 0.30 m).

    Evaluation. For a straight line of action the shoulder torque per newton is
    ``h_T × û = (R·h) × o / |o − R·h|`` (``h_T × h_T = 0``): both the numerator and the squared
    length are *linear* in the nine entries of the humerus rotation ``R``. The elbow's numerator
    and squared length are likewise linear in ``(cos q4, sin q4)``. One precomputed matrix maps
    ``[R (9), cos q4, sin q4, 1]`` to all of them, so a posture costs one small matrix product
    instead of a cross product per muscle (the per-tick budget of the subject, see
    ``benchmarks/sim_speed.py``).
    """

    def __init__(self, scale: float = 1.0) -> None:
        if not (isinstance(scale, int | float) and 0.5 <= scale <= 1.5):
            raise MuscleError(f"scale must be in [0.5, 1.5], got {scale!r}")
        self.scale = float(scale)
        sh = [i for i, m in enumerate(MUSCLE_TABLE) if m.humeral_pt is not None]
        el = [i for i, m in enumerate(MUSCLE_TABLE) if m.elbow_distal_pt is not None]
        self._sh_idx = np.array(sh)
        self._el_idx = np.array(el)
        self._h = np.array([MUSCLE_TABLE[i].humeral_pt for i in sh], dtype=float) * self.scale
        self._o = np.array([MUSCLE_TABLE[i].proximal_pt for i in sh], dtype=float) * self.scale
        self._eh = (
            np.array([MUSCLE_TABLE[i].elbow_proximal_pt for i in el], dtype=float) * self.scale
        )
        self._ef = np.array([MUSCLE_TABLE[i].elbow_distal_pt for i in el], dtype=float) * self.scale
        self._r = np.zeros((4, N_MUSCLES))
        self.optimal_fiber_m = np.array([m.optimal_fiber_m for m in MUSCLE_TABLE]) * self.scale
        self._map = self._linear_map()
        self._map_t = np.ascontiguousarray(self._map.T)

    def _linear_map(self) -> np.ndarray:
        """(12, 6·N) matrix: features ``[R row-major (9), cos q4, sin q4, 1]`` to, per muscle,
        the shoulder numerator ``(R h) × o`` (3·N, muscle-major), the elbow numerator (N), the
        squared shoulder length (N) and the squared elbow length (N). Muscles that do not cross
        a joint get a zero numerator and a unit length there, so their moment arm is exactly 0."""
        n = N_MUSCLES
        m = np.zeros((12, 6 * n))
        levi = ((0, 1, 2, 1.0), (1, 2, 0, 1.0), (2, 0, 1, 1.0),
                (0, 2, 1, -1.0), (2, 1, 0, -1.0), (1, 0, 2, -1.0))  # fmt: skip
        d_sh = 4 * n  # first squared-length column (shoulder), then the elbow's
        d_el = 5 * n
        m[11, d_sh : d_sh + n] = 1.0
        m[11, d_el : d_el + n] = 1.0
        for k, i in enumerate(self._sh_idx.tolist()):
            h, o = self._h[k], self._o[k]
            # ((R h) × o)_a = ε_abc (R h)_b o_c = Σ_l ε_abc o_c h_l R_bl
            for a, b, c, sign in levi:
                for col in range(3):
                    m[3 * b + col, 3 * i + a] += sign * o[c] * h[col]
            # |o − R h|² = |o|² + |h|² − 2 Σ_bl o_b h_l R_bl
            for b in range(3):
                for col in range(3):
                    m[3 * b + col, d_sh + i] = -2.0 * o[b] * h[col]
            m[11, d_sh + i] = float(o @ o + h @ h)
        for k, i in enumerate(self._el_idx.tolist()):
            hx, hy = self._eh[k]
            fx, fy = self._ef[k]
            p = fx * hy - fy * hx
            q = fx * hx + fy * hy
            # numerator c·p − s·q; squared length |h|² + |f|² − 2 (c·q + s·p)
            m[9, 3 * n + i] = p
            m[10, 3 * n + i] = -q
            m[9, d_el + i] = -2.0 * q
            m[10, d_el + i] = -2.0 * p
            m[11, d_el + i] = hx * hx + hy * hy + fx * fx + fy * fy
        return m

    def shoulder_torque_vectors(self, r_hum_t: np.ndarray) -> np.ndarray:
        """(n_shoulder, 3) torque about the GH centre per newton of tension, T frame (m)."""
        h = self._h @ r_hum_t.T
        d = self._o - h
        u = d / np.sqrt(np.einsum("ij,ij->i", d, d))[:, None]
        return np.cross(h, u)

    def elbow_moment_arms(self, elbow_flexion_rad: float) -> np.ndarray:
        """(n_elbow,) elbow flexion moment arms (m), positive = flexor."""
        c, s = math.cos(elbow_flexion_rad), math.sin(elbow_flexion_rad)
        fx = c * self._ef[:, 0] - s * self._ef[:, 1]
        fy = s * self._ef[:, 0] + c * self._ef[:, 1]
        hx, hy = self._eh[:, 0], self._eh[:, 1]
        length = np.sqrt((hx - fx) ** 2 + (hy - fy) ** 2)
        return (fx * hy - fy * hx) / length

    def moment_arms(self, q: np.ndarray, r_hum_t: np.ndarray, axes_t: np.ndarray) -> np.ndarray:
        """``R(q)`` (4, N_MUSCLES): joint torque (N·m) per newton of each muscle's tension, rows =
        shoulder flexion, abduction, internal rotation, elbow flexion. ``r_hum_t`` is the humerus
        rotation in T and ``axes_t`` (3, 3) the shoulder joint axes in T (from the arm).
        The returned array is reused by the next call (copy it to keep it)."""
        q4 = float(q[3])
        return self.moment_arms_flat(
            np.asarray(r_hum_t, dtype=float).ravel().tolist(),
            axes_t,
            math.cos(q4),
            math.sin(q4),
        )

    def moment_arms_flat(
        self,
        r_hum_t_flat: list[float],
        axes_t: list[float] | np.ndarray,
        cos_q4: float,
        sin_q4: float,
    ) -> np.ndarray:
        """:meth:`moment_arms` from the humerus rotation as 9 floats (row-major), the shoulder
        axes (9 floats row-major, or (3, 3)) and the elbow angle's cosine and sine: the
        subject's per-update path. The returned array is reused by the next call."""
        n = N_MUSCLES
        out = self._map_t.dot(np.array([*r_hum_t_flat, cos_q4, sin_q4, 1.0]))
        inv_len = out[4 * n :] ** -0.5  # shoulder lengths, then elbow lengths (1/m)
        r = self._r
        axes = np.asarray(axes_t, dtype=float).reshape(3, 3)
        np.multiply(axes.dot(out[: 3 * n].reshape(n, 3).T), inv_len[:n], out=r[:3])
        np.multiply(out[3 * n : 4 * n], inv_len[n:], out=r[3])
        return r


def force_velocity(v_norm: np.ndarray) -> np.ndarray:
    """Hill force-velocity factor f_V (Hill 1938) for fibre velocity ``v_norm`` = v / v_max
    (positive = lengthening). Shortening: ``(1 + v̂)/(1 − v̂/k)``, k = 0.25 (Hill's a/F0 for
    mammalian muscle, Zajac 1989); lengthening: ``1.8 − 0.8·exp(−v̂·2·(1+1/k)/0.8)``, rising to
    1.8·F0 (Katz 1939; Joyce & Rack 1969) with twice the shortening slope at v = 0.
    ``v̂`` is clipped to [−0.95, 2]."""
    v_in = np.asarray(v_norm, dtype=float)
    k = 0.25
    slope = 2.0 * (1.0 + 1.0 / k) / 0.8
    if v_in.ndim == 1 and v_in.size <= 64:
        # One muscle set per call (the subject's per-update path): scalar maths is cheaper here
        # than a dozen array operations. Same formula as the array branch below.
        out = []
        for v in v_in.tolist():
            if v < 0.0:
                v = max(v, -0.95)
                out.append((1.0 + v) / (1.0 - v / k))
            else:
                v = min(v, 2.0)
                out.append(1.8 - 0.8 * math.exp(-v * slope))
        return np.array(out)
    v_arr = np.minimum(np.maximum(v_in, -0.95), 2.0)
    conc = (1.0 + v_arr) / (1.0 - v_arr / k)
    ecc = 1.8 - 0.8 * np.exp(-v_arr * slope)
    return np.where(v_arr < 0.0, conc, ecc)


#: Maximal shortening velocity in optimal fibre lengths per second (Zajac 1989; Holzbaur 2005).
VMAX_LOPT_PER_S = 10.0


@dataclass
class SolveResult:
    """Static-optimisation outcome: activations (n,), whether the torque was met, the torque
    residual ``C a − τ`` (4,) N·m and the Newton iterations used."""

    activations: np.ndarray
    feasible: bool
    residual_nm: np.ndarray
    iterations: int


class StaticOptimizer:
    """Fast bounded least-norm solver: ``min Σ a²  s.t.  C a = τ, 0 ≤ a ≤ 1`` (see the module
    docstring). ``C`` is (m, n) N·m per unit activation; m = 4 joints, n ≈ 17 muscles.

    ``tol_nm``: torque tolerance for calling a solution feasible. ``eps_rel``: the regularisation
    ε relative to ``trace(C Cᵀ)/m``. The solver keeps the last multipliers as a warm start.
    """

    def __init__(
        self, n_dof: int = 4, tol_nm: float = 1e-3, eps_rel: float = 1e-9, max_iter: int = 40
    ) -> None:
        if not (isinstance(n_dof, int) and n_dof >= 1):
            raise MuscleError(f"n_dof must be a positive integer, got {n_dof!r}")
        if not (tol_nm > 0 and eps_rel > 0 and isinstance(max_iter, int) and max_iter >= 1):
            raise MuscleError("tol_nm and eps_rel must be > 0 and max_iter a positive integer")
        self.n_dof = n_dof
        self.tol_nm = float(tol_nm)
        self.eps_rel = float(eps_rel)
        self.max_iter = max_iter
        self._lam = np.zeros(n_dof)
        self._eye = np.eye(n_dof)

    def reset(self) -> None:
        """Forget the warm start."""
        self._lam[:] = 0.0

    @staticmethod
    def _line_search(
        s: np.ndarray, g: np.ndarray, lam: np.ndarray, d: np.ndarray, tau: np.ndarray, eps: float
    ) -> float:
        """Exact minimiser t ≥ 0 of the convex piecewise-quadratic dual along λ − t·d.

        ``s = Cᵀλ`` and ``g = Cᵀd``. The dual's derivative along the line,
        ``φ'(t) = −(gᵀ a(t) + ε dᵀ(λ − t d) − dᵀτ)`` with ``a(t) = clip(s − t g, 0, 1)``, is
        piecewise linear and nondecreasing with kinks where some ``s_i − t g_i`` crosses 0 or 1:
        evaluate it at the kinks and interpolate inside the bracketing segment."""
        dd = float(d @ d)
        dl = float(d @ lam)
        dt = float(d @ tau)
        with np.errstate(divide="ignore", invalid="ignore"):
            bp = np.concatenate((s / g, (s - 1.0) / g))
        bp = np.sort(bp[np.isfinite(bp) & (bp > 1e-12)])
        ts = np.concatenate(([0.0], bp, [bp[-1] + 1.0 if bp.size else 1.0]))
        a = np.minimum(np.maximum(s[None, :] - ts[:, None] * g[None, :], 0.0), 1.0)
        dphi = -(a @ g + eps * (dl - ts * dd) - dt)
        k = int(np.searchsorted(dphi, 0.0))
        if k == 0:
            return 0.0
        if k >= ts.size:
            # Still descending past the last kink: φ' is linear there, extrapolate.
            t0, t1 = ts[-2], ts[-1]
            slope = (dphi[-1] - dphi[-2]) / (t1 - t0)
            return float(t1 - dphi[-1] / slope) if slope > 0.0 else float(t1)
        t0, t1 = ts[k - 1], ts[k]
        f0, f1 = dphi[k - 1], dphi[k]
        return float(t0 - f0 * (t1 - t0) / (f1 - f0)) if f1 > f0 else float(t1)

    def solve(self, c: np.ndarray, tau: np.ndarray) -> SolveResult:
        """Activations for joint torques ``tau`` (m,) N·m with capacities matrix ``c`` (m, n)."""
        # Written for the 125 Hz subject update: 4×17 problems, where each numpy call costs
        # far more than its arithmetic, so the loop keeps the calls few (``.dot`` rather than
        # ``@``, one searchsorted for the bound status, a 4×4 Cholesky on floats).
        if jit.ENABLED:
            done = self._solve_compiled(c, tau)
            if done is not None:
                return done
        lam = self._lam
        c = np.ascontiguousarray(c, dtype=float)
        tau = np.asarray(tau, dtype=float)
        flat = c.ravel()
        eps = self.eps_rel * float(flat.dot(flat)) / self.n_dof
        ct = np.ascontiguousarray(c.T)
        s = ct.dot(lam)
        a = np.minimum(np.maximum(s, 0.0), 1.0)
        r = c.dot(a) + eps * lam - tau
        it = 0
        tol2 = (0.1 * self.tol_nm) ** 2
        # Bound status of each activation: 0 at the lower bound (s <= 0), 1 free, 2 at the
        # upper bound (s > 1; s exactly 1 counts as free: the clip gives 1 either way).
        edges = _BOUND_EDGES
        side = edges.searchsorted(s)
        solve4 = self.n_dof == 4
        while it < self.max_iter and float(r.dot(r)) > tol2:
            it += 1
            h = (c * (side == 1)).dot(ct)
            d = None
            if solve4:
                try:
                    d = np.array(_spd_solve4(h.tolist(), eps, r.tolist()))
                except (ValueError, ZeroDivisionError):
                    d = None  # a pivot lost to rounding or zero capacities: LAPACK decides
            if d is None:
                d = np.linalg.solve(h + eps * self._eye, r)
            g = ct.dot(d)
            # Semi-smooth Newton: the full step is exact if no activation crosses a bound.
            s_new = s - g
            side_new = edges.searchsorted(s_new)
            if side_new.tobytes() == side.tobytes():
                lam = lam - d
            else:
                t = self._line_search(s, g, lam, d, tau, eps)
                s_new = s - t * g
                side_new = edges.searchsorted(s_new)
                lam = lam - t * d
            s = s_new
            side = side_new
            a = np.minimum(np.maximum(s, 0.0), 1.0)
            r = c.dot(a) + eps * lam - tau
        self._lam = lam
        residual = c.dot(a) - tau
        tol = self.tol_nm
        feasible = all([abs(x) <= tol for x in residual.tolist()])  # NaN: infeasible
        return SolveResult(a, feasible, residual, it)


    def _solve_compiled(self, c: np.ndarray, tau: np.ndarray) -> SolveResult | None:
        """:meth:`solve` through ``hardware.sim._static_opt.solve`` (equal to rounding); None
        where the kernel hands the call back to the reference."""
        from hardware.sim._static_opt import solve

        c = jit.kernel_array(c)
        tau = jit.kernel_array(tau)
        a = np.empty(c.shape[1])
        residual = np.empty(c.shape[0])
        it = solve(c, tau, self._lam, self.eps_rel, self.tol_nm, self.max_iter, a, residual)
        if it < 0:
            return None
        tol = self.tol_nm
        feasible = all([abs(x) <= tol for x in residual.tolist()])  # NaN: infeasible
        return SolveResult(a, feasible, residual, it)


#: Bound-status edges for ``searchsorted``: s <= 0 → 0, 0 < s <= 1 → 1, s > 1 → 2.
_BOUND_EDGES = np.array([0.0, 1.0])


def _spd_solve4(
    h: list[list[float]], eps: float, r: list[float]
) -> tuple[float, float, float, float]:
    """Solve ``(h + eps·I)·x = r`` for a symmetric positive definite 4×4 ``h + eps·I`` by
    Cholesky factorisation on Python floats (a LAPACK call costs ten times more at this size)."""
    a00 = h[0][0] + eps
    a11 = h[1][1] + eps
    a22 = h[2][2] + eps
    a33 = h[3][3] + eps
    l00 = math.sqrt(a00)
    l10 = h[1][0] / l00
    l20 = h[2][0] / l00
    l30 = h[3][0] / l00
    l11 = math.sqrt(a11 - l10 * l10)
    l21 = (h[2][1] - l20 * l10) / l11
    l31 = (h[3][1] - l30 * l10) / l11
    l22 = math.sqrt(a22 - l20 * l20 - l21 * l21)
    l32 = (h[3][2] - l30 * l20 - l31 * l21) / l22
    l33 = math.sqrt(a33 - l30 * l30 - l31 * l31 - l32 * l32)
    y0 = r[0] / l00
    y1 = (r[1] - l10 * y0) / l11
    y2 = (r[2] - l20 * y0 - l21 * y1) / l22
    y3 = (r[3] - l30 * y0 - l31 * y1 - l32 * y2) / l33
    x3 = y3 / l33
    x2 = (y2 - l32 * x3) / l22
    x1 = (y1 - l21 * x2 - l31 * x3) / l11
    x0 = (y0 - l10 * x1 - l20 * x2 - l30 * x3) / l00
    return x0, x1, x2, x3


class ActivationDynamics:
    """First-order activation dynamics per muscle: ``da/dt = (u − a)/τ`` with ``τ = τ_act`` when
    the excitation ``u`` exceeds ``a`` and ``τ_deact`` otherwise (Zajac 1989; OpenSim's first-
    order model, 10/40 ms defaults; reported ranges 10-15 ms and 40-60 ms). Integrated exactly for
    ``u`` held over each step (stable at any ``dt``)."""

    def __init__(self, n: int, tau_act_s: float = 0.012, tau_deact_s: float = 0.045) -> None:
        if not (isinstance(n, int) and n >= 1):
            raise MuscleError(f"n must be a positive integer, got {n!r}")
        if not (0.0 < tau_act_s <= tau_deact_s):
            raise MuscleError(
                f"need 0 < tau_act_s <= tau_deact_s, got tau_act_s={tau_act_s!r}, tau_deact_s={tau_deact_s!r}"
            )
        self.n = n
        self.tau_act_s = float(tau_act_s)
        self.tau_deact_s = float(tau_deact_s)
        self.a = np.zeros(n)
        self._dt = -1.0
        self._k_act = 0.0
        self._k_deact = 0.0

    def reset(self, a0: np.ndarray | float = 0.0) -> None:
        self.a = np.clip(np.broadcast_to(np.asarray(a0, dtype=float), (self.n,)).copy(), 0.0, 1.0)

    def step(self, u: np.ndarray, dt_s: float) -> np.ndarray:
        """Advance by ``dt_s`` with excitation ``u`` (n,) in [0, 1]; returns the activations."""
        k_act, k_deact = self.gains(dt_s)
        d = u - self.a
        self.a = self.a + d * np.where(d > 0.0, k_act, k_deact)
        return self.a

    def gains(self, dt_s: float) -> tuple[float, float]:
        """The fractions ``(1 − e^(−dt/τ_act), 1 − e^(−dt/τ_deact))`` of the gap closed in a
        step of ``dt_s`` (> 0) while activating and deactivating."""
        if dt_s != self._dt:
            if not dt_s > 0.0:
                raise MuscleError(f"dt_s must be > 0, got {dt_s!r}")
            self._dt = dt_s
            self._k_act = 1.0 - math.exp(-dt_s / self.tau_act_s)
            self._k_deact = 1.0 - math.exp(-dt_s / self.tau_deact_s)
        return self._k_act, self._k_deact
