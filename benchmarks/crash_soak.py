"""Crash soak: SIGKILL the server at random moments of running trials, again and again.

    nice python benchmarks/crash_soak.py [--kills 20] [--seed 1] [--min-s 1.5] [--max-s 6] [--json]

Each round starts ``myoseek serve`` (simulated rig, real time, SQLite file kept across rounds),
signs in, starts a trial, waits a random 1.5–6 s, notes the trial's elapsed time and kills the
server with SIGKILL (no clean-up of any kind). It then checks that the RT process the server
had spawned exits by itself (it watches its parent: pipe EOF and PPID), starts the server again
and reads the trial back. Reported:

* ``trials_lost``: trials whose row is missing, still ``running`` after the restart, or holds
  no samples (target 0);
* ``lost_s_per_kill``: seconds of the trial that ran before the kill but are not in the
  database (elapsed − stored samples / 2 kHz; target ≤ 1 s: chunks are committed every 0.5 s);
* ``orphans``: RT processes still alive 3 s after their server was killed (target 0).

Numbers are printed; ``--json`` prints one JSON object instead.
"""

from __future__ import annotations

import argparse
import json
import os
import random
import signal
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(Path(__file__).resolve().parent))
from _server import free_port  # noqa: E402

FS_HZ = 2000.0
PASSWORD = "soak-admin-password"


def _http(method: str, url: str, token: str | None = None, json_body: Any = None,
          form: dict[str, str] | None = None, timeout: float = 10.0) -> tuple[int, Any]:
    import urllib.error
    import urllib.parse
    import urllib.request

    headers = {}
    data = None
    if token:
        headers["Authorization"] = f"Bearer {token}"
    if json_body is not None:
        data = json.dumps(json_body).encode()
        headers["Content-Type"] = "application/json"
    elif form is not None:
        data = urllib.parse.urlencode(form).encode()
        headers["Content-Type"] = "application/x-www-form-urlencoded"
    req = urllib.request.Request(url, data=data, method=method, headers=headers)
    try:
        with urllib.request.urlopen(req, timeout=timeout) as r:
            body = r.read()
            return r.status, json.loads(body) if body else None
    except urllib.error.HTTPError as e:
        body = e.read()
        try:
            return e.code, json.loads(body)
        except ValueError:
            return e.code, body.decode("utf-8", "replace")


def _children(pid: int) -> list[int]:
    out: list[int] = []
    try:
        for task in os.listdir(f"/proc/{pid}/task"):
            with open(f"/proc/{pid}/task/{task}/children") as f:
                out.extend(int(x) for x in f.read().split())
    except (FileNotFoundError, ProcessLookupError):
        pass
    return out


def _alive(pid: int) -> bool:
    try:
        with open(f"/proc/{pid}/status") as f:
            state = next(line for line in f if line.startswith("State:"))
        return "Z" not in state.split()[1]
    except (FileNotFoundError, StopIteration):
        return False


class Server:
    """One ``myoseek serve`` subprocess."""

    def __init__(self, workdir: Path, db_url: str) -> None:
        self.port = free_port()
        self.base = f"http://127.0.0.1:{self.port}"
        env = dict(os.environ, MYOSEEK_DATABASE_URL=db_url, MYOSEEK_ADMIN_PASSWORD=PASSWORD,
                   MYOSEEK_DATA_DIR=str(workdir), MYOSEEK_VISER_PORT="0",
                   MYOSEEK_LOGIN_ATTEMPTS_PER_MIN="1000", PYTHONPATH=str(ROOT))
        self.log = open(workdir / "server.log", "ab")  # noqa: SIM115 - closed in stop()
        self.proc = subprocess.Popen(
            [sys.executable, "-m", "backend.cli", "serve", "--rig", "sim", "--port", str(self.port)],
            cwd=workdir, env=env, stdout=self.log, stderr=subprocess.STDOUT)
        self.token = ""

    def wait_up(self, timeout_s: float = 120.0) -> None:
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            if self.proc.poll() is not None:
                raise RuntimeError(f"server exited with {self.proc.returncode} (see server.log)")
            try:
                code, _ = _http("GET", f"{self.base}/api/health", timeout=2)
                if code == 200:
                    code, body = _http("POST", f"{self.base}/api/auth/token",
                                       form={"username": "admin", "password": PASSWORD})
                    if code == 200:
                        self.token = body["access_token"]
                        return
            except OSError:
                pass
            time.sleep(0.2)
        raise RuntimeError("server did not come up")

    def kill(self) -> list[int]:
        """SIGKILL the server; returns the pids of the children it had (the RT process)."""
        kids = _children(self.proc.pid)
        os.kill(self.proc.pid, signal.SIGKILL)
        self.proc.wait()
        return kids

    def stop(self) -> None:
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGINT)
            try:
                self.proc.wait(20)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait()
        self.log.close()


def soak(kills: int, seed: int, min_s: float, max_s: float, db_url: str | None,
         verbose: bool) -> dict[str, Any]:
    rng = random.Random(seed)
    workdir = Path(tempfile.mkdtemp(prefix="myoseek-soak-"))
    db_url = db_url or f"sqlite:///{workdir / 'soak.db'}"
    rounds: list[dict[str, Any]] = []
    orphans = 0
    server = Server(workdir, db_url)
    server.wait_up()
    try:
        for k in range(kills):
            code, trial = _http("POST", f"{server.base}/api/trials", server.token,
                                {"weights": [1, 5, 3, 5], "max_duration_s": 600, "stop_on_convergence": False})
            if code != 201:
                raise RuntimeError(f"round {k}: trial start answered {code}: {trial}")
            t_start = time.monotonic()
            time.sleep(rng.uniform(min_s, max_s))
            elapsed_s = time.monotonic() - t_start
            kids = server.kill()
            deadline = time.monotonic() + 3.0
            while any(_alive(p) for p in kids) and time.monotonic() < deadline:
                time.sleep(0.02)
            left = [p for p in kids if _alive(p)]
            orphans += len(left)
            for p in left:  # do not let an orphan spoil the next round
                os.kill(p, signal.SIGKILL)
            server.stop()
            server = Server(workdir, db_url)
            server.wait_up()
            code, row = _http("GET", f"{server.base}/api/trials/{trial['id']}", server.token)
            stored_s = (row.get("n_samples") or 0) / FS_HZ if code == 200 else 0.0
            lost = code != 200 or row.get("status") == "running" or stored_s <= 0.0
            r = {"round": k, "trial_id": trial["id"], "elapsed_s": round(elapsed_s, 3),
                 "stored_s": round(stored_s, 3), "lost_s": round(max(0.0, elapsed_s - stored_s), 3),
                 "status": row.get("status") if code == 200 else f"HTTP {code}", "trial_lost": lost,
                 "orphans": len(left)}
            rounds.append(r)
            if verbose:
                print(f"round {k + 1:2d}/{kills}: trial {r['trial_id']} ran {r['elapsed_s']:.2f} s, "
                      f"stored {r['stored_s']:.2f} s (lost {r['lost_s']:.2f} s), {r['status']}, "
                      f"orphans {len(left)}", flush=True)
    finally:
        server.stop()
    lost_s = [r["lost_s"] for r in rounds]
    return {
        "kills": len(rounds),
        "trials_lost": sum(r["trial_lost"] for r in rounds),
        "lost_s_per_kill_mean": round(statistics.fmean(lost_s), 3) if lost_s else None,
        "lost_s_per_kill_max": round(max(lost_s), 3) if lost_s else None,
        "orphans": orphans,
        "database": db_url.split("@")[-1],
        "rounds": rounds,
    }


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--kills", type=int, default=20, help="rounds (server SIGKILLs), >= 1")
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--min-s", type=float, default=1.5, help="shortest trial time before the kill, s")
    ap.add_argument("--max-s", type=float, default=6.0, help="longest trial time before the kill, s")
    ap.add_argument("--database-url", default=None, help="default: a SQLite file in a temp directory")
    ap.add_argument("--json", action="store_true", help="print one JSON object")
    a = ap.parse_args(argv)
    if a.kills < 1 or not (0 < a.min_s <= a.max_s):
        ap.error("need --kills >= 1 and 0 < --min-s <= --max-s")
    out = soak(a.kills, a.seed, a.min_s, a.max_s, a.database_url, verbose=not a.json)
    if a.json:
        print(json.dumps(out))
    else:
        print(f"kills {out['kills']}  trials lost {out['trials_lost']} (target 0)  "
              f"s lost per kill mean {out['lost_s_per_kill_mean']} max {out['lost_s_per_kill_max']} "
              f"(target <= 1)  orphan RT processes {out['orphans']} (target 0)")
    return 0 if out["trials_lost"] == 0 and out["orphans"] == 0 else 1


if __name__ == "__main__":
    sys.exit(main())
