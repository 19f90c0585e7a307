"""Protocol YAML: exercise per set / default, probe steps and set probes, field-naming errors."""

from __future__ import annotations

import pytest

from backend.api.run_manager import trial_create
from backend.control.exercise import DEFAULT_EXERCISE, PRESETS
from backend.protocols.engine import plan_steps
from backend.protocols.schema import ProtocolError, load_protocol, parse_protocol


def _proto(**defaults):
    return {"name": "t", "defaults": defaults, "steps": [
        {"probe": {"weights": [1, 5, 3, 5]}},
        {"set": {"name": "A", "weights": [1, 5, 3, 5], "trials": 1, "exercise": "resist-light",
                 "probe": True}},
        {"set": {"name": "B", "weights": [3, 5, 1, 1], "trials": 1}},
    ]}


def test_paper_protocol_runs_the_paper_task():
    plan = load_protocol("paper-2021").trial_plan()
    assert all(item["exercise"] == PRESETS["paper"].to_dict() for item in plan)


def test_exercise_per_set_default_and_probes():
    p = parse_protocol(_proto())
    plan = p.trial_plan()
    assert plan[0]["exercise"]["name"] == "resist-light"
    assert plan[1]["exercise"] == PRESETS[DEFAULT_EXERCISE].to_dict()  # none given: the default preset
    assert plan[1]["t_rev_s"] == PRESETS[DEFAULT_EXERCISE].period_s
    probes = p.probe_plan()
    assert sorted(probes) == [0, 1]
    assert probes[1]["exercise"]["name"] == "resist-light" and probes[1]["orientations"] == 6
    # an explicit t_rev_s in the defaults edits the preset's period
    p2 = parse_protocol(_proto(t_rev_s=3.0, exercise="paper"))
    assert p2.trial_plan()[1]["exercise"]["period_s"] == 3.0
    assert p2.trial_plan()[1]["exercise"]["name"] == "paper+edit"


def test_server_plan_has_probe_trials_that_pass_the_api_validation():
    steps = plan_steps(parse_protocol(_proto()))
    probes = [st for st in steps if st.kind == "trial" and st.spec.get("mode") == "probe"]
    assert len(probes) == 2
    body = trial_create(probes[1].spec, None, None)
    assert body.mode == "probe" and body.exercise["name"] == "resist-light"
    trials = [st for st in steps if st.kind == "trial" and st.spec.get("mode") != "probe"]
    assert trial_create(trials[0].spec, None, None).exercise["name"] == "resist-light"


@pytest.mark.parametrize(("step", "path", "text"), [
    ({"set": {"weights": [1, 5, 3, 5], "exercise": "heavy"}}, "steps[0].set", "unknown preset 'heavy'"),
    ({"set": {"weights": [1, 5, 3, 5], "exercise": {"preset": "resist", "damping_n_s_m": 99}}},
     "steps[0].set", "exercise.damping_n_s_m: must be in [0, 40] N·s/m"),
    ({"probe": {"weights": [1, 5, 3, 5], "orientations": 5, "revolutions": 1}}, "steps[0].probe",
     "orientations × revolutions must be at least 8"),
    ({"probe": {"weights": [1, 5, 3, 5], "orientations": 40}}, "steps[0].probe.orientations", "less than or equal to 36"),
])
def test_bad_exercise_or_probe_names_the_field(step, path, text):
    with pytest.raises(ProtocolError) as info:
        parse_protocol({"name": "bad", "steps": [step]})
    assert path in str(info.value) and text in str(info.value)
