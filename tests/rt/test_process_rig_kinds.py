"""A rig kind registered at run time (hardware.registry.register, the extending guide's way of
adding a robot) reaches the spawned RT process: the real tick runs a trial there on the 3-joint
planar test arm of tests/test_seams.py, and the ring's rows are that arm's (3 joints each). A kind
the child could not import (a lambda factory) is refused before anything is spawned, by name."""

from __future__ import annotations

import time
from typing import Any

import numpy as np
import pytest

from backend.rt.process import RtClient
from core import telemetry
from hardware import registry
from hardware.registry import RigKind
from tests.test_seams import PLANAR_SETTINGS, make_planar_rig

pytestmark = pytest.mark.timeout(240)


@pytest.fixture
def planar_kind() -> Any:
    registry.register(RigKind("planar3", make_planar_rig, n_joints=3, help="planar 3-link test arm"))
    yield
    registry.unregister("planar3")


def _events_until(client: RtClient, kind: str, timeout_s: float) -> list[dict[str, Any]]:
    got: list[dict[str, Any]] = []
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        got.extend(client.poll_events())
        if any(e["type"] == kind for e in got):
            return got
        time.sleep(0.05)
    raise AssertionError(f"no {kind!r} event in {timeout_s} s; got {[e['type'] for e in got]}")


def test_a_kind_registered_at_run_time_runs_in_the_rt_process(planar_kind: None) -> None:
    assert [k.name for k in registry.runtime_kinds()] == ["planar3"]
    # the test arm integrates its dynamics in Python at 2 kHz inside read(): not a real-time
    # driver, so its deadlines do not count here (no overrun e-stop), and it runs at half speed
    # (a simulated rig may) so that a loaded machine's late passes stay small; the robot
    # period's block
    client = RtClient("planar3", realtime=False, overrun_limit_ticks=0, block=4, time_scale=0.5,
                      **PLANAR_SETTINGS)
    assert client.layout == telemetry.layout(3, 0)
    client.start()
    try:
        ack = client.send({"type": "start_trial", "config": {
            "trial_id": 7, "weights": [1, 5, 3, 5], "max_duration_s": 2.0, "stop_on_convergence": False}},
            timeout_s=10.0)
        assert ack["ok"], ack
        events = _events_until(client, "trial_ended", 60.0)
        rows, _, lost = client.read_new(0)
    finally:
        client.shutdown()
    end = next(e for e in events if e["type"] == "trial_ended")
    faults = [e for e in events if e["type"] in ("fault", "estop", "safety")]
    assert end["trial_id"] == 7 and end["status"] == "completed", (end["status"], faults)
    assert end["result"]["telemetry"]["n_joints"] == 3
    lay = client.layout
    assert rows.shape[1] == telemetry.ROW_WIDTH - 3 and lost == 0
    mine = rows[rows[:, lay.fields["trial_id"].start] == 7]
    q = mine[:, lay.fields["q_rad"].start:lay.fields["q_rad"].stop]
    assert q.shape[1] == 3 and len(mine) > 1000  # 2 s at 2 kHz, less what the ring rolled over
    assert np.isfinite(q).all() and np.ptp(q, axis=0).min() > 1e-3  # the hand moved every joint
    assert np.isfinite(mine[:, lay.fields["J"].start]).all()


def test_a_kind_the_rt_process_cannot_import_is_refused_by_name() -> None:
    registry.register(RigKind("lambdarig", lambda clock=None: make_planar_rig(clock), n_joints=3))
    try:
        with pytest.raises(ValueError, match=r"rig kind 'lambdarig' was registered with a factory the RT "
                                             r"process cannot import .*'module:function'"):
            RtClient("lambdarig", realtime=False, **PLANAR_SETTINGS)
        # another rig is not held back by it (the child does not need that kind)
        RtClient("sim", realtime=False)
    finally:
        registry.unregister("lambdarig")
