"""The daemon's target stage on real rendered frames, and the pose history."""

from __future__ import annotations

import pytest

from alice.clock import ManualClock
from alice.control import ControlRejectedError, Region
from alice.messages import Frame
from alice.service.settings import VisionSettings
from alice.service.target_stage import TargetStage
from alice.sim.sim_camera import SimCamera, SimCameraSettings


class Scene:
    """A SimCamera whose pose and target position the test sets (camera pixels)."""

    def __init__(self) -> None:
        self.pose = (0.0, 0.0)
        self.target = (0.0, 0.0)
        self.camera = SimCamera(
            lambda: self.pose, lambda: self.target, SimCameraSettings(), ManualClock()
        )

    def frame(self) -> Frame:
        return self.camera.read()


def test_no_template_means_no_target() -> None:
    stage = TargetStage(VisionSettings())
    assert not stage.has_template
    assert stage.locate(Scene().frame()) is None


def test_locks_on_the_centre_and_follows_the_target() -> None:
    scene = Scene()
    stage = TargetStage(VisionSettings())
    region = stage.lock_on_frame(scene.frame(), None)
    assert (region.w_px, region.h_px) == (32, 40)  # centred default box
    assert (region.x_px, region.y_px) == ((640 - 32) // 2, (480 - 40) // 2)
    # The target 40 px right and 24 px up of the view's centre (camera pixels): at
    # decimation 4 the offset is (10, 6) processed pixels, x right / y up.
    scene.target = (40.0, 24.0)
    target = stage.locate(scene.frame())
    assert target is not None and not target.lost
    assert target.offset_px == pytest.approx((10.0, 6.0), abs=0.5)
    stage.configure(2, "ssd")
    target = stage.locate(scene.frame())
    assert target is not None and target.width_px == 320
    assert target.offset_px == pytest.approx((20.0, 12.0), abs=0.5)


def test_grey_level_locator_finds_it_too() -> None:
    scene = Scene()
    stage = TargetStage(VisionSettings(locator="grey"))
    stage.lock_on_frame(scene.frame(), None)
    scene.target = (-32.0, 16.0)
    target = stage.locate(scene.frame())
    assert target is not None
    assert target.offset_px == pytest.approx((-8.0, 4.0), abs=1.5)


def test_lock_on_without_a_frame_or_outside_it_is_rejected() -> None:
    stage = TargetStage(VisionSettings())
    with pytest.raises(ControlRejectedError, match="no camera frame"):
        stage.lock_on_frame(None, None)
    with pytest.raises(ControlRejectedError, match="inside the 640×480 frame"):
        stage.lock_on_frame(Scene().frame(), Region(x_px=620, y_px=0, w_px=40, h_px=40))
    assert not stage.has_template
