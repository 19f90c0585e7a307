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
from backend.rt.trial import TrialConfig, TrialConfigError
from core.constants import MUSCLES
from core.telemetry import FIELDS
from hardware import emg_sources
from hardware.emg_sources import EmgSourceSpec
from hardware.interfaces import DeviceState, EmgSource, IoStatus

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
