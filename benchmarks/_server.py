"""Shared by the benchmarks that measure a running server: a free port, the RT timing figures of
``GET /api/status``, and ``myoseek serve`` on the simulated rig in a subprocess.

    with SimServer(extra_env={"MYOSEEK_RT_BLOCK": "4"}) as srv:
        srv.http.post("/api/trials", headers=srv.auth, json={...})

Each server gets a temporary folder with its own SQLite database and log; ``server_log`` names
the log so a benchmark can point to it when something fails.
"""

from __future__ import annotations

import os
import secrets
import socket
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from types import TracebackType
from typing import Any


def free_port() -> int:
    """A TCP port on 127.0.0.1 that was free a moment ago."""
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def find_timing(obj: Any) -> dict[str, Any] | None:
    """The RT loop's timing block (``ticks``, ``lateness_p99_us`` …) anywhere in a status document."""
    if isinstance(obj, dict):
        if "lateness_p99_us" in obj and "ticks" in obj:
            return obj
        for v in obj.values():
            found = find_timing(v)
            if found is not None:
                return found
    return None


class SimServer:
    """``myoseek serve --rig sim`` in a subprocess, up and logged in as admin on entry."""

    def __init__(self, *, prefix: str = "myoseek_bench_", extra_env: dict[str, str] | None = None,
                 extra_args: list[str] | None = None, up_timeout_s: float = 120.0,
                 http_timeout_s: float = 20.0) -> None:
        self.port, self.viser_port = free_port(), free_port()
        self.password = secrets.token_urlsafe(16)
        self.tmp = tempfile.mkdtemp(prefix=prefix)
        self.server_log = str(Path(self.tmp, "server.log"))
        self.base = f"http://127.0.0.1:{self.port}"
        self._env = dict(os.environ, MYOSEEK_DATABASE_URL=f"sqlite:///{self.tmp}/bench.db",
                         MYOSEEK_ADMIN_PASSWORD=self.password, **(extra_env or {}))
        self._cmd = [sys.executable, "-m", "backend.cli", "serve", "--rig", "sim", "--host", "127.0.0.1",
                     "--port", str(self.port), "--viser-port", str(self.viser_port), *(extra_args or [])]
        self._up_timeout_s = up_timeout_s
        self._http_timeout_s = http_timeout_s
        self.proc: subprocess.Popen[bytes] | None = None
        self.http: Any = None
        self.token = ""
        self.auth: dict[str, str] = {}

    def __enter__(self) -> SimServer:
        import httpx

        with open(self.server_log, "w") as log:
            self.proc = subprocess.Popen(self._cmd, env=self._env, cwd=self.tmp,
                                         stdout=subprocess.DEVNULL, stderr=log)
        try:
            self.http = httpx.Client(base_url=self.base, timeout=self._http_timeout_s)
            deadline = time.monotonic() + self._up_timeout_s
            while True:
                try:
                    if self.http.get("/api/health").status_code == 200:
                        break
                except httpx.HTTPError:
                    pass
                if self.proc.poll() is not None or time.monotonic() > deadline:
                    raise RuntimeError(f"server did not come up; see {self.server_log}")
                time.sleep(0.2)
            tok = self.http.post("/api/auth/token", data={"username": "admin", "password": self.password})
            tok.raise_for_status()
            self.token = tok.json()["access_token"]
            self.auth = {"Authorization": f"Bearer {self.token}"}
        except BaseException:
            self.stop()
            raise
        return self

    def timing(self) -> dict[str, Any] | None:
        """The RT timing figures from ``GET /api/status`` now."""
        return find_timing(self.http.get("/api/status", headers=self.auth).json())

    def stop(self, timeout_s: float = 20.0) -> None:
        if self.proc is not None and self.proc.poll() is None:
            self.proc.terminate()
            try:
                self.proc.wait(timeout_s)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait(5)
        if self.http is not None:
            self.http.close()

    def __exit__(self, exc_type: type[BaseException] | None, exc: BaseException | None,
                 tb: TracebackType | None) -> None:
        self.stop()
