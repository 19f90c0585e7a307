"""The viser subject display: starts in the server process, reports its real port, shows the
ellipse and both dots with nothing else in view, follows θ, P, P_des and the message."""

from __future__ import annotations

import math
import socket
import time

import numpy as np
import pytest

from backend.api.viser_scene import BLUE, RED, SceneSample, SubjectScene, ellipse_points, theta_wxyz
from core.telemetry import FIELDS
from tests.api.conftest import Server


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def test_theta_rotation_turns_u_towards_v() -> None:
    # rotating +y (u) by θ about +x must give (0, cos θ, sin θ): counter-clockwise as seen from +x
    w, x, y, z = theta_wxyz(math.radians(30))
    q = np.array([w, x, y, z])
    v = np.array([0.0, 1.0, 0.0])
    qv = np.concatenate([[0.0], v])

    def mul(a: np.ndarray, b: np.ndarray) -> np.ndarray:
        return np.array([a[0] * b[0] - a[1:] @ b[1:], *(a[0] * b[1:] + b[0] * a[1:] + np.cross(a[1:], b[1:]))])

    r = mul(mul(q, qv), q * np.array([1, -1, -1, -1]))[1:]
    np.testing.assert_allclose(r, [0.0, math.cos(math.radians(30)), math.sin(math.radians(30))], atol=1e-12)


def test_ellipse_points_lie_on_the_ellipse() -> None:
    p = ellipse_points(0.15, 0.06, 64)
    assert p.shape == (64, 3) and np.all(p[:, 0] == 0.0)
    np.testing.assert_allclose((p[:, 1] / 0.15) ** 2 + (p[:, 2] / 0.06) ** 2, 1.0)


def test_scene_rejects_bad_parameters() -> None:
    with pytest.raises(ValueError, match="rate_hz"):
        SubjectScene("127.0.0.1", 0, lambda: None, rate_hz=100)
    with pytest.raises(ValueError, match="semi-axes"):
        SubjectScene("127.0.0.1", 0, lambda: None, a_m=0.05, b_m=0.1)


def test_scene_shows_only_ellipse_and_two_dots_and_follows_the_sample() -> None:
    scene = SubjectScene("127.0.0.1", free_port(), lambda: None)
    scene.start()
    try:
        assert scene.server.scene.world_axes.visible is False
        assert tuple(scene._ellipse.color) == BLUE and tuple(scene._p_des.color) == BLUE
        assert tuple(scene._p.color) == RED
        scene.apply(SceneSample(theta_rad=math.radians(40), p_m=(0.1, 0.02), p_des_m=(0.05, -0.03), message="Rest"))
        np.testing.assert_allclose(scene._ellipse.wxyz, theta_wxyz(math.radians(40)))
        assert tuple(scene._p.position)[1:] == pytest.approx((0.1, 0.02))
        assert tuple(scene._p_des.position)[1:] == pytest.approx((0.05, -0.03))
        assert scene._p.visible and scene._label.visible and scene._label.text == "Rest"
        scene.apply(SceneSample(theta_rad=None, p_m=None, p_des_m=None, message=None))
        assert scene._label.visible is False
    finally:
        scene.stop()


def test_server_starts_the_scene_and_status_reports_its_real_port(make_sqlite_server) -> None:
    with socket.socket() as blocker:
        blocker.bind(("127.0.0.1", 0))
        blocker.listen(1)
        taken = int(blocker.getsockname()[1])
        with make_sqlite_server(viser_port=taken) as srv:
            st = srv.client.get("/api/status", headers=srv.headers()).json()
            scene = srv.app.state.scene
            assert st["viser"]["enabled"] is True
            assert st["viser"]["port"] == scene.server.get_port() != taken  # viser moved on
            assert st["viser"]["url"] == f"http://127.0.0.1:{st['viser']['port']}/"
            srv.client.post("/api/trials", json={"weights": [1, 5, 3, 5]}, headers=srv.headers())
            srv.advance(1.0)
            srv.client.post("/api/display", json={"message": "Get ready"}, headers=srv.headers())
            srv.live.pump_once()
            scene.apply(scene.source())  # what the feeder thread does every period
            row = srv.fake.latest()
            p = FIELDS["p_m"]
            assert tuple(scene._p.position)[1:] == pytest.approx(tuple(row[p]))
            assert scene._label.text == "Get ready"


def test_status_viser_disabled_with_port_zero(server: Server) -> None:
    assert server.client.get("/api/status", headers=server.headers()).json()["viser"]["enabled"] is False


def test_share_tunnel_requests_are_refused(monkeypatch) -> None:
    import viser
    from viser import _messages

    asked: list[int] = []
    # no network here: viser's own request would fail anyway, so spy on whether it is made
    monkeypatch.setattr(viser.ViserServer, "request_share_url", lambda self, *a, **k: asked.append(1))
    scene = SubjectScene("127.0.0.1", free_port(), lambda: None)
    scene.start()
    try:
        server = scene.server
        handlers = server._websock_server._incoming_handlers[_messages.ShareUrlRequest]
        for handler in handlers:  # what a connected client's ShareUrlRequest triggers
            handler(0, _messages.ShareUrlRequest())
        time.sleep(0.3)  # viser runs its handler on a pool thread
        assert asked == []
        assert server._share_tunnel is None
        assert server.request_share_url() is None and asked == []
    finally:
        scene.stop()


def test_viser_binds_to_loopback_even_when_the_console_listens_everywhere(make_sqlite_server) -> None:
    with make_sqlite_server(viser_port=free_port(), host="0.0.0.0") as srv:
        assert srv.app.state.scene.server.get_host() == "127.0.0.1"
