"""Extremum seeking controller against analytic landscapes and the averaged dynamics.

Every plant here is a static map J(theta) (or a static map behind a pure delay), evaluated on
the orientation the seeker returned at the previous sample. Facts used:

- averaged ESC (maximising): d theta_hat/dt = k xi,
  d xi/dt = omega_l (-xi + (a/2) Re G_hp(j omega) J'(theta_hat)),
  Re G_hp(j omega) = omega^2 / (omega^2 + omega_h^2) for G_hp = s / (s + omega_h);
- a plant lag phi_p at the dither and a demodulation phase phi scale the averaged gradient by
  cos(phi_p - phi - angle G_hp(j omega)), angle G_hp = atan(omega_h / omega) (a lead);
- the response of s/(s+omega_h) to a step J0 is J0 exp(-omega_h t); demodulated by
  sin(omega t + p) and integrated by k it moves theta_hat by
  k J0 (omega cos p + omega_h sin p) / (omega^2 + omega_h^2) (the low-pass has unit DC gain).
"""

from __future__ import annotations

import math
from collections import deque
from collections.abc import Callable
from typing import Any

import numpy as np
import pytest
from scipy.integrate import solve_ivp
from scipy.optimize import brentq, minimize_scalar

from backend.control.esc import EscParamError, EscParams, ExtremumSeeker

DEG = math.pi / 180.0
HALF_PI = math.pi / 2.0

#: The paper's ESC settings.
PAPER = {"a": 0.1, "omega": 1.0, "omega_l": 0.1, "omega_h": 0.5, "k": 1000.0}


def paper_params(dt: float = 5e-3, **overrides: Any) -> EscParams:
    """The paper's settings at sample time dt (s), with fields replaced by ``overrides``."""
    kw: dict[str, Any] = {**PAPER, "dt": dt, "theta0": 0.0}
    kw.update(overrides)
    return EscParams(**kw)


def simulate(
    esc: ExtremumSeeker, landscape: Callable[[float], float], duration_s: float
) -> np.ndarray:
    """Close the loop through a static map; theta_hat after each sample (time (i+1)*dt)."""
    n = round(duration_s / esc.params.dt)
    out = np.empty(n)
    theta = esc.theta
    step = esc.step
    for i in range(n):
        theta = step(landscape(theta))
        out[i] = esc.theta_hat
    return out


def circ_err_rad(theta: np.ndarray | float, target: float) -> np.ndarray:
    """Signed orientation difference modulo pi, in (-pi/2, pi/2]."""
    return (np.asarray(theta) - target + HALF_PI) % math.pi - HALF_PI


def quadratic(j0: float, c: float, theta_star: float) -> Callable[[float], float]:
    """J = j0 - c (theta - theta*)^2: a maximum at theta* for c > 0, a minimum for c < 0."""
    return lambda th: j0 - c * (th - theta_star) ** 2


def cos2(j0: float, c: float, theta_star: float) -> Callable[[float], float]:
    """pi-periodic J = j0 + c cos(2 (theta - theta*)): maximum at theta* (c > 0), J'' = -4c."""
    return lambda th: j0 + c * math.cos(2.0 * (th - theta_star))


# --------------------------------------------------------------------------- quadratic


@pytest.mark.parametrize("theta0_deg", [0.0, 60.0])
def test_quadratic_converges_to_maximum_from_both_sides(theta0_deg: float) -> None:
    theta_star = 30.0 * DEG
    esc = ExtremumSeeker(paper_params(theta0=theta0_deg * DEG))
    th = simulate(esc, quadratic(1e-3, 1e-3, theta_star), 150.0)
    tail = th[-round(10.0 / esc.params.dt) :]
    assert abs(tail.mean() - theta_star) < 1.0 * DEG
    assert np.max(np.abs(tail - theta_star)) < 1.0 * DEG


def test_maximises_not_minimises() -> None:
    # A minimum at 20 deg (J = j0 - c cos 2(theta - 20deg)): the seeker must leave it for the
    # maximum at 20 + 90 = 110 deg = -70 deg.
    theta_min = 20.0 * DEG
    esc = ExtremumSeeker(paper_params(theta0=theta_min + 5.0 * DEG))
    th = simulate(esc, cos2(1e-3, -1e-3, theta_min), 150.0)
    assert abs(circ_err_rad(th[-1], theta_min + HALF_PI)) < 1.0 * DEG
    # Its first move is away from the minimum.
    assert th[round(5.0 / esc.params.dt)] > theta_min + 5.0 * DEG

    # Same on a non-periodic quadratic bowl within bounds: it ends on the bound uphill.
    esc_b = ExtremumSeeker(paper_params(theta0=0.1, bounds=(-1.0, 1.0)))
    th_b = simulate(esc_b, quadratic(1e-3, -1e-3, 0.0), 100.0)
    assert th_b[-1] == pytest.approx(1.0, abs=1e-12)


# ------------------------------------------------------------------ averaged dynamics


def averaged_time_to_fraction(
    a: float,
    omega: float,
    omega_l: float,
    omega_h: float,
    k: float,
    c: float,
    e0: float,
    frac: float = 0.1,
) -> float:
    """First time the averaged error theta_hat - theta* reaches frac*e0 on J = j0 - c e^2."""
    re_g = omega**2 / (omega**2 + omega_h**2)

    def rhs(_t: float, y: np.ndarray) -> list[float]:
        e, xi = y
        return [k * xi, omega_l * (-xi + 0.5 * a * re_g * (-2.0 * c * e))]

    def reached(_t: float, y: np.ndarray) -> float:
        return float(y[0] - frac * e0)

    reached.terminal = True  # type: ignore[attr-defined]
    reached.direction = -1.0 if e0 > 0 else 1.0  # type: ignore[attr-defined]
    sol = solve_ivp(rhs, (0.0, 2000.0), [e0, 0.0], events=reached, rtol=1e-10, atol=1e-14)
    assert sol.t_events[0].size == 1
    return float(sol.t_events[0][0])


@pytest.mark.parametrize(
    ("params", "c", "dt"),
    [
        # the paper's settings, at the paper's 2 kHz; J'' = -2e-3 (underdamped, zeta ~ 0.56)
        (PAPER, 1e-3, 5e-4),
        # another set: faster dither, wider low-pass (overdamped, zeta ~ 1.1); J'' = -4e-3
        ({"a": 0.2, "omega": 2.0, "omega_l": 0.5, "omega_h": 0.2, "k": 250.0}, 2e-3, 5e-3),
    ],
)
def test_time_to_optimum_matches_averaged_dynamics(
    params: dict[str, float], c: float, dt: float, capsys: pytest.CaptureFixture[str]
) -> None:
    theta_star = 25.0 * DEG
    theta0 = -5.0 * DEG
    e0 = theta0 - theta_star
    expected = averaged_time_to_fraction(
        params["a"], params["omega"], params["omega_l"], params["omega_h"], params["k"], c, e0
    )
    esc = ExtremumSeeker(paper_params(dt=dt, theta0=theta0, **params))
    th = simulate(esc, quadratic(1e-3, c, theta_star), 3.0 * expected)
    hit = np.nonzero(np.abs(th - theta_star) <= 0.1 * abs(e0))[0]
    assert hit.size > 0
    measured = (hit[0] + 1) * dt
    with capsys.disabled():
        print(
            f"\n[esc] time to 90% of the way {params}: ESC {measured:.2f} s, averaged {expected:.2f} s"
        )
    assert measured == pytest.approx(expected, rel=0.20)


# ----------------------------------------------------------------------- bimodal


def bimodal() -> Callable[[float], float]:
    """Two pi-periodic von Mises-like bumps centred at 35 and -50 deg (volts)."""
    mu1, mu2, kappa = 35.0 * DEG, -50.0 * DEG, 1.5

    def j(th: float) -> float:
        b1 = math.exp(kappa * (math.cos(2.0 * (th - mu1)) - 1.0))
        b2 = math.exp(kappa * (math.cos(2.0 * (th - mu2)) - 1.0))
        return 1e-3 + 5e-4 * b1 + 4e-4 * b2

    return j


def bimodal_maxima() -> tuple[float, float]:
    j = bimodal()
    peaks = []
    for lo, hi in ((10.0, 60.0), (-80.0, -20.0)):
        res = minimize_scalar(
            lambda t: -j(t), bounds=(lo * DEG, hi * DEG), method="bounded", options={"xatol": 1e-10}
        )
        peaks.append(float(res.x))
    return peaks[0], peaks[1]


@pytest.mark.parametrize(("theta0_deg", "which"), [(10.0, 0), (65.0, 0), (-20.0, 1), (-75.0, 1)])
def test_bimodal_converges_to_nearest_maximum(theta0_deg: float, which: int) -> None:
    peaks = bimodal_maxima()
    # The maxima are where the landscape says, near 35 and -50 deg.
    assert abs(peaks[0] - 35.0 * DEG) < 3.0 * DEG and abs(peaks[1] + 50.0 * DEG) < 3.0 * DEG
    esc = ExtremumSeeker(paper_params(theta0=theta0_deg * DEG))
    th = simulate(esc, bimodal(), 200.0)
    tail = th[-round(10.0 / esc.params.dt) :]
    assert np.max(np.abs(circ_err_rad(tail, peaks[which]))) < 1.0 * DEG


# ------------------------------------------------------------------------ start-up


def naive_step_kick_rad(k: float, j0: float, omega: float, omega_h: float, p: float = 0.0) -> float:
    """theta_hat displacement from a zero-initialised high-pass seeing a step j0 (see module doc)."""
    return k * j0 * (omega * math.cos(p) + omega_h * math.sin(p)) / (omega**2 + omega_h**2)


def test_no_startup_kick_on_flat_landscape() -> None:
    j_flat = 1e-3
    esc = ExtremumSeeker(paper_params(dt=5e-4, theta0=10.0 * DEG, warmup_s=5.0))
    n = round(30.0 / 5e-4)
    th_hat = np.empty(n)
    theta = np.empty(n)
    warm = np.empty(n, dtype=bool)
    for i in range(n):
        theta[i] = esc.step(j_flat)
        th_hat[i] = esc.theta_hat
        warm[i] = esc.warming_up
    # Warm-up lasts 5 s, then ends.
    assert warm[: round(5.0 / 5e-4) - 1].all() and not warm[round(5.0 / 5e-4) :].any()
    # No move of more than 1 deg during warm-up nor in the 25 s after it.
    assert np.max(np.abs(th_hat - 10.0 * DEG)) < 1.0 * DEG
    # The dither is applied all along with amplitude a.
    assert np.max(theta - th_hat) == pytest.approx(0.1, rel=1e-3)
    assert np.min(theta - th_hat) == pytest.approx(-0.1, rel=1e-3)
    # Contrast: a high-pass starting from zero would have thrown theta_hat by ~46 deg.
    assert naive_step_kick_rad(1000.0, j_flat, 1.0, 0.5) > 40.0 * DEG


def test_warmup_dithers_and_estimates_but_does_not_adapt() -> None:
    slope = 1e-3  # V/rad, J = 1e-3 + slope * theta: uphill is +theta
    warmup_s = 30.0
    esc = ExtremumSeeker(paper_params(theta0=0.0, warmup_s=warmup_s))
    th = simulate(esc, lambda t: 1e-3 + slope * t, warmup_s)
    assert np.all(th == 0.0)
    # The gradient estimate settled meanwhile to (a/2) Re G slope (1 - exp(-omega_l T)).
    re_g = 1.0 / (1.0 + 0.25)
    expected_xi = 0.05 * re_g * slope * (1.0 - math.exp(-0.1 * warmup_s))
    assert esc.xi == pytest.approx(expected_xi, rel=0.1)
    th_after = simulate(esc, lambda t: 1e-3 + slope * t, 2.0)
    # It adapts at once, uphill, at about k * xi.
    assert th_after[-1] == pytest.approx(1000.0 * expected_xi * 2.0, rel=0.15)


# ---------------------------------------------------------------------------- phase


def run_delayed(
    esc: ExtremumSeeker, landscape: Callable[[float], float], delay_s: float, duration_s: float
) -> np.ndarray:
    """Close the loop through a pure delay of delay_s on J (J(t) = map(theta(t - delay)))."""
    dt = esc.params.dt
    d = round(delay_s / dt)
    buf: deque[float] = deque([landscape(esc.theta)] * d)
    n = round(duration_s / dt)
    out = np.empty(n)
    theta = esc.theta
    for i in range(n):
        buf.append(landscape(theta))
        theta = esc.step(buf.popleft())
        out[i] = esc.theta_hat
    return out


def test_phase_compensation_rescues_a_lagging_plant() -> None:
    lag = 100.0 * DEG  # at omega = 1 rad/s: a pure delay of 1.745 s
    omega_h = 0.05  # small HPF lead (atan(0.05) = 2.9 deg) so the lag dominates
    theta_star, theta0 = 20.0 * DEG, 10.0 * DEG
    land = cos2(1e-3, 1e-3, theta_star)
    # Averaged gradient factors: plain cos(100 - 2.9 deg) < 0 (a minimiser), compensated ~ 1.
    assert math.cos(lag - math.atan(omega_h)) < -0.1
    assert math.cos(math.atan(omega_h)) > 0.99

    plain = ExtremumSeeker(paper_params(omega_h=omega_h, theta0=theta0))
    th_plain = run_delayed(plain, land, lag / 1.0, 150.0)
    comp = ExtremumSeeker(paper_params(omega_h=omega_h, theta0=theta0, phase=lag))
    th_comp = run_delayed(comp, land, lag / 1.0, 150.0)

    assert abs(circ_err_rad(th_plain[-1], theta_star)) > 3.0 * abs(theta0 - theta_star)
    tail = th_comp[-round(10.0 / comp.params.dt) :]
    assert np.max(np.abs(circ_err_rad(tail, theta_star))) < 1.0 * DEG


# ------------------------------------------------------------------- wrap and bounds


def test_wrap_near_the_edge() -> None:
    theta_star = 88.0 * DEG
    land = cos2(1e-3, 1e-3, theta_star)
    for theta0_deg, must_cross in ((80.0, False), (-80.0, True)):
        esc = ExtremumSeeker(paper_params(theta0=theta0_deg * DEG))
        th = simulate(esc, land, 150.0)
        assert np.all(th > -HALF_PI) and np.all(th <= HALF_PI)
        # Continuous modulo pi: no sample-to-sample jump other than the wrap itself.
        assert np.max(np.abs(circ_err_rad(np.diff(th), 0.0))) < 0.05 * DEG
        tail = th[-round(10.0 / esc.params.dt) :]
        assert np.max(np.abs(circ_err_rad(tail, theta_star))) < 1.0 * DEG
        if must_cross:
            # From -80 deg (= 100 deg) the short way to 88 deg goes through -90 = 90 deg.
            assert th.min() < -89.0 * DEG and th[-1] > 85.0 * DEG


def test_bounds_anti_windup_leaves_promptly(capsys: pytest.CaptureFixture[str]) -> None:
    c, hi, dt = 1e-3, 0.5, 5e-3
    a, omega, omega_l, omega_h, k = 0.1, 1.0, 0.1, 0.5, 1000.0
    re_g = omega**2 / (omega**2 + omega_h**2)
    esc = ExtremumSeeker(paper_params(dt=dt, theta0=0.0, bounds=(-0.5, 0.5)))
    # Maximum at 0.8 rad (outside) until t_move, then at 0.2 rad: J at the bound is the same
    # for both, and the switch falls on a zero of the dither, so J does not step.
    t_move = 32.0 * math.pi
    th = simulate(esc, quadratic(1e-3, c, 0.8), t_move)
    t_hit = (np.nonzero(th >= hi)[0][0] + 1) * dt
    assert np.all(th <= hi) and th[-1] == hi
    assert np.all(th[round(t_hit / dt) :] == hi)  # sits on the bound
    xi_old = 0.5 * a * re_g * (-2.0 * c * (hi - 0.8))
    xi_new = 0.5 * a * re_g * (-2.0 * c * (hi - 0.2))
    assert esc.xi == pytest.approx(xi_old, rel=0.05)

    th2 = simulate(esc, quadratic(1e-3, c, 0.2), 120.0)
    delta = 0.5 * DEG
    measured = (np.nonzero(th2 < hi - delta)[0][0] + 1) * dt

    # Averaged xi(t) = xi_new + (xi_old - xi_new) exp(-omega_l t); with the integrator clamped
    # (no windup) theta_hat leaves once xi < 0 and k * int xi reaches -delta.
    def integral_xi(t0: float, t1: float) -> float:
        return xi_new * (t1 - t0) + (xi_old - xi_new) / omega_l * (
            math.exp(-omega_l * t0) - math.exp(-omega_l * t1)
        )

    t_zero = math.log((xi_old - xi_new) / -xi_new) / omega_l
    expected = brentq(lambda t: k * integral_xi(t_zero, t) + delta, t_zero, 500.0)
    # A wound-up integrator would first have to unwind what it stored on the bound.
    windup = k * xi_old * (t_move - t_hit)
    expected_windup = brentq(lambda t: k * integral_xi(0.0, t) + windup + delta, 0.0, 5000.0)
    with capsys.disabled():
        print(
            f"\n[esc] leave bound: measured {measured:.2f} s, no-windup {expected:.2f} s, "
            f"windup {expected_windup:.1f} s"
        )
    assert measured == pytest.approx(expected, rel=0.2)
    assert expected_windup > 4.0 * expected
    # And then it climbs to the new maximum.
    assert abs(th2[-1] - 0.2) < 1.0 * DEG


def test_max_rate_limits_theta_hat() -> None:
    max_rate = 0.01
    theta_star = 30.0 * DEG
    esc = ExtremumSeeker(paper_params(theta0=0.0, max_rate=max_rate))
    th = simulate(esc, quadratic(1e-3, 1e-3, theta_star), 300.0)
    steps = np.abs(np.diff(np.concatenate(([0.0], th))))
    assert steps.max() <= max_rate * esc.params.dt * (1 + 1e-9)
    # 30 deg at 0.01 rad/s takes at least 52 s.
    first = (np.nonzero(th >= 0.9 * theta_star)[0][0] + 1) * esc.params.dt
    assert first >= 0.9 * theta_star / max_rate
    assert abs(th[-1] - theta_star) < 1.0 * DEG


# --------------------------------------------------------------------------- hold


def test_nan_burst_holds_and_resumes_without_kick() -> None:
    dt = 5e-3
    theta_star = 30.0 * DEG
    esc = ExtremumSeeker(paper_params(dt=dt, theta0=0.0))
    th = simulate(esc, quadratic(1e-3, 1e-3, theta_star), 120.0)
    assert abs(th[-1] - theta_star) < 1.0 * DEG
    before, xi_before = esc.theta_hat, esc.xi

    # 4 s of NaN; meanwhile the objective's level moves by +1 mV (e.g. an electrode re-seated).
    n_nan = round(4.0 / dt)
    theta_seen = []
    for _ in range(n_nan):
        theta_seen.append(esc.step(float("nan")))
        assert esc.holding
        assert esc.theta_hat == before and esc.xi == xi_before
    # The dither went on.
    assert np.ptp(theta_seen) > 0.19

    offset = 1e-3
    land2 = quadratic(1e-3 + offset, 1e-3, theta_star)
    th_after = simulate(esc, land2, 30.0)
    assert not esc.holding
    assert np.max(np.abs(th_after - before)) < 0.5 * DEG
    # Contrast: the same +1 mV seen as a step would move theta_hat by up to ~51 deg.
    worst = max(
        abs(naive_step_kick_rad(1000.0, offset, 1.0, 0.5, p))
        for p in np.linspace(0, 2 * math.pi, 73)
    )
    assert worst > 45.0 * DEG

    # Still converges when the optimum moves.
    th_final = simulate(esc, quadratic(1e-3 + offset, 1e-3, -10.0 * DEG), 150.0)
    assert abs(th_final[-1] + 10.0 * DEG) < 1.0 * DEG


def test_nan_mid_climb_resumes_at_the_same_rate() -> None:
    dt = 5e-3
    land = quadratic(1e-3, 1e-3, 30.0 * DEG)
    esc = ExtremumSeeker(paper_params(dt=dt, theta0=0.0))
    th = simulate(esc, land, 10.0)
    rate_before = (th[-1] - th[-101]) / (100 * dt)
    for _ in range(round(2.0 / dt)):
        esc.step(math.inf)
    held = esc.theta_hat
    assert held == th[-1]
    th2 = simulate(esc, land, 0.5)
    rate_after = (th2[-1] - held) / 0.5
    assert rate_before > 0.5 * DEG
    assert rate_after == pytest.approx(rate_before, rel=0.1)


# ---------------------------------------------------------------------- N parameters


def test_two_parameter_seeker_finds_both_optima() -> None:
    star = np.array([20.0, -15.0]) * DEG
    c1, c2, c12 = 1e-3, 1.5e-3, 5e-4  # positive-definite Hessian: a single maximum

    def land(th: np.ndarray) -> float:
        e = th - star
        return float(1e-3 - c1 * e[0] ** 2 - c2 * e[1] ** 2 - c12 * e[0] * e[1])

    esc = ExtremumSeeker(
        EscParams(
            a=[0.1, 0.1],
            omega=[1.0, 1.7],
            omega_l=0.1,
            omega_h=0.5,
            k=1000.0,
            dt=5e-3,
            theta0=[0.0, 0.0],
        )
    )
    theta = esc.theta
    n = round(200.0 / 5e-3)
    for _ in range(n):
        theta = esc.step(land(theta))
    assert isinstance(theta, np.ndarray) and theta.shape == (2,)
    th_hat = esc.theta_hat
    assert isinstance(th_hat, np.ndarray)
    assert np.all(np.abs(th_hat - star) < 1.0 * DEG)


def test_two_parameter_bounds_clamp_per_parameter() -> None:
    # Parameter 0 has its maximum at 0.8 rad beyond its upper bound 0.3; parameter 1 is free
    # inside (-1, 1) with its maximum at -0.2 rad.
    star = np.array([0.8, -0.2])

    def land(th: np.ndarray) -> float:
        e = th - star
        return float(1e-3 - 1e-3 * e[0] ** 2 - 1.5e-3 * e[1] ** 2)

    esc = ExtremumSeeker(
        EscParams(
            a=0.1,
            omega=[1.0, 1.7],
            omega_l=0.1,
            omega_h=0.5,
            k=[1000.0, 800.0],
            dt=5e-3,
            theta0=[0.0, 0.0],
            bounds=([-1.0, -1.0], [0.3, 1.0]),
        )
    )
    theta = esc.theta
    for _ in range(round(150.0 / 5e-3)):
        theta = esc.step(land(theta))
    th_hat = esc.theta_hat
    assert th_hat[0] == 0.3
    assert abs(th_hat[1] + 0.2) < 1.0 * DEG


@pytest.mark.parametrize(
    ("omegas", "pair"),
    [
        ([1.0, 1.03], "omega[0], omega[1]"),  # equal within 5 %
        ([1.0, 2.04], "omega[0], omega[1]"),  # 2 w0 = w1
        ([2.02, 1.0], "omega[1], omega[0]"),  # 2 w1 = w0
        ([1.0, 1.5, 2.55], "omega[0], omega[1]"),  # w0 + w1 = w2
    ],
)
def test_colliding_dither_frequencies_are_rejected(omegas: list[float], pair: str) -> None:
    with pytest.raises(EscParamError, match=r"5 ?%") as info:
        EscParams(a=0.1, omega=omegas, omega_l=0.1, omega_h=0.5, k=1000.0, dt=5e-3)
    assert pair in str(info.value)


def test_scalar_seeker_returns_python_float() -> None:
    esc = ExtremumSeeker(paper_params(dt=5e-4))
    out = esc.step(1e-3)
    assert type(out) is float and type(esc.theta_hat) is float and type(esc.xi) is float
    assert esc.t_s == pytest.approx(5e-4)
    # A numpy scalar J (as numpy arithmetic gives) still yields a Python float.
    assert type(esc.step(np.float64(1e-3))) is float and type(esc.theta_hat) is float


def test_reset_restarts_cleanly() -> None:
    esc = ExtremumSeeker(paper_params(theta0=0.2))
    simulate(esc, quadratic(1e-3, 1e-3, 0.6), 20.0)
    assert esc.theta_hat != 0.2
    esc.reset(theta0=-0.3)
    assert esc.theta_hat == -0.3 and esc.t_s == 0.0 and esc.xi == 0.0 and not esc.holding
    # The first J after the reset is a new steady state, not a step (J level 5 mV, flat).
    th = simulate(esc, lambda t: 5e-3, 20.0)
    assert np.max(np.abs(th + 0.3)) < 1e-12
    esc.reset()
    assert esc.theta_hat == 0.2
    # Without bounds theta0 is wrapped onto (-pi/2, pi/2].
    esc.reset(theta0=math.pi / 2 + 0.1)
    assert esc.theta_hat == pytest.approx(-math.pi / 2 + 0.1)


# ---------------------------------------------------------------------- validation


@pytest.mark.parametrize(
    ("override", "field", "value_text", "accepted"),
    [
        ({"a": 0.0}, "a", "0.0", "> 0"),
        ({"a": -0.1}, "a", "-0.1", "> 0"),
        ({"omega": math.nan}, "omega", "nan", "finite"),
        ({"omega_l": -0.1}, "omega_l", "-0.1", "> 0"),
        ({"omega_h": math.inf}, "omega_h", "inf", "> 0"),
        ({"k": 0.0}, "k", "0.0", "> 0"),
        ({"k": -1000.0}, "k", "-1000.0", "> 0"),
        ({"dt": 0.0}, "dt", "0.0", "> 0"),
        ({"dt": "fast"}, "dt", "'fast'", "number"),
        ({"omega": 0.1}, "omega", "0.1", "omega > omega_l"),
        ({"omega": 0.05}, "omega", "0.05", "omega_l"),
        ({"dt": 0.2}, "dt", "0.2", "omega*dt <= 0.1"),
        ({"warmup_s": -1.0}, "warmup_s", "-1.0", ">= 0"),
        ({"theta0": math.nan}, "theta0", "nan", "finite"),
        ({"phase": math.inf}, "phase", "inf", "finite"),
        ({"max_rate": 0.0}, "max_rate", "0.0", "> 0"),
        ({"bounds": (0.5, -0.5)}, "bounds", "(0.5, -0.5)", "lo < hi"),
        ({"bounds": (0.1, 0.5)}, "theta0", "0.0", "0.1 <= theta0 <= 0.5"),
        ({"bounds": 0.5}, "bounds", "0.5", "pair (lo, hi)"),
        ({"a": [0.1, 0.1]}, "omega", "1.0", "distinct frequency"),
        ({"omega": [1.0, 2.5], "a": [0.1, 0.1, 0.1]}, "a", "[0.1, 0.1, 0.1]", "sequence of 2"),
        ({"omega": [1.0, 2.5], "k": [0.0, 1.0]}, "k[0]", "0.0", "> 0"),
        ({"k": True}, "k", "True", "boolean"),
        ({"omega": [[1.0, 2.5]]}, "omega", "[[1.0, 2.5]]", "1-D sequence"),
        ({"omega_h": 300.0, "dt": 5e-4}, "dt", "0.0005", "omega_h*dt <= 0.1"),
    ],
)
def test_parameter_validation_messages(
    override: dict[str, Any], field: str, value_text: str, accepted: str
) -> None:
    with pytest.raises(EscParamError) as info:
        paper_params(**override)
    msg = str(info.value)
    assert f"EscParams.{field} = {value_text}" in msg
    assert accepted in msg
    assert isinstance(info.value, ValueError)
