"""Shared fixtures for vision tests: a rendered scene, a template cut from it, fake captures.

``FakeCapture`` stands in for a physical camera (this machine has none); everything else
in these tests is real OpenCV on real rendered frames.
"""

from __future__ import annotations

import threading
from collections.abc import Callable
from typing import Any

import numpy as np
import pytest

from alice.clock import ManualClock
from alice.sim.sim_camera import SimCamera, SimCameraSettings
from alice.vision.template import Region, Template, lock_on

# The template is cut around the target when the camera and the target are both at the
# scene origin: the target's centre is then the image centre (319.5, 239.5).
TEMPLATE_REGION = Region(300, 220, 40, 40)


def make_camera(**settings: Any) -> SimCamera:
    """A SimCamera whose pose and target are given per render call (callables unused)."""
    return SimCamera(
        lambda: (0.0, 0.0), lambda: (0.0, 0.0), SimCameraSettings(**settings), ManualClock()
    )


@pytest.fixture(scope="session")
def sim_camera() -> SimCamera:
    return make_camera()


@pytest.fixture(scope="session")
def template(sim_camera: SimCamera) -> Template:
    return lock_on(sim_camera.render((0.0, 0.0), (0.0, 0.0), 0.0), TEMPLATE_REGION)


class FakeCapture:
    """A scripted capture: serves ``frames`` then stalls, fails, or repeats the last one."""

    def __init__(self, frames: list[np.ndarray], after: str = "fail", fps: float = 0.0) -> None:
        self.frames = list(frames)
        self.after = after  # "fail" | "stall" | "repeat"
        self.fps = fps
        self.released = threading.Event()
        self._i = 0

    def read(self) -> tuple[bool, np.ndarray | None]:
        if self._i < len(self.frames):
            self._i += 1
            return True, self.frames[self._i - 1]
        if self.after == "repeat":
            return True, self.frames[-1].copy()
        if self.after == "stall":
            self.released.wait(10.0)  # a driver stuck in read(); returns only when released
            return False, None
        return False, None

    def get(self, prop_id: int) -> float:
        return self.fps

    def release(self) -> None:
        self.released.set()


def distinct_frames(n: int, start: int = 0) -> list[np.ndarray]:
    """``n`` small BGR frames that all differ from each other."""
    out = []
    for i in range(start, start + n):
        img = np.zeros((48, 64, 3), np.uint8)
        img[:, :, 0] = i % 256
        img[i % 48, :, 1] = 255
        out.append(img)
    return out


@pytest.fixture
def scripted_opener() -> Callable[[list[FakeCapture]], Callable[[], FakeCapture]]:
    """Build an opener returning the given captures in turn (then the last one again)."""

    def build(captures: list[FakeCapture]) -> Callable[[], FakeCapture]:
        calls = {"n": 0}

        def opener() -> FakeCapture:
            i = min(calls["n"], len(captures) - 1)
            calls["n"] += 1
            return captures[i]

        opener.calls = calls  # type: ignore[attr-defined]
        return opener

    return build


@pytest.fixture
def fake_capture() -> type[FakeCapture]:
    return FakeCapture


@pytest.fixture
def frames_factory() -> Callable[..., list[np.ndarray]]:
    return distinct_frames


@pytest.fixture
def camera_factory() -> Callable[..., SimCamera]:
    """Build a SimCamera with the given settings (noise, drift, blur…)."""
    return make_camera
