"""``GET /frame/overlay``: the box a viewer draws over a forwarded (undrawn) camera JPEG."""

from __future__ import annotations

import json

import httpx
from pydantic import SecretStr

from alice.api.models import ApiSettings
from alice.control import JpegFrame
from tests.api.test_api import TOKEN, FakeRobot, serve_in_thread


class ForwardingRobot(FakeRobot):
    """A robot whose telemetry forwards the camera's JPEG: the box travels beside it."""

    def __init__(self) -> None:
        super().__init__()
        self.frame: JpegFrame | None = None

    def latest_jpeg(self) -> JpegFrame | None:
        return self.frame


def test_the_overlay_of_the_newest_frame_and_404_before_any() -> None:
    robot = ForwardingRobot()
    settings = ApiSettings(port=0, token=SecretStr(TOKEN), snapshot_max_age_s=0.0)
    server, thread = serve_in_thread(robot, settings)
    try:
        url = f"http://127.0.0.1:{server.bound_port}/frame/overlay"
        none_yet = httpx.get(url)
        assert none_yet.status_code == 404 and "no frame" in none_yet.json()["detail"]
        assert httpx.get(url.replace("/frame/overlay", "/frame.jpg")).status_code == 404
        robot.frame = JpegFrame(
            7, 1.5, b"\xff\xd8\xff\xd9", False, (300.0, 220.0, 40.0, 44.0), False, "sarsa"
        )
        got = httpx.get(url)
        assert got.status_code == 200
        assert got.json() == {
            "seq": 7,
            "overlay_drawn": False,
            "box_px": [300.0, 220.0, 40.0, 44.0],
            "target_lost": False,
            "label": "sarsa",
        }
        jpeg = httpx.get(url.replace("/frame/overlay", "/frame.jpg"))
        assert jpeg.headers["content-type"] == "image/jpeg" and jpeg.content == b"\xff\xd8\xff\xd9"
        assert json.loads(jpeg.headers["x-alice-overlay"]) == got.json()  # the same frame's box
        robot.frame = JpegFrame(8, 1.6, b"\xff\xd8\xff\xd9", True, None, True, "")
        assert httpx.get(url).json()["box_px"] is None
    finally:
        server.should_exit = True
        thread.join(timeout=30)
