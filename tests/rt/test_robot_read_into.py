"""Robot.read_into, the tick's robot read (issue 12): the ABC's default (read() and the copies)
for any driver, and the simulated robot's steady case, which copies the fused period's read copy
without making the RobotState: the same values, statuses and bookkeeping as read(), the
RobotState of a later error read made from that copy (the same values and time), the arrays
read() hands out afterwards still the caller's own."""

from __future__ import annotations

from typing import Any

import numpy as np
import pytest

from core import jit
from hardware.interfaces import DeviceState, IoStatus, RobotState
from hardware.sim.rig import SimFaults
from tests.doubles import LifecycleRobot, started_sim_rig


class _Scripted(LifecycleRobot):
    def __init__(self, replies: list[tuple[IoStatus, RobotState]]) -> None:
        self.replies = replies
        self.reads = 0

    def read(self) -> tuple[IoStatus, RobotState]:
        r = self.replies[self.reads]
        self.reads += 1
        return r

    def write(self, tau_nm: np.ndarray) -> IoStatus:
        return IoStatus.OK


def test_default_reads_and_copies_on_ok_only() -> None:
    a = RobotState(np.array([1.0, 2.0, 3.0, 4.0]), np.array([5.0, 6.0, 7.0, 8.0]), 0.5)
    b = RobotState(np.full(4, 9.0), np.full(4, 10.0), 1.0)
    r = _Scripted([(IoStatus.OK, a), (IoStatus.ERROR, b), (IoStatus.FAULT, b)])
    q, dq = np.zeros(4), np.zeros(4)
    assert r.read_into(q, dq) is IoStatus.OK
    np.testing.assert_array_equal(q, a.q_rad)
    np.testing.assert_array_equal(dq, a.dq_rad_s)
    assert not np.shares_memory(q, a.q_rad)
    for want in (IoStatus.ERROR, IoStatus.FAULT):  # the arrays left as they were
        assert r.read_into(q, dq) is want
        np.testing.assert_array_equal(q, a.q_rad)
        np.testing.assert_array_equal(dq, a.dq_rad_s)
    assert r.reads == 3


def _rig(fused: bool, **kw: Any) -> Any:
    return started_sim_rig(fused, 5, **kw)


def _session(use_into: bool, fused: bool, n: int = 40, **kw: Any) -> dict[str, list[Any]]:
    """A PD about the start pose, read by read() or read_into, the EMG read every period; every
    10th period a second read (the copy already taken: read()'s other cases)."""
    rig = _rig(fused, **kw)
    r = rig.robot
    q0 = r.sim_state.q.copy()
    q, dq = np.zeros(4), np.zeros(4)
    out: dict[str, list[Any]] = {k: [] for k in ("s", "q", "dq", "tv", "t")}
    for i in range(n):
        if use_into:
            s = r.read_into(q, dq)
        else:
            s, st = r.read()
            if s is IoStatus.OK:
                q[...] = st.q_rad
                dq[...] = st.dq_rad_s
        out["s"].append(s)
        out["q"].append(q.copy())
        out["dq"].append(dq.copy())
        out["tv"].append(r.view_time_s)
        if i % 10 == 9:
            s2, st2 = r.read()
            out["s"].append(s2)
            out["q"].append(st2.q_rad.copy())
            out["t"].append(st2.t_s)
        r.write(r.model.gravity(q) + 30.0 * (q0 - q) - 2.0 * dq)
        out["t"].append(r.sim_time_s)
        rig.emg.read()
    return out


@pytest.mark.parametrize("fused", [True, False])
@pytest.mark.parametrize("faults", [None, SimFaults(robot_read_error_s=(0.02, 0.03))])
def test_sim_read_into_is_read(fused: bool, faults: SimFaults | None) -> None:
    kw = {} if faults is None else {"faults": faults}
    a = _session(False, fused, **kw)
    b = _session(True, fused, **kw)
    for k in a:
        assert len(a[k]) == len(b[k])
        for x, y in zip(a[k], b[k], strict=True):
            np.testing.assert_array_equal(x, y)


@pytest.mark.skipif(not jit.ENABLED, reason="the fused period needs the kernels")
def test_sim_error_read_after_read_into() -> None:
    """The RobotState an error read returns after read_into is the one read() would have kept:
    the read copy's values and time; a later read() or a reset_state supersedes it."""
    def setup() -> Any:
        rig = _rig(True)
        r = rig.robot
        tau = r.model.gravity(r.sim_state.q)
        for _ in range(5):
            r.read()
            r.write(tau)
            rig.emg.read()
        assert r._cur is not None and r._cur_spare
        return r

    ref = setup()
    s_ref, st_ref = ref.read()
    ref.close()
    e_ref, st_e_ref = ref.read()
    assert (s_ref, e_ref) == (IoStatus.OK, IoStatus.ERROR) and st_e_ref is st_ref

    r = setup()
    q, dq = np.zeros(4), np.zeros(4)
    assert r.read_into(q, dq) is IoStatus.OK
    assert not r._cur_spare  # the copy taken, as read() takes it
    np.testing.assert_array_equal(q, st_ref.q_rad)
    np.testing.assert_array_equal(dq, st_ref.dq_rad_s)
    r.close()
    e, st_e = r.read()
    assert e is IoStatus.ERROR and st_e.t_s == st_ref.t_s
    np.testing.assert_array_equal(st_e.q_rad, st_ref.q_rad)
    np.testing.assert_array_equal(st_e.dq_rad_s, st_ref.dq_rad_s)
    assert not np.shares_memory(st_e.q_rad, q)
    assert r.read()[1] is st_e  # made once

    # a reset after read_into: its state, not the read copy's
    r = setup()
    assert r.read_into(q, dq) is IoStatus.OK
    r.reset_state()
    r.close()
    e, st_e = r.read()
    np.testing.assert_array_equal(st_e.q_rad, r.sim_state.q)
    np.testing.assert_array_equal(st_e.dq_rad_s, np.zeros(4))

    # a read() after read_into (another period): read()'s state
    r = setup()
    assert r.read_into(q, dq) is IoStatus.OK
    r.write(r.model.gravity(q))
    s, st = r.read()
    r.close()
    assert r.read()[1] is st


@pytest.mark.skipif(not jit.ENABLED, reason="the fused period needs the kernels")
def test_sim_read_into_leaves_read_arrays_alone() -> None:
    """Arrays read() handed out are not written by read_into or later periods (the caller's)."""
    rig = _rig(True)
    r = rig.robot
    tau = r.model.gravity(r.sim_state.q)
    for _ in range(5):
        r.read()
        r.write(tau)
    held = r.read()[1]
    q_held = held.q_rad.copy()
    q, dq = np.zeros(4), np.zeros(4)
    for _ in range(10):
        r.write(tau + 0.3)
        assert r.read_into(q, dq) is IoStatus.OK
        rig.emg.read()
    np.testing.assert_array_equal(held.q_rad, q_held)
    np.testing.assert_array_equal(q, r.sim_state.q)
    q[:] = 0.0  # the caller's arrays are not the simulation's
    assert not np.array_equal(r.sim_state.q, q)
    assert r.state is DeviceState.ACTIVE


@pytest.mark.skipif(not jit.ENABLED, reason="the fused period needs the kernels")
@pytest.mark.parametrize("layout", ["tick", "apart", "swapped", "gap", "float32", "strided"])
def test_sim_read_into_array_layouts(layout: str) -> None:
    """Whatever arrays the caller gives (one vector, q/dq/τ as the tick's; two arrays; dq before
    q; a gap; float32; strided views), read_into writes the values read() gives and nothing else."""
    vec = np.full(16, -7.0)
    if layout == "tick":
        q, dq = vec[0:4], vec[4:8]
    elif layout == "apart":
        q, dq = np.zeros(4), np.zeros(4)
    elif layout == "swapped":
        q, dq = vec[4:8], vec[0:4]
    elif layout == "gap":
        q, dq = vec[0:4], vec[5:9]
    elif layout == "float32":
        q, dq = np.zeros(4, np.float32), np.zeros(4, np.float32)
    else:
        q, dq = vec[0:8:2], vec[8:16:2]
    ra, rb = _rig(True).robot, _rig(True).robot
    tau = ra.model.gravity(ra.sim_state.q)
    for i in range(12):
        s, st = ra.read()
        before = vec.copy()
        assert rb.read_into(q, dq) is s
        np.testing.assert_array_equal(q, st.q_rad.astype(q.dtype))
        np.testing.assert_array_equal(dq, st.dq_rad_s.astype(dq.dtype))
        mask = np.ones(16, bool)
        for a in (q, dq):
            if a.base is vec:
                off = (a.__array_interface__["data"][0] - vec.__array_interface__["data"][0]) // 8
                mask[off:off + a.strides[0] // 8 * 4:a.strides[0] // 8] = False
        np.testing.assert_array_equal(vec[mask], before[mask])
        ra.write(tau + 0.1 * i)
        rb.write(tau + 0.1 * i)


def test_a_duck_typed_robot_without_read_into_still_runs_the_tick() -> None:
    """A robot that only has read() (not a subclass of the Robot ABC) goes through the ABC's
    default: the tick reads its state as before."""
    import numpy as np

    from backend.rt.tick import Tick, TickSettings
    from core.clock import VirtualClock
    from hardware.registry import make_rig

    clock = VirtualClock()
    rig = make_rig("sim", clock=clock, subject="default", seed=0)
    real = rig.robot

    class Duck:
        """Everything of the simulated robot but read_into."""

        def __getattr__(self, name: str):
            if name == "read_into":
                raise AttributeError(name)
            return getattr(real, name)

    reads: list[RobotState] = []

    def read() -> tuple[IoStatus, RobotState]:
        status, st = real.read()
        reads.append(st)
        return status, st

    duck = Duck()
    duck.read = read  # type: ignore[attr-defined]
    rig.robot = duck  # type: ignore[assignment]
    tick = Tick(rig, TickSettings(), block=4)
    try:
        for _ in range(5):
            clock.advance(4 * tick.dt)
            tick.step()
        assert len(reads) == 5
        np.testing.assert_array_equal(tick.q, reads[-1].q_rad)
        np.testing.assert_array_equal(tick.dq, reads[-1].dq_rad_s)
    finally:
        tick.close()
