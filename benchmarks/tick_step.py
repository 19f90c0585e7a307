"""Cost of :meth:`Tick.step` alone: the tick replays a recorded simulated session, so neither the
simulated subject nor the arm is in the timing.

A fixed-seed headless ESC trial with the default exercise (resist: interaction law, Jᵀ F) is run
once on the simulated rig and every robot read and EMG block it gave the tick is recorded. Then a
fresh tick on a replay rig (the same robot model and display plane; reads return the recording,
writes are dropped) runs the same trial configuration, once with ``block`` = the decimation (4, as
headless runs step) and once with ``block`` = 1 (as the real-time process steps), and the time per
EMG sample is measured with the garbage collector off, as in the real-time loop. The tick's own
feedback does not reach the recording, so θ and the torques differ from the recorded run; the work
per sample is the same (the ESC, the rate limiter, the interaction law and the telemetry row run
on every sample).

Prints the median over the repeats of µs per EMG sample for each block size (and the best
repeat), wall-clock and CPU time of the process (the CPU time is the steadier number on a shared
machine); ``--json`` prints one JSON object.

Usage: ``python benchmarks/tick_step.py [--seconds S] [--repeats R] [--json]``
"""

from __future__ import annotations

import argparse
import gc
import json
import statistics
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from backend.kernels import warm_up  # noqa: E402
from backend.rt.runner import HeadlessSession  # noqa: E402
from backend.rt.tick import Tick, TickSettings  # noqa: E402
from hardware.interfaces import DeviceState, EmgSource, IoStatus, Rig, Robot, RobotState  # noqa: E402

TRIAL = {"weights": [1, 5, 3, 5], "theta0_rad": 0.3, "stop_on_convergence": False, "exercise": "resist"}


class _ReplayRobot(Robot):
    def __init__(self, states: list[RobotState]) -> None:
        self._states = states
        self._i = 0
        self.state = DeviceState.ACTIVE

    def configure(self) -> None: ...

    def activate(self) -> None: ...

    def deactivate(self) -> None: ...

    def close(self) -> None: ...

    def read(self) -> tuple[IoStatus, RobotState]:
        st = self._states[self._i % len(self._states)]
        self._i += 1
        return IoStatus.OK, st

    def write(self, tau_nm: np.ndarray) -> IoStatus:
        return IoStatus.OK


class _ReplayEmg(EmgSource):
    def __init__(self, samples: np.ndarray) -> None:
        self._x = samples
        self._i = 0
        self.n_channels = samples.shape[1]
        self.state = DeviceState.ACTIVE

    def start(self) -> None: ...

    def stop(self) -> None: ...

    def read(self, max_samples: int | None = None) -> tuple[IoStatus, np.ndarray]:
        n = max_samples or 1
        i = self._i
        if i + n > self._x.shape[0]:
            i = 0
        self._i = i + n
        return IoStatus.OK, self._x[i:i + n]


def record(seconds: float) -> tuple[list[RobotState], np.ndarray, Rig]:
    """Run the trial on the simulated rig; returns its robot reads, its EMG and the rig."""
    sess = HeadlessSession(subject="default", seed=0, settle_s=1.0)
    rig = sess.rig
    states: list[RobotState] = []
    blocks: list[np.ndarray] = []
    read_robot, read_into, read_emg = rig.robot.read, rig.robot.read_into, rig.emg.read

    def robot_read() -> tuple[IoStatus, RobotState]:
        status, st = read_robot()
        states.append(RobotState(np.array(st.q_rad, dtype=float), np.array(st.dq_rad_s, dtype=float), st.t_s))
        return status, st

    def robot_read_into(q: np.ndarray, dq: np.ndarray) -> IoStatus:
        # the tick reads through read_into (the simulated robot's steady case skips read())
        status = read_into(q, dq)
        states.append(RobotState(np.array(q, dtype=float), np.array(dq, dtype=float), 0.0))
        return status

    def emg_read(max_samples: int | None = None) -> tuple[IoStatus, np.ndarray]:
        status, x = read_emg(max_samples)
        blocks.append(np.array(x, dtype=float))
        return status, x

    rig.robot.read, rig.robot.read_into, rig.emg.read = (  # type: ignore[method-assign]
        robot_read, robot_read_into, emg_read)
    try:
        sess.run_trial({**TRIAL, "max_duration_s": seconds}, record=False)
    finally:
        rig.robot.read, rig.robot.read_into, rig.emg.read = (  # type: ignore[method-assign]
            read_robot, read_into, read_emg)
        sess.close()
    return states, np.ascontiguousarray(np.concatenate(blocks)), rig


def time_replay(states: list[RobotState], emg: np.ndarray, sim_rig: Rig, seconds: float,
                block: int) -> tuple[float, float]:
    """(wall, CPU) µs per EMG sample of Tick.step over ``seconds`` of the trial."""
    rig = Rig(name="replay", robot=_ReplayRobot(states), emg=_ReplayEmg(emg), simulated=True,
              robot_model=sim_rig.robot_model, display_plane=sim_rig.display_plane, q_des=sim_rig.q_des)
    tick = Tick(rig, TickSettings(), block=block)
    for _ in range(int(0.5 / (block * tick.dt))):  # settle the filters before the trial
        tick.step()
    ack = tick.command({"type": "start_trial", "config": {**TRIAL, "trial_id": 1, "max_duration_s": seconds + 1.0}})
    assert ack["ok"], ack
    n = int(round(seconds / (block * tick.dt)))
    step = tick.step
    gc.collect()
    gc.disable()
    try:
        c0 = time.process_time()
        t0 = time.perf_counter()
        for _ in range(n):
            step()
        wall = time.perf_counter() - t0
        cpu = time.process_time() - c0
    finally:
        gc.enable()
    assert tick.trial is not None, "the trial ended early"
    return 1e6 * wall / (n * block), 1e6 * cpu / (n * block)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=10.0, help="trial seconds per repeat")
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args()
    load_s = warm_up()
    states, emg, sim_rig = record(args.seconds + 1.0)
    out: dict[str, Any] = {"seconds": args.seconds, "repeats": args.repeats, "kernels_load_s": round(load_s, 3)}
    for block in (4, 1):
        runs = [time_replay(states, emg, sim_rig, args.seconds, block) for _ in range(args.repeats)]
        for i, kind in enumerate(("us", "cpu_us")):
            us = [r[i] for r in runs]
            out[f"block{block}_{kind}_per_sample_median"] = round(statistics.median(us), 3)
            out[f"block{block}_{kind}_per_sample_best"] = round(min(us), 3)
            out[f"block{block}_{kind}_per_sample_all"] = [round(u, 3) for u in us]
    if args.json:
        print(json.dumps(out))
    else:
        for block in (4, 1):
            b = f"block{block}"
            print(f"Tick.step, block {block}: median {out[f'{b}_us_per_sample_median']} µs per EMG sample "
                  f"(best {out[f'{b}_us_per_sample_best']}), CPU {out[f'{b}_cpu_us_per_sample_median']} µs "
                  f"(best {out[f'{b}_cpu_us_per_sample_best']})")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
