"""``myoseek exercises``, ``--exercise`` everywhere, ``myoseek probe --json``; bad input exits 2."""

from __future__ import annotations

import json
import math

import pytest

from backend.cli import main
from backend.control.exercise import DEFAULT_EXERCISE, PRESETS


def run(capsys: pytest.CaptureFixture[str], *argv: str) -> tuple[int, str, str]:
    code = main(list(argv))
    out, err = capsys.readouterr()
    return code, out, err


@pytest.mark.parametrize(("argv", "words"), [
    (["simulate", "--exercise", "heavy"], ["--exercise", "unknown preset 'heavy'", "paper"]),
    (["simulate", "--semi-major-m", "0.3"], ["--semi-major-m", "[0.05, 0.25] m"]),
    (["simulate", "--semi-minor-m", "0.01"], ["--semi-minor-m", "[0.02, 0.25] m"]),
    (["simulate", "--t-rev-s", "20"], ["--t-rev-s", "[1, 6] s"]),
    (["landscape", "--period-s", "0.5"], ["--period-s", "[1, 6] s"]),
    (["landscape", "--damping", "50"], ["--damping", "[0, 40] N·s/m"]),
    (["probe", "--exercise", "assist", "--stiffness", "400"], ["--stiffness", "[0, 300] N/m"]),
    (["probe", "--exercise", "assist", "--force-cap-n", "30"], ["--force-cap-n", "[1, 20] N"]),
    (["probe", "--interaction", "pull"], ["--interaction", "none, resist, assist"]),
    (["probe", "--direction", "2"], ["--direction", "+1"]),
    (["probe", "--orientations", "4"], ["--orientations", "5..36"]),
    (["probe", "--revolutions", "0"], ["--revolutions", "1..50"]),
    (["probe", "--orientations", "5", "--revolutions", "1"], ["--revolutions", "at least 8"]),
    (["sweep", "--exercise", "heavy"], ["--exercise", "unknown preset"]),
])
def test_bad_exercise_input_exits_2_naming_the_flag(capsys, argv, words):
    code, out, err = run(capsys, *argv)
    assert code == 2, (out, err)
    assert "Traceback" not in err
    for w in words:
        assert w in err, (w, err)


def test_exercises_lists_the_presets(capsys):
    code, out, _ = run(capsys, "exercises", "--json")
    assert code == 0
    d = json.loads(out)
    assert d["default"] == DEFAULT_EXERCISE
    assert [p["name"] for p in d["presets"]] == list(PRESETS)
    code, out, _ = run(capsys, "exercises")
    assert code == 0 and "(default)" in out and "paper" in out


def test_probe_json_has_the_fields(capsys):
    code, out, err = run(capsys, "probe", "--weights", "1,5,3,5", "--exercise", "paper", "--orientations", "5",
                         "--revolutions", "2", "--seed", "2", "--json")
    assert code == 0, err
    d = json.loads(out)
    for k in ("optimum_deg", "ci_deg", "peak_to_peak_pct", "p_value", "significant", "curvature_per_rad2",
              "suggested_k", "duration_s", "theta_deg", "J", "exercise"):
        assert k in d, k
    assert d["exercise"]["name"] == "paper"
    assert len(d["J"]) == len(d["theta_deg"]) == 10
    assert sorted(set(round(x, 6) for x in d["theta_deg"])) == [-54.0, -18.0, 18.0, 54.0, 90.0]
    assert -90 < d["optimum_deg"] <= 90 and len(d["ci_deg"]) == 2
    assert 0.0 <= d["p_value"] <= 1.0 and d["significant"] == (d["p_value"] < 0.05)
    assert all(1e-5 < j < 1e-2 for j in d["J"])  # volts
    # rig time: 5 orientations × (turn + 1 settling + 2 measured revolutions of 2 s)
    assert 5 * 6.0 <= d["duration_s"] <= 5 * 6.0 + 5 * 3.0 + 4.0
    if not d["significant"]:
        assert d["suggested_k"] is None
    else:
        assert d["suggested_k"] == pytest.approx(2.0 / (0.1 * abs(d["curvature_per_rad2"]) * 8.0))
    assert math.isfinite(d["rms_tracking_error_cm"])
