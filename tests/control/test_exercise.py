"""Exercise presets, their bounds, and the interaction law (no rig)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from backend.control.exercise import (
    BOUNDS,
    DEFAULT_EXERCISE,
    PRESETS,
    Exercise,
    ExerciseError,
    resolve_exercise,
)
from backend.control.robot import InteractionLaw, PdGravityController


def test_paper_preset_is_the_papers_task():
    p = PRESETS["paper"]
    assert (p.semi_major_m, p.semi_minor_m, p.period_s, p.direction, p.interaction) == (0.15, 0.06, 2.0, 1, "none")
    assert not p.active


def test_default_preset_exists_and_resolves_from_none():
    assert DEFAULT_EXERCISE in PRESETS
    assert resolve_exercise(None) is PRESETS[DEFAULT_EXERCISE]
    assert resolve_exercise(DEFAULT_EXERCISE).active


@pytest.mark.parametrize(
    ("field", "value", "range_text"),
    [
        ("semi_major_m", 0.30, "[0.05, 0.25] m"),
        ("semi_minor_m", 0.01, "[0.02, 0.25] m"),
        ("period_s", 0.5, "[1, 6] s"),
        ("damping_n_s_m", 41.0, "[0, 40] N·s/m"),
        ("stiffness_n_m", -1.0, "[0, 300] N/m"),
        ("force_cap_n", 25.0, "[1, 20] N"),
        ("fade_s", 0.2, "[0.5, 5] s"),
    ],
)
def test_out_of_range_names_field_and_range(field, value, range_text):
    with pytest.raises(ExerciseError) as info:
        resolve_exercise({"preset": "paper", field: value})
    assert info.value.field == f"exercise.{field}"
    assert range_text in str(info.value)


def test_unknown_preset_and_field_and_bad_kinds():
    with pytest.raises(ExerciseError, match="unknown preset 'nope'; available: paper"):
        resolve_exercise("nope")
    with pytest.raises(ExerciseError) as info:
        resolve_exercise({"preset": "paper", "stiffnes_n_m": 3})
    assert info.value.field == "exercise.stiffnes_n_m"
    with pytest.raises(ExerciseError, match="interaction"):
        Exercise(interaction="pull")
    with pytest.raises(ExerciseError, match="damping_n_s_m"):
        Exercise(interaction="resist")
    with pytest.raises(ExerciseError, match="semi_minor_m"):
        Exercise(semi_major_m=0.1, semi_minor_m=0.12)
    with pytest.raises(ExerciseError, match="direction"):
        Exercise(direction=0)


def test_edit_of_a_preset_is_named_as_such_and_round_trips():
    e = resolve_exercise({"preset": "resist", "damping_n_s_m": 10.0})
    assert e.name == "resist+edit" and e.damping_n_s_m == 10.0
    assert resolve_exercise(e.to_dict()) == e
    assert resolve_exercise({"preset": "resist", "damping_n_s_m": PRESETS["resist"].damping_n_s_m}).name == "resist"


def test_every_preset_is_inside_the_bounds():
    for p in PRESETS.values():
        for name, (lo, hi) in BOUNDS.items():
            assert lo <= getattr(p, name) <= hi, (p.name, name)


def test_resist_opposes_velocity_and_is_passive():
    law = InteractionLaw("resist", damping=20.0, hard_cap_n=20.0)
    rng = np.random.default_rng(0)
    for _ in range(1000):
        vu, vv = rng.normal(0, 0.4, 2)
        fu, fv = law.force(0.0, 0.0, vu, vv, 0.1, 0.0, 1.0)
        assert fu * vu + fv * vv <= 0.0
        speed = math.hypot(vu, vv)
        assert math.hypot(fu, fv) == pytest.approx(min(20.0 * speed, 20.0), rel=1e-9, abs=1e-12)


def test_assist_cap_far_fade_and_hard_limit():
    law = InteractionLaw("assist", stiffness=300.0, cap_n=15.0, far_m=0.10, hard_cap_n=20.0)
    # spring below the cap
    fu, fv = law.force(0.0, 0.0, 0.0, 0.0, 0.02, 0.0, 1.0)
    assert (fu, fv) == pytest.approx((6.0, 0.0))
    # capped
    fu, fv = law.force(0.0, 0.0, 0.0, 0.0, 0.08, 0.0, 1.0)
    assert math.hypot(fu, fv) == pytest.approx(15.0)
    # far: halfway between far_m and 2 far_m -> half the capped force; beyond 2 far_m nothing
    fu, fv = law.force(0.0, 0.0, 0.0, 0.0, 0.15, 0.0, 1.0)
    assert math.hypot(fu, fv) == pytest.approx(7.5)
    assert law.force(0.0, 0.0, 0.0, 0.0, 0.21, 0.0, 1.0) == (0.0, 0.0)
    # fade scales it
    fu, _ = law.force(0.0, 0.0, 0.0, 0.0, 0.02, 0.0, 0.25)
    assert fu == pytest.approx(1.5)
    # a cap above the safety supervisor's hard limit is cut to it
    greedy = InteractionLaw("assist", stiffness=300.0, cap_n=50.0, far_m=0.2, hard_cap_n=20.0)
    assert math.hypot(*greedy.force(0.0, 0.0, 0.0, 0.0, 0.15, 0.0, 1.0)) == pytest.approx(20.0)
    assert InteractionLaw("none").force(0.0, 0.0, 1.0, 1.0, 0.1, 0.1, 1.0) == (0.0, 0.0)


def _controller(limit=(10.0, 10.0, 10.0, 10.0)):
    return PdGravityController(
        kp=[0.0, 0.0, 600.0, 500.0], kd=[0.0, 0.0, 10.0, 2.5], q_des=[0.0, 0.5, 0.0, 1.5],
        gravity=lambda q: np.array([0.0, 3.0, 0.5, 0.2]), tau_limit_nm=limit,
    )


def test_force_torque_scaled_as_a_whole_within_limits():
    c = _controller()
    q = np.array([0.0, 0.5, 0.0, 1.5])
    dq = np.zeros(4)
    jac = np.array([[0.5, 0.1, 0.2, 0.0], [0.0, 0.6, 0.1, 0.3], [0.1, 0.0, 0.4, 0.2]])
    out = np.zeros(4)
    small = np.array([1.0, 2.0, -1.0])
    sat, s = c.compute_with_force(q, dq, jac, small, out)
    assert s == 1.0 and not sat
    assert out == pytest.approx(np.array([0.0, 3.0, 0.5, 0.2]) + jac.T @ small)
    big = 40.0 * small
    sat, s = c.compute_with_force(q, dq, jac, big, out)
    assert 0.0 < s < 1.0
    base = np.array([0.0, 3.0, 0.5, 0.2])
    assert out == pytest.approx(base + s * (jac.T @ big))  # the same direction, scaled
    assert np.all(np.abs(out) <= 10.0 + 1e-12)
    assert np.max(np.abs(out)) == pytest.approx(10.0)  # as much as the limits allow


def test_force_does_not_push_a_saturated_joint_further():
    c = _controller(limit=(10.0, 2.0, 10.0, 10.0))  # gravity on J2 (3 N·m) already beyond 2
    q = np.array([0.0, 0.5, 0.0, 1.5])
    jac = np.array([[0.0, 1.0, 0.0, 0.0], [0.0, 0.0, 0.0, 0.0], [0.0, 0.0, 0.0, 0.0]])
    out = np.zeros(4)
    _, s = c.compute_with_force(q, np.zeros(4), jac, np.array([5.0, 0.0, 0.0]), out)
    assert s == 0.0 and out[1] == 2.0
    _, s = c.compute_with_force(q, np.zeros(4), jac, np.array([-0.5, 0.0, 0.0]), out)
    assert s == 1.0 and out[1] == pytest.approx(2.0)  # 3 - 0.5 = 2.5, still clipped to 2
