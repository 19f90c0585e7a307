"""The real-time process (:func:`rt_main`) and its server-side handle (:class:`RtClient`).

The server creates the telemetry ring, a small timing record and the command channel, then
spawns (``multiprocessing`` *spawn* context: forking a process that has threads can deadlock)
the RT process, which

1. builds the tick with the factory (``"module:function"``, default
   ``backend.rt.tick:build_tick(rig, clock=..., time_scale=..., **tick_settings)``),
2. asks for SCHED_FIFO / CPU affinity / a small timer slack (:func:`~backend.rt.pacing.try_realtime`;
   what was refused is reported to the server, which logs it),
3. collects, freezes and disables the garbage collector (no collector pauses inside the loop),
4. loops on absolute deadlines: ``pacer.wait() → tick.step() → ring.push(tick.row)``; every
   ``poll_every_ticks`` ticks it serves pending commands (``tick.command``), forwards the tick's
   events, checks for overruns, and — on wall-clock schedules — checks that the server is
   alive (every ~50 ms) and publishes its timing figures (every 0.5 s).

Exits: a ``shutdown`` command (the tick goes safe, the process exits 0); the server dying (the
command pipe reports EOF or the parent PID changes: e-stop "server process died", a few more
ticks so the safe state reaches the devices, exit); SIGTERM (e-stop, the same). Too many
consecutive deadline misses e-stop the tick with reason "overrun" (only at ``time_scale`` 1 by
default: faster-than-real-time simulation is allowed to lag).
"""

from __future__ import annotations

import contextlib
import ctypes
import ctypes.util
import gc
import importlib
import logging
import math
import multiprocessing as mp
import os
import signal
import sys
import threading
import time
import traceback
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from backend.control.evidence import complete_evidence
from backend.kernels import cache_cold, warm_up
from backend.rt.channel import (
    DEADLINE_KEY,
    ChannelClosed,
    ChannelError,
    CommandTimeout,
    RtChannel,
    ServerChannel,
    make_channel,
)
from backend.rt.estop_word import EstopWord
from backend.rt.pacing import Pacer, try_realtime
from backend.rt.ring import RingReader, RingWriter, SharedRecord
from core import jit
from core.clock import MonotonicClock
from core.constants import EMG_RATE_HZ
from core.errors import DeviceError
from core.telemetry import TelemetryLayout, layout

__all__ = [
    "DEFAULT_TICK_FACTORY",
    "OVERRUN_LIMIT_S",
    "TIMING_FIELDS",
    "CommandTimeout",
    "RtClient",
    "RtError",
    "RtNotRunning",
    "RtOptions",
    "RtStartError",
    "load_factory",
    "rt_main",
]

log = logging.getLogger(__name__)

#: how long RtClient.start waits for a child that compiles the kernels first (backend.kernels.cache_cold)
COLD_START_TIMEOUT_S = 600.0

DEFAULT_TICK_FACTORY = "backend.rt.tick:build_tick"

#: Default overrun fault: the loop stayed more than one period behind for this long (s of loop
#: time), i.e. 200 consecutive misses at 2 kHz, 50 at one step per 2 ms robot period.
OVERRUN_LIMIT_S = 0.1

#: A command must reach the RT process this long (s) before its deadline, so its answer can
#: still reach the waiting server in time.
DEADLINE_MARGIN_S = 0.05
#: commands that make the rig safer or end it: never dropped for arriving late (a cancel of a
#: timed-out start must still cancel it)
NEVER_LATE = frozenset({"stop", "estop", "shutdown"})
#: a reset carries the e-stop word's request number at send time (:meth:`RtClient.send`); the RT
#: process refuses it when a newer e-stop was posted since
RESET_ESTOP_SEQ_KEY = "estop_seq"

#: Names in the shared timing record the RT process publishes (µs, s, counts).
TIMING_FIELDS: tuple[str, ...] = (
    "heartbeat_monotonic_s",  # time.monotonic() of the last publication (system-wide clock)
    "ticks",
    "misses",
    "miss_rate",
    "lateness_p50_us",
    "lateness_p99_us",
    "lateness_max_us",
    "compute_p50_us",
    "compute_p99_us",
    "compute_max_us",
    "max_consecutive_misses",
    "consecutive_misses",
    "recent_ticks",  # the "recent_*" figures cover the last publication interval (~0.5 s)
    "recent_misses",
    "recent_lateness_p99_us",
    "recent_lateness_max_us",
    "recent_compute_p99_us",
    "events_sent",
    "events_dropped",
    "overrun_estops",
    "t_loop_s",
    "behind_s",
    "reanchors",
    "speed_factor",
)
_INT_FIELDS = frozenset(
    {"ticks", "misses", "max_consecutive_misses", "consecutive_misses", "recent_ticks",
     "recent_misses", "events_sent", "events_dropped", "overrun_estops", "reanchors"}
)


#: The slow-pass record: the RT process keeps the :data:`SLOW_PASSES` worst loop passes since
#: start (compute time over ``SLOW_FLOOR_PERIODS`` wall periods, or the first of a run of passes
#: that late; ranked by compute + lateness), with what happened in them, in a
#: preallocated table it publishes next to the timing figures (:meth:`RtClient.timing`
#: ``slow_passes``). Per pass the loop only reads the clocks and compares; a pass over the floor
#: costs one table write.
SLOW_PASSES = 16
SLOW_FLOOR_PERIODS = 0.5
SLOW_FIELDS: tuple[str, ...] = (
    "pass",  # pass index (pacer tick)
    "t_s",  # wall seconds since the loop started
    "compute_us",  # wake-up to the end of the pass (step + ring push + service)
    "step_us",  # tick.step
    "service_us",  # commands, events, checks, timing publication (0: no service this pass)
    "cpu_us",  # the RT thread's CPU time over the pass (compute_us - cpu_us: not running)
    "lateness_us",  # this pass's wake-up lateness
    "wait_cpu_us",  # the RT thread's CPU time in the wait before the pass (spinning, or not)
    "threads",  # threads in the RT process (the event queue's feeder thread is one)
    "faults",  # page faults (minor + major) of the RT thread in the pass (-1: not measured)
    "events_pending",  # events the tick emitted and the loop has not forwarded yet
    "event_bits",  # EVENT_BITS of the events emitted or forwarded in the pass
    "command",  # 1 + index in COMMAND_CODES of the first command served (0: none, -1: other)
    "commands",  # commands served in the pass
    "pass_bits",  # PASS_BITS
)
#: event types recorded as bits (anything else: "other")
EVENT_BITS: tuple[str, ...] = ("trial_started", "converged", "trial_ended", "weights", "estop",
                               "fault", "reset", "other")
COMMAND_CODES: tuple[str, ...] = ("start_trial", "stop", "set_weights", "estop", "reset",
                                  "display", "status", "subject", "shutdown")
#: "service": the pass served commands and events; "publish": it published the timing figures;
#: "estop": it took an e-stop from the e-stop word
PASS_BITS: tuple[str, ...] = ("service", "publish", "estop")
_SLOW_HEADER: tuple[str, ...] = ("slow_over_floor", "slow_rows", "slow_floor_us")
SLOW_RECORD_FIELDS: tuple[str, ...] = _SLOW_HEADER + tuple(
    f"slow{i}_{f}" for i in range(SLOW_PASSES) for f in SLOW_FIELDS)
_EVENT_BIT = {name: 1 << i for i, name in enumerate(EVENT_BITS)}
_COMMAND_CODE = {name: i + 1 for i, name in enumerate(COMMAND_CODES)}


class _Rusage(ctypes.Structure):
    _fields_ = [("utime", ctypes.c_long * 2), ("stime", ctypes.c_long * 2)] + [
        (f, ctypes.c_long) for f in ("maxrss", "ixrss", "idrss", "isrss", "minflt", "majflt",
                                     "nswap", "inblock", "oublock", "msgsnd", "msgrcv",
                                     "nsignals", "nvcsw", "nivcsw")]


def _fault_counter() -> Callable[[], int]:
    """The calling thread's page faults so far (``getrusage(RUSAGE_THREAD)`` into one reused
    struct: no allocation per call); a counter returning -1 where that is unavailable."""
    try:
        libc = ctypes.CDLL(ctypes.util.find_library("c") or None, use_errno=True)
        fn = libc.getrusage
        ru = _Rusage()
        ref = ctypes.byref(ru)
        if fn(1, ref) != 0:  # RUSAGE_THREAD (Linux)
            raise OSError("getrusage(RUSAGE_THREAD) failed")
    except (OSError, AttributeError):
        return lambda: -1

    def faults() -> int:
        fn(1, ref)
        return ru.minflt + ru.majflt

    return faults


def _event_bit(event: Any) -> int:
    kind = event.get("type") if isinstance(event, dict) else None
    return _EVENT_BIT.get(kind, 128) if isinstance(kind, str) else 128


def _bits_names(bits: int, names: tuple[str, ...]) -> list[str]:
    return [n for i, n in enumerate(names) if bits & (1 << i)]


class SlowPasses:
    """The slowest passes of the loop (see :data:`SLOW_FIELDS`), in a preallocated table.

    :meth:`offer` is called only for passes over ``floor_us``; it counts them and keeps the
    ``n`` slowest. ``flat`` (header + table) is what the RT process publishes."""

    def __init__(self, n: int = SLOW_PASSES, floor_us: float = 0.0) -> None:
        self.n = n
        self.flat = np.zeros(len(_SLOW_HEADER) + n * len(SLOW_FIELDS))
        self.table = self.flat[len(_SLOW_HEADER):].reshape(n, len(SLOW_FIELDS))
        self.floor_us = float(floor_us)
        self.flat[2] = self.floor_us
        self.rows = 0
        self.over_floor = 0
        self.bar_us = self.floor_us  # a pass must beat this to enter the table
        self.dirty = False

    def offer(self, values: tuple[float, ...]) -> None:
        self.over_floor += 1
        self.flat[0] = self.over_floor
        cost_us = values[2] + values[6]  # compute + lateness
        if cost_us <= self.bar_us:
            return
        table = self.table
        if self.rows < self.n:
            i = self.rows
            self.rows += 1
            self.flat[1] = self.rows
        else:
            i = int(np.argmin(table[:, 2] + table[:, 6]))
        table[i] = values
        if self.rows == self.n:
            self.bar_us = max(self.floor_us, float((table[:, 2] + table[:, 6]).min()))
        self.dirty = True

    @staticmethod
    def decode(snap: dict[str, float] | None) -> dict[str, Any]:
        """The published record as ``{"slow_passes": [row dicts, slowest first], ...}``."""
        if not snap:
            return {"slow_passes": [], "slow_over_floor": 0, "slow_floor_us": None}
        rows = []
        for i in range(int(snap.get("slow_rows", 0))):
            row: dict[str, Any] = {f: snap[f"slow{i}_{f}"] for f in SLOW_FIELDS}
            for f in ("pass", "events_pending", "command", "commands", "threads", "faults"):
                row[f] = int(row[f])
            code = row["command"]
            row["command"] = None if code == 0 else (
                COMMAND_CODES[code - 1] if 0 < code <= len(COMMAND_CODES) else "other")
            row["events"] = _bits_names(int(row.pop("event_bits")), EVENT_BITS)
            row["what"] = _bits_names(int(row.pop("pass_bits")), PASS_BITS)
            rows.append(row)
        rows.sort(key=lambda r: -(r["compute_us"] + r["lateness_us"]))
        return {"slow_passes": rows, "slow_over_floor": int(snap.get("slow_over_floor", 0)),
                "slow_floor_us": snap.get("slow_floor_us")}


class RtError(DeviceError, RuntimeError):
    """The RT process could not do what was asked."""


class RtStartError(RtError):
    """The RT process failed to start; the message carries the child's exception text."""


class RtNotRunning(RtError):
    """The RT process is not running (never started, shut down, or died)."""


def _check_factory_path(path: Any) -> str:
    if not isinstance(path, str) or path.count(":") != 1 or not all(path.split(":")):
        raise ValueError(
            f"tick_factory must be 'package.module:function' (e.g. {DEFAULT_TICK_FACTORY!r}), "
            f"got {path!r}"
        )
    return path


def load_factory(path: str) -> Callable[..., Any]:
    """Import ``"package.module:function"`` and return the function."""
    module_name, attr = _check_factory_path(path).split(":")
    module = importlib.import_module(module_name)
    try:
        fn = getattr(module, attr)
    except AttributeError:
        raise ValueError(f"tick_factory {path!r}: module {module_name!r} has no {attr!r}") from None
    if not callable(fn):
        raise ValueError(f"tick_factory {path!r} is not callable")
    return fn


@dataclass
class RtOptions:
    """Everything the RT process needs (picklable; built by :class:`RtClient`)."""

    ring_name: str
    status_name: str
    parent_pid: int
    rig: str = "sim"
    time_scale: float = 1.0
    tick_factory: str = DEFAULT_TICK_FACTORY
    tick_settings: dict[str, Any] = field(default_factory=dict)
    #: loop period (s of loop time); None: the tick's ``dt`` × rows per step
    period_s: float | None = None
    busy_wait_s: float = 3e-4
    realtime: bool = True
    cpu: int | None = None
    rt_priority: int = 10
    poll_every_ticks: int = 10
    parent_check_s: float = 0.05
    publish_every_s: float = 0.5
    #: consecutive deadline misses that e-stop the tick; 0 disables; None: as many ticks as
    #: fit in OVERRUN_LIMIT_S of loop time
    overrun_limit_ticks: int | None = None
    #: ticks run after an e-stop on the way out, so the safe state reaches the devices
    safe_ticks: int = 20
    max_commands_per_poll: int = 4
    #: shared-memory e-stop word (:mod:`backend.rt.estop_word`), checked every loop pass
    estop_name: str | None = None
    #: shared-memory slow-pass record (:class:`SlowPasses`, :data:`SLOW_RECORD_FIELDS`)
    slow_name: str | None = None
    #: rig kinds the server registered at run time (hardware.registry.runtime_kinds): the spawned
    #: process starts with the built-in kinds only and registers these before building the rig
    rig_kinds: tuple[Any, ...] = ()


def warm_trial_paths(tick: Any) -> float:
    """Run, once and before any deadline, the code a trial runs for the first time at its start
    (configuration validation, the seeker/objective/exercise registries' imports), when its
    seeker starts, at convergence and at its end; returns the seconds spent.

    The server runs with ``PYTHONDONTWRITEBYTECODE`` in places, so a lazy import costs a compile
    from source: measured 9-17 ms inside the pass that served the first ``start_trial`` command.
    Nothing here touches ``tick``'s state: the dry run is a throwaway :class:`RunningTrial` fed
    with constant activations. A tick without ``settings`` (a stand-in) is skipped."""
    settings = getattr(tick, "settings", None)
    if settings is None or not hasattr(settings, "emg_rate_hz"):
        return 0.0
    t0 = time.perf_counter()
    from backend.control.exercise import list_exercises
    from backend.control.objectives import get_spec as objective_spec
    from backend.control.objectives import objective_names
    from backend.control.seekers import SeekerContext, build_seeker, seeker_names
    from backend.rt.trial import RunningTrial, TrialConfig

    if jit.ENABLED:
        # the compiled trial path's state packing, which Tick imports at a trial's first block
        importlib.import_module("backend.rt.fastpath")
    for name in objective_names():
        objective_spec(name)
    for ex in list_exercises():
        TrialConfig.from_dict({"trial_id": 0, "exercise": ex.name})
    base = TrialConfig.from_dict({"trial_id": 0, "exercise": {"preset": "paper"}})
    dt = 1.0 / float(settings.emg_rate_hz)
    for name in seeker_names():
        with contextlib.suppress(Exception):  # a seeker that needs settings: warmed by its trial
            seeker = build_seeker(name, SeekerContext(dt, 0.0, base.t_rev_s, base.esc, None), {})
            seeker.step(1.0, 0.0)
    # One short trial on constant activations: the seeker starts after its warm-up revolution(s),
    # then a few revolutions of seeking, then the result (the evidence fit included).
    emit: Callable[..., None] = lambda *a, **k: None  # noqa: E731
    run = RunningTrial(base, settings, emit)
    act = [0.1] * 4
    n = int((float(settings.esc_start_revolutions) + 3.0) * base.t_rev_s / dt)
    theta = 0.0
    for _ in range(n):
        theta = run.sample(True, act, theta)
    run.result(interaction=(0.0, 0.0), defer_evidence=bool(getattr(tick, "defer_evidence", False)))
    return time.perf_counter() - t0


class _Stop(Exception):
    """Internal: leave the loop for ``reason``."""

    def __init__(self, reason: str) -> None:
        super().__init__(reason)
        self.reason = reason


def rt_main(options: RtOptions, channel: RtChannel) -> None:
    """Entry point of the RT process (see the module docstring)."""
    terminated = [False]

    def _on_sigterm(_signum: int, _frame: Any) -> None:
        terminated[0] = True

    signal.signal(signal.SIGTERM, _on_sigterm)
    # Ctrl-C reaches the whole process group; the server decides when the RT process stops.
    signal.signal(signal.SIGINT, signal.SIG_IGN)

    try:
        ring = RingWriter(options.ring_name)
        status = SharedRecord(TIMING_FIELDS, name=options.status_name)
        estop_word = EstopWord(options.estop_name) if options.estop_name else None
        slow_record = (SharedRecord(SLOW_RECORD_FIELDS, name=options.slow_name)
                       if options.slow_name else None)
        if options.rig_kinds:
            from hardware.registry import adopt

            adopt(options.rig_kinds)
        factory = load_factory(options.tick_factory)
        clock = MonotonicClock(options.time_scale)
        tick = factory(options.rig, clock=clock, time_scale=options.time_scale,
                       **options.tick_settings)
        rows = getattr(tick, "rows", None)
        block = rows.shape[0] if isinstance(rows, np.ndarray) and rows.ndim == 2 else 1
        if isinstance(rows, np.ndarray) and rows.ndim == 2 and rows.shape[1] != ring.width:
            raise ValueError(
                f"tick.rows has {rows.shape[1]} columns, the ring {ring.width} (the server sized it "
                f"from the rig string's joint count, hardware.registry.rig_joint_count)")
        period_s = options.period_s or float(getattr(tick, "dt", 1.0 / EMG_RATE_HZ)) * block
        if hasattr(tick, "defer_evidence"):
            # A trial's end-of-trial evidence fit (~6 ms, 400 bootstrap draws) runs in the server
            # (RtClient.poll_events completes it), never inside a loop pass.
            tick.defer_evidence = True
        kernels_load_s = warm_up()  # numba's import and cache load, before any deadline
        trial_warm_s = warm_trial_paths(tick)  # a trial's first-use imports, before any deadline
    except BaseException:
        channel.announce_failure(traceback.format_exc())
        channel.close(flush=False)
        sys.exit(1)

    rt_info = (
        try_realtime(options.cpu, options.rt_priority)
        if options.realtime
        else {"sched_fifo": False, "priority": None, "affinity": None, "timer_slack_ns": None,
              "errors": {}}
    )
    rt_info["requested"] = options.realtime
    # Accelerated simulation is best effort: when the loop cannot keep up with the time scale it
    # runs as fast as it can (re-anchoring its deadlines) rather than accumulating an ever-growing
    # lag; at time scale 1 every deadline counts.
    pacer = Pacer(period_s, busy_wait_s=options.busy_wait_s, time_scale=options.time_scale,
                  max_lag_s=None if options.time_scale == 1.0 else 0.05)
    loop = _Loop(options, channel, tick, ring, status, pacer, block, terminated, estop_word,
                 slow_record)
    exit_code = 0
    gc.collect()
    gc.freeze()
    gc.disable()
    try:
        loop.run(ready_info={
            "pid": os.getpid(),
            "period_s": period_s,
            "block": block,
            "overrun_limit_ticks": loop.overrun_limit_ticks,
            "realtime": rt_info,
            "kernels_load_s": kernels_load_s,
            "trial_warm_s": trial_warm_s,
        })
    except _Stop as stop:
        exit_code = loop.finish(stop.reason)
    except BaseException:
        text = traceback.format_exc()
        sys.stderr.write(f"RT loop crashed:\n{text}")
        loop.crash(text)
        exit_code = 1
    finally:
        gc.enable()
    sys.exit(exit_code)


class _Loop:
    """The RT loop and its housekeeping (one instance per RT process)."""

    def __init__(self, options: RtOptions, channel: RtChannel, tick: Any, ring: RingWriter,
                 status: SharedRecord, pacer: Pacer, block: int, terminated: list[bool],
                 estop_word: EstopWord | None = None,
                 slow_record: SharedRecord | None = None) -> None:
        self.o = options
        self.slow = SlowPasses(
            floor_us=SLOW_FLOOR_PERIODS * float(getattr(pacer, "wall_period_s", 0.0)) * 1e6)
        self.slow_record = slow_record
        # what the current pass did, for the slow-pass record (set by service/forward_events)
        self._pass_bits = 0
        self._pass_events = 0
        self._pass_command = 0
        self._pass_commands = 0
        self.estop_word = estop_word
        self.commands_late = 0
        self.channel = channel
        self.tick = tick
        self.ring = ring
        self.status = status
        self.pacer = pacer
        self.block = block
        self.terminated = terminated
        self.overrun_latched = False
        self.overrun_estops = 0
        self.overrun_limit_ticks = (
            max(1, math.ceil(OVERRUN_LIMIT_S / pacer.period_s))
            if options.overrun_limit_ticks is None else options.overrun_limit_ticks
        )
        self.shutdown = False
        self.parent_gone = False
        now = time.perf_counter()
        self.next_parent_check = now + options.parent_check_s
        self.next_publish = now + options.publish_every_s

    # ------------------------------------------------------------------ the loop
    def run(self, ready_info: dict[str, Any]) -> None:
        tick = self.tick
        step = tick.step
        wait = self.pacer.wait
        if self.block == 1:
            push = self.ring.push
            publish_row: Callable[[], None] = lambda: push(tick.row)  # noqa: E731
        else:
            push_block = self.ring.push_block
            publish_row = lambda: push_block(tick.rows)  # noqa: E731
        poll_every = max(1, int(self.o.poll_every_ticks))
        service = self.service
        word = self.estop_word
        # one shared-memory load per pass; a loop without a word never sees a request
        estop_pending: Callable[[], bool] = word.pending if word is not None else (lambda: False)
        take_estop = self.take_estop

        clock = time.perf_counter
        cpu = time.thread_time
        floor_s = self.slow.floor_us * 1e-6
        note_slow = self.note_slow
        faults = _fault_counter()

        self.pacer.start()
        wait()
        step()
        publish_row()
        self.channel.announce_ready(ready_info)
        self.publish()
        k = poll_every
        c3 = cpu()
        was_late = False
        while True:
            lateness = wait()
            took_estop = False
            if estop_pending():
                take_estop()  # before this pass's robot I/O: the pass already goes safe
                took_estop = True
            t0 = clock()  # the slow-pass record's clocks start after the e-stop check
            c0 = cpu()
            f0 = faults()
            step()
            t1 = clock()
            publish_row()
            k -= 1
            if k == 0:
                k = poll_every
                t2 = clock()
                service()
            else:
                t2 = 0.0
            t3 = clock()
            # a slow pass, or the first late one (its successors only catch up)
            late = lateness > floor_s
            if t3 - t0 > floor_s or (late and not was_late):
                f1 = faults()
                note_slow(lateness, t0, t1, t2, t3, cpu() - c0, c0 - c3,
                          f1 - f0 if f0 >= 0 else -1, took_estop)
            was_late = late
            c3 = cpu()

    def note_slow(self, lateness: float, t0: float, t1: float, t2: float, t3: float,
                  cpu_s: float, wait_cpu_s: float, faults: int = -1,
                  took_estop: bool = False) -> None:
        """Offer a slow or late pass to the slow-pass record (``t2`` 0: the pass ran no
        service)."""
        served = t2 > 0.0
        events_bits = self._pass_events if served else 0
        tick_events = getattr(self.tick, "events", None)
        if not isinstance(tick_events, list):
            tick_events = []
        pending = len(tick_events)
        for ev in tick_events:
            events_bits |= _event_bit(ev)
        origin = self.pacer.t_origin or t0
        self.slow.offer((
            float(self.pacer.ticks - 1), t0 - origin, (t3 - t0) * 1e6, (t1 - t0) * 1e6,
            (t3 - t2) * 1e6 if served else 0.0, cpu_s * 1e6, lateness * 1e6, wait_cpu_s * 1e6,
            float(threading.active_count()), float(faults), float(pending),
            float(events_bits), float(self._pass_command if served else 0),
            float(self._pass_commands if served else 0),
            float((self._pass_bits if served else 0) | (4 if took_estop else 0)),
        ))

    # ------------------------------------------------------------------ between ticks
    def service(self) -> None:
        """Commands, events, overrun check, parent check, timing publication. Raises _Stop."""
        channel = self.channel
        tick = self.tick
        self._pass_bits = 1
        self._pass_events = 0
        self._pass_command = 0
        self._pass_commands = 0
        for _ in range(self.o.max_commands_per_poll):
            try:
                msg = channel.poll()
            except ChannelClosed:
                self.parent_gone = True
                raise _Stop("parent") from None
            if msg is None:
                break
            req_id, cmd = msg
            if not self._pass_commands:
                kind = cmd.get("type") if isinstance(cmd, dict) else None
                self._pass_command = _COMMAND_CODE.get(kind, -1) if isinstance(kind, str) else -1
            self._pass_commands += 1
            resp = self._deadline_command(cmd)
            if isinstance(cmd, dict) and cmd.get("type") == "shutdown":
                self.shutdown = True
            try:
                channel.respond(req_id, resp)
            except ChannelClosed:
                self.parent_gone = True
                raise _Stop("parent") from None
        self.forward_events()

        limit = self.overrun_limit_ticks
        if limit > 0:
            if self.pacer.consecutive_misses >= limit:
                if not self.overrun_latched:
                    self.overrun_latched = True
                    self.overrun_estops += 1
                    self._command({"type": "estop", "reason": "overrun", "cause": "overrun"})
                    self.forward_events()
            elif self.pacer.consecutive_misses == 0:
                self.overrun_latched = False

        now = time.perf_counter()
        if now >= self.next_parent_check:
            self.next_parent_check = now + self.o.parent_check_s
            if os.getppid() != self.o.parent_pid:
                self.parent_gone = True
                raise _Stop("parent")
        if now >= self.next_publish:
            self.next_publish = now + self.o.publish_every_s
            self._pass_bits |= 2
            self.publish()
        if self.terminated[0]:
            raise _Stop("terminated")
        if self.shutdown or getattr(tick, "shutdown_requested", False):
            raise _Stop("shutdown")

    def take_estop(self) -> None:
        """Latch the e-stop posted on the e-stop word and acknowledge it (see
        :mod:`backend.rt.estop_word`)."""
        word = self.estop_word
        if word is None:
            return
        prev = word.seen
        seq, reason = word.take()
        if self._command({"type": "estop", "reason": reason}).get("ok"):
            word.ack(seq)  # acknowledged only once latched ...
        else:
            word.seen = prev  # ... else taken again on the next pass
        self.forward_events()

    def _deadline_command(self, cmd: Any) -> dict[str, Any]:
        """Apply a command from the channel unless it is past its deadline (a server that gave
        up waiting must never see it run later: a ghost trial start, a late reset)."""
        if isinstance(cmd, dict) and DEADLINE_KEY in cmd:
            cmd = dict(cmd)
            deadline = cmd.pop(DEADLINE_KEY)
            if (isinstance(deadline, int | float) and cmd.get("type") not in NEVER_LATE
                    and time.monotonic() > deadline - DEADLINE_MARGIN_S):
                self.commands_late += 1
                return {"ok": False, "late": True,
                        "error": f"command {cmd.get('type')!r} reached the RT process after its "
                        "deadline and was dropped"}
        if isinstance(cmd, dict) and cmd.get("type") == "reset":
            return self._reset(cmd)
        return self._command(cmd)

    def _reset(self, cmd: dict[str, Any]) -> dict[str, Any]:
        """A reset is refused while the loop still overruns; once accepted the overrun watchdog
        is re-armed at once (it would otherwise wait for a met deadline)."""
        cmd = dict(cmd)
        stamp = cmd.pop(RESET_ESTOP_SEQ_KEY, None)
        word = self.estop_word
        if word is not None:
            if word.pending():
                self.take_estop()  # posted before this reset was served: latched first
            if isinstance(stamp, int) and word.request_seq() > stamp:
                return {"ok": False, "estop_newer": True,
                        "error": "an e-stop was posted after this reset was sent; it stays latched"}
        limit = self.overrun_limit_ticks
        misses = self.pacer.consecutive_misses
        if limit > 0 and misses >= limit:
            return {"ok": False, "error": f"the RT loop is still overrunning ({misses} consecutive "
                    "deadline misses); reduce the load, then reset"}
        resp = self._command(cmd)
        if resp.get("ok"):
            self.overrun_latched = False
        return resp

    def _command(self, cmd: Any) -> dict[str, Any]:
        try:
            resp = self.tick.command(cmd)
        except Exception as exc:  # noqa: BLE001 - the loop must survive a bad command
            return {"ok": False, "error": f"command failed in the RT process: {exc!r}"}
        return resp if isinstance(resp, dict) else {"ok": False, "error": f"bad answer {resp!r}"}

    def forward_events(self) -> None:
        events = self.tick.drain_events()
        if events:
            bits = self._pass_events
            for event in events:
                self.channel.emit(event)
                bits |= _event_bit(event)
            self._pass_events = bits

    def publish(self) -> None:
        stats = self.pacer.stats()
        recent = self.pacer.roll_window()
        values: dict[str, float] = {k: float(v) for k, v in stats.items() if k in TIMING_FIELDS}
        values.update(
            heartbeat_monotonic_s=time.monotonic(),
            recent_ticks=float(recent["ticks"]),
            recent_misses=float(recent["misses"]),
            recent_lateness_p99_us=float(recent["lateness_p99_us"]),
            recent_lateness_max_us=float(recent["lateness_max_us"]),
            recent_compute_p99_us=float(recent["compute_p99_us"]),
            events_sent=float(self.channel.events_sent),
            events_dropped=float(self.channel.events_dropped),
            overrun_estops=float(self.overrun_estops),
            t_loop_s=self.pacer.ticks * self.pacer.period_s,
            behind_s=max(0.0, self.pacer.behind_s()),
            reanchors=float(self.pacer.reanchors),
            # loop seconds per wall second since start: the achieved time scale
            speed_factor=self.pacer.ticks * self.pacer.period_s
            / max(1e-9, time.perf_counter() - (self.pacer.t_origin or time.perf_counter())),
        )
        self.status.write(values)
        slow = self.slow
        if slow.dirty and self.slow_record is not None:
            slow.dirty = False
            self.slow_record.write_array(slow.flat)

    # ------------------------------------------------------------------ exits
    def _safe_ticks(self) -> None:
        tick = self.tick
        for _ in range(max(0, self.o.safe_ticks)):
            self.pacer.wait()
            tick.step()
            if self.block == 1:
                self.ring.push(tick.row)
            else:
                self.ring.push_block(tick.rows)

    def finish(self, reason: str) -> int:
        """Bring the tick to its safe state and release everything; returns the exit code."""
        if reason == "parent":
            self._command({"type": "estop", "reason": "server process died"})
        elif reason == "terminated":
            self._command({"type": "estop", "reason": "RT process terminated"})
        self._safe_ticks()
        close = getattr(self.tick, "close", None)
        if callable(close):
            try:
                close()
            except Exception as exc:  # noqa: BLE001 - leaving anyway
                sys.stderr.write(f"RT process: tick.close() failed: {exc!r}\n")
        if not self.parent_gone:
            self.forward_events()
        self.publish()
        self.ring.close()
        self.status.close()
        if self.slow_record is not None:
            self.slow_record.close()
        if self.estop_word is not None:
            self.estop_word.close()
        # Queued events (the e-stop) must reach a live server; once it is gone nobody reads
        # the queue, so do not wait on it.
        self.channel.close(flush=not self._parent_gone())
        return 0

    def crash(self, text: str) -> None:
        """The loop raised: e-stop if possible, report, release."""
        self._command({"type": "estop", "reason": "RT loop crashed"})
        # No more ticks will run: command the safe state (gravity support) once, directly.
        with contextlib.suppress(Exception):
            tick = self.tick
            tick.rig.robot.write(tick.model.gravity(tick.q))
        last = text.strip().splitlines()[-1] if text.strip() else "unknown error"
        self.channel.emit({"type": "fault", "reason": f"RT loop crashed: {last}", "flags": 0,
                           "t_wall": time.time()})
        # Already failing: release what we can, whatever else breaks.
        with contextlib.suppress(Exception):
            self.forward_events()
        close = getattr(self.tick, "close", None)
        if callable(close):
            with contextlib.suppress(Exception):
                close()
        self.ring.close()
        self.status.close()
        if self.slow_record is not None:
            self.slow_record.close()
        if self.estop_word is not None:
            self.estop_word.close()
        self.channel.close(flush=not self._parent_gone())

    def _parent_gone(self) -> bool:
        return self.parent_gone or os.getppid() != self.o.parent_pid


# ====================================================================== server side
def _check_number(value: Any, name: str, *, positive: bool = True) -> float:
    if isinstance(value, bool) or not isinstance(value, int | float) or not math.isfinite(value):
        raise ValueError(f"{name} must be a finite number, got {value!r}")
    if positive and value <= 0:
        raise ValueError(f"{name} must be > 0, got {value!r}")
    return float(value)


def _sendable_kinds(rig: str) -> tuple[Any, ...]:
    """The run-time-registered rig kinds (hardware.registry.runtime_kinds) that can go to the
    spawned RT process: a kind pickles when its factory is a ``"module:function"`` string or a
    module-level function (sent by name, imported by the child). ValueError when the kind ``rig``
    names is one that cannot go (a lambda, a closure, a bound method): the child could not build
    that rig; any other such kind is left out (the child does not need it)."""
    import pickle

    from hardware.registry import runtime_kinds

    head = rig.partition(":")[0]
    out = []
    for kind in runtime_kinds():
        try:
            pickle.dumps(kind)
        except Exception as exc:
            if kind.name == head:
                raise ValueError(
                    f"rig kind {kind.name!r} was registered with a factory the RT process cannot "
                    f"import ({type(exc).__name__}: {exc}); register it with a 'module:function' "
                    f"string or a module-level function") from None
            continue
        out.append(kind)
    return tuple(out)


def _rig_layout(rig: str, extra_slots: Any) -> TelemetryLayout:
    from hardware.registry import RigSpecError, rig_joint_count

    try:
        n = rig_joint_count(rig)
    except RigSpecError:
        n = 4  # a test tick factory's own rig name: the WAM's layout (the child checks the width)
    return layout(n, int(extra_slots))


def _complete_trial_result(event: dict[str, Any]) -> None:
    """The RT process defers a trial's evidence fit to the server (``Tick.defer_evidence``):
    complete it in the ``trial_ended`` event's result. A failing fit must not lose the event:
    the block then says why."""
    try:
        complete_evidence(event.get("result"))
    except Exception as exc:  # noqa: BLE001 - the event (the trial's end) matters more
        log.exception("trial %s: the evidence fit failed", event.get("trial_id"))
        result = event.get("result")
        if isinstance(result, dict):
            result["evidence"] = {"reason": f"the evidence fit failed: {exc!r}"}


class RtClient:
    """Server-side handle of the RT process (see ``docs/INTERFACES.md``).

    ``ring_seconds`` is in loop seconds (at ``time_scale`` s it spans ``ring_seconds / s`` of
    wall time; ``rows_per_s`` defaults to the tick's ``emg_rate_hz`` or 2000). Keyword-only
    options tune the process:

    * ``realtime``: try SCHED_FIFO (``rt_priority``), affinity (``cpu``) and a 1 ns timer slack;
      default: only at ``time_scale`` 1. What the OS refused is logged at start.
    * ``busy_wait_s``: spin this long before each deadline instead of sleeping.
    * ``period_s``: loop period; default the tick's ``dt`` × rows per step.
    * ``overrun_limit_ticks``: consecutive deadline misses that e-stop the tick ("overrun");
      default :data:`OVERRUN_LIMIT_S` of loop time at ``time_scale`` 1, disabled (0) otherwise.
    * ``poll_every_ticks``: command/event service interval; ``safe_ticks``: ticks run after an
      e-stop on the way out; ``start_timeout_s``; ``events_maxsize`` (events beyond are dropped
      and counted).

    Every other keyword argument goes to the tick factory. Thread-safe: commands are
    serialised; ring reads need no lock.
    """

    def __init__(self, rig: str = "sim", time_scale: float = 1.0, ring_seconds: float = 30.0,
                 tick_factory: str = DEFAULT_TICK_FACTORY, *, realtime: bool | None = None,
                 cpu: int | None = None, rt_priority: int = 10, busy_wait_s: float = 3e-4,
                 period_s: float | None = None, overrun_limit_ticks: int | None = None,
                 poll_every_ticks: int = 10, rows_per_s: float | None = None,
                 start_timeout_s: float = 60.0, events_maxsize: int = 1024,
                 safe_ticks: int = 20, **tick_settings: Any) -> None:
        if not isinstance(rig, str) or not rig:
            raise ValueError(f"rig must be a non-empty rig string such as 'sim', got {rig!r}")
        self.rig = rig
        #: the telemetry rows' layout: the rig's joint count (known from the rig string without
        #: building it) and the tick's objective extra-output slots; the ring is this wide
        self.layout: TelemetryLayout = _rig_layout(rig, tick_settings.get("obj_extra_slots", 0))
        self.time_scale = _check_number(time_scale, "time_scale")
        self.ring_seconds = _check_number(ring_seconds, "ring_seconds")
        self.tick_factory = _check_factory_path(tick_factory)
        if cpu is not None and (isinstance(cpu, bool) or not isinstance(cpu, int) or cpu < 0):
            raise ValueError(f"cpu must be a CPU index >= 0 or None, got {cpu!r}")
        if period_s is not None:
            _check_number(period_s, "period_s")
        _check_number(busy_wait_s, "busy_wait_s", positive=False)
        if busy_wait_s < 0:
            raise ValueError(f"busy_wait_s must be >= 0, got {busy_wait_s!r}")
        if overrun_limit_ticks is None and self.time_scale != 1.0:
            # Only real time has deadlines that matter; faster-than-real-time may lag.
            overrun_limit_ticks = 0
        if overrun_limit_ticks is not None and (
                not isinstance(overrun_limit_ticks, int) or overrun_limit_ticks < 0):
            raise ValueError(
                f"overrun_limit_ticks must be an integer >= 0 (0 disables), got {overrun_limit_ticks!r}"
            )
        if not isinstance(poll_every_ticks, int) or poll_every_ticks < 1:
            raise ValueError(f"poll_every_ticks must be an integer >= 1, got {poll_every_ticks!r}")
        if rows_per_s is None:
            rows_per_s = float(tick_settings.get("emg_rate_hz", EMG_RATE_HZ))
        self._capacity = max(
            16, int(math.ceil(self.ring_seconds * _check_number(rows_per_s, "rows_per_s")))
        )
        if realtime is None:
            # SCHED_FIFO buys nothing for faster-than-real-time simulation, which may run flat out.
            realtime = self.time_scale == 1.0
        self._start_timeout_s = _check_number(start_timeout_s, "start_timeout_s")
        self._events_maxsize = events_maxsize
        self._opts: dict[str, Any] = dict(
            rig=rig, time_scale=self.time_scale, tick_factory=tick_factory,
            tick_settings=dict(tick_settings), period_s=period_s, busy_wait_s=float(busy_wait_s),
            realtime=bool(realtime), cpu=cpu, rt_priority=int(rt_priority),
            poll_every_ticks=poll_every_ticks, overrun_limit_ticks=overrun_limit_ticks,
            safe_ticks=int(safe_ticks), rig_kinds=_sendable_kinds(rig),
        )
        self._proc: Any = None
        self._channel: ServerChannel | None = None
        self._ring: RingReader | None = None
        self._status: SharedRecord | None = None
        self._slow: SharedRecord | None = None
        self._estop_word: EstopWord | None = None
        self._info: dict[str, Any] = {}
        self._stopping = False
        self._death_reported = False
        self._pending: list[dict[str, Any]] = []

    # ------------------------------------------------------------------ lifecycle
    def start(self) -> None:
        """Spawn the RT process and wait until its loop runs (``start_timeout_s``).

        Raises :class:`RtStartError` with the child's exception text when building the tick
        failed, or when the process died or did not start in time.
        """
        if self._proc is not None:
            raise RtError("this RtClient was already started; create a new one")
        ctx = mp.get_context("spawn")
        self._ring = RingReader.create(self._capacity, self.layout.width)
        self._status = SharedRecord(TIMING_FIELDS)
        self._slow = SharedRecord(SLOW_RECORD_FIELDS)
        self._channel = make_channel(ctx, self._events_maxsize)
        self._estop_word = EstopWord()
        options = RtOptions(ring_name=self._ring.name, status_name=self._status.name,
                            parent_pid=os.getpid(), estop_name=self._estop_word.name,
                            slow_name=self._slow.name, **self._opts)
        self._proc = ctx.Process(target=rt_main, args=(options, self._channel.rt_end),
                                 name="myoseek-rt", daemon=True)
        try:
            self._proc.start()
        except BaseException:
            self._release()
            raise
        # Our copy of the child's pipe end must go, or the child never sees EOF when we die.
        self._channel.close_rt_end()
        timeout_s = self._start_timeout_s
        if cache_cold():
            # the child compiles the kernels before its first deadline (once per install):
            # a minute or two on a small machine, which start_timeout_s is not meant to cover
            timeout_s = max(timeout_s, COLD_START_TIMEOUT_S)
            log.warning("first start of the RT process with these kernels: compiling them into the "
                        "numba cache (about a minute; later starts load them in ~2 s)")
        try:
            self._info = self._channel.wait_ready(timeout_s, is_alive=self._proc.is_alive)
        except (ChannelError, CommandTimeout) as exc:
            self._stopping = True
            self._proc.join(2.0)  # a child that announced its failure exits by itself
            self._kill()
            code = self._proc.exitcode
            self._release()
            raise RtStartError(
                f"RT process failed to start (rig {self.rig!r}, tick_factory "
                f"{self.tick_factory!r}, exit code {code}): {exc}"
            ) from None
        rt = self._info.get("realtime") or {}
        if self._opts["realtime"] and rt.get("errors"):
            log.warning("RT process %s runs without some real-time settings: %s",
                        self._info.get("pid"), "; ".join(rt["errors"].values()))

    def shutdown(self, timeout_s: float = 3.0) -> None:
        """Ask the RT process to go safe and exit; terminate/kill it after ``timeout_s``;
        release the shared memory (unlinked). Idempotent."""
        if self._proc is None:
            return
        self._stopping = True
        if self._proc.is_alive() and self._channel is not None:
            with contextlib.suppress(CommandTimeout, ChannelError):
                self._channel.request({"type": "shutdown"}, timeout_s=timeout_s)
            deadline = time.monotonic() + timeout_s
            while self._proc.is_alive() and time.monotonic() < deadline:
                self._proc.join(0.02)
                self._pending.extend(self._channel.poll_events())
        self._kill()
        if self._channel is not None:
            self._pending.extend(self._channel.poll_events())
        self._release()

    def _kill(self) -> None:
        proc = self._proc
        if proc is None:
            return
        if proc.is_alive():
            proc.terminate()
            proc.join(1.0)
        if proc.is_alive():
            proc.kill()
            proc.join(2.0)

    def _release(self) -> None:
        for res in (self._channel, self._ring, self._status, self._estop_word, self._slow):
            if res is not None:
                res.close()
        self._estop_word = None
        self._slow = None
        self._channel = None
        self._ring = None
        self._status = None

    def __enter__(self) -> RtClient:
        self.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self.shutdown()

    # ------------------------------------------------------------------ state
    @property
    def alive(self) -> bool:
        """True while the RT process runs."""
        return self._proc is not None and self._proc.is_alive()

    @property
    def exitcode(self) -> int | None:
        """The RT process's exit code (negative: killed by that signal); None while it runs."""
        return None if self._proc is None else self._proc.exitcode

    @property
    def pid(self) -> int | None:
        return None if self._proc is None else self._proc.pid

    @property
    def info(self) -> dict[str, Any]:
        """What the RT process reported at start: pid, period_s, block, realtime outcome."""
        return dict(self._info)

    @property
    def ring_name(self) -> str | None:
        return None if self._ring is None else self._ring.name

    @property
    def write_count(self) -> int:
        """Rows written so far (a cursor that skips everything already in the ring)."""
        return self._need_ring().write_count

    # ------------------------------------------------------------------ traffic
    def send(self, cmd: dict[str, Any], timeout_s: float = 2.0) -> dict[str, Any]:
        """Forward ``cmd`` to ``Tick.command`` and return its answer.

        Raises :class:`RtNotRunning` when the process is not running and :class:`CommandTimeout`
        when no answer came within ``timeout_s``.
        """
        if self._channel is None or not self.alive:
            raise RtNotRunning(self._not_running_text())
        if isinstance(cmd, dict) and cmd.get("type") == "shutdown":
            self._stopping = True
        if (isinstance(cmd, dict) and cmd.get("type") == "reset"
                and RESET_ESTOP_SEQ_KEY not in cmd and self._estop_word is not None):
            cmd = {**cmd, RESET_ESTOP_SEQ_KEY: self._estop_word.request_seq()}
        try:
            return self._channel.request(cmd, timeout_s=timeout_s)
        except ChannelClosed:
            raise RtNotRunning(self._not_running_text()) from None

    def estop_seq(self) -> int | None:
        """The e-stop word's newest request number (None before start): a reset sent with it
        (``{"type": "reset", "estop_seq": n}``) is refused by the RT process if an e-stop was
        posted after it was taken."""
        word = self._estop_word
        return None if word is None else word.request_seq()

    def latch_estop(self, reason: str, timeout_s: float = 0.5) -> bool:
        """Latch the e-stop through the e-stop word, bypassing the command channel (a command in
        flight never delays it). True once the RT process acknowledged it (within ``timeout_s``
        s, normally one loop pass); False if it did not in time. Raises :class:`RtNotRunning`
        when the process is not running. Thread-safe."""
        word = self._estop_word
        if word is None or not self.alive:
            raise RtNotRunning(self._not_running_text())
        seq = word.request(reason)
        return word.wait_ack(seq, _check_number(timeout_s, "timeout_s"))

    def read_new(self, cursor: int, max_rows: int | None = None) -> tuple[np.ndarray, int, int]:
        """Ring rows since ``cursor``: ``(rows (n, layout.width), new_cursor, lost)``."""
        return self._need_ring().read_new(cursor, max_rows)

    def latest(self) -> np.ndarray | None:
        """The newest row, or None before the first."""
        return self._need_ring().latest()

    def poll_events(self) -> list[dict[str, Any]]:
        """Events from the tick since the last call, oldest first; after the RT process died
        unexpectedly, one ``{"type": "fault", "reason": "RT process died (exit code N)"}``.
        Meant for one consumer (the server's event task)."""
        events, self._pending = self._pending, []
        if self._channel is not None:
            events.extend(self._channel.poll_events())
        proc = self._proc
        if (proc is not None and not self._stopping and not self._death_reported
                and not proc.is_alive()):
            self._death_reported = True
            if self._channel is not None:
                events.extend(self._channel.poll_events())
            events.append({
                "type": "fault",
                "reason": f"RT process died (exit code {proc.exitcode})",
                "flags": 0,
                "t_wall": time.time(),
            })
        for ev in events:
            if isinstance(ev, dict) and ev.get("type") == "trial_ended":
                _complete_trial_result(ev)
        return events

    def timing(self) -> dict[str, Any]:
        """Loop timing as last published by the RT process (every ~0.5 s).

        Keys: ticks, misses, miss_rate, lateness_p50_us, lateness_p99_us, lateness_max_us,
        compute_p50_us, compute_p99_us, compute_max_us, max_consecutive_misses,
        consecutive_misses, recent_* (last interval), events_sent, events_dropped,
        overrun_estops, t_loop_s, behind_s, heartbeat_age_s, alive, sched_fifo, affinity,
        period_s, overrun_limit_ticks, time_scale; ``slow_passes`` (the slowest passes since
        start, slowest first, each with :data:`SLOW_FIELDS`, ``events`` and ``what`` decoded),
        ``slow_over_floor`` (passes slower than ``slow_floor_us``, half a period).
        """
        snap = self._status.read() if self._status is not None else None
        out: dict[str, Any] = {name: 0 for name in TIMING_FIELDS}
        if snap is not None:
            for key, value in snap.items():
                out[key] = int(value) if key in _INT_FIELDS else value
        heartbeat = out.pop("heartbeat_monotonic_s")
        out["heartbeat_age_s"] = time.monotonic() - heartbeat if snap is not None else None
        rt = self._info.get("realtime") or {}
        out["sched_fifo"] = bool(rt.get("sched_fifo", False))
        out["affinity"] = rt.get("affinity")
        out["period_s"] = self._info.get("period_s")
        out["overrun_limit_ticks"] = self._info.get("overrun_limit_ticks")
        out["time_scale"] = self.time_scale
        out["alive"] = self.alive
        # the slowest loop passes and what happened in them (SlowPasses, SLOW_FIELDS)
        out.update(SlowPasses.decode(self._slow.read() if self._slow is not None else None))
        return out

    # ------------------------------------------------------------------ helpers
    def _need_ring(self) -> RingReader:
        if self._ring is None:
            raise RtNotRunning("the telemetry ring is not available (RtClient not started or shut down)")
        return self._ring

    def _not_running_text(self) -> str:
        if self._proc is None:
            return "the RT process was not started (call start())"
        if self._channel is None:
            return "the RT process was shut down"
        return f"the RT process is not running (exit code {self._proc.exitcode})"

