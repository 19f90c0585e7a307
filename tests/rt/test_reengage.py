"""After an e-stop the arm drifts under gravity support; a reset must take it back to the held
posture without snapping (CI once saw a reset trip the J4 velocity limit at 4.2 rad/s and leave
every later trial refused)."""

from __future__ import annotations

import numpy as np
import pytest

from backend.rt.runner import HeadlessSession
from backend.rt.tick import TickSettings
from backend.rt.trial import TrialConfig

pytestmark = [pytest.mark.slow, pytest.mark.filterwarnings("ignore::UserWarning")]


def _estop_then_reset(settings: TickSettings, latched_s: float = 3.0) -> dict:
    sess = HeadlessSession(rig="sim", seed=0, settings=settings)
    tick = sess.tick
    try:
        cfg = TrialConfig.from_dict({"trial_id": 1, "weights": [1, 5, 3, 5],
                                     "stop_on_convergence": False, "max_duration_s": 60})
        assert tick.command({"type": "start_trial", "config": cfg.to_dict()})["ok"]
        period = tick.block * tick.dt
        for _ in range(int(4.0 / period)):
            sess._advance()
        assert tick.command({"type": "estop", "reason": "test"})["ok"]
        for _ in range(int(latched_s / period)):
            sess._advance()
        held = np.asarray(settings.kp) > 0
        drift = float(np.abs(tick.q - tick.q_des)[held].max())
        tick.drain_events()
        assert tick.command({"type": "reset"})["ok"]
        max_dq, trips, engaging_seen = 0.0, [], False
        for _ in range(int(4.0 / period)):
            sess._advance()
            max_dq = max(max_dq, float(np.abs(tick.dq).max()))
            engaging_seen |= bool(tick.status["engaging"])
            trips += [e for e in tick.drain_events() if e["type"] in ("estop", "fault")]
        err = float(np.abs(tick.q - tick.q_des)[held].max())
        return {"drift": drift, "max_dq": max_dq, "trips": trips, "err": err,
                "engaging_seen": engaging_seen, "engaging_end": tick.status["engaging"]}
    finally:
        sess.close()


def test_reset_after_an_estop_returns_the_arm_softly() -> None:
    r = _estop_then_reset(TickSettings())
    assert r["drift"] > 0.05, "the scenario needs the arm to have drifted off the posture"
    assert r["trips"] == [], r["trips"]
    assert r["max_dq"] < 1.0, f"joint speed {r['max_dq']:.2f} rad/s while re-engaging"
    assert r["engaging_seen"] and not r["engaging_end"]
    assert r["err"] < 0.02, f"held joints {r['err']:.3f} rad off the posture 4 s after the reset"


def test_without_soft_engagement_the_same_reset_snaps_the_arm() -> None:
    # the fact the soft engagement exists for: full PD gains on a drifted arm trip J4's limit
    r = _estop_then_reset(TickSettings(engage_s=0.0))
    assert r["max_dq"] > 3.0


@pytest.mark.parametrize("bad", [-1.0, float("nan"), float("inf")])
def test_engage_time_must_be_finite_and_not_negative(bad: float) -> None:
    with pytest.raises(ValueError, match="engage_s"):
        TickSettings(engage_s=bad)
