"""The extension seams: an EMG source, a seeker and an objective, each registered in one line and
run in a headless trial; plus the co-contraction objective against hand-computed values.

The throwaway EMG source yields a known signal, ``A_m · sin(2π·200 Hz·t)`` on muscle ``m``. The
EMG chain (band-pass 30-950 Hz, full-wave rectification, 50 Hz low-pass) turns a sine of
amplitude A well inside the band into an envelope of mean ``2A/π`` (the mean of |sin|), with a
400 Hz ripple the low-pass cuts to about 1 % of A; a revolution mean removes the ripple. So the
objectives' J are known in closed form.
"""

from __future__ import annotations

import math
from collections.abc import Iterator, Mapping
from typing import Any, ClassVar

import numpy as np
import pytest

from backend.control import objectives, seekers
from backend.control.objective import Objective
from backend.control.objectives import ObjectiveContext, ObjectiveParamError, ObjectiveSpec
from backend.control.objectives.cocontraction import CoContractionObjective
from backend.control.seekers import SeekerSpec
from backend.rt.runner import HeadlessSession
from backend.rt.safety import SafetyLimits
from backend.rt.tick import TickSettings
from backend.rt.trial import TrialConfig, TrialConfigError
from core import telemetry
from core.constants import MUSCLES
from core.errors import ConfigurationError
from core.geometry import DisplayPlane
from core.telemetry import FIELDS, SafetyFlag
from hardware import emg_sources
from hardware import registry as rig_registry
from hardware.emg_sources import EmgSourceSpec
from hardware.interfaces import DeviceState, EmgSource, IoStatus, Rig, Robot, RobotState
from hardware.registry import RigKind

SINE_HZ = 200.0
#: Amplitudes (V) per muscle in MUSCLES order: ld, ad, bb, pm.
AMPS = (1.0e-3, 2.0e-3, 3.0e-3, 0.5e-3)
ENV = tuple(2.0 * a / math.pi for a in AMPS)  # the envelopes' means
FS = 2000.0


class SineEmg(EmgSource):
    """4 channels of ``scale·AMPS[m]·sin(2π·200·t)``, released by the rig's clock like a device."""

    def __init__(self, scale: float, clock: Any, fs_hz: float) -> None:
        self.scale = scale
        self.clock = clock
        self.sample_rate_hz = fs_hz
        self.n_channels = 4
        self._k = 0
        self._t0 = 0.0
        self._amps = scale * np.asarray(AMPS)

    def start(self) -> None:
        self.state = DeviceState.ACTIVE
        self._t0 = self.clock.now()
        self._k = 0

    def stop(self) -> None:
        self.state = DeviceState.INACTIVE

    def read(self, max_samples: int | None = None) -> tuple[IoStatus, np.ndarray]:
        if self.state is not DeviceState.ACTIVE:
            return IoStatus.ERROR, np.zeros((0, 4))
        due = int(math.floor((self.clock.now() - self._t0) * self.sample_rate_hz + 1e-6)) + 1
        n = due - self._k
        if max_samples is not None:
            n = min(n, max_samples)
        if n <= 0:
            return IoStatus.OK, np.zeros((0, 4))
        t = (self._k + np.arange(n)) / self.sample_rate_hz
        self._k += n
        return IoStatus.OK, np.sin(2.0 * math.pi * SINE_HZ * t)[:, None] * self._amps[None, :]


@pytest.fixture
def sine_source() -> Iterator[None]:
    # the one line that adds a device:
    emg_sources.register(EmgSourceSpec("sine", lambda v, o: float(v), lambda s: float(s["scale"]),
                                       lambda scale, ctx: SineEmg(scale, ctx.clock, ctx.rate_hz),
                                       file_keys=("scale",), selector_help="amplitude scale"))
    yield
    emg_sources.unregister("sine")


def _session() -> HeadlessSession:
    return HeadlessSession(rig="sim:sine=1", fatigue=False, settle_s=1.0)


def _trial(sess: HeadlessSession, **kw: Any) -> Any:
    cfg = {"weights": [1.0, 5.0, 3.0, 5.0], "theta0_rad": 0.0, "max_duration_s": 6.0, "t_rev_s": 2.0,
           "stop_on_convergence": False, "mode": "fixed", **kw}
    run = sess.run_trial(cfg, record=True)
    assert run.status == "completed", run.result
    return run


# ------------------------------------------------------------------ the EMG-source seam
def test_emg_source_seam_a_registered_device_drives_a_headless_trial(sine_source: None) -> None:
    sess = _session()
    try:
        assert isinstance(sess.rig.emg, SineEmg) and sess.rig.emg.scale == 1.0
        run = _trial(sess)
    finally:
        sess.close()
    rows = run.rows
    t = rows[:, FIELDS["t_s"].start]
    late = t > 3.0  # the window holds whole revolutions of the settled envelopes
    act = rows[late][:, FIELDS["act_v"]]
    # each envelope is the rectified sine's mean 2A/π (ripple and band-pass gain within 1 %)
    np.testing.assert_allclose(act.mean(axis=0), ENV, rtol=0.01)
    j = rows[late][:, FIELDS["J"].start]
    expected_j = float(np.dot([1.0, 5.0, 3.0, 5.0], ENV))
    np.testing.assert_allclose(j, expected_j, rtol=0.01)
    assert run.result["objective"] == "weighted"


def test_emg_source_seam_the_source_parses_through_the_rig_string_and_rig_file(sine_source: None) -> None:
    from hardware.wam.rigfile import RigFileError, parse_rig_mapping, parse_rig_string

    rs = parse_rig_string("wam:can=socketcan/can0,sine=0.5")
    assert (rs.emg_source, rs.emg) == ("sine", 0.5)
    rs = parse_rig_mapping({"can": {"interface": "socketcan", "channel": "can0"},
                            "emg": {"source": "sine", "scale": 2}})
    assert (rs.emg_source, rs.emg) == ("sine", 2.0)
    with pytest.raises(RigFileError, match="exactly one EMG source: trigno .* lsl .* or sine"):
        parse_rig_string("wam:can=socketcan/can0")
    with pytest.raises(RigFileError, match=r"unknown key\(s\) \['host'\] in emg"):
        parse_rig_mapping({"can": {"interface": "socketcan", "channel": "can0"},
                           "emg": {"source": "sine", "scale": 2, "host": "h"}})
    with pytest.raises(ValueError, match="already taken"):
        emg_sources.register(EmgSourceSpec("sine2", lambda v, o: v, lambda s: s, lambda s, c: None,  # type: ignore[arg-type,return-value]
                                           string_keys=("slots",)))


def test_emg_sources_unregistered_after_the_seam_test() -> None:
    assert emg_sources.source_names() == ["trigno", "lsl", "replay"]


# ------------------------------------------------------------------ the replay source (a built-in)
def _recording(tmp_path: Any, seconds: float = 1.0, fs: float = FS) -> str:
    t = np.arange(int(round(seconds * fs))) / fs  # 200 whole periods of 200 Hz: the loop is seamless
    path = tmp_path / "rec.npz"
    np.savez(path, emg_v=np.sin(2.0 * math.pi * SINE_HZ * t)[:, None] * np.asarray(AMPS)[None, :], fs_hz=fs)
    return str(path)


def test_replay_source_drives_a_headless_trial_with_the_recording(tmp_path: Any) -> None:
    from hardware.emg_sources.replay import ReplayEmg

    sess = HeadlessSession(rig=f"sim:replay={_recording(tmp_path)}", fatigue=False, settle_s=1.0)
    try:
        assert isinstance(sess.rig.emg, ReplayEmg) and sess.rig.emg.loop
        run = _trial(sess)
    finally:
        sess.close()
    late = run.rows[:, FIELDS["t_s"].start] > 3.0
    np.testing.assert_allclose(run.rows[late][:, FIELDS["act_v"]].mean(axis=0), ENV, rtol=0.01)
    # the raw EMG column is the recording, looped: 200 Hz sampled at 2 kHz lands on multiples of
    # 36°, so its peak is A·sin(72°)
    raw = run.rows[:, FIELDS["emg_v"]]
    assert np.max(np.abs(raw), axis=0) == pytest.approx(np.asarray(AMPS) * math.sin(math.radians(72.0)), rel=1e-9)


def test_replay_source_without_loop_reports_the_end(tmp_path: Any) -> None:
    from hardware.emg_sources.replay import ReplayEmg

    now = [0.0]
    src = ReplayEmg(np.arange(12.0).reshape(3, 4), 1000.0, lambda: now[0], loop=False)
    src.start()
    st, x = src.read()
    assert st is IoStatus.OK and x.tolist() == [[0.0, 1.0, 2.0, 3.0]]
    now[0] = 0.0105  # 10 more samples are due, 2 are left
    st, x = src.read()
    assert st is IoStatus.OK and x[:, 0].tolist() == [4.0, 8.0]
    st, x = src.read()
    assert st is IoStatus.ERROR and x.shape == (0, 4)
    assert src.fault_reason() == "the replayed recording ended after 3 samples"


def test_replay_source_errors_name_the_field(tmp_path: Any) -> None:
    from hardware.registry import RigSpecError, make_rig
    from hardware.wam.rigfile import RigFileError, parse_rig_mapping, parse_rig_string

    with pytest.raises(RigFileError, match="replay: no such file"):
        parse_rig_string(f"wam:can=socketcan/can0,replay={tmp_path / 'none.npz'}")
    rec = _recording(tmp_path)
    with pytest.raises(RigFileError, match="replay_loop must be true or false, got 'maybe'"):
        parse_rig_string(f"wam:can=socketcan/can0,replay={rec},replay_loop=maybe")
    rs = parse_rig_mapping({"can": {"interface": "socketcan", "channel": "can0"},
                            "emg": {"source": "replay", "path": rec, "loop": False}})
    assert (rs.emg_source, rs.emg.loop) == ("replay", False)
    with pytest.raises(RigFileError, match="emg.path must be a .npz recording"):
        parse_rig_mapping({"can": {"interface": "socketcan", "channel": "can0"},
                           "emg": {"source": "replay", "path": "rec.csv"}})
    with pytest.raises(RigSpecError, match="sampled at 2000 Hz but the rig's EMG rate is 1000 Hz"):
        make_rig(f"sim:replay={rec},emg_rate_hz=1000")
    bad = tmp_path / "bad.npz"
    np.savez(bad, emg_v=np.zeros((10, 3)), fs_hz=2000.0)
    with pytest.raises(RigSpecError, match=r"emg_v must have shape \(n_samples, 4\)"):
        make_rig(f"sim:replay={bad}")


# ------------------------------------------------------------------ the objective seam
class ChannelMean:
    """Throwaway objective: the mean of one muscle's activation over the last revolution."""

    def __init__(self, ctx: ObjectiveContext, channel: int) -> None:
        self._inner = Objective([1.0 if i == channel else 0.0 for i in range(4)], ctx.fs_hz, ctx.t_rev_s, None)

    @property
    def window_full(self) -> bool:
        return self._inner.window_full

    def set_weights(self, w: object) -> None:
        pass

    def step(self, m: Any) -> tuple[float, float]:
        return self._inner.step(m)


@pytest.fixture
def channel_objective() -> Iterator[None]:
    # the one line that adds an objective (with a bounded setting):
    objectives.register(ObjectiveSpec("channel", lambda ctx, p: ChannelMean(ctx, int(p["muscle"])),
                                      params=(objectives.ObjectiveParam("muscle", 0, 0, 3),)))
    yield
    objectives.unregister("channel")


def test_objective_seam_a_registered_objective_runs_a_headless_trial(sine_source: None,
                                                                      channel_objective: None) -> None:
    sess = _session()
    try:
        run = _trial(sess, objective="channel", objective_params={"muscle": 2})
        with pytest.raises(TrialConfigError, match=r"objective_params\.muscle: 4 out of range"):
            TrialConfig.from_dict({"objective": "channel", "objective_params": {"muscle": 4}})
    finally:
        sess.close()
    rows = run.rows
    t = rows[:, FIELDS["t_s"].start]
    late = t > 3.0
    j = rows[late][:, FIELDS["J"].start]
    # J is the biceps' envelope mean 2·A_bb/π, whatever the weights
    np.testing.assert_allclose(j, ENV[MUSCLES.index("biceps_brachii")], rtol=0.01)
    # the objective's J equals the revolution mean of the recorded activation of that channel
    n = int(round(2.0 * FS))
    act = rows[:, FIELDS["act_v"]][:, 2]
    np.testing.assert_allclose(j[-1], act[-n:].mean(), rtol=1e-9)
    assert run.result["objective"] == "channel" and run.config["objective_params"] == {"muscle": 2.0}


def test_cocontraction_objective_in_a_headless_trial(sine_source: None) -> None:
    sess = _session()
    try:
        run = _trial(sess, objective="cocontraction", objective_params={"lambda": 4.0})
    finally:
        sess.close()
    late = run.rows[:, FIELDS["t_s"].start] > 3.0
    j = run.rows[late][:, FIELDS["J"].start]
    ld, pm = ENV[MUSCLES.index("lateral_deltoid")], ENV[MUSCLES.index("pectoralis_major")]
    expected = float(np.dot([1.0, 5.0, 3.0, 5.0], ENV)) - 4.0 * min(ld, pm)
    np.testing.assert_allclose(j, expected, rtol=0.01)


# ------------------------------------------------------------------ the seeker seam
class Stepper:
    """Throwaway seeker: θ̂ += step at the end of each revolution of samples."""

    uses_filtered_j: ClassVar[bool] = False

    def __init__(self, theta0: float, step_rad: float, n: int) -> None:
        self._theta = theta0
        self._step = step_rad
        self._n = n
        self._k = 0

    def step(self, j: float, theta_applied_rad: float) -> float:
        self._k += 1
        if self._k % self._n == 0:
            self._theta += self._step
        return self._theta

    @property
    def theta_hat(self) -> float:
        return self._theta

    @property
    def holding(self) -> bool:
        return False

    def estimate(self) -> dict[str, Any] | None:
        return None


STEP_RAD = math.radians(3.0)


@pytest.fixture
def stepper_seeker() -> Iterator[None]:
    # the one line that adds a seeker:
    seekers.register(SeekerSpec("stepper", lambda ctx, p: Stepper(ctx.theta0_rad, STEP_RAD,
                                                                  round(ctx.t_rev_s / ctx.dt_s))))
    yield
    seekers.unregister("stepper")


def test_seeker_seam_a_registered_seeker_turns_the_ellipse_in_a_headless_trial(stepper_seeker: None) -> None:
    sess = HeadlessSession(rig="sim", fatigue=False, settle_s=1.0)
    try:
        run = sess.run_trial({"weights": [1.0, 5.0, 3.0, 5.0], "theta0_rad": 0.1, "max_duration_s": 21.0,
                              "t_rev_s": 2.0, "stop_on_convergence": False, "seeker": "stepper"}, record=True)
    finally:
        sess.close()
    assert run.status == "completed" and run.result["seeker"] == "stepper"
    hat = run.rows[:, FIELDS["theta_hat_rad"].start]
    steps = np.round((hat - 0.1) / STEP_RAD)
    # θ̂ only ever sits on θ0 + k·step, k = 0, 1, 2, ... in order, one step per revolution
    np.testing.assert_allclose(hat, 0.1 + steps * STEP_RAD, atol=1e-12)
    assert np.all(np.diff(steps) >= 0) and set(np.diff(steps)) <= {0.0, 1.0}
    # the seeker starts after one warm-up revolution, so it steps at t = 2 + 2, 2 + 4, ..., 20 s (< 21 s): 9 steps
    assert steps[-1] == 9
    assert run.result["final_theta_rad"] == pytest.approx(0.1 + 9 * STEP_RAD, abs=1e-12)
    t = run.rows[:, FIELDS["t_s"].start]
    first = t[np.argmax(steps >= 1)]
    assert 4.0 - 0.01 <= first <= 4.0 + 0.01
    # what the subject saw reached each step (the rate limiter is faster than 3° per revolution)
    theta = run.rows[:, FIELDS["theta_rad"].start]
    assert theta[-1] == pytest.approx(hat[-1], abs=1e-9)


# ------------------------------------------------------------------ the co-contraction objective by hand
def _ctx(cutoff: float | None = None, t_rev_s: float = 0.002) -> ObjectiveContext:
    return ObjectiveContext((1.0, 5.0, 3.0, 5.0), FS, t_rev_s, cutoff)  # window: 4 samples at t_rev 2 ms


def test_cocontraction_objective_against_hand_computed_values() -> None:
    obj = objectives.build_objective("cocontraction", _ctx(), {"lambda": 2.0})
    assert isinstance(obj, CoContractionObjective)
    # samples (ld, ad, bb, pm); min(ld, pm) = 1, 2, 0, 3, 4 (the last pushes out the first)
    samples = [(1.0, 0.0, 0.0, 2.0), (3.0, 1.0, 0.0, 2.0), (0.0, 0.0, 1.0, 5.0), (3.0, 0.0, 0.0, 4.0),
               (4.0, 0.0, 0.0, 4.0)]
    # W·M per sample: 11, 18, 28, 23, 24
    expected = [
        11.0 - 2.0 * 1.0,                          # mean over 1 sample
        (11 + 18) / 2 - 2.0 * (1 + 2) / 2,
        (11 + 18 + 28) / 3 - 2.0 * (1 + 2 + 0) / 3,
        (11 + 18 + 28 + 23) / 4 - 2.0 * (1 + 2 + 0 + 3) / 4,
        (18 + 28 + 23 + 24) / 4 - 2.0 * (2 + 0 + 3 + 4) / 4,   # the window slides (N = 4)
    ]
    for s, e in zip(samples, expected, strict=True):
        j, jf = obj.step(list(s))
        assert j == pytest.approx(e, rel=1e-12) and jf == j  # no output filter in this context
    assert obj.cocontraction == pytest.approx((2 + 0 + 3 + 4) / 4)
    # a non-finite sample is not entered: NaN out, the next sample continues from the same window
    assert all(math.isnan(v) for v in obj.step([math.nan, 0.0, 0.0, 1.0]))
    j, _ = obj.step([0.0, 0.0, 0.0, 0.0])  # pushes out sample 2 (W·M 18, min 2)
    assert j == pytest.approx((28 + 23 + 24 + 0) / 4 - 2.0 * (0 + 3 + 4 + 0) / 4)


def test_cocontraction_with_lambda_zero_is_the_papers_j() -> None:
    rng = np.random.default_rng(3)
    acts = np.abs(rng.standard_normal((3000, 4))) * 1e-4
    cc = objectives.build_objective("cocontraction", _ctx(1.0, 0.5), {"lambda": 0.0})
    ref = Objective((1.0, 5.0, 3.0, 5.0), FS, 0.5, 1.0)
    for a in acts.tolist():
        assert cc.step(a) == pytest.approx(ref.step(a), rel=1e-9, abs=1e-15)


def test_cocontraction_penalty_is_the_antagonist_pair_only() -> None:
    # co-activation of the two flexors (anterior deltoid, biceps) costs nothing
    obj = objectives.build_objective("cocontraction", _ctx(), {"lambda": 10.0})
    j, _ = obj.step([0.0, 1.0, 1.0, 0.0])
    assert j == pytest.approx(5.0 + 3.0)
    j, _ = obj.step([1.0, 0.0, 0.0, 1.0])  # ld and pm at once: min 1 each sample it is present
    assert j == pytest.approx((8.0 + 6.0) / 2 - 10.0 * (0.0 + 1.0) / 2)


@pytest.mark.parametrize(("params", "field", "match"), [
    ({"lambda": -0.1}, "objective_params.lambda", "out of range; accepted: a number in \\[0, 10\\]"),
    ({"lambda": 10.5}, "objective_params.lambda", "out of range"),
    ({"lambda": "much"}, "objective_params.lambda", "is not a number"),
    ({"lambda": True}, "objective_params.lambda", "is not a number"),
    ({"mu": 1.0}, "objective_params.mu", "unknown setting; accepted: lambda"),
])
def test_cocontraction_bounds_name_the_field(params: Mapping[str, Any], field: str, match: str) -> None:
    with pytest.raises(ObjectiveParamError, match=match) as info:
        objectives.validate_params("cocontraction", params)
    assert info.value.field == field
    with pytest.raises(TrialConfigError, match=match) as info2:
        TrialConfig.from_dict({"objective": "cocontraction", "objective_params": dict(params)})
    assert info2.value.field == field


def test_objective_defaults_and_unknown_names() -> None:
    assert objectives.validate_params("cocontraction", {}) == {"lambda": 1.0}
    assert objectives.validate_params("cocontraction", {"lambda": 10}) == {"lambda": 10.0}
    assert TrialConfig().objective == "weighted"
    with pytest.raises(TrialConfigError, match="unknown objective 'nope'; accepted: cocontraction, weighted") as info:
        TrialConfig.from_dict({"objective": "nope"})
    assert info.value.field == "objective"
    with pytest.raises(TrialConfigError, match="unknown setting; accepted: none") as info:
        TrialConfig.from_dict({"objective_params": {"lambda": 1.0}})
    assert info.value.field == "objective_params.lambda"
    outs = objectives.get_spec("cocontraction").declared_outputs("mvc")
    assert [(o["name"], o["unit"]) for o in outs] == [("J", "MVC"), ("J_f", "MVC"), ("cocontraction", "MVC")]


# ------------------------------------------------------------------ the objective in protocol files
def test_protocol_files_name_the_objective_for_defaults_and_sets() -> None:
    from backend.protocols.schema import ProtocolError, parse_protocol

    doc = {"name": "cc", "defaults": {"objective": "cocontraction", "objective_params": {"lambda": 2}},
           "steps": [{"set": {"weights": [1, 5, 3, 5], "trials": 1}},
                     {"set": {"weights": [1, 5, 3, 5], "trials": 1, "objective": "weighted", "objective_params": {}}}]}
    plan = parse_protocol(doc).trial_plan()
    assert [(p["objective"], p["objective_params"]) for p in plan] == [
        ("cocontraction", {"lambda": 2.0}), ("weighted", {})]
    doc["steps"][0]["set"]["objective_params"] = {"lambda": 12}
    with pytest.raises(ProtocolError, match=r"steps\[0\]\.set\.objective_params\.lambda: 12\.0 out of range"):
        parse_protocol(doc)


def test_the_trial_result_carries_the_objectives_extra_outputs(sine_source: None) -> None:
    sess = _session()
    try:
        run = _trial(sess, objective="cocontraction", objective_params={"lambda": 0.0}, max_duration_s=4.0)
    finally:
        sess.close()
    ld, pm = ENV[MUSCLES.index("lateral_deltoid")], ENV[MUSCLES.index("pectoralis_major")]
    assert run.result["objective_outputs"]["cocontraction"] == pytest.approx(min(ld, pm), rel=0.01)
    assert run.summary()["objective"] == "cocontraction"
    assert run.summary()["objective_outputs"] == run.result["objective_outputs"]


# ------------------------------------------------------------------ the robot seam
LINKS_M = (0.35, 0.30, 0.15)
MASSES_KG = (1.5, 1.0, 0.5)  # point masses at the link ends
INERTIA = (0.15, 0.08, 0.02)  # kg·m², diagonal (a simple twin, not the full rigid-body dynamics)
G = 9.81
PLANAR_Q_DES = (0.3, 0.9, 0.6)


class PlanarModel:
    """A planar 3-link arm in the world x-z plane (z up): φ_k = q_1 + ... + q_k,
    x = Σ l_k cos φ_k, z = Σ l_k sin φ_k; point masses at the link ends."""

    n_joints = 3

    def fk(self, q: np.ndarray) -> np.ndarray:
        phi = np.cumsum(q)
        return np.array([float(np.dot(LINKS_M, np.cos(phi))), 0.0, float(np.dot(LINKS_M, np.sin(phi)))])

    def jacobian(self, q: np.ndarray) -> np.ndarray:
        phi = np.cumsum(q)
        lx = -np.asarray(LINKS_M) * np.sin(phi)
        lz = np.asarray(LINKS_M) * np.cos(phi)
        jac = np.zeros((3, 3))
        for i in range(3):
            jac[0, i] = lx[i:].sum()
            jac[2, i] = lz[i:].sum()
        return jac

    def gravity(self, q: np.ndarray) -> np.ndarray:
        # τ_i = ∂V/∂q_i, V = g Σ_k m_k z_k, z_k = Σ_{j<=k} l_j sin φ_j
        c = np.asarray(LINKS_M) * np.cos(np.cumsum(q))
        return np.array([G * sum(MASSES_KG[k] * c[i:k + 1].sum() for k in range(i, 3)) for i in range(3)])


class PlanarArm(Robot):
    """The arm's twin on the rig's clock: I·q̈ = τ − g(q) − b·q̇ + Jᵀ F_hand, where a hand pulls the
    tool round a 3 cm circle at 0.5 Hz (a spring, 200 N/m) so the joints move."""

    n_joints = 3

    def __init__(self, clock: Any) -> None:
        self.clock = clock
        self.model = PlanarModel()
        self.q = np.array(PLANAR_Q_DES)
        self.dq = np.zeros(3)
        self.tau = np.zeros(3)
        self.p0 = self.model.fk(self.q)
        self._t = 0.0

    def configure(self) -> None:
        self.state = DeviceState.INACTIVE

    def activate(self) -> None:
        self.state = DeviceState.ACTIVE
        self._t = self.clock.now()

    def deactivate(self) -> None:
        self.state = DeviceState.INACTIVE

    def close(self) -> None:
        self.state = DeviceState.CLOSED

    def read(self) -> tuple[IoStatus, RobotState]:
        dt = 1.0 / 2000.0
        while self._t + dt <= self.clock.now() + 1e-12:
            self._t += dt
            w = 2.0 * math.pi * 0.5 * self._t
            target = self.p0 + 0.03 * np.array([math.cos(w) - 1.0, 0.0, math.sin(w)])
            f_hand = 200.0 * (target - self.model.fk(self.q))
            ddq = (self.tau - self.model.gravity(self.q) - 0.5 * self.dq
                   + self.model.jacobian(self.q).T @ f_hand) / np.asarray(INERTIA)
            self.dq = self.dq + dt * ddq
            self.q = self.q + dt * self.dq
        return IoStatus.OK, RobotState(self.q.copy(), self.dq.copy(), self._t)

    def write(self, tau_nm: np.ndarray) -> IoStatus:
        if self.state is not DeviceState.ACTIVE:
            return IoStatus.ERROR
        self.tau = np.array(tau_nm, dtype=float)
        return IoStatus.OK


def make_planar_rig(clock: Any) -> Rig:
    """The throwaway robot's module: its factory (a robot, its model, where the display plane is)."""
    model = PlanarModel()
    plane = DisplayPlane(center_w=model.fk(np.array(PLANAR_Q_DES)), u_w=np.array([1.0, 0.0, 0.0]),
                         v_w=np.array([0.0, 0.0, 1.0]))
    return Rig("planar3", PlanarArm(clock), SineEmg(1.0, clock, FS), robot_model=model,
               display_plane=plane, q_des=np.array(PLANAR_Q_DES))


PLANAR_SETTINGS = dict(kp=(40.0, 30.0, 15.0), kd=(2.0, 1.2, 0.4),
                       safety=SafetyLimits(tau_limit_nm=(30.0, 20.0, 10.0), dq_fault_rad_s=(3.0, 3.0, 3.0)))


@pytest.fixture
def planar_robot() -> Iterator[None]:
    # the one line that adds a robot:
    rig_registry.register(RigKind("planar3", make_planar_rig, n_joints=3, help="planar 3-link test arm"))
    yield
    rig_registry.unregister("planar3")


def test_robot_seam_a_registered_3_joint_arm_runs_a_headless_trial(planar_robot: None, tmp_path: Any) -> None:
    from backend.cli import _write_rows

    assert rig_registry.rig_joint_count("planar3") == 3 and rig_registry.rig_joint_count("sim") == 4
    sess = HeadlessSession(rig="planar3", settings=TickSettings(**PLANAR_SETTINGS), settle_s=1.0)
    try:
        # the default exercise resists the hand: its force goes through the tick's Jᵀ F on 3 joints
        run = _trial(sess, max_duration_s=4.0, exercise="resist")
    finally:
        sess.close()
    lay = run.layout
    assert lay.n_joints == 3 and lay == telemetry.layout(3, 0)
    assert run.rows.shape[1] == telemetry.ROW_WIDTH - 3
    for name in telemetry.JOINT_FIELDS:
        assert lay.fields[name].stop - lay.fields[name].start == 3
    q = run.column("q_rad")
    assert q.shape == (run.rows.shape[0], 3)
    assert np.ptp(q, axis=0).min() > 0.01  # the hand moved every joint
    # the end-effector in the rows is the planar arm's analytic forward kinematics
    l1, l2, l3 = LINKS_M
    a1, a12, a123 = q[:, 0], q[:, 0] + q[:, 1], q.sum(axis=1)
    x = l1 * np.cos(a1) + l2 * np.cos(a12) + l3 * np.cos(a123)
    z = l1 * np.sin(a1) + l2 * np.sin(a12) + l3 * np.sin(a123)
    c = PlanarModel().fk(np.array(PLANAR_Q_DES))
    np.testing.assert_allclose(run.column("p_m"), np.column_stack([x - c[0], z - c[2]]), atol=1e-12)
    assert np.isfinite(run.column("J")).all() and np.isfinite(run.column("tau_nm")).all()
    assert (run.column("trial_id") == run.trial_id).all()
    faults = int(SafetyFlag.ESTOP | SafetyFlag.VELOCITY_FAULT | SafetyFlag.WORKSPACE_FAULT | SafetyFlag.ROBOT_FAULT)
    assert not (run.column("flags").astype(np.int64) & faults).any()
    assert run.result["telemetry"]["n_joints"] == 3
    np.testing.assert_array_equal(run.column("weights"), np.tile([1.0, 5.0, 3.0, 5.0], (q.shape[0], 1)))
    # the export names three joints of each kind and holds the rows as recorded
    out = tmp_path / "rows.csv"
    _write_rows(out, run.rows, run.layout)
    header = out.read_text().splitlines()[0].split(",")
    assert [h for h in header if h.startswith("q") and h.endswith("_rad")] == ["q1_rad", "q2_rad", "q3_rad"]
    assert "tau4_nm" not in header and len(header) == run.rows.shape[1]
    back = np.loadtxt(out, delimiter=",", skiprows=1)
    np.testing.assert_allclose(back[:, header.index("q3_rad")], q[:, 2], rtol=1e-8)


def test_robot_seam_gains_and_limits_must_match_the_joint_count(planar_robot: None) -> None:
    from backend.rt.tick import Tick
    from core.clock import VirtualClock

    rig = rig_registry.make_rig("planar3", clock=VirtualClock())
    with pytest.raises(ConfigurationError, match=r"TickSettings\.kp has 4 values but the robot PlanarArm has 3 joints"):
        Tick(rig, TickSettings())
    bad = {**PLANAR_SETTINGS, "safety": SafetyLimits()}
    with pytest.raises(ConfigurationError, match=r"TickSettings\.safety\.tau_limit_nm has 4 values .* 3 joints"):
        Tick(rig, TickSettings(**bad))
    rig.robot.n_joints = 2  # a driver that disagrees with its model
    with pytest.raises(ConfigurationError, match=r"rig\.robot\.n_joints \(2, PlanarArm\) differs"):
        Tick(rig, TickSettings(**PLANAR_SETTINGS))
    with pytest.raises(rig_registry.RigSpecError, match=r"unknown option 'x' for rig 'planar3'"):
        rig_registry.parse_rig_spec("planar3:x=1")


def test_the_generic_joint_path_gives_the_wams_numbers() -> None:
    from backend.rt.tick import _jdq
    from hardware.wam.model import WamModel

    model = WamModel()
    rng = np.random.default_rng(3)
    for _ in range(200):
        q, dq = rng.uniform(-1.5, 1.5, 4), rng.uniform(-2.0, 2.0, 4)
        j0, j1, j2 = model.jacobian(q).tolist()
        d0, d1, d2, d3 = dq.tolist()
        unrolled = (j0[0] * d0 + j0[1] * d1 + j0[2] * d2 + j0[3] * d3,
                    j1[0] * d0 + j1[1] * d1 + j1[2] * d2 + j1[3] * d3,
                    j2[0] * d0 + j2[1] * d1 + j2[2] * d2 + j2[3] * d3)
        assert _jdq(j0, j1, j2, dq.tolist()) == unrolled  # bit for bit


def test_rig_kinds_are_unregistered_after_the_seam_test() -> None:
    assert "planar3" not in rig_registry.available_rigs()
    with pytest.raises(rig_registry.RigSpecError, match="unknown rig 'planar3'"):
        rig_registry.make_rig("planar3")


# ------------------------------------------------------------------ the telemetry layout
def test_the_default_layout_is_todays_column_for_column() -> None:
    today = (("t_s", 1), ("emg_v", 4), ("act_v", 4), ("J", 1), ("J_f", 1), ("theta_rad", 1),
             ("theta_hat_rad", 1), ("p_m", 2), ("p_des_m", 2), ("q_rad", 4), ("dq_rad_s", 4),
             ("tau_nm", 4), ("flags", 1), ("trial_id", 1), ("converged", 1), ("weights", 4))
    col, expected = 0, {}
    for name, w in today:
        expected[name] = slice(col, col + w)
        col += w
    assert expected == telemetry.FIELDS and telemetry.ROW_WIDTH == col == 36
    assert telemetry.layout(4, 0) is telemetry.DEFAULT_LAYOUT
    assert telemetry.COLUMN_NAMES[:2] == ("t_s", "emg_v[0]") and len(telemetry.COLUMN_NAMES) == 36
    two = telemetry.layout(2, 3)
    assert two.fields["tau_nm"] == slice(21, 23) and two.fields["obj_extra"] == slice(30, 33) and two.width == 33
    assert telemetry.layout_from_dict(two.to_dict()) == two
    with pytest.raises(ValueError, match="n_joints must be an integer >= 1"):
        telemetry.layout(0)


def test_an_objectives_extra_output_reaches_the_rows_and_the_export(sine_source: None, tmp_path: Any) -> None:
    from backend.cli import _write_rows

    sess = HeadlessSession(rig="sim:sine=1", fatigue=False, settle_s=1.0, settings=TickSettings(obj_extra_slots=2))
    try:
        run = _trial(sess, objective="cocontraction", objective_params={"lambda": 0.0}, max_duration_s=4.0)
        plain = _trial(sess, max_duration_s=2.0)  # the weighted J has no extras: the slots are NaN
    finally:
        sess.close()
    assert run.result["telemetry"]["obj_extra"] == ["cocontraction"]
    cc = run.column("cocontraction")
    ld, pm = ENV[MUSCLES.index("lateral_deltoid")], ENV[MUSCLES.index("pectoralis_major")]
    late = run.column("t_s") > 3.0
    np.testing.assert_allclose(cc[late], min(ld, pm), rtol=0.01)
    assert cc[-1] == run.result["objective_outputs"]["cocontraction"]
    assert np.isnan(run.rows[:, run.layout.fields["obj_extra"].start + 1]).all()  # the unused slot
    assert np.isnan(plain.rows[:, plain.layout.fields["obj_extra"]]).all()
    assert plain.result["telemetry"]["obj_extra"] == []
    # every field before the slots is where the 4-joint layout has it
    assert {k: v for k, v in run.layout.fields.items() if k != "obj_extra"} == telemetry.FIELDS
    out = tmp_path / "rows.csv"
    _write_rows(out, run.rows, run.layout, run.result["telemetry"]["obj_extra"])
    header = out.read_text().splitlines()[0].split(",")
    assert header[-2:] == ["cocontraction", "obj_extra2"]
    back = np.loadtxt(out, delimiter=",", skiprows=1)
    np.testing.assert_allclose(back[:, header.index("cocontraction")], cc, rtol=1e-8)


def test_a_rig_kind_by_module_path_and_the_rings_width_from_the_rig_string() -> None:
    from backend.rt.process import RtClient
    from core.clock import VirtualClock

    rig_registry.register(RigKind("planar3m", "tests.test_seams:make_planar_rig", n_joints=3))
    try:
        rig = rig_registry.make_rig("planar3m", clock=VirtualClock())
        assert isinstance(rig.robot, PlanarArm) and rig.robot.n_joints == 3
        # the server sizes the ring before the RT process builds the rig
        assert RtClient(rig="planar3m").layout == telemetry.layout(3, 0)
        assert RtClient(rig="planar3m", obj_extra_slots=2).layout.width == telemetry.ROW_WIDTH - 3 + 2
        assert RtClient(rig="sim").layout is telemetry.DEFAULT_LAYOUT
        with pytest.raises(ValueError, match="already defined"):
            rig_registry.register(RigKind("planar3m", make_planar_rig, n_joints=3))
        with pytest.raises(ValueError, match="n_joints must be an integer >= 1"):
            RigKind("arm0", make_planar_rig, n_joints=0)
    finally:
        rig_registry.unregister("planar3m")
    rig_registry.register(RigKind("liar", make_planar_rig, n_joints=4))  # its robot has 3
    try:
        with pytest.raises(rig_registry.RigSpecError, match="registered with 4 joints but its robot PlanarArm has n_joints = 3"):
            rig_registry.make_rig("liar", clock=VirtualClock())
    finally:
        rig_registry.unregister("liar")


def test_the_rt_process_carries_the_objectives_extra_output_to_the_recording(tmp_path: Any) -> None:
    """The live chain without HTTP: the server's ring sized with extra slots, the RT child's tick
    filling them with the co-contraction term, the recorder storing them, the export naming them."""
    import time

    from backend.api.routes.trials import export_columns, export_matrix
    from backend.db.models import Trial, TrialChunk
    from backend.db.recorder import (
        CHUNK_LAYOUT_EXTRA,
        CHUNK_WIDTH,
        TrialRecorder,
        iter_trial_samples,
    )
    from backend.db.session import Database, upgrade
    from backend.rt.process import RtClient

    url = f"sqlite:///{tmp_path / 'rt.db'}"
    upgrade(url)
    db = Database(url)
    with db.session() as s:
        tr = Trial(config={"objective": "cocontraction"}, weights=[1, 5, 3, 5], esc={}, max_duration_s=3.0)
        s.add(tr)
        s.flush()
        tid = tr.id
    client = RtClient(rig="sim", time_scale=2.0, block=4, realtime=False, ring_seconds=10.0,
                      obj_extra_slots=telemetry.OBJ_EXTRA_SLOTS)
    lay = client.layout
    assert lay == telemetry.layout(4, 2)
    rec = TrialRecorder(db.sessionmaker, layout=lay)
    client.start()
    try:
        cursor = client.write_count
        ack = client.send({"type": "start_trial", "config": {
            "trial_id": tid, "weights": [1, 5, 3, 5], "max_duration_s": 3.0, "stop_on_convergence": False,
            "mode": "fixed", "objective": "cocontraction", "objective_params": {"lambda": 1.0}}})
        assert ack["ok"], ack
        ended: dict[str, Any] | None = None
        deadline = time.monotonic() + 60.0
        while ended is None and time.monotonic() < deadline:
            time.sleep(0.1)
            rows, cursor, lost = client.read_new(cursor)
            assert lost == 0 and rows.shape[1] == lay.width
            rec.ingest(rows)
            ended = next((e for e in client.poll_events() if e["type"] == "trial_ended"), None)
        assert ended is not None, "the trial did not end"
        time.sleep(0.2)
        rows, cursor, _ = client.read_new(cursor)
        rec.ingest(rows)
    finally:
        client.shutdown()
    assert ended["result"]["telemetry"]["obj_extra"] == ["cocontraction"]
    rec.flush()
    with db.session() as s:
        versions = set(s.scalars(select_chunk_versions(TrialChunk, tid)))
        got = np.concatenate(list(iter_trial_samples(s, tid)))
    # the REST export's header comes from the first chunk's slots and the trial's objective
    from types import SimpleNamespace

    from backend.api.routes.trials import trial_extra_outputs
    assert trial_extra_outputs(SimpleNamespace(db=db), tid) == ("cocontraction",)  # type: ignore[arg-type]
    db.dispose()
    assert versions == {CHUNK_LAYOUT_EXTRA}
    assert got.shape[1] == CHUNK_WIDTH + 2 and len(got) == pytest.approx(3.0 * FS, abs=8)
    cc = got[:, CHUNK_WIDTH]
    assert np.isfinite(cc).all() and (cc >= 0.0).all() and cc.max() > 0.0  # min(ld, pm) envelopes
    assert np.isnan(got[:, CHUNK_WIDTH + 1]).all()
    assert cc[-1] == ended["result"]["objective_outputs"]["cocontraction"]
    header = [c for c, _ in export_columns(("cocontraction",))]
    np.testing.assert_array_equal(export_matrix(got, 1)[:, header.index("cocontraction")], cc)


def select_chunk_versions(model: Any, trial_id: int) -> Any:
    from sqlalchemy import select

    return select(model.layout_version).where(model.trial_id == trial_id)


def test_the_lsl_channels_and_the_ws_frame_read_the_extra_slots_by_the_layout() -> None:
    from types import SimpleNamespace

    from backend.api.ws import build_frame
    from hardware.lsl import TELEMETRY_CHANNELS, telemetry_channels, telemetry_columns

    lay = telemetry.layout(3, 2)
    assert telemetry_channels() == TELEMETRY_CHANNELS
    chans = telemetry_channels(lay)
    assert [c[0] for c in chans[-2:]] == ["obj_extra1", "obj_extra2"]
    cols = telemetry_columns(lay)
    assert list(cols[-2:]) == [lay.fields["obj_extra"].start, lay.fields["obj_extra"].start + 1]
    # the channels before the joints sit where the WAM's layout has them
    np.testing.assert_array_equal(cols[:-2], telemetry_columns())

    row = np.zeros(lay.width)
    f = lay.fields
    row[f["trial_id"].start] = 7.0
    row[f["converged"].start] = 1.0
    row[f["flags"].start] = float(SafetyFlag.ESC_HOLD)
    row[f["obj_extra"]] = [0.25, np.nan]
    row[f["J"].start] = 0.5
    snap = SimpleNamespace(trial=None, flags=0, estop=False, estop_reason=None, fault=None, rt_alive=True,
                           display_message=None)
    live = SimpleNamespace(layout=lay, snapshot=lambda: snap, ellipse_a_m=0.2, ellipse_b_m=0.06,
                           rt=SimpleNamespace(latest=lambda: row, timing=lambda: {}))
    frame = build_frame(live, 1)  # type: ignore[arg-type]
    assert frame["J"] == 0.5 and frame["converged"] is True and frame["obj_extra"] == [0.25, None]
    assert frame["safety"]["flags"] == ["ESC_HOLD"]


def test_the_reports_read_the_extra_slots_of_a_layout_2_chunk(tmp_path: Any) -> None:
    import zlib

    from backend.db.recorder import CHUNK_WIDTH, chunk_source_columns, decode_chunk, encode_rows
    from backend.reports import plot_trial
    from backend.session_report import chunk_to_rows

    lay = telemetry.layout(4, 2)
    rng = np.random.default_rng(0)
    rows = rng.uniform(0.0, 1e-3, (500, lay.width))
    rows[:, lay.fields["t_s"].start] = np.arange(500) / FS
    data = encode_rows(rows, chunk_source_columns(lay))
    assert len(zlib.decompress(data)) == 500 * (CHUNK_WIDTH + 2) * 8
    back = chunk_to_rows(decode_chunk(data, 500, layout_version=2))
    assert back.shape == (500, lay.width)
    np.testing.assert_array_equal(back[:, lay.fields["obj_extra"]], rows[:, lay.fields["obj_extra"]])
    np.testing.assert_array_equal(back[:, lay.fields["J"].start], rows[:, lay.fields["J"].start])
    assert (back[:, lay.fields["q_rad"]] == 0.0).all()  # joints are not recorded
    png = plot_trial(back, tmp_path / "t.png", layout=lay, obj_extra=("cocontraction",))
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
