"""The HTTP schemas of protocol runs and calibration captures (``/api/protocol-runs``,
``/api/protocols``, ``/api/sessions/{id}/calibration``); the routes are in
:mod:`backend.api.routes.protocol_runs` and :mod:`backend.api.routes.calibration`."""

from __future__ import annotations

from datetime import datetime
from typing import Any, Literal

from pydantic import BaseModel, ConfigDict, Field, field_validator

from backend.protocols.schema import CalibrationStep

MAX_PROTOCOL_YAML_CHARS = 200_000


class ProtocolRunCreate(BaseModel):
    """Start a protocol: a built-in file by name (``protocol``) or an uploaded YAML document."""

    model_config = ConfigDict(extra="forbid")

    protocol: str | None = Field(default=None, description="built-in protocol name, e.g. paper-2021")
    protocol_yaml: str | None = Field(default=None, max_length=MAX_PROTOCOL_YAML_CHARS,
                                      description="a protocol document (YAML), validated like the CLI")
    subject_id: int | None = Field(default=None, description="the subject; a session is created for it")
    session_id: int | None = Field(default=None, description="an existing session (its subject is used)")
    objective_units: Literal["volts", "mvc"] = Field(
        default="volts", description="J from envelopes in volts (paper) or from %MVC activations")
    time_compression: Any = Field(default=None, description="not accepted (see the message)")

    @field_validator("time_compression")
    @classmethod
    def _no_time_compression(cls, v: Any) -> Any:
        if v is not None:
            raise ValueError(
                "not accepted: a protocol runs in rig time; on the simulated rig the server's "
                "--time-scale sets how fast that passes"
            )
        return v


class CalibrationCaptureCreate(CalibrationStep):
    """A calibration capture on its own (same fields and limits as a protocol's calibration step)."""


class StepPublic(BaseModel):
    index: int
    kind: str
    label: str
    status: str
    spec: dict[str, Any]
    started_at: datetime | None
    ended_at: datetime | None
    result: dict[str, Any] | None
    trial_id: int | None


class RunTrialPublic(BaseModel):
    step: int
    set: str | None
    trial: int
    weights: list[float]
    trial_id: int | None
    status: str | None
    solution_deg: float | None
    convergence_time_s: float | None
    converged: bool
    rms_tracking_error_cm: float | None
    mean_J: float | None
    duration_s: float | None


class RunProgress(BaseModel):
    step: int | None
    phase: str | None
    remaining_s: float | None
    waiting: str | None


class ProtocolRunSummary(BaseModel):
    id: int
    status: str
    protocol: str
    source: str
    subject_id: int | None
    session_id: int | None
    objective_units: str
    current_step: int | None
    n_steps: int
    pause_reason: str | None
    error: str | None
    created_by: int | None
    created_at: datetime
    ended_at: datetime | None


class ProtocolRunPublic(ProtocolRunSummary):
    protocol_yaml: str
    steps: list[StepPublic]
    trials: list[RunTrialPublic]
    progress: RunProgress | None


class CapturePublic(BaseModel):
    id: int
    run_id: int | None
    status: str
    params: dict[str, Any]
    result: dict[str, Any]
    error: str | None
    calibration_id: int | None
    started_at: datetime
    ended_at: datetime | None


class SessionCalibrationPublic(BaseModel):
    """What the console needs for %MVC: the latest complete calibration (V per muscle,
    %MVC = 100·(envelope − rest_v)/(mvc_v − rest_v)) and the latest capture's state."""

    session_id: int
    rest_v: dict[str, float] | None
    mvc_v: dict[str, float] | None
    calibration_id: int | None
    calibrated_at: datetime | None
    capture: CapturePublic | None
    objective_units: list[str]


class ProtocolValidate(BaseModel):
    model_config = ConfigDict(extra="forbid")
    protocol_yaml: str = Field(max_length=MAX_PROTOCOL_YAML_CHARS,
                               description="the protocol file's text (YAML), as for POST /api/protocol-runs")
