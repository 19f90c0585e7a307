"""The simulated rig's fused period (``SimRobot._fused_period``, ``hardware.sim._rig_kernels``)
against the unfused kernels path (``hardware.sim.rig.FUSED`` off): bit-identical, through the
cases it hands back (gravity support, a bad torque, an effort override, a joint stop, a broken
force, a reset, EMG faults, the kernels switched off mid-run)."""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import Any

import numpy as np
import pytest

from core import jit
from hardware.interfaces import DeviceState, IoStatus
from hardware.sim import rig as rigmod
from hardware.sim.rig import SimFaults
from tests.doubles import started_sim_rig

pytestmark = pytest.mark.skipif(not jit.ENABLED, reason="the fused period needs the kernels")

Step = Callable[[Any, int], None]


def _make(fused: bool, **kw: Any) -> Any:
    return started_sim_rig(fused, 3, **kw)


def _run(fused: bool, n: int, event: Step | None = None, **kw: Any) -> dict[str, Any]:
    """A scripted session: a moving target, a PD about the start pose plus gravity, the EMG read
    every period; ``event(rig, i)`` before period ``i``. Returns the traces."""
    rig = _make(fused, **kw)
    r = rig.robot
    q0 = r.sim_state.q.copy()
    out: dict[str, list[Any]] = {k: [] for k in ("q", "dq", "t", "f", "emg", "st", "act", "rs")}
    for i in range(n):
        if event is not None:
            event(rig, i)
        c = 0.6 * i * 0.002
        rig.display.show(0.0, np.array([0.12 * math.cos(c), 0.06 * math.sin(c)]), 0.0)
        status, st = r.read()
        out["rs"].append(status.name)
        q, dq = st.q_rad.copy(), st.dq_rad_s.copy()
        tau = r.model.gravity(q) + 30.0 * (q0 - q) - 2.0 * dq
        out["st"].append(r.write(tau).name)
        out["q"].append(r.sim_state.q.copy())
        out["dq"].append(r.sim_state.dq.copy())
        out["t"].append(r.sim_time_s)
        out["f"].append(np.array(r.hand_force_w, dtype=float))
        _, x = rig.emg.read()
        out["emg"].append(x.copy())
        out["act"].append(rig.subject.activations)
    res: dict[str, Any] = {k: v for k, v in out.items()}
    res["emg"] = np.concatenate(res["emg"]) if res["emg"] else np.zeros((0, 4))
    res["state"] = r.state.name
    res["fault"] = r.fault_reason()
    res["refused"] = r.refused_writes
    res["subject"] = (rig.subject.intent_capped, rig.subject.infeasible_count,
                      rig.subject.adaptation, rig.subject.force_w.tolist())
    return res


def _same(a: dict[str, Any], b: dict[str, Any]) -> None:
    for key in ("q", "dq", "f", "act"):
        np.testing.assert_array_equal(np.array(a[key]), np.array(b[key]), err_msg=key)
    np.testing.assert_array_equal(a["emg"], b["emg"])
    for key in ("t", "st", "rs", "state", "fault", "refused", "subject"):
        assert repr(a[key]) == repr(b[key]), key  # repr: NaN equal to NaN


def _both(n: int, event: Step | None = None, **kw: Any) -> tuple[dict[str, Any], dict[str, Any]]:
    fused = _run(True, n, event, **kw)
    plain = _run(False, n, event, **kw)
    _same(fused, plain)
    return fused, plain


def _counting(monkeypatch: pytest.MonkeyPatch) -> list[int]:
    rigmod._load_rig_kernel()
    n = [0]
    inner = rigmod._rig_period

    def counted(*a: Any) -> int:
        n[0] += 1
        return int(inner(*a))

    monkeypatch.setattr(rigmod, "_rig_period", counted)
    return n


def test_fused_period_is_bit_identical_and_runs(monkeypatch: pytest.MonkeyPatch) -> None:
    # 1500 periods: 375 muscle updates, several 128 ms EMG noise blocks
    n = _counting(monkeypatch)
    fused = _run(True, 1500)
    runs = n[0]
    plain = _run(False, 1500)
    assert n[0] == runs  # the unfused robot never calls it
    _same(fused, plain)
    assert runs >= 1490
    assert fused["emg"].shape == (6000, 4)


def test_gravity_support_bad_torque_reset_and_displace() -> None:
    def event(rig: Any, i: int) -> None:
        r = rig.robot
        if i == 200:
            r.deactivate()  # gravity support only (ERROR) from here
        elif i == 300:
            r.activate()
        elif i == 400:
            r.write(np.array([0.0, math.nan, 0.0, 0.0]))  # refused: gravity support
            r.write(np.array([1.0, 2.0, 3.0]))
            r.write(np.zeros(4, dtype=np.float32))  # not float64: the unfused checks
            r.write([0.0, 0.0, 0.0, 0.0])
        elif i == 500:
            r.displace(r.sim_state.q + 0.01)
        elif i == 650:
            r.reset_state(seed=4)

    fused, _ = _both(900, event)
    assert "ERROR" in fused["st"] and fused["refused"] >= 102


def test_effort_override_and_release_hand_back() -> None:
    def event(rig: Any, i: int) -> None:
        if i == 100:
            rig.subject.set_effort_override("biceps_brachii", 0.6)
        elif i == 300:
            rig.subject.set_effort_override(None)

    _both(700, event)


def test_joint_stop_and_broken_force(monkeypatch: pytest.MonkeyPatch) -> None:
    rigmod._load_rig_kernel()
    codes: list[int] = []
    inner = rigmod._rig_period

    def recorded(*a: Any) -> int:
        codes.append(int(inner(*a)))
        return codes[-1]

    monkeypatch.setattr(rigmod, "_rig_period", recorded)

    def event(rig: Any, i: int) -> None:
        r = rig.robot
        if i == 100:
            q = r.sim_state.q.copy()
            q[3] = r.model.q_max[3] - 0.1  # moving into the stop: the compiled step gives up
            r.displace(q, np.array([0.0, 0.0, 0.0, 20.0]))
        elif i == 400:
            from hardware.sim import _subject_kernels as sk

            s = rig.subject
            if s._trk_live:
                s._trk[sk.K] = math.nan  # the subject's force turns NaN: FAULT
            s._k = math.nan

    fused, _ = _both(500, event)
    assert fused["state"] == "FAULT" and "invalid hand force" in (fused["fault"] or "")
    assert {0, 2, 3} <= set(codes)  # stepped, broken force, near the stop


def test_emg_faults_and_a_full_ring() -> None:
    faults = SimFaults(emg_nan_s=(0.3, 0.4), emg_dropout_s=(0.5, 0.55))
    _both(400, None, faults=faults)

    def no_reads(rig: Any, i: int) -> None:
        if i < 300:
            rig.emg.read = lambda max_samples=None: (IoStatus.OK, np.zeros((0, 4)))

    _both(400, no_reads, emg_buffer_s=0.1)  # the ring wraps and overflows


def test_kernels_switched_off_mid_run(monkeypatch: pytest.MonkeyPatch) -> None:
    def event(rig: Any, i: int) -> None:
        if i == 150:
            jit.ENABLED = False
        elif i == 300:
            jit.ENABLED = True

    try:
        fused = _run(True, 450, event)
    finally:
        jit.ENABLED = True
    plain = _run(False, 450, event)
    jit.ENABLED = True
    _same(fused, plain)


def test_read_hands_out_arrays_of_its_own() -> None:
    rig = _make(True)
    r = rig.robot
    tau = r.model.gravity(r.sim_state.q)
    for _ in range(5):
        r.read()
        r.write(tau)
    assert r._cur is not None and r._cur_spare  # the fused period ran: its state, a read copy
    held = [r.read()[1] for _ in range(3)]  # the copy, then materialized reads
    q_held = [h.q_rad.copy() for h in held]
    for _ in range(20):  # later periods, fused, do not write what a caller holds
        r.write(tau + 0.5)
        r.read()
        rig.emg.read()
    for h, q in zip(held, q_held, strict=True):
        np.testing.assert_array_equal(h.q_rad, q)
        assert not np.shares_memory(h.q_rad, r.sim_state.q)
    r.write(tau)
    _, a = r.read()
    _, b = r.read()
    q = r.sim_state.q.copy()
    assert a.q_rad is not b.q_rad and not np.shares_memory(a.q_rad, r.sim_state.q)
    np.testing.assert_array_equal(a.q_rad, q)
    np.testing.assert_array_equal(b.q_rad, q)
    a.q_rad[:] = 0.0
    a.dq_rad_s[:] = 0.0
    np.testing.assert_array_equal(r.sim_state.q, q)
    np.testing.assert_array_equal(b.q_rad, q)
    assert r.state is DeviceState.ACTIVE


def test_recycled_outputs_not_held() -> None:
    """The fused period writes its output into an earlier one only when nothing else holds that
    (SimRobot._out_free): the hand force, the subject's force, a read state and the sim state a
    caller keeps, each of them views of a period's output, keep their values while the periods
    that follow recycle the outputs nobody holds."""
    rig = _make(True)
    r = rig.robot
    tau = r.model.gravity(r.sim_state.q)
    for _ in range(5):
        r.read()
        r.write(tau)
        rig.emg.read()
    held = []
    for i in range(40):
        r.write(tau + 0.01 * (i % 5))
        st = r.read()[1]
        rig.emg.read()
        if i % 9 == 0:
            held.append((r.hand_force_w, rig.subject._force_w, st.q_rad, st.dq_rad_s))
            held.append((r.sim_state.q,))
        assert r._out_free is None or r._out_free is not r._cur
    assert r._out_free is not None  # outputs nobody held were recycled
    copies = [[a.copy() for a in h] for h in held]
    for i in range(40):
        r.write(tau - 0.02 * (i % 3))
        r.read()
        rig.emg.read()
    for h, c in zip(held, copies, strict=True):
        for a, b in zip(h, c, strict=True):
            np.testing.assert_array_equal(a, b)
            assert r._out_free is None or not np.shares_memory(a, r._out_free)


def test_deferred_view_stored_as_see_would() -> None:
    """SimDisplay.show leaves the view to the next fused period's kernel (SimSubject._pv);
    every other order of calls stores it first: two shows in one period, the same instant
    again, time going back (a new stream), a non-array target, a float32 one, three numbers, a
    reset and the unfused period after a displace. Bit-identical with the unfused rig, which stores it at once."""
    def event(rig: Any, i: int) -> None:
        r, d = rig.robot, rig.display
        if i % 7 == 3:
            d.show(0.0, np.array([0.01 * i % 0.1, -0.02]), 0.0)  # then _run's show: two
        elif i == 150:
            r._t_view -= 0.5  # the view's time goes back: a new stream
            d.show(0.0, np.array([0.05, 0.01]), 0.0)
        elif i == 220:
            d.show(0.0, [0.03, 0.02], 0.0)  # a list: see() at once
        elif i == 240:
            d.show(0.0, np.array([0.031, 0.021], dtype=np.float32), 0.0)  # deferred too
        elif i == 260:
            d.show(0.0, np.array([0.032, 0.022, 9.0]), 0.0)  # three numbers: see() at once
        elif i == 300:
            r.displace(r.sim_state.q + 0.002)  # the next period unfused: step() reads the views
        elif i == 400:
            d.show(0.0, np.array([0.04, 0.0]), 0.0)
            r.reset_state(seed=5)  # the deferred view goes with the views the reset clears
        if i % 11 == 5:
            r.write(r.model.gravity(r.sim_state.q))  # an extra period: the same instant again

    fused, _ = _both(600, event)
    assert fused["state"] == "ACTIVE"


def test_emg_read_hands_out_blocks_of_its_own() -> None:
    """The steady EMG read hands out the rows of the subject's chunk the period's samples were
    copied from (SimEmg._fresh), not the ring: a caller scribbling over its block changes no
    later block, and a held block is never written again; the stream equals the unfused one."""
    rigs = [_make(True), _make(False)]
    blocks: list[list[np.ndarray]] = [[], []]
    held: list[tuple[np.ndarray, np.ndarray]] = []
    views = 0
    for i in range(700):
        for k, rig in enumerate(rigs):
            r = rig.robot
            c = 0.6 * i * 0.002
            rig.display.show(0.0, np.array([0.12 * math.cos(c), 0.06 * math.sin(c)]), 0.0)
            _, st = r.read()
            r.write(r.model.gravity(st.q_rad) + 20.0 * (r.sim_state.q - st.q_rad))
            _, x = rig.emg.read()
            blocks[k].append(x.copy())
            if k == 0:
                assert not np.shares_memory(x, rig.emg._ring)
                views += x.base is not None and not x.flags.owndata
                if i % 3 == 0:
                    x[:] = np.nan  # the caller's to scribble on
                elif i % 3 == 1:
                    held.append((x, x.copy()))
    assert views >= 600  # the view path is the steady case
    np.testing.assert_array_equal(np.concatenate(blocks[0]), np.concatenate(blocks[1]))
    for x, x0 in held:
        np.testing.assert_array_equal(x, x0)


def test_muscle_update_in_one_call_equals_the_two_kernels(monkeypatch: pytest.MonkeyPatch) -> None:
    """SimSubject._muscle_fused (_rig_kernels.muscle_period) against _arm_compiled then
    _muscle_compiled, with the constants' sources reassigned mid-run (they are rebuilt)."""
    from hardware.sim.subject import SimSubject

    def event(rig: Any, i: int) -> None:
        s = rig.subject
        if i == 400:
            s._fatigue.fatigue_rate = s._fatigue.fatigue_rate * 200.0
        elif i == 600:
            # fatigue frozen: the kernel leaves the compartments (views of its results buffers)
            # as they are while the other results alternate between the two buffers
            s.set_fatigue_enabled(False)
        elif i == 700:
            s.set_fatigue_enabled(True)
        elif i == 800:
            s._emg.gains_v = s._emg.gains_v * 1.5

    fused = _run(True, 1200, event)

    def two_calls(self: Any, t: float, dt: float, hx: float, hy: float, hz: float,
                  force_w: np.ndarray, *ring_args: Any) -> bool:
        # the fused period's ring arguments (a muscle-update period's EMG) are ignored: its EMG
        # then goes through SimSubject.emg and SimEmg.push_from
        st = self._arm_compiled(dt, hx, hy, hz, force_w)
        return bool(self._muscle_compiled(t, st[0], st[1], dt))

    monkeypatch.setattr(SimSubject, "_muscle_fused", two_calls)
    plain = _run(True, 1200, event)
    _same(fused, plain)



def test_muscle_update_period_emg_goes_into_the_ring_in_the_muscle_kernel(
        monkeypatch: pytest.MonkeyPatch) -> None:
    """A muscle-update period's EMG is written by _rig_kernels.muscle_emg_period (most muscle
    updates; the rest, a noise block about to end, go through emg/push_from), bit-identical to
    the unfused path; called through its compiled entry point (SimSubject._muscle_fused's
    arrays of the certain types) but for the first update after a reset."""
    import hardware.sim.subject as subjmod
    from hardware.sim._rig_kernels import muscle_emg_period, muscle_period

    calls = [0, 0]
    mp_ep, mep_ep = subjmod._muscle_entries()

    def counted(*a: Any) -> Any:
        calls[0] += 1
        return muscle_emg_period(*a)

    def counted_ep(*a: Any) -> Any:
        calls[1] += 1
        return mep_ep(*a)

    monkeypatch.setattr(subjmod, "_muscle_period", muscle_period)
    monkeypatch.setattr(subjmod, "_muscle_emg_period", counted)
    monkeypatch.setattr(subjmod, "_muscle_period_ep", mp_ep)
    monkeypatch.setattr(subjmod, "_muscle_emg_period_ep", counted_ep)
    _both(800)
    assert calls[1] > 100  # ~200 muscle updates in 800 periods, most of them this way
    assert calls[0] <= 2


def test_muscle_update_entry_point_only_for_checked_arrays(
        monkeypatch: pytest.MonkeyPatch) -> None:
    """SimSubject._muscle_fused calls the muscle kernels' entry points only with state arrays
    it checked (_entry_arrays_ok) or made: a reassigned state array is checked again before
    the next update, one that fails the check goes through the dispatcher; bit-identical with
    the unfused rig either way. _entry_arrays_ok refuses every other array type."""
    import hardware.sim.subject as subjmod

    ok = subjmod._entry_arrays_ok
    v = np.zeros(4)
    assert ok((v, np.zeros((3, 4))), (1, 2))
    ro = v.copy()
    ro.setflags(write=False)
    for bad, nd in ((v.astype(np.float32), 1), (np.zeros(8)[::2], 1), (ro, 1), (v, 2),
                    ([0.0] * 4, 1), (np.zeros((4, 8))[:, ::2], 2)):
        assert not ok((v, bad), (1, nd))
    checked: list[int] = []
    refuse = [False]

    def counted(arrays: Any, ndims: Any) -> bool:
        checked.append(len(arrays))
        return not refuse[0] and ok(arrays, ndims)

    monkeypatch.setattr(subjmod, "_entry_arrays_ok", counted)
    marks: dict[int, int] = {}

    def event(rig: Any, i: int) -> None:
        s = rig.subject
        marks[i] = len(checked)
        if i == 100:
            s._act.a = s._act.a.copy()  # a new array (the same type): checked again
        elif i == 200:
            s._fatigue.m_f = s._fatigue.m_f.copy()
        elif i == 300:
            refuse[0] = True  # the dispatcher from now on (every update checks again)
            s._ch_cur = s._ch_cur.copy()

    fused = _run(True, 400, event)
    # no check between two updates that reassign nothing, but for the noise floor (a new
    # array per noise block, every 256 samples)
    assert marks[100] - marks[40] <= 2
    assert marks[200] - marks[100] >= 1 and marks[300] - marks[200] >= 1
    assert marks[399] - marks[300] >= 20
    plain = _run(False, 400, event)
    _same(fused, plain)


def test_muscle_update_takes_a_changed_activation_time_constant() -> None:
    """The muscle update keeps its dt-dependent factors per dt (SimSubject._dt_factors): a
    reassigned activation time constant is taken at the next update, as without that cache
    (the cache dropped at the change), and it changes the activations."""

    def change(drop: bool) -> Step:
        def event(rig: Any, i: int) -> None:
            if i == 200:
                rig.subject._act.tau_act_s = 0.03
                if drop:
                    rig.subject.__dict__.pop("_dt_src", None)
        return event

    kept = _run(True, 400, change(False))
    dropped = _run(True, 400, change(True))
    _same(kept, dropped)
    unchanged = _run(True, 400)
    assert not np.array_equal(np.array(kept["act"]), np.array(unchanged["act"]))
