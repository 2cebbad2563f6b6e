"""SimCapture and its fault switch, alone and behind the real OpenCvCamera supervision."""

from __future__ import annotations

import asyncio
import threading
import time
from pathlib import Path

import cv2
import numpy as np
import pytest

from alice.errors import DeviceError
from alice.sim.sim_camera import SimCamera, SimCameraSettings
from alice.sim.sim_capture import (
    SOURCE_TEXT,
    CameraFault,
    FaultReading,
    FaultSwitch,
    SimCapture,
    sim_capture_opener,
)
from alice.vision.acquisition import fourcc_text, grey_for
from alice.vision.camera import CameraState
from alice.vision.opencv_camera import OpenCvCamera, OpenCvCameraSettings

SETTINGS = SimCameraSettings(width_px=64, height_px=48, fps=100.0, scene_margin_px=16)


def noisy_camera() -> SimCamera:
    """Every frame differs (sensor noise at a random offset), as a real sensor's do."""
    settings = SETTINGS.model_copy(update={"noise_sigma": 3.0})
    return SimCamera(lambda: (0.0, 0.0), lambda: (0.0, 0.0), settings)


def say(path: Path, word: str) -> None:
    path.write_text(word, encoding="utf-8")
    time.sleep(0.02)  # longer than the switch's 10 ms look-up interval


def test_switch_reads_words_and_counts_changes(tmp_path: Path) -> None:
    path = tmp_path / "fault"
    switch = FaultSwitch(path)
    assert switch.current() == FaultReading(CameraFault.NONE, 0)  # no file: no fault
    say(path, "freeze\n")
    assert switch.current() == FaultReading(CameraFault.FREEZE, 1)
    say(path, "  VANISH ")
    assert switch.current() == FaultReading(CameraFault.VANISH, 2)
    say(path, "bogus")  # an unknown word keeps the fault there was
    assert switch.current() == FaultReading(CameraFault.VANISH, 2)
    say(path, "")
    assert switch.current() == FaultReading(CameraFault.NONE, 3)


def test_capture_reports_the_simulated_format(tmp_path: Path) -> None:
    capture = SimCapture(noisy_camera(), FaultSwitch(tmp_path / "fault"))
    assert capture.get(cv2.CAP_PROP_FRAME_WIDTH) == 64
    assert capture.get(cv2.CAP_PROP_FRAME_HEIGHT) == 48
    assert capture.get(cv2.CAP_PROP_FPS) == 100.0
    # MJPG by default, delivered as V4L2 does with CAP_PROP_CONVERT_RGB off: 1×N JPEG bytes.
    assert capture.get(cv2.CAP_PROP_CONVERT_RGB) == 0.0
    assert fourcc_text(capture.get(cv2.CAP_PROP_FOURCC)) == "MJPG"
    ok, image = capture.read()
    assert ok and image.ndim == 2 and image.shape[0] == 1
    assert image.tobytes().startswith(b"\xff\xd8")
    decoded = cv2.imdecode(image, cv2.IMREAD_COLOR)
    assert decoded.shape == (48, 64, 3)


def test_capture_delivers_yuyv_and_bgr_as_configured(tmp_path: Path) -> None:
    for fmt, shape in (("YUYV", (48, 64, 2)), ("BGR", (48, 64, 3))):
        settings = SETTINGS.model_copy(update={"pixel_format": fmt})
        camera = SimCamera(lambda: (0.0, 0.0), lambda: (0.0, 0.0), settings)
        capture = SimCapture(camera, FaultSwitch(tmp_path / "fault"))
        ok, image = capture.read()
        assert ok and image.shape == shape
        assert capture.get(cv2.CAP_PROP_CONVERT_RGB) == float(fmt == "BGR")


async def test_supervised_sim_camera_publishes_the_cameras_jpeg(tmp_path: Path) -> None:
    """Behind OpenCvCamera the JPEG bytes reach the Frame, and the grey image decodes."""
    camera, switch = noisy_camera(), FaultSwitch(tmp_path / "fault")
    supervised = OpenCvCamera(
        SOURCE_TEXT, OpenCvCameraSettings(), opener=lambda: sim_capture_opener(camera, switch)
    )
    async with supervised:
        frame = await supervised.wait_frame(timeout_ms=5000)
    assert frame.jpeg is not None and frame.jpeg.startswith(b"\xff\xd8")
    assert frame.size_px == (64, 48)
    assert grey_for(frame, 4).shape == (12, 16)
    assert frame.image.shape == (48, 64, 3)


def test_freeze_repeats_the_last_image_until_reopened(tmp_path: Path) -> None:
    path = tmp_path / "fault"
    camera, switch = noisy_camera(), FaultSwitch(path)
    capture = SimCapture(camera, switch)
    _, before = capture.read()
    say(path, "freeze")
    repeats = [capture.read()[1] for _ in range(3)]
    assert all(np.array_equal(r, before) for r in repeats)
    reopened = SimCapture(camera, switch)  # opened after the word: not frozen
    first, second = reopened.read()[1], reopened.read()[1]
    assert not np.array_equal(first, second)


def test_vanish_fails_reads_and_opens_until_cleared(tmp_path: Path) -> None:
    path = tmp_path / "fault"
    camera, switch = noisy_camera(), FaultSwitch(path)
    capture = sim_capture_opener(camera, switch)
    say(path, "vanish")
    assert capture.read() == (False, None)
    with pytest.raises(DeviceError, match="vanish"):
        sim_capture_opener(camera, switch)
    say(path, "none")
    assert sim_capture_opener(camera, switch).read()[0]


def test_stall_blocks_read_until_the_file_changes(tmp_path: Path) -> None:
    path = tmp_path / "fault"
    switch = FaultSwitch(path)
    capture = SimCapture(noisy_camera(), switch)
    say(path, "stall")
    box: list[tuple[bool, object]] = []
    reader = threading.Thread(target=lambda: box.append(capture.read()))
    reader.start()
    reader.join(0.2)
    assert reader.is_alive() and not box  # stuck inside read(), like a hung driver
    say(path, "none")
    reader.join(2.0)
    assert box == [(False, None)]


async def test_supervision_detects_freeze_and_reopens(tmp_path: Path) -> None:
    path = tmp_path / "fault"
    camera, switch = noisy_camera(), FaultSwitch(path)
    limits = OpenCvCameraSettings(
        stale_after_ms=200.0, frozen_after_frames=3, backoff_initial_s=0.02
    )
    supervised = OpenCvCamera(
        SOURCE_TEXT, limits, opener=lambda: sim_capture_opener(camera, switch)
    )
    async with supervised:
        first = await supervised.wait_frame(timeout_ms=5000)
        assert supervised.health().state == CameraState.OK
        say(path, "freeze")
        deadline_s = time.monotonic() + 5.0
        while supervised.health().reopen_count == 0 and time.monotonic() < deadline_s:
            await asyncio.sleep(0.01)
        assert supervised.health().reopen_count >= 1
        later = await supervised.wait_frame(after_seq=supervised.read().seq, timeout_ms=5000)
        assert supervised.health().state == CameraState.OK and later.seq > first.seq
