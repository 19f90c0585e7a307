"""Validation of rig-string and rig-file values, shared by the rig parser and the EMG sources.

Every error is a :class:`RigFileError` whose message names the field (``where``) and what is
accepted.
"""

from __future__ import annotations

import math

from core.errors import ConfigurationError

__all__ = ["RigFileError", "as_float", "as_int", "as_text"]


class RigFileError(ConfigurationError, ValueError):
    """A real-rig string or rig file is not valid; the message names the field."""


def as_text(value: object, where: str) -> str:
    """A non-empty string, stripped."""
    if not isinstance(value, str) or not value.strip():
        raise RigFileError(f"{where} must be a non-empty string, got {value!r}")
    return value.strip()


def as_int(value: object, where: str, lo: int, hi: int) -> int:
    """An integer in ``lo..hi`` (an int or its decimal text; not a bool)."""
    problem = RigFileError(f"{where} must be an integer in {lo}..{hi}, got {value!r}")
    if isinstance(value, bool):
        raise problem
    if isinstance(value, int):
        iv = value
    else:
        try:
            iv = int(str(value).strip())
        except ValueError:
            raise problem from None
    if not (lo <= iv <= hi):
        raise problem
    return iv


def as_float(value: object, where: str, lo: float, hi: float) -> float:
    """A finite number in ``[lo, hi]`` (a number or its text; not a bool)."""
    try:
        fv = float(value)  # type: ignore[arg-type]
    except (TypeError, ValueError):
        raise RigFileError(f"{where} must be a number in [{lo}, {hi}], got {value!r}") from None
    if isinstance(value, bool) or not (math.isfinite(fv) and lo <= fv <= hi):
        raise RigFileError(f"{where} must be a number in [{lo}, {hi}], got {value!r}")
    return fv
