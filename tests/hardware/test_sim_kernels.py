"""The compiled WAM integrator (hardware/sim/_kernels.py) against Pinocchio and the reference path."""

from __future__ import annotations

import numpy as np
import pinocchio as pin
import pytest

from core import jit
from hardware.wam.model import NOMINAL_Q, WamModel

pytest.importorskip("numba")

from hardware.sim import _kernels as kn  # noqa: E402
from hardware.sim.wam import SimWam, WamSimState  # noqa: E402


@pytest.mark.parametrize("armature", [True, False])
def test_forward_dynamics_matches_pinocchio_aba(armature: bool) -> None:
    model = WamModel(armature=armature)
    par = kn.chain_params(model.pin_model)
    ws = kn.workspace(4)
    rng = np.random.default_rng(4)
    out = np.empty(4)
    for _ in range(300):
        q, v, tau = rng.uniform(-2.5, 2.5, 4), rng.uniform(-4, 4, 4), rng.uniform(-25, 25, 4)
        want = pin.aba(model.pin_model, model.pin_data, q, v, tau)
        kn.forward_dynamics(par, q, v, tau, out, *ws)
        np.testing.assert_allclose(out, want, rtol=0, atol=1e-12 * np.abs(want).max())


@pytest.mark.parametrize("armature", [True, False])
def test_articulated_dynamics_matches_pinocchio_aba(armature: bool) -> None:
    """The articulated-body kernel the RK4 step runs: pinocchio.aba to rounding (measured
    ~3e-15 relative), and the RNEA + Cholesky kernel likewise."""
    model = WamModel(armature=armature)
    par = kn.chain_params(model.pin_model)
    ws = kn.aba_workspace(4)
    rng = np.random.default_rng(14)
    out, out2 = np.empty(4), np.empty(4)
    for _ in range(300):
        q, v, tau = rng.uniform(-2.5, 2.5, 4), rng.uniform(-4, 4, 4), rng.uniform(-25, 25, 4)
        want = pin.aba(model.pin_model, model.pin_data, q, v, tau)
        kn.articulated_dynamics(par, q, v, tau, out, ws)
        np.testing.assert_allclose(out, want, rtol=0, atol=1e-12 * np.abs(want).max())
        kn.forward_dynamics(par, q, v, tau, out2, *kn.workspace(4))
        np.testing.assert_allclose(out, out2, rtol=0, atol=1e-12 * np.abs(want).max())


def test_forward_dynamics_sees_gravity_and_armature() -> None:
    """A wrong gravity sign or a dropped armature would not pass for the same torque."""
    with_arm, without = WamModel(armature=True), WamModel(armature=False)
    q, v, tau = np.array(NOMINAL_Q, float), np.zeros(4), np.zeros(4)
    outs = []
    for m in (with_arm, without):
        out = np.empty(4)
        kn.forward_dynamics(kn.chain_params(m.pin_model), q, v, tau, out, *kn.workspace(4))
        outs.append(out)
    assert np.abs(outs[0] - outs[1]).max() > 1e-3
    np.testing.assert_allclose(outs[1], pin.aba(without.pin_model, without.pin_data, q, v, tau),
                               atol=1e-10)


def _trajectory(sim: SimWam, enabled: bool, q0: np.ndarray, n: int, seed: int,
                monkeypatch: pytest.MonkeyPatch) -> np.ndarray:
    monkeypatch.setattr(jit, "ENABLED", enabled)
    rng = np.random.default_rng(seed)
    st = WamSimState(q=q0.copy(), dq=np.zeros(4))
    out = []
    for _ in range(n):
        st = sim.step_generalized(st, rng.uniform(-6.0, 6.0, 4))
        out.append(np.concatenate([st.q, st.dq]))
    return np.array(out)


@pytest.mark.parametrize("substeps", [1, 3])
def test_compiled_integrator_follows_the_reference(substeps: int, monkeypatch) -> None:
    sim = SimWam(WamModel(), substeps=substeps)
    q0 = np.array(NOMINAL_Q, float)
    ref = _trajectory(sim, False, q0, 1500, 7, monkeypatch)
    fast = _trajectory(sim, True, q0, 1500, 7, monkeypatch)
    assert np.abs(ref[-1] - ref[0]).max() > 0.1  # the arm really moved
    np.testing.assert_allclose(fast, ref, rtol=0, atol=1e-10)


def test_compiled_integrator_hands_the_joint_stops_to_the_reference(monkeypatch) -> None:
    """A step that starts within reach of a limit takes the reference's stop path, bit for bit
    (pushed 2 mrad past the stop, the stop torque decides the step)."""
    model = WamModel()
    sim = SimWam(model)
    rng = np.random.default_rng(8)
    for j in range(4):
        q0 = np.array(NOMINAL_Q, float)
        q0[j] = float(model.q_max[j]) + 0.002
        st = WamSimState(q=q0, dq=rng.uniform(-0.5, 0.5, 4))
        tau = rng.uniform(-6.0, 6.0, 4)
        monkeypatch.setattr(jit, "ENABLED", False)
        ref = sim.step_generalized(st, tau)
        monkeypatch.setattr(jit, "ENABLED", True)
        fast = sim.step_generalized(st, tau)
        np.testing.assert_array_equal(fast.q, ref.q)
        np.testing.assert_array_equal(fast.dq, ref.dq)
        assert sim.stop_torque(st.q, st.dq)[j] < 0.0  # the stop is acting on this step


@pytest.mark.parametrize("gains", [(10.0, 10.0), (10.0, 4.0)])
def test_compiled_fatigue_is_bit_identical_to_the_reference(gains, monkeypatch) -> None:
    from hardware.sim.fatigue import ThreeCompartmentFatigue

    rng = np.random.default_rng(9)
    loads = rng.uniform(-0.2, 1.2, (400, 4))  # out-of-range loads exercise the clip
    loads[50, 2] = np.nan  # NaN propagates the same way on both paths
    dts = rng.choice([0.008, 0.05, 0.3], size=400)
    states = []
    for enabled in (False, True):
        monkeypatch.setattr(jit, "ENABLED", enabled)
        model = ThreeCompartmentFatigue(4, fatigue_rate=[0.01, 0.02, 0.005, 0.03],
                                        develop_gain=gains[0], relax_gain=gains[1])
        trace = []
        for tl, dt in zip(loads, dts, strict=True):
            model.step(tl, float(dt))
            trace.append(np.concatenate([model.m_r, model.m_a, model.m_f]))
        model.step(0.5, 0.01)  # a scalar load, broadcast
        trace.append(np.concatenate([model.m_r, model.m_a, model.m_f]))
        states.append(np.array(trace))
    ref, fast = states
    assert np.isnan(ref[:, 6]).any() and not np.isnan(ref[:, 4]).any()
    assert np.nanmax(ref[-2, 8:]) > 0.01  # fatigue developed
    np.testing.assert_array_equal(fast, ref)


def test_compiled_static_optimisation_matches_the_reference(monkeypatch) -> None:
    """Random feasible and infeasible torque demands on a subject's real capacity matrices:
    the same feasibility and iteration counts, activations within 1e-7 and residuals within 2e-6
    N·m. (The dual's Newton matrix carries ε ≈ 1e-9·trace/4, so its condition number is ~1e8:
    BLAS vs index-order sums may differ by cond · eps ≈ 2e-8 relative, i.e. up to ~1.3e-6 N·m on
    the 60 N·m demands here — seen: 1.2e-7 on one machine's BLAS; the solver's own torque
    tolerance is 1e-3 N·m.)"""
    from hardware.sim.muscles import StaticOptimizer

    rng = np.random.default_rng(10)
    n_bound = n_infeasible = 0
    for trial in range(60):
        c = rng.uniform(-40.0, 40.0, (4, 17))
        tau = rng.uniform(-1.0, 1.0, 4) * (5.0 if trial % 3 else 60.0)  # every third: too much
        out = []
        for enabled in (False, True):
            monkeypatch.setattr(jit, "ENABLED", enabled)
            opt = StaticOptimizer()
            res = [opt.solve(c, tau), opt.solve(c, 0.9 * tau)]  # the second one warm-started
            out.append(res)
        for ref, fast in zip(*out, strict=True):
            assert fast.feasible == ref.feasible
            assert fast.iterations == ref.iterations
            np.testing.assert_allclose(fast.activations, ref.activations, rtol=0, atol=1e-7)
            np.testing.assert_allclose(fast.residual_nm, ref.residual_nm, rtol=0, atol=2e-6)
            n_bound += int(((ref.activations == 0.0) | (ref.activations == 1.0)).sum())
            n_infeasible += 0 if ref.feasible else 1
    assert n_bound > 0  # the bounds (and so the line search) were exercised
    assert 0 < n_infeasible < 120


def _subject_run(compiled: bool, n: int = 3000) -> tuple[np.ndarray, int, dict]:
    import math

    from hardware.sim.subject import load_subject

    s = load_subject("default")
    c = s.center_w
    s.reset(c, 3)
    s._trk_on = compiled  # only the per-period force differs between the two runs
    dt = 0.002
    out = []
    for k in range(n):
        t = (k + 1) * dt
        p = math.pi * t
        kink = 0.0 if t < 3.0 else 0.8  # the seen path kinks: the caps bind
        hand = c + np.array([0.01 * math.sin(3 * p), 0.15 * math.cos(p), 0.06 * math.sin(p)])
        if k > 2500:
            hand[0] += 0.2  # off the display plane: the depth-return term acts
        vel = np.array([0.0, -0.15 * math.pi * math.sin(p), 0.06 * math.pi * math.cos(p)])
        s.see(t, np.array([0.15 * math.cos(p + kink), 0.06 * math.sin(p)]), 0.0)
        if k == 1000:
            s.set_effort_override("biceps_brachii", 0.5)  # the reference's effort path
        if k == 1200:
            s.set_effort_override(None)
        f = s.step(t, dt, hand, vel)
        out.append(np.concatenate([f, s.activations]))
    return np.array(out), s.intent_capped, s.adaptation


def test_compiled_subject_force_equals_the_reference() -> None:
    """track_force (intended trajectory, caps, impedance, adaptation, motor noise, depth
    return) against SimSubject._track: equal on this run (measured bit for bit; the documented
    tolerance is rounding, 1e-12 of the force scale, since exp/hypot are libm's in the kernel),
    through an effort override and its release, which hand the state back and forth."""
    ref, cap_ref, ad_ref = _subject_run(False)
    fast, cap_fast, ad_fast = _subject_run(True)
    assert cap_ref > 0 and cap_fast == cap_ref
    np.testing.assert_allclose(fast, ref, rtol=0, atol=1e-12 * np.abs(ref).max())
    for k, v in ad_ref.items():
        assert abs(ad_fast[k] - v) <= 1e-12 * (1.0 + abs(v))


def test_subject_kernel_constants_are_the_reference_constants() -> None:
    from hardware.sim import _subject_kernels as sk
    from hardware.sim import subject as ref

    for name in ("FIT_SPACING_S", "FIT_N", "SEEN_HOLD_S", "SEEN_VEL_GAIN", "SEEN_VEL_MARGIN_M_S",
                 "SEEN_ACC_GAIN", "SEEN_ACC_MARGIN_M_S2", "MAX_TARGET_OFFSET_M",
                 "MAX_TARGET_ACC_M_S2", "MAX_TARGET_VEL_M_S", "DEPTH_RETURN_SPEED_M_S",
                 "DEPTH_RETURN_TAU_S", "DEPTH_RETURN_GAIN_NS_M", "ADAPT_TAU_S",
                 "ADAPT_B_DEAD_NS_M", "ADAPT_B_MAX_NS_M"):
        assert getattr(sk, name) == getattr(ref, "_" + name), name
    assert sk.DEPTH_COMFORT_M == ref.DEPTH_COMFORT_M


def test_compiled_moment_arms_match_the_muscle_geometry() -> None:
    from hardware.sim import _muscle_kernels as mk
    from hardware.sim.subject import load_subject

    s = load_subject("default")
    rng = np.random.default_rng(15)
    r = np.empty((4, len(s.muscle_names)))
    for _ in range(200):
        q = rng.uniform(-1.2, 1.2, 4)
        q[3] = rng.uniform(0.2, 2.4)
        want = s.muscle_geometry.moment_arms(q, s.arm.humerus_rotation_t(q), s.arm.joint_axes_t(q))
        mk.moment_arms(q, s.muscle_geometry._map_t, r)
        np.testing.assert_allclose(r, want, rtol=0, atol=1e-15)


def _muscle_run(fused: bool, n: int = 2500) -> tuple[np.ndarray, int]:
    import math

    from hardware.sim.subject import load_subject

    s = load_subject("default")
    s._fused_muscles = fused  # only the muscle update differs between the two runs
    c = s.center_w
    s.reset(c, 3)
    s._fatigue.fatigue_rate = s._fatigue.fatigue_rate * 200.0  # fatigue within seconds
    dt = 0.002
    out = []
    for k in range(n):
        t = (k + 1) * dt
        p = math.pi * t
        hand = c + np.array([0.01 * math.sin(3 * p), 0.15 * math.cos(p), 0.06 * math.sin(p)])
        vel = np.array([0.0, -0.15 * math.pi * math.sin(p), 0.06 * math.pi * math.cos(p)])
        s.see(t, np.array([0.15 * math.cos(p), 0.06 * math.sin(p)]), 0.0)
        if k == 1000:
            s.set_effort_override("anterior_deltoid", 0.7)  # the reference runs the update
        if k == 1300:
            s.set_effort_override(None)
        f = s.step(t, dt, hand, vel)
        out.append(np.concatenate([f, s.activations, s.muscle_activations, s._fatigue.m_r,
                                   s._fatigue.m_f, s._freq_scale, s._ramp_a0, s._ramp_da,
                                   [s._ramp_inv_s]]))
    return np.array(out), s.infeasible_count


def test_compiled_muscle_update_follows_the_reference() -> None:
    """muscle_step (moment arms, force-velocity, static optimisation, activation, fatigue,
    channel mix, frequency scale, EMG ramp) against the reference update over 5 s with fast
    fatigue and an effort override: the static optimisation's tolerance (activations within
    1e-7, measured ~1e-9), everything else follows within the same."""
    ref, inf_ref = _muscle_run(False)
    fast, inf_fast = _muscle_run(True)
    assert inf_fast == inf_ref
    assert ref.shape[1] == 3 + 4 + 17 * 3 + 4 * 3 + 1
    assert ref[-1, 7 + 34 : 7 + 51].max() > 1e-3  # M_F: fatigue developed
    scale = 1.0 + np.abs(ref).max(axis=0)
    assert (np.abs(fast - ref) <= 1e-7 * scale).all(), np.abs(fast - ref).max(axis=0)


def test_compiled_impulse_energy_is_bit_identical_to_sosfilt_and_sum() -> None:
    """impulse_energy (the EMG shaping filter's unit gain) against scipy's sosfilt then
    np.sum, bit for bit, over the lengths _unit_gain uses and odd ones."""
    from scipy import signal

    from hardware.sim import _emg_kernels as ek
    from hardware.sim.emg_synth import shaping_sos

    rng = np.random.default_rng(16)
    for _ in range(300):
        s = rng.uniform(0.3, 1.0)
        sos = shaping_sos(2000.0, 60.0 * s, 120.0 * s)
        for n in (7, 100, 129, 256, 300, 1024, 4096):
            imp = np.zeros(n)
            imp[0] = 1.0
            h = signal.sosfilt(sos, imp)
            assert ek.impulse_energy(sos, n) == float(np.sum(h * h))


def test_compiled_noise_block_filter_is_bit_identical_to_scipys_cascade() -> None:
    """sosfilt_rows (the shaping filter over a noise block, with the state carried from block to
    block) against scipy's compiled cascade and the public sosfilt, bit for bit."""
    from scipy import signal
    from scipy.signal._sosfilt import _sosfilt

    from hardware.sim import _emg_kernels as ek
    from hardware.sim.emg_synth import shaping_sos

    rng = np.random.default_rng(17)
    for _ in range(100):
        s = rng.uniform(0.3, 1.5)
        sos = shaping_sos(float(rng.choice([1000.0, 2000.0, 4000.0])), 60.0 * s, 120.0 * s)
        zi = rng.standard_normal((1, 2, 2)) * 1e-3
        zc, zs = zi.copy(), zi.copy()
        zp = np.moveaxis(zi.copy(), 0, 1)
        for n in (1, 4, 256, 300):
            x = rng.standard_normal((1, n))
            got, want = x.copy(), x.copy()
            ek.sosfilt_rows(sos, got, zc)
            _sosfilt(sos, want, zs)
            pub, zp = signal.sosfilt(sos, x, axis=-1, zi=zp)
            assert got.tobytes() == want.tobytes() == pub.tobytes()
            assert zc.tobytes() == zs.tobytes() == np.ascontiguousarray(np.moveaxis(zp, 1, 0)).tobytes()


def test_compiled_block_shaping_is_the_per_channel_loop_bit_for_bit() -> None:
    """shape_block (EmgSynth._next_block's one call) against the loop it replaces: each channel
    through sosfilt_rows with its own cascade and state, then times its gain."""
    from hardware.sim import _emg_kernels as ek
    from hardware.sim.emg_synth import shaping_sos

    rng = np.random.default_rng(23)
    for _ in range(50):
        sos = [shaping_sos(2000.0, 60.0 * s, 120.0 * s) for s in rng.uniform(0.3, 1.5, 4)]
        norm = rng.uniform(0.5, 2.0, 4)
        zi = rng.standard_normal((4, 2, 2)) * 1e-3
        z_loop, z_block = zi.copy(), zi.copy()
        for n in (1, 4, 256):
            w = rng.standard_normal((n, 4))
            rows = w.T.copy()  # (ascontiguousarray would give a view of w for n = 1)
            for k in range(4):
                ek.sosfilt_rows(sos[k], rows[k : k + 1], z_loop[k : k + 1])
            want = np.empty((n, 4))
            np.multiply(rows.T, norm, out=want)
            got = np.empty((n, 4))
            ek.shape_block(np.array(sos), w, z_block, norm, got)
            assert got.tobytes() == want.tobytes()
            assert z_block.tobytes() == z_loop.tobytes()


def test_synthesised_emg_is_the_same_with_the_kernels_off(monkeypatch) -> None:
    """EmgSynth's stream with the compiled noise-block filter and unit gain equals the stream of
    the scipy paths (kernels off) bit for bit, through spectrum shifts that redesign filters."""
    from hardware.sim.emg_synth import EmgSynth

    def stream(enabled: bool) -> np.ndarray:
        monkeypatch.setattr(jit, "ENABLED", enabled)
        syn = EmgSynth(n_channels=4, seed=5)
        rng = np.random.default_rng(2)
        out = []
        for k in range(40):
            a = rng.uniform(0.0, 1.0, (100, 4))
            out.append(syn.generate(a, np.full(4, 1.0 - 0.01 * k)))
        return np.concatenate(out)

    fast = stream(True)
    ref = stream(False)
    assert fast.tobytes() == ref.tobytes()


@pytest.mark.parametrize("exponent", [1.0, 1.4])
def test_compiled_emg_chunks_are_bit_identical(exponent: float, monkeypatch) -> None:
    """SimSubject.emg with the compiled chunk and unit gain equals the reference stream bit for
    bit (fatigue shifting the spectrum, so the filters are redesigned along the way). With an
    amplitude exponent other than 1 the chunk is the reference's (numpy's and libm's pow may
    differ in the last bit)."""
    import math

    from scipy import signal

    from hardware.sim import emg_synth
    from hardware.sim.subject import SimSubject, load_subject

    def reference_energy(sos: np.ndarray, n: int) -> float:
        imp = np.zeros(n)
        imp[0] = 1.0
        h = signal.sosfilt(sos, imp)
        return float(np.sum(h * h))

    def run(compiled: bool) -> np.ndarray:
        # Kernels on in both runs (the muscle side stays the same); the reference run swaps
        # the two EMG kernels for the reference code.
        monkeypatch.setattr(jit, "ENABLED", True)
        if not compiled:
            monkeypatch.setattr(emg_synth, "_impulse_energy", reference_energy)
            monkeypatch.setattr(SimSubject, "_emg_chunk_compiled", lambda self, t0, n: None)
        s = load_subject("default")
        s._emg.amplitude_exponent = exponent
        s._fatigue.fatigue_rate = s._fatigue.fatigue_rate * 200.0
        c = s.center_w
        s.reset(c, 3)
        out = []
        for k in range(2000):
            t = (k + 1) * 0.002
            p = math.pi * t
            hand = c + np.array([0.0, 0.15 * math.cos(p), 0.06 * math.sin(p)])
            vel = np.array([0.0, -0.15 * math.pi * math.sin(p), 0.06 * math.pi * math.cos(p)])
            s.see(t, np.array([0.15 * math.cos(p), 0.06 * math.sin(p)]), 0.0)
            s.step(t, 0.002, hand, vel)
            out.append(s.emg(4).copy())
        assert np.abs(s._emg._scale - 1.0).max() > 1e-3  # the spectrum moved
        return np.concatenate(out)

    fast = run(True)
    ref = run(False)
    np.testing.assert_array_equal(fast, ref)


def test_step_with_force_follows_the_reference_sum(monkeypatch) -> None:
    """SimWam.step_with_force (τ + FᵀJ summed in the compiled step) against the reference
    step_generalized(τ + F·J): a trajectory under random torques and hand forces within 1e-10,
    and the joint-stop hand-over still takes the reference's path."""
    model = WamModel()
    sim = SimWam(model)
    rng = np.random.default_rng(17)
    inputs = [(rng.uniform(-6, 6, 4), rng.uniform(-20, 20, 3)) for _ in range(1500)]
    trajs = []
    for fused in (False, True):
        monkeypatch.setattr(jit, "ENABLED", True)
        st = WamSimState(q=np.array(NOMINAL_Q, float), dq=np.zeros(4))
        sim.step_generalized(st, np.zeros(4))  # loads the kernels
        out = []
        for tau, f in inputs:
            _, jac = model.fk_jacobian(st.q)
            st = sim.step_with_force(st, tau, f, jac) if fused else sim.step_generalized(
                st, tau + f.dot(jac))
            out.append(np.concatenate([st.q, st.dq]))
        trajs.append(np.array(out))
    ref, fast = trajs
    assert np.abs(ref[-1] - ref[0]).max() > 0.1
    np.testing.assert_allclose(fast, ref, rtol=0, atol=1e-10)
    q0 = np.array(NOMINAL_Q, float)
    q0[1] = float(model.q_max[1]) + 0.002
    st = WamSimState(q=q0, dq=np.zeros(4))
    _, jac = model.fk_jacobian(q0)
    f = np.array([1.0, -2.0, 3.0])
    a = sim.step_with_force(st, np.ones(4), f, jac)
    monkeypatch.setattr(jit, "ENABLED", False)
    b = sim.step_generalized(st, np.ones(4) + f.dot(jac))
    np.testing.assert_allclose(np.concatenate([a.q, a.dq]), np.concatenate([b.q, b.dq]),
                               rtol=0, atol=1e-12)


@pytest.mark.parametrize("profile", ["default", "left_fatigable"])
def test_compiled_arm_matches_the_arm(profile: str) -> None:
    """_muscle_kernels._ik against Arm.ik_xyz (bit for bit, failures included) and _arm_torques
    against Arm.joint_torques (Pinocchio's RNEA + frame Jacobian; 1e-12 relative, measured
    ~7e-16), right and left arms."""
    from hardware.sim import _muscle_kernels as mk
    from hardware.sim.arm import ArmError
    from hardware.sim.subject import load_subject

    s = load_subject(profile)
    par = mk.arm_params(s.arm)
    rng = np.random.default_rng(18)
    c = s.center_w
    n_fail = 0
    q = np.empty(4)
    tau = np.empty(4)
    for _ in range(400):
        h = c + rng.uniform(-0.25, 0.25, 3)
        try:
            want_q = np.array(s.arm.ik_xyz(*h))
        except ArmError:
            want_q = None
        ok = mk._ik(par, float(h[0]), float(h[1]), float(h[2]), q)
        assert ok == (want_q is not None)
        if not ok:
            n_fail += 1
            continue
        np.testing.assert_array_equal(q, want_q)
        dq, ddq, f = rng.uniform(-2, 2, 4), rng.uniform(-5, 5, 4), rng.uniform(-30, 30, 3)
        want = s.arm.joint_torques(want_q, dq, ddq, f)
        mk._arm_torques(par, q, dq, ddq, f, tau)
        np.testing.assert_allclose(tau, want, rtol=0, atol=1e-12 * np.abs(want).max())
    assert n_fail > 0  # some points out of reach


@pytest.mark.parametrize("tool", [0.35, 0.36])
def test_compiled_ee_kinematics_match_the_model(tool: float) -> None:
    """ee_kinematics (the rig's next-period hand position, Jacobian, velocity) against
    WamModel.fk_jacobian and J·dq: 1e-14 (measured ~2e-16 and ~9e-16)."""
    model = WamModel(tool_offset_m=tool)
    par = kn.chain_params(model.pin_model)
    ee = kn.ee_point(model.pin_model, model.ee_frame_id)
    rng = np.random.default_rng(19)
    kin = np.empty(18)
    for _ in range(300):
        q, dq = rng.uniform(-2.0, 2.0, 4), rng.uniform(-3.0, 3.0, 4)
        p, jac = model.fk_jacobian(q)
        kn.ee_kinematics(par, ee, q, dq, kin)
        np.testing.assert_allclose(kin[:3], p, rtol=0, atol=1e-14)
        np.testing.assert_allclose(kin[3:15].reshape(3, 4), jac, rtol=0, atol=1e-14)
        np.testing.assert_allclose(kin[15:], jac.dot(dq), rtol=0, atol=1e-14)
