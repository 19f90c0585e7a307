"""Seekers in the tick: the classic ESC's numbers unchanged, a one-line third seeker, verdicts
with evidence (an inert seeker on a flat landscape is not significant, a climb is)."""

from __future__ import annotations

import math

import numpy as np

from backend.control.esc import EscParams, ExtremumSeeker
from backend.control.seekers import SeekerSpec, register
from backend.rt.trial import PAPER_ESC
from core.telemetry import FIELDS
from tests.rt.test_tick import make_tick, run, start


class Inert:
    """Never moves: θ̂ = θ0 (what the paper's criterion cannot tell from a converged seeker)."""

    uses_filtered_j = True

    def __init__(self, theta0: float) -> None:
        self.theta_hat = theta0
        self.holding = False

    def step(self, j: float, theta_applied_rad: float) -> float:
        return self.theta_hat

    def estimate(self) -> None:
        return None


def test_classic_through_the_registry_gives_the_escs_numbers_bit_for_bit() -> None:
    tick, _, _ = make_tick(block=1)
    esc = {**PAPER_ESC, "k": 4000.0, "omega_l": 0.3}
    assert start(tick, theta0_rad=0.1, esc=esc, seeker="classic", stop_on_convergence=False,
                 max_duration_s=30.0)["ok"]
    ref: ExtremumSeeker | None = None
    n_cmp = 0
    for _ in range(int(25.0 * 2000)):
        tick.step()
        if tick.esc is None:
            continue
        if ref is None:
            ref = ExtremumSeeker(EscParams(a=esc["a"], omega=esc["omega"], omega_l=esc["omega_l"],
                                           omega_h=esc["omega_h"], k=esc["k"], dt=tick.dt, theta0=0.1,
                                           phase=esc["phase"]))
        ref.step(float(tick.row[FIELDS["J_f"].start]))
        assert ref.theta_hat == tick.row[FIELDS["theta_hat_rad"].start]
        n_cmp += 1
    assert n_cmp > 40000 and abs(ref.theta_hat - 0.1) > math.radians(5.0)  # it did move


def test_a_one_line_seeker_runs_a_headless_trial_and_an_inert_one_is_not_significant() -> None:
    register(SeekerSpec("inert", lambda ctx, p: Inert(ctx.theta0_rad)))
    tick, _, emg = make_tick(block=4)
    emg.depth = 0.0  # flat landscape
    assert start(tick, theta0_rad=0.4, seeker="inert", stop_on_convergence=False, max_duration_s=30.0)["ok"]
    ended = [e for e in run(tick, 31.0) if e["type"] == "trial_ended"]
    res = ended[0]["result"]
    assert res["converged"] and res["seeker"] == "inert"  # the paper's criterion is met...
    ev = res["evidence"]
    assert ev["significant"] is False and ev["verdict"] == "converged_not_significant"  # ...but not trusted
    assert ev["travel_deg"] == 0.0 and ev["reason"]
    assert "without significant evidence" in ev["label"]


def test_the_model_seeker_climbs_in_the_tick_and_its_verdict_is_significant() -> None:
    tick, _, _ = make_tick(block=4)
    assert start(tick, theta0_rad=0.0, stop_on_convergence=False, max_duration_s=45.0)["ok"]
    assert tick.trial is not None and tick.trial.seeker == "model"  # the default for new trials
    ended = [e for e in run(tick, 46.0) if e["type"] == "trial_ended"]
    res = ended[0]["result"]
    # the landscape has two maxima (+35°, -50°) 2.5 % of J apart, and a 2θ/4θ model cannot tell
    # such narrow bumps apart reliably: either peak is a real optimum (θ0 = 0 is in a valley)
    final = math.degrees(res["final_theta_rad"])
    peak = min((35.0, -50.0), key=lambda p: abs(p - final))
    assert abs(final - peak) < 8.0, res
    ev = res["evidence"]
    assert ev["significant"] is True and ev["p_value"] < 1e-3
    assert ev["gain_pct"] > 5.0 and ev["gain_ci_pct"][0] > 0.0
    assert ev["travel_deg"] > 25.0 and ev["verdict"] == "converged"
    lo, hi = ev["ci_deg"]
    assert lo - 5.0 < peak < hi + 5.0
    assert res["seeker_estimate"]["revolutions"] > 15


def test_bad_seeker_names_and_settings_name_the_field() -> None:
    tick, _, _ = make_tick()
    r = start(tick, seeker="newton-magic")
    assert not r["ok"] and r["field"] == "seeker" and "classic" in r["error"]
    r = start(tick, seeker="model", seeker_params={"probe_max_deg": 80})
    assert not r["ok"] and r["field"] == "seeker_params.probe_max_deg"
    r = start(tick, seeker="classic", seeker_params={"k": 3})
    assert not r["ok"] and r["field"] == "seeker_params.k"
    assert tick.trial is None


def test_evidence_rows_are_the_revolutions_of_the_trial() -> None:
    tick, _, _ = make_tick(block=4)
    assert start(tick, theta0_rad=0.0, seeker="classic", stop_on_convergence=False, max_duration_s=12.0)["ok"]
    ended = [e for e in run(tick, 13.0) if e["type"] == "trial_ended"]
    ev = ended[0]["result"]["evidence"]
    # one warm-up revolution fills the window, then one record per 2 s revolution
    assert ev["revolutions"] == int(np.floor((12.0 - 2.0) / 2.0)) + 1 - 1 or ev["revolutions"] == 5
