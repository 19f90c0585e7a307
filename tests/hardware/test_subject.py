"""The simulated subject: arm kinematics and dynamics, the SubjectModel protocol, tracking on a
point-mass plant, muscles meeting the arm's torques, fatigue across trials, determinism."""

from __future__ import annotations

import math

import numpy as np
import pytest

from core.constants import MUSCLES
from hardware.sim.arm import Arm, ArmError, segment_parameters
from hardware.sim.profiles import load_profile, with_overrides
from hardware.sim.subject import SimSubject, SubjectError, load_subject

CENTER = np.array([0.73, 0.0, 0.0])
GEOM = segment_parameters(1.804, 93.2)


def make_arm(left: bool = False) -> Arm:
    s = Arm.place_shoulder(CENTER, GEOM, 0.75, 0.15, 0.0, left)
    return Arm(GEOM, s, left=left, swivel_rad=math.radians(20.0))


# --- arm -----------------------------------------------------------------------------------
def test_anthropometric_segments() -> None:
    assert GEOM.upper_arm_m == pytest.approx(0.186 * 1.804)
    assert GEOM.forearm_m == pytest.approx(0.146 * 1.804)
    assert GEOM.total_kg == pytest.approx((0.028 + 0.016 + 0.006) * 93.2)


def test_placement_puts_the_hand_at_three_quarter_reach() -> None:
    arm = make_arm()
    d = np.linalg.norm(CENTER - arm.shoulder_w)
    assert d == pytest.approx(0.75 * GEOM.full_reach_m)
    assert arm.shoulder_w[2] - CENTER[2] == pytest.approx(0.15)
    assert arm.shoulder_w[0] > CENTER[0]  # the subject stands at +x


@pytest.mark.parametrize("left", [False, True])
def test_ik_fk_roundtrip_and_swivel(left: bool) -> None:
    arm = make_arm(left)
    rng = np.random.default_rng(0)
    for _ in range(50):
        p = CENTER + np.array(
            [rng.uniform(-0.03, 0.03), rng.uniform(-0.18, 0.18), rng.uniform(-0.18, 0.18)]
        )
        q = arm.ik(p)
        np.testing.assert_allclose(arm.fk(q), p, atol=1e-12)
        # Swivel rule: the elbow sits 20° out from its lowest position about the shoulder-hand line.
        e = arm.elbow_w(q)
        n = (p - arm.shoulder_w) / np.linalg.norm(p - arm.shoulder_w)
        down = np.array([0.0, 0.0, -1.0]) - np.dot([0.0, 0.0, -1.0], n) * n
        down /= np.linalg.norm(down)
        radial = (e - arm.shoulder_w) - np.dot(e - arm.shoulder_w, n) * n
        radial /= np.linalg.norm(radial)
        assert math.degrees(math.acos(np.clip(radial @ down, -1, 1))) == pytest.approx(
            20.0, abs=1e-6
        )
        outward = 1.0 if not left else -1.0
        assert (radial[1] - down[1]) * outward > 0  # out = away from the body
    with pytest.raises(ArmError, match="reachable"):
        arm.ik(arm.shoulder_w + np.array([-0.9, 0.0, 0.0]))


def test_jacobian_matches_finite_differences() -> None:
    arm = make_arm()
    q = arm.ik(CENTER + np.array([0.0, 0.05, 0.03]))
    jac = arm.grip_jacobian_w(q)
    for j in range(4):
        dq = np.zeros(4)
        dq[j] = 1e-6
        np.testing.assert_allclose(jac[:, j], (arm.fk(q + dq) - arm.fk(q - dq)) / 2e-6, atol=1e-7)


def test_gravity_torque_is_weight_times_lever_and_hand_force_adds_jt_f() -> None:
    arm = make_arm()
    q = arm.ik(CENTER)
    g = arm.gravity_torque(q)

    # Virtual work: τ_g = ∂V/∂q with V the potential energy of the three segments.
    def potential(qq: np.ndarray) -> float:
        import pinocchio as pin

        return float(pin.computePotentialEnergy(arm.pin_model, arm.pin_data, qq))

    for j in range(4):
        dq = np.zeros(4)
        dq[j] = 1e-6
        assert g[j] == pytest.approx((potential(q + dq) - potential(q - dq)) / 2e-6, abs=1e-5)
    f = np.array([0.0, 3.0, -10.0])
    tau = arm.joint_torques(q, np.zeros(4), np.zeros(4), f)
    np.testing.assert_allclose(tau, g + arm.grip_jacobian_w(q).T @ f, atol=1e-9)
    assert g[0] > 5.0  # holding the arm forward needs a flexion torque


# --- protocol and behaviour ----------------------------------------------------------------------
class PointMassPlant:
    """Stand-in for the robot: a point mass moving in the display plane (x fixed), light viscous
    drag. ``m_kg`` ~ the WAM's apparent mass at the hand."""

    def __init__(self, m_kg: float = 1.5, b_ns_m: float = 1.0) -> None:
        self.m, self.b = m_kg, b_ns_m
        self.p = CENTER.copy()
        self.v = np.zeros(3)

    def step(self, f: np.ndarray, dt: float) -> None:
        a = (f - self.b * self.v) / self.m
        a[0] = 0.0
        self.v = self.v + a * dt
        self.p = self.p + self.v * dt


def run_ellipse(
    subject: SimSubject,
    theta: float,
    seconds: float,
    dt: float = 0.002,
    emg: bool = False,
    seed: int = 0,
):
    plant = PointMassPlant()
    subject.reset(plant.p, seed)
    a, b, w = 0.15, 0.06, math.pi
    c, s = math.cos(theta), math.sin(theta)
    errs, acts, forces, emgs = [], [], [], []
    n = int(round(seconds / dt))
    for k in range(n):
        t = (k + 1) * dt
        u0, v0 = a * math.cos(w * t), b * math.sin(w * t)
        p_des = np.array([c * u0 - s * v0, s * u0 + c * v0])
        subject.see(t, p_des, theta)
        f = subject.step(t, dt, plant.p, plant.v)
        plant.step(f, dt)
        forces.append(f)
        if emg:
            emgs.append(subject.emg(4))
        if t > 2.0:
            d = plant.p - CENTER
            errs.append(math.hypot(d[1] - p_des[0], d[2] - p_des[1]))
            acts.append(subject.activations)
    rms = math.sqrt(float(np.mean(np.square(errs)))) if errs else float("nan")
    return rms, np.array(acts), np.array(forces), (np.concatenate(emgs) if emg else None)


@pytest.fixture(scope="module")
def subject() -> SimSubject:
    return load_subject("default", ellipse_center_w=CENTER)


def test_protocol_surface(subject: SimSubject) -> None:
    assert subject.muscle_names[:4] == MUSCLES
    subject.reset(CENTER, 0)
    subject.see(0.002, np.array([0.15, 0.0]), 0.0)
    f = subject.step(0.002, 0.002, CENTER, np.zeros(3))
    assert f.shape == (3,) and np.isfinite(f).all()
    x = subject.emg(4)
    assert x.shape == (4, 4)
    assert subject.activations.shape == (4,)
    st = subject.fatigue_state()
    assert st["enabled"] is True and len(st["M_F"]) == len(subject.muscle_names)
    with pytest.raises(SubjectError):
        subject.reset(np.array([np.nan, 0.0, 0.0]), 0)


def test_tracking_error_on_point_mass_is_human_like(subject: SimSubject) -> None:
    subject.set_fatigue_enabled(False)
    for theta in (0.0, math.radians(40.0), math.radians(-60.0)):
        rms, _, forces, _ = run_ellipse(subject, theta, 6.0)
        assert 0.015 <= rms <= 0.05, f"θ={math.degrees(theta):.0f}°: {100 * rms:.2f} cm"
        assert np.all(forces[:, 0] == 0.0)  # no push into the robot's held direction
    subject.set_fatigue_enabled(True)


def test_muscles_meet_the_arm_torques(subject: SimSubject) -> None:
    subject.set_fatigue_enabled(False)
    run_ellipse(subject, 0.5, 3.0)
    q = subject.joint_angles_rad
    r = subject.muscle_geometry.moment_arms(
        q, subject.arm.humerus_rotation_t(q), subject.arm.joint_axes_t(q)
    )
    cap = subject._fmax * np.array(subject.fatigue_state()["residual_capacity"])
    # Activation dynamics lag the solution by ~10-40 ms: compare the solver's targets instead.
    res = subject._opt.solve(r * cap, subject.joint_torques_nm)
    np.testing.assert_allclose(r @ (res.activations * cap), subject.joint_torques_nm, atol=2e-3)
    # Holding the arm forward: the anterior deltoid carries most of the flexion load.
    a = subject.activations
    assert a[1] == max(a) and 0.05 < a[1] < 0.4
    subject.set_fatigue_enabled(True)


def test_determinism_and_seed_dependence() -> None:
    s1 = load_subject("default", seed=5, ellipse_center_w=CENTER)
    s2 = load_subject("default", seed=5, ellipse_center_w=CENTER)
    r1 = run_ellipse(s1, 0.3, 2.5, emg=True, seed=5)
    r2 = run_ellipse(s2, 0.3, 2.5, emg=True, seed=5)
    np.testing.assert_array_equal(r1[2], r2[2])
    np.testing.assert_array_equal(r1[3], r2[3])
    r3 = run_ellipse(s1, 0.3, 2.5, emg=True, seed=6)
    assert not np.allclose(r3[2], r1[2])  # other motor noise
    assert not np.allclose(r3[3], r1[3])  # other EMG noise
    # The seed of reset() decides, not the constructor's.
    s4 = load_subject("default", seed=99, ellipse_center_w=CENTER)
    np.testing.assert_array_equal(run_ellipse(s4, 0.3, 2.5, emg=True, seed=5)[3], r1[3])


def test_emg_amplitude_follows_activation(subject: SimSubject) -> None:
    subject.set_fatigue_enabled(False)
    _, acts, _, x = run_ellipse(subject, 0.0, 10.0, emg=True)
    # Both over t > 2 s (the activations are recorded after the first revolution).
    rms = np.sqrt(np.mean(x[4 * 1000 :] ** 2, axis=0))
    gains = np.array(subject.profile.emg.gains_v)
    expected = gains * np.sqrt(np.mean(acts**2, axis=0))
    np.testing.assert_allclose(rms, np.sqrt(expected**2 + 3e-6**2), rtol=0.08)
    subject.set_fatigue_enabled(True)


def test_fatigue_raises_drive_for_the_same_force_and_persists_across_trials() -> None:
    prof = with_overrides(load_profile("default"), fatigue={"fatigue_rate_per_s": 0.04})
    s = SimSubject(prof, ellipse_center_w=CENTER)
    s.clear_fatigue()
    _, a1, _, _ = run_ellipse(s, 0.0, 20.0)
    mf = np.array(s.fatigue_state()["M_F"])
    assert mf[1] > 0.05  # the anterior deltoid fatigues
    # Same task, same forces (same seed), but more of the remaining capacity is needed.
    _, a2, _, _ = run_ellipse(s, 0.0, 20.0)
    assert a2[:, 1].mean() > a1[:, 1].mean() * 1.03
    # Frozen fatigue: no change over another trial.
    s.set_fatigue_enabled(False)
    before = s.fatigue_state()["M_F"]
    run_ellipse(s, 0.0, 5.0)
    assert s.fatigue_state()["M_F"] == before
    s.set_fatigue_enabled(True)
    # Rest recovers at rate R.
    mf_before = np.array(s.fatigue_state()["M_F"])
    s.rest(300.0)
    np.testing.assert_allclose(
        s.fatigue_state()["M_F"], mf_before * math.exp(-0.00076 * 300.0), rtol=1e-9
    )


def test_left_handed_subject_mirrors_the_right() -> None:
    right = load_subject("default", ellipse_center_w=CENTER)
    left = SimSubject(
        with_overrides(load_profile("default"), anthropometrics={"handedness": "left"}),
        ellipse_center_w=CENTER,
    )
    assert left.arm.shoulder_w[1] == pytest.approx(-right.arm.shoulder_w[1])
    p = CENTER + np.array([0.0, 0.1, 0.05])
    q_r = right.arm.ik(p)
    q_l = left.arm.ik(p * np.array([1.0, -1.0, 1.0]))
    np.testing.assert_allclose(q_l, q_r, atol=1e-12)
    # A target to the subject's left for the left arm is the mirror of one to the right.
    f = np.array([0.0, 4.0, -2.0])
    tau_r = right.arm.joint_torques(q_r, np.zeros(4), np.zeros(4), f)
    tau_l = left.arm.joint_torques(q_l, np.zeros(4), np.zeros(4), f * np.array([1.0, -1.0, 1.0]))
    np.testing.assert_allclose(tau_l, tau_r, atol=1e-9)


# --- what the subject saw ---------------------------------------------------------------------
def _cursor(t: float) -> np.ndarray:
    return np.array([0.15 * math.cos(math.pi * t), 0.06 * math.sin(math.pi * t)])


def _first_force(views: list[tuple[float, np.ndarray]], t_step: float) -> np.ndarray:
    s = load_subject("default", seed=3, ellipse_center_w=CENTER)
    s.reset(CENTER, 3)
    for t, p in views:
        s.see(t, p, 0.0)
    return s.step(t_step, 0.002, CENTER + np.array([0.0, 0.01, 0.0]), np.zeros(3))


def test_only_the_recent_views_matter_however_long_the_history() -> None:
    # The subject's response depends on the views of the last delay + 80 ms only (0.2 s here):
    # 12 s of views at the robot rate (more than the subject keeps) or just the last second give
    # the same force, bit for bit.
    dt = 0.002
    all_views = [(k * dt, _cursor(k * dt)) for k in range(1, 6001)]
    t_end = all_views[-1][0]
    f_long = _first_force(all_views, t_end)
    f_short = _first_force([v for v in all_views if v[0] > t_end - 1.0], t_end)
    np.testing.assert_array_equal(f_long, f_short)
    assert np.linalg.norm(f_long) > 1.0  # the subject does push towards the moving cursor


def test_time_going_back_starts_a_new_stream_and_a_repeated_instant_replaces() -> None:
    dt = 0.002
    old = [(k * dt, _cursor(k * dt + 0.7)) for k in range(1, 1500)]
    new = [(k * dt, _cursor(k * dt)) for k in range(1, 500)]
    t_end = new[-1][0]
    np.testing.assert_array_equal(_first_force(old + new, t_end), _first_force(new, t_end))
    doubled = []
    for t, p in new:
        doubled += [(t, p + 0.05), (t, p)]  # the display shows twice at one instant: last wins
    np.testing.assert_array_equal(_first_force(doubled, t_end), _first_force(new, t_end))


def test_no_memory_growth_over_a_long_trial() -> None:
    import tracemalloc

    subject = load_subject("default", ellipse_center_w=CENTER)
    plant = PointMassPlant()
    subject.reset(plant.p, 0)
    dt = 0.002

    def run(k0: int, n: int) -> None:
        for k in range(k0, k0 + n):
            t = (k + 1) * dt
            subject.see(t, _cursor(t), 0.0)
            plant.step(subject.step(t, dt, plant.p, plant.v), dt)
            subject.emg(4)

    tracemalloc.start()  # before the warm-up, so that what it frees later is counted too
    try:
        run(0, 5000)  # 10 s: every buffer at its working size
        before = tracemalloc.get_traced_memory()[0]
        run(5000, 5000)
        grown = tracemalloc.get_traced_memory()[0] - before
    finally:
        tracemalloc.stop()
    # 10 more seconds at the robot rate: nothing accumulates (a noise block in flight at most).
    assert grown < 64 * 1024, f"{grown / 1024:.0f} kB"


# --- isometric maximal effort (MVC capture) ---------------------------------------------------
BICEPS = MUSCLES.index("biceps_brachii")
BICEPS_HEADS = ("biceps_brachii", "biceps_brachii_short")
EMG_FS = 2000.0


class EffortRun:
    """Drives a subject holding the handle of a :class:`PointMassPlant` at 500 Hz with 4 EMG
    samples per tick, recording per tick the time, channel activations, hand position and force,
    and the EMG."""

    def __init__(self, subject: SimSubject, seed: int = 0, target=None) -> None:
        self.s = subject
        self.plant = PointMassPlant()
        subject.reset(self.plant.p, seed)
        self.target = target if target is not None else (lambda t: np.zeros(2))
        self.k = 0
        self.t: list[float] = []
        self.act: list[np.ndarray] = []
        self.p: list[np.ndarray] = []
        self.f: list[np.ndarray] = []
        self.x: list[np.ndarray] = []

    def run(self, seconds: float) -> None:
        dt = 0.002
        for _ in range(int(round(seconds / dt))):
            self.k += 1
            t = self.k * dt
            self.s.see(t, self.target(t), 0.0)
            f = self.s.step(t, dt, self.plant.p, self.plant.v)
            self.plant.step(f, dt)
            self.t.append(t)
            self.act.append(self.s.activations)
            self.p.append(self.plant.p.copy())
            self.f.append(f)
            self.x.append(self.s.emg(4))

    @property
    def now(self) -> float:
        return self.k * 0.002

    def arrays(self):
        return (np.array(self.t), np.array(self.act), np.array(self.p), np.array(self.f),
                np.concatenate(self.x))


def envelope(x: np.ndarray) -> np.ndarray:
    """The backend's EMG chain (band-pass, rectify, 50 Hz low-pass) on raw EMG (n, 4), volts."""
    import warnings

    from backend.control.emg import EmgChain

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # the default 950 Hz edge near Nyquist at 2 kHz
        return EmgChain().process(x)


@pytest.fixture(scope="module")
def biceps_mvc():
    """1 s relaxed holding, a 3 s biceps MVC (level 1), 1 s after release; fatigue on, fresh."""
    s = load_subject("default", seed=4, ellipse_center_w=CENTER)
    s.clear_fatigue()
    r = EffortRun(s, seed=4)
    r.run(1.0)
    t_on = r.now
    s.set_effort_override("biceps_brachii", 1.0)
    assert s.effort_override == ("biceps_brachii", 1.0)
    r.run(3.0)
    t_off = r.now
    s.set_effort_override(None, 0.0)
    assert s.effort_override is None
    r.run(1.0)
    return (s, t_on, t_off, *r.arrays())


def test_biceps_mvc_envelope_rises_to_a_plateau_far_above_rest(biceps_mvc) -> None:
    s, t_on, t_off, t, act, _, _, x = biceps_mvc
    env = envelope(x)
    te = np.arange(1, len(x) + 1) / EMG_FS
    rest = env[(te > 0.5) & (te < t_on), BICEPS].mean()
    plateau = env[(te > t_on + 0.5) & (te < t_off), BICEPS].mean()
    assert plateau >= 5.0 * rest, f"rest {1e6 * rest:.1f} µV, plateau {1e6 * plateau:.1f} µV"
    # Full activation with the 1 mV RMS electrode gain: the rectified mean of a zero-mean
    # Gaussian is sqrt(2/π)·RMS = 0.80 mV, less the band-pass's loss of a few per cent.
    gain = s.profile.emg.gains_v[BICEPS]
    assert 0.70 * gain < plateau < math.sqrt(2.0 / math.pi) * gain * 1.02
    # The activation itself: both heads fully driven, the channel at 1.
    assert act[(t > t_on + 0.2) & (t < t_off), BICEPS] == pytest.approx(1.0, abs=1e-6)
    # After release: back to the holding level within 0.5 s (10 deactivation time constants).
    a_rest = act[(t > 0.5) & (t < t_on), BICEPS].mean()
    assert act[t > t_off + 0.5, BICEPS].mean() == pytest.approx(a_rest, rel=0.1)


def _time_constant_s(t: np.ndarray, a: np.ndarray, a_inf: float) -> float:
    """First-order time constant from a log-linear fit of |a − a_inf| (a decays towards a_inf)."""
    d = np.abs(a - a_inf)
    keep = d > 1e-3 * d.max()
    slope = np.polyfit(t[keep], np.log(d[keep]), 1)[0]
    return -1.0 / slope


def test_biceps_mvc_follows_activation_and_deactivation_time_constants(biceps_mvc) -> None:
    s, t_on, t_off, t, act, _, _, _ = biceps_mvc
    a = act[:, BICEPS]
    # Onset: a(t) → 1 with τ_act (sampled at the muscle updates, where the activation changes).
    win = (t > t_on) & (t < t_on + 0.06)
    upd = np.r_[False, np.diff(a) != 0.0] & win
    tau_act = _time_constant_s(t[upd], a[upd], 1.0)
    assert tau_act == pytest.approx(s.profile.muscle.activation_tau_s, rel=0.1)
    # Release: back to the holding activation with τ_deact.
    a_hold = a[t > t_off + 0.6].mean()
    win = (t > t_off) & (t < t_off + 0.15)
    upd = np.r_[False, np.diff(a) != 0.0] & win
    tau_deact = _time_constant_s(t[upd], a[upd], a_hold)
    assert tau_deact == pytest.approx(s.profile.muscle.deactivation_tau_s, rel=0.1)


def test_mvc_emg_envelope_reaches_63_percent_within_the_activation_delay() -> None:
    # Ten onsets and releases, averaged: the envelope of one is too noisy to time.
    s = load_subject("default", seed=1, ellipse_center_w=CENTER)
    s.set_fatigue_enabled(False)
    r = EffortRun(s, seed=1)
    ons, offs = [], []
    for rep in range(10):
        r.run(0.4 + 0.002 * rep)  # onsets at every phase of the 8 ms muscle update
        ons.append(r.k)
        s.set_effort_override("biceps_brachii", 1.0)
        r.run(0.4)
        offs.append(r.k)
        s.set_effort_override(None)
    r.run(0.4)
    env = envelope(np.concatenate(r.x))[:, BICEPS]
    lag = np.arange(-100, 700) / EMG_FS  # -50 ms .. +350 ms around each onset / release

    def averaged(ticks: list[int]) -> np.ndarray:
        seg = np.mean([env[4 * k - 100 : 4 * k + 700] for k in ticks], axis=0)
        return np.convolve(seg, np.ones(9) / 9.0, mode="same")  # ±2 ms

    inner = (lag > -0.04) & (lag < 0.34)
    up = averaged(ons)
    lo, hi = up[inner & (lag < 0.0)].mean(), up[inner & (lag > 0.15)].mean()
    assert hi > 10.0 * lo
    t63 = lag[np.argmax((lag > 0.0) & (up >= lo + 0.632 * (hi - lo)))]
    # update latency (0-8 ms) + τ_act 12 ms + EMG one update behind (8 ms) + chain low-pass
    assert 0.015 <= t63 <= 0.040, f"{1000 * t63:.1f} ms"
    down = averaged(offs)
    hi, lo = down[inner & (lag < 0.0)].mean(), down[inner & (lag > 0.3)].mean()
    t37 = lag[np.argmax((lag > 0.0) & (down <= hi - 0.632 * (hi - lo)))]
    # the same delays around τ_deact 45 ms
    assert 0.045 <= t37 <= 0.080, f"{1000 * t37:.1f} ms"


def test_half_effort_gives_half_the_activation_and_envelope() -> None:
    s = load_subject("default", seed=2, ellipse_center_w=CENTER)
    s.set_fatigue_enabled(False)
    r = EffortRun(s, seed=2)
    r.run(0.5)
    levels = (1.0, 0.5)
    marks = []
    for lv in levels:
        s.set_effort_override("biceps_brachii", lv)
        t0 = r.now
        r.run(1.5)
        marks.append((t0 + 0.3, r.now))
    s.set_effort_override(None)
    t, act, _, _, x = r.arrays()
    env = envelope(x)[:, BICEPS]
    te = np.arange(1, len(x) + 1) / EMG_FS
    a = [act[(t > a0) & (t < a1), BICEPS].mean() for a0, a1 in marks]
    e = [env[(te > a0) & (te < a1)].mean() for a0, a1 in marks]
    assert a[1] == pytest.approx(0.5 * a[0], rel=0.02)
    assert e[1] / e[0] == pytest.approx(0.5, abs=0.05)


def test_sustained_mvc_fatigues_the_biceps_and_a_second_mvc_is_weaker() -> None:
    from scipy.signal import welch

    from hardware.sim.muscles import MUSCLE_TABLE

    s = load_subject("default", seed=6, ellipse_center_w=CENTER)
    s.clear_fatigue()
    names = s.muscle_names
    heads = [names.index(m) for m in BICEPS_HEADS]
    fmax = np.array([MUSCLE_TABLE[i].fmax_n for i in heads]) * s.profile.strength_scale

    def biceps_force_n() -> float:
        rc = np.array(s.fatigue_state()["residual_capacity"])[heads]
        return float(np.sum(s.muscle_activations[heads] * rc * fmax))

    def mvc(seconds: float) -> tuple[float, np.ndarray]:
        """A trial with the same seed: 0.5 s holding, an MVC; the force 0.5 s into it and the
        biceps EMG from then on."""
        r = EffortRun(s, seed=6)
        r.run(0.5)
        s.set_effort_override("biceps_brachii", 1.0)
        r.run(0.5)
        force = biceps_force_n()
        i0 = len(r.x)
        r.run(seconds - 0.5)
        s.set_effort_override(None)
        return force, np.concatenate(r.x[i0:])[:, BICEPS]

    force_1, _ = mvc(20.0)
    mf = np.array(s.fatigue_state()["M_F"])[heads]
    # Xia & Frey-Law at full effort (every resting unit recruited, M_A ≈ 1 − M_F):
    # dM_F/dt = F(1 − M_F) − R·M_F  →  M_F(T) = F/(F + R)·(1 − exp(−(F + R)T)), T = 20 s.
    f_r, r_r = s.profile.fatigue.fatigue_rate_per_s, s.profile.fatigue.recovery_rate_per_s
    expected = f_r / (f_r + r_r) * (1.0 - math.exp(-(f_r + r_r) * 20.0))
    np.testing.assert_allclose(mf, expected, rtol=0.05)
    # A second MVC right after (fatigue frozen from here, so that the comparison is at one
    # fatigue state), then the same MVC fresh, both with the same seed (the same noise draws).
    s.set_fatigue_enabled(False)
    force_2, x_tired = mvc(4.0)
    s.clear_fatigue()
    force_fresh, x_fresh = mvc(4.0)
    s.set_fatigue_enabled(True)
    assert force_fresh == pytest.approx(force_1, rel=0.01)  # 0.5 s into the first: barely tired
    # Force capacity: the fatigued MVC gives less, by the residual capacity 1 − M_F.
    assert force_2 <= force_1
    assert force_2 / force_fresh == pytest.approx(1.0 - expected, rel=0.05)
    # EMG at the same (full) drive, in this model: the amplitude follows the drive (the fraction
    # of the current capacity in use), so it does not change; the spectrum is compressed by
    # 1 − 0.35·M_F (a lower median frequency, De Luca 1984).
    gain = s.profile.emg.gains_v[BICEPS]
    rms_fresh = float(np.sqrt(np.mean(x_fresh**2)))
    rms_tired = float(np.sqrt(np.mean(x_tired**2)))
    assert rms_fresh == pytest.approx(gain, rel=0.05)
    assert rms_tired / rms_fresh == pytest.approx(1.0, abs=0.02)

    def median_hz(seg: np.ndarray) -> float:
        f, p = welch(seg, EMG_FS, nperseg=512)
        c = np.cumsum(p)
        return float(np.interp(c[-1] / 2.0, c, f))  # between the 3.9 Hz bins

    ratio = median_hz(x_tired) / median_hz(x_fresh)
    assert ratio == pytest.approx(1.0 - s.profile.emg.fatigue_mdf_drop * float(np.mean(mf)), abs=0.01)
    assert ratio < 0.97


def test_effort_is_isometric_the_hand_holds_and_release_blends_back_to_tracking() -> None:
    s = load_subject("default", seed=3, ellipse_center_w=CENTER)
    s.set_fatigue_enabled(False)
    # The cursor sits at the centre, then runs the ellipse during the effort and after it.
    r = EffortRun(s, seed=3, target=lambda t: np.zeros(2) if t < 1.0 else _cursor(t - 1.0))
    r.run(0.9)
    s.set_effort_override("anterior_deltoid", 1.0)
    r.run(2.0)  # the cursor moves 0.15 m away and back: the subject does not follow it
    k_rel = r.k
    s.set_effort_override(None)
    r.run(3.0)
    t, act, p, f, _ = r.arrays()
    during = (t > 0.9) & (t <= 2.9)
    drift = np.linalg.norm(p[during] - p[during][0], axis=1)
    assert drift.max() < 0.01  # m: held (the tracking law would push it ~0.15 m)
    assert np.linalg.norm(f[during][:, 1:], axis=1).max() < 5.0  # N: a holding force only
    # The effort reaches the anterior deltoid fully and its synergist the lateral deltoid at
    # 10-20 % (co-activation); the biceps, no synergist of shoulder flexion, stays at holding.
    a_eff = act[(t > 1.5) & (t <= 2.9)].mean(axis=0)
    a_hold = act[(t > 0.5) & (t <= 0.9)].mean(axis=0)
    assert a_eff[1] == pytest.approx(1.0, abs=1e-6)
    assert 0.10 <= a_eff[0] <= 0.20
    assert a_eff[2] == pytest.approx(a_hold[2], rel=0.2)
    # Release: the force blends into tracking (no jump), then the subject tracks again.
    after = slice(k_rel, k_rel + 150)
    assert np.abs(np.diff(f[after][:, 1:], axis=0)).max() < 3.0  # N per 2 ms tick
    late = t > k_rel * 0.002 + 1.0
    err = [np.linalg.norm((pp - CENTER)[1:] - _cursor(tt - 1.0)) for pp, tt in zip(p[late], t[late], strict=True)]
    assert math.sqrt(np.mean(np.square(err))) < 0.05


def test_effort_override_keeps_determinism_and_chunked_emg() -> None:
    def run(seed: int, split: bool) -> tuple[np.ndarray, np.ndarray]:
        s = load_subject("default", seed=seed, ellipse_center_w=CENTER)
        s.reset(CENTER, seed)
        xs, fs = [], []
        for k in range(1, 801):
            t = k * 0.002
            if k == 201:
                s.set_effort_override("pectoralis_major", 0.8)
            if k == 503:
                s.set_effort_override(None)
            s.see(t, _cursor(t), 0.0)
            fs.append(s.step(t, 0.002, CENTER, np.zeros(3)))
            xs += [s.emg(2), s.emg(2)] if split else [s.emg(4)]
        return np.concatenate(xs), np.array(fs)

    x1, f1 = run(8, False)
    x2, f2 = run(8, False)
    np.testing.assert_array_equal(x1, x2)
    np.testing.assert_array_equal(f1, f2)
    x3, _ = run(8, True)  # the same samples, whatever the call sizes (to rounding)
    np.testing.assert_allclose(x3, x1, rtol=0, atol=1e-12)
    x4, _ = run(9, False)
    assert not np.allclose(x4, x1)


def test_effort_override_rejects_bad_input_and_reset_ends_it() -> None:
    s = load_subject("default", ellipse_center_w=CENTER)
    with pytest.raises(ValueError, match="muscle must be one of lateral_deltoid, anterior_deltoid, "
                       "biceps_brachii, pectoralis_major") as exc:
        s.set_effort_override("triceps", 1.0)
    assert "triceps" in str(exc.value)
    with pytest.raises(ValueError, match="muscle must be one of"):
        s.set_effort_override(["biceps_brachii"], 1.0)  # type: ignore[arg-type]
    for bad in (1.5, -0.1, float("nan"), True, "1"):
        with pytest.raises(ValueError, match="level"):
            s.set_effort_override("biceps_brachii", bad)  # type: ignore[arg-type]
    assert s.effort_override is None
    s.set_effort_override(None, 0.0)  # releasing without an effort is harmless
    s.set_effort_override("lateral_deltoid", 0.7)
    assert s.effort_override == ("lateral_deltoid", 0.7)
    s.reset(CENTER, 0)
    assert s.effort_override is None


# --- a kink in the seen path (docs/cohort.md, "The joint-3 abort") -------------------------------
def _kinked_run(subject: SimSubject, seconds: float = 3.2, dt: float = 0.002):
    """The ``resist`` ellipse (0.20 × 0.06 m, 2 s) as the tick shows it for θ0 = −80°: turned from
    0 at the rate limit (30°/s) until the seeker takes over at 2.4 s, then turning back at 20°/s
    (a kink of 50°/s in the rotation, ~0.17 m/s in the dot's velocity). Returns the hand forces,
    the intended speeds and the dot's true peak speed up to each step."""
    plant = PointMassPlant()
    subject.reset(plant.p, 0)
    a, b, w = 0.20, 0.06, math.pi
    forces, intended, peak = [], [], []
    seen_peak, prev = 0.0, None
    for k in range(int(round(seconds / dt))):
        t = (k + 1) * dt
        th = math.radians(-30.0 * t if t <= 2.4 else -72.0 + 20.0 * (t - 2.4))
        u0, v0 = a * math.cos(w * t), b * math.sin(w * t)
        p = np.array([math.cos(th) * u0 - math.sin(th) * v0, math.sin(th) * u0 + math.cos(th) * v0])
        if prev is not None:
            seen_peak = max(seen_peak, float(np.linalg.norm(p - prev)) / dt)
        prev = p
        subject.see(t, p, th)
        f = subject.step(t, dt, plant.p, plant.v)
        _, _, su, sv, _, _ = subject._intended(t)  # what it aims at this period (same t: no new state)
        plant.step(f, dt)
        forces.append(float(np.linalg.norm(f)))
        intended.append(math.hypot(su, sv))
        peak.append(seen_peak)
    return np.array(forces), np.array(intended), np.array(peak)


def test_a_kink_in_the_seen_path_does_not_make_the_subject_throw_the_handle() -> None:
    subject = load_subject("default", ellipse_center_w=CENTER)
    subject.set_fatigue_enabled(False)
    forces, intended, peak = _kinked_run(subject)
    after = slice(int(2.4 / 0.002), None)  # from the kink on
    # It never intends to move faster than 1.25 × the fastest it has seen the dot move, + 0.1 m/s
    # (the dot itself peaks at ~0.65 m/s; the bare cubic extrapolation asks for ~1.0 m/s on this
    # 1.5-kg stand-in plant, ~1.4 m/s on the WAM with cohort_0002).
    assert np.all(intended <= 1.25 * peak + 0.1 + 1e-9)
    # and the hand's force over the reversal stays of the order of tracking forces (~20 N; the
    # unguarded extrapolation pushes ~40 N on this plant, 95 N on the WAM)
    assert forces[after].max() < 30.0
    assert subject.intent_capped > 0
    # before the kink, smooth tracking is untouched by the caps once the dot is in motion
    assert forces[int(1.0 / 0.002):int(2.4 / 0.002)].max() < 25.0
