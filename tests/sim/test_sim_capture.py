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
    ok, image = capture.read()
    assert ok and image.shape == (48, 64, 3)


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
