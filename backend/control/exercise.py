"""Exercise settings of a trial and the one registry of named presets.

An exercise is the ellipse the subject tracks (semi-axes, revolution period, direction) and how
the robot interacts with the hand while it does:

* ``none`` — the paper's robot: gravity compensation and the posture PD on the held joints only.
* ``resist`` — a viscous force opposing the hand's velocity in the display plane,
  ``F = −B v_plane`` (N·s/m). Passive by construction: ``F·v = −B |v_plane|² ≤ 0``.
* ``assist`` — a spring toward the cursor P_des, ``F = K (P_des − p)`` (N/m) in the display plane,
  capped at ``force_cap_n``; it fades in and out over ``fade_s`` at the start and end of the trial
  and fades out when the hand is further than ``far_m`` from P_des (gone at 2 ``far_m``), so a
  subject who lets go is not dragged.

The force is turned into joint torques through the Jacobian transpose in
:mod:`backend.control.robot` (scaled down as a whole, never clipped per joint, when the torque
limits would cut it), so ``resist`` stays passive and ``assist`` keeps its direction.

Presets (see docs/exercise.md for the choice and its sources):

* ``paper`` — 0.15 × 0.06 m, 2 s, ``none``: Pozzi et al.'s light, gravity-compensated task.
* ``resist`` (the default for new trials) — 0.20 × 0.06 m, 2 s, ``resist`` 30 N·s/m.
* ``resist-light``, ``resist-strong`` and ``assist`` for weaker and stronger subjects.

Everything that starts a trial (CLI, REST, protocol YAML, console) resolves its exercise here
(:func:`resolve_exercise`), so a name means the same numbers everywhere.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, fields, replace
from typing import Any

from core.errors import InputError

__all__ = [
    "BOUNDS",
    "DEFAULT_EXERCISE",
    "INTERACTIONS",
    "PRESETS",
    "Exercise",
    "ExerciseError",
    "list_exercises",
    "resolve_exercise",
]

INTERACTIONS = ("none", "resist", "assist")

#: Accepted ranges (inclusive), per field. The ellipse must stay inside the safety workspace
#: (radius 0.40 m) with room for tracking error; periods outside 1–6 s are not a tracking task;
#: damping up to 40 N·s/m (twice the upper end used for upper-limb resistive training, see docs);
#: stiffness up to 300 N/m (the arm's own 200–800 N/m keeps the subject in charge).
BOUNDS: dict[str, tuple[float, float]] = {
    "semi_major_m": (0.05, 0.25),
    "semi_minor_m": (0.02, 0.25),
    "period_s": (1.0, 6.0),
    "damping_n_s_m": (0.0, 40.0),
    "stiffness_n_m": (0.0, 300.0),
    "force_cap_n": (1.0, 20.0),
    "fade_s": (0.5, 5.0),
    "far_m": (0.03, 0.20),
}
UNITS = {
    "semi_major_m": "m",
    "semi_minor_m": "m",
    "period_s": "s",
    "damping_n_s_m": "N·s/m",
    "stiffness_n_m": "N/m",
    "force_cap_n": "N",
    "fade_s": "s",
    "far_m": "m",
}


class ExerciseError(InputError, ValueError):
    """An exercise field is invalid; ``field`` names it, the message gives the accepted range."""

    def __init__(self, field_name: str, message: str) -> None:
        super().__init__(f"{field_name}: {message}")
        self.field = field_name


@dataclass(frozen=True)
class Exercise:
    """One exercise: the ellipse and the robot's interaction with the hand (SI units)."""

    name: str = "custom"
    semi_major_m: float = 0.15
    semi_minor_m: float = 0.06
    period_s: float = 2.0
    direction: int = 1
    interaction: str = "none"
    damping_n_s_m: float = 0.0
    stiffness_n_m: float = 0.0
    force_cap_n: float = 20.0
    fade_s: float = 0.5
    far_m: float = 0.10
    description: str = ""

    def __post_init__(self) -> None:
        for name, (lo, hi) in BOUNDS.items():
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, int | float):
                raise ExerciseError(name, f"must be a number in [{lo:g}, {hi:g}] {UNITS[name]}, got {v!r}")
            v = float(v)
            if not (math.isfinite(v) and lo <= v <= hi):
                raise ExerciseError(name, f"must be in [{lo:g}, {hi:g}] {UNITS[name]}, got {v!r}")
            object.__setattr__(self, name, v)
        if self.semi_minor_m > self.semi_major_m:
            raise ExerciseError(
                "semi_minor_m",
                f"must not exceed semi_major_m ({self.semi_major_m:g} m), got {self.semi_minor_m:g}",
            )
        if isinstance(self.direction, bool) or self.direction not in (1, -1):
            raise ExerciseError("direction", f"must be +1 (counter-clockwise) or -1 (clockwise), got {self.direction!r}")
        object.__setattr__(self, "direction", int(self.direction))
        if self.interaction not in INTERACTIONS:
            raise ExerciseError("interaction", f"must be one of {', '.join(INTERACTIONS)}, got {self.interaction!r}")
        if self.interaction == "resist" and self.damping_n_s_m <= 0.0:
            raise ExerciseError("damping_n_s_m", "interaction 'resist' needs damping_n_s_m in (0, 40] N·s/m")
        if self.interaction == "assist" and self.stiffness_n_m <= 0.0:
            raise ExerciseError("stiffness_n_m", "interaction 'assist' needs stiffness_n_m in (0, 300] N/m")

    @property
    def active(self) -> bool:
        """True when the robot applies an interaction force."""
        return self.interaction != "none"

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)

    def label(self) -> str:
        """Short human description, e.g. '0.18 × 0.07 m, 2 s, resist 15 N·s/m'."""
        head = f"{self.semi_major_m:g} × {self.semi_minor_m:g} m, {self.period_s:g} s"
        if self.direction == -1:
            head += ", clockwise"
        if self.interaction == "resist":
            return f"{head}, resist {self.damping_n_s_m:g} N·s/m"
        if self.interaction == "assist":
            return f"{head}, assist {self.stiffness_n_m:g} N/m (cap {self.force_cap_n:g} N)"
        return f"{head}, no interaction"


PRESETS: dict[str, Exercise] = {
    p.name: p
    for p in (
        Exercise(
            name="paper",
            description="Pozzi et al. 2021: light, gravity-compensated task; orientation changes J by only 1–5 %",
        ),
        Exercise(
            name="resist",
            semi_major_m=0.20,
            semi_minor_m=0.06,
            period_s=2.0,
            interaction="resist",
            damping_n_s_m=30.0,
            description="default: moderate viscous resistance so that orientation matters (≥ 8 % on the default subject)",
        ),
        Exercise(
            name="resist-light",
            semi_major_m=0.15,
            semi_minor_m=0.06,
            period_s=2.0,
            interaction="resist",
            damping_n_s_m=8.0,
            description="light viscous resistance on the paper's ellipse (weaker or fatigable subjects)",
        ),
        Exercise(
            name="resist-strong",
            semi_major_m=0.20,
            semi_minor_m=0.08,
            period_s=1.8,
            interaction="resist",
            damping_n_s_m=25.0,
            description="strong viscous resistance, larger and faster ellipse (strong subjects)",
        ),
        Exercise(
            name="assist",
            semi_major_m=0.15,
            semi_minor_m=0.06,
            period_s=2.5,
            interaction="assist",
            stiffness_n_m=100.0,
            force_cap_n=15.0,
            fade_s=1.0,
            description="spring toward the cursor (capped 15 N) for subjects who cannot track alone",
        ),
    )
}

#: The preset new trials use when none is given (CLI, REST, console, protocols without one).
DEFAULT_EXERCISE = "resist"


def list_exercises() -> list[Exercise]:
    return list(PRESETS.values())


def resolve_exercise(spec: object = None) -> Exercise:
    """An :class:`Exercise` from ``None`` (the default preset), a preset name, an ``Exercise`` or
    a dict: ``{"preset": NAME, **overrides}`` or all fields (missing ones from ``paper``).

    Raises :class:`ExerciseError` naming the field (``exercise`` for an unknown preset).
    """
    if spec is None:
        return PRESETS[DEFAULT_EXERCISE]
    if isinstance(spec, Exercise):
        return spec
    if isinstance(spec, str):
        if spec not in PRESETS:
            raise ExerciseError("exercise", f"unknown preset {spec!r}; available: {', '.join(PRESETS)}")
        return PRESETS[spec]
    if isinstance(spec, dict):
        d = dict(spec)
        preset = d.pop("preset", None)
        base = resolve_exercise(preset) if preset is not None else PRESETS["paper"]
        known = {f.name for f in fields(Exercise)}
        for k in d:
            if k not in known:
                raise ExerciseError(f"exercise.{k}", f"unknown field; accepted: preset, {', '.join(sorted(known - {'description'}))}")
        if not d:
            return base
        name = d.pop("name", None)
        if name is None:
            # an edited preset keeps its name only if nothing changed
            changed = any(getattr(base, k) != v for k, v in d.items())
            name = f"{base.name}+edit" if changed else base.name
        try:
            return replace(base, name=str(name), **d)
        except ExerciseError as exc:
            raise ExerciseError(f"exercise.{exc.field}", str(exc).split(": ", 1)[1]) from None
        except TypeError as exc:  # pragma: no cover - guarded by the known-field check
            raise ExerciseError("exercise", str(exc)) from None
    raise ExerciseError("exercise", f"must be a preset name or an object of fields, got {type(spec).__name__}")
