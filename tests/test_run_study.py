"""examples/run_study.py against the server: in process on the fake RT (virtual clock), and — slow —
the paper's protocol (shortened) through the real server on the simulated rig at time scale 10."""

from __future__ import annotations

import importlib.util
import io
import json
import os
import socket
import subprocess
import sys
import time
from pathlib import Path
from types import ModuleType
from typing import Any

import httpx
import pytest
import yaml

from tests.api.conftest import db_url as db_url  # noqa: F401 - the fixture
from tests.api.test_protocol_runs import SHORT, StudyServer
from tests.api.test_protocol_runs import study as study  # noqa: F401 - the fixture

ROOT = Path(__file__).resolve().parents[1]
SCRIPT = ROOT / "examples" / "run_study.py"
PAPER_SETS = [[1, 5, 3, 5], [3, 5, 1, 1], [1, 1, 5, 5]]


def load_script() -> ModuleType:
    spec = importlib.util.spec_from_file_location("run_study", SCRIPT)
    assert spec is not None and spec.loader is not None
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def api_token(srv: StudyServer) -> str:
    r = srv.client.post("/api/tokens", json={"name": "study script"}, headers=srv.headers())
    assert r.status_code == 201
    return str(r.json()["token"])


def run_script(srv: StudyServer, protocol: str, code: str = "S077", as_json: bool = True,
               drive_s: float = 5.0, on_poll: Any = None) -> tuple[int, str, str]:
    mod = load_script()
    srv.client.headers["Authorization"] = f"Bearer {api_token(srv)}"
    out, err = io.StringIO(), io.StringIO()
    polls = [0]

    def sleep(_s: float) -> None:  # one poll period: rig time moves on
        polls[0] += 1
        if on_poll is not None:
            on_poll(polls[0])
        srv.drive(drive_s)

    code_ = mod.run_study(srv.client, protocol, code, as_json, 1.0, sleep=sleep, out=out, err=err)
    return code_, out.getvalue(), err.getvalue()


def test_json_output_lists_the_trials_as_stored(study: StudyServer, tmp_path: Path) -> None:
    proto = tmp_path / "short.yaml"
    proto.write_text(yaml.safe_dump(SHORT, sort_keys=False))
    status, out, err = run_script(study, str(proto))
    assert status == 0, err
    trials = json.loads(out)
    assert [t["weights"] for t in trials] == [[1, 5, 3, 5], [1, 5, 3, 5], [5, 5, 1, 1]]
    assert [t["trial"] for t in trials] == [1, 2, 1]
    h = study.headers()
    for t in trials:
        assert {"weights", "trial", "solution_deg", "convergence_time_s", "converged"} <= set(t)
        stored = study.client.get(f"/api/trials/{t['trial_id']}", headers=h).json()
        for k in ("weights", "solution_deg", "convergence_time_s", "converged", "status"):
            assert t[k] == stored[k], k
    subjects = study.client.get("/api/subjects", headers=h).json()["items"]
    assert [s["code"] for s in subjects] == ["S077"]
    # the same code again: the subject is found, not created twice
    status, out, _ = run_script(study, str(proto))
    assert status == 0 and len(json.loads(out)) == 3
    assert study.client.get("/api/subjects", headers=h).json()["total"] == 1
    runs = study.client.get("/api/protocol-runs", headers=h).json()["items"]
    assert [r["status"] for r in runs] == ["completed", "completed"]
    assert runs[0]["session_id"] != runs[1]["session_id"]


def test_table_output_prints_each_step_and_the_results(study: StudyServer, tmp_path: Path) -> None:
    proto = tmp_path / "short.yaml"
    proto.write_text(yaml.safe_dump(SHORT, sort_keys=False))
    status, out, _ = run_script(study, str(proto), as_json=False)
    assert status == 0
    lines = out.splitlines()
    steps = [ln for ln in lines if ln.startswith("step ")]
    assert len(steps) == 7 and "warmup" in steps[0] and "incomplete" in steps[1]
    assert "solution 35.00 deg at 12.0 s" in steps[2]
    i = lines.index(next(ln for ln in lines if ln.startswith("Weight factor")))
    rows = [ln.split() for ln in lines[i + 2:]]
    assert rows == [["[1,", "5,", "3,", "5]", "1", "35.00", "12.0"], ["[1,", "5,", "3,", "5]", "2", "35.00", "12.0"],
                    ["[5,", "5,", "1,", "1]", "1", "35.00", "12.0"]]


def test_a_run_that_does_not_complete_exits_nonzero(study: StudyServer, tmp_path: Path) -> None:
    proto = tmp_path / "short.yaml"
    proto.write_text(yaml.safe_dump(SHORT, sort_keys=False))
    h = study.headers()

    def abort_on_third_poll(n: int) -> None:
        if n == 3:
            run = study.client.get("/api/protocol-runs", headers=h).json()["items"][0]
            assert study.client.post(f"/api/protocol-runs/{run['id']}/abort", headers=h).status_code == 200

    status, out, err = run_script(study, str(proto), on_poll=abort_on_third_poll)
    assert status == 1 and "ended aborted: aborted by admin" in err
    assert isinstance(json.loads(out), list)


def test_input_the_server_refuses_exits_2_naming_the_field(study: StudyServer, tmp_path: Path) -> None:
    bad = yaml.safe_load(yaml.safe_dump(SHORT))
    bad["steps"][2]["set"]["weights"] = [1, 2, 3]
    proto = tmp_path / "bad.yaml"
    proto.write_text(yaml.safe_dump(bad))
    status, out, err = run_script(study, str(proto))
    assert status == 2 and out == ""
    assert "422" in err and "protocol_yaml.steps[2].set.weights" in err
    status, _, err = run_script(study, "paper-1999", code="S078")
    assert status == 2 and "paper-2021" in err
    # the protocol is checked before the subject is made: a refused one leaves no subject behind
    for code in ("S077", "S078"):
        found = study.client.get("/api/subjects", params={"q": code}).json()["items"]
        assert found == [], f"subject {code} was created for a refused protocol: {found}"
    status, _, err = run_script(study, "paper-2021", code="Smith")
    assert status == 2 and "code" in err


def test_command_line_errors(capsys: pytest.CaptureFixture[str]) -> None:
    mod = load_script()
    assert mod.main(["--url", "http://127.0.0.1:9", "--token", "x", "--poll-s", "0"]) == 2
    assert "--poll-s" in capsys.readouterr().err
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]  # closed again: nothing listens there
    assert mod.main(["--url", f"http://127.0.0.1:{port}", "--token", "x"]) == 1
    assert "GET /api/protocols" in capsys.readouterr().err  # the first call: the protocol check


# ---------------------------------------------------------------------------------- the real thing
ADMIN_PASSWORD = "study-admin-Passw0rd"
TIME_SCALE = 10.0


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def short_paper_protocol() -> str:
    """paper-2021 with a short warm-up, short rests and 60 s trials (the sets, weights and ESC as
    in the paper)."""
    doc = yaml.safe_load((ROOT / "protocols" / "paper-2021.yaml").read_text())
    doc["name"] = "paper-2021-short"
    doc["defaults"]["max_duration_s"] = 60
    for st in doc["steps"]:
        if "warmup" in st:
            st["warmup"]["duration_s"] = 10
        if "rest" in st:
            st["rest"]["duration_s"] = 10
        if "calibration" in st:
            st["calibration"].update(rest_s=3, repetitions=1, contraction_s=2, rest_between_s=5)
    return yaml.safe_dump(doc, sort_keys=False)


def _wait_healthy(url: str, proc: subprocess.Popen[bytes], timeout_s: float) -> str | None:
    deadline = time.monotonic() + timeout_s
    last = "no answer"
    while time.monotonic() < deadline:
        if proc.poll() is not None:
            return f"the server exited with code {proc.returncode}"
        try:
            r = httpx.get(f"{url}/api/health", timeout=2)
            if r.status_code == 200:
                return None
            last = f"HTTP {r.status_code}"
        except httpx.HTTPError as exc:
            last = str(exc)
        time.sleep(0.25)  # a child process binding its port: nothing to step
    return f"/api/health not ready after {timeout_s:.0f} s ({last})"


@pytest.mark.slow
def test_paper_protocol_through_the_real_server_on_the_simulated_rig(tmp_path: Path) -> None:
    port = _free_port()
    url = f"http://127.0.0.1:{port}"
    env = dict(os.environ)
    env.update({"MYOSEEK_DATABASE_URL": f"sqlite:///{tmp_path / 'study.db'}",
                "MYOSEEK_ADMIN_PASSWORD": ADMIN_PASSWORD, "PYTHONUNBUFFERED": "1"})
    log_path = tmp_path / "server.log"
    argv = [sys.executable, "-m", "backend.cli", "serve", "--rig", "sim", "--time-scale", str(TIME_SCALE),
            "--port", str(port), "--viser-port", "0"]
    with open(log_path, "wb") as log:
        proc = subprocess.Popen(argv, cwd=ROOT, env=env, stdout=log, stderr=subprocess.STDOUT)
    try:
        why = _wait_healthy(url, proc, 90)
        if why:
            pytest.fail(f"the server did not start: {why}\n{log_path.read_text()[-2000:]}")
        tok = httpx.post(f"{url}/api/auth/token", data={"username": "admin", "password": ADMIN_PASSWORD},
                         timeout=30).json()["access_token"]
        h = {"Authorization": f"Bearer {tok}"}
        assert httpx.get(f"{url}/api/protocol-runs", headers=h, timeout=30).status_code == 200
        api = httpx.post(f"{url}/api/tokens", json={"name": "run_study"}, headers=h, timeout=30).json()["token"]
        proto = tmp_path / "paper-short.yaml"
        proto.write_text(short_paper_protocol())
        t0 = time.monotonic()
        res = subprocess.run([sys.executable, str(SCRIPT), "--url", url, "--token", api, "--protocol",
                              str(proto), "--subject-code", "SIM001", "--json", "--poll-s", "0.5"],
                             cwd=ROOT, capture_output=True, text=True, timeout=600)
        wall_s = time.monotonic() - t0
        assert res.returncode == 0, f"{res.stderr}\n{log_path.read_text()[-3000:]}"
        printed = json.loads(res.stdout)
        assert [t["weights"] for t in printed] == [w for w in PAPER_SETS for _ in range(2)]
        assert [t["trial"] for t in printed] == [1, 2] * 3
        runs = httpx.get(f"{url}/api/protocol-runs", headers=h, timeout=30).json()["items"]
        assert len(runs) == 1 and runs[0]["status"] == "completed"
        run = httpx.get(f"{url}/api/protocol-runs/{runs[0]['id']}", headers=h, timeout=30).json()
        kinds = [s["kind"] for s in run["steps"]]
        assert kinds == ["warmup", "calibration", "trial", "trial", "rest", "trial", "trial", "rest", "trial", "trial"]
        statuses = [s["status"] for s in run["steps"]]
        assert statuses[0] == "completed" and statuses[2:] == ["completed"] * 8
        assert statuses[1] in ("completed", "incomplete")  # incomplete until the sim has an effort hook
        assert run["steps"][0]["result"]["duration_s"] == pytest.approx(10.0, abs=0.1)
        converged = 0
        for t in printed:
            stored = httpx.get(f"{url}/api/trials/{t['trial_id']}", headers=h, timeout=30).json()
            for k in ("weights", "solution_deg", "convergence_time_s", "converged", "status"):
                assert t[k] == stored[k], (k, t, stored)
            assert stored["session_id"] == run["session_id"] and stored["lost_samples"] == 0
            assert stored["status"] in ("converged", "completed")
            assert stored["n_samples"] == pytest.approx(stored["duration_s"] * 2000, rel=0.01)
            converged += bool(stored["converged"])
            if stored["converged"]:
                assert -90 < stored["solution_deg"] <= 90 and 0 < stored["convergence_time_s"] <= 60
        report = httpx.get(f"{url}/api/sessions/{run['session_id']}/report", headers=h, timeout=120)
        assert report.status_code == 200 and report.text.count("data:image/png;base64,") == 1 + 6
        out_dir = ROOT / "test-output"
        out_dir.mkdir(exist_ok=True)
        (out_dir / "study-session-report.html").write_text(report.text)
        (out_dir / "study-run.json").write_text(json.dumps(
            {"wall_s": round(wall_s, 1), "time_scale": TIME_SCALE, "converged": converged,
             "trials": printed}, indent=2))
    finally:
        proc.terminate()
        try:
            proc.wait(30)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait(10)
