"""Pixel format, exposure, white balance and gain: set, read back, reported; config checks.

``FakeV4l2`` stands in for a physical UVC camera behind OpenCV's V4L2 backend (none on
this machine): properties it lacks answer -1 and refuse ``set``, it clamps values to its
ranges and only supports the pixel formats it is given.
"""

from __future__ import annotations

import asyncio
import time
from typing import Any

import cv2
import numpy as np
import pytest

from alice.config import validate
from alice.errors import ConfigError, DeviceError
from alice.sim.sim_camera import SimCameraSettings
from alice.vision.acquisition import PixelFormat, fourcc_code, grey_for
from alice.vision.camera_controls import ControlRequest, apply_controls, read_controls
from alice.vision.opencv_camera import OpenCvCamera, OpenCvCameraSettings
from alice.vision.video_capture import OpenedCapture, _configure_live, check_format

from .conftest import FakeCapture, make_camera

RANGES = {  # V4L2 ranges of a typical webcam
    cv2.CAP_PROP_EXPOSURE: (3.0, 2047.0),
    cv2.CAP_PROP_WB_TEMPERATURE: (2800.0, 6500.0),
    cv2.CAP_PROP_GAIN: (0.0, 255.0),
    cv2.CAP_PROP_AUTO_EXPOSURE: (1.0, 3.0),
    cv2.CAP_PROP_AUTO_WB: (0.0, 1.0),
}


class FakeV4l2:
    def __init__(self, formats: tuple[str, ...] = ("YUYV", "MJPG"), lacks: tuple[int, ...] = ()):
        self.formats = formats
        self.lacks = lacks
        self.props: dict[int, float] = {
            cv2.CAP_PROP_FOURCC: float(fourcc_code(PixelFormat[formats[0]])),
            cv2.CAP_PROP_CONVERT_RGB: 1.0,
            cv2.CAP_PROP_FRAME_WIDTH: 640.0,
            cv2.CAP_PROP_FRAME_HEIGHT: 480.0,
            cv2.CAP_PROP_FPS: 30.0,
            cv2.CAP_PROP_AUTO_EXPOSURE: 3.0,
            cv2.CAP_PROP_EXPOSURE: 156.0,
            cv2.CAP_PROP_AUTO_WB: 1.0,
            cv2.CAP_PROP_WB_TEMPERATURE: 4600.0,
            cv2.CAP_PROP_GAIN: 0.0,
        }
        self.log: list[tuple[int, float]] = []

    def set(self, prop_id: int, value: float) -> bool:
        self.log.append((prop_id, value))
        if prop_id in self.lacks:
            return False
        if prop_id == cv2.CAP_PROP_FOURCC:
            ok = any(value == fourcc_code(PixelFormat[f]) for f in self.formats)
            if ok:
                self.props[prop_id] = value
            return ok
        lo, hi = RANGES.get(prop_id, (-1e9, 1e9))
        self.props[prop_id] = min(hi, max(lo, float(value)))  # clamps, as drivers do
        return True

    def get(self, prop_id: int) -> float:
        return -1.0 if prop_id in self.lacks else self.props.get(prop_id, -1.0)

    def read(self) -> tuple[bool, Any]:
        return False, None

    def release(self) -> None:
        pass


def test_locks_are_applied_and_read_back() -> None:
    cap = FakeV4l2()
    request = ControlRequest(exposure_ms=10.0, white_balance_k=5000.0, gain=12.0)
    refused = apply_controls(cap, request)
    got = read_controls(cap, request, fourcc="MJPG", raw=True, refused=refused)
    assert cap.props[cv2.CAP_PROP_AUTO_EXPOSURE] == 1.0  # V4L2 manual
    assert cap.props[cv2.CAP_PROP_EXPOSURE] == 100.0  # 10 ms in 100 µs units
    assert (got.auto_exposure, got.exposure_ms) == (False, 10.0)
    assert (got.auto_white_balance, got.white_balance_k, got.gain) == (False, 5000.0, 12.0)
    assert got.refused == ()
    assert "exposure 10 ms" in got.summary() and "white balance 5000 K" in got.summary()
    assert got.as_record()["exposure_ms"] == 10.0


def test_auto_and_untouched_controls() -> None:
    cap = FakeV4l2()
    cap.props[cv2.CAP_PROP_AUTO_EXPOSURE] = 1.0
    request = ControlRequest(exposure_ms="auto")
    got = read_controls(cap, request, fourcc="YUYV", raw=True, refused=apply_controls(cap, request))
    assert got.auto_exposure is True and got.refused == ()
    touched = {prop for prop, _ in cap.log}
    assert touched == {cv2.CAP_PROP_AUTO_EXPOSURE}  # white balance and gain left alone
    assert "exposure auto" in got.summary() and "white balance auto" in got.summary()


def test_clamped_and_missing_controls_are_reported_not_fatal() -> None:
    cap = FakeV4l2(lacks=(cv2.CAP_PROP_WB_TEMPERATURE,))
    request = ControlRequest(exposure_ms=500.0, white_balance_k=3000.0, gain=400.0)
    got = read_controls(cap, request, fourcc="MJPG", raw=True, refused=apply_controls(cap, request))
    assert got.exposure_ms == pytest.approx(204.7)  # clamped to the driver's maximum
    assert got.white_balance_k is None and got.gain == 255.0
    text = "; ".join(got.refused)
    assert "exposure: asked 500 ms, the camera has 204.7 ms" in text
    assert "white_balance_k 3000: the camera refused it" in text
    assert "gain: asked 400, the camera has 255" in text
    assert "not as asked" in got.summary()


def test_device_opens_in_the_requested_format_and_delivers_raw() -> None:
    cap = FakeV4l2(formats=("YUYV", "MJPG"))
    settings = OpenCvCameraSettings(fourcc="mjpg", width_px=640, height_px=480, exposure_ms=8.0)
    opened = _configure_live(cap, settings, device=True)
    assert opened.pixel_format == PixelFormat.MJPG
    assert cap.props[cv2.CAP_PROP_CONVERT_RGB] == 0.0
    assert cap.log[0][0] == cv2.CAP_PROP_FOURCC  # before the size: V4L2 resets on it
    assert opened.controls is not None and opened.controls.fourcc == "MJPG"
    check_format("cam", opened, settings)  # as asked: no error


def test_a_format_the_camera_lacks_is_a_device_error_saying_what_to_do() -> None:
    cap = FakeV4l2(formats=("YUYV",))
    settings = OpenCvCameraSettings(fourcc="MJPG")
    opened = _configure_live(cap, settings, device=True)
    with pytest.raises(DeviceError, match=r"sends YUYV.*'MJPG'.*fourcc = 'auto'.*v4l2-ctl"):
        check_format("cam", opened, settings)


def test_auto_keeps_the_drivers_format_and_raw_frames_off_converts() -> None:
    opened = _configure_live(FakeV4l2(formats=("YUYV",)), OpenCvCameraSettings(), device=True)
    assert opened.pixel_format == PixelFormat.YUYV
    cap = FakeV4l2(formats=("MJPG",))
    opened = _configure_live(cap, OpenCvCameraSettings(raw_frames=False), device=True)
    assert opened.pixel_format == PixelFormat.BGR and cap.props[cv2.CAP_PROP_CONVERT_RGB] == 1.0
    assert opened.controls is not None and not opened.controls.raw


@pytest.mark.parametrize(
    ("field", "value", "message"),
    [
        ("fourcc", "H264", "fourcc"),
        ("exposure_ms", 0.0, "exposure_ms must be 'auto' or 0.1–10000 ms"),
        ("exposure_ms", "manual", "exposure_ms"),
        ("white_balance_k", 200.0, "1000–15000 K"),
        ("gain", -1.0, "gain"),
    ],
)
def test_config_refuses_bad_camera_settings(field: str, value: object, message: str) -> None:
    with pytest.raises(ConfigError, match=message):
        validate(OpenCvCameraSettings, {field: value}, source="alice.toml")


def test_config_accepts_words_and_numbers_as_toml_and_env_give_them() -> None:
    s = validate(OpenCvCameraSettings, {"fourcc": "yuyv", "exposure_ms": "12.5"})
    assert (s.fourcc, s.exposure_ms) == ("YUYV", 12.5)
    s = validate(OpenCvCameraSettings, {"fourcc": "AUTO", "white_balance_k": "auto"})
    assert (s.fourcc, s.white_balance_k) == ("auto", "auto")
    with pytest.raises(ConfigError, match="even width_px"):
        validate(OpenCvCameraSettings, {"fourcc": "YUYV", "width_px": 641})


def test_sim_camera_settings_default_to_mjpg_and_check_quality() -> None:
    assert SimCameraSettings().pixel_format == "MJPG"
    with pytest.raises(ConfigError, match="jpeg_quality"):
        validate(SimCameraSettings, {"jpeg_quality": 0})
    with pytest.raises(ConfigError, match="pixel_format"):
        validate(SimCameraSettings, {"pixel_format": "NV12"})
    with pytest.raises(ConfigError, match="even width_px"):
        validate(SimCameraSettings, {"pixel_format": "YUYV", "width_px": 641})


async def test_bad_buffers_are_skipped_counted_and_the_reader_carries_on(
    caplog: pytest.LogCaptureFixture,
) -> None:
    cam = make_camera(width_px=64, height_px=48, scene_margin_px=16, noise_sigma=3.0)
    good = [cam.raw_frame(cam.render((0.0, 0.0), (float(i), 0.0), 0.0)) for i in range(3)]
    truncated = good[1][:, : good[1].shape[1] // 2]
    capture = FakeCapture([good[0], truncated, np.zeros((1, 9), np.uint8), good[2]], "stall")
    capture.pixel_format = PixelFormat.MJPG  # type: ignore[attr-defined]
    sizes = {cv2.CAP_PROP_FRAME_WIDTH: 64.0, cv2.CAP_PROP_FRAME_HEIGHT: 48.0}
    capture.get = lambda prop: sizes.get(prop, 0.0)  # type: ignore[method-assign]
    camera = OpenCvCamera("0", OpenCvCameraSettings(stale_after_ms=5000.0), opener=lambda: capture)
    async with camera:
        await camera.wait_frame(timeout_ms=3000)
        deadline_s = time.monotonic() + 3.0
        while camera.health().frames < 2 and time.monotonic() < deadline_s:
            await asyncio.sleep(0.005)  # the reader then stalls on the scripted capture
        second = camera.read()
        health = camera.health()
        capture.released.set()
    assert second.seq == 2 and health.frames == 2  # the two bad buffers never became frames
    assert second.jpeg == good[2].tobytes()
    assert grey_for(second, 4).shape == (12, 16)
    assert health.bad_frames == 2
    assert health.last_error == ""  # a good frame since: the camera is fine now
    logged = " ".join(r.getMessage() for r in caplog.records)
    assert "no JPEG end marker" in logged and "start marker" in logged


def test_opened_capture_delegates() -> None:
    fake = FakeV4l2()
    opened = OpenedCapture(fake, PixelFormat.YUYV, None)
    assert opened.get(cv2.CAP_PROP_FRAME_WIDTH) == 640.0
    assert opened.read() == (False, None)


async def test_camera_keeps_what_the_device_accepted_for_the_health_record() -> None:
    settings = OpenCvCameraSettings(fourcc="MJPG", exposure_ms=8.0, backoff_initial_s=0.05)
    camera = OpenCvCamera(
        "0", settings, opener=lambda: _configure_live(FakeV4l2(), settings, device=True)
    )
    assert camera.controls() is None  # not opened yet
    async with camera:
        deadline_s = time.monotonic() + 3.0
        while camera.controls() is None and time.monotonic() < deadline_s:
            await asyncio.sleep(0.005)
        got = camera.controls()
    assert got is not None and (got.fourcc, got.raw, got.exposure_ms) == ("MJPG", True, 8.0)
    assert make_camera().controls() is None  # the simulation has none
