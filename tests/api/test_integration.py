"""The real server on the real RT process, simulated rig, time scale 10 (slow)."""

from __future__ import annotations

import time

import pytest
from fastapi.testclient import TestClient

from tests.api.conftest import settings_for

pytestmark = pytest.mark.slow


def test_trial_over_rest_converges_is_stored_and_exported_at_2khz(db_url: str) -> None:
    from backend.api.app import create_app

    app = create_app(settings_for(db_url, time_scale=10.0, commit_interval_s=0.5))
    with TestClient(app) as client:
        r = client.post("/api/auth/token", data={"username": "admin", "password": "admin-password-1"})
        h = {"Authorization": f"Bearer {r.json()['access_token']}"}
        r = client.post("/api/trials", json={"weights": [1, 5, 3, 5], "max_duration_s": 90}, headers=h)
        assert r.status_code == 201 and r.json()["status"] == "running"
        tid = r.json()["id"]
        deadline = time.monotonic() + 60.0  # 90 simulated s at x10 take ~9 s of wall time
        trial = r.json()
        while trial["status"] == "running" and time.monotonic() < deadline:
            time.sleep(0.25)
            trial = client.get(f"/api/trials/{tid}", headers=h).json()
        assert trial["status"] == "converged", trial
        assert trial["converged"] is True and trial["solution_deg"] is not None
        assert -90 < trial["solution_deg"] <= 90
        assert trial["convergence_time_s"] is not None and trial["rms_tracking_error_cm"] is not None
        assert trial["lost_samples"] == 0
        rows = client.get(f"/api/trials/{tid}/samples?format=csv", headers=h).text.strip().splitlines()
        header, n = rows[0].split(","), len(rows) - 1
        assert header[:3] == ["t_s", "theta_rad", "theta_hat_rad"] and "J" in header
        expected = trial["duration_s"] * 2000.0
        assert abs(n - expected) <= 0.01 * expected, (n, expected)
        assert trial["n_samples"] == n
        # the loop has run longer (loop time) than the trial it recorded; the RT publishes its
        # timing record every 0.5 s, so a reading may lag the trial's end: ask again until a
        # fresh one is in (the loop keeps running, so it must come within a few seconds)
        deadline = time.monotonic() + 5.0
        while True:
            st = client.get("/api/status", headers=h).json()
            assert st["rt"]["alive"] is True
            if st["rt"]["timing"]["t_loop_s"] * 2000.0 > n or time.monotonic() > deadline:
                break
            time.sleep(0.1)
        assert st["rt"]["timing"]["t_loop_s"] * 2000.0 > n
