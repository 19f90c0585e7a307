"""Fault behaviour of the real server and RT process (subprocesses, simulated rig, time scale 10).

- kill -9 of the server mid-trial, then a restart: the trial is ``interrupted`` and its recorded
  samples reach to within 1 s (wall) of the kill;
- kill -9 of the RT process: the trial is ``aborted`` and the fault is reported.

The e-stop latency is measured on the RT process itself in ``tests/rt/test_estop_latency.py``.
"""

from __future__ import annotations

import csv
import io
import os
import signal
import socket
import subprocess
import sys
import time
from collections.abc import Iterator
from pathlib import Path

import httpx
import pytest

pytestmark = pytest.mark.slow

ROOT = Path(__file__).resolve().parents[2]
PASSWORD = "fault-test-password-1"
SCALE = 10.0


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


class Srv:
    def __init__(self, db: Path, log: Path) -> None:
        self.db, self.log_path = db, log
        self.port = _free_port()
        self.url = f"http://127.0.0.1:{self.port}"
        self.proc: subprocess.Popen[bytes] | None = None

    def start(self) -> None:
        env = dict(os.environ, MYOSEEK_DATABASE_URL=f"sqlite:///{self.db}",
                   MYOSEEK_ADMIN_PASSWORD=PASSWORD, PYTHONUNBUFFERED="1",
                   MYOSEEK_DATA_DIR=str(self.db.parent))  # the signing key file, not in the repo
        with open(self.log_path, "ab") as log:
            self.proc = subprocess.Popen(
                [sys.executable, "-m", "backend.cli", "serve", "--rig", "sim", "--port", str(self.port),
                 "--viser-port", str(_free_port()), "--time-scale", str(SCALE)],
                cwd=ROOT, env=env, stdout=log, stderr=subprocess.STDOUT)
        deadline = time.monotonic() + 90
        while time.monotonic() < deadline:
            if self.proc.poll() is not None:
                pytest.fail(f"server exited: {self.log_path.read_text()[-2000:]}")
            try:
                if httpx.get(f"{self.url}/api/health", timeout=2).status_code == 200:
                    return
            except httpx.HTTPError:
                pass
            time.sleep(0.25)  # a child process binding its port: nothing to step
        pytest.fail("server did not become healthy")

    def client(self) -> httpx.Client:
        tok = httpx.post(f"{self.url}/api/auth/token", data={"username": "admin", "password": PASSWORD},
                         timeout=10).json()["access_token"]
        return httpx.Client(base_url=self.url, headers={"Authorization": f"Bearer {tok}"}, timeout=30)

    def stop(self) -> None:
        if self.proc is not None and self.proc.poll() is None:
            self.proc.terminate()
            try:
                self.proc.wait(20)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait(10)


@pytest.fixture
def srv(tmp_path: Path) -> Iterator[Srv]:
    s = Srv(tmp_path / "faults.db", tmp_path / "server.log")
    s.start()
    try:
        yield s
    finally:
        s.stop()


def _rt_pid(c: httpx.Client) -> int:
    st = c.get("/api/status").json()
    pid = (st.get("rt") or {}).get("pid")
    assert pid is not None, "the status must report the RT process pid"
    return int(pid)


def _samples(c: httpx.Client, tid: int) -> list[list[str]]:
    r = c.get(f"/api/trials/{tid}/samples?format=csv&step=20")
    rows = list(csv.reader(io.StringIO(r.text)))
    return rows[1:]


def test_server_kill_then_restart_marks_trial_interrupted_and_keeps_chunks(srv: Srv) -> None:
    with srv.client() as c:
        tid = c.post("/api/trials", json={"weights": [1, 5, 3, 5], "max_duration_s": 600,
                                          "stop_on_convergence": False}).json()["id"]
        time.sleep(4.0)  # let the recorder commit a few chunks (wall time; the loop is a process)
        t_trial = c.get(f"/api/trials/{tid}").json()["t_s"]
        rt_pid = _rt_pid(c)
    assert srv.proc is not None
    os.kill(srv.proc.pid, signal.SIGKILL)
    srv.proc.wait(10)
    # the RT process notices its parent died, goes safe and exits by itself
    deadline = time.monotonic() + 15
    while time.monotonic() < deadline:
        try:
            os.kill(rt_pid, 0)
        except ProcessLookupError:
            break
        time.sleep(0.2)
    else:
        os.kill(rt_pid, signal.SIGKILL)
        pytest.fail("the RT process outlived its server by more than 15 s")
    srv.start()
    with srv.client() as c:
        trial = c.get(f"/api/trials/{tid}").json()
        assert trial["status"] == "interrupted"
        rows = _samples(c, tid)
        assert rows, "chunks recorded before the kill must be kept"
        t_last = float(rows[-1][0])
        # at most 1 s of wall time (SCALE s of trial time) lost, judged from the last status read
        assert t_last >= t_trial - SCALE * 1.0, (t_last, t_trial)


def test_rt_kill_aborts_the_trial_and_reports_the_fault(srv: Srv) -> None:
    with srv.client() as c:
        tid = c.post("/api/trials", json={"weights": [1, 5, 3, 5], "max_duration_s": 600,
                                          "stop_on_convergence": False}).json()["id"]
        time.sleep(2.0)
        os.kill(_rt_pid(c), signal.SIGKILL)
        deadline = time.monotonic() + 20
        trial = {}
        while time.monotonic() < deadline:
            trial = c.get(f"/api/trials/{tid}").json()
            if trial["status"] != "running":
                break
            time.sleep(0.25)
        assert trial["status"] == "aborted", trial
        st = c.get("/api/status").json()
        assert st["rt"]["alive"] is False
        assert st.get("fault"), st
        assert c.post("/api/trials", json={"weights": [1, 1, 1, 1]}).status_code == 503
