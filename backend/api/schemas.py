"""Request and response schemas (Create / Update / Public) of the REST and websocket API.

Angles at this edge are degrees (``*_deg``) except the ESC parameters, which keep the paper's
units: ``a`` and ``phase`` in rad, ``omega``, ``omega_l``, ``omega_h`` in rad/s, ``k`` in rad/s
per unit of J. Weights are W_m in muscle order (:data:`core.constants.MUSCLES`).
"""

from __future__ import annotations

from datetime import datetime
from typing import Annotated, Any, Generic, Literal, TypeVar

from pydantic import (
    BaseModel,
    ConfigDict,
    Field,
    StringConstraints,
    field_validator,
    model_validator,
)

from backend.control.settings import (
    SettingError,
    check_esc_rules,
    check_probe_size,
    esc_defaults,
    setting,
)
from backend.protocols.schema import EscSettings
from core.constants import MUSCLES

T = TypeVar("T")

Role = Literal["admin", "therapist", "observer"]
TrialStatus = Literal["running", "converged", "completed", "stopped", "aborted", "interrupted"]
Sex = Literal["female", "male", "other", "unknown"]
Handedness = Literal["right", "left", "ambidextrous", "unknown"]

Username = Annotated[
    str, StringConstraints(strip_whitespace=True, to_lower=True, pattern=r"^[A-Za-z0-9_.-]{2,64}$")
]
Password = Annotated[str, StringConstraints(min_length=8, max_length=256)]
Notes = Annotated[str, StringConstraints(max_length=4000)]
FiniteFloat = Annotated[float, Field(allow_inf_nan=False)]

#: Paper defaults of the ESC (from the settings model, backend.control.settings)
ESC_DEFAULTS: dict[str, float] = esc_defaults()


class Strict(BaseModel):
    """Request bodies: unknown fields are an error (a typo must not be silently ignored)."""

    model_config = ConfigDict(extra="forbid")


class Page(BaseModel, Generic[T]):
    items: list[T]
    total: int
    limit: int
    offset: int


class Message(BaseModel):
    detail: str


# ---------------------------------------------------------------------------------- auth, users
class Health(BaseModel):
    status: Literal["ok"] = "ok"


class TokenResponse(BaseModel):
    access_token: str
    token_type: Literal["bearer"] = "bearer"
    expires_in_s: int


class Me(BaseModel):
    id: int
    username: str
    role: Role
    token_kind: Literal["login", "api"]


class UserCreate(Strict):
    username: Username
    password: Password
    role: Role = "therapist"


class UserUpdate(Strict):
    role: Role | None = None
    disabled: bool | None = None
    password: Password | None = None


class UserPublic(BaseModel):
    model_config = ConfigDict(from_attributes=True)

    id: int
    username: str
    role: Role
    disabled: bool
    created_at: datetime
    last_login_at: datetime | None


class ApiTokenCreate(Strict):
    name: Annotated[str, StringConstraints(strip_whitespace=True, min_length=1, max_length=100)]
    user_id: int | None = Field(default=None, description="owner (admin only; default: the caller)")
    expires_in_s: int | None = Field(default=None, gt=0, le=5 * 365 * 86400, description="lifetime, s; none = until revoked")


class ApiTokenPublic(BaseModel):
    model_config = ConfigDict(from_attributes=True)

    id: int
    user_id: int
    name: str
    prefix: str
    created_at: datetime
    last_used_at: datetime | None
    expires_at: datetime | None
    revoked_at: datetime | None


class ApiTokenCreated(ApiTokenPublic):
    token: str = Field(description="the plaintext token, shown only in this response")


# ---------------------------------------------------------------------------------- subjects
SubjectCode = Annotated[
    str,
    StringConstraints(strip_whitespace=True, to_upper=True, pattern=r"^[A-Za-z0-9][A-Za-z0-9_-]{1,31}$"),
]


class _SubjectFields(Strict):
    sex: Sex | None = None
    birth_year: int | None = Field(default=None, ge=1900, le=2100)
    height_cm: FiniteFloat | None = Field(default=None, ge=50, le=250)
    mass_kg: FiniteFloat | None = Field(default=None, ge=10, le=300)
    handedness: Handedness | None = None
    notes: Notes = ""


def _check_code(v: str) -> str:
    if not any(c.isdigit() for c in v):
        raise ValueError(
            "subject code must be pseudonymous: letters/digits/_/- with at least one digit "
            "(e.g. S001); never a name"
        )
    return v


class SubjectCreate(_SubjectFields):
    code: SubjectCode = Field(description="pseudonymous code, e.g. S001 (no names)")

    @field_validator("code")
    @classmethod
    def _code(cls, v: str) -> str:
        return _check_code(v)


class SubjectUpdate(Strict):
    code: SubjectCode | None = None
    sex: Sex | None = None
    birth_year: int | None = Field(default=None, ge=1900, le=2100)
    height_cm: FiniteFloat | None = Field(default=None, ge=50, le=250)
    mass_kg: FiniteFloat | None = Field(default=None, ge=10, le=300)
    handedness: Handedness | None = None
    notes: Notes | None = None

    @field_validator("code")
    @classmethod
    def _code(cls, v: str | None) -> str | None:
        return None if v is None else _check_code(v)


class SubjectPublic(BaseModel):
    model_config = ConfigDict(from_attributes=True)

    id: int
    code: str
    sex: str | None
    birth_year: int | None
    height_cm: float | None
    mass_kg: float | None
    handedness: str | None
    notes: str
    created_at: datetime


# ---------------------------------------------------------------------------------- sessions
class SessionCreate(Strict):
    subject_id: int
    notes: Notes = ""


class SessionUpdate(Strict):
    notes: Notes


class SessionPublic(BaseModel):
    model_config = ConfigDict(from_attributes=True)

    id: int
    subject_id: int
    started_by: int | None
    notes: str
    created_at: datetime
    trial_ids: list[int] = []


MuscleValues = dict[str, FiniteFloat]


def _muscle_values(v: dict[str, float], what: str) -> dict[str, float]:
    unknown = [k for k in v if k not in MUSCLES]
    if unknown:
        raise ValueError(f"unknown muscle {unknown[0]!r}; accepted: {', '.join(MUSCLES)}")
    missing = [m for m in MUSCLES if m not in v]
    if missing:
        raise ValueError(f"{what} missing for {', '.join(missing)}")
    if any(x < 0 for x in v.values()):
        raise ValueError(f"{what} must be >= 0 V")
    return v


class CalibrationCreate(Strict):
    rest_v: MuscleValues = Field(description="rest envelope per muscle, V")
    mvc_v: MuscleValues = Field(description="MVC envelope per muscle, V")
    notes: Notes = ""

    @field_validator("rest_v")
    @classmethod
    def _rest(cls, v: dict[str, float]) -> dict[str, float]:
        return _muscle_values(v, "rest_v")

    @field_validator("mvc_v")
    @classmethod
    def _mvc(cls, v: dict[str, float]) -> dict[str, float]:
        return _muscle_values(v, "mvc_v")

    @model_validator(mode="after")
    def _mvc_above_rest(self) -> CalibrationCreate:
        for m in MUSCLES:
            if self.mvc_v[m] <= self.rest_v[m]:
                raise ValueError(f"mvc_v.{m} must be above rest_v.{m}")
        return self


class CalibrationPublic(BaseModel):
    model_config = ConfigDict(from_attributes=True)

    id: int
    session_id: int
    rest_v: dict[str, float]
    mvc_v: dict[str, float]
    notes: str
    created_by: int | None
    created_at: datetime


# ---------------------------------------------------------------------------------- trials
def check_weights(v: Any) -> list[float]:
    """W_m as 4 floats via :func:`backend.control.objective.validate_weights` (ValueError)."""
    from backend.control.objective import validate_weights

    return [float(x) for x in validate_weights(v)]


def check_priorities(v: Any) -> list[float]:
    """W_m from priorities via :func:`backend.control.objective.weights_from_priorities`."""
    from backend.control.objective import weights_from_priorities

    return [float(x) for x in weights_from_priorities(v)]


Priority = str | FiniteFloat


class _WeightsChoice(Strict):
    """Either ``weights`` (4 numbers >= 0, not all zero) or ``priorities``
    (muscle -> low | medium | high | number >= 0, all four muscles)."""

    weights: list[Any] | None = Field(default=None, description="W_m, 4 numbers >= 0 in muscle order", examples=[[1, 5, 3, 5]])
    priorities: dict[str, Priority] | None = Field(
        default=None,
        description="muscle -> low/medium/high (1/3/5) or a number >= 0",
        examples=[{"lateral_deltoid": "low", "anterior_deltoid": "high",
                   "biceps_brachii": "medium", "pectoralis_major": "high"}],
    )

    @field_validator("weights", mode="before")
    @classmethod
    def _weights(cls, v: Any) -> Any:
        return None if v is None else check_weights(v)

    @field_validator("priorities")
    @classmethod
    def _priorities(cls, v: dict[str, Any] | None) -> dict[str, Any] | None:
        if v is not None:
            check_priorities(v)
        return v

    @model_validator(mode="after")
    def _one_of(self) -> _WeightsChoice:
        if (self.weights is None) == (self.priorities is None):
            raise ValueError("give exactly one of 'weights' (4 numbers) or 'priorities' (muscle -> level)")
        return self

    def resolved_weights(self) -> list[float]:
        if self.weights is not None:
            return [float(x) for x in self.weights]
        assert self.priorities is not None
        return check_priorities(self.priorities)


def _setting(name: str, **kw: Any) -> Any:
    """A ``Field`` with the default, bounds and description of a setting of the one settings
    model (:mod:`backend.control.settings`)."""
    return Field(**setting(name).field_kwargs(**kw))


class EscIn(EscSettings):
    """Classic perturbation ESC parameters of a trial body: the protocol schema's model, from the
    one settings model (paper defaults, bounds and rules of :data:`backend.control.settings.ESC`)."""


class TrialCreate(_WeightsChoice):
    theta0_deg: FiniteFloat = _setting("theta0_deg")
    max_duration_s: FiniteFloat = _setting("max_duration_s")
    stop_on_convergence: bool = _setting("stop_on_convergence")
    t_rev_s: FiniteFloat = _setting("t_rev_s")
    esc: EscIn = Field(default_factory=EscIn)
    seeker: str = Field(default="model", description="seeker that turns the ellipse: 'model' (default: "
                        "model-based, scale-free) or 'classic' (the paper's ESC with the esc settings)")
    seeker_params: dict[str, float] = Field(default_factory=dict, description="the seeker's own settings")
    objective: str = Field(default="weighted", description="what the seeker maximises: 'weighted' (default: the "
                           "paper's W·M) or 'cocontraction' (minus λ·antagonist co-activation); GET /api/objectives")
    objective_params: dict[str, float] = Field(default_factory=dict, description="the objective's own settings")
    subject_id: int | None = None
    session_id: int | None = None
    objective_units: Literal["volts", "mvc"] = _setting("objective_units")
    exercise: str | dict[str, Any] | None = Field(
        default=None,
        description="exercise preset name, or {'preset': NAME, field: value, ...} (see GET "
        "/api/exercises); null = the default preset. Its period replaces t_rev_s",
    )
    mode: Literal["esc", "probe"] = Field(
        default="esc", description="'esc' seeks the orientation; 'probe' measures the landscape")
    probe_orientations: int = _setting("probe.orientations")
    probe_revolutions: int = _setting("probe.revolutions")

    @model_validator(mode="after")
    def _exercise_ok(self) -> TrialCreate:
        from backend.control.exercise import ExerciseError, resolve_exercise

        try:
            ex = resolve_exercise(self.exercise)
        except ExerciseError as exc:
            raise ValueError(str(exc)) from None
        self.__dict__["exercise"] = ex.to_dict()
        self.__dict__["t_rev_s"] = ex.period_s
        try:
            check_esc_rules(self.esc.model_dump(), ex.period_s)
            if self.mode == "probe":
                check_probe_size(self.probe_orientations, self.probe_revolutions)
        except SettingError as exc:
            if exc.field == "probe.revolutions":
                raise ValueError(f"probe_revolutions: {exc.message}") from None
            raise ValueError(str(exc)) from None
        return self

    @field_validator("seeker")
    @classmethod
    def _seeker_known(cls, v: str) -> str:
        from backend.control.seekers import SeekerParamError, get_spec

        try:
            get_spec(v)
        except SeekerParamError as exc:
            raise ValueError(str(exc)) from None
        return v

    @model_validator(mode="after")
    def _seeker_params_ok(self) -> TrialCreate:
        from backend.control.seekers import SeekerParamError, validate_params

        try:
            validate_params(self.seeker, self.seeker_params)
        except SeekerParamError as exc:
            raise ValueError(str(exc)) from None
        return self

    @model_validator(mode="after")
    def _objective_ok(self) -> TrialCreate:
        from backend.control.objectives import ObjectiveParamError, validate_params

        try:
            # kept with the defaults filled in: the trial record says what ran
            self.objective_params = {k: float(v) for k, v in
                                     validate_params(self.objective, self.objective_params).items()}
        except ObjectiveParamError as exc:
            raise ValueError(str(exc)) from None
        return self


class WeightsUpdate(_WeightsChoice):
    pass


class EstopRequest(Strict):
    reason: Annotated[str, StringConstraints(max_length=200)] | None = None


class DisplayRequest(Strict):
    message: Annotated[str, StringConstraints(max_length=200)] | None = Field(
        default=None, description="overlay text on the subject display ('Rest', 'Get ready'); null clears it"
    )


class WeightChange(BaseModel):
    t_s: float | None
    weights: list[float]
    by: str | None


class TrialPublic(BaseModel):
    id: int
    status: TrialStatus
    subject_id: int | None
    session_id: int | None
    created_by: int | None
    weights: list[float]
    initial_weights: list[float]
    priorities: dict[str, Any] | None
    weight_changes: list[WeightChange]
    theta0_deg: float
    theta_deg: float | None = Field(description="current θ̂ while running, final θ̂ once ended, deg")
    t_s: float | None = Field(description="trial time while running, s")
    solution_deg: float | None
    convergence_time_s: float | None
    converged: bool
    rms_tracking_error_cm: float | None
    mean_J: float | None
    duration_s: float | None
    max_duration_s: float
    stop_on_convergence: bool
    esc: dict[str, float]
    seeker: str | None = Field(default=None, description="the seeker that ran the trial")
    evidence: dict[str, Any] | None = Field(
        default=None, description="verdict with evidence once ended: significant, p_value, gain_pct "
        "(+ gain_ci_pct), ci_deg, travel_deg, verdict, label (see backend.control.evidence)")
    exercise: dict[str, Any] | None = Field(default=None, description="the trial's exercise settings (all fields)")
    mode: str = Field(default="esc", description="'esc' or 'probe'")
    probe: dict[str, Any] | None = Field(
        default=None, description="probe trials once ended: optimum_deg, ci_deg, peak_to_peak_pct, "
        "p_value, significant, curvature_per_rad2, suggested_k, duration_s, theta_deg, J, curve (see backend.probe)")
    started_at: datetime
    ended_at: datetime | None
    fault: str | None
    n_samples: int
    lost_samples: int
    flags_seen: list[str]
    objective_units: Literal["volts", "mvc"] = Field(
        default="volts", description="units of J and mean_J: volts, or fractions of MVC (mvc)")
    objective: str = Field(default="weighted", description="the objective the seeker maximised (GET /api/objectives)")
    objective_params: dict[str, float] = Field(default_factory=dict, description="its settings as accepted")
    objective_outputs: dict[str, float | None] | None = Field(
        default=None, description="once ended: the objective's outputs beyond J and J_f, their last "
        "values by declared name (e.g. cocontraction, in the units of J)")


class EstopState(BaseModel):
    estop: bool
    estop_reason: str | None
    fault: str | None


class ViserInfo(BaseModel):
    enabled: bool
    port: int | None
    url: str | None


class RtInfo(BaseModel):
    alive: bool
    exitcode: int | None
    pid: int | None = Field(default=None, description="process id of the RT process (for supervision)")
    timing: dict[str, Any]


class LiveTrial(BaseModel):
    id: int
    status: TrialStatus
    t_s: float | None
    weights: list[float]
    converged: bool
    solution_deg: float | None


class StatusPublic(BaseModel):
    rig: str
    simulated: bool
    time_scale: float
    rt: RtInfo
    estop: bool
    estop_reason: str | None
    fault: str | None
    flags: list[str]
    trial: LiveTrial | None
    display_message: str | None
    viser: ViserInfo
    ws_rate_hz: float
    server_time: datetime


class AuditPublic(BaseModel):
    model_config = ConfigDict(from_attributes=True)

    id: int
    at: datetime
    user_id: int | None
    username: str | None
    action: str
    target: str | None
    details: dict[str, Any]
    ip: str | None


def validation_errors_to_field(errors: list[Any]) -> tuple[str, str]:
    """(field path "a.b", message) of the first pydantic error, for websocket error frames."""
    if not errors:
        return "", "invalid message"
    e = errors[0]
    loc = [str(p) for p in e.get("loc", ()) if p not in ("body",)]
    return ".".join(loc), str(e.get("msg", "invalid value"))
