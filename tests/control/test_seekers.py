"""Seekers on synthetic landscapes (no rig): the registry, the classic ESC unchanged, the model
seeker's convergence time against its analysis, scale-free behaviour, holds, bounds."""

from __future__ import annotations

import hashlib
import json
import math
from pathlib import Path

import numpy as np
import pytest

from backend.control.esc import EscParams, ExtremumSeeker
from backend.control.seekers import (
    Seeker,
    SeekerContext,
    SeekerParamError,
    SeekerSpec,
    build_seeker,
    register,
    seeker_names,
    validate_params,
)
from backend.control.seekers.model import ModelSeeker, predicted_time_s
from backend.control.seekers.synthetic import Landscape, run_synthetic, time_to_success
from backend.rt.trial import PAPER_ESC

DATA = Path(__file__).parent / "data" / "classic_esc_series.json"
DT = 5e-4


def _replay(step) -> tuple[np.ndarray, np.ndarray]:
    """Replay the synthetic input of the recorded series: J = 1e-3 (1 + 0.05 cos 2(θ - 0.6))
    + 1e-6 N(0, 1) (seed 7) fed back from the seeker's own θ, NaN at sample 12345."""
    rng = np.random.default_rng(7)
    theta = 0.3
    th, th_hat = [], []
    for n in range(40000):
        J = 1e-3 * (1 + 0.05 * math.cos(2 * (theta - 0.6))) + 1e-6 * rng.standard_normal()  # noqa: N806
        if n == 12345:
            J = math.nan  # noqa: N806
        theta, hat = step(J)
        th.append(theta)
        th_hat.append(hat)
    return np.asarray(th)[::10], np.asarray(th_hat)[::10]


def test_classic_is_bit_for_bit_the_recorded_series() -> None:
    """Recorded from ExtremumSeeker before the seeker registry existed; the classic seeker
    (through the registry) must reproduce it exactly."""
    rec = json.loads(DATA.read_text())

    def same(th: np.ndarray, hat: np.ndarray) -> bool:
        return (th[::10].tolist() == rec["theta_every_100"]
                and hat[::10].tolist() == rec["theta_hat_every_100"]
                and hashlib.sha256(th.astype("<f8").tobytes()).hexdigest() == rec["sha256_theta"]
                and hashlib.sha256(hat.astype("<f8").tobytes()).hexdigest() == rec["sha256_theta_hat"])

    ctx = SeekerContext(dt_s=DT, theta0_rad=0.3, t_rev_s=2.0,
                        esc={"a": 0.1, "omega": 1.0, "omega_l": 0.1, "omega_h": 0.5, "k": 1000.0, "phase": 0.2})
    s = build_seeker("classic", ctx)
    th, hat = _replay(lambda J: (s.step(J, 0.0), s.theta_hat))  # noqa: N803
    assert same(th, hat)
    e = ExtremumSeeker(EscParams(a=0.1, omega=1.0, omega_l=0.1, omega_h=0.5, k=1000.0, dt=DT,
                                 theta0=0.3, phase=0.2))
    th2, hat2 = _replay(lambda J: (e.step(J), e.theta_hat))  # noqa: N803
    assert same(th2, hat2)
    assert not same(th2 + 1e-15, hat2)


def test_registry_names_and_errors() -> None:
    assert {"classic", "model"} <= set(seeker_names())
    with pytest.raises(SeekerParamError) as ei:
        validate_params("newton-magic", {})
    assert ei.value.field == "seeker" and "classic" in str(ei.value)
    with pytest.raises(SeekerParamError) as ei:
        validate_params("model", {"probe_max_deg": 90})
    assert ei.value.field == "seeker_params.probe_max_deg" and "[1, 45]" in str(ei.value)
    with pytest.raises(SeekerParamError) as ei:
        validate_params("model", {"horizon": 10})
    assert ei.value.field == "seeker_params.horizon"
    with pytest.raises(SeekerParamError) as ei:
        validate_params("classic", {"k": 1.0})
    assert ei.value.field == "seeker_params.k"


class _Inert:
    """A seeker that never moves: θ̂ = θ0 throughout."""

    uses_filtered_j = True

    def __init__(self, ctx: SeekerContext) -> None:
        self.theta_hat = ctx.theta0_rad
        self.holding = False

    def step(self, j: float, theta_applied_rad: float) -> float:
        return self.theta_hat

    def estimate(self) -> None:
        return None


def test_a_third_seeker_is_one_registration_line() -> None:
    register(SeekerSpec("inert-test", lambda ctx, p: _Inert(ctx)))
    s = build_seeker("inert-test", SeekerContext(dt_s=DT, theta0_rad=0.2, t_rev_s=2.0))
    assert isinstance(s, Seeker)
    r = run_synthetic(s, Landscape(), duration_s=5.0, theta0_rad=0.2)
    assert np.all(r.theta_hat_rad == 0.2)


def _model(theta0: float, **params: float) -> ModelSeeker:
    s = build_seeker("model", SeekerContext(dt_s=DT, theta0_rad=theta0, t_rev_s=2.0), params)
    assert isinstance(s, ModelSeeker)
    return s


@pytest.mark.parametrize(("depth", "delta_deg"), [(0.10, 60.0), (0.10, 30.0), (0.05, 30.0)])
def test_model_convergence_time_matches_analysis(depth: float, delta_deg: float) -> None:
    land = Landscape(optimum_rad=math.radians(35.0), depth=depth)
    th0 = math.radians(35.0 - delta_deg)
    times = []
    for seed in range(6):
        r = run_synthetic(_model(th0), land, duration_s=40.0, noise=0.01, seed=seed, theta0_rad=th0)
        times.append(time_to_success(r, land))
    ok = [t for t in times if t is not None]
    assert len(ok) >= 5, times
    pred = predicted_time_s(delta_deg, depth, 0.01)
    # the analysis counts whole revolutions; the median lands within two revolutions of it
    assert abs(float(np.median(ok)) - pred) <= 4.0, (times, pred)


def test_model_is_scale_free() -> None:
    """J × 0.1 and × 10 (volts, %MVC...) give the same θ̂ trajectory to within noise."""
    th0 = math.radians(-20.0)
    runs = {}
    for scale in (1e-4, 1e-3, 1e-2):
        land = Landscape(optimum_rad=math.radians(35.0), depth=0.10, drift_per_min=0.1, scale=scale)
        runs[scale] = run_synthetic(_model(th0), land, duration_s=30.0, noise=0.01, seed=3, theta0_rad=th0)
    base = runs[1e-3].theta_hat_rad
    for scale in (1e-4, 1e-2):
        diff = np.abs(np.degrees(runs[scale].theta_hat_rad - base))
        assert float(np.max(diff)) < 0.5, (scale, float(np.max(diff)))
    # and the trajectory really went somewhere (a test that cannot fail is no test)
    assert abs(math.degrees(base[-1]) - 35.0) < 12.0


def test_model_no_kick_bounded_excursion_and_rate() -> None:
    th0 = math.radians(10.0)
    land = Landscape(optimum_rad=math.radians(10.0), depth=0.10)
    s = _model(th0)
    r = run_synthetic(s, land, duration_s=30.0, noise=0.01, seed=1, theta0_rad=th0, decimate=1)
    sweep_end = 2.0 + 180.0 / 20.0
    # no start-up kick: θ̂ holds θ0 through the warm-up and the opening sweep
    assert np.all(r.theta_hat_rad[r.t_s < sweep_end] == th0)
    # the sweep turns the ellipse once through the half-turn at 20°/s (under the 30°/s limit)
    off = np.degrees(np.mod(r.theta_rad - r.theta_hat_rad + math.pi / 2, math.pi) - math.pi / 2)
    step = np.abs(np.diff(np.unwrap(2 * r.theta_rad) / 2)) / DT
    assert float(step[r.t_s[1:] < sweep_end].max()) <= math.radians(20.0) * (1 + 1e-6)
    # afterwards the excursion is bounded by probe_max_deg and θ̂ moves at ≤ max_rate_deg_s
    late = r.t_s > sweep_end + 1.0
    assert float(np.max(np.abs(off[late]))) <= 25.0 + 1e-6
    rate = np.abs(np.diff(r.theta_hat_rad)) / DT
    assert float(rate.max()) <= math.radians(15.0) * (1 + 1e-9)
    assert s.amplitude_rad <= math.radians(25.0)


def test_model_holds_on_nan_and_resumes() -> None:
    th0 = math.radians(-20.0)
    land = Landscape(optimum_rad=math.radians(35.0), depth=0.10)
    s = _model(th0)
    r = run_synthetic(s, land, duration_s=45.0, noise=0.01, seed=2, theta0_rad=th0,
                      nan_between_s=(3.0, 20.0), decimate=1)
    hold = (r.t_s >= 3.5) & (r.t_s < 20.0)
    seg = r.theta_hat_rad[hold]
    # frozen during the hold (it may finish a slew already under way: at most one step)
    assert float(np.ptp(np.degrees(seg[int(2.0 / DT):]))) == 0.0
    assert not s.holding
    assert abs(math.degrees(r.theta_hat_rad[-1]) - 35.0) < 15.0


def test_model_tracks_level_drift_and_follows_a_moving_optimum() -> None:
    """Fatigue-like drift of J's level (+20 %/min) leaves θ* where it is (the drift term); an
    optimum that moves 10°/min is followed with a lag (measured ≈ 10°, horizon 15 revolutions)."""
    land = Landscape(optimum_rad=math.radians(30.0), depth=0.10, drift_per_min=0.2)
    r = run_synthetic(_model(math.radians(-20.0)), land, duration_s=80.0, noise=0.01, seed=4,
                      theta0_rad=math.radians(-20.0))
    late = r.t_s > 30.0
    assert float(np.max(np.abs(np.degrees(r.theta_hat_rad[late]) - 30.0))) < 10.0
    moving = Landscape(optimum_rad=0.0, depth=0.10, optimum_drift_rad_min=math.radians(10.0))
    r = run_synthetic(_model(0.0, horizon_revs=15.0), moving, duration_s=120.0, noise=0.01, seed=4)
    end = r.t_s > 100.0
    true = np.degrees(moving.optimum_drift_rad_min * r.t_s[end] / 60.0)
    err = np.degrees(r.theta_hat_rad[end]) - true
    assert float(np.median(np.abs(err))) < 15.0 and float(np.median(np.degrees(r.theta_hat_rad[end]))) > 2.0


def test_model_mostly_stays_put_on_a_flat_landscape() -> None:
    land = Landscape(depth=0.0)
    th0 = math.radians(30.0)
    travel = []
    for seed in range(4):
        r = run_synthetic(_model(th0), land, duration_s=40.0, noise=0.01, seed=seed, theta0_rad=th0)
        travel.append(float(np.max(np.abs(np.degrees(r.theta_hat_rad - th0)))))
    assert float(np.median(travel)) < 20.0, travel


def test_classic_paper_gain_barely_moves_on_relative_units() -> None:
    """The paper's k = 1000 is tuned for volts: with J ~ 1e-3 V it creeps (why a new seeker)."""
    land = Landscape(optimum_rad=math.radians(35.0), depth=0.10)
    th0 = math.radians(-20.0)
    s = build_seeker("classic", SeekerContext(dt_s=DT, theta0_rad=th0, t_rev_s=2.0, esc=PAPER_ESC))
    r = run_synthetic(s, land, duration_s=30.0, noise=0.01, seed=0, theta0_rad=th0, filtered_tau_s=0.16)
    assert time_to_success(r, land) is None
