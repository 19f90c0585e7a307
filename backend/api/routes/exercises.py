"""Exercise presets (read-only): what the console's preset picker shows."""

from __future__ import annotations

from typing import Any

from fastapi import APIRouter

from backend.api.deps import CurrentUser

router = APIRouter(prefix="/exercises", tags=["exercises"])


@router.get("")
def list_exercises(_: CurrentUser) -> dict[str, Any]:
    """The presets (all fields, SI units), the default one and each field's accepted range."""
    from backend.control.exercise import (
        BOUNDS,
        DEFAULT_EXERCISE,
        INTERACTIONS,
        UNITS,
        list_exercises,
    )

    return {
        "default": DEFAULT_EXERCISE,
        "presets": [dict(p.to_dict(), label=p.label()) for p in list_exercises()],
        "bounds": {k: {"min": lo, "max": hi, "unit": UNITS[k]} for k, (lo, hi) in BOUNDS.items()},
        "interactions": list(INTERACTIONS),
    }
