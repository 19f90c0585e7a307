"""The simulated rig: the simulated WAM and a simulated subject behind the device interfaces.

``make_sim_rig()`` returns a :class:`~hardware.interfaces.Rig` whose

* ``robot`` (:class:`SimRobot`) integrates the WAM and the subject. **Only ``write()`` advances
  simulated time**, by exactly one robot period: it takes the commanded torques, asks the subject
  for the force of the hand on the handle (``subject.step(t, dt, hand_w, hand_vel_w)``),
  integrates the arm over the period (:class:`~hardware.sim.wam.SimWam`), then asks the subject
  for the EMG of that period (``subject.emg(n)``) and hands the samples, time-stamped, to the EMG
  source. ``n`` is the number of EMG sample instants in the period: 4 at 2000/500 Hz; for a
  non-integer ratio (e.g. the Trigno's native 1925.926 Hz) a drift-free running count decides.
  A period ``(t, t + T]`` carries samples stamped ``t0 + m/fs`` for the instants ``m`` in it.
* ``emg`` (:class:`SimEmg`) releases the buffered samples whose stamps are ``<=`` the clock's
  ``now()``: a tick at 2 kHz on a virtual clock gets one sample per call, a robot-rate tick four.
* ``display`` (:class:`SimDisplay`) forwards what the screen shows to the subject's eyes
  (``subject.see``), stamped with the **rig's simulated time** (:attr:`SimRobot.view_time_s`:
  the time of the robot state the shown cursor was computed from), not with the caller's time.
  The subject steps on simulated time too, so what it sees and what it does share one time base
  however the loop is paced and whatever clock the caller counts in. (Issue 17: the tick stamps
  the display with its loop time, 0 at its first pass, while simulated time starts at the
  clock's ``now()`` when the rig is made; under a wall clock that offset is the rig's build time,
  0.1-0.7 s, and within ~0.12-0.18 s of it the subject's 80 ms prediction window straddled the
  newest view it had: tracking 10-28 cm RMS, the arm thrown out of the workspace.)

Lifecycle (see :mod:`hardware.interfaces`): ``write()`` applies the torques only while ACTIVE
(returns OK). While INACTIVE it returns ERROR (refused) but the period still passes with
gravity support only (``τ = g(q)``, the arm floating under gravity compensation as a WAM idles),
so a loop that keeps writing keeps the EMG flowing. In FAULT the same happens and ``read()``/``write()`` return FAULT;
``deactivate()`` then ``configure()`` recovers. UNCONFIGURED/CLOSED: nothing moves (ERROR).
A non-finite or mis-shaped torque while ACTIVE returns ERROR and the period runs with gravity
support only. The simulated arm's state is not reset by the lifecycle (a real arm stays where it
is); :meth:`SimRobot.reset_state` restarts the physics and the subject explicitly.

Fused period (issue 12, speed): with the built-in :class:`~hardware.sim.subject.SimSubject`
and the kernels on, ``write()`` runs the period as one compiled call
(:meth:`SimRobot._fused_period`, ``hardware.sim._rig_kernels.rig_period``: the subject's force,
the period's EMG into the ring, the WAM step and the new state's kinematics), bit-identical to
the step-by-step path (:meth:`SimRobot._run_period`), which stays the reference and runs for
everything the fused call does not cover (see ``docs/kernels.md``); ``FUSED = False`` in this
module turns it off for robots made afterwards. ``read()`` then returns a second copy of the new
state that the same call wrote: as before, a returned :class:`RobotState`'s arrays belong to the
caller (changing them changes nothing in the simulation, and the next read returns other arrays).
The fused period's output array is then the new state itself (``SimRobot._cur``); its
:class:`~hardware.sim.wam.WamSimState` and views are made only when something asks for them
(:attr:`SimRobot.sim_state`, the unfused path: ``SimRobot._materialize``), with the same views of
the same never-rewritten array as before. The view ``display.show`` gives a
:class:`~hardware.sim.subject.SimSubject` is stored into its view history by the next fused
call (the subject's ``see`` deferred, ``SimSubject._pv``; any other reader of the views stores
it first), and ``emg.read()`` in the steady case hands out the rows of the subject's EMG chunk
that the fused call copied into the ring (as before, an array of the caller's: the chunk's rows
are served once and never written again).

Clocks: with ``clock=None`` the rig makes its own :class:`~core.clock.VirtualClock` and is
*self-paced*: every ``write()`` sets that clock to the new simulated time, so everything just
generated is due at once (``rig.info["self_paced"]`` is True). Pass a clock to pace it yourself
(the headless runner's virtual clock, or a :class:`~core.clock.MonotonicClock`); simulated
time starts at that clock's ``now()`` when the rig is made. Robot ``read()`` returns the latest
integrated state (its ``t_s`` is simulated time, at most one period ahead of the clock).

Faults for tests (:class:`SimFaults`, all off by default; windows are half-open ``[t1, t2)`` s):
``emg_dropout_s`` — samples stamped in the window are lost (never released); ``emg_nan_s`` —
they are NaN on every channel; ``emg_saturate_s`` — they are driven to the amplifier rail
``±emg_rail_v`` (sign of the true sample; Trigno range ≈ ±11 mV); ``robot_read_error_s`` —
``read()`` returns ERROR with the last good state while the clock is in the window, or, given one
time, for the first read at or after it; ``robot_fault_at_s`` — the robot drops to FAULT (as on a
lost heartbeat or a pendant stop) at the first read/write at or after that clock time, once.
"""

from __future__ import annotations

import math
import sys
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from core import jit
from core.clock import Clock, VirtualClock
from core.errors import ConfigurationError, DeviceError
from core.geometry import DisplayPlane
from hardware.interfaces import (
    DeviceState,
    Display,
    EmgSource,
    IoStatus,
    Rig,
    Robot,
    RobotState,
    SubjectHooks,
)
from hardware.sim.wam import SimWam, WamSimState
from hardware.wam.model import NOMINAL_Q, WamModel

__all__ = ["SimDisplay", "SimEmg", "SimFaults", "SimRigError", "SimRobot", "make_sim_rig"]

_SUBJECT_METHODS = ("reset", "see", "step", "emg")
_F64 = np.dtype(np.float64)
# The lifecycle and I/O states as module constants: the same members, for the per-period paths
# (an Enum member looked up on its class costs 150-250 ns on Python 3.11, EnumType.__getattr__).
_ACTIVE = DeviceState.ACTIVE
_INACTIVE = DeviceState.INACTIVE
_UNCONFIGURED = DeviceState.UNCONFIGURED
_CLOSED = DeviceState.CLOSED
_FAULT = DeviceState.FAULT
_OK = IoStatus.OK
_ERROR = IoStatus.ERROR
_IO_FAULT = IoStatus.FAULT
#: Whether robots made from now on may run the fused period (SimRobot._fused_period) with the
#: kernels on; tests and benchmarks/rig_split.py turn it off to compare with the unfused path.
FUSED = True
_OUT_SIZE = 41  # hardware.sim._rig_kernels.OUT_SIZE (that module imports numba)
_NO_CHUNK = np.zeros((0, 4))  # rig_period's EMG chunk when it serves none
#: ``hardware.sim._rig_kernels.rig_period``'s compiled entry point once loaded (the first fused
#: period loads it, ``_rig_kernels.rig_period_entry``): it takes only the argument types
#: _fused_period passes, the torque array as :func:`_tau_array` makes it.
_rig_period: Any = None
_refs = sys.getrefcount  # _fused_period's test that nothing else holds an old output


class SimRigError(ConfigurationError, ValueError):
    """Bad parameter given to the simulated rig."""


def _window(value: object, name: str) -> tuple[float, float] | None:
    if value is None:
        return None
    try:
        t1, t2 = (float(v) for v in value)  # type: ignore[attr-defined]
    except (TypeError, ValueError) as exc:
        raise SimRigError(f"{name} must be None or (t1_s, t2_s), got {value!r}") from exc
    if not (math.isfinite(t1) and math.isfinite(t2) and t1 < t2):
        raise SimRigError(f"{name} must be finite times with t1 < t2 (s), got {value!r}")
    return (t1, t2)


@dataclass(frozen=True)
class SimFaults:
    """Injected faults (times in seconds on the rig's clock; see the module docstring)."""

    emg_dropout_s: tuple[float, float] | None = None
    emg_nan_s: tuple[float, float] | None = None
    emg_saturate_s: tuple[float, float] | None = None
    emg_rail_v: float = 0.011
    robot_read_error_s: float | tuple[float, float] | None = None
    robot_fault_at_s: float | None = None

    def __post_init__(self) -> None:
        for name in ("emg_dropout_s", "emg_nan_s", "emg_saturate_s"):
            object.__setattr__(self, name, _window(getattr(self, name), name))
        if not (isinstance(self.emg_rail_v, int | float) and math.isfinite(self.emg_rail_v) and self.emg_rail_v > 0):
            raise SimRigError(f"emg_rail_v must be a finite number > 0 (V), got {self.emg_rail_v!r}")
        rre = self.robot_read_error_s
        if isinstance(rre, int | float):
            if not math.isfinite(rre):
                raise SimRigError(f"robot_read_error_s must be finite, got {rre!r}")
        else:
            object.__setattr__(self, "robot_read_error_s", _window(rre, "robot_read_error_s"))
        rf = self.robot_fault_at_s
        if rf is not None and not (isinstance(rf, int | float) and math.isfinite(rf)):
            raise SimRigError(f"robot_fault_at_s must be None or a finite time (s), got {rf!r}")

    @property
    def any_emg(self) -> bool:
        return bool(self.emg_dropout_s or self.emg_nan_s or self.emg_saturate_s)


def _in(window: tuple[float, float] | None, t: float) -> bool:
    return window is not None and window[0] <= t < window[1]


class SimEmg(EmgSource):
    """EMG source fed by the simulated subject; releases samples by clock time.

    Samples are kept in a preallocated ring of ``buffer_s`` seconds; when it is full the oldest
    are dropped (counted in :attr:`overflow_count`), like an amplifier whose host stopped reading.
    Samples arriving while the source is stopped are discarded (nothing streams).
    ``read()`` while not started returns ``(ERROR, empty)``.
    """

    def __init__(
        self,
        clock: Clock,
        sample_rate_hz: float = 2000.0,
        n_channels: int = 4,
        faults: SimFaults | None = None,
        buffer_s: float = 10.0,
    ) -> None:
        self.clock = clock
        self.sample_rate_hz = float(sample_rate_hz)
        self.n_channels = int(n_channels)
        self.faults = faults or SimFaults()
        self._any_fault = self.faults.any_emg  # SimFaults is frozen
        self.state = _UNCONFIGURED
        cap = max(int(math.ceil(buffer_s * self.sample_rate_hz)), 16)
        # One buffer, stamps then samples (the robot's fused period writes it in one argument).
        self._ring = np.zeros(cap * (1 + self.n_channels))
        self._t = self._ring[:cap]
        self._x = self._ring[cap:].reshape(cap, self.n_channels)
        self._cap = cap
        self._head = 0
        self._count = 0
        # Whether the buffered stamps ascend (they do unless the robot's time was restarted).
        self._ascending = True
        self._last_push_t = -math.inf
        # The buffered samples' own array, when the ring holds exactly the rows
        # _fresh[_fresh_r : _fresh_r + count] and nothing else (SimRobot._fused_period sets it
        # after copying a period's EMG from the subject's chunk into an empty ring; every other
        # push and read clears it): read() hands those rows out as a view instead of a copy.
        self._fresh: np.ndarray | None = None
        self._fresh_r = 0
        # Stamps and a virtual clock both accumulate rounding; 1 % of a period absorbs it.
        self._tol_s = 0.01 / self.sample_rate_hz
        self._empty = np.zeros((0, self.n_channels))
        self._empty.setflags(write=False)
        #: Samples dropped because the ring was full.
        self.overflow_count = 0
        #: Stamp (s) of the last sample released by :meth:`read`, NaN before the first.
        self.last_sample_t_s = math.nan

    def start(self) -> None:
        """Start streaming (from UNCONFIGURED or INACTIVE)."""
        if self.state is _CLOSED:
            raise DeviceError("simulated EMG source is closed")
        self.state = _ACTIVE

    def stop(self) -> None:
        """Stop streaming; buffered samples are dropped."""
        if self.state is _ACTIVE:
            self.state = _INACTIVE
        self._head = 0
        self._count = 0
        self._ascending = True
        self._fresh = None

    @property
    def pending(self) -> int:
        """Samples buffered (due or not yet due)."""
        return self._count

    def read(self, max_samples: int | None = None) -> tuple[IoStatus, np.ndarray]:
        """Samples (n, n_channels), volts, with stamps <= clock.now(), oldest first."""
        count = self._count
        if (count and self._ascending and self.state is _ACTIVE
                and (max_samples is None or (type(max_samples) is int and max_samples >= count))
                and self._last_push_t <= self.clock.now() + self._tol_s):
            # The steady case, once per robot period: everything buffered is due (the newest
            # sample is) and wanted; unless it wraps, one copy of the ring's rows, or, when the
            # ring holds just the rows of an array the rig made for them and never writes again
            # (_fresh: the subject's EMG chunk, whose rows are served once), a view of those
            # rows (the same values: the ring's rows were copied from them; ~0.5 µs less)
            head = self._head
            end = head + count
            cap = self._cap
            if end <= cap:
                fr = self._fresh
                if fr is not None:
                    self._fresh = None
                    r = self._fresh_r
                    out = fr[r : r + count]
                else:
                    out = self._x[head:end].copy()
                self._head = end if end < cap else 0
                self._count = 0
                self.last_sample_t_s = self._last_push_t
                return _OK, out
        if self.state is not _ACTIVE:
            return _ERROR, self._empty
        if count == 0:
            return _OK, self._empty
        limit = self.clock.now() + self._tol_s
        head, cap = self._head, self._cap
        if self._ascending and self._last_push_t <= limit:
            # The newest buffered sample (the last pushed) is due, and so are all before it.
            n = count
        else:
            first = min(count, cap - head)
            n = int(np.searchsorted(self._t[head : head + first], limit, side="right"))
            if n == first and count > first:
                n += int(np.searchsorted(self._t[: count - first], limit, side="right"))
        if max_samples is not None:
            m = max_samples if type(max_samples) is int else int(max_samples)
            if m < n:
                n = m if m > 0 else 0
        if n == 0:
            return _OK, self._empty
        self._fresh = None
        end = head + n
        if end <= cap:
            out = self._x[head:end].copy()
            last = self._last_push_t if n == count else float(self._t[end - 1])
        else:
            out = np.concatenate((self._x[head:], self._x[: end - cap]))
            last = self._last_push_t if n == count else float(self._t[end - cap - 1])
        self._head = end % cap
        self._count = count - n
        if self._count == 0:
            self._ascending = True
        self.last_sample_t_s = last
        return _OK, out

    def push(self, stamps_s: np.ndarray, emg_v: np.ndarray) -> None:
        """Append samples (stamps (n,), volts (n, n_channels)); the rig's robot calls this.
        Injected EMG faults are applied here."""
        self._fresh = None
        if self.state is not _ACTIVE:
            return
        if self._any_fault:
            stamps_s, emg_v = self._apply_faults(stamps_s, emg_v)
        n = int(stamps_s.shape[0])
        if n == 0:
            return
        first_t = float(stamps_s[0])
        if self._count and first_t < self._last_push_t:
            self._ascending = False  # e.g. the robot's time restarted: read() searches
        self._last_push_t = float(stamps_s[-1])
        if n > self._cap:
            stamps_s, emg_v = stamps_s[-self._cap :], emg_v[-self._cap :]
            self.overflow_count += n - self._cap
            n = self._cap
        free = self._cap - self._count
        if n > free:
            drop = n - free
            self._head = (self._head + drop) % self._cap
            self._count -= drop
            self.overflow_count += drop
        tail = (self._head + self._count) % self._cap
        first = min(n, self._cap - tail)
        self._t[tail : tail + first] = stamps_s[:first]
        self._x[tail : tail + first] = emg_v[:first]
        if first < n:
            self._t[: n - first] = stamps_s[first:]
            self._x[: n - first] = emg_v[first:]
        self._count += n

    def push_from(self, base_s: float, offsets_s: np.ndarray, emg_v: np.ndarray) -> None:
        """:meth:`push` of ``emg_v`` (n, n_channels) stamped ``base_s + offsets_s[:n]``: the
        robot's per-period call. Without injected faults, and when the samples fit in the ring
        without wrapping, the stamps are computed straight into it (the same sums)."""
        self._fresh = None
        n = emg_v.shape[0]
        count, cap = self._count, self._cap
        tail = self._head + count
        if tail >= cap:
            tail -= cap
        if (self._any_fault or self.state is not _ACTIVE or n == 0
                or n > cap - count or tail + n > cap):
            self.push(base_s + offsets_s[:n], emg_v)
            return
        t = self._t[tail : tail + n]
        np.add(base_s, offsets_s[:n], out=t)
        if count and t[0] < self._last_push_t:
            self._ascending = False  # e.g. the robot's time restarted: read() searches
        self._last_push_t = float(t[n - 1])
        self._x[tail : tail + n] = emg_v
        self._count = count + n

    def _apply_faults(self, stamps: np.ndarray, x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        f = self.faults
        x = np.array(x, dtype=float)
        keep = np.ones(stamps.shape[0], dtype=bool)
        for i, t in enumerate(stamps.tolist()):
            if _in(f.emg_dropout_s, t):
                keep[i] = False
            elif _in(f.emg_nan_s, t):
                x[i] = np.nan
            elif _in(f.emg_saturate_s, t):
                x[i] = np.where(x[i] < 0, -f.emg_rail_v, f.emg_rail_v)
        if keep.all():
            return stamps, x
        return stamps[keep], x[keep]


class SimDisplay(Display):
    """Forwards what the subject is shown to the simulated subject's eyes.

    With ``robot`` (as :func:`make_sim_rig` builds it) the subject sees each frame at the robot's
    :attr:`SimRobot.view_time_s` (simulated time), whatever ``t_s`` the caller passes; without, at
    ``t_s``."""

    def __init__(self, subject: Any, robot: SimRobot | None = None) -> None:
        self.subject = subject
        self.robot = robot
        #: The last ``(t_s, p_des_m (2,), theta_rad)`` shown (the caller's t_s), or None.
        self.last: tuple[float, np.ndarray, float] | None = None
        # Whether show() may leave the subject's see() of an array target to the robot's
        # fused period (SimRobot._defer_view: the robot's own subject, SimSubject's see)
        self._defer = (type(robot) is SimRobot and robot._defer_view
                       and subject is robot.subject)

    def show(self, t_s: float, p_des_m: np.ndarray, theta_rad: float) -> None:
        self.last = (t_s, p_des_m, theta_rad)
        robot = self.robot
        if robot is None:
            self.subject.see(t_s, p_des_m, theta_rad)
        elif type(robot) is SimRobot:
            # (view_time_s's value without the property call: robot._t_view)
            if self._defer and type(p_des_m) is np.ndarray:
                # SimSubject.see's view, its floats taken now (an array of two numbers: tolist's
                # floats are see's float(p[0]), float(p[1])), stored by the next fused period's
                # compiled call (before the force reads the views) or by whichever reader of the
                # views comes first (SimSubject._flush_view)
                try:
                    u, v = p_des_m.tolist()
                except (TypeError, ValueError):  # not two numbers: see() as it is
                    u = v = None
                if type(u) is float and type(v) is float:
                    s = self.subject
                    if s._pv is not None:
                        s._flush_view()
                    s._pv = (robot._t_view, u, v)
                    return
            self.subject.see(robot._t_view, p_des_m, theta_rad)
        else:
            self.subject.see(robot.view_time_s, p_des_m, theta_rad)


class SimRobot(Robot):
    """The simulated WAM with the subject's hand on it (see the module docstring)."""

    def __init__(
        self,
        model: WamModel,
        sim: SimWam,
        subject: Any,
        emg: SimEmg,
        clock: Clock,
        rate_hz: float = 500.0,
        faults: SimFaults | None = None,
        self_paced: bool = False,
        q0_rad: np.ndarray | None = None,
        seed: int = 0,
    ) -> None:
        self.model = model
        self.sim = sim
        self.subject = subject
        self.emg = emg
        self.clock = clock
        self.rate_hz = float(rate_hz)
        self.period_s = 1.0 / self.rate_hz
        self.faults = faults or SimFaults()
        self.self_paced = bool(self_paced)
        self.state = _UNCONFIGURED
        self._fault: str | None = None
        self._fault_fired = False
        self._read_error_fired = False
        self._emg_per_period = emg.sample_rate_hz / self.rate_hz
        self._emg_dt = 1.0 / emg.sample_rate_hz
        n_max = int(math.ceil(self._emg_per_period)) + 1
        self._stamp_offsets = np.arange(1, n_max + 1) * self._emg_dt
        self._offsets_l: list[float] = self._stamp_offsets.tolist()
        # EMG samples per period when that is a whole number (the fused period's count), else 0
        epp = self._emg_per_period
        self._n_per = int(epp) if epp == int(epp) and epp >= 1 else 0
        #: Force (N, world) the subject applied during the last period.
        self.hand_force_w = np.zeros(3)
        #: Periods that ran with gravity support only because the command was refused or bad.
        self.refused_writes = 0
        # The fused period (_fused_period): the built-in subject's compiled force and the WAM
        # step in one compiled call. Only for a subject whose per-period step is SimSubject's.
        self._fusable = FUSED and _fusable(subject, sim) and emg.n_channels == 4
        # ... and may write the period's EMG straight into the ring (SimEmg's own, no faults).
        self._ring_ok = type(emg) is SimEmg and not emg._any_fault
        # ... and run a muscle-update period's EMG in the muscle update's compiled call (the
        # subject's muscle update is SimSubject's own).
        self._muscle_emg_ok = self._fusable and self._ring_ok and _own_muscle_update(subject)
        self._no_robot_faults = (self.faults.robot_fault_at_s is None
                                 and self.faults.robot_read_error_s is None)
        self._fast_write = self._fusable and self._no_robot_faults
        # ... and may store the view SimDisplay deferred (SimSubject._pv) in that call, when
        # the subject's see is SimSubject's own.
        self._defer_view = (self._fusable
                            and type(subject).see is sys.modules["hardware.sim.subject"].SimSubject.see)
        self._tau_ok: np.ndarray | None = None  # the torque array write() last found fit (_kernel_tau)
        self._kc: np.ndarray | None = None  # _rig_kernels.rig_constants (substeps _kc_sub)
        self._kc_sub = 0
        # The fused period's output when it made the current state and that state's objects
        # (WamSimState, kinematics view) are not made yet (see _materialize).
        self._cur: np.ndarray | None = None
        self._cur_spare = False  # _cur's read copy not handed out yet
        # The fused period's input state (fused layout) whose hand velocity the subject's
        # reference step takes as the previous one (SimSubject._hand_prev_v), when it next runs.
        self._hpv: np.ndarray | None = None
        # An output of an earlier fused period that nothing holds any more (no reference to it
        # or to a view of it outside this attribute), for the next period's output: see
        # _fused_period.
        self._out_free: np.ndarray | None = None
        self.reset_state(q0_rad, seed)

    @property
    def _wam(self) -> WamSimState:
        # The current joint state (the fused period's output made into objects when needed).
        if self._cur is not None:
            self._materialize()
        return self._wam_s

    @_wam.setter
    def _wam(self, w: WamSimState) -> None:
        self._cur = None
        self._wam_s = w

    def _materialize(self) -> None:
        """Make the objects of the state the last fused period wrote (``_cur``): what that
        period set before the fused state was kept as one array (the same views of it)."""
        c = self._cur
        assert c is not None
        self._cur = None
        w = self._wam_s = WamSimState(c[0:4], c[4:8])
        self._kin = c[16:34]
        self._kin_of = w
        self._out = self._spare = c
        self._out_of = w
        self._spare_of = w if self._cur_spare else None

    # --- physics control (outside the lifecycle) ---------------------------------------------
    def reset_state(self, q_rad: np.ndarray | None = None, seed: int | None = None) -> None:
        """Put the arm at ``q_rad`` (default NOMINAL_Q) at rest, restart simulated time at the
        clock's now and reset the subject with the hand there (``seed`` default: unchanged)."""
        q = np.array(NOMINAL_Q if q_rad is None else q_rad, dtype=float)
        if q.shape != (4,) or not np.all(np.isfinite(q)):
            raise SimRigError(f"q_rad must be 4 finite joint angles (rad), got {q_rad!r}")
        if seed is not None:
            self.seed = int(seed)
        self._wam = WamSimState(q=q, dq=np.zeros(4))
        # Kinematics of the state _kin_of (see _run_period), when the last step computed them.
        self._kin: np.ndarray | None = None
        self._kin_of: WamSimState | None = None
        # The fused period's second copy of the state it made, for read() (the state _spare_of).
        self._spare: np.ndarray | None = None
        self._spare_of: WamSimState | None = None
        # The fused period's output of the state _out_of (its next period's input).
        self._out: np.ndarray | None = None
        self._out_of: WamSimState | None = None
        self._hpv = None
        self._t0 = float(self.clock.now())
        self._t = self._t0
        self._k = 0
        self._emg_count = 0
        self._last_read = RobotState(q_rad=q.copy(), dq_rad_s=np.zeros(4), t_s=self._t)
        self._t_view = self._t
        self.subject.reset(self.model.fk(q), self.seed)

    def displace(self, q_rad: np.ndarray, dq_rad_s: np.ndarray | None = None) -> None:
        """Move the simulated arm to ``q_rad`` (velocity ``dq_rad_s``, default 0) without touching
        time or the subject, as a person or a collision would: fault drills and tests."""
        q = np.array(q_rad, dtype=float)
        dq = np.zeros(4) if dq_rad_s is None else np.array(dq_rad_s, dtype=float)
        if q.shape != (4,) or dq.shape != (4,) or not (np.all(np.isfinite(q)) and np.all(np.isfinite(dq))):
            raise SimRigError(f"q_rad and dq_rad_s must be 4 finite values each, got {q_rad!r}, {dq_rad_s!r}")
        self._wam = WamSimState(q=q, dq=dq)

    @property
    def sim_time_s(self) -> float:
        """Simulated time (s) of the current state."""
        return self._t

    @property
    def view_time_s(self) -> float:
        """Simulated time (s) of the state a controller last acted on: the last ``read()``, or the
        start of the last period run if that came later. A frame shown now was computed from that
        state; :class:`SimDisplay` stamps what the subject sees with it."""
        return self._t_view

    @property
    def sim_state(self) -> WamSimState:
        """The current simulated joint state (do not modify its arrays)."""
        return self._wam

    # --- lifecycle ---------------------------------------------------------------------------
    def configure(self) -> None:
        if self.state is _CLOSED:
            raise DeviceError("simulated robot is closed")
        if self.state is _FAULT:
            raise DeviceError(f"simulated robot is in FAULT ({self._fault}); deactivate() first")
        if self.state is _UNCONFIGURED:
            self.state = _INACTIVE

    def activate(self) -> None:
        if self.state is _ACTIVE:
            return
        if self.state is not _INACTIVE:
            raise DeviceError(
                f"simulated robot can be activated only from INACTIVE, it is {self.state.name}"
            )
        self.state = _ACTIVE

    def deactivate(self) -> None:
        if self.state is _ACTIVE:
            self.state = _INACTIVE
        elif self.state is _FAULT:
            # The injected causes are one-shot, so the fault is gone: back to UNCONFIGURED.
            self.state = _UNCONFIGURED
            self._fault = None

    def close(self) -> None:
        self.state = _CLOSED

    def fault_reason(self) -> str | None:
        return self._fault

    def _go_fault(self, reason: str) -> None:
        self.state = _FAULT
        self._fault = reason

    def _check_injected_fault(self) -> None:
        at = self.faults.robot_fault_at_s
        if at is not None and not self._fault_fired and self.clock.now() >= at:
            self._fault_fired = True
            self._go_fault(f"injected robot fault at t={at} s")

    # --- I/O -----------------------------------------------------------------------------------
    def read(self) -> tuple[IoStatus, RobotState]:
        """Latest joint state (copies). ERROR when not configured or a read error is injected,
        FAULT in the fault state (with the state anyway)."""
        st = self.state
        c = self._cur
        if c is not None and self._cur_spare and self._no_robot_faults and (
                st is _ACTIVE or st is _INACTIVE):
            # The fused period wrote a copy of this state beside it: hand that out, once.
            self._cur_spare = False
            self._t_view = t = self._t
            rs = self._last_read = RobotState(c[8:12], c[12:16], t)
            return _OK, rs
        w = self._wam
        if self._spare_of is w and self._no_robot_faults and (
                st is _ACTIVE or st is _INACTIVE):
            # The same for a state made into objects (_materialize) before this read.
            self._spare_of = None
            o = self._spare
            self._t_view = t = self._t
            rs = self._last_read = RobotState(o[8:12], o[12:16], t)  # type: ignore[index]
            return _OK, rs
        if st is _UNCONFIGURED or st is _CLOSED:
            return _ERROR, self._last_read_now()
        self._check_injected_fault()
        w = self._wam
        self._t_view = self._t
        if self.state is _FAULT:
            return _IO_FAULT, RobotState(w.q.copy(), w.dq.copy(), self._t)
        rre = self.faults.robot_read_error_s
        if rre is not None:
            now = self.clock.now()
            if isinstance(rre, tuple):
                if rre[0] <= now < rre[1]:
                    return _ERROR, self._last_read_now()
            elif not self._read_error_fired and now >= rre:
                self._read_error_fired = True
                return _ERROR, self._last_read_now()
        if self._spare_of is w:
            self._spare_of = None
            o = self._spare
            self._last_read = RobotState(o[8:12], o[12:16], self._t)  # type: ignore[index]
        else:
            self._last_read = RobotState(w.q.copy(), w.dq.copy(), self._t)
        return _OK, self._last_read

    # read_into's state when it stood in for read(): the fused output whose read copy it took
    # (its time _lr_t) and the _last_read it followed (see _last_read_now)
    _lr_c: np.ndarray | None = None
    _lr_t = 0.0
    _lr_over: RobotState | None = None
    # the caller's q and dq read_into last found (_into_pair), and their joint run of memory
    # when dq follows q in one float64 vector (the tick's: views of its q/dq/τ vector), else None
    _ri_q: np.ndarray | None = None
    _ri_dq: np.ndarray | None = None
    _ri_qd: np.ndarray | None = None

    def read_into(self, q: np.ndarray, dq: np.ndarray) -> IoStatus:
        """:meth:`read` into the caller's arrays (Robot.read_into). In read()'s first case (the
        fused period's read copy not handed out yet) the copy's values are copied into ``q``
        and ``dq`` without making the RobotState (two slices and the dataclass, ~1 us): read()'s
        bookkeeping is the same (the copy is taken, once; the view time), and the RobotState
        its later error returns hand out (``_last_read``) is made from that copy only when one
        asks for it (:meth:`_last_read_now`): the same arrays and time read() would have kept.
        Everything else is Robot.read_into, through read()."""
        st = self.state
        c = self._cur
        if c is not None and self._cur_spare and self._no_robot_faults and (
                st is _ACTIVE or st is _INACTIVE):
            self._cur_spare = False
            self._t_view = t = self._t
            self._lr_c = c
            self._lr_t = t
            self._lr_over = self._last_read
            if q is self._ri_q and dq is self._ri_dq:
                qd = self._ri_qd
                if qd is not None:
                    qd[...] = c[8:16]  # the copy's q and dq in one (they are one run here too)
                    return _OK
            else:
                self._into_pair(q, dq)
            q[...] = c[8:12]
            dq[...] = c[12:16]
            return _OK
        return Robot.read_into(self, q, dq)

    def _into_pair(self, q: np.ndarray, dq: np.ndarray) -> None:
        """Remember read_into's arrays and, when ``dq``'s four float64s follow ``q``'s in one
        contiguous float64 vector, the view of that vector over both (one copy of eight values
        costs about half of two copies of four: ~0.25 us)."""
        self._ri_q = q
        self._ri_dq = dq
        self._ri_qd = None
        b = q.base if type(q) is np.ndarray else None
        if (type(b) is np.ndarray and type(dq) is np.ndarray and dq.base is b and b.ndim == 1
                and b.strides == (8,) and b.dtype == np.float64 and q.dtype == np.float64
                and dq.dtype == np.float64 and q.shape == (4,) and dq.shape == (4,)
                and q.strides == (8,) and dq.strides == (8,)):
            a0 = b.__array_interface__["data"][0]
            aq = q.__array_interface__["data"][0]
            if (aq - a0) % 8 == 0 and dq.__array_interface__["data"][0] == aq + 32:
                i = (aq - a0) // 8
                self._ri_qd = b[i:i + 8]

    def _last_read_now(self) -> RobotState:
        """``_last_read``, made first when read_into took the latest state: the RobotState of
        that read copy, unless ``_last_read`` was set since (a read(), reset_state), which is
        then the later one."""
        c = self._lr_c
        if c is not None:
            self._lr_c = None
            if self._last_read is self._lr_over:
                self._last_read = RobotState(c[8:12], c[12:16], self._lr_t)
            self._lr_over = None
        return self._last_read

    def write(self, tau_nm: np.ndarray) -> IoStatus:
        """Command joint torques (4,) N·m for one robot period and run that period."""
        st = self.state
        tried = False
        if (st is _ACTIVE and self._fast_write and jit.ENABLED
                and (tau_nm is self._tau_ok or self._kernel_tau(tau_nm))):
            # the common period first (no injected robot faults to check): the fused call
            if self._fused_period(tau_nm):
                return _OK
            tried = True
        if st is _UNCONFIGURED or st is _CLOSED:
            return _ERROR
        if not self._no_robot_faults:
            self._check_injected_fault()
        status = _OK
        tau: np.ndarray | None = None
        if self.state is _ACTIVE:
            if (not tried and self._fusable and jit.ENABLED and type(tau_nm) is np.ndarray
                    and tau_nm.dtype is _F64 and tau_nm.shape == (4,)
                    and self._fused_period(_tau_array(tau_nm))):
                return status
            try:
                tau = np.asarray(tau_nm, dtype=float)
            except (TypeError, ValueError):
                tau = None
            if tau is None or tau.shape != (4,) or not all(map(math.isfinite, tau.tolist())):
                tau = None
                status = _ERROR
        else:
            status = _IO_FAULT if self.state is _FAULT else _ERROR
        if tau is None:
            self.refused_writes += 1
            tau = self.model.gravity(self._wam.q)
        if not (self._fusable and jit.ENABLED and self._fused_period(_tau_array(tau))):
            self._run_period(tau)
        return status

    def _kernel_tau(self, tau_nm: object) -> bool:
        """Whether ``tau_nm`` is a torque array the fused period's kernel takes as it is (a
        float64 (4,) array, C order, writeable, aligned: no copy, the one type the kernel's
        entry point takes, _rig_period); it is then
        remembered (``_tau_ok``), and write() skips these checks while the caller passes that
        same array (the tick writes its torques into one array in place; an array's type,
        dtype and shape are fixed, and its flags are the caller's not to change)."""
        if type(tau_nm) is np.ndarray and tau_nm.dtype is _F64 and tau_nm.shape == (4,):
            fl = tau_nm.flags
            if fl.c_contiguous and fl.writeable and fl.aligned:
                self._tau_ok = tau_nm
                return True
        return False

    def _fused_period(self, tau_nm: np.ndarray) -> bool:
        """:meth:`_run_period` for the built-in subject with the kernels on: the subject's force
        (``SimSubject.step`` through its compiled force), the period's EMG when the subject's
        chunk holds it (``SimSubject.emg`` serving the chunk, ``SimEmg.push_from``) and the WAM
        step are one compiled call, ``hardware.sim._rig_kernels.rig_period`` (the same kernels
        in the same order: bit-identical); on a muscle-update period the subject's compiled
        muscle update (``SimSubject._muscle_fused``) then writes that period's EMG into the ring
        too (``_rig_kernels.muscle_emg_period``). This method does the bookkeeping of those calls
        itself, on the subject's and the EMG source's attributes (their classes are checked by
        :func:`_fusable`). False, nothing changed, where it does not apply (the state's
        kinematics unknown, the subject's reference force due — an effort override, the first
        period after a reset —, a non-finite torque): the caller then runs :meth:`_run_period`."""
        s = self.subject
        c = self._cur
        if c is not None:
            prev = c  # the last fused period's output is the state (not yet materialized)
        else:
            w = self._wam_s
            kin = self._kin
            if kin is None or self._kin_of is not w:
                return False
            prev = self._out
            if self._out_of is not w:
                prev = None  # packed below, once the period is known to run fused
        if not s._trk_live or not s._stepped or s._effort_on:
            return False
        kc = self._kc
        sim = self.sim
        if kc is None or self._kc_sub != sim.substeps:
            kpar = sim.__dict__.get("_kconst")
            if kpar is None:
                return False  # the WAM's compiled step not loaded yet (it loads on its first)
            _load_rig_kernel()
            from hardware.sim._rig_kernels import rig_constants

            self._kc_sub = sub = sim.substeps
            kc = self._kc = rig_constants(kpar, sim._kee, self._stamp_offsets, self.period_s, sub)
        if prev is None:
            # The state came from the unfused path: its arrays in the fused layout.
            w = self._wam_s
            prev = np.empty(_OUT_SIZE)
            prev[0:4] = w.q
            prev[4:8] = w.dq
            prev[16:34] = self._kin
        t = self._t
        k = self._k + 1
        ec = self._emg_count
        n_per = self._n_per
        if n_per:
            n = n_per  # a whole number of EMG samples per period: floor(k * n_per) - floor(...)
            due = ec + n
        else:
            due = int(k * self._emg_per_period + 1e-9)  # floor: the sum is > 0
            n = due - ec
        em = self.emg
        base = self._t0 + ec * self._emg_dt
        # The subject's step (SimSubject.step, _track_compiled): motor noise from its buffer;
        # the muscle update, when due, runs after the kernel (it needs the period's force).
        i = s._noise_i
        buf = s._noise_buf
        if i + 2 > buf.shape[0]:
            buf = s._noise_buf = s._rng.standard_normal(4096)
            i = 0
        muscles_due = t - s._t_ms >= s._ms_period - 1e-9
        ck = s._ck
        row0 = -1
        count = tail = 0
        if (ck is not None and not muscles_due and n > 0 and self._ring_ok
                and n == s._ck_n and s._emg_t == s._ck_t0[s._ck_i]
                and em.state is _ACTIVE):
            # SimSubject.emg would serve the chunk; SimEmg.push_from's fast case (no wrap)?
            count = em._count
            cap = em._cap
            tail = em._head + count
            if tail >= cap:
                tail -= cap
            if n <= cap - count and tail + n <= cap:
                row0 = s._ck_i * n
        if row0 < 0:
            ck = _NO_CHUNK
        pv = s._pv
        if pv is None:
            vj = -1
            vt = vu = vv = 0.0
        else:
            # the view SimDisplay.show deferred: the ring's bookkeeping (SimSubject._view_slot)
            # here, its stores in the kernel (slot vj), unless it is the same instant again
            s._pv = None
            vt, vu, vv = pv
            vj = s._view_slot(vt)
            if vj < 0:  # the same instant again: the newest view replaced, in Python
                s._store_view(vt, vu, vv)
        # (tau_nm is a kernel array: write() checked it, _kernel_tau or _tau_array)
        out = self._out_free  # (as with np.empty: what is read of it, the kernel wrote first)
        if out is None:
            out = np.empty(_OUT_SIZE)
        else:
            self._out_free = None
        code = _rig_period(s._trk, s._hist, buf, kc, prev, tau_nm, out, ck, em._ring, i,
                           s._h_start, s._h_n, t, row0, n, tail, base, vj, vt, vu, vv)
        if code == 1:
            return False  # a non-finite torque: nothing ran
        # SimSubject.step's bookkeeping (_hand_acc only feeds motion artefacts: off, _fusable);
        # the hand's velocity it keeps (_hand_prev_v) is prev's, set when the reference next
        # steps the subject (_run_period)
        s._noise_i = i + 2
        f = out[34:37]
        s._force_w = f
        old = self._hpv
        self._hpv = prev
        if old is not None and _refs(old) == 2:
            # The input state of the period before (its output two periods ago): with no other
            # reference to it (the local and getrefcount's argument: a view of it, a RobotState
            # read() handed out, the _materialize'd objects, hold one each through their base),
            # no one can see it change, and the next period's output is written into it
            # instead of a new array (np.empty and the old one's free: ~0.1 us a period).
            self._out_free = old
        T = self.period_s
        if s._ck_dt != T:
            s._ck_dt = T
            s._ck_calls = int(s._ms_period / T + 1e-6)
        emg_done = False
        if muscles_due:
            if (self._muscle_emg_ok and n > 0 and s._effort_drive is None and s._fused_muscles
                    and em.state is _ACTIVE):
                # SimSubject._muscle_update's fused branch, with the period's EMG (emg(n)'s new
                # chunk) written into the ring by the same compiled call when push_from's fast
                # case (no wrap) holds
                count, cap = em._count, em._cap
                tail = em._head + count
                if tail >= cap:
                    tail -= cap
                dtm = t - s._t_ms
                if n <= cap - count and tail + n <= cap and dtm > 0.0:
                    s._emg_in_ring = False
                    hx, hy, hz = prev[16:19].tolist()
                    if not s._muscle_fused(t, dtm, hx, hy, hz, f, em._ring, tail, base,
                                           self._stamp_offsets, n):
                        s._muscle_update_rest(t, dtm, f)
                    emg_done = s._emg_in_ring
                else:
                    s._muscle_update(t, prev[16:19], f)
            else:
                s._muscle_update(t, prev[16:19], f)
        s._t = t
        self._t_view = t
        if code == 0:
            self.hand_force_w = f
            # the new state is out (q, dq, its kinematics, a read copy): WamSimState and the
            # views are made only when asked for (_materialize)
            self._cur = out
            self._cur_spare = True
        elif code == 2:
            w = self._wam  # prev's state (materialized)
            self._go_fault(f"subject model returned an invalid hand force {f!r}")
            self.hand_force_w = np.zeros(3)
            self._wam, self._kin = sim.step_rig(w, tau_nm, self.hand_force_w,
                                                prev[19:31].reshape(3, 4), T)
            self._kin_of = self._wam
        else:  # near a joint stop: the reference step of the summed torque
            w = self._wam
            self.hand_force_w = f
            self._wam = sim.step_generalized(w, out[37:41], T)
            self._kin = None
        self._k = k
        self._t = self._t0 + k * T
        if n > 0:
            self._emg_count = due
            if row0 >= 0:
                # SimSubject.emg's chunk branch and push_from's bookkeeping: the kernel copied
                # the samples into the ring
                j = s._ck_i + 1
                s._ck_i = j
                s._emg_t = s._ck_t0[j]
                if j >= s._ck_m:
                    s._ck = None
                syn = s._emg
                syn._pos += n
                syn._n += n
                # the stamps the kernel wrote, base + offsets[r], as the same float sums
                offs = self._offsets_l
                if count and base + offs[0] < em._last_push_t:
                    em._ascending = False
                em._last_push_t = base + offs[n - 1]
                em._count = count + n
                # the ring holds just these rows when it was empty: SimEmg.read may hand out
                # the chunk's rows (never written again) instead of copying the ring's
                em._fresh = ck if count == 0 else None
                em._fresh_r = row0
            elif emg_done:
                # SimSubject.emg and push_from's bookkeeping: the muscle kernel wrote the ring
                offs = self._offsets_l
                if count and base + offs[0] < em._last_push_t:
                    em._ascending = False
                em._last_push_t = base + offs[n - 1]
                em._count = count + n
                # (the same for the new chunk's first rows, which the kernel copied)
                em._fresh = s._ck if count == 0 else None
                em._fresh_r = 0
            else:
                em.push_from(base, self._stamp_offsets, s.emg(n))
        if self.self_paced:
            self.clock.set(self._t)  # type: ignore[attr-defined]
        return True

    def _run_period(self, tau: np.ndarray) -> None:
        model, w = self.model, self._wam
        hpv = self._hpv
        if hpv is not None:
            # the last fused period's SimSubject.step bookkeeping: the hand's velocity then
            self._hpv = None
            self.subject._hand_prev_v = hpv[31:34]
        t, T = self._t, self.period_s
        self._t_view = t
        kin = self._kin
        if kin is not None and self._kin_of is w:
            # The end-effector kinematics of this state, from the compiled step that made it.
            hand_w, jac, hand_v = kin[0:3], kin[3:15].reshape(3, 4), kin[15:18]
        else:
            hand_w, jac = model.fk_jacobian(w.q)
            hand_v = jac.dot(w.dq)
        force = np.asarray(self.subject.step(t, T, hand_w, hand_v), dtype=float)
        if force.shape != (3,) or not all(map(math.isfinite, force.tolist())):
            # A broken subject model must not blow up the arm: no force, and say so.
            self._go_fault(f"subject model returned an invalid hand force {force!r}")
            force = np.zeros(3)
        self.hand_force_w = force
        self._wam, self._kin = self.sim.step_rig(w, tau, force, jac, T)
        self._kin_of = self._wam
        self._k += 1
        self._t = self._t0 + self._k * T
        due = int(math.floor(self._k * self._emg_per_period + 1e-9))
        n = due - self._emg_count
        if n > 0:
            x = np.asarray(self.subject.emg(n), dtype=float)
            if x.shape != (n, self.emg.n_channels):
                self._go_fault(
                    f"subject model returned EMG of shape {x.shape}, expected ({n}, {self.emg.n_channels})"
                )
                x = np.full((n, self.emg.n_channels), np.nan)
            base = self._t0 + self._emg_count * self._emg_dt
            self._emg_count = due
            self.emg.push_from(base, self._stamp_offsets, x)
        if self.self_paced:
            self.clock.set(self._t)  # type: ignore[attr-defined]


def _fusable(subject: Any, sim: Any) -> bool:
    """Whether :meth:`SimRobot._fused_period` may run this subject and WAM: a
    :class:`~hardware.sim.subject.SimSubject` whose per-period step, compiled force and EMG are
    SimSubject's own (a subclass may change its body and muscle update, not these), with EMG
    chunks (no mains hum, no motion artefacts), and a :class:`SimWam`."""
    mod = sys.modules.get("hardware.sim.subject")  # not loaded: the subject is no SimSubject
    if type(sim) is not SimWam or mod is None:
        return False
    SimSubject = mod.SimSubject  # noqa: N806
    if not isinstance(subject, SimSubject) or not subject._ck_allowed:
        return False
    cls = type(subject)
    return all(getattr(cls, m) is getattr(SimSubject, m)
               for m in ("step", "_track", "_track_compiled", "_track_pack", "emg"))


def _own_muscle_update(subject: Any) -> bool:
    """Whether the subject's muscle update and EMG chunk are SimSubject's own (a subclass may
    change them: then the fused period calls its ``_muscle_update``)."""
    SimSubject = sys.modules["hardware.sim.subject"].SimSubject  # noqa: N806
    cls = type(subject)
    return all(getattr(cls, m) is getattr(SimSubject, m)
               for m in ("_muscle_update", "_muscle_fused", "_muscle_update_rest",
                         "_emg_chunk_compiled"))


def _tau_array(x: object) -> np.ndarray:
    """``x`` as the torque array type the fused period's kernel entry point takes
    (:func:`core.jit.kernel_array`'s float64 C-order writeable array, and aligned: the entry
    point does not check types, an unaligned array would be read as an aligned one)."""
    a = jit.kernel_array(x)
    return a if a.flags.aligned else a.copy()


def _load_rig_kernel() -> None:
    global _rig_period
    if _rig_period is None:
        # the kernel's entry point for the one set of argument types _fused_period passes
        # (the dispatcher's typing of its arguments skipped; see rig_period_entry)
        from hardware.sim._rig_kernels import rig_period_entry

        _rig_period = rig_period_entry()


def _check_subject(subject: Any) -> None:
    missing = [m for m in _SUBJECT_METHODS if not callable(getattr(subject, m, None))]
    if missing:
        raise SimRigError(
            f"subject_model lacks {missing}; a SubjectModel needs reset, see, step, emg "
            "(docs/INTERFACES.md)"
        )


def _rate(x: object, name: str) -> float:
    if not (isinstance(x, int | float) and math.isfinite(x) and x > 0):
        raise SimRigError(f"{name} must be a finite rate > 0 (Hz), got {x!r}")
    return float(x)


def make_sim_rig(
    subject: str | Path = "default",
    seed: int = 0,
    clock: Clock | None = None,
    emg_rate_hz: float = 2000.0,
    robot_rate_hz: float = 500.0,
    display_plane: Any = None,
    faults: SimFaults | None = None,
    subject_model: Any = None,
    tool_offset_m: float = 0.35,
    armature: bool = True,
    q0_rad: np.ndarray | None = None,
    emg_buffer_s: float = 10.0,
    emg_source: EmgSource | None = None,
) -> Rig:
    """Build the simulated rig.

    ``subject``: a built-in profile name or a YAML path, loaded with
    ``hardware.sim.subject.load_subject(subject, seed, ellipse_center_w=, display_u_w=,
    display_v_w=, emg_fs_hz=)`` (the display plane and EMG rate of this rig) unless
    ``subject_model`` (any object following the SubjectModel protocol) is given. ``seed``: int >= 0. ``clock``: see the module
    docstring (None = self-paced). ``display_plane``: a :class:`core.geometry.DisplayPlane`
    (default: centred on the end-effector at NOMINAL_Q, u = +y, v = +z). ``faults``:
    :class:`SimFaults`. ``tool_offset_m``, ``armature``: passed to the WamModel. ``q0_rad``:
    starting joint angles (default NOMINAL_Q). ``emg_buffer_s``: EMG ring length (s).
    ``emg_source``: an EMG device (any :class:`~hardware.interfaces.EmgSource` with 4 channels,
    e.g. built from :mod:`hardware.emg_sources`) that becomes ``rig.emg`` in place of the
    subject's simulated EMG; the subject still moves the arm (``rig.info["emg"]`` names it).

    The rig's typed members: ``robot_model`` (the WamModel), ``display_plane``, ``q_des``
    (NOMINAL_Q, the pose the PD holds) and ``subject`` (the subject model, when it offers the
    :class:`~hardware.interfaces.SubjectHooks`; None for a bare reset/see/step/emg model). ``rig.info``
    describes the rest: ``sim_wam``, ``subject_name``, ``seed``, ``clock``, ``self_paced``,
    ``faults``, ``emg_rate_hz``, ``robot_rate_hz``.
    """
    if isinstance(seed, bool) or not isinstance(seed, int | np.integer) or seed < 0:
        raise SimRigError(f"seed must be an integer >= 0, got {seed!r}")
    seed = int(seed)
    emg_rate_hz = _rate(emg_rate_hz, "emg_rate_hz")
    robot_rate_hz = _rate(robot_rate_hz, "robot_rate_hz")
    if not (isinstance(emg_buffer_s, int | float) and math.isfinite(emg_buffer_s) and emg_buffer_s > 0):
        raise SimRigError(f"emg_buffer_s must be a finite number > 0 (s), got {emg_buffer_s!r}")
    if faults is not None and not isinstance(faults, SimFaults):
        raise SimRigError(f"faults must be a SimFaults or None, got {type(faults).__name__}")
    if not isinstance(subject, str | Path) or not str(subject):
        raise SimRigError(f"subject must be a profile name or a YAML path, got {subject!r}")
    self_paced = clock is None
    if clock is None:
        clock = VirtualClock()
    if not callable(getattr(clock, "now", None)):
        raise SimRigError(f"clock must have a now() -> seconds method, got {clock!r}")

    model = WamModel(tool_offset_m=tool_offset_m, armature=armature)
    sim = SimWam(model, dt_s=1.0 / robot_rate_hz)
    if display_plane is None:
        display_plane = DisplayPlane(center_w=model.ellipse_center_w())
    if subject_model is None:
        from hardware.sim.subject import load_subject  # lazy: the subject model is heavy

        # The subject must see the same screen and sample at the same rate as the rig.
        subject_model = load_subject(
            subject,
            seed,
            ellipse_center_w=np.asarray(display_plane.center_w, dtype=float),
            display_u_w=np.asarray(display_plane.u_w, dtype=float),
            display_v_w=np.asarray(display_plane.v_w, dtype=float),
            emg_fs_hz=emg_rate_hz,
        )
    _check_subject(subject_model)
    if emg_source is not None and (not isinstance(emg_source, EmgSource) or emg_source.n_channels != 4):
        raise SimRigError(f"emg_source must be an EmgSource with 4 channels, got {emg_source!r}")
    emg = SimEmg(clock, emg_rate_hz, 4, faults, emg_buffer_s)
    robot = SimRobot(
        model, sim, subject_model, emg, clock, robot_rate_hz, faults, self_paced, q0_rad, seed
    )
    display = SimDisplay(subject_model, robot)
    name = f"sim:subject={subject},seed={seed}"
    info: dict[str, object] = {
        "sim_wam": sim,
        "subject_name": str(subject),
        "seed": seed,
        "clock": clock,
        "self_paced": self_paced,
        "faults": faults or SimFaults(),
        "emg_rate_hz": emg_rate_hz,
        "robot_rate_hz": robot_rate_hz,
        "emg": {"source": "sim"} if emg_source is None else {"source": type(emg_source).__name__},
    }
    return Rig(name=name, robot=robot, emg=emg if emg_source is None else emg_source, display=display,
               simulated=True,
               robot_model=model, display_plane=display_plane,
               q_des=np.array(NOMINAL_Q, dtype=float),
               subject=subject_model if isinstance(subject_model, SubjectHooks) else None,
               info=info)
