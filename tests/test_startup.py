"""What a fresh process loads before and during its first simulated trial (issue 12, start-up).

Not timed (benchmarks/startup.py measures): these check the causes. ``warm_up()`` loads every
kernel a trial needs without building a subject (a trial afterwards adds no signature to any
kernel), and a simulated trial imports neither ``scipy.signal`` nor ``scipy.stats`` (over a
second each of a fresh process).
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from core import jit

ROOT = Path(__file__).resolve().parents[1]

pytest.importorskip("numba")

_CHILD = r"""
import io, json, sys, contextlib
from numba.core.registry import CPUDispatcher
from backend.kernels import warm_up

KERNELS = ("backend.control._kernels", "backend.rt._kernels", "hardware.sim._kernels",
           "hardware.sim._static_opt", "hardware.sim._subject_kernels",
           "hardware.sim._muscle_kernels", "hardware.sim._emg_kernels", "hardware.sim._rig_kernels")

def signatures():
    out = {}
    for name in KERNELS:
        for attr, obj in vars(sys.modules[name]).items():
            if isinstance(obj, CPUDispatcher) and obj.__module__ == name:
                out[name + "." + attr] = sorted(str(s) for s in obj.signatures)
    return out

warm_up()
report = {"after_warm_up": signatures(),
          "subject_module_after_warm_up": "hardware.sim.subject" in sys.modules}
from backend.cli import main
with contextlib.redirect_stdout(io.StringIO()):
    rc = main(["simulate", "--max-duration-s", "3", "--json"])
report["rc"] = rc
report["after_trial"] = signatures()
report["imported"] = {m: m in sys.modules for m in ("scipy.signal", "scipy.stats")}
print("REPORT " + json.dumps(report))
"""


@pytest.mark.skipif(not jit.ENABLED, reason="the kernels are off (MYOSEEK_KERNELS=0)")
def test_warm_up_loads_what_a_trial_runs_without_a_subject_and_a_trial_skips_scipy_signal() -> None:
    env = dict(os.environ)
    env["PYTHONPATH"] = os.pathsep.join([str(ROOT), *filter(None, [env.get("PYTHONPATH")])])
    proc = subprocess.run([sys.executable, "-c", _CHILD], cwd=ROOT, env=env, capture_output=True,
                          text=True, timeout=900)
    assert proc.returncode == 0, proc.stderr[-3000:]
    line = next(x for x in proc.stdout.splitlines() if x.startswith("REPORT "))
    rep = json.loads(line[len("REPORT "):])
    assert rep["rc"] == 0
    assert rep["subject_module_after_warm_up"] is False  # no throwaway subject
    warm, trial = rep["after_warm_up"], rep["after_trial"]
    # every kernel Python calls is loaded (the _helpers, and these two, run only inside other
    # kernels; the tests call them directly)
    inner = {"hardware.sim._kernels.ee_kinematics", "hardware.sim._muscle_kernels.moment_arms"}
    public = [k for k in warm if not k.rsplit(".", 1)[1].startswith("_") and k not in inner]
    assert public and all(warm[k] for k in public), [k for k in public if not warm[k]]
    new = {k: sorted(set(trial[k]) - set(warm.get(k, ()))) for k in trial}
    assert not any(new.values()), {k: v for k, v in new.items() if v}
    assert rep["imported"] == {"scipy.signal": False, "scipy.stats": False}


def test_load_makes_the_signature_callable_without_running_the_kernel() -> None:
    from numba import njit

    @njit
    def fill(x: np.ndarray, v: float) -> None:
        x[:] = v

    x = np.zeros(3)
    jit.load(fill, x, 1.0)
    assert len(fill.signatures) == 1
    assert (x == 0.0).all()  # loaded, not run
    fill(x, 2.0)
    assert (x == 2.0).all() and len(fill.signatures) == 1  # the call found it
