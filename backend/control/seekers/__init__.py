"""Pluggable orientation seekers: one protocol, a registry chosen by a trial's ``seeker`` field.

A seeker is called once per EMG sample by the tick (:mod:`backend.rt.tick`), in the slot the
classic ESC had: ``step(j, theta_applied_rad)`` takes the objective of this sample (the output-
filtered ``J_f`` when the seeker's ``uses_filtered_j`` is True, otherwise the unfiltered revolution
mean ``J``; NaN when the sample is missing or invalid: hold) and the orientation that was shown to
the subject while the sample was produced (after the tick's rate limiter), and returns the
orientation to command next (rad, on (-pi/2, pi/2]; the tick rate-limits it).

Adding a method: write a module that defines a class satisfying :class:`Seeker` and a
:class:`SeekerSpec`, then add its module name to :data:`BUILTIN_MODULES` (or call
:func:`register` from anywhere, e.g. a test: ``register(SeekerSpec("inert", build=...))``).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any, ClassVar, Protocol, runtime_checkable

from core.errors import InputError
from core.registry import Registry

__all__ = [
    "BUILTIN_MODULES",
    "DEFAULT_SEEKER",
    "Seeker",
    "SeekerContext",
    "SeekerParamError",
    "SeekerSpec",
    "build_seeker",
    "get_spec",
    "register",
    "seeker_names",
    "step_block",
    "step_loop",
    "validate_params",
]

#: The seeker new trials use when none is named.
DEFAULT_SEEKER = "model"
#: Modules that register the built-in seekers (one line per method).
BUILTIN_MODULES = (
    "backend.control.seekers.classic",
    "backend.control.seekers.model",
)


class SeekerParamError(InputError, ValueError):
    """A seeker name or setting is invalid; ``field`` names it (e.g. ``seeker_params.horizon_revs``)."""

    def __init__(self, field_name: str, message: str) -> None:
        super().__init__(f"{field_name}: {message}")
        self.field = field_name


@runtime_checkable
class Seeker(Protocol):
    """What the tick needs from a seeker (angles in rad, times in s)."""

    uses_filtered_j: ClassVar[bool]

    def step(self, j: float, theta_applied_rad: float) -> float:
        """One EMG sample: objective ``j`` (NaN = hold) under ``theta_applied_rad``; returns the
        orientation to command."""
        ...

    @property
    def theta_hat(self) -> float:
        """The current estimate of the best orientation (what the paper's criterion watches)."""
        ...

    @property
    def holding(self) -> bool:
        """True while adaptation is frozen by a non-finite J."""
        ...

    def estimate(self) -> dict[str, Any] | None:
        """The method's own estimate for the console (optimum, band, landscape) or None."""
        ...


def step_block(seeker: Seeker, j: Sequence[float] | Any, theta_applied_rad: float | Sequence[float] | Any) -> Any:
    """``seeker.step`` once per value of ``j`` (a block of samples, in order); returns the
    orientations it returned, a float64 array ``(n,)``.

    ``theta_applied_rad`` is either one number, the orientation shown while the block's first
    sample was produced, after which each sample's applied orientation is the seeker's previous
    output (a display that follows the seeker at once: no rate limiter in between), or one value
    per sample. A seeker may define its own ``step_block(j, theta_applied_rad)`` with the same
    meaning (the built-in ones run it compiled, bit-identical to the loop); otherwise
    :func:`step_loop` runs it.
    """
    own = getattr(seeker, "step_block", None)
    if own is not None:
        return own(j, theta_applied_rad)
    return step_loop(seeker, j, theta_applied_rad)


def step_loop(seeker: Seeker, j: Sequence[float] | Any, theta_applied_rad: float | Sequence[float] | Any) -> Any:
    """:func:`step_block` as a loop over ``seeker.step`` (any seeker; the reference of the
    compiled block calls)."""
    import numpy as np

    jv = np.asarray(j, dtype=np.float64)
    if jv.ndim != 1:
        raise SeekerParamError("j", f"must be a 1-D block of samples, got shape {jv.shape}")
    out = np.empty(jv.shape[0])
    if np.ndim(theta_applied_rad) == 0:
        th = float(theta_applied_rad)
        for i, v in enumerate(jv.tolist()):
            th = out[i] = seeker.step(v, th)
        return out
    applied = np.asarray(theta_applied_rad, dtype=np.float64)
    if applied.shape != jv.shape:
        raise SeekerParamError("theta_applied_rad",
                               f"needs one value per sample ({jv.shape[0]}), got shape {applied.shape}")
    for i, (v, th) in enumerate(zip(jv.tolist(), applied.tolist(), strict=True)):
        out[i] = seeker.step(v, th)
    return out


@dataclass(frozen=True)
class SeekerContext:
    """What every seeker is built from, beside its own settings."""

    dt_s: float
    theta0_rad: float
    t_rev_s: float
    #: The classic ESC's parameters (the trial's ``esc`` block), for seekers that use them.
    esc: Mapping[str, float] = field(default_factory=dict)
    #: The result of a landscape probe run before this trial (``optimum_deg``, ``ci_deg``,
    #: ``curvature_per_rad2``, ``suggested_k``, ``J``...), or None.
    probe: Mapping[str, Any] | None = None


def _no_params(params: Mapping[str, Any]) -> dict[str, Any]:
    if params:
        name = sorted(params)[0]
        raise SeekerParamError(f"seeker_params.{name}", "unknown setting; this seeker takes none")
    return {}


@dataclass(frozen=True)
class SeekerSpec:
    """A registered method: its name, how to validate its settings and how to build it."""

    name: str
    build: Callable[[SeekerContext, dict[str, Any]], Seeker]
    #: ``validate(params) -> params`` with defaults filled in; raises :class:`SeekerParamError`.
    validate: Callable[[Mapping[str, Any]], dict[str, Any]] = _no_params
    description: str = ""
    #: Time (s) after the seeker starts before the paper's criterion may watch θ̂, from the
    #: trial's ``esc`` block and the seeker's settings (the classic: one low-pass time constant 1/ω_l).
    arm_delay_s: Callable[[Mapping[str, float], Mapping[str, Any]], float] = lambda esc, params: 0.0
    #: The settings ``validate`` accepts, as :class:`backend.control.settings.Setting` declarations
    #: (default, bounds, unit, description): what the settings schema serves to the console.
    settings: tuple[Any, ...] = ()


_REGISTRY: Registry[SeekerSpec] = Registry(
    "seeker", BUILTIN_MODULES, unknown=lambda message: SeekerParamError("seeker", message))


def register(spec: SeekerSpec) -> SeekerSpec:
    """Add (or replace) a method in the registry; returns ``spec``."""
    return _REGISTRY.register(spec)


def unregister(name: str) -> None:
    """Remove a method (tests that registered a throwaway one)."""
    _REGISTRY.unregister(name)


def seeker_names() -> list[str]:
    """Names of all registered seekers, sorted."""
    return _REGISTRY.names()


def get_spec(name: object) -> SeekerSpec:
    """The spec of ``name``; :class:`SeekerParamError` (field ``seeker``) if unknown."""
    return _REGISTRY.get(name)


def validate_params(name: object, params: Mapping[str, Any] | None) -> dict[str, Any]:
    """Validated settings of seeker ``name`` (defaults filled in)."""
    spec = get_spec(name)
    if params is not None and not isinstance(params, Mapping):
        raise SeekerParamError("seeker_params", f"must be a mapping of settings, got {params!r}")
    return spec.validate(dict(params or {}))


def build_seeker(name: str, ctx: SeekerContext, params: Mapping[str, Any] | None = None) -> Seeker:
    """Build seeker ``name`` for one trial."""
    spec = get_spec(name)
    return spec.build(ctx, validate_params(name, params))


# ---------------------------------------------------------------- helpers for settings validation
def number_in(params: Mapping[str, Any], name: str, default: float, lo: float, hi: float,
              unit: str) -> float:
    """``params[name]`` (or ``default``) as a float in [lo, hi]; the error names the field."""
    v = params.get(name, default)
    accepted = f"accepted: a number in [{lo:g}, {hi:g}] {unit}".rstrip()
    if isinstance(v, bool):
        raise SeekerParamError(f"seeker_params.{name}", f"{v!r} is not a number; {accepted}")
    try:
        x = float(v)
    except (TypeError, ValueError):
        raise SeekerParamError(f"seeker_params.{name}", f"{v!r} is not a number; {accepted}") from None
    if not (math.isfinite(x) and lo <= x <= hi):
        raise SeekerParamError(f"seeker_params.{name}", f"{v!r} out of range; {accepted}")
    return x


def check_known(params: Mapping[str, Any], known: Mapping[str, Any]) -> None:
    unknown = sorted(set(params) - set(known))
    if unknown:
        raise SeekerParamError(f"seeker_params.{unknown[0]}",
                               f"unknown setting; accepted: {', '.join(sorted(known))}")
