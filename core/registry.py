"""A named registry of plug-ins whose built-ins load lazily: seekers, objectives, EMG sources.

Each seam keeps one :class:`Registry`; a built-in module registers itself on import, and the
registry imports the built-in modules the first time it is asked for a name, so importing the
seam's package costs nothing and a plug-in (or a test) may register before or after.
"""

from __future__ import annotations

import importlib
from collections.abc import Callable, Iterator, Sequence
from typing import Generic, Protocol, TypeVar


class _Named(Protocol):
    @property
    def name(self) -> str: ...


T = TypeVar("T", bound=_Named)


class Registry(Generic[T]):
    """Specs by name. ``kind`` names them in messages ("seeker"); ``unknown(message)`` builds the
    exception raised for a name that is not registered (it should name the field)."""

    def __init__(self, kind: str, builtin_modules: Sequence[str],
                 unknown: Callable[[str], Exception]) -> None:
        self.kind = kind
        self.builtin_modules = tuple(builtin_modules)
        self._unknown = unknown
        self._specs: dict[str, T] = {}
        self._loaded = False

    def register(self, spec: T) -> T:
        """Add (or replace) ``spec``; returns it. Names are identifiers (letters, digits, - and _)."""
        name = spec.name
        if not isinstance(name, str) or not name or not name.replace("-", "").replace("_", "").isalnum():
            raise ValueError(f"{self.kind} name must be a non-empty identifier, got {name!r}")
        self._specs[name] = spec
        return spec

    def unregister(self, name: str) -> None:
        """Remove ``name`` (tests that registered a throwaway one); absent names are ignored."""
        self._specs.pop(name, None)

    def load_builtins(self) -> None:
        if not self._loaded:
            self._loaded = True
            for mod in self.builtin_modules:
                importlib.import_module(mod)

    def names(self) -> list[str]:
        """Every registered name, sorted."""
        self.load_builtins()
        return sorted(self._specs)

    def specs(self) -> Iterator[T]:
        """The registered specs in registration order."""
        self.load_builtins()
        return iter(list(self._specs.values()))

    def get(self, name: object) -> T:
        """The spec of ``name``; ``unknown("unknown <kind> 'x'; accepted: a, b")`` if there is none."""
        self.load_builtins()
        if not isinstance(name, str) or name not in self._specs:
            raise self._unknown(f"unknown {self.kind} {name!r}; accepted: {', '.join(self.names())}")
        return self._specs[name]

    def __contains__(self, name: object) -> bool:
        self.load_builtins()
        return name in self._specs
