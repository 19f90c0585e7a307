"""The tick's compiled path (backend/rt/fastpath.py, backend/rt/_kernels.py) against its Python path.

Both run with the other kernels on (:data:`core.jit.ENABLED`); only :attr:`Tick.compiled_path`
differs, so every row, event and reply must be equal bit for bit: the kernels repeat the
reference's operations in the same order. Scripts cover the classic and the model seeker,
blocks of 1 and 4, the warm-up before the seeker starts, convergence (stopping and not), a weight
change, invalid and missing EMG (the Python path takes those samples and the compiled path picks up
again), resist and assist exercises, a stop; a seeker and an objective that offer no kernel run
on the Python path; a full-chain headless trial on the simulated rig. ``robot_law`` is also checked
call by call against the reference's ``_interaction_cycle`` and ``compute_into`` on random states,
saturation and non-finite torques included.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
import pytest

from backend.control.seekers import SeekerSpec, register, unregister
from backend.rt.tick import Tick, TickSettings
from core import jit
from core.geometry import DisplayPlane
from hardware.interfaces import Rig
from tests.rt.test_tick import CENTER, FakeDisplay, FakeModel, FakeRobot, LandscapeEmg

pytest.importorskip("numba")

# two objective extra-output slots (the live server's layout): NaN unless the objective declares outputs
SETTINGS = dict(convergence_hold_s=1.5, convergence_band_rad=math.radians(25.0), obj_extra_slots=2)


def _tick(block: int) -> tuple[Tick, LandscapeEmg]:
    disp = FakeDisplay()
    emg = LandscapeEmg(disp)
    rig = Rig(name="fake", robot=FakeRobot(), emg=emg, display=disp, simulated=True,
              robot_model=FakeModel(), display_plane=DisplayPlane(center_w=CENTER), q_des=np.zeros(4))
    return Tick(rig, TickSettings(**SETTINGS), block=block), emg


def _clean(x: Any) -> Any:
    if isinstance(x, dict):
        return {k: _clean(v) for k, v in x.items() if k != "t_wall"}
    if isinstance(x, list | tuple):
        return [_clean(v) for v in x]
    return x


def _count_kernel_samples(monkeypatch: pytest.MonkeyPatch) -> list[int]:
    """A counter (``[n]``) of the samples the trial kernel runs, alone (``run_block``) or with the
    EMG chain in the same call (``run_fused``)."""
    from backend.rt import fastpath

    ran = [0]
    for name in ("run_block", "run_fused"):
        real = getattr(fastpath.TrialKernel, name)

        def counting(self: Any, *a: Any, real: Any = real) -> int:
            n = real(self, *a)
            ran[0] += max(n, 0)  # run_fused: -1 when a sample is out of range (nothing ran)
            return n

        monkeypatch.setattr(fastpath.TrialKernel, name, counting)
    return ran


def _script(compiled: bool, block: int, seeker: str, monkeypatch: pytest.MonkeyPatch,
            objective: str = "weighted") -> tuple[np.ndarray, list[Any], int]:
    """Run the script; (all rows, events and replies, samples the trial kernel ran)."""
    monkeypatch.setattr(Tick, "compiled_path", compiled)
    ran = _count_kernel_samples(monkeypatch)
    tick, emg = _tick(block)
    rows: list[np.ndarray] = []
    log: list[Any] = []

    def steps(seconds: float) -> None:
        for _ in range(int(round(seconds * 2000 / block))):
            tick.step()
            rows.append(tick.rows.copy())
            log.extend(_clean(tick.drain_events()))

    def cmd(c: dict[str, Any]) -> None:
        log.append(_clean(tick.command(c)))

    params = {"sweep_deg": 30.0} if seeker == "model" else {}
    esc = {"k": 4000.0, "omega_l": 0.5}
    steps(0.5)
    cmd({"type": "start_trial", "config": {"trial_id": 1, "weights": [1, 5, 3, 5], "theta0_rad": 1.4,
                                           "max_duration_s": 9.0, "stop_on_convergence": False,
                                           "seeker": seeker, "seeker_params": params, "esc": esc,
                                           "objective": objective}})
    steps(3.0)
    cmd({"type": "set_weights", "weights": [5, 1, 1, 3]})
    steps(0.7)
    emg.nan = True  # invalid samples: the Python path; the seeker holds
    steps(0.011)
    emg.nan = False
    steps(0.6)
    emg.dropout = True  # missing samples
    steps(0.0235)
    emg.dropout = False
    steps(6.0)  # to the end (max duration) and idle rows
    cmd({"type": "start_trial", "config": {"trial_id": 2, "weights": [1, 1, 1, 1], "theta0_rad": -0.7,
                                           "max_duration_s": 30.0, "stop_on_convergence": True,
                                           "seeker": seeker, "seeker_params": params, "esc": esc,
                                           "exercise": "resist", "objective": objective}})
    steps(12.0)  # converges and stops (or runs on)
    cmd({"type": "stop"})
    cmd({"type": "start_trial", "config": {"trial_id": 3, "weights": [3, 1, 5, 1], "theta0_rad": 0.2,
                                           "max_duration_s": 5.0, "stop_on_convergence": False,
                                           "seeker": seeker, "seeker_params": params, "esc": esc,
                                           "exercise": "assist", "objective": objective}})
    steps(3.0)
    cmd({"type": "stop"})
    steps(1.0)
    return np.concatenate(rows), log, ran[0]


@pytest.mark.parametrize(("seeker", "block"), [("classic", 4), ("model", 4), ("classic", 1), ("model", 1)])
def test_compiled_path_rows_events_and_replies_equal_the_python_path(seeker: str, block: int,
                                                                      monkeypatch: pytest.MonkeyPatch) -> None:
    if not jit.ENABLED:
        pytest.skip("kernels are off (MYOSEEK_KERNELS=0)")
    ref, ref_log, n_ref = _script(False, block, seeker, monkeypatch)
    fast, fast_log, n_fast = _script(True, block, seeker, monkeypatch)
    assert n_ref == 0 and n_fast > 0.8 * 15 * 2000  # the kernel ran most trial samples
    assert ref.shape == fast.shape
    bad = np.argwhere(~((ref == fast) | (np.isnan(ref) & np.isnan(fast))))
    assert bad.size == 0, f"first difference at row, column {bad[0].tolist()}"
    assert fast_log == ref_log
    types = [e.get("type") for e in ref_log if isinstance(e, dict)]
    assert types.count("trial_ended") == 3 and "converged" in types


class _Inert:
    uses_filtered_j = True

    def __init__(self, theta0: float) -> None:
        self.theta_hat = theta0
        self.holding = False
        self.n = 0

    def step(self, j: float, theta_applied_rad: float) -> float:
        self.n += 1
        return self.theta_hat + 0.2 * math.sin(self.n / 500.0)

    def estimate(self) -> None:
        return None


@pytest.mark.parametrize(("seeker", "objective"), [("inert_k", "weighted"), ("classic", "cocontraction")])
def test_a_seeker_or_objective_without_a_kernel_runs_on_the_python_path(
        seeker: str, objective: str, monkeypatch: pytest.MonkeyPatch) -> None:
    if not jit.ENABLED:
        pytest.skip("kernels are off (MYOSEEK_KERNELS=0)")
    register(SeekerSpec("inert_k", lambda ctx, p: _Inert(ctx.theta0_rad)))
    try:
        ref, ref_log, _ = _script(False, 4, seeker, monkeypatch, objective)
        fast, fast_log, n_fast = _script(True, 4, seeker, monkeypatch, objective)
    finally:
        unregister("inert_k")
    # the warm-up before the seeker starts is covered (weighted objective), the seeker is not
    assert n_fast < (3 * 3.0 * 2000 if objective == "weighted" else 1)  # 3 warm-up revolutions of <= 3 s
    assert np.array_equal(ref, fast, equal_nan=True)
    assert fast_log == ref_log


def _law_state(tick: Tick) -> tuple[Any, ...]:
    f = tick._fade
    return (tick.tau.tolist(), tick._sat_this_cycle, f.value, f.rate, f.active, tick._iwork, tick._iforce_max,
            tick._ip_prev, list(tick.interaction_force_uv), tick.controller.nonfinite)


@pytest.mark.parametrize("law", ["resist", "assist", "none"])
def test_robot_law_kernel_equals_the_reference_call_by_call(law: str) -> None:
    if not jit.ENABLED:
        pytest.skip("kernels are off (MYOSEEK_KERNELS=0)")
    from backend.control.robot import InteractionLaw

    tick, _ = _tick(4)
    tick.controller = type(tick.controller)(kp=np.array([0.0, 0.0, 600.0, 500.0]), kd=np.array([0.0, 0.0, 10.0, 2.5]),
                                            q_des=np.array([0.1, -0.2, 0.3, 0.4]), gravity=tick.model.gravity,
                                            tau_limit_nm=np.array([25.0, 20.0, 15.0, 15.0]))
    rng = np.random.default_rng(1)
    n_checked = 0
    for i in range(3000):
        if law == "resist":
            tick._ilaw = InteractionLaw("resist", damping=float(rng.uniform(0, 80)), hard_cap_n=20.0)
        elif law == "assist":
            tick._ilaw = InteractionLaw("assist", stiffness=float(rng.uniform(0, 400)), cap_n=float(rng.uniform(1, 30)),
                                        far_m=float(rng.uniform(0.02, 0.2)), hard_cap_n=20.0)
        else:
            tick._ilaw = InteractionLaw()
        tick.q[:] = rng.normal(0.0, 0.3, 4)
        tick.dq[:] = rng.normal(0.0, 1.0 if i % 3 else 20.0, 4)  # every third: saturating torques
        if i % 97 == 0:
            tick.dq[2] = math.inf  # a non-finite torque: the kernel refuses, the reference handles it
        tick._p_uv_l = rng.normal(0.0, 0.1, 2).tolist()
        tick._p_des_l = rng.normal(0.0, 0.1, 2).tolist()
        tick._fade.value = float(rng.choice([0.0, rng.uniform(0, 1), 1.0]))
        tick._fade.rate = float(rng.choice([0.0, 0.01, -0.01, 0.5]))
        tick._fade.active = bool(rng.integers(0, 2)) or tick._fade.value > 0.0
        tick._iwork = float(rng.uniform(0, 5))
        tick._iforce_max = float(rng.uniform(0, 10))
        tick._ip_prev = tuple(rng.normal(0.0, 0.1, 2).tolist())
        tick.interaction_force_uv = rng.normal(0.0, 3.0, 2).tolist() if i % 4 else [0.0, 0.0]
        if i % 5 == 0:
            tick.controller.engage_from(rng.normal(0.0, 0.3, 4))
            tick.controller.set_engage_fraction(float(rng.uniform(0, 1)))
        else:
            tick.controller.set_engage_fraction(1.0)
        use_fade = tick._fade.active
        before = _law_state(tick)
        saved = (tick._fade.value, tick._fade.rate, tick._fade.active, tick._iwork, tick._iforce_max,
                 tick._ip_prev, list(tick.interaction_force_uv))
        ok = tick._law_kernel(use_fade)
        fast = _law_state(tick)
        if not ok:
            assert fast == before  # nothing changed
        (tick._fade.value, tick._fade.rate, tick._fade.active, tick._iwork, tick._iforce_max,
         tick._ip_prev, fu_fv) = saved
        tick.interaction_force_uv = fu_fv
        if use_fade:
            tick._interaction_cycle(p_des_uv=tick._p_des_l)
        else:
            tick._sat_this_cycle = tick.controller.compute_into(tick.q, tick.dq, tick.tau)
        if ok:
            assert fast == _law_state(tick), i
            n_checked += 1
    assert n_checked > 2800


def test_full_chain_headless_trial_is_bit_identical(monkeypatch: pytest.MonkeyPatch) -> None:
    """The simulated rig (subject, arm, the resist exercise's interaction), the model seeker: the
    trial kernel and the compiled law bit-identical to the Python path; the compiled robot cycle
    (its own kinematics, tests/rt/test_tick_cycle_kernel.py) within 1e-9 of each column's scale,
    with the same events and result to rounding."""
    if not jit.ENABLED:
        pytest.skip("kernels are off (MYOSEEK_KERNELS=0)")
    from backend.rt.runner import HeadlessSession

    ran = _count_kernel_samples(monkeypatch)
    cycles = [0]
    real_cycle = Tick._cycle_kernel

    def counting_cycle(self: Any) -> int:
        code = real_cycle(self)
        cycles[0] += code == 0
        return code

    monkeypatch.setattr(Tick, "_cycle_kernel", counting_cycle)
    out = []
    for compiled, cycle in ((False, False), (True, False), (True, True)):
        monkeypatch.setattr(Tick, "compiled_path", compiled)
        monkeypatch.setattr(Tick, "compiled_cycle", cycle)
        sess = HeadlessSession(subject="default", seed=5, settle_s=1.0)
        try:
            run = sess.run_trial({"weights": [1, 5, 3, 5], "max_duration_s": 14.0, "theta0_rad": 0.3,
                                  "stop_on_convergence": False, "exercise": "resist"})
        finally:
            sess.close()
        out.append(run)
    ref, fast, cyc = out
    assert ran[0] > 2 * 0.9 * 14.0 * 2000  # the compiled runs took the kernel path
    assert cycles[0] > 0.9 * 14.0 * 500  # the last run took the compiled robot cycle
    assert ref.rows is not None and fast.rows is not None and cyc.rows is not None
    assert np.array_equal(ref.rows, fast.rows, equal_nan=True)
    assert _clean(fast.result) == _clean(ref.result)
    assert _clean(fast.events) == _clean(ref.events)
    assert cyc.rows.shape == ref.rows.shape
    scale = 1.0 + np.abs(ref.rows).max(axis=0)
    assert (np.abs(cyc.rows - ref.rows) <= 1e-9 * scale).all()
    flags = tick_flags_column()
    assert np.array_equal(cyc.rows[:, flags], ref.rows[:, flags])
    assert _near(_clean(cyc.events), _clean(ref.events)) and _near(_clean(cyc.result), _clean(ref.result))


def tick_flags_column() -> int:
    from core.telemetry import FIELDS

    return FIELDS["flags"].start


def _near(got: Any, want: Any) -> bool:
    """Equal, floats within 1e-9 relative."""
    if isinstance(want, dict):
        return isinstance(got, dict) and got.keys() == want.keys() and all(_near(got[k], want[k]) for k in want)
    if isinstance(want, list | tuple):
        return len(got) == len(want) and all(_near(g, w) for g, w in zip(got, want, strict=True))
    if isinstance(want, float) and not isinstance(want, bool):
        if math.isnan(want):
            return isinstance(got, float) and math.isnan(got)
        return isinstance(got, float) and abs(got - want) <= 1e-9 * (1.0 + abs(want))
    return bool(got == want)
