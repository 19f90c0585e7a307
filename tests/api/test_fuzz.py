"""OpenAPI fuzzing of the real app (schemathesis): every operation, as admin and as observer,
a bounded number of examples each; no answer may be a 5xx.

The app runs under uvicorn on a free loopback port, on a SQLite file and a wall-clock fake RT
process. The counts (operations, requests, 5xx) are printed (``pytest -s``) and written to
``$MYOSEEK_FUZZ_REPORT`` when that is set."""

from __future__ import annotations

import json
import os
import socket
import threading
import time
from collections import Counter
from typing import Any

import pytest

schemathesis = pytest.importorskip("schemathesis", reason="schemathesis not installed (pip install -e '.[test]')")
hypothesis = pytest.importorskip("hypothesis")

from hypothesis import HealthCheck, Phase, settings  # noqa: E402

from tests.api.conftest import ADMIN_PASSWORD, PASSWORD, FakeRtClient, settings_for  # noqa: E402

#: Examples per operation and role (keeps the whole run well under a minute).
EXAMPLES = int(os.environ.get("MYOSEEK_FUZZ_EXAMPLES", "4"))


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


@pytest.fixture
def live_server(tmp_path) -> Any:
    import requests
    import uvicorn

    from backend.api.app import create_app

    app = create_app(settings_for(f"sqlite:///{tmp_path / 'fuzz.db'}", login_attempts_per_min=10_000,
                                  login_max_failures=1000, login_account_max_failures=10_000),
                     rt_client=FakeRtClient())
    port = _free_port()
    server = uvicorn.Server(uvicorn.Config(app, host="127.0.0.1", port=port, log_level="error",
                                           lifespan="on"))
    th = threading.Thread(target=server.run, daemon=True)
    th.start()
    base = f"http://127.0.0.1:{port}"
    for _ in range(200):
        try:
            if requests.get(f"{base}/api/health", timeout=1).status_code == 200:
                break
        except requests.ConnectionError:
            time.sleep(0.05)
    yield app, base
    server.should_exit = True
    th.join(10)


def _token(base: str, user: str, password: str) -> str:
    import requests

    r = requests.post(f"{base}/api/auth/token", data={"username": user, "password": password}, timeout=10)
    assert r.status_code == 200, r.text
    return str(r.json()["access_token"])


def test_no_operation_answers_5xx_to_generated_input(live_server) -> None:
    import requests

    app, base = live_server
    admin = _token(base, "admin", ADMIN_PASSWORD)
    r = requests.post(f"{base}/api/users", json={"username": "watcher", "password": PASSWORD, "role": "observer"},
                      headers={"Authorization": f"Bearer {admin}"}, timeout=10)
    assert r.status_code == 201, r.text
    tokens = {"admin": admin, "observer": _token(base, "watcher", PASSWORD)}
    schema = schemathesis.openapi.from_dict(requests.get(f"{base}/openapi.json", timeout=10).json())
    operations = [res.ok() for res in schema.get_all_operations()]
    counts: Counter[str] = Counter()
    failures: list[str] = []
    session = requests.Session()

    def call(case: Any, op: Any, role: str) -> None:
        resp = case.call(base_url=base, session=session, timeout=30,
                         headers={"Authorization": f"Bearer {tokens[role]}"})
        counts["requests"] += 1
        counts[f"{resp.status_code // 100}xx"] += 1
        if resp.status_code >= 500:
            failures.append(f"{role} {op.method.upper()} {op.path}: {resp.status_code} "
                            f"{resp.text[:200]!r} <- {case.path_parameters} {case.query} {str(case.body)[:200]}")

    for role in ("observer", "admin"):
        for op in operations:
            run = settings(max_examples=EXAMPLES, deadline=None, database=None, derandomize=True,
                           phases=[Phase.explicit, Phase.generate],
                           suppress_health_check=list(HealthCheck))(
                hypothesis.given(case=op.as_strategy())(_bind(call, op, role)))
            run()
            if role == "admin" and requests.get(f"{base}/api/auth/me", timeout=10,
                                                headers={"Authorization": f"Bearer {tokens['admin']}"}
                                                ).status_code == 401:
                tokens["admin"] = _restore_admin(app, base)
    report = {"operations": len(operations), "roles": 2, "examples_per_operation": EXAMPLES,
              "requests": counts["requests"], "5xx": len(failures),
              "by_class": {k: v for k, v in sorted(counts.items()) if k.endswith("xx")}}
    print("fuzz:", json.dumps(report))
    if os.environ.get("MYOSEEK_FUZZ_REPORT"):
        with open(os.environ["MYOSEEK_FUZZ_REPORT"], "w") as f:
            json.dump({**report, "failures": failures}, f, indent=1)
    assert len(operations) >= 40
    assert failures == [], "\n".join(failures[:20])


def _bind(call: Any, op: Any, role: str) -> Any:
    def run(case: Any) -> None:
        call(case, op, role)

    return run


def _restore_admin(app: Any, base: str) -> str:
    """A generated PATCH may have changed the admin's password (a valid request): put it back
    in the database and sign in again, so the admin keeps exploring."""
    from backend.db.models import User

    live = app.state.live
    with live.db.session() as s:
        user = s.get(User, 1)
        user.password_hash = live.passwords.hash(ADMIN_PASSWORD)
        user.disabled = False
        user.role = "admin"
    return _token(base, "admin", ADMIN_PASSWORD)
