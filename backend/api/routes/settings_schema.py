"""The trial and seeker settings (read-only): what the console's forms take their bounds from."""

from __future__ import annotations

from typing import Any

from fastapi import APIRouter

from backend.api.deps import CurrentUser

router = APIRouter(prefix="/settings", tags=["settings"])


@router.get("/schema")
def settings_schema(_: CurrentUser) -> dict[str, Any]:
    """Every trial setting (ESC block, trial fields, probe size, exercise fields) and each seeker's
    settings, with default, bounds (``min``/``max``, ``min_exclusive``/``max_exclusive``), unit and
    description, plus the cross-field rules (:func:`backend.control.settings.schema`)."""
    from backend.control.settings import schema

    return schema()
