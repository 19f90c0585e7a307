"""The subject display: a viser scene of the ellipse, P_des (blue) and P (red).

viser runs its own server thread; :class:`SubjectScene` adds a feeder thread (not the control
loop, not the FastAPI event loop) that reads the latest telemetry row and the display message
at ``rate_hz`` (30-60 Hz; viser batches at 60 Hz) and moves the scene handles.

Geometry: the display plane (u right, v up, as the subject sees it, docs/INTERFACES.md) is
the scene's y-z plane (u -> +y, v -> +z); the camera sits on +x (the subject's side) looking
along -x with +z up, so +y is screen-right. The ellipse is drawn once and turned by θ about
+x (a rotation from +u towards +v, counter-clockwise as the subject sees it).
Nothing else is in view: no grid, no axes, GUI panel minimised, no logo or share button.
"""

from __future__ import annotations

import contextlib
import logging
import math
import threading
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np

log = logging.getLogger(__name__)

BLUE = (30, 90, 220)
RED = (220, 40, 40)
DOT_RADIUS_M = 0.012
LINE_THICKNESS_PX = 5.0  # screen units: a flat, evenly lit line
CAMERA_FOV_RAD = math.radians(40.0)
#: seen from here with that field of view the display spans ~0.45 m vertically: the ellipse at
#: any orientation (up to 0.3 m tall) plus the message above it
CAMERA_DISTANCE_M = 0.62
_DOT_X_M = 0.01  # dots a little in front of the curve (towards the camera)


@dataclass(frozen=True)
class SceneSample:
    """What the subject display shows now (display-plane metres, radians)."""

    theta_rad: float | None
    p_m: tuple[float, float] | None
    p_des_m: tuple[float, float] | None
    message: str | None


def ellipse_points(a_m: float, b_m: float, n: int = 96) -> np.ndarray:
    """Closed ellipse at θ = 0 in scene coordinates (n, 3): x = 0, y = u, z = v."""
    phi = np.linspace(0.0, 2.0 * np.pi, n, endpoint=False)
    return np.stack([np.zeros(n), a_m * np.cos(phi), b_m * np.sin(phi)], axis=1)


def theta_wxyz(theta_rad: float) -> tuple[float, float, float, float]:
    """Quaternion (w, x, y, z) of a rotation by θ about +x (turns +y towards +z)."""
    return (math.cos(theta_rad / 2.0), math.sin(theta_rad / 2.0), 0.0, 0.0)


def refuse_share_tunnels(server: Any) -> None:
    """Make ``server`` (a ``viser.ViserServer``) refuse public share-tunnel requests.

    viser 1.1 opens a public tunnel through an outside relay when any connected client sends a
    ``ShareUrlRequest``; the subject display has no authentication, so that would publish it
    to the internet. The handler is replaced by one that logs and ignores the request, and the
    server-side method is disabled too."""
    from viser import _messages

    ws = server._websock_server
    with contextlib.suppress(AssertionError, KeyError):
        ws.unregister_handler(_messages.ShareUrlRequest)

    def _refuse(client_id: Any, _msg: Any) -> None:
        log.warning("viser: share-tunnel request from client %s refused (the subject display is "
                    "not published; see docs on exposing it)", client_id)

    ws.register_handler(_messages.ShareUrlRequest, _refuse)

    def _no_share_url(*_args: Any, **_kwargs: Any) -> None:
        log.warning("viser: share URLs are disabled for the subject display")
        return None

    server.request_share_url = _no_share_url


class SubjectScene:
    """Owns the viser server and its feeder thread.

    ``source`` returns the current :class:`SceneSample` (or None when nothing is known yet);
    it is called from the feeder thread only.
    """

    def __init__(self, host: str, port: int, source: Callable[[], SceneSample | None],
                 a_m: float = 0.15, b_m: float = 0.06, rate_hz: float = 30.0) -> None:
        if not (30.0 <= rate_hz <= 60.0):
            raise ValueError(f"viser rate_hz must be in [30, 60] Hz, got {rate_hz}")
        if not (0 < b_m <= a_m):
            raise ValueError(f"ellipse semi-axes need 0 < b_m <= a_m, got a_m={a_m}, b_m={b_m}")
        self.host = host
        self.requested_port = port
        self.source = source
        self.a_m = a_m
        self.b_m = b_m
        self.period_s = 1.0 / rate_hz
        self.server: Any = None
        self.updates = 0
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None

    @property
    def port(self) -> int | None:
        """The port viser really listens on (it moves on if the requested one is taken)."""
        return None if self.server is None else int(self.server.get_port())

    def start(self) -> int:
        import viser

        # The (minimised) control panel cannot be removed in viser 1.1; a blank label leaves
        # only its small connection icon in the corner.
        server = viser.ViserServer(host=self.host, port=self.requested_port, label=" ", verbose=False)
        self.server = server
        refuse_share_tunnels(server)
        server.gui.configure_theme(show_logo=False, show_share_button=False, dark_mode=False,
                                   control_layout="floating")
        main_panel = getattr(server.gui, "main_panel", None)
        if main_panel is not None and hasattr(main_panel, "minimize"):
            main_panel.minimize()
        scene = server.scene
        scene.set_up_direction("+z")
        scene.world_axes.visible = False
        self._ellipse = scene.add_spline_catmull_rom(
            "/display/ellipse", ellipse_points(self.a_m, self.b_m), closed=True,
            thickness=LINE_THICKNESS_PX, thickness_units="screen", color=BLUE, segments=512,
        )
        self._p_des = scene.add_icosphere("/display/p_des", radius=DOT_RADIUS_M, color=BLUE,
                                          position=(_DOT_X_M, 0.0, 0.0), cast_shadow=False,
                                          receive_shadow=False)
        self._p = scene.add_icosphere("/display/p", radius=DOT_RADIUS_M, color=RED,
                                      position=(_DOT_X_M, 0.0, 0.0), cast_shadow=False,
                                      receive_shadow=False, visible=False)
        self._label = scene.add_label("/display/message", "", position=(0.02, 0.0, self.a_m + 0.025),
                                      font_screen_scale=3.0, anchor="bottom-center", visible=False)
        cam = server.initial_camera
        cam.position = (CAMERA_DISTANCE_M, 0.0, 0.0)
        cam.look_at = (0.0, 0.0, 0.0)
        cam.up = (0.0, 0.0, 1.0)
        cam.fov = CAMERA_FOV_RAD

        @server.on_client_connect
        def _(client: Any) -> None:
            client.camera.up_direction = (0.0, 0.0, 1.0)
            client.camera.fov = CAMERA_FOV_RAD
            client.camera.position = (CAMERA_DISTANCE_M, 0.0, 0.0)
            client.camera.look_at = (0.0, 0.0, 0.0)

        self._thread = threading.Thread(target=self._run, name="viser-feeder", daemon=True)
        self._thread.start()
        port = self.port
        assert port is not None
        return port

    def apply(self, sample: SceneSample | None) -> None:
        """Move the handles to ``sample`` (the feeder thread calls this every period)."""
        if sample is None:
            return
        if sample.theta_rad is not None and math.isfinite(sample.theta_rad):
            self._ellipse.wxyz = theta_wxyz(sample.theta_rad)
        if sample.p_des_m is not None and all(map(math.isfinite, sample.p_des_m)):
            self._p_des.position = (_DOT_X_M, sample.p_des_m[0], sample.p_des_m[1])
        if sample.p_m is not None and all(map(math.isfinite, sample.p_m)):
            self._p.position = (_DOT_X_M * 1.5, sample.p_m[0], sample.p_m[1])
            if not self._p.visible:
                self._p.visible = True
        msg = sample.message or ""
        if msg != self._label.text:
            self._label.text = msg
            self._label.visible = bool(msg)
        self.updates += 1

    def _run(self) -> None:
        while not self._stop.wait(self.period_s):
            try:
                self.apply(self.source())
            except Exception:
                log.exception("subject display: update failed")

    def stop(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=2.0)
        if self.server is not None:
            try:
                self.server.stop()
            except Exception:
                log.exception("subject display: viser did not stop cleanly")
            self.server = None
