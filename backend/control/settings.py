"""The one settings model of a trial: every trial and seeker setting declared once.

A :class:`Setting` is a name, a default, bounds (each end inclusive or exclusive), a unit and a
description. Everything that starts or checks a trial reads them from here:

* the trial configuration the tick runs (:mod:`backend.rt.trial`: ``PAPER_ESC`` and ``TrialConfig.validate``),
* the REST schemas (:mod:`backend.api.schemas`: ``EscIn``, ``TrialCreate``) and the protocol
  schema (:mod:`backend.protocols.schema`: ``EscSettings``, ``TrialDefaults``, ``SetStep``) through
  :meth:`Setting.field_kwargs` and the cross-field rules :func:`check_esc`,
* the CLI (``--esc-*``, ``--theta0-deg`` ... defaults and help),
* the console, through ``GET /api/settings/schema`` (:func:`schema`), instead of a copy.

Groups: :data:`ESC` (the classic seeker's parameters, the trial's ``esc`` block, the paper's
units), :data:`TRIAL` (the trial fields of the public surface: degrees, seconds), :data:`PROBE`
(a landscape probe's size). The exercise's fields are declared in :mod:`backend.control.exercise`
(``BOUNDS``, ``UNITS``, the presets) and each seeker declares its own settings on its registry
entry (:class:`backend.control.seekers.SeekerSpec`, ``settings``); :func:`schema` reads both, so
there is no second copy of either.

Bounds: one set, chosen as follows (where the four old copies disagreed, see below):

* ``a`` in (0, 0.5] rad. The orientation lives on a half-turn (π rad); a dither of ±0.5 rad
  already sweeps a third of it, beyond which the averaged gradient of the ESC is not a local one.
* ``omega`` and ``omega_l`` in (0, 4π) rad/s: a dither period longer than the shortest revolution
  (0.5 s; the revolution rule below, with the trial's own period, bounds it further: < π rad/s at
  the 2 s default). ``omega_h`` in (0, 20] rad/s. At 2 kHz ``omega·dt`` <= 0.01, far inside the
  Tustin filters' limit (``omega·dt <= 0.1``, :mod:`backend.control.esc`).
* ``k`` in (0, 1e6] rad/s per unit of J, J in volts (the paper's units; the console, REST, the
  protocol files and the CLI always take k in these units). With ``|J''|`` ~ 1e-3 V/rad² the
  adaptation time constant ``2/(k a |J''|)`` is 20 s at the paper's k = 1000 and 0.02 s at 1e6,
  already faster than one revolution: higher gains are meaningless, not merely aggressive. For
  a trial on %MVC activations the caller rescales k (``k_mvc = k · S``, S = Σw(mvc−rest)/Σw in
  volts, :func:`mvc_k_scale`) and the tick checks ``k_mvc / S``.
* ``phase`` in [−π, π] rad (one period of the demodulation).

Cross-field rules of the ESC (:func:`check_esc`):

* ``omega > omega_l``: the demodulation low-pass must pass the gradient and reject the dither
  (the protocol schema and :class:`~backend.control.esc.EscParams` checked this before).
* ``omega · t_rev_s < 2π``: J is a moving mean over one revolution, whose response is zero at
  ``omega = 2π / t_rev``; a dither that fast is averaged out of J and the ESC sees no gradient.
  (Paper: 1 rad/s against 2π/2 s = 3.14 rad/s.)
* ``a · omega <= 30 °/s``: the dither's peak speed must pass the tick's orientation rate limiter
  (:data:`THETA_RATE_LIMIT_RAD_S`), or the limiter clips the dither and biases the gradient.

Where the old copies disagreed: ``backend/api/schemas.py`` had a ≤ 0.5, ω ≤ 20, k ≤ 1e6;
``backend/protocols/schema.py`` had a ≤ 1, ω ≤ 100, k ≤ 1e7 (and omega > omega_l), although every
protocol trial was then checked against the REST limits as well, so the looser ones never ran;
the tick checked only > 0 and ``omega·dt``; the console copied the defaults. The REST limits are
kept (ω and ω_l's 20 rad/s tightened to 4π, which the revolution rule makes the reachable end),
the rules above are added.
"""

from __future__ import annotations

import math
import numbers
from collections.abc import Iterable, Mapping
from dataclasses import dataclass
from typing import Any

from core.errors import InputError

__all__ = [
    "ESC",
    "ESC_NAMES",
    "PROBE",
    "THETA_RATE_LIMIT_RAD_S",
    "TRIAL",
    "Setting",
    "SettingError",
    "check_esc",
    "check_probe_size",
    "esc_defaults",
    "mvc_k_scale",
    "rt_trial_config",
    "schema",
    "setting",
    "trial_body",
]

#: The tick's limit on the orientation's rate (rad/s): ``TickSettings.theta_rate_limit_rad_s``.
THETA_RATE_LIMIT_RAD_S: float = math.radians(30.0)
#: The smallest number of probe samples (orientations × revolutions): the landscape fit has 6
#: parameters (backend.control.landscape_fit), 8 leaves it two degrees of freedom.
MIN_PROBE_SAMPLES = 8
#: The shortest revolution (s) and the dither frequency whose period it is (rad/s): a faster
#: dither is averaged out of J by every revolution mean (``omega * t_rev_s < 2π``).
T_REV_MIN_S = 0.5
OMEGA_MAX_RAD_S = 2.0 * math.pi / T_REV_MIN_S


class SettingError(InputError, ValueError):
    """A setting is invalid; ``field`` names it (``esc.a``, ``t_rev_s``), the message says what is
    accepted."""

    def __init__(self, field_name: str, message: str) -> None:
        super().__init__(f"{field_name}: {message}")
        self.field = field_name
        self.message = message


@dataclass(frozen=True)
class Setting:
    """One setting: its bounds are ``lo`` < / <= value < / <= ``hi`` (``None``: unbounded).

    ``kind`` is ``float``, ``int``, ``bool`` or ``choice`` (one of ``choices``). ``rt_name`` and
    ``rt_scale`` give the field of the RT configuration (:func:`rt_trial_config`) when it differs
    (``theta0_deg`` -> ``theta0_rad``, × π/180)."""

    name: str
    default: Any
    unit: str = ""
    description: str = ""
    lo: float | None = None
    hi: float | None = None
    lo_open: bool = False
    hi_open: bool = False
    kind: str = "float"
    choices: tuple[str, ...] = ()
    rt_name: str | None = None
    rt_scale: float = 1.0

    # ------------------------------------------------------------------ bounds as text and checks
    def accepted(self, scale: float = 1.0, unit: str | None = None) -> str:
        """What is accepted, e.g. ``a number in (0, 0.5] rad``."""
        unit = self.unit if unit is None else unit
        if self.kind == "bool":
            return "true or false"
        if self.kind == "choice":
            return "one of " + ", ".join(self.choices)
        what = "an integer" if self.kind == "int" else "a number"
        lo = "-inf" if self.lo is None else f"{self.lo * scale:.6g}"
        hi = "inf" if self.hi is None else f"{self.hi * scale:.6g}"
        text = f"{what} in {'(' if self.lo_open or self.lo is None else '['}{lo}, {hi}"
        text += ")" if self.hi_open or self.hi is None else "]"
        return f"{text} {unit}".rstrip()

    def inside(self, x: float, scale: float = 1.0) -> bool:
        """True when ``x`` (in units of ``scale`` × this setting's unit) is within the bounds."""
        if not math.isfinite(x):
            return False
        if self.lo is not None:
            lo = self.lo * scale
            if x < lo or (self.lo_open and x == lo):
                return False
        if self.hi is not None:
            hi = self.hi * scale
            if x > hi or (self.hi_open and x == hi):
                return False
        return True

    def check(self, value: Any, field: str | None = None, *, rt: bool = False) -> Any:
        """``value`` as this setting's type when accepted; :class:`SettingError` otherwise.

        ``rt=True`` checks a value in the RT configuration's units (``theta0_rad``)."""
        field = field or (self.rt_name if rt and self.rt_name else self.name)
        scale = self.rt_scale if rt else 1.0
        unit = "rad" if rt and self.rt_name and self.rt_name.endswith("_rad") else None
        accepted = self.accepted(scale, unit)
        if self.kind == "bool":
            if not isinstance(value, bool):
                raise SettingError(field, f"{value!r} is not a boolean; accepted: {accepted}")
            return value
        if self.kind == "choice":
            if value not in self.choices:
                raise SettingError(field, f"{value!r} is not accepted; accepted: {accepted}")
            return value
        if isinstance(value, bool) or not isinstance(value, numbers.Real):  # numpy scalars are Real
            raise SettingError(field, f"{value!r} is not a number; accepted: {accepted}")
        if self.kind == "int" and not (isinstance(value, numbers.Integral) or float(value).is_integer()):
            raise SettingError(field, f"{value!r} is not an integer; accepted: {accepted}")
        x = float(value)
        if not self.inside(x, scale):
            raise SettingError(field, f"{value!r} is out of range; accepted: {accepted}")
        return int(x) if self.kind == "int" else x

    # ------------------------------------------------------------------ generated views
    def field_kwargs(self, *, default: Any = ..., **extra: Any) -> dict[str, Any]:
        """Keyword arguments of a ``pydantic.Field`` with this setting's default, bounds and
        description (``default=None`` for an optional override)."""
        kw: dict[str, Any] = {"default": self.default if default is ... else default,
                              "description": self.describe()}
        if self.kind in ("float", "int"):
            if self.lo is not None:
                kw["gt" if self.lo_open else "ge"] = self.lo
            if self.hi is not None:
                kw["lt" if self.hi_open else "le"] = self.hi
        kw.update(extra)
        return kw

    def describe(self) -> str:
        return f"{self.description}, {self.unit}" if self.unit else self.description

    def to_json(self) -> dict[str, Any]:
        """The setting as the console reads it (``GET /api/settings/schema``)."""
        out: dict[str, Any] = {
            "name": self.name, "kind": self.kind, "default": self.default, "unit": self.unit,
            "description": self.description,
        }
        if self.kind in ("float", "int"):
            out.update(min=self.lo, max=self.hi, min_exclusive=self.lo_open, max_exclusive=self.hi_open,
                       accepted=self.accepted())
        if self.kind == "choice":
            out["choices"] = list(self.choices)
        return out


# ---------------------------------------------------------------------------------- declarations
#: The classic ESC (the trial's ``esc`` block). Defaults: the paper's a, ω1, ω_l, ω_h, k; the
#: demodulation phase is ours (paper: none).
ESC: tuple[Setting, ...] = (
    Setting("a", 0.1, "rad", "dither amplitude", lo=0.0, lo_open=True, hi=0.5),
    Setting("omega", 1.0, "rad/s", "dither frequency", lo=0.0, lo_open=True, hi=OMEGA_MAX_RAD_S, hi_open=True),
    Setting("omega_l", 0.1, "rad/s", "demodulation low-pass corner", lo=0.0, lo_open=True, hi=OMEGA_MAX_RAD_S,
            hi_open=True),
    Setting("omega_h", 0.5, "rad/s", "high-pass corner on J", lo=0.0, lo_open=True, hi=20.0),
    Setting("k", 1000.0, "rad/s per unit of J", "integrator gain (J in volts)", lo=0.0, lo_open=True,
            hi=1e6),
    Setting("phase", 0.0, "rad", "demodulation phase", lo=-math.pi, hi=math.pi),
)
ESC_NAMES: tuple[str, ...] = tuple(s.name for s in ESC)

#: The trial fields of the public surface (REST, protocol files, console; degrees and seconds).
TRIAL: tuple[Setting, ...] = (
    Setting("theta0_deg", 0.0, "deg", "initial orientation of the ellipse", lo=-90.0, lo_open=True,
            hi=90.0, rt_name="theta0_rad", rt_scale=math.pi / 180.0),
    Setting("max_duration_s", 120.0, "s", "trial length limit", lo=0.0, lo_open=True, hi=3600.0),
    Setting("t_rev_s", 2.0, "s", "revolution period (an exercise's period replaces it)", lo=T_REV_MIN_S,
            hi=10.0),
    Setting("stop_on_convergence", True, "", "end the trial when θ̂ has converged", kind="bool"),
    Setting("objective_units", "volts", "", "J from envelopes in volts (the paper) or from activations "
            "normalised by the session's calibration (%MVC; k is rescaled)", kind="choice",
            choices=("volts", "mvc")),
)

#: A landscape probe's size (REST ``probe_orientations``/``probe_revolutions``, protocol ``probe``).
PROBE: tuple[Setting, ...] = (
    Setting("orientations", 6, "", "orientations over the half-turn", lo=5, hi=36, kind="int"),
    Setting("revolutions", 3, "revolutions", "measured revolutions per orientation", lo=1, hi=50,
            kind="int"),
)

_BY_NAME: dict[str, Setting] = {
    **{f"esc.{s.name}": s for s in ESC},
    **{s.name: s for s in TRIAL},
    **{f"probe.{s.name}": s for s in PROBE},
}


def setting(name: str) -> Setting:
    """The setting ``name`` (``esc.a``, ``t_rev_s``, ``probe.revolutions``)."""
    try:
        return _BY_NAME[name]
    except KeyError:
        raise KeyError(f"no setting {name!r}; declared: {', '.join(_BY_NAME)}") from None


def esc_defaults() -> dict[str, float]:
    """The ESC block's defaults (the paper's values), a new dict each call."""
    return {s.name: float(s.default) for s in ESC}


# ---------------------------------------------------------------------------------- rules
def check_esc(esc: Mapping[str, Any], t_rev_s: float | None = None, *,
              k_scale: float = 1.0, prefix: str = "esc.") -> dict[str, float]:
    """The ESC block with defaults filled in and every field and rule checked.

    ``t_rev_s`` (the trial's revolution period, s) enables the dither-vs-revolution rule;
    ``k_scale`` is S of a %MVC trial whose ``k`` is already rescaled (``k / S`` is checked).
    Raises :class:`SettingError` naming the field (``esc.omega``)."""
    unknown = sorted(set(esc) - set(ESC_NAMES))
    if unknown:
        raise SettingError(f"{prefix}{unknown[0]}", f"unknown ESC field; accepted: {', '.join(ESC_NAMES)}")
    out = esc_defaults()
    for s in ESC:
        v = esc.get(s.name)
        if v is None:
            continue
        if s.name == "k" and k_scale != 1.0 and isinstance(v, numbers.Real) and not isinstance(v, bool):
            s.check(float(v) / k_scale, f"{prefix}k")  # the rescaled gain, back in volts
            out["k"] = float(v)
        else:
            out[s.name] = s.check(v, f"{prefix}{s.name}")
    check_esc_rules(out, t_rev_s, prefix=prefix)
    return out


def check_esc_rules(esc: Mapping[str, float], t_rev_s: float | None = None, *,
                    prefix: str = "esc.") -> None:
    """The cross-field rules of the ESC block (see the module doc); :class:`SettingError`."""
    a, w, wl = float(esc["a"]), float(esc["omega"]), float(esc["omega_l"])
    if not w > wl:
        raise SettingError(f"{prefix}omega", f"{w!r} rad/s is not above omega_l = {wl!r} rad/s; accepted: "
                           "omega > omega_l (the demodulation low-pass must reject the dither)")
    if a * w > THETA_RATE_LIMIT_RAD_S * (1.0 + 1e-12):
        raise SettingError(f"{prefix}a", f"a·omega = {a * w:.4g} rad/s is above the orientation rate limit "
                           f"{THETA_RATE_LIMIT_RAD_S:.4g} rad/s (30 °/s); accepted: a·omega <= "
                           f"{THETA_RATE_LIMIT_RAD_S:.4g} rad/s (the limiter would clip the dither)")
    if t_rev_s is not None and not w * float(t_rev_s) < 2.0 * math.pi:
        raise SettingError(f"{prefix}omega", f"{w!r} rad/s with a revolution of {float(t_rev_s):g} s: the "
                           "revolution mean of J averages the dither out; accepted: omega < 2π / t_rev_s = "
                           f"{2.0 * math.pi / float(t_rev_s):.4g} rad/s")


def check_probe_size(orientations: int, revolutions: int) -> None:
    """A probe must give the landscape fit enough samples; :class:`SettingError` (``probe.revolutions``)."""
    if orientations * revolutions < MIN_PROBE_SAMPLES:
        raise SettingError("probe.revolutions", f"orientations × revolutions must be at least "
                           f"{MIN_PROBE_SAMPLES} (the landscape fit has 6 parameters), got "
                           f"{orientations} × {revolutions}")


# ---------------------------------------------------------------------------------- conversion
def rt_trial_config(trial_id: int, weights: Iterable[float], values: Mapping[str, Any],
                    esc: Mapping[str, Any], *, exercise: Any = None, seeker: str | None = None,
                    seeker_params: Mapping[str, Any] | None = None, objective: str | None = None,
                    objective_params: Mapping[str, Any] | None = None) -> dict[str, Any]:
    """The ``start_trial`` configuration of the tick (``TrialConfig.from_dict``) from the public
    trial settings (``values``: the :data:`TRIAL` fields in their public units, missing ones take
    their defaults; ``objective_units`` is left to the caller, whose %MVC rescaling needs the
    session's calibration) and an ESC block. Every public field is converted here (degrees to
    radians), so the REST trial start and the protocol engine build the same configuration."""
    from backend.control.objectives import DEFAULT_OBJECTIVE
    from backend.control.seekers import DEFAULT_SEEKER

    cfg: dict[str, Any] = {"trial_id": int(trial_id), "weights": [float(w) for w in weights]}
    for s in TRIAL:
        if s.name == "objective_units":
            continue
        v = values.get(s.name, s.default)
        cfg[s.rt_name or s.name] = float(v) * s.rt_scale if s.rt_name else v
    cfg["esc"] = check_esc(esc)
    cfg["exercise"] = exercise
    cfg["seeker"] = seeker or DEFAULT_SEEKER
    cfg["seeker_params"] = dict(seeker_params or {})
    cfg["objective"] = objective or DEFAULT_OBJECTIVE
    cfg["objective_params"] = dict(objective_params or {})
    return cfg


#: Fields of a trial beside the declared settings, passed through by :func:`trial_body` (with
#: their defaults when the spec has none): the choice of seeker and exercise, the mode.
_TRIAL_EXTRA: dict[str, Any] = {"seeker": None, "seeker_params": None, "objective": None,
                                 "objective_params": None, "exercise": None, "mode": "esc"}


def trial_body(spec: Mapping[str, Any], **extra: Any) -> dict[str, Any]:
    """The ``POST /api/trials`` body (``backend.api.schemas.TrialCreate``) of a planned trial
    (a protocol's trial spec: weights, the :data:`TRIAL` fields, ``esc``, seeker, exercise, mode
    and probe size), plus ``extra`` (subject_id, session_id, objective_units). Every declared
    setting the spec holds is carried over by its name, so a new setting needs no new line here;
    fields the spec lacks take their declared defaults."""
    from backend.control.objectives import DEFAULT_OBJECTIVE
    from backend.control.seekers import DEFAULT_SEEKER

    body: dict[str, Any] = {"weights": [float(w) for w in spec["weights"]]}
    for st in TRIAL:
        if st.name != "objective_units" and st.name in spec:
            body[st.name] = spec[st.name]
    body["esc"] = dict(spec.get("esc") or {})
    for k, default in _TRIAL_EXTRA.items():
        body[k] = spec.get(k) if spec.get(k) is not None else default
    body["seeker"] = body["seeker"] or DEFAULT_SEEKER
    body["seeker_params"] = dict(body["seeker_params"] or {})
    body["objective"] = body["objective"] or DEFAULT_OBJECTIVE
    body["objective_params"] = dict(body["objective_params"] or {})
    for st in PROBE:
        body[f"probe_{st.name}"] = spec.get(f"probe_{st.name}", st.default)
    body.update(extra)
    return body


def mvc_k_scale(weights: Iterable[float], rest_v: Iterable[float], mvc_v: Iterable[float]) -> float:
    """S of a %MVC trial, ``S = Σ w_i (mvc_v_i − rest_v_i) / Σ w_i`` (volts): its ESC gain is
    ``k_mvc = k_volts · S`` (adapts like k_volts on volts), and ``k_mvc / S`` is what the k bound
    applies to. :class:`SettingError` (``normalization`` or ``weights``) for unusable inputs."""
    w = [float(x) for x in weights]
    span = [float(m) - float(r) for r, m in zip(rest_v, mvc_v, strict=False)]
    if len(span) != len(w) or not w:
        raise SettingError("normalization", f"weights, rest_v and mvc_v need {len(w)} values each")
    if not all(math.isfinite(x) and x > 0 for x in span):
        raise SettingError("normalization", "mvc_v must be above rest_v for every muscle")
    if not all(math.isfinite(x) and x >= 0 for x in w) or sum(w) <= 0:
        raise SettingError("weights", "weights must be >= 0 and not all zero")
    return sum(wi * si for wi, si in zip(w, span, strict=True)) / sum(w)


# ---------------------------------------------------------------------------------- served schema
#: What each exercise field is (its bounds and units: backend.control.exercise.BOUNDS, UNITS).
_EXERCISE_DESCRIPTIONS = {
    "semi_major_m": "ellipse semi-major axis",
    "semi_minor_m": "ellipse semi-minor axis",
    "period_s": "revolution period (the trial's t_rev_s)",
    "damping_n_s_m": "resistance: viscous damping against the hand's velocity",
    "stiffness_n_m": "assistance: spring toward the cursor",
    "force_cap_n": "assistance force cap",
    "fade_s": "assistance fade-in and fade-out time",
    "far_m": "assistance fades out beyond this distance from the cursor",
}


def schema() -> dict[str, Any]:
    """Every trial and seeker setting with default, bounds, unit and description, plus the
    cross-field rules: what ``GET /api/settings/schema`` serves to the console."""
    from dataclasses import fields as dc_fields

    from backend.control.exercise import (
        BOUNDS,
        DEFAULT_EXERCISE,
        INTERACTIONS,
        PRESETS,
        UNITS,
        Exercise,
    )
    from backend.control.seekers import DEFAULT_SEEKER, get_spec, seeker_names

    # the exercise's bounds and units are declared in backend.control.exercise (read here, not
    # copied); the default is the default preset's value, ``base_default`` the Exercise field's
    ex_defaults = {f.name: f.default for f in dc_fields(Exercise)}
    exercise = [
        Setting(name, PRESETS[DEFAULT_EXERCISE].to_dict()[name], UNITS[name],
                _EXERCISE_DESCRIPTIONS.get(name, name.replace("_", " ")), lo=lo, hi=hi).to_json()
        | {"base_default": ex_defaults[name]}
        for name, (lo, hi) in BOUNDS.items()
    ]
    seekers = []
    for name in seeker_names():
        spec = get_spec(name)
        seekers.append({"name": name, "description": spec.description,
                        "settings": [s.to_json() for s in getattr(spec, "settings", ())]})
    return {
        "esc": [s.to_json() for s in ESC],
        "trial": [s.to_json() for s in TRIAL],
        "probe": [s.to_json() for s in PROBE],
        "exercise": {"default": DEFAULT_EXERCISE, "interactions": list(INTERACTIONS), "settings": exercise},
        "seekers": {"default": DEFAULT_SEEKER, "items": seekers},
        "rules": [
            {"fields": ["esc.omega", "esc.omega_l"], "rule": "omega > omega_l"},
            {"fields": ["esc.a", "esc.omega"], "rule": "a * omega <= theta_rate_limit_rad_s",
             "theta_rate_limit_rad_s": THETA_RATE_LIMIT_RAD_S},
            {"fields": ["esc.omega", "t_rev_s"], "rule": "omega * t_rev_s < 2 * pi"},
            {"fields": ["probe.orientations", "probe.revolutions"],
             "rule": f"orientations * revolutions >= {MIN_PROBE_SAMPLES}"},
        ],
    }
