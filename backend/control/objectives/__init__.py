"""Pluggable objectives: what the seeker maximises, chosen by a trial's ``objective`` field.

An objective turns the activations of one EMG sample (4 muscles, :data:`MUSCLES` order; volts or
fractions of MVC by the trial's ``objective_units``) into ``(J, J_f)``: the objective of this
sample and its output-filtered value, the pair the seekers take (:mod:`backend.control.seekers`).
The tick calls ``step(act)`` once per EMG sample with ``act`` a list of 4 floats; it must be O(1)
and allocation-free (no logging, no I/O), like :class:`backend.control.objective.Objective`.

Each objective is one module that ends with ``register(ObjectiveSpec(...))``, and the module is
listed in :data:`BUILTIN_MODULES` (one line). A spec declares

* ``params`` — its settings (:class:`ObjectiveParam`: name, default, bounds, unit), validated with
  errors naming the field ``objective_params.<name>`` (override ``validate`` for non-numeric ones);
* ``outputs`` — the values it produces (:class:`ObjectiveOutput`: name, unit, meaning). The first
  two are always ``J`` and ``J_f``; more (e.g. a penalty term) follow. A unit may contain
  ``{act}``, the activation unit ("V" or "MVC"). :meth:`ObjectiveSpec.declared_outputs` fills it in.
  The telemetry layout is meant to derive from this declaration (see docs/extending.md);
* ``build(ctx, params)`` — the running objective for one trial (:class:`TrialObjective`).

Tests may register a throwaway objective in one line: ``register(ObjectiveSpec("ch0", build=...))``.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any, Protocol, runtime_checkable

from core.errors import InputError
from core.registry import Registry

__all__ = [
    "BUILTIN_MODULES",
    "DEFAULT_OBJECTIVE",
    "J_OUTPUTS",
    "ObjectiveContext",
    "ObjectiveOutput",
    "ObjectiveParam",
    "ObjectiveParamError",
    "ObjectiveSpec",
    "TrialObjective",
    "build_objective",
    "get_spec",
    "objective_names",
    "register",
    "validate_params",
]

#: The objective new trials use when none is named: the paper's J.
DEFAULT_OBJECTIVE = "weighted"
#: Modules that register the built-in objectives (one line per objective).
BUILTIN_MODULES = (
    "backend.control.objectives.weighted",
    "backend.control.objectives.cocontraction",
)


class ObjectiveParamError(InputError, ValueError):
    """An objective name or setting is invalid; ``field`` names it (``objective_params.lam``)."""

    def __init__(self, field_name: str, message: str) -> None:
        super().__init__(f"{field_name}: {message}")
        self.field = field_name


@runtime_checkable
class TrialObjective(Protocol):
    """What the tick needs from a running objective."""

    def step(self, m: Sequence[float]) -> tuple[float, float]:
        """Activations of one sample (4 floats) -> ``(J, J_f)``; NaN for a non-finite sample
        (the state is then unchanged)."""
        ...

    @property
    def window_full(self) -> bool:
        """True once the objective's window holds one whole revolution."""
        ...

    def set_weights(self, w: object) -> None:
        """New muscle weights (validated 4 numbers), in force from the next sample."""
        ...


@dataclass(frozen=True)
class ObjectiveContext:
    """What every objective is built from, beside its own settings."""

    weights: tuple[float, ...]
    fs_hz: float
    t_rev_s: float
    #: The tick's low-pass on J before the seeker (Hz); None: no filter (J_f = J).
    output_cutoff_hz: float | None = 1.0
    #: "volts" or "mvc" (the trial's ``objective_units``): the unit of the activations.
    units: str = "volts"


@dataclass(frozen=True)
class ObjectiveParam:
    """A numeric setting with its bounds (inclusive) and unit."""

    name: str
    default: float
    lo: float
    hi: float
    unit: str = ""
    description: str = ""


@dataclass(frozen=True)
class ObjectiveOutput:
    """A value the objective produces each sample."""

    name: str
    unit: str
    description: str = ""


#: The two outputs every objective has (the seekers read them).
J_OUTPUTS = (
    ObjectiveOutput("J", "{act}", "the objective of this sample (mean over one revolution)"),
    ObjectiveOutput("J_f", "{act}", "J after the output low-pass, what a filtered seeker takes"),
)


def _act_unit(units: str) -> str:
    return "MVC" if units == "mvc" else "V"


@dataclass(frozen=True)
class ObjectiveSpec:
    """A registered objective (see the module docstring)."""

    name: str
    build: Callable[[ObjectiveContext, dict[str, Any]], TrialObjective]
    params: tuple[ObjectiveParam, ...] = ()
    outputs: tuple[ObjectiveOutput, ...] = J_OUTPUTS
    description: str = ""
    #: ``validate(params) -> params`` with defaults filled in; default: :func:`validate_numbers`
    #: against ``params``. Raises :class:`ObjectiveParamError`.
    validate: Callable[[ObjectiveSpec, Mapping[str, Any]], dict[str, Any]] | None = None
    formula: str = ""
    extra: Mapping[str, Any] = field(default_factory=dict)

    def declared_outputs(self, units: str = "volts") -> list[dict[str, str]]:
        """``[{"name", "unit", "description"}]`` with the activation unit filled in."""
        act = _act_unit(units)
        return [{"name": o.name, "unit": o.unit.replace("{act}", act), "description": o.description}
                for o in self.outputs]

    def describe(self) -> dict[str, Any]:
        """Name, description, formula, settings with bounds and outputs, for listings and the API."""
        return {
            "name": self.name,
            "description": self.description,
            "formula": self.formula,
            "params": [{"name": p.name, "default": p.default, "min": p.lo, "max": p.hi, "unit": p.unit,
                        "description": p.description} for p in self.params],
            "outputs": self.declared_outputs(),
        }


def validate_numbers(spec: ObjectiveSpec, params: Mapping[str, Any]) -> dict[str, Any]:
    """Each of ``spec.params`` as a float in its bounds (default when absent); unknown keys refused."""
    known = {p.name: p for p in spec.params}
    unknown = sorted(set(params) - set(known))
    if unknown:
        accepted = ", ".join(known) if known else "none (this objective takes no settings)"
        raise ObjectiveParamError(f"objective_params.{unknown[0]}", f"unknown setting; accepted: {accepted}")
    out: dict[str, Any] = {}
    for p in spec.params:
        v = params.get(p.name, p.default)
        accepted = f"accepted: a number in [{p.lo:g}, {p.hi:g}] {p.unit}".rstrip()
        if isinstance(v, bool):
            raise ObjectiveParamError(f"objective_params.{p.name}", f"{v!r} is not a number; {accepted}")
        try:
            x = float(v)
        except (TypeError, ValueError):
            raise ObjectiveParamError(f"objective_params.{p.name}", f"{v!r} is not a number; {accepted}") from None
        if not (math.isfinite(x) and p.lo <= x <= p.hi):
            raise ObjectiveParamError(f"objective_params.{p.name}", f"{v!r} out of range; {accepted}")
        out[p.name] = x
    return out


_REGISTRY: Registry[ObjectiveSpec] = Registry(
    "objective", BUILTIN_MODULES, unknown=lambda message: ObjectiveParamError("objective", message))


def register(spec: ObjectiveSpec) -> ObjectiveSpec:
    """Add (or replace) an objective; returns ``spec``. Its outputs start with J, J_f."""
    names = [o.name for o in spec.outputs]
    if names[:2] != ["J", "J_f"] or len(set(names)) != len(names):
        raise ValueError(f"objective {spec.name!r}: outputs must start with J, J_f and be unique, got {names}")
    return _REGISTRY.register(spec)


def unregister(name: str) -> None:
    """Remove an objective (tests that registered a throwaway one)."""
    _REGISTRY.unregister(name)


def objective_names() -> list[str]:
    """Names of all registered objectives, sorted."""
    return _REGISTRY.names()


def get_spec(name: object) -> ObjectiveSpec:
    """The spec of ``name``; :class:`ObjectiveParamError` (field ``objective``) if unknown."""
    return _REGISTRY.get(name)


def validate_params(name: object, params: Mapping[str, Any] | None) -> dict[str, Any]:
    """Validated settings of objective ``name`` (defaults filled in)."""
    spec = get_spec(name)
    if params is not None and not isinstance(params, Mapping):
        raise ObjectiveParamError("objective_params", f"must be a mapping of settings, got {params!r}")
    check = spec.validate or validate_numbers
    return check(spec, dict(params or {}))


def build_objective(name: str, ctx: ObjectiveContext, params: Mapping[str, Any] | None = None) -> TrialObjective:
    """Build objective ``name`` for one trial."""
    spec = get_spec(name)
    return spec.build(ctx, validate_params(name, params))
