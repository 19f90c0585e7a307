"""Study protocol files: schema, loading and validation.

A protocol is a YAML document::

    name: paper-2021                 # identifier (letters, digits, - and _)
    description: free text
    defaults:                        # applied to every trial unless a set overrides them
      t_rev_s: 2.0                   # revolution period (s)
      max_duration_s: 120            # per trial (s)
      stop_on_convergence: true
      theta0_deg: 0                  # initial orientation, (-90, 90]
      esc: {a: 0.1, omega: 1.0, omega_l: 0.1, omega_h: 0.5, k: 1000, phase: 0}
      seeker: model                  # or classic (the paper's ESC with the esc settings)
      seeker_params: {}              # the seeker's own settings (see backend.control.seekers)
      objective: weighted            # or cocontraction (myoseek objectives; docs/objectives.md)
      objective_params: {}           # the objective's own settings, e.g. {lambda: 1.0}
      exercise: resist               # preset name or {preset: NAME, field: value} (myoseek exercises);
                                     # omitted: the default preset; its period wins unless t_rev_s is given
    steps:                           # run in order; each item has exactly one key
      - warmup: {duration_s: 120, theta_deg: 0, message: "Warm-up"}
      - calibration: {rest_s: 5, repetitions: 3, contraction_s: 4, rest_between_s: 30}
      - set: {name: "Set 1", weights: [1, 5, 3, 5], trials: 2, rest_between_trials_s: 0}
      - rest: {duration_s: 120, message: "Rest", full_recovery: false}
      - probe: {weights: [1, 5, 3, 5], orientations: 6, revolutions: 3}   # measure the landscape

A set may also carry ``probe: true`` (or ``probe: {orientations: 6, revolutions: 3}``): a landscape
probe with the set's weights and exercise runs before its trials.

``weights`` may instead be ``priorities`` (muscle → low/medium/high). A set may override any of the
defaults. ``full_recovery`` marks a rest that stands for a break between days (the paper ran its
sets on different days): the simulated subject's fatigue is cleared; on a real rig it is a rest.
Invalid files raise :class:`ProtocolError` whose message gives the field path (``steps[2].set.weights``)
and what is accepted.
"""

from __future__ import annotations

from pathlib import Path
from typing import Annotated, Any, Literal

import yaml
from pydantic import BaseModel, ConfigDict, Field, ValidationError, field_validator, model_validator

from backend.control.objective import validate_weights, weights_from_priorities
from backend.control.settings import SettingError, check_esc_rules, check_probe_size, setting
from core.errors import InputError

PROTOCOL_DIR = Path(__file__).resolve().parents[2] / "protocols"

#: Limits on a protocol document: nesting depth and YAML nodes (scalars, lists, mappings), steps;
#: YAML aliases are refused outright (expanding them is how a few hundred bytes become gigabytes).
MAX_YAML_DEPTH = 16
MAX_YAML_NODES = 20_000
MAX_STEPS = 500
#: Characters of the offending input quoted in an error message.
MAX_QUOTED_CHARS = 120
#: Problems listed in one error report (a file with thousands of mistakes gets the first ones).
MAX_REPORTED_ERRORS = 20


def _quote(value: Any) -> str:
    """``repr(value)`` cut to :data:`MAX_QUOTED_CHARS` (error messages never echo a big input)."""
    text = repr(value)
    if len(text) > MAX_QUOTED_CHARS:
        text = text[:MAX_QUOTED_CHARS] + f"… ({len(text)} characters)"
    return text


class _LimitedLoader(yaml.SafeLoader):
    """The safe loader, without aliases and with depth and node-count limits."""

    def __init__(self, stream: Any) -> None:
        super().__init__(stream)
        self._depth = 0
        self._nodes = 0

    def compose_node(self, parent: Any, index: Any) -> Any:
        if self.check_event(yaml.AliasEvent):
            mark = self.peek_event().start_mark
            raise ProtocolError(f"YAML aliases (*name) are not accepted (line {mark.line + 1}); "
                                "write the value out where it is needed")
        self._nodes += 1
        if self._nodes > MAX_YAML_NODES:
            raise ProtocolError(f"the document has more than {MAX_YAML_NODES} YAML nodes")
        self._depth += 1
        try:
            if self._depth > MAX_YAML_DEPTH:
                mark = self.peek_event().start_mark
                raise ProtocolError(f"nesting deeper than {MAX_YAML_DEPTH} levels (line {mark.line + 1}); "
                                    "a protocol needs 5 at most")
            return super().compose_node(parent, index)
        finally:
            self._depth -= 1


def load_yaml(text: str) -> Any:
    """Parse a protocol document with :class:`_LimitedLoader`. Raises :class:`ProtocolError`
    for aliases, too deep or too large documents, and invalid YAML (message cut short)."""
    try:
        return yaml.load(text, Loader=_LimitedLoader)  # noqa: S506 - a SafeLoader subclass
    except yaml.YAMLError as exc:
        msg = " ".join(str(exc).split())
        if len(msg) > 300:
            msg = msg[:300] + "…"
        raise ProtocolError(f"not valid YAML ({msg})") from None


class ProtocolError(InputError, ValueError):
    """A protocol file is invalid; the message names the field path and what is accepted.

    ``errors`` lists every problem found as ``(path, message)`` (the first is ``path`` and
    the start of the text), so a file with several mistakes is reported in one go."""

    def __init__(self, message: str, path: str = "",
                 errors: list[tuple[str, str]] | None = None) -> None:
        self.errors = list(errors) if errors else [(path, message)]
        first = f"{path}: {message}" if path else message
        rest = [f"{p}: {m}" if p else m for p, m in self.errors[1:]]
        super().__init__("; ".join([first, *rest]))
        self.path = path
        self.message = message


class _Strict(BaseModel):
    model_config = ConfigDict(extra="forbid")


FiniteFloat = Annotated[float, Field(allow_inf_nan=False)]


def _setting(name: str, **kw: Any) -> Any:
    """A ``Field`` with the default, bounds and description of a setting of the one settings
    model (:mod:`backend.control.settings`); ``default=None`` for a set's override."""
    return Field(**setting(name).field_kwargs(**kw))


class EscSettings(_Strict):
    """The classic ESC's parameters (:data:`backend.control.settings.ESC`)."""

    a: FiniteFloat = _setting("esc.a")
    omega: FiniteFloat = _setting("esc.omega")
    omega_l: FiniteFloat = _setting("esc.omega_l")
    omega_h: FiniteFloat = _setting("esc.omega_h")
    k: FiniteFloat = _setting("esc.k")
    phase: FiniteFloat = _setting("esc.phase")

    @model_validator(mode="after")
    def _esc_rules(self) -> EscSettings:
        try:
            check_esc_rules(self.model_dump(), prefix="")
        except SettingError as exc:
            raise ValueError(str(exc)) from None
        return self


def _check_seeker(name: str | None, params: dict[str, Any] | None) -> None:
    from backend.control.seekers import SeekerParamError, validate_params

    if name is None and not params:
        return
    try:
        validate_params(name or "model", params or {})
    except SeekerParamError as exc:
        raise ValueError(str(exc)) from None


def _check_objective(name: str | None, params: dict[str, Any] | None) -> None:
    from backend.control.objectives import DEFAULT_OBJECTIVE, ObjectiveParamError, validate_params

    if name is None and not params:
        return
    try:
        validate_params(name or DEFAULT_OBJECTIVE, params or {})
    except ObjectiveParamError as exc:
        raise ValueError(str(exc)) from None


def _check_exercise(spec: Any) -> None:
    if spec is None:
        return
    from backend.control.exercise import ExerciseError, resolve_exercise

    try:
        resolve_exercise(spec)
    except ExerciseError as exc:
        raise ValueError(str(exc)) from None


class ProbeSettings(_Strict):
    orientations: int = _setting("probe.orientations")
    revolutions: int = _setting("probe.revolutions")

    @model_validator(mode="after")
    def _enough(self) -> ProbeSettings:
        _check_probe_size(self.orientations, self.revolutions)
        return self


def _check_probe_size(orientations: int, revolutions: int) -> None:
    try:
        check_probe_size(orientations, revolutions)
    except SettingError as exc:
        raise ValueError(exc.message) from None


class TrialDefaults(_Strict):
    t_rev_s: FiniteFloat = _setting("t_rev_s")
    max_duration_s: FiniteFloat = _setting("max_duration_s")
    stop_on_convergence: bool = _setting("stop_on_convergence")
    theta0_deg: FiniteFloat = _setting("theta0_deg")
    esc: EscSettings = Field(default_factory=EscSettings)
    #: seeker name (backend.control.seekers; ``classic`` uses ``esc``) and its settings
    seeker: str = "model"
    seeker_params: dict[str, float] = Field(default_factory=dict)
    #: objective name (backend.control.objectives) and its settings
    objective: str = "weighted"
    objective_params: dict[str, float] = Field(default_factory=dict)
    #: exercise preset name or {preset: NAME, field: value, ...}; None = the default preset
    exercise: str | dict[str, Any] | None = None

    @model_validator(mode="after")
    def _seeker_ok(self) -> TrialDefaults:
        _check_seeker(self.seeker, self.seeker_params)
        _check_objective(self.objective, self.objective_params)
        _check_exercise(self.exercise)
        return self


class WarmupStep(_Strict):
    duration_s: Annotated[float, Field(gt=0, le=3600)] = 120.0
    theta_deg: Annotated[float, Field(gt=-90.0, le=90.0)] = 0.0
    message: str = "Warm-up"


class CalibrationStep(_Strict):
    rest_s: Annotated[float, Field(gt=0, le=120)] = 5.0
    repetitions: Annotated[int, Field(ge=1, le=10)] = 3
    contraction_s: Annotated[float, Field(ge=1, le=10)] = 4.0
    rest_between_s: Annotated[float, Field(ge=0, le=600)] = 30.0
    window_s: Annotated[float, Field(ge=0.25, le=1.0)] = 0.5


class SetStep(_Strict):
    name: str | None = None
    weights: list[float] | None = None
    priorities: dict[str, str | float] | None = None
    trials: Annotated[int, Field(ge=1, le=20)] = 2
    rest_between_trials_s: Annotated[float, Field(ge=0, le=3600)] = 0.0
    t_rev_s: FiniteFloat | None = _setting("t_rev_s", default=None)
    max_duration_s: FiniteFloat | None = _setting("max_duration_s", default=None)
    stop_on_convergence: bool | None = None
    theta0_deg: FiniteFloat | None = _setting("theta0_deg", default=None)
    esc: EscSettings | None = None
    seeker: str | None = None
    seeker_params: dict[str, float] | None = None
    objective: str | None = None
    objective_params: dict[str, float] | None = None
    exercise: str | dict[str, Any] | None = None
    #: a landscape probe before the set's trials (true = default settings)
    probe: bool | ProbeSettings | None = None

    @model_validator(mode="after")
    def _seeker_ok(self) -> SetStep:
        _check_seeker(self.seeker, self.seeker_params)
        if self.objective is not None:  # settings alone are checked with the defaults' objective
            _check_objective(self.objective, self.objective_params)
        _check_exercise(self.exercise)
        return self

    def resolved_objective(self, d: TrialDefaults) -> tuple[str, dict[str, float]]:
        """The set's objective and settings: its own, else the defaults' (whose settings carry
        over only to the same objective)."""
        name = self.objective or d.objective
        if self.objective_params is not None:
            return name, dict(self.objective_params)
        return name, dict(d.objective_params) if name == d.objective else {}

    @field_validator("weights")
    @classmethod
    def _weights(cls, v: list[float] | None) -> list[float] | None:
        if v is None:
            return v
        return [float(x) for x in validate_weights(v)]

    @field_validator("priorities")
    @classmethod
    def _priorities(cls, v: dict[str, str | float] | None) -> dict[str, str | float] | None:
        if v is not None:
            weights_from_priorities(v)
        return v

    @model_validator(mode="after")
    def _one_of(self) -> SetStep:
        if (self.weights is None) == (self.priorities is None):
            raise ValueError("give exactly one of 'weights' (4 numbers) or 'priorities' (muscle: low|medium|high)")
        return self

    def resolved_weights(self) -> list[float]:
        if self.weights is not None:
            return list(self.weights)
        assert self.priorities is not None
        return [float(x) for x in weights_from_priorities(self.priorities)]


class ProbeStep(_Strict):
    name: str | None = None
    weights: list[float] | None = None
    priorities: dict[str, str | float] | None = None
    exercise: str | dict[str, Any] | None = None
    orientations: int = _setting("probe.orientations")
    revolutions: int = _setting("probe.revolutions")

    @field_validator("weights")
    @classmethod
    def _weights(cls, v: list[float] | None) -> list[float] | None:
        return None if v is None else [float(x) for x in validate_weights(v)]

    @model_validator(mode="after")
    def _ok(self) -> ProbeStep:
        if (self.weights is None) == (self.priorities is None):
            raise ValueError("give exactly one of 'weights' (4 numbers) or 'priorities' (muscle: low|medium|high)")
        if self.priorities is not None:
            weights_from_priorities(self.priorities)
        _check_exercise(self.exercise)
        _check_probe_size(self.orientations, self.revolutions)
        return self

    def resolved_weights(self) -> list[float]:
        if self.weights is not None:
            return list(self.weights)
        assert self.priorities is not None
        return [float(x) for x in weights_from_priorities(self.priorities)]


class RestStep(_Strict):
    duration_s: Annotated[float, Field(ge=0, le=24 * 3600)] = 60.0
    message: str = "Rest"
    full_recovery: bool = False


class Step(_Strict):
    warmup: WarmupStep | None = None
    calibration: CalibrationStep | None = None
    set: SetStep | None = None
    rest: RestStep | None = None
    probe: ProbeStep | None = None

    @model_validator(mode="after")
    def _exactly_one(self) -> Step:
        given = [k for k in ("warmup", "calibration", "set", "rest", "probe") if getattr(self, k) is not None]
        if len(given) != 1:
            raise ValueError(
                f"each step has exactly one of warmup, calibration, set, rest, probe (got {given or 'none'})"
            )
        return self

    @property
    def kind(self) -> Literal["warmup", "calibration", "set", "rest", "probe"]:
        for k in ("warmup", "calibration", "set", "rest", "probe"):
            if getattr(self, k) is not None:
                return k
        raise AssertionError("unreachable")

    @property
    def body(self) -> Any:
        return getattr(self, self.kind)


class Protocol(_Strict):
    name: Annotated[str, Field(pattern=r"^[A-Za-z0-9_.-]{1,64}$")]
    description: str = ""
    defaults: TrialDefaults = Field(default_factory=TrialDefaults)
    steps: Annotated[list[Step], Field(min_length=1, max_length=MAX_STEPS)]

    @model_validator(mode="after")
    def _objectives_ok(self) -> Protocol:
        # a set's objective settings without its own objective belong to the defaults' objective
        for i, step in enumerate(self.steps):
            if step.set is not None and step.set.objective is None and step.set.objective_params:
                try:
                    _check_objective(*step.set.resolved_objective(self.defaults))
                except ValueError as exc:
                    raise ValueError(f"steps[{i}].set.{exc}") from None
        return self

    def trial_plan(self) -> list[dict[str, Any]]:
        """Every trial of the protocol in order, with its resolved configuration."""
        plan: list[dict[str, Any]] = []
        for i, step in enumerate(self.steps):
            if step.set is None:
                continue
            s = step.set
            d = self.defaults
            esc = (s.esc or d.esc).model_dump()
            exercise = self._exercise(s.exercise if s.exercise is not None else d.exercise,
                                      s.t_rev_s if s.t_rev_s is not None else
                                      (d.t_rev_s if "t_rev_s" in d.model_fields_set else None))
            for k in range(s.trials):
                plan.append(
                    {
                        "step": i,
                        "set": s.name or f"Set {sum(1 for st in self.steps[: i + 1] if st.set)}",
                        "trial": k + 1,
                        "weights": s.resolved_weights(),
                        "theta0_deg": d.theta0_deg if s.theta0_deg is None else s.theta0_deg,
                        "t_rev_s": exercise["period_s"],
                        "exercise": exercise,
                        "max_duration_s": d.max_duration_s if s.max_duration_s is None else s.max_duration_s,
                        "stop_on_convergence": d.stop_on_convergence
                        if s.stop_on_convergence is None
                        else s.stop_on_convergence,
                        "esc": esc,
                        "seeker": s.seeker or d.seeker,
                        "seeker_params": dict(d.seeker_params if s.seeker_params is None else s.seeker_params),
                        "objective": s.resolved_objective(d)[0],
                        "objective_params": s.resolved_objective(d)[1],
                        "rest_after_s": s.rest_between_trials_s if k + 1 < s.trials else 0.0,
                    }
                )
        return plan

    @staticmethod
    def _exercise(spec: Any, period_s: float | None) -> dict[str, Any]:
        from backend.control.exercise import resolve_exercise

        ex = resolve_exercise(spec)
        if period_s is not None and period_s != ex.period_s:
            ex = resolve_exercise({**ex.to_dict(), "period_s": period_s, "name": f"{ex.name}+edit"})
        return ex.to_dict()

    def probe_plan(self) -> dict[int, dict[str, Any]]:
        """The probes, by step index: a ``probe`` step, or a set with ``probe`` (run before its
        trials): ``{name, weights, exercise (resolved), orientations, revolutions}``."""
        out: dict[int, dict[str, Any]] = {}
        d = self.defaults
        default_period = d.t_rev_s if "t_rev_s" in d.model_fields_set else None
        for i, step in enumerate(self.steps):
            if step.probe is not None:
                p = step.probe
                out[i] = {"name": p.name or "Probe", "weights": p.resolved_weights(),
                          "exercise": self._exercise(p.exercise if p.exercise is not None else d.exercise,
                                                     default_period),
                          "orientations": p.orientations, "revolutions": p.revolutions}
            elif step.set is not None and step.set.probe:
                s = step.set
                ps = s.probe if isinstance(s.probe, ProbeSettings) else ProbeSettings()
                out[i] = {"name": f"Probe · {s.name or 'set'}", "weights": s.resolved_weights(),
                          "exercise": self._exercise(s.exercise if s.exercise is not None else d.exercise,
                                                     s.t_rev_s if s.t_rev_s is not None else default_period),
                          "orientations": ps.orientations, "revolutions": ps.revolutions}
        return out


def _path(loc: tuple[Any, ...]) -> str:
    out = ""
    for part in loc:
        if isinstance(part, int):
            out += f"[{part}]"
        else:
            out += ("." if out else "") + str(part)
    return out


def parse_protocol(data: Any, source: str = "<protocol>") -> Protocol:
    """Validate a parsed YAML document; raises :class:`ProtocolError` naming the field path."""
    if not isinstance(data, dict):
        raise ProtocolError(f"{source}: a protocol is a mapping with 'name' and 'steps'")
    try:
        return Protocol.model_validate(data)
    except ValidationError as exc:
        found: list[tuple[str, str]] = []
        for err in exc.errors():
            msg = err["msg"]
            if msg.startswith("Value error, "):
                msg = msg[len("Value error, ") :]
            if err["type"] == "extra_forbidden":
                msg = "unknown field"
            found.append((_path(tuple(err["loc"])), f"{msg} (got {_quote(err.get('input'))})"))
            if len(found) >= MAX_REPORTED_ERRORS:
                break
        raise ProtocolError(found[0][1], found[0][0], found) from None


def load_protocol(name_or_path: str | Path) -> Protocol:
    """Load a protocol by built-in name (``paper-2021``) or file path."""
    p = Path(name_or_path)
    if not p.suffix and not p.exists():
        p = PROTOCOL_DIR / f"{name_or_path}.yaml"
    if not p.exists():
        raise ProtocolError(
            f"no protocol file {str(name_or_path)!r}; built-in protocols: {', '.join(list_protocols()) or 'none'}"
        )
    try:
        data = load_yaml(p.read_text())
    except ProtocolError as exc:
        raise ProtocolError(f"{p}: {exc}") from None
    return parse_protocol(data, str(p))


def list_protocols() -> list[str]:
    return sorted(q.stem for q in PROTOCOL_DIR.glob("*.yaml")) if PROTOCOL_DIR.is_dir() else []
