"""The ``myoseek`` command: bad input exits 2 with a message naming the field; no tracebacks."""

from __future__ import annotations

import json

import pytest

from backend.cli import main
from core.constants import MUSCLES


def run(capsys: pytest.CaptureFixture[str], *argv: str) -> tuple[int, str, str]:
    code = main(list(argv))
    out, err = capsys.readouterr()
    return code, out, err


@pytest.mark.parametrize(
    ("argv", "words"),
    [
        (["simulate", "--weights", "1,2,3"], ["--weights", "4"]),
        (["simulate", "--weights", "1,-1,1,1"], ["--weights", ">= 0"]),
        (["simulate", "--weights", "0,0,0,0"], ["--weights", "zero"]),
        (["simulate", "--weights", "1,nan,1,1"], ["--weights", "finite"]),
        (["simulate", "--weights", "a,b,c,d"], ["--weights", "numbers"]),
        (["simulate", "--priorities", "low,high,medium,extreme"], ["--priorities", "extreme", "medium"]),
        (["simulate", "--subject", "nobody"], ["--subject", "nobody", "default"]),
        (["simulate", "--subject", "/no/such/file.yaml"], ["--subject", "no such"]),
        (["simulate", "--esc-omega", "0.05"], ["esc", "omega"]),
        (["simulate", "--esc-k", "-3"], ["esc", "k"]),
        (["simulate", "--theta0-deg", "100"], ["--theta0-deg", "(-90, 90]"]),
        (["simulate", "--max-duration-s", "0"], ["--max-duration-s"]),
        (["simulate", "--out", "x.txt"], ["--out", ".csv"]),
        (["simulate", "--seed", "x"], ["--seed", "invalid int"]),
        (["landscape", "--step-deg", "0"], ["--step-deg"]),
        (["protocol", "run", "no-such-protocol"], ["no-such-protocol", "paper-2021"]),
        (["bogus"], ["invalid choice"]),
        (["sweep", "--seeds", "5-1"], ["--seeds", "empty"]),
        (["sweep", "--esc-k", "500,-1"], ["--esc-k", "out of range"]),
        (["sweep", "--theta0-deg", "-90"], ["--theta0-deg", "out of range"]),
        (["sweep", "--subjects", "nobody"], ["--subjects", "nobody", "default"]),
        (["sweep", "--out", "r.txt"], ["--out", ".csv"]),
    ],
)
def test_bad_input_exits_2_naming_the_field(capsys, argv: list[str], words: list[str]) -> None:
    code, _, err = run(capsys, *argv)
    assert code == 2, err
    assert "Traceback" not in err
    for w in words:
        assert w.lower() in err.lower(), (w, err)


def test_invalid_protocol_file_names_the_field_path(capsys, tmp_path) -> None:
    bad = tmp_path / "bad.yaml"
    bad.write_text("name: x\nsteps:\n  - set: {weights: [1, 2, 3]}\n")
    code, _, err = run(capsys, "protocol", "validate", str(bad))
    assert code == 2 and "steps[0].set.weights" in err


def test_option_values_that_start_with_a_minus_are_values() -> None:
    from backend.sweep import join_negative_values

    assert join_negative_values(["--theta0-deg", "-60,0,60", "--seeds", "0-9"]) == [
        "--theta0-deg=-60,0,60", "--seeds", "0-9"]
    assert join_negative_values(["--json", "--x"]) == ["--json", "--x"]


def test_subjects_lists_the_default(capsys) -> None:
    code, out, _ = run(capsys, "subjects", "--json")
    assert code == 0 and "default" in json.loads(out)


@pytest.mark.slow
def test_simulate_is_deterministic_for_a_seed(capsys) -> None:
    argv = ["simulate", "--max-duration-s", "6", "--no-stop-on-convergence", "--seed", "3", "--json"]
    a = json.loads(run(capsys, *argv)[1])
    b = json.loads(run(capsys, *argv)[1])
    a.pop("sim_speed_factor")  # wall-clock speed is the one field that may differ
    b.pop("sim_speed_factor")
    assert a == b
    for key in ("solution_deg", "convergence_time_s", "converged", "final_theta_deg",
                "rms_tracking_error_cm", "mean_J"):
        assert key in a


def test_protocol_run_uses_the_engine_and_prints_the_trial_rows(capsys, tmp_path) -> None:
    """``protocol run --json``: one row per set trial with the keys scripts read; the steps run
    in the order of the file (warm-up, calibration, trials), as the server runs them."""
    doc = tmp_path / "tiny.yaml"
    doc.write_text(
        "name: tiny\n"
        "defaults: {max_duration_s: 4, seeker: classic, exercise: paper}\n"
        "steps:\n"
        "  - warmup: {duration_s: 1, theta_deg: 0}\n"
        "  - calibration: {rest_s: 1, repetitions: 1, contraction_s: 1, rest_between_s: 0}\n"
        "  - set: {name: A, weights: [1, 5, 3, 5], trials: 2}\n")
    code, out, err = run(capsys, "protocol", "run", str(doc), "--json")
    assert code == 0, err
    doc_out = json.loads(out)
    assert doc_out["protocol"] == "tiny" and doc_out["aborted"] is None and doc_out["probes"] == []
    cal = doc_out["calibration"]  # rest and MVC captured, as the server's calibration does
    assert cal is not None and set(cal["rest_v"]) == set(cal["mvc_v"]) == set(MUSCLES)
    assert all(cal["mvc_v"][m] > cal["rest_v"][m] > 0 for m in MUSCLES)
    rows = doc_out["trials"]
    assert [r["trial"] for r in rows] == [1, 2]
    keys = {"set", "weights", "trial", "status", "fault", "solution_deg", "convergence_time_s",
            "converged", "rms_tracking_error_cm", "mean_J", "seeker", "evidence"}
    for r in rows:
        assert set(r) == keys
        assert r["set"] == "A" and r["status"] == "completed" and r["fault"] is None
        assert r["weights"] == [1.0, 5.0, 3.0, 5.0] and r["seeker"] == "classic"
        assert r["converged"] is False and r["solution_deg"] is None  # 4 s cannot converge (10 s hold)
    code, _, err = run(capsys, "protocol", "run", str(doc))
    assert code == 0
    assert err.splitlines()[:2] == ["  warmup done", "  calibration done"], err


def test_cli_answers_a_domain_error_by_its_branch(monkeypatch, capsys) -> None:
    # The CLI's error edge: any MyoSeekError escaping a command is one line on stderr, exit 2 for
    # input/configuration errors and 1 for device errors - never a traceback.
    from backend import cli
    from core.errors import ConfigurationError, DeviceError, InputError

    for exc, code in ((InputError("weights: 4 values expected"), 2),
                      (ConfigurationError("rig file: can.channel missing"), 2),
                      (DeviceError("CAN interface can0 is down"), 1)):
        def boom(args, _exc=exc):
            raise _exc

        monkeypatch.setattr(cli, "cmd_exercises", boom)
        assert cli.main(["exercises"]) == code
        err = capsys.readouterr().err
        assert err.strip() == f"myoseek: error: {exc}"
