"""Rig strings → rigs, through a lazy registry (vendor libraries load only when asked for).

Accepted forms:

* ``sim`` or ``sim:subject=NAME,seed=N[,emg_rate_hz=F][,robot_rate_hz=F][,tool_offset_m=F]`` —
  the simulated rig (:func:`hardware.sim.rig.make_sim_rig`); NAME is a built-in subject or a
  YAML path. Any registered EMG source's keys (:mod:`hardware.emg_sources`), e.g.
  ``sim:lsl=MyAmplifierEMG``, put that source in place of the simulated subject's EMG (the
  simulated arm and subject still move; the tick reads the device): a bench test of an
  amplifier through the whole loop, and how tests run a throwaway source.
* ``wam-sim`` or ``wam-sim:subject=NAME,seed=N`` — the real WAM driver talking to a simulated
  puck network (``hardware.wam.puck_sim.make_wam_sim_rig(subject, seed, clock)``).
* ``wam:can=socketcan/can0,trigno=HOST`` or a rig file ``PATH.yaml`` / ``PATH.yml`` — real
  hardware (``hardware.wam.rigfile.make_real_rig(spec)``); real devices run on wall time, so a
  ``clock`` argument is ignored for them and keyword overrides are refused.

* ``KIND`` or ``KIND:key=value,...`` for a kind added with :func:`register` (a
  :class:`RigKind`: a new robot is one module with its factory and one registration line).

Keyword ``overrides`` passed to :func:`make_rig` win over options in the string.
:func:`rig_joint_count` tells a rig string's joint count without building the rig (the server
sizes the telemetry ring with it before the RT process builds the rig).
"""

from __future__ import annotations

import importlib
import inspect
from collections.abc import Callable, Iterable, Mapping
from dataclasses import dataclass, field
from typing import Any

from core.errors import InputError
from hardware.interfaces import Rig

__all__ = ["RigKind", "RigSpecError", "available_rigs", "make_rig", "parse_rig_spec", "register",
           "rig_joint_count", "unregister"]


class RigSpecError(InputError, ValueError):
    """The rig string is not one of the accepted forms."""


_FORMS: dict[str, str] = {
    "sim": "simulated WAM and subject (default subject, seed 0)",
    "sim:subject=NAME,seed=N": "simulated rig with a subject profile (built-in name or YAML path) and seed",
    "wam-sim": "the WAM CAN driver against a simulated puck network (optionally :subject=NAME,seed=N)",
    "wam:can=socketcan/can0,trigno=HOST": "real Barrett WAM over CAN and a Delsys Trigno",
    "PATH.yaml": "a rig file describing real hardware",
}

# kind -> (module, factory); imported on first use only.
_FACTORIES: dict[str, tuple[str, str]] = {
    "sim": ("hardware.sim.rig", "make_sim_rig"),
    "wam-sim": ("hardware.wam.puck_sim", "make_wam_sim_rig"),
    "real": ("hardware.wam.rigfile", "make_real_rig"),
}

_SIM_OPTION_TYPES: dict[str, type] = {
    "subject": str,
    "seed": int,
    "emg_rate_hz": float,
    "robot_rate_hz": float,
    "tool_offset_m": float,
}
_WAM_SIM_OPTIONS = ("subject", "seed")


#: joint count of the built-in kinds (the 4-DOF WAM, simulated or real)
_BUILTIN_JOINTS = 4


@dataclass(frozen=True)
class RigKind:
    """A rig kind added by registration: ``name`` (the rig string's head), ``factory(clock=...,
    **options) -> Rig`` (a callable, or ``"module:function"`` imported on first use, so the
    vendor library loads only when asked for), the robot's ``n_joints`` (known before the rig is
    built), the string options it takes (key -> type, converted from the string) and a one-line
    description."""

    name: str
    factory: Callable[..., Rig] | str
    n_joints: int
    options: Mapping[str, type] = field(default_factory=dict)
    help: str = ""

    def __post_init__(self) -> None:
        if not self.name or ":" in self.name or self.name.lower() != self.name:
            raise ValueError(f"rig kind name must be a non-empty lower-case word without ':', got {self.name!r}")
        if isinstance(self.n_joints, bool) or not isinstance(self.n_joints, int) or self.n_joints < 1:
            raise ValueError(f"rig kind {self.name!r}: n_joints must be an integer >= 1, got {self.n_joints!r}")


_KINDS: dict[str, RigKind] = {}

#: Robots shipped with MyoSeek beyond the WAM: one line each, ``RigKind(NAME, "module:factory",
#: n_joints=N)``. Registered at import, so the server (which sizes the telemetry ring) and the RT
#: process (which builds the rig) both know them; :func:`register` adds one at run time (tests).
BUILTIN_KINDS: tuple[RigKind, ...] = ()


def register(kind: RigKind) -> None:
    """Add a rig kind (a new robot); its name must not be a built-in or registered one."""
    if kind.name in ("sim", "wam-sim", "wam", "real") or kind.name in _KINDS:
        raise ValueError(f"rig kind {kind.name!r} is already defined")
    _KINDS[kind.name] = kind


def unregister(name: str) -> None:
    """Remove a registered rig kind (tests)."""
    _KINDS.pop(name, None)


def runtime_kinds() -> tuple[RigKind, ...]:
    """The kinds registered at run time (:func:`register` beyond :data:`BUILTIN_KINDS`): what a
    process this one spawns must register again (the RT process, ``backend.rt.process``), since a
    spawned interpreter starts with the built-ins only."""
    builtin = {k.name for k in BUILTIN_KINDS}
    return tuple(k for name, k in _KINDS.items() if name not in builtin)


def adopt(kinds: Iterable[RigKind]) -> None:
    """Register ``kinds`` that another process registered (:func:`runtime_kinds`); a name this
    process already knows keeps its own kind."""
    for k in kinds:
        if not isinstance(k, RigKind):
            raise TypeError(f"adopt() takes RigKind values, got {k!r}")
        _KINDS.setdefault(k.name, k)


for _kind in BUILTIN_KINDS:
    register(_kind)


def _kind_factory(kind: RigKind) -> Callable[..., Rig]:
    if callable(kind.factory):
        return kind.factory
    module, sep, attr = kind.factory.partition(":")
    if not sep:
        raise RigSpecError(f"rig kind {kind.name!r}: factory {kind.factory!r} must be 'module:function'")
    try:
        mod = importlib.import_module(module)
    except ModuleNotFoundError as exc:
        raise RigSpecError(f"rig kind {kind.name!r} needs {module}, which is not installed in this build") from exc
    return getattr(mod, attr)


def available_rigs() -> dict[str, str]:
    """Accepted rig-string forms → what they give."""
    out = dict(_FORMS)
    for k in _KINDS.values():
        out[k.name] = k.help or f"registered rig kind ({k.n_joints} joints)"
    return out


def rig_joint_count(spec: str) -> int:
    """The joint count of the robot ``spec`` names, without building the rig."""
    kind, _ = parse_rig_spec(spec)
    reg = _KINDS.get(kind)
    return reg.n_joints if reg is not None else _BUILTIN_JOINTS


def _accepted() -> str:
    return ", ".join(repr(f) for f in _FORMS)


def parse_rig_spec(spec: str) -> tuple[str, dict[str, Any]]:
    """``spec`` → ``(kind, options)`` with kind ``sim``, ``wam-sim`` or ``real``.
    Raises :class:`RigSpecError` naming the accepted forms."""
    if not isinstance(spec, str) or not spec.strip():
        raise RigSpecError(f"rig must be a non-empty string; accepted: {_accepted()}")
    spec = spec.strip()
    low = spec.lower()
    if low.endswith((".yaml", ".yml")) or low.startswith("wam:"):
        return "real", {"spec": spec}
    head, sep, tail = spec.partition(":")
    kind = head.strip().lower()
    if kind in _KINDS:
        return kind, _registered_options(_KINDS[kind], spec, tail if sep else "")
    if kind not in ("sim", "wam-sim"):
        raise RigSpecError(f"unknown rig {spec!r}; accepted: {_accepted()}")
    options: dict[str, Any] = {}
    emg_opts: dict[str, str] = {}
    if sep and tail.strip():
        allowed = _SIM_OPTION_TYPES if kind == "sim" else {k: _SIM_OPTION_TYPES[k] for k in _WAM_SIM_OPTIONS}
        emg_keys = _emg_string_keys() if kind == "sim" else ()
        for item in tail.split(","):
            key, eq, value = item.partition("=")
            key, value = key.strip(), value.strip()
            if not eq or not key or not value:
                raise RigSpecError(
                    f"rig option {item!r} in {spec!r} must be KEY=VALUE; keys: {sorted(allowed)}"
                )
            if key in emg_keys:
                emg_opts[key] = value
                continue
            if key not in allowed:
                raise RigSpecError(
                    f"unknown option {key!r} for rig {kind!r}; accepted keys: {sorted(allowed)}"
                    + (" or an EMG source's keys " + str(list(emg_keys)) if emg_keys else "")
                )
            typ = allowed[key]
            try:
                options[key] = typ(value)
            except ValueError:
                raise RigSpecError(
                    f"rig option {key}={value!r} must be {typ.__name__}"
                ) from None
    if emg_opts:
        from hardware import emg_sources

        try:
            options["emg"] = emg_sources.from_string_options(emg_opts)
        except ValueError as exc:
            raise RigSpecError(f"rig {spec!r}: {exc}") from exc
    return kind, options


def _registered_options(kind: RigKind, spec: str, tail: str) -> dict[str, Any]:
    options: dict[str, Any] = {}
    for item in tail.split(",") if tail.strip() else ():
        key, eq, value = item.partition("=")
        key, value = key.strip(), value.strip()
        if not eq or not key or not value:
            raise RigSpecError(f"rig option {item!r} in {spec!r} must be KEY=VALUE; keys: {sorted(kind.options)}")
        if key not in kind.options:
            raise RigSpecError(f"unknown option {key!r} for rig {kind.name!r}; accepted keys: {sorted(kind.options)}")
        typ = kind.options[key]
        try:
            options[key] = typ(value)
        except ValueError:
            raise RigSpecError(f"rig option {key}={value!r} must be {typ.__name__}") from None
    return options


def _emg_string_keys() -> tuple[str, ...]:
    from hardware import emg_sources

    return emg_sources.string_keys()


def _factory(kind: str) -> Any:
    module, attr = _FACTORIES[kind]
    try:
        mod = importlib.import_module(module)
    except ModuleNotFoundError as exc:
        if exc.name is not None and module.startswith(exc.name):
            raise RigSpecError(
                f"rig kind {kind!r} needs {module}, which is not installed in this build"
            ) from exc
        raise
    return getattr(mod, attr)


def make_rig(spec: str, clock: Any = None, **overrides: Any) -> Rig:
    """Build the rig named by ``spec`` (see the module docstring)."""
    kind, options = parse_rig_spec(spec)
    reg = _KINDS.get(kind)
    if reg is not None:
        options.update(overrides)
        built: Rig = _kind_factory(reg)(clock=clock, **options)
        if built.robot.n_joints != reg.n_joints:
            raise RigSpecError(f"rig kind {kind!r} is registered with {reg.n_joints} joints but its robot "
                               f"{type(built.robot).__name__} has n_joints = {built.robot.n_joints}")
        return built
    if kind == "sim":
        factory = _factory("sim")
        accepted = set(inspect.signature(factory).parameters) - {"clock"}
        unknown = set(overrides) - accepted
        if unknown:
            raise RigSpecError(
                f"unknown override(s) {sorted(unknown)} for rig 'sim'; accepted: {sorted(accepted)}"
            )
        emg = options.pop("emg", None)
        options.update(overrides)
        if emg is not None and "emg_source" not in overrides:
            from hardware import emg_sources

            source_spec, settings = emg
            ctx = emg_sources.EmgBuildContext(rate_hz=float(options.get("emg_rate_hz", 2000.0)), clock=clock)
            try:
                options["emg_source"] = emg_sources.build_source(source_spec, settings, ctx)
            except ValueError as exc:
                raise RigSpecError(f"rig {spec!r}: {exc}") from exc
        rig: Rig = factory(clock=clock, **options)
        return rig
    if kind == "wam-sim":
        unknown = set(overrides) - set(_WAM_SIM_OPTIONS)
        if unknown:
            raise RigSpecError(
                f"unknown override(s) {sorted(unknown)} for rig 'wam-sim'; accepted: {list(_WAM_SIM_OPTIONS)}"
            )
        options.update(overrides)
        factory = _factory("wam-sim")
        rig = factory(options.get("subject", "default"), int(options.get("seed", 0)), clock)
        return rig
    if overrides:
        raise RigSpecError(
            f"a real rig ({spec!r}) takes no keyword overrides, got {sorted(overrides)}; "
            "put settings in the rig string or file"
        )
    factory = _factory("real")
    rig = factory(options["spec"])
    return rig
