"""Fixtures for the server tests: databases (SQLite, and PostgreSQL when
``MYOSEEK_TEST_DATABASE_URL`` is set), a fake RT client, app factories, logged-in clients.

:class:`FakeRtClient` follows the ``RtClient`` contract of docs/INTERFACES.md on a clock the
test steps (:class:`VirtualClock`) or on wall time: it produces telemetry rows at 2 kHz, answers
the commands of the table "Tick commands and events", and emits trial_started / converged /
trial_ended / estop / reset / weights events. Its θ̂ relaxes exponentially to ``solution_deg``
and it declares convergence ``converge_after_s`` into a trial.
"""

from __future__ import annotations

import math
import os
import tempfile
import threading
import time
import uuid
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from typing import Any

import numpy as np
import pytest
from fastapi.testclient import TestClient

from core.telemetry import FIELDS, ROW_WIDTH, SafetyFlag

FS_HZ = 2000.0
ADMIN_PASSWORD = "admin-password-1"
PASSWORD = "password-1234"
PG_ENV = "MYOSEEK_TEST_DATABASE_URL"


class VirtualClock:
    """Seconds that pass only when a test calls :meth:`advance`."""

    def __init__(self) -> None:
        self.t_s = 0.0

    def __call__(self) -> float:
        return self.t_s

    def advance(self, dt_s: float) -> None:
        self.t_s += dt_s


class FakeRtClient:
    """A stand-in for ``backend.rt.process.RtClient`` (see the module docstring)."""

    def __init__(self, clock: Callable[[], float] | None = None, capacity: int = 60_000,
                 converge_after_s: float = 12.0, solution_deg: float = 35.0, tau_s: float = 3.0,
                 time_scale: float = 1.0) -> None:
        self._wall = clock is None
        self._clock = clock or time.monotonic
        self._t_origin = 0.0
        self.time_scale = time_scale
        self.capacity = capacity
        self.converge_after_s = converge_after_s
        self.solution_rad = math.radians(solution_deg)
        self.tau_s = tau_s
        self._ring = np.zeros((capacity, ROW_WIDTH))
        self.write_count = 0
        self._events: list[dict[str, Any]] = []
        self._lock = threading.RLock()
        self._alive = False
        self.exitcode: int | None = None
        self.commands: list[dict[str, Any]] = []
        self.estops: list[str] = []  # reasons received through the e-stop word
        self.trial: dict[str, Any] | None = None
        self.estop = False
        self.estop_reason: str | None = None
        self.reset_blocked: str | None = None  # a cause that keeps reset refused
        self.display_message: str | None = None
        self.fail_start: str | None = None  # start_trial refused with this error
        self.extra_result: dict[str, Any] = {}  # merged into the next trials' results (trial_ended)
        self._sample = 0  # index of the next sample to generate

    # ------------------------------------------------------------------ lifecycle
    def start(self) -> None:
        with self._lock:
            self._alive = True
            self._t_origin = self._clock()

    def shutdown(self) -> None:
        with self._lock:
            self._generate()
            if self.trial is not None:
                self._end("aborted")
            self._alive = False
            self.exitcode = 0

    def kill(self, code: int = -9) -> None:
        """Simulate the RT process dying (no events, no goodbye)."""
        with self._lock:
            self._generate()
            self._alive = False
            self.exitcode = code

    @property
    def alive(self) -> bool:
        return self._alive

    # ------------------------------------------------------------------ time & rows
    def _now_sample(self) -> int:
        if not self._alive:
            return self._sample
        return int(math.floor((self._clock() - self._t_origin) * self.time_scale * FS_HZ + 1e-9))

    def _generate(self) -> None:
        target = self._now_sample()
        while self._sample < target:
            n = target - self._sample
            if self.trial is not None:
                tr = self.trial
                k = self._sample - tr["start_sample"]  # samples into the trial
                stops = [tr["max_samples"]]
                if not tr["converged"]:
                    stops.append(tr["converge_samples"])
                n = min(n, max(0, min(stops) - k))
                if n == 0:
                    self._trial_boundary(k)
                    continue
            self._write_rows(self._sample, n)
            self._sample += n
        if self.trial is not None:
            self._trial_boundary(self._sample - self.trial["start_sample"])

    def _trial_boundary(self, k: int) -> None:
        tr = self.trial
        assert tr is not None
        t = k / FS_HZ
        if not tr["converged"] and k >= tr["converge_samples"]:
            tr["converged"] = True
            self._event("converged", trial_id=tr["id"], t_s=t, solution_rad=self.solution_rad,
                        declared_at_s=t, window_start_s=t - 10.0)
            if tr["stop_on_convergence"]:
                self._end("converged")
                return
        if k >= tr["max_samples"]:
            self._end("completed")

    def _write_rows(self, start: int, n: int) -> None:
        idx = np.arange(start, start + n)
        rows = np.zeros((n, ROW_WIDTH))
        f = FIELDS
        tr = self.trial
        if tr is None:
            t = idx / FS_HZ
            rows[:, f["t_s"].start] = t
            theta_hat = np.zeros(n)
            theta = theta_hat
        else:
            t = (idx - tr["start_sample"]) / FS_HZ
            rows[:, f["t_s"].start] = t
            th0 = tr["theta0_rad"]
            theta_hat = self.solution_rad + (th0 - self.solution_rad) * np.exp(-t / self.tau_s)
            theta = theta_hat + 0.1 * np.sin(t)
            rows[:, f["trial_id"].start] = tr["id"]
            rows[:, f["converged"].start] = 1.0 if tr["converged"] else 0.0
            rows[:, f["weights"]] = tr["weights"]
            w = np.asarray(tr["weights"])
            act = 1e-4 * (1.0 + 0.5 * np.cos(theta - self.solution_rad))[:, None] * np.ones(4)
            rows[:, f["act_v"]] = act
            rows[:, f["J"].start] = act @ w
            rows[:, f["J_f"].start] = act @ w
        rows[:, f["theta_rad"].start] = theta
        rows[:, f["theta_hat_rad"].start] = theta_hat
        phase = 2.0 * np.pi * idx / (2.0 * FS_HZ)
        u, v = 0.15 * np.cos(phase), 0.06 * np.sin(phase)
        c, s = np.cos(theta), np.sin(theta)
        rows[:, f["p_des_m"].start] = c * u - s * v
        rows[:, f["p_des_m"].start + 1] = s * u + c * v
        rows[:, f["p_m"].start] = c * u - s * v + 0.01
        rows[:, f["p_m"].start + 1] = s * u + c * v
        rows[:, f["emg_v"]] = 1e-4 * np.sin(idx * 0.7)[:, None]
        rows[:, f["flags"].start] = float(SafetyFlag.ESTOP) if self.estop else 0.0
        pos = idx % self.capacity
        self._ring[pos] = rows
        self.write_count += n

    def read_new(self, cursor: int, max_rows: int | None = None) -> tuple[np.ndarray, int, int]:
        with self._lock:
            self._generate()
            lost = 0
            oldest = max(0, self.write_count - self.capacity)
            if cursor < oldest:
                lost = oldest - cursor
                cursor = oldest
            end = self.write_count
            if max_rows is not None:
                end = min(end, cursor + max_rows)
            pos = np.arange(cursor, end) % self.capacity
            return self._ring[pos].copy(), end, lost

    def latest(self) -> np.ndarray | None:
        with self._lock:
            self._generate()
            if self.write_count == 0:
                return None
            return self._ring[(self.write_count - 1) % self.capacity].copy()

    def poll_events(self) -> list[dict[str, Any]]:
        with self._lock:
            self._generate()
            ev, self._events = self._events, []
            return ev

    def timing(self) -> dict[str, Any]:
        return {"ticks": self.write_count, "misses": 0, "lateness_p50_us": 20.0,
                "lateness_p99_us": 80.0, "lateness_max_us": 150.0, "compute_p50_us": 30.0,
                "compute_p99_us": 60.0, "alive": self._alive}

    # ------------------------------------------------------------------ commands
    def _event(self, kind: str, **kw: Any) -> None:
        self._events.append({"type": kind, "t_wall": time.time(), **kw})

    def _end(self, status: str) -> None:
        tr = self.trial
        assert tr is not None
        k = self._sample - tr["start_sample"]
        t = k / FS_HZ
        th = self.solution_rad + (tr["theta0_rad"] - self.solution_rad) * math.exp(-t / self.tau_s)
        result = {
            "solution_rad": self.solution_rad if tr["converged"] else None,
            "convergence_time_s": self.converge_after_s if tr["converged"] else None,
            "converged": tr["converged"], "final_theta_rad": th, "rms_tracking_error_m": 0.01,
            "mean_J": 1e-3, "duration_s": t, "samples": k,
            **self.extra_result,
        }
        self._event("trial_ended", trial_id=tr["id"], status=status, result=result)
        self.trial = None

    def status(self) -> dict[str, Any]:
        tr = self.trial
        return {
            "rig": "fake", "simulated": True, "estop": self.estop, "estop_reason": self.estop_reason,
            "fault": None, "flags": int(SafetyFlag.ESTOP) if self.estop else 0,
            "trial": None if tr is None else {"id": tr["id"], "t_s": (self._sample - tr["start_sample"]) / FS_HZ,
                                              "weights": tr["weights"], "converged": tr["converged"]},
            "display_message": self.display_message, "t_loop_s": self._sample / FS_HZ,
        }

    def latch_estop(self, reason: str, timeout_s: float = 0.5) -> bool:
        """The e-stop word of the real client: latched at once, whatever command is in flight."""
        if not self._alive:
            raise RuntimeError("the RT process is not running")
        with self._lock:
            self._generate()
            self.estops.append(reason)
            self._latch(reason)
        return True

    def _latch(self, reason: str) -> None:
        if not self.estop:
            self.estop = True
            self.estop_reason = reason or "e-stop"
            self._event("estop", reason=self.estop_reason, flags=int(SafetyFlag.ESTOP))
            if self.trial is not None:
                self._end("aborted")

    def send(self, cmd: dict[str, Any], timeout_s: float = 2.0) -> dict[str, Any]:
        with self._lock:
            if not self._alive:
                raise RuntimeError("the RT process is not running")
            self._generate()
            self.commands.append(cmd)
            kind = cmd.get("type")
            if kind == "start_trial":
                if self.trial is not None:
                    return {"ok": False, "error": f"trial {self.trial['id']} is running"}
                if self.estop:
                    return {"ok": False, "error": "e-stop latched; reset first"}
                if self.fail_start:
                    return {"ok": False, "error": self.fail_start}
                c = cmd["config"]
                if len(c["weights"]) != 4:
                    return {"ok": False, "error": "weights: need 4", "field": "weights"}
                self.trial = {
                    "id": int(c["trial_id"]), "weights": list(c["weights"]),
                    "theta0_rad": float(c["theta0_rad"]),
                    "stop_on_convergence": bool(c["stop_on_convergence"]),
                    "start_sample": self._sample,
                    "max_samples": int(round(float(c["max_duration_s"]) * FS_HZ)),
                    "converge_samples": int(round(self.converge_after_s * FS_HZ)),
                    "converged": False, "config": c,
                }
                self._event("trial_started", trial_id=self.trial["id"], config=c)
                return {"ok": True, "trial_id": self.trial["id"]}
            if kind == "stop":
                if self.trial is None:
                    return {"ok": False, "error": "no trial running"}
                tid = self.trial["id"]
                self._end("stopped")
                return {"ok": True, "trial_id": tid}
            if kind == "set_weights":
                if self.trial is None:
                    return {"ok": False, "error": "no trial running"}
                self.trial["weights"] = list(cmd["weights"])
                self._event("weights", trial_id=self.trial["id"], weights=list(cmd["weights"]))
                return {"ok": True, "weights": list(cmd["weights"])}
            if kind == "estop":
                self._latch(str(cmd.get("reason") or "e-stop"))
                return {"ok": True, "estop": True}
            if kind == "reset":
                if self.reset_blocked:
                    return {"ok": False, "error": self.reset_blocked}
                self.estop = False
                self.estop_reason = None
                self._event("reset")
                return {"ok": True, "estop": False}
            if kind == "display":
                self.display_message = cmd.get("message")
                return {"ok": True, "message": self.display_message}
            if kind == "status":
                return {"ok": True, "status": self.status()}
            if kind == "shutdown":
                self._alive = False
                self.exitcode = 0
                return {"ok": True}
            return {"ok": False, "error": f"unknown command type {kind!r}"}


# ---------------------------------------------------------------------------------- databases
def _pg_base_url() -> str | None:
    return os.environ.get(PG_ENV) or None


@pytest.fixture(params=["sqlite", "postgresql"])
def db_url(request: pytest.FixtureRequest, tmp_path: Any) -> Iterator[str]:
    """A fresh, empty database URL: a SQLite file, or a unique PostgreSQL schema."""
    if request.param == "sqlite":
        yield f"sqlite:///{tmp_path / 'myoseek.db'}"
        return
    base = _pg_base_url()
    if base is None:
        pytest.skip(f"PostgreSQL not configured: set {PG_ENV} (e.g. postgresql+psycopg://postgres@127.0.0.1:5432/test)")
    from sqlalchemy import create_engine, text

    schema = f"myoseek_t_{uuid.uuid4().hex[:12]}"
    admin = create_engine(base)
    try:
        with admin.begin() as conn:
            conn.execute(text(f'CREATE SCHEMA "{schema}"'))
    except Exception as exc:
        admin.dispose()
        pytest.skip(f"PostgreSQL at {PG_ENV} not usable: {exc}")
    sep = "&" if "?" in base else "?"
    try:
        yield f"{base}{sep}options=-csearch_path%3D{schema}"
    finally:
        with admin.begin() as conn:
            conn.execute(text(f'DROP SCHEMA "{schema}" CASCADE'))
        admin.dispose()


_DATA_DIRS: dict[str, str] = {}


def _data_dir_for(db_url: str) -> str:
    """One data directory (signing key file) per database: a restart keeps its key."""
    if db_url not in _DATA_DIRS:
        _DATA_DIRS[db_url] = tempfile.mkdtemp(prefix="myoseek-test-")
    return _DATA_DIRS[db_url]


def settings_for(db_url: str, **overrides: Any) -> Any:
    from backend.settings import Settings

    values: dict[str, Any] = dict(
        database_url=db_url, admin_password=ADMIN_PASSWORD, viser_port=0, argon2_time_cost=1,
        argon2_memory_kib=1024, ws_rate_hz=30.0, rig="sim", frontend_dir=None,
        # every pump flushes: tests step a virtual clock and must see chunks without waiting
        commit_interval_s=1e-9,
        data_dir=_data_dir_for(db_url),
    )
    values.update(overrides)
    return Settings(**values)



class Server:
    """A running app (TestClient context) with helpers."""

    def __init__(self, client: TestClient, fake: FakeRtClient, clock: VirtualClock | None) -> None:
        self.client = client
        self.fake = fake
        self.clock = clock

    @property
    def app(self) -> Any:
        return self.client.app

    @property
    def live(self) -> Any:
        return self.client.app.state.live  # type: ignore[attr-defined]

    def token(self, username: str = "admin", password: str = ADMIN_PASSWORD) -> str:
        r = self.client.post("/api/auth/token", data={"username": username, "password": password})
        assert r.status_code == 200, r.text
        return str(r.json()["access_token"])

    def headers(self, username: str = "admin", password: str = ADMIN_PASSWORD) -> dict[str, str]:
        return {"Authorization": f"Bearer {self.token(username, password)}"}

    def add_user(self, username: str, role: str) -> dict[str, str]:
        r = self.client.post("/api/users", json={"username": username, "password": PASSWORD, "role": role},
                             headers=self.headers())
        assert r.status_code == 201, r.text
        return self.headers(username, PASSWORD)

    def advance(self, dt_s: float, step_s: float = 0.5) -> None:
        """Step the virtual clock by ``dt_s`` (in ``step_s`` steps), pumping after each step."""
        assert self.clock is not None
        remaining = dt_s
        while remaining > 1e-12:
            d = min(step_s, remaining)
            self.clock.advance(d)
            remaining -= d
            self.live.pump_once()
        self.live.pump_once()


def _server_factory(db_url: str) -> Callable[..., Any]:
    @contextmanager
    def factory(fake: FakeRtClient | None = None, clock: VirtualClock | None = None,
                **overrides: Any) -> Iterator[Server]:
        from backend.api.app import create_app

        if fake is None:
            clock = clock or VirtualClock()
            fake = FakeRtClient(clock=clock)
        app = create_app(settings_for(db_url, **overrides), rt_client=fake)
        with TestClient(app) as client:
            if clock is not None:  # the database retry back-off runs on the virtual clock
                app.state.live.clock = clock
            yield Server(client, fake, clock)

    return factory


@pytest.fixture
def make_server(db_url: str) -> Callable[..., Any]:
    """``with make_server(**settings_overrides) as srv:`` — the app on a fake RT client with a
    virtual clock (or the ``fake``/``clock`` given), on every configured database."""
    return _server_factory(db_url)


@pytest.fixture
def make_sqlite_server(tmp_path: Any) -> Callable[..., Any]:
    """Like ``make_server`` but SQLite only: for tests whose subject is not the database."""
    return _server_factory(f"sqlite:///{tmp_path / 'myoseek.db'}")


@pytest.fixture
def server(make_server: Callable[..., Any]) -> Iterator[Server]:
    with make_server() as srv:
        yield srv
