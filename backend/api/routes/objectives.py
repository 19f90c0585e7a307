"""Objectives (read-only): what a trial's ``objective`` may name, with settings and outputs."""

from __future__ import annotations

from typing import Any

from fastapi import APIRouter

from backend.api.deps import CurrentUser

router = APIRouter(prefix="/objectives", tags=["objectives"])


@router.get("")
def list_objectives(_: CurrentUser) -> dict[str, Any]:
    """The registered objectives (backend.control.objectives): name, formula, settings with their
    bounds and the outputs each declares; and the default."""
    from backend.control.objectives import DEFAULT_OBJECTIVE, get_spec, objective_names

    return {"default": DEFAULT_OBJECTIVE, "objectives": [get_spec(n).describe() for n in objective_names()]}
