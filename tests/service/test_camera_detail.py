"""The camera's line in /health says what the camera accepted and what was skipped."""

from __future__ import annotations

from alice.service.robot import camera_detail
from alice.vision.camera import CameraHealth, CameraState
from alice.vision.camera_controls import CameraControls


def test_the_detail_names_state_reopens_bad_buffers_and_the_accepted_controls() -> None:
    controls = CameraControls(
        fourcc="MJPG",
        raw=True,
        auto_exposure=False,
        exposure_ms=10.0,
        auto_white_balance=True,
        white_balance_k=None,
        gain=None,
        refused=("gain 200 asked, camera kept 64",),
    )
    cam = CameraHealth(CameraState.OK, 12.0, 300, 1, "", bad_frames=3)
    detail = camera_detail(cam, controls)
    assert detail.startswith("ok, 1 reopens, 3 bad buffers skipped; MJPG (decoded by alice)")
    assert "exposure 10 ms" in detail and "white balance auto" in detail
    assert detail.endswith("not as asked: gain 200 asked, camera kept 64")


def test_a_simulated_camera_has_no_controls_and_no_bad_buffers_line() -> None:
    cam = CameraHealth(CameraState.STALE, None, 0, 0, "")
    assert camera_detail(cam, None) == "stale, 0 reopens"
