"""Subject profiles: the built-ins load with their documented values; bad input names the field."""

from __future__ import annotations

from pathlib import Path

import pytest

from core.constants import MUSCLES
from hardware.sim.profiles import (
    ProfileError,
    SubjectProfile,
    list_profiles,
    load_profile,
    profile_from_mapping,
    with_overrides,
)
from hardware.sim.subject import list_subjects, load_subject


def test_default_is_the_papers_subject() -> None:
    p = load_profile("default")
    a = p.anthropometrics
    assert (a.sex, a.age_y, a.height_cm, a.mass_kg, a.handedness) == (
        "male",
        23.0,
        180.4,
        93.2,
        "right",
    )
    assert p.fatigue.fatigue_rate_per_s == pytest.approx(0.00825)
    assert p.fatigue.recovery_rate_per_s == pytest.approx(0.00076)
    assert len(p.emg.gains_v) == len(MUSCLES)


def test_builtins_are_listed_and_valid() -> None:
    names = list_subjects()
    assert names == list_profiles()
    assert "default" in names and len(names) >= 3
    hands = set()
    for n in names:
        prof = load_profile(n)
        assert isinstance(prof, SubjectProfile)
        hands.add(prof.anthropometrics.handedness)
    assert hands == {"right", "left"}


def test_unknown_subject_lists_the_builtins() -> None:
    with pytest.raises(ProfileError) as e:
        load_profile("nobody")
    assert "nobody" in str(e.value) and "default" in str(e.value)
    with pytest.raises(ProfileError):
        load_subject("nobody")


@pytest.mark.parametrize(
    ("data", "field", "fragment"),
    [
        ({"motor": {"delay_s": 0.5}}, "motor.delay_s", "[0.05, 0.25]"),
        ({"anthropometrics": {"height_cm": 90}}, "anthropometrics.height_cm", "[140, 210]"),
        ({"anthropometrics": {"handedness": "both"}}, "anthropometrics.handedness", "right"),
        ({"strength_scale": -1}, "strength_scale", "[0.3, 2]"),
        ({"fatigue": {"fatigue_rate_per_s": "fast"}}, "fatigue.fatigue_rate_per_s", "number"),
        ({"emg": {"gains_v": [1e-3, 1e-3]}}, "emg.gains_v", "4 values"),
        ({"emg": {"gains_v": {"lateral_deltoid": 1e-3}}}, "emg.gains_v", "missing"),
        ({"emg": {"gains_v": [1e-3, 1e-3, 1e-3, 1.0]}}, "emg.gains_v.pectoralis_major", "V"),
        ({"motor": {"dealy_s": 0.1}}, "motor", "dealy_s"),
        ({"colour": "blue"}, "colour", "accepted"),
        ({"muscle": {"force_velocity": "yes"}}, "muscle.force_velocity", "true or false"),
        ({"emg": {"f_low_hz": 100, "f_high_hz": 80}}, "emg.f_high_hz", "above"),
    ],
)
def test_bad_fields_name_field_and_range(data: dict, field: str, fragment: str) -> None:
    with pytest.raises(ProfileError) as e:
        profile_from_mapping(data)
    msg = str(e.value)
    assert field in msg and fragment in msg
    assert isinstance(e.value, ValueError)


def test_load_from_path_with_partial_fields(tmp_path: Path) -> None:
    f = tmp_path / "tall.yaml"
    f.write_text(
        "anthropometrics:\n  height_cm: 195\nemg:\n  gains_v: {lateral_deltoid: 2e-4, anterior_deltoid: 3e-4, biceps_brachii: 4e-4, pectoralis_major: 5e-4}\n"
    )
    p = load_profile(f)
    assert p.name == "tall"
    assert p.anthropometrics.height_cm == 195.0
    assert p.anthropometrics.mass_kg == 93.2  # default kept
    assert p.emg.gains_v == (2e-4, 3e-4, 4e-4, 5e-4)
    s = load_subject(str(f))
    assert s.geometry.upper_arm_m == pytest.approx(0.186 * 1.95)


def test_bad_yaml_and_missing_file(tmp_path: Path) -> None:
    bad = tmp_path / "bad.yaml"
    bad.write_text("motor: [unclosed\n")
    with pytest.raises(ProfileError, match="not valid YAML"):
        load_profile(bad)
    with pytest.raises(ProfileError, match="does not exist"):
        load_profile(tmp_path / "none.yaml")
    top = tmp_path / "list.yaml"
    top.write_text("- 1\n- 2\n")
    with pytest.raises(ProfileError, match="mapping"):
        load_profile(top)


def test_overrides_are_validated() -> None:
    p = with_overrides(load_profile("default"), motor={"delay_s": 0.1})
    assert p.motor.delay_s == 0.1 and p.motor.stiffness_n_m == 300.0
    with pytest.raises(ProfileError, match="motor.delay_s"):
        with_overrides(p, motor={"delay_s": 3.0})
