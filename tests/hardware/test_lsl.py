"""Lab Streaming Layer adapters, confined to this machine.

liblsl reads its configuration once, when it starts, so the LSL work runs in a subprocess whose
``LSLAPICFG`` points at a config in a temp dir: IPv6 off, resolve scope ``machine``, known peer
127.0.0.1, and a session id of its own so no other LSL stream on this machine is seen. The
subprocess prints one JSON object with what it observed; the tests below check it.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import textwrap
import uuid
from pathlib import Path

import numpy as np
import pytest

pytestmark = pytest.mark.timeout(120)

REPO = Path(__file__).resolve().parents[2]

SCRIPT = textwrap.dedent(
    r"""
    import json, sys, time, uuid
    import numpy as np
    out = {}
    try:
        import pylsl
    except Exception as exc:
        print(json.dumps({"skip": f"pylsl/liblsl unavailable: {exc}"}))
        sys.exit(0)
    from core.errors import DeviceError
    from hardware.interfaces import IoStatus
    from hardware.lsl import LslEmgInlet, LslTelemetryOutlet, TELEMETRY_CHANNELS
    from core.telemetry import FIELDS, ROW_WIDTH

    tag = uuid.uuid4().hex[:8]

    def drain(source, n, timeout_s=10.0):
        parts, statuses, got = [], [], 0
        deadline = time.monotonic() + timeout_s
        while got < n and time.monotonic() < deadline:
            st, x = source.read()
            statuses.append(int(st))
            if len(x):
                parts.append(x); got += len(x)
            if st == IoStatus.FAULT:
                break
            time.sleep(0.005)
        data = np.concatenate(parts) if parts else np.empty((0, source.n_channels))
        return statuses, data

    # 1. EMG round trip: a known float32 chunk, channels chosen by label, out of order.
    info = pylsl.StreamInfo(f"emg-{tag}", "EMG", 4, 2000.0, pylsl.cf_float32, f"src-{tag}")
    info.set_channel_labels(["c1", "c2", "c3", "c4"])
    emg_out = pylsl.StreamOutlet(info)
    inlet = LslEmgInlet(name=f"emg-{tag}", channels=("c3", "c1"), expected_rate_hz=2000.0,
                        resolve_timeout_s=5.0)
    inlet.start()
    out["rate"] = inlet.sample_rate_hz
    out["n_channels"] = inlet.n_channels
    chunk = (np.arange(1000 * 4, dtype=np.float32).reshape(1000, 4) - 1500.0) * np.float32(1e-6)
    emg_out.push_chunk(chunk[:600])
    emg_out.push_chunk(chunk[600:])
    statuses, data = drain(inlet, 1000)
    out["emg_statuses"] = sorted(set(statuses))
    out["emg_exact"] = bool(np.array_equal(data, chunk[:, [2, 0]].astype(np.float64)))
    out["emg_shape"] = list(data.shape)
    out["gaps_contiguous"] = inlet.stats["gaps"]

    # 2. A hole in the sender's time stamps is counted as a gap. The stamps go on from the last
    # one read (the round trip's were taken at push time: the drain's wall time since then,
    # over 20 ms on a loaded machine, would be a second gap).
    t0 = float(inlet.last_timestamps[-1]) + 1.0 / 2000.0
    emg_out.push_chunk(chunk[:10], [t0 + i / 2000.0 for i in range(10)])
    emg_out.push_chunk(chunk[:10], [t0 + 1.0 + i / 2000.0 for i in range(10)])
    drain(inlet, 20)
    out["gaps_after_hole"] = inlet.stats["gaps"]

    # 3. Stream loss -> FAULT with a reason.
    del emg_out
    statuses, _ = drain(inlet, 10**9, timeout_s=15.0)
    out["lost_status"] = statuses[-1] if statuses else None
    out["lost_reason"] = inlet.fault_reason()
    inlet.stop()

    # 4. Rate mismatch refused; absent stream named.
    slow = pylsl.StreamOutlet(pylsl.StreamInfo(f"slow-{tag}", "EMG", 2, 1000.0, pylsl.cf_float32, f"slow-{tag}"))
    try:
        LslEmgInlet(name=f"slow-{tag}", expected_rate_hz=2000.0).start()
        out["mismatch"] = None
    except DeviceError as exc:
        out["mismatch"] = str(exc)
    try:
        LslEmgInlet(name=f"absent-{tag}", resolve_timeout_s=0.3).start()
        out["absent"] = None
    except DeviceError as exc:
        out["absent"] = str(exc)
    del slow

    # 5. Telemetry outlet -> a plain pylsl inlet: values, labels, rate.
    tel = LslTelemetryOutlet(name=f"MyoSeek-{tag}", source_id=f"tel-{tag}", rate_hz=2000.0)
    found = pylsl.resolve_byprop("name", f"MyoSeek-{tag}", minimum=1, timeout=5.0)
    tin = pylsl.StreamInlet(found[0])
    full = tin.info(timeout=5.0)
    tin.open_stream(timeout=5.0)
    rows = np.zeros((50, ROW_WIDTH))
    rows[:, FIELDS["act_v"]] = np.arange(50)[:, None] * 0.01 + np.arange(4) * 0.1
    rows[:, FIELDS["J"]] = 0.002
    rows[:, FIELDS["J_f"]] = 0.0019
    rows[:, FIELDS["theta_rad"]] = 0.6
    rows[:, FIELDS["theta_hat_rad"]] = 0.55
    rows[:, FIELDS["p_m"]] = [0.1, -0.05]
    rows[:, FIELDS["p_des_m"]] = [0.12, -0.04]
    rows[:, FIELDS["q_rad"]] = 9.0  # not published
    deadline = time.monotonic() + 5.0
    while not tel.have_consumers() and time.monotonic() < deadline:
        time.sleep(0.01)
    tel.push_rows(rows)
    got, deadline = [], time.monotonic() + 10.0
    while sum(len(g) for g in got) < 50 and time.monotonic() < deadline:
        x, ts = tin.pull_chunk(timeout=0.2, max_samples=100)
        if x:
            got.extend(x)
    out["tel_values"] = got
    out["tel_labels"] = full.get_channel_labels()
    out["tel_units"] = full.get_channel_units()
    out["tel_rate"] = full.nominal_srate()
    out["tel_count"] = full.channel_count()
    out["expected_labels"] = [c[0] for c in TELEMETRY_CHANNELS]
    print(json.dumps(out))
    """
)


@pytest.fixture(scope="module")
def lsl_run(tmp_path_factory) -> dict:
    tmp = tmp_path_factory.mktemp("lsl")
    cfg = tmp / "lsl_api.cfg"
    cfg.write_text(
        "[ports]\nIPv6 = disable\n\n"
        "[multicast]\nResolveScope = machine\n\n"
        f"[lab]\nKnownPeers = {{127.0.0.1}}\nSessionID = myoseek-test-{uuid.uuid4().hex[:8]}\n"
    )
    script = tmp / "lsl_probe.py"
    script.write_text(SCRIPT)
    env = dict(os.environ)
    env["LSLAPICFG"] = str(cfg)
    env["PYTHONPATH"] = str(REPO) + os.pathsep + env.get("PYTHONPATH", "")
    proc = subprocess.run(
        [sys.executable, str(script)],
        cwd=tmp,
        env=env,
        capture_output=True,
        text=True,
        timeout=100,
    )
    lines = [ln for ln in proc.stdout.splitlines() if ln.startswith("{")]
    if proc.returncode != 0 or not lines:
        pytest.fail(
            f"LSL probe failed (rc {proc.returncode}):\n{proc.stdout}\n{proc.stderr[-3000:]}"
        )
    result = json.loads(lines[-1])
    if "skip" in result:
        pytest.skip(result["skip"])
    assert "Configuration loaded from " + str(cfg) in proc.stderr, "liblsl did not load our config"
    return result


def test_emg_round_trip_bit_exact_by_label(lsl_run):
    assert lsl_run["rate"] == 2000.0
    assert lsl_run["n_channels"] == 2
    assert lsl_run["emg_shape"] == [1000, 2]
    assert lsl_run["emg_exact"]
    assert lsl_run["emg_statuses"] == [0]  # IoStatus.OK only
    assert lsl_run["gaps_contiguous"] == 0


def test_time_stamp_hole_counted_as_gap(lsl_run):
    assert lsl_run["gaps_after_hole"] == 1


def test_stream_loss_is_a_fault(lsl_run):
    assert lsl_run["lost_status"] == 2  # IoStatus.FAULT
    assert "lost" in lsl_run["lost_reason"]


def test_rate_mismatch_refused(lsl_run):
    assert lsl_run["mismatch"] is not None
    assert "1000.000 Hz" in lsl_run["mismatch"] and "2000.000 Hz" in lsl_run["mismatch"]


def test_absent_stream_named(lsl_run):
    assert lsl_run["absent"] is not None and "absent-" in lsl_run["absent"]


def test_telemetry_outlet_publishes_loop_signals(lsl_run):
    labels = lsl_run["tel_labels"]
    assert lsl_run["tel_count"] == 12
    assert lsl_run["tel_rate"] == 2000.0
    assert labels == lsl_run["expected_labels"]
    assert labels[:4] == [
        "act_lateral_deltoid",
        "act_anterior_deltoid",
        "act_biceps_brachii",
        "act_pectoralis_major",
    ]
    assert lsl_run["tel_units"][6] == "rad" and lsl_run["tel_units"][10] == "m"
    values = np.asarray(lsl_run["tel_values"])
    assert values.shape == (50, 12)
    k = np.arange(50)[:, None]
    assert np.array_equal(values[:, :4], k * 0.01 + np.arange(4) * 0.1)
    assert np.array_equal(
        values[:, 4:], np.tile([0.002, 0.0019, 0.6, 0.55, 0.1, -0.05, 0.12, -0.04], (50, 1))
    )


def test_inlet_parameters_validated():
    from hardware.lsl import LslEmgInlet

    with pytest.raises(ValueError, match="name or a stream_type"):
        LslEmgInlet(name=None, stream_type=None)
    with pytest.raises(ValueError, match="expected_rate_hz"):
        LslEmgInlet(expected_rate_hz=0.0)
    with pytest.raises(ValueError, match="channels"):
        LslEmgInlet(channels=())
