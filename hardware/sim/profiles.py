"""Simulated-subject profiles: YAML files of anthropometrics, strength, motor behaviour, EMG and
fatigue parameters, validated field by field.

A profile is a nested mapping; every field is optional in the file and falls back to the
default subject (the paper's: male, 23 y, 180.4 cm, 93.2 kg, right-handed). Each value is
checked against a physiological or instrumental range; a bad value raises :class:`ProfileError`
whose message names the field path (``motor.delay_s``), what was wrong and the accepted range.
Unknown keys are errors too (a misspelt field must not silently fall back to its default).

Built-in profiles live in ``hardware/sim/profiles/*.yaml``; :func:`list_profiles` lists them and
:func:`load_profile` takes a built-in name or a path to a YAML file. The values and their
sources are documented in ``docs/subject-model.md``.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, field, fields, replace
from pathlib import Path
from typing import Any

import yaml

from core.constants import MUSCLES, muscle_mismatch
from core.errors import ConfigurationError

__all__ = [
    "PROFILE_DIR",
    "AnthropometricsProfile",
    "EmgProfile",
    "FatigueProfile",
    "MotorProfile",
    "MuscleProfile",
    "PlacementProfile",
    "ProfileError",
    "SubjectProfile",
    "list_profiles",
    "load_profile",
    "profile_from_mapping",
    "with_overrides",
]

#: Body models a profile can name (``model:``).
BODY_MODELS: tuple[str, ...] = ("builtin", "myoarm")
#: Folder of the built-in profiles.
PROFILE_DIR: Path = Path(__file__).with_name("profiles")


class ProfileError(ConfigurationError, ValueError):
    """A subject profile is missing, unreadable, or has a field outside its accepted range."""


@dataclass(frozen=True)
class AnthropometricsProfile:
    """Body measures. ``height_cm`` and ``mass_kg`` scale the arm (Winter / de Leva tables)."""

    sex: str = "male"
    age_y: float = 23.0
    height_cm: float = 180.4
    mass_kg: float = 93.2
    handedness: str = "right"


@dataclass(frozen=True)
class PlacementProfile:
    """Where the subject stands relative to the ellipse centre (the hand at the centre).

    ``reach_fraction``: shoulder-to-hand distance as a fraction of the full reach (shoulder to
    grip with the elbow straight). ``shoulder_above_hand_m``: how far the shoulder (gleno-humeral
    centre) is above the centre. ``shoulder_lateral_m``: the shoulder's offset along the subject's
    right (+) from the centre, for the holding arm (mirrored for a left hand).
    ``elbow_swivel_deg``: the swivel of the elbow about the shoulder-hand line, 0 = elbow at its
    lowest, positive = elbow out (away from the body).
    """

    reach_fraction: float = 0.75
    shoulder_above_hand_m: float = 0.15
    shoulder_lateral_m: float = 0.0
    elbow_swivel_deg: float = 20.0


@dataclass(frozen=True)
class MotorProfile:
    """How the subject turns the seen target into a hand force (see ``subject.py``)."""

    delay_s: float = 0.12
    prediction_fraction: float = 0.45
    stiffness_n_m: float = 300.0
    damping_ns_m: float = 20.0
    internal_mass_kg: float = 3.0
    noise_fraction: float = 0.05
    noise_floor_n: float = 0.3
    noise_bandwidth_hz: float = 3.0


@dataclass(frozen=True)
class MuscleProfile:
    """Musculoskeletal update settings."""

    activation_tau_s: float = 0.012
    deactivation_tau_s: float = 0.045
    update_rate_hz: float = 125.0
    force_velocity: bool = True


@dataclass(frozen=True)
class EmgProfile:
    """Electrode gains (V RMS at full activation), per measured muscle, and the recording noise."""

    gains_v: tuple[float, ...] = (1.0e-3, 1.0e-3, 1.0e-3, 1.0e-3)
    noise_floor_v: float = 3.0e-6
    amplitude_exponent: float = 1.0
    f_low_hz: float = 60.0
    f_high_hz: float = 120.0
    fatigue_mdf_drop: float = 0.35


@dataclass(frozen=True)
class FatigueProfile:
    """Three-compartment fatigue model (Xia & Frey-Law 2008) rates, s⁻¹, and controller gains."""

    fatigue_rate_per_s: float = 0.00825
    recovery_rate_per_s: float = 0.00076
    develop_gain_per_s: float = 10.0
    relax_gain_per_s: float = 10.0


@dataclass(frozen=True)
class SubjectProfile:
    """A whole simulated subject."""

    name: str = "default"
    description: str = ""
    #: The body model: ``builtin`` (hardware/sim/arm.py + muscles.py) or ``myoarm`` (MuJoCo
    #: MyoArm, hardware/sim/myoarm.py, the ``myoarm`` extra).
    model: str = "builtin"
    anthropometrics: AnthropometricsProfile = field(default_factory=AnthropometricsProfile)
    strength_scale: float = 1.0
    placement: PlacementProfile = field(default_factory=PlacementProfile)
    motor: MotorProfile = field(default_factory=MotorProfile)
    muscle: MuscleProfile = field(default_factory=MuscleProfile)
    emg: EmgProfile = field(default_factory=EmgProfile)
    fatigue: FatigueProfile = field(default_factory=FatigueProfile)


# --- validation ranges ---------------------------------------------------------------------
# (low, high) inclusive; why each range is what it is is in docs/subject-model.md.
_RANGES: dict[str, tuple[float, float]] = {
    "anthropometrics.age_y": (16.0, 90.0),
    "anthropometrics.height_cm": (140.0, 210.0),
    "anthropometrics.mass_kg": (40.0, 160.0),
    "strength_scale": (0.3, 2.0),
    "placement.reach_fraction": (0.55, 0.9),
    "placement.shoulder_above_hand_m": (-0.05, 0.30),
    "placement.shoulder_lateral_m": (-0.25, 0.25),
    "placement.elbow_swivel_deg": (-10.0, 60.0),
    "motor.delay_s": (0.05, 0.25),
    "motor.prediction_fraction": (0.0, 1.0),
    "motor.stiffness_n_m": (100.0, 1000.0),
    "motor.damping_ns_m": (2.0, 60.0),
    "motor.internal_mass_kg": (0.0, 10.0),
    "motor.noise_fraction": (0.0, 0.3),
    "motor.noise_floor_n": (0.0, 3.0),
    "motor.noise_bandwidth_hz": (0.5, 20.0),
    "muscle.activation_tau_s": (0.005, 0.03),
    "muscle.deactivation_tau_s": (0.02, 0.1),
    "muscle.update_rate_hz": (50.0, 500.0),
    "emg.gains_v": (5.0e-5, 5.0e-3),
    "emg.noise_floor_v": (0.0, 5.0e-5),
    "emg.amplitude_exponent": (0.5, 2.0),
    "emg.f_low_hz": (20.0, 150.0),
    "emg.f_high_hz": (40.0, 300.0),
    "emg.fatigue_mdf_drop": (0.0, 0.6),
    "fatigue.fatigue_rate_per_s": (0.0, 0.05),
    "fatigue.recovery_rate_per_s": (0.0, 0.01),
    "fatigue.develop_gain_per_s": (1.0, 100.0),
    "fatigue.relax_gain_per_s": (1.0, 100.0),
}
_CHOICES: dict[str, tuple[str, ...]] = {
    "anthropometrics.sex": ("male", "female"),
    "anthropometrics.handedness": ("right", "left"),
}
_BOOLS: frozenset[str] = frozenset({"muscle.force_velocity"})
_SECTIONS: dict[str, type] = {
    "anthropometrics": AnthropometricsProfile,
    "placement": PlacementProfile,
    "motor": MotorProfile,
    "muscle": MuscleProfile,
    "emg": EmgProfile,
    "fatigue": FatigueProfile,
}


def _as_float(value: object) -> float | None:
    """A number, or a numeric string (PyYAML reads ``1e-3`` without a dot as a string)."""
    if isinstance(value, bool):
        return None
    if isinstance(value, int | float):
        return float(value)
    if isinstance(value, str):
        try:
            return float(value.strip())
        except ValueError:
            return None
    return None


def _number(value: object, path: str) -> float:
    x = _as_float(value)
    if x is None:
        raise ProfileError(f"{path} must be a number, got {value!r}")
    lo, hi = _RANGES[path]
    if not (math.isfinite(x) and lo <= x <= hi):
        raise ProfileError(f"{path} = {value!r} is outside the accepted range [{lo:g}, {hi:g}]")
    return x


def _choice(value: object, path: str) -> str:
    options = _CHOICES[path]
    if not isinstance(value, str) or value.lower() not in options:
        raise ProfileError(f"{path} = {value!r} is not accepted; use one of {list(options)}")
    return value.lower()


def _gains(value: object, path: str) -> tuple[float, ...]:
    """Gains as a list of 4 numbers (muscle order) or a mapping muscle name -> number."""
    if isinstance(value, Mapping):
        mismatch = muscle_mismatch(value)
        if mismatch:
            raise ProfileError(f"{path} must name exactly the muscles {list(MUSCLES)}{mismatch}")
        items = [value[m] for m in MUSCLES]
    elif isinstance(value, list | tuple):
        if len(value) != len(MUSCLES):
            raise ProfileError(
                f"{path} must have {len(MUSCLES)} values (muscle order {list(MUSCLES)}), got {len(value)}"
            )
        items = list(value)
    else:
        raise ProfileError(
            f"{path} must be a list of 4 numbers or a mapping muscle -> V, got {value!r}"
        )
    out = []
    for name, v in zip(MUSCLES, items, strict=True):
        x = _as_float(v)
        if x is None:
            raise ProfileError(f"{path}.{name} must be a number (V), got {v!r}")
        lo, hi = _RANGES[path]
        if not (math.isfinite(x) and lo <= x <= hi):
            raise ProfileError(
                f"{path}.{name} = {v!r} is outside the accepted range [{lo:g}, {hi:g}] V"
            )
        out.append(x)
    return tuple(out)


def _section(cls: type, data: object, path: str) -> Any:
    if data is None:
        return cls()
    if not isinstance(data, Mapping):
        raise ProfileError(f"{path} must be a mapping of fields, got {type(data).__name__}")
    names = {f.name for f in fields(cls)}
    unknown = sorted(set(data) - names)
    if unknown:
        raise ProfileError(f"{path} has unknown field(s) {unknown}; accepted: {sorted(names)}")
    values: dict[str, Any] = {}
    for key, raw in data.items():
        p = f"{path}.{key}"
        if p in _CHOICES:
            values[key] = _choice(raw, p)
        elif p in _BOOLS:
            if not isinstance(raw, bool):
                raise ProfileError(f"{p} must be true or false, got {raw!r}")
            values[key] = raw
        elif p == "emg.gains_v":
            values[key] = _gains(raw, p)
        else:
            values[key] = _number(raw, p)
    return cls(**values)


def profile_from_mapping(data: Mapping[str, Any], default_name: str = "custom") -> SubjectProfile:
    """Build and validate a :class:`SubjectProfile` from a parsed YAML mapping."""
    if not isinstance(data, Mapping):
        raise ProfileError(
            f"a subject profile must be a mapping at the top level, got {type(data).__name__}"
        )
    top = {"name", "description", "model", "strength_scale", *_SECTIONS}
    unknown = sorted(set(data) - top)
    if unknown:
        raise ProfileError(f"profile has unknown field(s) {unknown}; accepted: {sorted(top)}")
    name = data.get("name", default_name)
    if not isinstance(name, str) or not name.strip():
        raise ProfileError(f"name must be a non-empty string, got {name!r}")
    description = data.get("description", "")
    if not isinstance(description, str):
        raise ProfileError(f"description must be a string, got {description!r}")
    kwargs: dict[str, Any] = {"name": name.strip(), "description": description.strip()}
    model = data.get("model", "builtin")
    if model not in BODY_MODELS:
        raise ProfileError(f"model must be one of {list(BODY_MODELS)}, got {model!r}")
    kwargs["model"] = model
    if "strength_scale" in data:
        kwargs["strength_scale"] = _number(data["strength_scale"], "strength_scale")
    for key, cls in _SECTIONS.items():
        kwargs[key] = _section(cls, data.get(key), key)
    prof = SubjectProfile(**kwargs)
    if prof.emg.f_high_hz <= prof.emg.f_low_hz:
        raise ProfileError(
            f"emg.f_high_hz ({prof.emg.f_high_hz:g}) must be above emg.f_low_hz ({prof.emg.f_low_hz:g})"
        )
    if prof.muscle.deactivation_tau_s < prof.muscle.activation_tau_s:
        raise ProfileError(
            "muscle.deactivation_tau_s must be >= muscle.activation_tau_s "
            f"(got {prof.muscle.deactivation_tau_s:g} < {prof.muscle.activation_tau_s:g})"
        )
    return prof


def list_profiles() -> list[str]:
    """Names of the built-in profiles, sorted."""
    return sorted(p.stem for p in PROFILE_DIR.glob("*.yaml"))


def load_profile(name_or_path: str | Path = "default") -> SubjectProfile:
    """Load a built-in profile by name, or a YAML file by path (``.yaml``/``.yml`` or any path
    that exists). Raises :class:`ProfileError` for an unknown name (listing the built-ins), an
    unreadable file, bad YAML or an invalid field."""
    if isinstance(name_or_path, Path) or (
        isinstance(name_or_path, str)
        and (
            name_or_path.endswith((".yaml", ".yml")) or "/" in name_or_path or "\\" in name_or_path
        )
    ):
        path = Path(name_or_path)
        if not path.is_file():
            raise ProfileError(f"subject profile file {str(path)!r} does not exist")
        default_name = path.stem
    elif isinstance(name_or_path, str):
        path = PROFILE_DIR / f"{name_or_path}.yaml"
        if not path.is_file():
            raise ProfileError(
                f"unknown subject {name_or_path!r}; built-in subjects: {list_profiles()} "
                "(or give a path to a .yaml profile)"
            )
        default_name = name_or_path
    else:
        raise ProfileError(f"subject must be a built-in name or a path, got {name_or_path!r}")
    try:
        text = path.read_text(encoding="utf-8")
    except OSError as exc:
        raise ProfileError(f"cannot read subject profile {str(path)!r}: {exc}") from exc
    try:
        data = yaml.safe_load(text)
    except yaml.YAMLError as exc:
        raise ProfileError(f"subject profile {str(path)!r} is not valid YAML: {exc}") from exc
    if data is None:
        data = {}
    return profile_from_mapping(data, default_name=default_name)


def with_overrides(profile: SubjectProfile, **sections: Mapping[str, Any]) -> SubjectProfile:
    """A copy of ``profile`` with some section fields replaced, validated like a file:
    ``with_overrides(p, motor={"delay_s": 0.1})``."""
    kwargs: dict[str, Any] = {}
    for key, changes in sections.items():
        if key == "strength_scale":
            kwargs[key] = _number(changes, "strength_scale")
            continue
        if key not in _SECTIONS:
            raise ProfileError(f"unknown profile section {key!r}; accepted: {sorted(_SECTIONS)}")
        current = getattr(profile, key)
        merged = {f.name: getattr(current, f.name) for f in fields(current)}
        merged.update(dict(changes))
        kwargs[key] = _section(_SECTIONS[key], merged, key)
    return replace(profile, **kwargs)
