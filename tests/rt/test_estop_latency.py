"""E-stop on the real RT process (simulated rig, real time): the first robot cycle after the
command is applied commands gravity support only, and the trial ends there.

Measured from the telemetry ring, which carries every sample's joint angles and torques."""

from __future__ import annotations

import time

import numpy as np
import pytest

from core.telemetry import FIELDS, SafetyFlag

pytestmark = [pytest.mark.slow, pytest.mark.filterwarnings("ignore::UserWarning")]


def test_estop_reaches_the_safe_state_within_one_robot_cycle() -> None:
    from backend.rt.process import RtClient
    from hardware.wam.model import WamModel

    model = WamModel()
    client = RtClient(rig="sim", time_scale=1.0, block=4)
    client.start()
    try:
        ack = client.send({"type": "start_trial", "config": {
            "trial_id": 5, "weights": [1, 5, 3, 5], "max_duration_s": 60, "stop_on_convergence": False}})
        assert ack["ok"], ack
        cursor = 0
        time.sleep(1.5)  # real time: the loop is paced by the wall clock in its own process
        _, cursor, _ = client.read_new(cursor)
        t0 = time.perf_counter()
        ack = client.send({"type": "estop", "reason": "latency test"})
        latency_s = time.perf_counter() - t0
        assert ack["ok"]
        time.sleep(0.3)
        rows, cursor, lost = client.read_new(cursor)
        assert lost == 0
        flags = rows[:, FIELDS["flags"].start].astype(int)
        hit = np.flatnonzero(flags & int(SafetyFlag.ESTOP))
        assert hit.size
        first = int(hit[0])
        # the e-stop row starts a robot cycle: the pass begins with the robot I/O
        q = rows[first, FIELDS["q_rad"]]
        tau = rows[first, FIELDS["tau_nm"]]
        np.testing.assert_allclose(tau, model.gravity(q), atol=1e-6)
        before = rows[:first]
        trial_rows = before[before[:, FIELDS["trial_id"].start] == 5]
        assert trial_rows.shape[0] == first, "no trial sample after the e-stop"
        assert rows[first, FIELDS["trial_id"].start] == 0
        # under PD the torques differ from gravity support (J3, J4 are held)
        q0, tau0 = trial_rows[-1, FIELDS["q_rad"]], trial_rows[-1, FIELDS["tau_nm"]]
        assert np.abs(tau0 - model.gravity(q0)).max() > 1e-4
        # command round trip (server -> RT -> applied -> ack) is a few loop passes at most
        assert latency_s < 0.5, latency_s
        refused = client.send({"type": "start_trial", "config": {"trial_id": 6, "weights": [1, 1, 1, 1]}})
        assert not refused["ok"] and "e-stop" in refused["error"]
        assert client.send({"type": "reset"})["ok"]
        time.sleep(0.2)
        assert client.send({"type": "status"})["status"]["trial"] is None
    finally:
        client.shutdown()


def test_estop_word_is_latched_within_a_few_robot_cycles_even_behind_a_busy_channel() -> None:
    """The e-stop word bypasses the command channel: acknowledged within a few 2 ms passes while
    a command holds the channel, and the first e-stop row commands gravity support only."""
    from backend.rt.process import RtClient
    from hardware.wam.model import WamModel

    model = WamModel()
    client = RtClient(rig="sim", time_scale=1.0, block=4)
    client.start()
    try:
        ack = client.send({"type": "start_trial", "config": {
            "trial_id": 8, "weights": [1, 5, 3, 5], "max_duration_s": 60, "stop_on_convergence": False}})
        assert ack["ok"], ack
        time.sleep(1.0)
        _, cursor, _ = client.read_new(0)
        assert client._channel is not None
        with client._channel._lock:  # a command in flight
            t0 = time.perf_counter()
            assert client.latch_estop("word latency test", timeout_s=1.0)
            latency_s = time.perf_counter() - t0
        # a generous bound (a loaded 2-core CI machine), while the channel is still held: the
        # fact tested is that the word does not wait for the command in flight
        assert latency_s < 0.5, latency_s
        time.sleep(0.2)
        rows, cursor, lost = client.read_new(cursor)
        flags = rows[:, FIELDS["flags"].start].astype(int)
        hit = np.flatnonzero(flags & int(SafetyFlag.ESTOP))
        assert hit.size and lost == 0
        first = int(hit[0])
        np.testing.assert_allclose(rows[first, FIELDS["tau_nm"]], model.gravity(rows[first, FIELDS["q_rad"]]),
                                   atol=1e-6)
        status = client.send({"type": "status"})["status"]
        assert status["estop"] and status["trial"] is None and "word latency test" in status["estop_reason"]
    finally:
        client.shutdown()
