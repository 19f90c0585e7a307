"""The one settings model: the REST schema, the protocol schema and the tick accept and refuse the
same ESC and trial values at each declared bound, and the declared values match the paper."""

from __future__ import annotations

import math

import pytest
from pydantic import ValidationError

from backend.api.schemas import EscIn, TrialCreate
from backend.control import settings as S
from backend.protocols.schema import EscSettings, ProbeSettings, TrialDefaults
from backend.rt.trial import PAPER_ESC, TrialConfig, TrialConfigError

UP, DOWN = math.inf, -math.inf


def test_paper_values_are_the_defaults() -> None:
    # Pozzi et al.: a = 0.1 rad, ω = 1 rad/s, ω_l = 0.1 rad/s, ω_h = 0.5 rad/s, k = 1000
    paper = {"a": 0.1, "omega": 1.0, "omega_l": 0.1, "omega_h": 0.5, "k": 1000.0, "phase": 0.0}
    assert S.esc_defaults() == paper
    assert paper == PAPER_ESC
    assert EscIn().model_dump() == paper
    assert EscSettings().model_dump() == paper
    assert TrialConfig.from_dict({}).esc == paper
    d = TrialDefaults()
    assert (d.t_rev_s, d.max_duration_s, d.theta0_deg, d.stop_on_convergence) == (2.0, 120.0, 0.0, True)


def test_hand_written_bounds() -> None:
    assert EscIn(a=0.5).a == 0.5  # inclusive
    for bad in ({"a": 0.0}, {"a": 0.51}, {"k": 1.000001e6}, {"k": 0.0}, {"phase": 3.2},
                {"omega": 0.1}, {"omega": 0.05}, {"a": 0.5, "omega": 1.1}):
        with pytest.raises(ValidationError):
            EscIn(**bad)
    assert EscIn(k=1e6).k == 1e6
    # a·ω at the 30 °/s rate limit is accepted, just above it refused
    lim = math.radians(30.0)
    assert EscIn(a=0.5, omega=lim / 0.5).omega == pytest.approx(lim / 0.5)
    with pytest.raises(ValidationError, match="rate limit"):
        EscIn(a=0.5, omega=lim / 0.5 * 1.001)
    # the dither must be slower than the revolution: at 2 s, ω < π rad/s
    TrialConfig.from_dict({"t_rev_s": 2.0, "esc": {"a": 0.1, "omega": 3.1}})
    with pytest.raises(TrialConfigError) as e:
        TrialConfig.from_dict({"t_rev_s": 2.0, "esc": {"a": 0.1, "omega": math.pi}})
    assert e.value.field == "esc.omega"


def _setting_values(st: S.Setting) -> list[tuple[float, bool]]:
    """Values at and just across each finite end, with whether the model accepts them."""
    out = []
    for end, is_open, inward in ((st.lo, st.lo_open, UP), (st.hi, st.hi_open, DOWN)):
        if end is None:
            continue
        out.append((end, not is_open))
        # just inside (a denormal above 0 would leave no room for omega_l < omega) and just outside
        out.append((1e-6 if end == 0.0 else math.nextafter(end, inward), True))
        out.append((math.nextafter(end, -inward), False))
    return out


def _companions(name: str, v: float) -> dict[str, float]:
    """The other ESC fields, chosen so that the cross-field rules hold whatever ``v`` (in range)."""
    if name == "omega":
        return {"omega_l": v / 2, "a": min(0.1, 0.5 / max(v, 1e-9))}
    if name == "omega_l":
        return {"omega": math.nextafter(S.OMEGA_MAX_RAD_S, 0) if v > 1.0 else 1.0, "a": 0.04}
    if name == "a":
        return {"omega": 1.0}
    return {}


def _accepts(fn) -> bool:
    try:
        fn()
    except (ValidationError, TrialConfigError, S.SettingError):
        return False
    return True


ESC_CASES = [(st.name, v, ok) for st in S.ESC for v, ok in _setting_values(st)]


@pytest.mark.parametrize(("name", "value", "declared_ok"), ESC_CASES)
def test_esc_bounds_agree_everywhere(name: str, value: float, declared_ok: bool) -> None:
    esc = {**S.esc_defaults(), **_companions(name, value), name: value}
    if name == "omega_l" and value >= esc["omega"]:
        declared_ok = False  # omega > omega_l: the top of omega_l's range is reachable only below omega
    model = _accepts(lambda: S.check_esc(esc, S.T_REV_MIN_S))
    rest = _accepts(lambda: EscIn(**esc))
    proto = _accepts(lambda: EscSettings(**esc))
    tick = _accepts(lambda: TrialConfig.from_dict({"t_rev_s": S.T_REV_MIN_S, "esc": esc}))
    assert (model, rest, proto, tick) == (declared_ok,) * 4, esc


def test_omega_max_is_the_shortest_revolution() -> None:
    # the declared end of ω is the one the revolution rule gives at the shortest revolution
    assert pytest.approx(4 * math.pi) == S.OMEGA_MAX_RAD_S
    assert S.setting("t_rev_s").lo == 0.5
    assert S.T_REV_MIN_S == 0.5


TRIAL_CASES = [(st.name, v, ok) for st in S.TRIAL if st.kind == "float" for v, ok in _setting_values(st)]


@pytest.mark.parametrize(("name", "value", "declared_ok"), TRIAL_CASES)
def test_trial_bounds_agree_everywhere(name: str, value: float, declared_ok: bool) -> None:
    rest = _accepts(lambda: TrialCreate(weights=[1, 5, 3, 5], **{name: value}))
    proto = _accepts(lambda: TrialDefaults(**{name: value}))
    rt: dict = {"theta0_rad": math.radians(value)} if name == "theta0_deg" else {name: value}
    if name == "t_rev_s":  # the REST body takes its period from the exercise; the tick from t_rev_s
        rest = proto
        rt["esc"] = {"omega": 0.5, "omega_l": 0.1}
    tick = _accepts(lambda: TrialConfig.from_dict(rt))
    assert (rest, proto, tick) == (declared_ok,) * 3


def test_probe_bounds_agree() -> None:
    for st in S.PROBE:
        assert st.lo is not None and st.hi is not None
        for v, ok in ((int(st.lo), True), (int(st.hi), True), (int(st.lo) - 1, False), (int(st.hi) + 1, False)):
            other = 36 if st.name == "revolutions" else 50
            kw = {st.name: v, ("orientations" if st.name == "revolutions" else "revolutions"): other}
            assert _accepts(lambda kw=kw: ProbeSettings(**kw)) is ok
            rest = {f"probe_{k}": x for k, x in kw.items()}
            assert _accepts(lambda rest=rest: TrialCreate(weights=[1, 5, 3, 5], mode="probe", **rest)) is ok
    with pytest.raises(ValidationError, match="at least 8"):
        ProbeSettings(orientations=5, revolutions=1)


def test_mvc_trial_checks_the_gain_in_volts() -> None:
    # k_mvc = k · S with S = Σw(mvc − rest)/Σw; the tick checks k_mvc / S against 1e6
    norm = {"rest_v": [0.0] * 4, "mvc_v": [0.002] * 4}  # S = 0.002 V
    ok = {"objective_units": "mvc", "normalization": norm, "esc": {"k": 1e6 * 0.002}}
    assert TrialConfig.from_dict(ok).esc["k"] == pytest.approx(2000.0)
    with pytest.raises(TrialConfigError) as e:
        TrialConfig.from_dict({**ok, "esc": {"k": 1e6 * 0.002 * 1.01}})
    assert e.value.field == "esc.k"


def test_rt_config_conversion() -> None:
    cfg = S.rt_trial_config(7, [1, 5, 3, 5], {"theta0_deg": 90.0, "t_rev_s": 2.5}, {"k": 500.0})
    assert cfg["theta0_rad"] == math.pi / 2 and cfg["t_rev_s"] == 2.5 and cfg["trial_id"] == 7
    assert cfg["esc"] == {**S.esc_defaults(), "k": 500.0}
    assert cfg["max_duration_s"] == 120.0 and cfg["stop_on_convergence"] is True
    assert TrialConfig.from_dict(cfg).theta0_rad == math.pi / 2
    with pytest.raises(S.SettingError) as e:
        S.rt_trial_config(1, [1, 1, 1, 1], {}, {"a": 2.0})
    assert e.value.field == "esc.a"


def test_schema_lists_every_setting_and_the_seekers() -> None:
    sch = S.schema()
    assert [s["name"] for s in sch["esc"]] == ["a", "omega", "omega_l", "omega_h", "k", "phase"]
    a = sch["esc"][0]
    assert (a["default"], a["min"], a["max"], a["min_exclusive"], a["max_exclusive"], a["unit"]) == \
        (0.1, 0.0, 0.5, True, False, "rad")
    names = {s["name"] for s in sch["seekers"]["items"]}
    assert {"model", "classic"} <= names
    model = next(s for s in sch["seekers"]["items"] if s["name"] == "model")
    from backend.control.seekers.model import DEFAULTS, RANGES

    assert {s["name"]: (s["default"], s["min"], s["max"]) for s in model["settings"]} == \
        {k: (DEFAULTS[k], RANGES[k][0], RANGES[k][1]) for k in DEFAULTS}
    from backend.control.exercise import BOUNDS

    assert {s["name"]: (s["min"], s["max"]) for s in sch["exercise"]["settings"]} == BOUNDS


def test_trial_body_carries_every_planned_field() -> None:
    # a protocol's planned trials become POST /api/trials bodies with the protocol's values (facts
    # from the YAML below), the declared defaults for what it leaves out
    from backend.api.run_manager import trial_create
    from backend.protocols.engine import plan_steps
    from backend.protocols.schema import parse_protocol

    doc = {"name": "mixed", "defaults": {"theta0_deg": 20, "esc": {"k": 800}, "seeker": "classic"},
           "steps": [{"probe": {"weights": [1, 5, 3, 5], "orientations": 8, "revolutions": 2}},
                     {"set": {"weights": [1, 2, 3, 4], "trials": 2, "max_duration_s": 45,
                              "exercise": "resist-light"}}]}
    specs = [st.spec for st in plan_steps(parse_protocol(doc)) if st.kind == "trial"]
    assert len(specs) == 3
    probe, *trials = specs
    for units in ("volts", "mvc"):
        b = trial_create(probe, 3, None, units)
        assert (b.mode, b.probe_orientations, b.probe_revolutions, b.objective_units) == ("probe", 8, 2, units)
        assert b.subject_id == 3 and b.session_id is None
        for spec in trials:
            b = trial_create(spec, 3, 7, units)
            assert list(b.weights) == [1, 2, 3, 4] and b.max_duration_s == 45 and b.theta0_deg == 20
            assert b.seeker == "classic" and b.esc.k == 800 and b.esc.a == S.esc_defaults()["a"]
            assert b.exercise["name"] == "resist-light" and b.session_id == 7 and b.objective_units == units
            assert b.objective == "weighted"


def test_mvc_k_scale() -> None:
    from backend.protocols.engine import esc_gain_for_mvc

    w, rest, mvc = [1, 5, 3, 5], [0.01, 0.02, 0.01, 0.03], [0.51, 1.02, 0.31, 0.53]
    # S = (1·0.5 + 5·1.0 + 3·0.3 + 5·0.5) / 14 = 8.9 / 14
    assert S.mvc_k_scale(w, rest, mvc) == pytest.approx(8.9 / 14)
    assert 1000 * S.mvc_k_scale(w, rest, mvc) == pytest.approx(esc_gain_for_mvc(1000, w, rest, mvc))
    with pytest.raises(S.SettingError, match="above rest_v"):
        S.mvc_k_scale(w, rest, rest)
