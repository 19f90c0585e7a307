"""Start-up cost of fresh processes: the CLI, a simulating command, the kernels' warm-up.

    python benchmarks/startup.py [--runs 5] [--json]

Each figure is the median wall time of ``--runs`` fresh Python processes of this interpreter,
run one after another with this checkout first on ``PYTHONPATH`` (what the ``myoseek`` script
runs, without depending on where it was installed):

* ``help``: ``myoseek --help``;
* ``simulate``: ``myoseek simulate --max-duration-s 0.5`` (a 0.5-s trial on the simulated rig,
  start to printed summary);
* ``warm_up``: a process that imports ``backend.kernels`` and calls ``warm_up()`` (what the RT
  process and every sweep worker pay before building their trial), with ``warm_up()``'s own
  figure from inside the process;
* ``first_trial``: ``warm_up()`` then a 0.5-s ``backend.sweep.run_one`` trial (a sweep worker's
  first task);
* ``rt_prep``: what the RT process does before its first deadline on the simulated rig: the
  tick on a simulated rig (``HeadlessSession``), ``warm_up()``, ``warm_trial_paths(tick)``.

The kernels load from the numba cache: run any simulating command once before, or the first
process compiles them (tens of seconds; ``--no-prime`` skips the priming run this script does).
Each process also reports which of the slow imports it made (numba, ``scipy.signal``,
``scipy.stats``, ``scipy.linalg``, pinocchio), so a regression names its cause.

Bytecode: with ``PYTHONDONTWRITEBYTECODE`` set (the RT server's setting, and this project's
shells), the project's ~60 modules are compiled from source in every process (~0.3 s here);
``--bytecode`` runs the processes without it, so the priming run writes the ``.pyc`` files
(into the checkout's ``__pycache__`` directories) and the measured runs read them, as an
installed ``myoseek`` does.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
TARGET = "warm start-up of a simulating command <= 2 s wall"
WATCHED = ("numba", "scipy.signal", "scipy.stats", "scipy.linalg", "scipy.special", "pinocchio")

_REPORT = (
    "import json as _j, sys as _s; "
    f"print('STARTUP ' + _j.dumps({{m: m in _s.modules for m in {WATCHED!r}}}), file=_s.stderr)"
)

_CASES: dict[str, str] = {
    "help": (
        "import sys; from backend.cli import main; sys.argv = ['myoseek', '--help']\n"
        "try:\n    main()\nexcept SystemExit:\n    pass\n"
    ),
    "simulate": (
        "import sys; from backend.cli import main\n"
        "sys.argv = ['myoseek', 'simulate', '--max-duration-s', '0.5']\nrc = main()\n"
    ),
    "warm_up": (
        "import sys, json; from backend.kernels import warm_up; s = warm_up()\n"
        "print('WARM ' + json.dumps(s), file=sys.stderr)\n"
    ),
    "first_trial": (
        "import sys, json; from backend.kernels import warm_up; s = warm_up()\n"
        "from backend.rt.trial import PAPER_ESC; from backend.sweep import run_one\n"
        "row = run_one({'subject': 'default', 'seed': 0, 'theta0_deg': 0.0, 'weights': [1, 5, 3, 5],\n"
        "               'esc': dict(PAPER_ESC), 'max_duration_s': 0.5, 'stop_on_convergence': False})\n"
        "assert row['status'] != 'error', row\n"
        "print('WARM ' + json.dumps(s), file=sys.stderr)\n"
    ),
    "rt_prep": (
        "import sys, json; from backend.rt.runner import HeadlessSession; sess = HeadlessSession()\n"
        "from backend.kernels import warm_up; s = warm_up()\n"
        "from backend.rt.process import warm_trial_paths; warm_trial_paths(sess.tick); sess.close()\n"
        "print('WARM ' + json.dumps(s), file=sys.stderr)\n"
    ),
}


_BYTECODE = [False]


def _env() -> dict[str, str]:
    env = dict(os.environ)
    if _BYTECODE[0]:
        env.pop("PYTHONDONTWRITEBYTECODE", None)
    env["PYTHONPATH"] = os.pathsep.join([str(ROOT), *filter(None, [env.get("PYTHONPATH")])])
    return env


def run_case(name: str) -> dict:
    """One fresh process of case ``name``: its wall time, warm_up()'s figure, its imports."""
    code = _CASES[name] + _REPORT
    t0 = time.perf_counter()
    proc = subprocess.run([sys.executable, "-c", code], env=_env(), cwd=ROOT,
                          capture_output=True, text=True)
    wall = time.perf_counter() - t0
    if proc.returncode != 0:
        raise RuntimeError(f"{name} failed ({proc.returncode}):\n{proc.stderr[-2000:]}")
    out: dict = {"wall_s": wall}
    for line in proc.stderr.splitlines():
        if line.startswith("STARTUP "):
            out["imports"] = json.loads(line[8:])
        elif line.startswith("WARM "):
            out["warm_up_s"] = json.loads(line[5:])
    return out


def measure(runs: int, cases: list[str]) -> dict:
    res: dict = {}
    for name in cases:
        got = [run_case(name) for _ in range(runs)]
        walls = [g["wall_s"] for g in got]
        entry = {"median_s": round(statistics.median(walls), 3),
                 "runs_s": [round(w, 3) for w in walls],
                 "imports": got[-1].get("imports", {})}
        if "warm_up_s" in got[-1]:
            entry["warm_up_median_s"] = round(statistics.median(g["warm_up_s"] for g in got), 3)
        res[name] = entry
    return res


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--runs", type=int, default=5)
    ap.add_argument("--cases", default=",".join(_CASES), help="comma-separated: " + ",".join(_CASES))
    ap.add_argument("--no-prime", action="store_true", help="skip the cache-priming run")
    ap.add_argument("--bytecode", action="store_true",
                    help="run the processes without PYTHONDONTWRITEBYTECODE (read .pyc files)")
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args()
    _BYTECODE[0] = args.bytecode
    cases = [c for c in args.cases.split(",") if c]
    unknown = sorted(set(cases) - set(_CASES))
    if unknown:
        ap.error(f"unknown cases {unknown}")
    if not args.no_prime:
        run_case("first_trial")  # compiles what the cache lacks; not counted
    res = measure(args.runs, cases)
    out = {"runs": args.runs, "python": sys.version.split()[0], "cases": res, "target": TARGET,
           "dont_write_bytecode": "PYTHONDONTWRITEBYTECODE" in _env(),
           "load_average": [round(x, 2) for x in os.getloadavg()]}
    if args.json:
        print(json.dumps(out))
        return 0
    for name, r in res.items():
        extra = f", warm_up() {r['warm_up_median_s']:.3f} s inside" if "warm_up_median_s" in r else ""
        loaded = ", ".join(m for m, v in r["imports"].items() if v) or "none of the watched"
        print(f"{name:12s} median {r['median_s']:.3f} s over {args.runs} ({', '.join(f'{w:.2f}' for w in r['runs_s'])})"
              f"{extra}; imported: {loaded}")
    print(f"target: {TARGET}; load average {out['load_average']}; "
          f"PYTHONDONTWRITEBYTECODE {'set' if out['dont_write_bytecode'] else 'unset'}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
