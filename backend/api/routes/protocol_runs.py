"""Protocol runs (study automation): start, follow, pause, resume, abort; the built-in protocols.

The run manager is :class:`backend.api.run_manager.ProtocolRunManager` (``app.state.protocol_runs``,
started and stopped by the app's lifespan); its errors become HTTP answers in
:mod:`backend.api.errors` (an :class:`~backend.api.run_manager.InvalidInput` is a 422 naming the
field path under the body).
Starting and controlling runs needs the therapist or admin role; observers read.
"""

from __future__ import annotations

from typing import Annotated, Any, Literal

from fastapi import APIRouter, Depends, Query, Request, status

from backend.api.deps import ClientIp, Controller, CurrentUser
from backend.api.live import NotFound, Unavailable
from backend.api.protocol_schemas import (
    ProtocolRunCreate,
    ProtocolRunPublic,
    ProtocolRunSummary,
    ProtocolValidate,
)
from backend.api.run_manager import ProtocolRunManager
from backend.api.schemas import Page
from backend.protocols.engine import plan_steps
from backend.protocols.schema import PROTOCOL_DIR, ProtocolError, list_protocols, load_protocol

router = APIRouter(tags=["protocol runs"])

RunStatus = Literal["running", "paused", "completed", "aborted", "interrupted"]


def get_manager(request: Request) -> ProtocolRunManager:
    mgr = getattr(request.app.state, "protocol_runs", None)
    if mgr is None:
        raise Unavailable("protocol runs are not available (the server is starting or stopping)")
    assert isinstance(mgr, ProtocolRunManager)
    return mgr


Manager = Annotated[ProtocolRunManager, Depends(get_manager)]


@router.post("/protocol-runs", response_model=ProtocolRunPublic, status_code=status.HTTP_201_CREATED)
def start_run(body: ProtocolRunCreate, mgr: Manager, who: Controller, ip: ClientIp) -> ProtocolRunPublic:
    """Start a protocol for a subject (a session is created) or a session: ``{"protocol":
    "paper-2021"}`` (a file of ``protocols/``) or ``{"protocol_yaml": "..."}`` (validated like
    ``myoseek protocol``; 422 names the field path). Rig time runs at the server's time scale.
    409 while another run or a trial is active or the e-stop is latched."""
    return mgr.create_run(who, body, ip)


@router.post("/protocols/validate", response_model=dict[str, Any])
def validate_protocol(body: ProtocolValidate, mgr: Manager, _: Controller) -> dict[str, Any]:
    """Check an uploaded protocol exactly as starting a run would, and start nothing (so it is
    not audited; the roles that start runs may call it): 200 with its
    name, description and planned steps, or 422 naming the field path (``["body",
    "protocol_yaml", "steps[1].set.weights"]``)."""
    return mgr.validate_upload(body.protocol_yaml)


@router.get("/protocol-runs", response_model=Page[ProtocolRunSummary])
def list_runs(mgr: Manager, _: CurrentUser,
              status_: Annotated[RunStatus | None, Query(alias="status")] = None,
              session_id: int | None = None, subject_id: int | None = None,
              limit: Annotated[int, Query(ge=1, le=500)] = 50,
              offset: Annotated[int, Query(ge=0)] = 0) -> Page[ProtocolRunSummary]:
    """Runs, newest first."""
    items, total = mgr.list_runs(status_, session_id, subject_id, limit, offset)
    return Page(items=items, total=total, limit=limit, offset=offset)


@router.get("/protocol-runs/{run_id}", response_model=ProtocolRunPublic)
def get_run(run_id: int, mgr: Manager, _: CurrentUser) -> ProtocolRunPublic:
    """A run: status, every step (status, times, result, trial id), the trials' results and,
    while active, what the running step is doing (``progress``)."""
    return mgr.get_run(run_id)


@router.post("/protocol-runs/{run_id}/pause", response_model=ProtocolRunPublic)
def pause_run(run_id: int, mgr: Manager, who: Controller, ip: ClientIp) -> ProtocolRunPublic:
    """Hold before the next step starts (the running step, trial or rest, goes on to its end)."""
    return mgr.pause(who, run_id, ip)


@router.post("/protocol-runs/{run_id}/resume", response_model=ProtocolRunPublic)
def resume_run(run_id: int, mgr: Manager, who: Controller, ip: ClientIp) -> ProtocolRunPublic:
    return mgr.resume(who, run_id, ip)


@router.post("/protocol-runs/{run_id}/abort", response_model=ProtocolRunPublic)
def abort_run(run_id: int, mgr: Manager, who: Controller, ip: ClientIp) -> ProtocolRunPublic:
    """Stop the running trial (status ``stopped``) or warm-up and end the run ``aborted``."""
    return mgr.abort(who, run_id, ip)


@router.get("/protocols", response_model=list[dict[str, Any]])
def protocols(_: CurrentUser) -> list[dict[str, Any]]:
    """The built-in protocol files: name, description, number of steps and trials."""
    out: list[dict[str, Any]] = []
    for name in list_protocols():
        try:
            p = load_protocol(name)
        except ProtocolError as exc:
            out.append({"name": name, "error": str(exc)})
            continue
        steps = plan_steps(p)
        out.append({"name": p.name, "description": p.description.strip(), "steps": len(steps),
                    "trials": sum(1 for s in steps if s.kind == "trial")})
    return out


@router.get("/protocols/{name}", response_model=dict[str, Any])
def protocol(name: str, _: CurrentUser) -> dict[str, Any]:
    """One built-in protocol: its YAML text and the planned steps."""
    if name not in list_protocols():
        raise NotFound(f"no built-in protocol {name!r}")
    p = load_protocol(name)
    return {"name": p.name, "description": p.description.strip(),
            "yaml": (PROTOCOL_DIR / f"{name}.yaml").read_text(),
            "steps": [{"index": i, "kind": s.kind, "label": s.label, "spec": s.spec}
                      for i, s in enumerate(plan_steps(p))]}
