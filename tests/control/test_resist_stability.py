"""The sampled (500 Hz, zero-order-hold) damping loop: the analytic bound, and the WAM's margin.

The hypothesis first tested for the joint-3 abort (docs/cohort.md) was that the ``resist`` law's
sampled damping ``Jᵀ B J`` destabilises the light joint 3. For one inertia ``I`` with damping
``b`` held over a period ``T`` the map is ``v ← (1 − bT/I) v``: stable exactly below
``b = 2I/T``. On the WAM the first mode to go is the hand's in the display plane, at
``B ≈ 2 m_min / T`` (``m_min`` the smallest endpoint mass in the plane): ~600 N·s/m, 15 times
the largest damping an exercise may ask (40 N·s/m). These tests keep that margin.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from backend.control.exercise import BOUNDS
from backend.control.robot import RobotControlError, sampled_loop_spectral_radius
from hardware.sim.wam import DEFAULT_FRICTION_VISCOUS_NMS_RAD, PAPER_KD, PAPER_KP
from hardware.wam.model import WamModel

T = 0.002  # the robot period (s)


@pytest.mark.parametrize("inertia", [0.02, 0.11, 0.9])
def test_single_inertia_zoh_damping_is_stable_exactly_below_2I_over_T(inertia: float) -> None:
    b_crit = 2.0 * inertia / T
    for b in (0.1 * b_crit, 0.5 * b_crit, 0.999 * b_crit, 1.001 * b_crit, 1.5 * b_crit):
        rho = sampled_loop_spectral_radius([[inertia]], [[0.0]], [[b]], T)
        # the exact map on velocity is v <- (1 - bT/I) v; position integrates it (eigenvalue 1)
        assert rho == pytest.approx(max(1.0, abs(1.0 - b * T / inertia)), rel=1e-9)
    # with a spring as well the loop is strictly inside the unit circle below the bound
    assert sampled_loop_spectral_radius([[inertia]], [[50.0]], [[0.99 * b_crit]], T) < 1.0
    assert sampled_loop_spectral_radius([[inertia]], [[50.0]], [[1.01 * b_crit]], T) > 1.0


def test_continuous_friction_shifts_nothing_it_should_not() -> None:
    # viscous friction inside the period is not sampled: it only adds decay
    # (v(T) = v e^{-cT/I} − (b/c)(1 − e^{-cT/I}) v for inertia I, friction c, held damping b)
    inertia, c, b = 0.1, 0.5, 150.0
    decay = math.exp(-c * T / inertia)
    rho_f = sampled_loop_spectral_radius([[inertia]], [[0.0]], [[b]], T, viscous=[[c]])
    assert rho_f == pytest.approx(abs(decay - b / c * (1.0 - decay)), rel=1e-9)


def test_bad_input_is_named() -> None:
    with pytest.raises(RobotControlError, match="damping"):
        sampled_loop_spectral_radius([[1.0]], [[0.0]], [[1.0, 2.0]], T)
    with pytest.raises(RobotControlError, match="period_s"):
        sampled_loop_spectral_radius([[1.0]], [[0.0]], [[1.0]], 0.0)


def _plane() -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The display plane the tick uses by default (centre, u, v)."""
    from core.geometry import DisplayPlane
    from hardware.wam.model import ellipse_center_w

    plane = DisplayPlane(center_w=ellipse_center_w())
    return (np.asarray(plane.center_w, float), np.asarray(plane.u_w, float), np.asarray(plane.v_w, float))


def _critical_resist(model: WamModel, q: np.ndarray, u: np.ndarray, v: np.ndarray,
                     k_hand: float = 0.0, b_hand: float = 0.0) -> float:
    m = model.mass_matrix(q)
    j = model.jacobian(q)
    jpj = j.T @ (np.outer(u, u) + np.outer(v, v)) @ j
    k = np.diag(PAPER_KP) + k_hand * jpj
    bc = np.diag(DEFAULT_FRICTION_VISCOUS_NMS_RAD)

    def rho(b: float) -> float:
        return sampled_loop_spectral_radius(m, k, np.diag(PAPER_KD) + (b + b_hand) * jpj, T, bc)

    lo, hi = 0.0, 5000.0
    assert rho(lo) <= 1.0 + 1e-9 and rho(hi) > 1.0 + 1e-9
    for _ in range(30):
        mid = 0.5 * (lo + hi)
        lo, hi = (mid, hi) if rho(mid) <= 1.0 + 1e-9 else (lo, mid)
    return lo


def _postures(model: WamModel, c: np.ndarray, u: np.ndarray, v: np.ndarray) -> list[np.ndarray]:
    r_max = BOUNDS["semi_major_m"][1]
    out = []
    for r in (0.0, 0.5 * r_max, r_max):
        for ang in np.linspace(0.0, 2.0 * math.pi, 6, endpoint=False):
            out.append(model.ik_j1j2(c + r * (math.cos(ang) * u + math.sin(ang) * v)))
            if r == 0.0:
                break
    return out


def test_wam_resist_bound_is_the_hand_mode_and_far_above_the_exercise_limit() -> None:
    model = WamModel()
    c, u, v = _plane()
    b_max = BOUNDS["damping_n_s_m"][1]
    crit = []
    for q in _postures(model, c, u, v):
        b_crit = _critical_resist(model, np.asarray(q), u, v)
        # the analytic estimate: the lightest endpoint mass in the plane, m_min, gives 2 m_min / T
        j = model.jacobian(q)
        pu = np.vstack([u, v])
        lam_inv = pu @ j @ np.linalg.inv(model.mass_matrix(q)) @ j.T @ pu.T
        m_min = 1.0 / float(np.max(np.linalg.eigvalsh(lam_inv)))
        assert 0.8 < b_crit / (2.0 * m_min / T) < 1.25
        crit.append(b_crit)
        # the published upper ends of the hand's impedance (800 N/m, 25 N·s/m) on top
        assert _critical_resist(model, np.asarray(q), u, v, 800.0, 25.0) > 10.0 * b_max
    assert min(crit) > 10.0 * b_max
