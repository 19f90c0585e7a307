"""Motion-shaping blocks (backend.control.motion) against the facts they promise."""

from __future__ import annotations

import math

import pytest

from backend.control.motion import (
    CursorRamp,
    EngageProfile,
    InteractionFade,
    ThetaRateLimiter,
    limit_theta,
    quintic,
    smoothstep,
)

HALF_PI = 0.5 * math.pi
STEP = math.radians(30.0) / 2000.0  # 30 °/s at 2 kHz, the tick's default


# ---------------------------------------------------------------------- rate limiter
@pytest.mark.parametrize("theta", [0.0, 0.3, -1.2, 1.5])
@pytest.mark.parametrize("sign", [1.0, -1.0])
def test_a_far_command_moves_theta_by_exactly_the_step(theta: float, sign: float) -> None:
    cmd = theta + sign * 0.5  # 0.5 rad away, well inside ±π/2 of the circle: the short way is `sign`
    th, limited = limit_theta(theta, cmd, STEP)
    want = theta + sign * STEP
    if want > HALF_PI:
        want -= math.pi
    elif want <= -HALF_PI:
        want += math.pi
    assert limited
    assert th == want


def test_a_near_command_is_reached_unlimited() -> None:
    th, limited = limit_theta(0.2, 0.2 + 0.5 * STEP, STEP)
    assert not limited and th == pytest.approx(0.2 + 0.5 * STEP, abs=1e-15)


def test_the_short_way_round_crosses_plus_half_pi_and_wraps() -> None:
    # from just below +π/2 to a command just above -π/2: the short way is up through +π/2
    theta = HALF_PI - 0.5 * STEP
    th, limited = limit_theta(theta, -HALF_PI + 0.2, STEP)
    assert limited
    assert th == (theta + STEP) - math.pi  # wrapped into (−π/2, π/2]
    assert -HALF_PI < th < -HALF_PI + STEP


def test_the_short_way_round_crosses_minus_half_pi_and_wraps() -> None:
    theta = -HALF_PI + 0.5 * STEP
    th, limited = limit_theta(theta, HALF_PI - 0.2, STEP)
    assert limited
    assert th == (theta - STEP) + math.pi
    assert HALF_PI - STEP < th <= HALF_PI


def test_theta_stays_in_the_half_open_interval() -> None:
    # exactly +π/2 is kept, exactly −π/2 is the same orientation and becomes +π/2
    assert limit_theta(HALF_PI, HALF_PI, STEP) == (HALF_PI, False)
    th, limited = limit_theta(-HALF_PI + 0.5 * STEP, -HALF_PI, STEP)
    assert not limited and -HALF_PI < th <= HALF_PI and th == pytest.approx(HALF_PI, abs=1e-15)


def test_a_command_pi_away_is_the_same_orientation() -> None:
    th, limited = limit_theta(0.3, 0.3 + math.pi, STEP)
    assert not limited and th == pytest.approx(0.3, abs=1e-15)


def test_the_limiter_block_reaches_a_far_target_in_the_predicted_number_of_steps() -> None:
    lim = ThetaRateLimiter(STEP, theta=-0.4)
    target = 0.8
    n_limited = 0
    for _ in range(100000):
        th, limited = lim.step(target)
        if not limited:
            break
        n_limited += 1
    assert th == pytest.approx(target, abs=1e-12)
    assert n_limited == math.floor((target + 0.4) / STEP + 1e-9)
    assert (lim.theta, lim.limited) == (th, False)
    lim.reset(0.1)
    assert (lim.theta, lim.limited) == (0.1, False)


@pytest.mark.parametrize("bad", [0.0, -1e-3, math.nan, math.inf])
def test_the_limiter_refuses_a_step_that_is_not_a_positive_angle(bad: float) -> None:
    with pytest.raises(ValueError, match="max_step"):
        ThetaRateLimiter(bad)


# ---------------------------------------------------------------------- profiles
@pytest.mark.parametrize("f", [smoothstep, quintic])
def test_profiles_go_from_0_to_1_through_one_half_with_zero_slope_at_both_ends(f) -> None:
    assert f(0.0) == 0.0 and f(1.0) == 1.0 and f(0.5) == 0.5
    for h in (1e-3, 1e-5):
        # slope ~ 0 at both ends: the one-sided difference quotients vanish like h (smoothstep:
        # 3h) or h² (quintic: 10h²)
        assert f(h) / h <= 3.0 * h * (1 + 1e-6)
        assert (1.0 - f(1.0 - h)) / h <= 3.0 * h * (1 + 1e-6)
    xs = [i / 1000 for i in range(1001)]
    ys = [f(x) for x in xs]
    assert all(b > a for a, b in zip(ys, ys[1:], strict=False))  # strictly increasing
    assert all(abs(f(1.0 - x) - (1.0 - f(x))) < 1e-14 for x in xs)  # point-symmetric about (½, ½)


def test_quintic_has_zero_curvature_at_both_ends_and_smoothstep_does_not() -> None:
    # the second difference (f(2h) − 2 f(h) + f(0)) / h² tends to f''(0): 0 for the quintic (it
    # shrinks like 60·h), 6 for smoothstep; the same at x = 1
    for h in (1e-2, 1e-3):
        assert abs(quintic(2 * h) - 2 * quintic(h)) / h**2 <= 200.0 * h
        assert abs(quintic(1.0) - 2 * quintic(1 - h) + quintic(1 - 2 * h)) / h**2 <= 200.0 * h
        assert (smoothstep(2 * h) - 2 * smoothstep(h)) / h**2 == pytest.approx(6.0, rel=0.05)


# ---------------------------------------------------------------------- cursor ramp
DT = 1.0 / 2000.0


def _ramp_up(ramp: CursorRamp) -> list[float]:
    out = []
    while True:
        adv = ramp.step(True)
        out.append(adv)
        if adv == DT:
            return out


def test_the_cursor_ramps_up_to_full_speed_along_smoothstep_and_down_to_rest() -> None:
    ramp = CursorRamp(DT, 1.0)
    assert ramp.stopped and ramp.step(False) == 0.0  # at rest it stays at rest
    up = _ramp_up(ramp)
    assert up[-1] == DT and ramp.x == 1.0 and not ramp.stopped
    # increasing to full speed (the step before the last may round one ulp above dt)
    assert all(b > a for a, b in zip(up[:-2], up[1:-1], strict=True))
    assert max(up) <= DT * (1.0 + 1e-15)
    assert len(up) in (2000, 2001)  # 1 s at 2 kHz (the float sum of the steps may fall short by one)
    assert up[0] == pytest.approx(DT * smoothstep(DT), rel=1e-12)
    # a smoothstep ramp of 1 s covers half a second of trajectory time
    assert sum(up) == pytest.approx(0.5, abs=2 * DT)
    assert ramp.step(True) == DT  # full speed holds
    down = []
    while not ramp.stopped:
        down.append(ramp.step(False))
    assert down[-1] == 0.0 and all(b < a for a, b in zip(down, down[1:], strict=False))
    assert sum(down) == pytest.approx(0.5, abs=2 * DT)
    assert ramp.step(False) == 0.0 and ramp.stopped


def test_a_new_ramp_up_starts_from_where_the_last_ramp_down_stopped() -> None:
    ramp = CursorRamp(DT, 1.0)
    _ramp_up(ramp)
    while not ramp.stopped:
        ramp.step(False)
    left = ramp.x
    assert 0.0 < left < ramp.rate  # the residue of the float sum, kept (see the class docstring)
    x = left + ramp.rate
    assert ramp.step(True) == DT * x * x * (3.0 - 2.0 * x)
    ramp.reset()
    assert (ramp.x, ramp.stopped) == (0.0, True)


def test_a_ramp_of_zero_seconds_starts_and_stops_at_once() -> None:
    ramp = CursorRamp(DT, 0.0)
    assert ramp.step(True) == DT
    assert ramp.step(False) == 0.0 and ramp.stopped


@pytest.mark.parametrize(("dt", "ramp_s"), [(0.0, 1.0), (DT, -1.0), (DT, math.nan), (math.inf, 1.0)])
def test_the_ramp_refuses_bad_times(dt: float, ramp_s: float) -> None:
    with pytest.raises(ValueError):
        CursorRamp(dt, ramp_s)


# ---------------------------------------------------------------------- engagement
def test_the_engagement_follows_the_quintic_over_n_cycles_then_holds_the_posture() -> None:
    n = 7
    eng = EngageProfile(n)
    assert not eng.active
    eng.start()
    fractions: list[float] = []
    while eng.active:
        fractions.append(eng.step())
    assert fractions == [quintic(k / n) for k in range(1, n)] + [1.0]
    eng.start()
    eng.step()
    eng.stop()
    assert not eng.active and eng.k == 0


@pytest.mark.parametrize("bad", [0, -3, 2.5, True])
def test_the_engagement_needs_a_whole_number_of_cycles(bad) -> None:
    with pytest.raises(ValueError, match="n must be"):
        EngageProfile(bad)


# ---------------------------------------------------------------------- interaction fade
def _fade_in(fade_s: float, rate_hz: float) -> list[float]:
    fade = InteractionFade()
    fade.set_rate(1.0 / (fade_s * rate_hz))
    values = []
    while fade.value < 1.0:
        gain = fade.step()
        assert gain == pytest.approx(smoothstep(fade.value), abs=1e-15)
        values.append(fade.value)
    assert fade.rate == 0.0 and fade.active  # holds at full force
    return values


@pytest.mark.parametrize("fade_s", [0.5, 1.0, 2.0, 0.7, 3.0])
def test_the_fade_reaches_one_in_exactly_fade_s_times_rate_cycles(fade_s: float) -> None:
    values = _fade_in(fade_s, 500.0)
    assert len(values) == round(fade_s * 500.0)
    assert all(b > a for a, b in zip(values, values[1:], strict=False))


def test_the_fade_can_take_one_cycle_more_when_the_float_sum_falls_short() -> None:
    # 750 steps of 1/750 sum to just below 1 in floating point: the fade is accumulated (as the
    # tick always did), so the 1.5 s fade at 500 Hz reaches 1 at cycle 751
    values = _fade_in(1.5, 500.0)
    assert len(values) == 751 and values[-2] < 1.0


def test_the_fade_out_goes_to_zero_and_stops() -> None:
    fade = InteractionFade()
    fade.set_rate(1.0 / 250)
    while fade.value < 1.0:
        fade.step()
    fade.set_rate(-1.0 / 500)
    n = 0
    while fade.active:
        gain = fade.step()
        n += 1
    assert fade.value == 0.0 and gain == 0.0 and fade.rate == 0.0
    assert n in (500, 501)
    fade.set_rate(0.0)
    assert not fade.active


def test_reset_drops_the_force_at_once() -> None:
    fade = InteractionFade()
    fade.set_rate(0.1)
    fade.step()
    assert fade.active and fade.value > 0.0
    fade.reset()
    assert (fade.value, fade.rate, fade.active) == (0.0, 0.0, False)
