"""Websocket /ws/live: auth, frame rate and content, control messages, slow clients."""

from __future__ import annotations

import asyncio
import json
import time

import pytest
from starlette.websockets import WebSocketDisconnect

from backend.api.ws import Mailbox
from tests.api.conftest import FakeRtClient, Server


def receive_until(ws, kind: str, limit: int = 200) -> dict:
    for _ in range(limit):
        m = ws.receive_json()
        if m["type"] == kind:
            return m
    raise AssertionError(f"no {kind!r} message within {limit}")


def test_connection_without_valid_token_is_closed_4401(server: Server) -> None:
    for url in ("/ws/live", "/ws/live?token=nonsense", "/ws/live?token=mys_revoked"):
        with server.client.websocket_connect(url) as ws, pytest.raises(WebSocketDisconnect) as exc:
            ws.receive_json()
        assert exc.value.code == 4401


def test_hello_then_frames_with_the_documented_fields(server: Server) -> None:
    tok = server.token()
    server.client.post("/api/trials", json={"weights": [1, 5, 3, 5]}, headers={"Authorization": f"Bearer {tok}"})
    server.advance(2.0)
    with server.client.websocket_connect(f"/ws/live?token={tok}") as ws:
        hello = ws.receive_json()
        assert hello == {"type": "hello", "user": "admin", "role": "admin", "rate_hz": 30.0}
        f = receive_until(ws, "telemetry")
    for key in ("t_s", "theta_deg", "theta_hat_deg", "J", "J_f", "activations", "p_m", "p_des_m", "ellipse",
                "converged", "convergence", "trial", "safety", "rt"):
        assert key in f
    assert len(f["activations"]) == 4 and len(f["p_m"]) == 2 and len(f["p_des_m"]) == 2
    assert f["t_s"] == pytest.approx(2.0, abs=1e-3)
    assert f["trial"]["id"] == 1 and f["trial"]["status"] == "running" and f["trial"]["weights"] == [1, 5, 3, 5]
    assert f["ellipse"]["a_m"] == 0.15 and f["ellipse"]["b_m"] == 0.06
    assert f["safety"] == {"estop": False, "estop_reason": None, "flags": [], "fault": None}
    assert f["rt"]["lateness_p99_us"] == 80.0


@pytest.mark.parametrize("rate_hz", [30.0, 10.0])
def test_frames_arrive_at_about_the_configured_rate(make_sqlite_server, rate_hz: float) -> None:
    with make_sqlite_server(fake=FakeRtClient(), ws_rate_hz=rate_hz) as srv:  # wall-clock fake
        with srv.client.websocket_connect(f"/ws/live?token={srv.token()}") as ws:
            receive_until(ws, "telemetry")
            t0 = time.monotonic()
            n = 0
            while time.monotonic() - t0 < 2.0:
                if ws.receive_json()["type"] == "telemetry":
                    n += 1
        rate = n / (time.monotonic() - t0)
    assert 0.5 * rate_hz <= rate <= 1.3 * rate_hz, rate


def test_rate_above_60_hz_is_refused() -> None:
    from pydantic import ValidationError

    from backend.settings import Settings

    with pytest.raises(ValidationError, match="ws_rate_hz"):
        Settings(ws_rate_hz=61)


def test_control_messages_ack_like_their_rest_twins(server: Server) -> None:
    tok = server.token()
    h = {"Authorization": f"Bearer {tok}"}
    tid = server.client.post("/api/trials", json={"weights": [1, 5, 3, 5]}, headers=h).json()["id"]
    with server.client.websocket_connect(f"/ws/live?token={tok}") as ws:
        ws.send_json({"type": "set_weights", "id": "a1", "priorities": {
            "lateral_deltoid": "high", "anterior_deltoid": "low", "biceps_brachii": "low", "pectoralis_major": "medium"}})
        ack = receive_until(ws, "ack")
        assert ack == {"type": "ack", "request": "set_weights", "id": "a1", "trial_id": tid, "weights": [5, 1, 1, 3]}
        ws.send_json({"type": "set_weights", "weights": [1, -1, 1, 1]})
        err = receive_until(ws, "error")
        assert err["field"] == "weights" and ">= 0" in err["error"] and err["status"] == 422
        ws.send_json({"type": "stop"})
        ack = receive_until(ws, "ack")
        assert ack["request"] == "stop" and ack["status"] == "stopped"
        ws.send_json({"type": "stop"})
        err = receive_until(ws, "error")
        assert err["status"] == 409 and "no trial" in err["error"]
        ws.send_json({"type": "estop"})
        ack = receive_until(ws, "ack")
        assert ack["request"] == "estop" and ack["estop"] is True
    assert server.client.get(f"/api/trials/{tid}", headers=h).json()["weight_changes"][0]["weights"] == [5, 1, 1, 3]
    server.live.pump_once()  # the e-stop's audit entry is stored by the pump, after delivery
    actions = [a["action"] for a in server.client.get("/api/audit", headers=h).json()["items"]]
    assert {"trial.weights", "trial.stop", "estop"} <= set(actions)
    assert server.client.post("/api/trials", json={"weights": [1, 5, 3, 5]}, headers=h).status_code == 409


def test_malformed_messages_get_an_error_frame_and_the_connection_stays(server: Server) -> None:
    with server.client.websocket_connect(f"/ws/live?token={server.token()}") as ws:
        for bad, field in (("not json", None), ("[1, 2]", "type"), ('{"type": "fly"}', "type"),
                           ('{"no": "type"}', "type"), ('{"type": "stop", "trial_id": "x"}', "trial_id"),
                           ('{"type": "set_weights", "weights": [1, 2, 3], "extra": 1}', "weights"),
                           ('{"type": "set_weights", "colour": "red"}', "colour")):
            ws.send_text(bad)
            err = receive_until(ws, "error")
            assert err["field"] == field, (bad, err)
            assert err["error"]
        ws.send_json({"type": "ping", "id": 7})
        assert receive_until(ws, "pong")["id"] == 7
        assert receive_until(ws, "telemetry")["type"] == "telemetry"


def test_observers_get_error_frames_for_control(server: Server) -> None:
    obs = server.add_user("screen", "observer")
    tok = obs["Authorization"].split()[1]
    with server.client.websocket_connect(f"/ws/live?token={tok}") as ws:
        assert ws.receive_json()["role"] == "observer"
        for msg in ({"type": "estop"}, {"type": "stop"}, {"type": "set_weights", "weights": [1, 1, 1, 1]}):
            ws.send_json(msg)
            err = receive_until(ws, "error")
            assert err["status"] == 403 and "read-only" in err["error"]
        receive_until(ws, "telemetry")
    assert server.fake.estop is False


def test_a_revoked_token_cannot_send_control_messages(server: Server) -> None:
    h = server.headers()
    created = server.client.post("/api/tokens", json={"name": "bot"}, headers=h).json()
    with server.client.websocket_connect(f"/ws/live?token={created['token']}") as ws:
        receive_until(ws, "telemetry")
        server.client.delete(f"/api/tokens/{created['id']}", headers=h)
        ws.send_json({"type": "estop"})
        assert receive_until(ws, "error")["status"] == 401
    assert server.fake.estop is False


def test_mailbox_keeps_only_the_latest_frame_and_all_replies() -> None:
    async def run() -> list[str]:
        mb = Mailbox()
        for i in range(100):
            mb.put_frame(f"frame{i}")
        mb.put_reply("ack1")
        mb.put_reply("ack2")
        got = [await mb.get(), await mb.get(), await mb.get()]
        assert mb.frames_dropped == 99
        waiter = asyncio.ensure_future(mb.get())
        await asyncio.sleep(0)
        assert not waiter.done()
        mb.put_frame("late")
        got.append(await waiter)
        return got

    assert asyncio.run(run()) == ["ack1", "ack2", "frame99", "late"]


def test_a_client_that_never_reads_loses_frames_and_holds_up_no_one(server: Server) -> None:
    from backend.api.ws import Broadcaster

    async def run() -> None:
        bc = Broadcaster(server.live, 30.0)
        slow, fast = Mailbox(), Mailbox()
        bc.add(slow)
        bc.add(fast)
        seqs = []
        for _ in range(50):
            bc.tick()  # synchronous: it cannot wait for any client
            seqs.append(json.loads(await fast.get())["seq"])
        assert seqs == list(range(1, 51))  # the reading client got every frame
        assert slow.frames_dropped == 49
        assert json.loads(await slow.get())["seq"] == 50  # the other one only the newest

    asyncio.run(run())
