"""Ellipse, cursor P_des, display plane <-> world, tracking error."""

from __future__ import annotations

import math

import numpy as np
import pytest

from backend.control.trajectory import (
    Ellipse,
    EllipseTrajectory,
    rms,
    tracking_error_m,
)
from core.geometry import DisplayPlane, TrajectoryError

DT = 5e-4
DEG = math.pi / 180.0


def rot(theta: float) -> np.ndarray:
    c, s = math.cos(theta), math.sin(theta)
    return np.array([[c, -s], [s, c]])


def angle_gap(a: float, b: float) -> float:
    """|a − b| modulo 2π, in [0, π]."""
    return abs((a - b + math.pi) % (2 * math.pi) - math.pi)


def ellipse_residual(p: np.ndarray, a: float, b: float, theta: float) -> np.ndarray:
    """(x/a)² + (y/b)² − 1 in the ellipse's own axes: 0 on the curve."""
    local = np.atleast_2d(p) @ rot(theta)  # rows times R = R(−θ) applied to each row
    return (local[:, 0] / a) ** 2 + (local[:, 1] / b) ** 2 - 1.0


@pytest.mark.parametrize("theta", [0.0, 35 * DEG, -50 * DEG, math.pi / 2])
def test_polyline_lies_on_the_turned_ellipse(theta: float) -> None:
    traj = EllipseTrajectory()
    pts = traj.polyline(theta, n=200)
    assert pts.shape == (200, 2)
    np.testing.assert_allclose(ellipse_residual(pts, 0.15, 0.06, theta), 0.0, atol=1e-12)
    # Distinct points, closing back to the first: the last-to-first gap is one regular step.
    gaps = np.linalg.norm(np.diff(np.vstack([pts, pts[:1]]), axis=0), axis=1)
    assert gaps.min() > 0
    closed = traj.polyline(theta, n=50, endpoint=True)
    np.testing.assert_array_equal(closed[0], closed[-1])
    # The major axis points along θ: the farthest points from the centre are at ±a·(cos θ, sin θ).
    far = pts[np.argmax(np.linalg.norm(pts, axis=1))]
    assert abs(abs(far @ np.array([math.cos(theta), math.sin(theta)])) - 0.15) < 1e-12


def test_cursor_period_and_half_period() -> None:
    traj = EllipseTrajectory(Ellipse(period_s=2.0))
    start = traj.position(0.3)
    half = [traj.step(DT, 0.3) for _ in range(2000)][-1]  # 1 s = half a revolution
    np.testing.assert_allclose(half, -start, atol=1e-12)  # the opposite point
    full = [traj.step(DT, 0.3) for _ in range(2000)][-1]
    np.testing.assert_allclose(full, start, atol=1e-12)
    assert angle_gap(traj.phase_rad, 0.0) < 1e-9


@pytest.mark.parametrize("theta", [0.0, 40 * DEG, -60 * DEG])
@pytest.mark.parametrize("direction", [1, -1])
def test_direction_is_counter_clockwise_as_the_subject_sees_it(
    theta: float, direction: int
) -> None:
    traj = EllipseTrajectory(Ellipse(direction=direction))
    p = np.array([traj.step(DT, theta) for _ in range(4000)])
    # u right, v up: the z component of p_k × p_(k+1) is positive for counter-clockwise motion.
    cross = p[:-1, 0] * p[1:, 1] - p[:-1, 1] * p[1:, 0]
    assert np.all(np.sign(cross) == direction)
    if direction == 1 and theta == 0.0:
        assert p[0, 0] > 0 and p[0, 1] > 0  # from (a, 0) up the right-hand side


def test_phase_is_kept_when_theta_changes() -> None:
    ell = Ellipse()
    traj = EllipseTrajectory(ell, phase0_rad=0.4)
    for _ in range(700):
        traj.step(DT, 10 * DEG)
    phase = traj.phase_rad
    before = traj.position(10 * DEG)
    after = traj.position(40 * DEG)  # the ellipse turns by 30° about its centre
    assert traj.phase_rad == phase
    # The cursor turns with it: same distance from the centre, rotated by exactly 30°.
    np.testing.assert_allclose(after, rot(30 * DEG) @ before, atol=1e-15)
    np.testing.assert_allclose(after, ell.point(phase, 40 * DEG), atol=1e-15)


def test_no_jump_larger_than_the_along_path_step_while_theta_moves() -> None:
    """θ moving at the 30°/s rate limit: each step moves P_des by at most the along-path step
    plus the rotation of a point at most a from the centre, a·|Δθ|."""
    ell = Ellipse()
    traj = EllipseTrajectory(ell)
    n = 8000
    t = np.arange(1, n + 1) * DT
    theta = 30 * DEG * np.sin(t)  # |dθ/dt| <= 30°/s
    p = np.array([traj.step(DT, th) for th in theta])
    jumps = np.linalg.norm(np.diff(p, axis=0), axis=1)
    along = (
        ell.semi_major_m * abs(ell.omega_rad_s) * DT
    )  # the fastest along-path step (at the minor-axis ends)
    bound = along + ell.semi_major_m * np.abs(np.diff(theta))
    assert np.all(jumps <= bound * (1 + 1e-9))
    # The phase advanced by time alone: ω·t, whatever θ did.
    assert angle_gap(traj.phase_rad, ell.omega_rad_s * t[-1]) < 1e-9


def test_reset_returns_to_the_initial_phase() -> None:
    traj = EllipseTrajectory(phase0_rad=1.0)
    for _ in range(123):
        traj.step(DT, 0.0)
    traj.reset()
    assert traj.phase_rad == 1.0


# --------------------------------------------------------------------------- display plane


def test_default_display_plane_axes() -> None:
    plane = DisplayPlane(center_w=np.array([0.6, 0.1, 0.2]))
    np.testing.assert_allclose(plane.to_world(np.array([1.0, 0.0])), [0.6, 1.1, 0.2])  # u = +y
    np.testing.assert_allclose(plane.to_world(np.array([0.0, 1.0])), [0.6, 0.1, 1.2])  # v = +z
    np.testing.assert_allclose(plane.normal_w, [1.0, 0.0, 0.0])  # towards the subject


@pytest.mark.parametrize("tilt", [0.0, 20 * DEG])
def test_display_round_trip_and_orthogonal_projection(tilt: float) -> None:
    v_w = np.array([-math.sin(tilt), 0.0, math.cos(tilt)])
    plane = DisplayPlane(center_w=np.array([0.5, -0.05, 0.3]), v_w=v_w)
    rng = np.random.default_rng(0)
    uv = rng.uniform(-0.2, 0.2, (50, 2))
    w = plane.to_world(uv)
    assert w.shape == (50, 3)
    np.testing.assert_allclose(plane.to_display(w), uv, atol=1e-15)
    np.testing.assert_allclose(plane.to_display(plane.to_world(uv[0])), uv[0], atol=1e-15)
    # Points off the plane project along its normal.
    off = w + 0.07 * plane.normal_w
    np.testing.assert_allclose(plane.to_display(off), uv, atol=1e-15)
    # Distances within the plane are preserved (metres stay metres).
    assert np.linalg.norm(w[1] - w[0]) == pytest.approx(np.linalg.norm(uv[1] - uv[0]), rel=1e-12)


def test_display_plane_validation() -> None:
    with pytest.raises(TrajectoryError, match="orthogonal"):
        DisplayPlane(
            center_w=np.zeros(3), u_w=np.array([0.0, 1.0, 0.0]), v_w=np.array([0.0, 1.0, 1.0])
        )
    with pytest.raises(TrajectoryError, match="zero vector"):
        DisplayPlane(center_w=np.zeros(3), u_w=np.zeros(3))
    with pytest.raises(TrajectoryError, match="center_w"):
        DisplayPlane(center_w=np.zeros(2))
    plane = DisplayPlane(center_w=np.zeros(3))
    with pytest.raises(TrajectoryError, match=r"\(n, 2\)"):
        plane.to_world(np.zeros(3))
    with pytest.raises(TrajectoryError, match=r"\(n, 3\)"):
        plane.to_display(np.zeros((4, 2)))


# --------------------------------------------------------------------------- tracking


def test_tracking_error_and_rms() -> None:
    assert float(tracking_error_m(np.array([0.0, 0.0]), np.array([0.03, 0.04]))) == pytest.approx(
        0.05
    )
    assert rms(np.array([3.0, 4.0])) == pytest.approx(math.sqrt(12.5))
    # A cursor on a circle of radius r and a follower lagging it by a constant angle δ are
    # 2 r sin(δ/2) apart at every sample.
    r, delta = 0.1, 0.3
    phi = np.linspace(0, 2 * np.pi, 400)
    des = r * np.column_stack([np.cos(phi), np.sin(phi)])
    pos = r * np.column_stack([np.cos(phi - delta), np.sin(phi - delta)])
    err = tracking_error_m(pos, des)
    assert err.shape == (400,)
    assert rms(err) == pytest.approx(2 * r * math.sin(delta / 2), rel=1e-12)
    with pytest.raises(TrajectoryError):
        tracking_error_m(np.zeros((3, 2)), np.zeros((4, 2)))
    with pytest.raises(TrajectoryError, match="at least one"):
        rms(np.zeros(0))


# --------------------------------------------------------------------------- validation


@pytest.mark.parametrize(
    ("kw", "match"),
    [
        ({"semi_major_m": 0.0}, "semi_major_m"),
        ({"semi_minor_m": -0.01}, "semi_minor_m"),
        ({"semi_minor_m": math.nan}, "semi_minor_m"),
        ({"semi_minor_m": 0.2}, "must not exceed"),
        ({"period_s": 0.0}, "period_s"),
        ({"period_s": math.inf}, "period_s"),
        ({"direction": 0}, "direction"),
        ({"direction": 2}, "direction"),
        ({"direction": True}, "direction"),
    ],
)
def test_bad_ellipse(kw, match) -> None:
    with pytest.raises(TrajectoryError, match=match):
        Ellipse(**kw)


def test_bad_trajectory_arguments() -> None:
    with pytest.raises(TrajectoryError, match="phase0_rad"):
        EllipseTrajectory(phase0_rad=math.nan)
    with pytest.raises(TrajectoryError, match="n must be"):
        EllipseTrajectory().polyline(0.0, n=2)
