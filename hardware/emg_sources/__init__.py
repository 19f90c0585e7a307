"""EMG sources: one module per amplifier, one registry the rig parsers read.

An EMG source is declared by an :class:`EmgSourceSpec`:

* ``name`` — the rig file's ``emg.source`` value and the rig string's *selector key*: in
  ``wam:can=socketcan/can0,trigno=192.168.1.10`` the key ``trigno`` chooses the Trigno and its
  value (the host) is the source's main setting;
* ``string_keys`` — the further rig-string keys the source owns (``slots``, ``command_port``, …);
* ``file_keys`` — the keys of the rig file's ``emg:`` section besides ``source`` and ``rate_hz``;
* ``from_string(value, options)`` / ``from_file(section)`` — validate into the source's settings
  (a frozen dataclass), raising :class:`~hardware.emg_sources.fields.RigFileError` naming the field;
* ``build(settings, ctx)`` — the :class:`~hardware.interfaces.EmgSource` (vendor libraries are
  imported here, only when a rig asks for the source);
* ``describe(settings)`` — what ``rig.info["emg"]`` shows.

Adding a device: write ``hardware/emg_sources/<name>.py`` that ends with ``register(EmgSourceSpec(...))``
and add its module to :data:`BUILTIN_MODULES` (one line). A test or a plug-in may call
:func:`register` directly. The WAM rig (``wam:`` strings and rig files, :mod:`hardware.wam.rigfile`)
and the simulated rig (``sim:<selector>=...``, :mod:`hardware.registry`) both find sources here.
"""

from __future__ import annotations

import importlib
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from typing import Any

from hardware.emg_sources.fields import RigFileError
from hardware.interfaces import EmgSource

__all__ = [
    "BUILTIN_MODULES",
    "EmgBuildContext",
    "EmgSourceSpec",
    "RigFileError",
    "get_source",
    "register",
    "source_names",
    "string_keys",
]

#: Modules that register the built-in sources (one line per device).
BUILTIN_MODULES = (
    "hardware.emg_sources.trigno",
    "hardware.emg_sources.lsl",
    "hardware.emg_sources.replay",
)


@dataclass(frozen=True)
class EmgBuildContext:
    """What every source is built with, beside its own settings."""

    #: The rate the rig expects (Hz): the rig file's ``emg.rate_hz`` / the string's ``emg_rate_hz``.
    rate_hz: float = 2000.0
    #: The rig's clock (a virtual clock in simulation) or None: real devices run on wall time.
    clock: Any = None
    #: Channels, one per muscle in ``MUSCLES`` order.
    n_channels: int = 4


@dataclass(frozen=True)
class EmgSourceSpec:
    """A registered EMG source (see the module docstring)."""

    name: str
    from_string: Callable[[str, Mapping[str, str]], Any]
    from_file: Callable[[Mapping[str, Any]], Any]
    build: Callable[[Any, EmgBuildContext], EmgSource]
    string_keys: tuple[str, ...] = ()
    file_keys: tuple[str, ...] = ()
    #: What the selector's value is, for error messages: "Delsys Trigno host".
    selector_help: str = ""
    #: The rig-file key holding the selector's value (its error-message name): "host".
    file_selector: str = ""
    describe: Callable[[Any], dict[str, Any]] = lambda settings: {}
    description: str = ""


_REGISTRY: dict[str, EmgSourceSpec] = {}
_loaded = False

#: Keys of the ``wam:`` string that belong to the rig, not to an EMG source.
RIG_STRING_KEYS = ("can", "bitrate", "emg_rate_hz", "tool_offset_m")


def register(spec: EmgSourceSpec) -> EmgSourceSpec:
    """Add (or replace) a source; returns ``spec``. Its keys must not collide with another
    source's or with the rig's own."""
    if not spec.name or not spec.name.replace("_", "").isalnum() or spec.name != spec.name.lower():
        raise ValueError(f"EMG source name must be a lower-case identifier, got {spec.name!r}")
    _load_builtins()
    taken = set(RIG_STRING_KEYS) | {"source", "rate_hz", "subject", "seed", "robot_rate_hz"}
    for other in _REGISTRY.values():
        if other.name != spec.name:
            taken |= {other.name, *other.string_keys}
    clash = sorted(taken & {spec.name, *spec.string_keys})
    if clash:
        raise ValueError(f"EMG source {spec.name!r}: rig-string key(s) {clash} are already taken")
    _REGISTRY[spec.name] = spec
    return spec


def unregister(name: str) -> None:
    """Remove a source (tests that registered a throwaway one)."""
    _REGISTRY.pop(name, None)


def _load_builtins() -> None:
    global _loaded
    if not _loaded:
        _loaded = True
        for mod in BUILTIN_MODULES:
            importlib.import_module(mod)


def source_names() -> list[str]:
    """Registered sources: the built-ins in :data:`BUILTIN_MODULES` order (whichever module was
    imported first), then the others in registration order."""
    _load_builtins()
    rank = {m: i for i, m in enumerate(BUILTIN_MODULES)}
    order = {name: i for i, name in enumerate(_REGISTRY)}
    return sorted(_REGISTRY, key=lambda n: (rank.get(_REGISTRY[n].build.__module__, len(rank)), order[n]))


def sources() -> list[EmgSourceSpec]:
    _load_builtins()
    return list(_REGISTRY.values())


def get_source(name: object) -> EmgSourceSpec:
    _load_builtins()
    if not isinstance(name, str) or name not in _REGISTRY:
        raise RigFileError(f"unknown EMG source {name!r}; accepted: {', '.join(_REGISTRY)}")
    return _REGISTRY[name]


def string_keys() -> tuple[str, ...]:
    """Every source's selector and keys, in registration order."""
    return tuple(k for s in sources() for k in (s.name, *s.string_keys))


def _either(words: list[str]) -> str:
    return words[0] if len(words) == 1 else ", ".join(words[:-1]) + " or " + words[-1]


def from_string_options(opts: Mapping[str, str]) -> tuple[EmgSourceSpec, Any]:
    """The source chosen by rig-string options (exactly one selector key) and its settings.
    ``opts`` holds the string's source keys only (others are the caller's)."""
    specs = sources()
    chosen = [s for s in specs if s.name in opts]
    if len(chosen) != 1:
        raise RigFileError(
            "give exactly one EMG source: "
            + _either([f"{s.name} ({s.selector_help or s.description})" for s in specs])
        )
    spec = chosen[0]
    foreign = [k for s in specs if s is not spec for k in s.string_keys if k in opts]
    if foreign:
        owners = [s.name for s in specs if s is not spec and any(k in opts for k in s.string_keys)]
        raise RigFileError(f"{' / '.join(foreign)} belong to {_either([o + '=' for o in owners])}, not {spec.name}=")
    own = {k: opts[k] for k in spec.string_keys if k in opts}
    return spec, spec.from_string(opts[spec.name], own)


def from_file_section(section: Mapping[str, Any]) -> tuple[EmgSourceSpec, Any]:
    """The source named by a rig file's ``emg:`` section and its settings."""
    specs = sources()
    kind = section.get("source")
    match = [s for s in specs if s.name == kind]
    if not match:
        raise RigFileError(
            f"rig file: emg.source must be {_either([repr(s.name) for s in specs])}, got {kind!r}"
        )
    spec = match[0]
    allowed = ("source", *spec.file_keys, "rate_hz")
    unknown = sorted(set(section) - set(allowed))
    if unknown:
        raise RigFileError(f"rig file: unknown key(s) {unknown} in emg; accepted: {list(allowed)}")
    return spec, spec.from_file({k: v for k, v in section.items() if k not in ("source", "rate_hz")})


def build_source(spec: EmgSourceSpec, settings: Any, ctx: EmgBuildContext) -> EmgSource:
    """Build the device; a source with the wrong channel count is refused."""
    src = spec.build(settings, ctx)
    n = getattr(src, "n_channels", None)
    if isinstance(n, int) and n != ctx.n_channels:
        raise RigFileError(f"EMG source {spec.name!r} gives {n} channels; the rig needs {ctx.n_channels}")
    return src
