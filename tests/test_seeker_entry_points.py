"""The seeker choice at every entry point: CLI, protocol YAML, REST; bad input names the field."""

from __future__ import annotations

import json

import pytest

from backend.cli import main
from backend.protocols.schema import ProtocolError, load_protocol, parse_protocol


@pytest.mark.parametrize(("argv", "words"), [
    (["simulate", "--seeker", "newton-magic"], ["--seeker", "unknown seeker", "classic", "model"]),
    (["simulate", "--seeker-param", "probe_max_deg=90"], ["--seeker-param probe_max_deg", "[1, 45]"]),
    (["simulate", "--seeker-param", "horizon=3"], ["--seeker-param horizon", "unknown setting"]),
    (["simulate", "--seeker-param", "probe_max_deg"], ["--seeker-param", "KEY=VALUE"]),
    (["simulate", "--seeker", "classic", "--seeker-param", "k=3"], ["--seeker-param k", "takes none"]),
])
def test_cli_bad_seeker_exits_2_naming_the_field(argv: list[str], words: list[str],
                                                 capsys: pytest.CaptureFixture[str]) -> None:
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert all(w in err for w in words), err


def test_cli_simulate_json_has_seeker_and_evidence(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["simulate", "--seeker", "classic", "--max-duration-s", "8", "--no-stop-on-convergence",
                 "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["seeker"] == "classic"
    ev = out["evidence"]
    assert set(ev) >= {"significant", "gain_pct", "ci_deg", "travel_deg", "verdict", "label"}
    assert ev["significant"] is False  # a few revolutions at θ0 ± 6°: nothing to conclude


def test_paper_protocol_uses_the_classic_seeker_and_others_default_to_model() -> None:
    plan = load_protocol("paper-2021").trial_plan()
    assert {p["seeker"] for p in plan} == {"classic"}
    doc = {"name": "x", "steps": [{"set": {"weights": [1, 5, 3, 5], "trials": 1}},
                                  {"set": {"weights": [1, 5, 3, 5], "trials": 1, "seeker": "classic"}}]}
    assert [p["seeker"] for p in parse_protocol(doc).trial_plan()] == ["model", "classic"]


@pytest.mark.parametrize(("patch", "path", "words"), [
    ({"defaults": {"seeker": "bogus"}}, "defaults", ["seeker", "unknown seeker"]),
    ({"defaults": {"seeker_params": {"probe_max_deg": 99}}}, "defaults", ["seeker_params.probe_max_deg"]),
])
def test_protocol_bad_seeker_names_the_field(patch: dict, path: str, words: list[str]) -> None:
    doc = {"name": "x", "steps": [{"set": {"weights": [1, 5, 3, 5]}}], **patch}
    with pytest.raises(ProtocolError) as ei:
        parse_protocol(doc)
    assert ei.value.path == path and all(w in str(ei.value) for w in words), str(ei.value)
