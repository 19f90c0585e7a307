"""REST: the trial body's exercise and probe mode; 422 naming the field and range; stored results."""

from __future__ import annotations

import pytest

from backend.control.exercise import DEFAULT_EXERCISE, PRESETS
from tests.api.conftest import Server


@pytest.mark.parametrize(("exercise", "text"), [
    ("nope", "exercise: unknown preset 'nope'; available: paper"),
    ({"preset": "resist", "damping_n_s_m": 99}, "exercise.damping_n_s_m: must be in [0, 40] N·s/m"),
    ({"preset": "paper", "semi_major_m": 0.4}, "exercise.semi_major_m: must be in [0.05, 0.25] m"),
    ({"preset": "paper", "period_s": 0.2}, "exercise.period_s: must be in [1, 6] s"),
    ({"preset": "assist", "stiffness_n_m": 1000}, "exercise.stiffness_n_m: must be in [0, 300] N/m"),
    ({"preset": "paper", "colour": "red"}, "exercise.colour: unknown field"),
])
def test_bad_exercise_is_422_naming_field_and_range(server: Server, exercise, text: str) -> None:
    r = server.client.post("/api/trials", json={"weights": [1, 5, 3, 5], "exercise": exercise},
                           headers=server.headers())
    assert r.status_code == 422, r.text
    assert any(text in e["msg"] for e in r.json()["detail"]), r.json()
    assert server.fake.trial is None


def test_probe_settings_out_of_range_are_422(server: Server) -> None:
    r = server.client.post("/api/trials", json={"weights": [1, 5, 3, 5], "mode": "probe", "probe_orientations": 3},
                           headers=server.headers())
    assert r.status_code == 422
    assert any(e["loc"][-1] == "probe_orientations" for e in r.json()["detail"])


def test_default_exercise_reaches_rt_and_is_stored(server: Server) -> None:
    r = server.client.post("/api/trials", json={"weights": [1, 5, 3, 5]}, headers=server.headers())
    assert r.status_code == 201, r.text
    cfg = server.fake.trial["config"]
    assert cfg["exercise"] == PRESETS[DEFAULT_EXERCISE].to_dict()
    assert cfg["t_rev_s"] == PRESETS[DEFAULT_EXERCISE].period_s
    detail = server.client.get(f"/api/trials/{r.json()['id']}", headers=server.headers()).json()
    assert detail["exercise"]["name"] == DEFAULT_EXERCISE and detail["mode"] == "esc"


def test_edited_preset_reaches_rt(server: Server) -> None:
    r = server.client.post("/api/trials", json={"weights": [1, 5, 3, 5],
                                                "exercise": {"preset": "paper", "period_s": 3.0}},
                           headers=server.headers())
    assert r.status_code == 201, r.text
    cfg = server.fake.trial["config"]
    assert cfg["exercise"]["name"] == "paper+edit" and cfg["t_rev_s"] == 3.0


def test_probe_trial_config_and_stored_report(server: Server) -> None:
    r = server.client.post("/api/trials", json={"weights": [1, 5, 3, 5], "mode": "probe", "exercise": "paper",
                                                "probe_orientations": 6, "probe_revolutions": 3},
                           headers=server.headers())
    assert r.status_code == 201, r.text
    cfg = server.fake.trial["config"]
    assert cfg["mode"] == "probe" and len(cfg["probe"]["orientations_rad"]) == 6
    assert cfg["probe"]["revolutions"] == 3 and cfg["stop_on_convergence"] is False
    # the RT process ends the probe with its revolution means: a known 10 % landscape
    import math

    import numpy as np
    th = np.repeat(cfg["probe"]["orientations_rad"], 3)
    t = np.arange(th.size) * 2.0
    j = 1e-3 * (1 + 0.05 * np.cos(2 * (th - math.radians(30)))) + 1e-6 * np.sin(7 * t)
    tid = r.json()["id"]
    fake = server.fake
    with fake._lock:
        fake.trial = None
        fake._event("trial_ended", trial_id=tid, status="completed", result={
            "converged": False, "final_theta_rad": 0.0, "rms_tracking_error_m": 0.02, "mean_J": 1e-3,
            "duration_s": 60.0, "samples": 120000,
            "probe": {"theta_rad": th.tolist(), "t_s": t.tolist(), "J": j.tolist(), "complete": True}})
    detail = None
    for _ in range(50):
        detail = server.client.get(f"/api/trials/{tid}", headers=server.headers()).json()
        if detail["probe"] is not None:
            break
    assert detail is not None and detail["probe"] is not None, detail
    p = detail["probe"]
    for k in ("optimum_deg", "ci_deg", "peak_to_peak_pct", "p_value", "significant", "curvature_per_rad2",
              "suggested_k", "duration_s", "theta_deg", "J"):
        assert k in p
    assert p["optimum_deg"] == pytest.approx(30.0, abs=1.0) and p["significant"]
    assert p["peak_to_peak_pct"] == pytest.approx(10.0, abs=0.5)


def test_exercises_endpoint_lists_presets_and_bounds(server: Server) -> None:
    r = server.client.get("/api/exercises", headers=server.headers())
    assert r.status_code == 200
    d = r.json()
    assert d["default"] == DEFAULT_EXERCISE
    assert {p["name"] for p in d["presets"]} == set(PRESETS)
    assert d["bounds"]["damping_n_s_m"] == {"min": 0.0, "max": 40.0, "unit": "N·s/m"}


def test_exports_carry_the_exercise(server: Server) -> None:
    import io
    import json

    from scipy.io import loadmat

    h = server.headers()
    r = server.client.post("/api/trials", json={"weights": [1, 5, 3, 5], "exercise": "resist-light"}, headers=h)
    tid = r.json()["id"]
    server.advance(1.0)
    server.client.post(f"/api/trials/{tid}/stop", headers=h)
    doc = json.loads(server.client.get(f"/api/trials/{tid}/samples?format=json&step=100", headers=h).text)
    assert doc["exercise"] == PRESETS["resist-light"].to_dict() and doc["mode"] == "esc"
    mat = loadmat(io.BytesIO(server.client.get(f"/api/trials/{tid}/samples?format=mat&step=100", headers=h).content))
    assert str(mat["exercise"].squeeze()) == "resist-light"
    assert float(mat["exercise_damping_n_s_m"].squeeze()) == PRESETS["resist-light"].damping_n_s_m
