"""Cost of the WAM model and the simulated WAM per call (µs).

Usage: ``python benchmarks/wam_model.py [--json] [--n N]``. Each figure is the best of 5 runs of
N calls (the machine is shared; the best run is the least disturbed), plus the median of the 5.
Targets: SimWam.step < 40 µs (one 2 ms robot period, RK4 with 4 ABA calls).
"""

from __future__ import annotations

import argparse
import json
import statistics
import time
from collections.abc import Callable

import numpy as np
import pinocchio as pin

from core.clock import VirtualClock
from hardware.sim.rig import make_sim_rig
from hardware.sim.wam import SimWam, WamSimState
from hardware.wam.model import NOMINAL_Q, WamModel


class _StillSubject:
    """Minimal subject: a light spring on the hand, zero EMG (so only the rig's own cost shows)."""

    muscle_names = ("lateral_deltoid", "anterior_deltoid", "biceps_brachii", "pectoralis_major")
    activations = np.zeros(4)

    def reset(self, hand_w: np.ndarray, seed: int) -> None:
        self.hand0 = np.array(hand_w)

    def see(self, t_s: float, p_des_uv: np.ndarray, theta_rad: float) -> None:
        pass

    def step(self, t_s: float, dt_s: float, hand_w: np.ndarray, hand_vel_w: np.ndarray) -> np.ndarray:
        return 5.0 * (self.hand0 - hand_w)

    def emg(self, n_samples: int) -> np.ndarray:
        return np.zeros((n_samples, 4))

    def fatigue_state(self) -> dict[str, float]:
        return {}

    def set_fatigue_enabled(self, enabled: bool) -> None:
        pass


def _time(fn: Callable[[], object], n: int, repeats: int = 5) -> tuple[float, float]:
    runs = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        for _ in range(n):
            fn()
        runs.append((time.perf_counter() - t0) / n * 1e6)
    return min(runs), statistics.median(runs)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--json", action="store_true", help="print one JSON object")
    ap.add_argument("--n", type=int, default=5000, help="calls per run (default 5000)")
    args = ap.parse_args()

    model = WamModel()
    sim = SimWam(model)
    rng = np.random.default_rng(0)
    q = np.array(NOMINAL_Q) + 0.1 * rng.normal(size=4)
    dq = rng.normal(size=4)
    tau = model.gravity(q)
    force = np.array([2.0, -3.0, 5.0])
    state = WamSimState(q, dq)

    clock = VirtualClock()
    rig = make_sim_rig(subject_model=_StillSubject(), clock=clock)
    rig.robot.configure()
    rig.robot.activate()
    rig.emg.start()
    g_nominal = model.gravity(NOMINAL_Q)

    def rig_period() -> None:
        rig.robot.read()
        rig.robot.write(g_nominal)
        clock.advance(0.002)
        rig.emg.read()

    cases: dict[str, Callable[[], object]] = {
        "fk": lambda: model.fk(q),
        "jacobian": lambda: model.jacobian(q),
        "gravity": lambda: model.gravity(q),
        "mass_matrix": lambda: model.mass_matrix(q),
        "forward_dynamics_aba": lambda: model.forward_dynamics(q, dq, tau),
        "pin_aba_raw": lambda: pin.aba(model.pin_model, model.pin_data, q, dq, tau),
        "sim_wam_step": lambda: sim.step(state, tau, force),
        "sim_wam_step_generalized": lambda: sim.step_generalized(state, tau),
        "sim_rig_period_read_write_emg": rig_period,
    }
    results = {}
    for name, fn in cases.items():
        best, med = _time(fn, args.n)
        results[name] = {"best_us": round(best, 3), "median_us": round(med, 3)}

    out = {"n_calls": args.n, "unit": "microseconds per call", "results": results,
           "target_sim_wam_step_us": 40.0,
           "sim_wam_step_meets_target": results["sim_wam_step"]["best_us"] < 40.0}
    if args.json:
        print(json.dumps(out))
        return
    print(f"WAM model / simulated WAM, µs per call (best / median of 5 × {args.n})")
    for name, r in results.items():
        print(f"  {name:32s} {r['best_us']:8.2f} {r['median_us']:8.2f}")
    print(f"  SimWam.step target < 40 µs: {'met' if out['sim_wam_step_meets_target'] else 'NOT met'}")


if __name__ == "__main__":
    main()
