"""Acquisition routes on real bytes: a rendered SimCamera frame JPEG-encoded by OpenCV and
packed into YUYV by OpenCV, against the reference route (full decode → grey → INTER_AREA)."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from alice.errors import DeviceError
from alice.messages import Frame
from alice.sim.sim_camera import SimCamera
from alice.vision.acquisition import (
    FrameDecodeError,
    MjpgImage,
    PixelFormat,
    delivered_frame,
    grey_for,
    reference_grey,
)
from alice.vision.template import Template
from alice.vision.template_locator import TemplateLocator

from .conftest import make_camera

SIZE = (640, 480)


@pytest.fixture(scope="module")
def bgr() -> np.ndarray:
    """A rendered view with sensor noise and the target off-centre: texture everywhere."""
    return make_camera(noise_sigma=3.0).render((0.0, 0.0), (37.0, -21.0), 0.0)


def mjpg(bgr: np.ndarray, quality: int = 80) -> np.ndarray:
    ok, buf = cv2.imencode(".jpg", bgr, [cv2.IMWRITE_JPEG_QUALITY, quality])
    assert ok
    return buf.reshape(1, -1)  # as V4L2 returns it with CAP_PROP_CONVERT_RGB off


def diff(a: np.ndarray, b: np.ndarray) -> tuple[int, float]:
    d = np.abs(a.astype(int) - b.astype(int))
    return int(d.max()), float(d.mean())


@pytest.mark.parametrize("factor", [1, 2, 4, 8])
def test_jpeg_route_matches_the_reference_route(bgr: np.ndarray, factor: int) -> None:
    frame = delivered_frame(mjpg(bgr), PixelFormat.MJPG, SIZE, 1, 0.0)
    fast, ref = grey_for(frame, factor), reference_grey(frame, factor)
    assert fast.shape == ref.shape == (480 // factor, 640 // factor)
    worst, mean = diff(fast, ref)
    # Luma straight from the JPEG vs luma of the decoded colour (chroma upsampling and RGB
    # clipping move single pixels by a few levels; averaging ÷k washes that out).
    assert worst <= (4 if factor == 1 else 2) and mean < 0.5
    # and the route really is a reduced decode, not the reference under another name
    expected = cv2.imdecode(mjpg(bgr), {1: 0, 2: 16, 4: 32, 8: 64}[factor])
    assert np.array_equal(fast, expected)


@pytest.mark.parametrize("factor", [1, 2, 4, 8])
def test_yuyv_route_matches_the_reference_route(bgr: np.ndarray, factor: int) -> None:
    yuyv = cv2.cvtColor(bgr, cv2.COLOR_BGR2YUV_YUYV)
    assert yuyv.shape == (480, 640, 2)
    frame = delivered_frame(yuyv, PixelFormat.YUYV, SIZE, 1, 0.0)
    fast, ref = grey_for(frame, factor), reference_grey(frame, factor)
    assert fast.shape == ref.shape
    worst, mean = diff(fast, ref)
    assert worst <= 2 and mean < 0.5
    # Without the video-range mapping the Y plane is ~7 levels off: the LUT is needed.
    raw_luma = cv2.resize(yuyv[:, :, 0], ref.shape[::-1], interpolation=cv2.INTER_AREA)
    assert diff(raw_luma, ref)[1] > 3.0


def test_yuyv_accepts_a_flat_byte_buffer(bgr: np.ndarray) -> None:
    yuyv = cv2.cvtColor(bgr, cv2.COLOR_BGR2YUV_YUYV)
    flat = delivered_frame(yuyv.reshape(-1), PixelFormat.YUYV, SIZE, 1, 0.0)
    packed = delivered_frame(yuyv, PixelFormat.YUYV, SIZE, 1, 0.0)
    assert np.array_equal(grey_for(flat, 4), grey_for(packed, 4))


def test_frame_carries_the_cameras_jpeg_and_decodes_the_image_once(bgr: np.ndarray) -> None:
    buf = mjpg(bgr)
    frame = delivered_frame(buf, PixelFormat.MJPG, SIZE, 7, 1.5)
    assert frame.jpeg == buf.tobytes()
    assert frame.size_px == SIZE and (frame.seq, frame.t_s) == (7, 1.5)
    image = frame.image
    assert image.shape == (480, 640, 3) and frame.image is image  # cached
    assert diff(image, bgr)[1] < 3.0
    with pytest.raises(AttributeError, match="immutable"):
        frame.seq = 8  # type: ignore[misc]


def test_decoded_frames_keep_working_as_before(bgr: np.ndarray) -> None:
    frame = Frame(bgr, 3, 0.25)
    assert frame.jpeg is None and frame.raw is None and frame.size_px == SIZE
    assert np.array_equal(grey_for(frame, 4), reference_grey(frame, 4))


def test_truncated_jpeg_is_refused_with_what_to_do(bgr: np.ndarray) -> None:
    buf = mjpg(bgr)
    with pytest.raises(FrameDecodeError, match=r"no JPEG end marker.*truncated.*USB"):
        delivered_frame(buf[:, : buf.shape[1] // 2], PixelFormat.MJPG, SIZE, 1, 0.0)
    with pytest.raises(FrameDecodeError, match=r"start marker.*fourcc"):
        delivered_frame(np.zeros((1, 500), np.uint8), PixelFormat.MJPG, SIZE, 1, 0.0)
    assert issubclass(FrameDecodeError, DeviceError)


def test_zero_padding_after_the_end_marker_is_accepted(bgr: np.ndarray) -> None:
    padded = np.concatenate([mjpg(bgr), np.zeros((1, 300), np.uint8)], axis=1)
    frame = delivered_frame(padded, PixelFormat.MJPG, SIZE, 1, 0.0)
    assert grey_for(frame, 4).shape == (120, 160)


def test_corrupt_jpeg_body_fails_at_decode_naming_the_frame(bgr: np.ndarray) -> None:
    data = bytearray(mjpg(bgr).tobytes())
    data[2:600] = b"\x00" * 598  # headers gone, markers at both ends intact
    image = MjpgImage(bytes(data), SIZE, "camera 'test'")
    with pytest.raises(FrameDecodeError, match=r"camera 'test'.*could not be decoded"):
        image.grey(4)


def test_jpeg_of_another_size_than_the_capture_reports(bgr: np.ndarray) -> None:
    frame = delivered_frame(mjpg(bgr), PixelFormat.MJPG, (320, 240), 1, 0.0)
    with pytest.raises(FrameDecodeError, match=r"640×480 JPEG.*reports 320×240.*width_px"):
        grey_for(frame, 4)


def test_wrong_size_yuyv_is_refused_with_what_to_do(bgr: np.ndarray) -> None:
    yuyv = cv2.cvtColor(bgr, cv2.COLOR_BGR2YUV_YUYV)
    with pytest.raises(FrameDecodeError, match=r"614400 bytes.*320×240×2 = 153600.*v4l2-ctl"):
        delivered_frame(yuyv, PixelFormat.YUYV, (320, 240), 1, 0.0)
    with pytest.raises(FrameDecodeError, match="even width"):
        delivered_frame(np.zeros(2 * 7 * 4, np.uint8), PixelFormat.YUYV, (7, 4), 1, 0.0)


def test_locator_finds_the_target_on_every_route_where_the_reference_does(
    sim_camera: SimCamera, template: Template
) -> None:
    image = sim_camera.render((0.0, 0.0), (24.0, 12.0), 0.0)
    frames = {
        "bgr": Frame(image, 1, 0.0),
        "mjpg": delivered_frame(mjpg(image, 90), PixelFormat.MJPG, SIZE, 1, 0.0),
        "yuyv": delivered_frame(
            cv2.cvtColor(image, cv2.COLOR_BGR2YUV_YUYV), PixelFormat.YUYV, SIZE, 1, 0.0
        ),
    }
    found = {name: TemplateLocator(template, 4).locate(f) for name, f in frames.items()}
    ref = found["bgr"]
    assert not ref.lost
    for name in ("mjpg", "yuyv"):
        assert not found[name].lost, name
        assert abs(found[name].x_px - ref.x_px) < 0.25, name
        assert abs(found[name].y_px - ref.y_px) < 0.25, name


def test_windowed_search_on_raw_frames_crops_the_decoded_grey(
    sim_camera: SimCamera, template: Template
) -> None:
    locator = TemplateLocator(template, 4, search_radius_px=6)
    full = TemplateLocator(template, 4)
    for i, x in enumerate((0.0, 8.0, 16.0)):
        image = sim_camera.render((0.0, 0.0), (x, 0.0), 0.0)
        frame = delivered_frame(mjpg(image, 90), PixelFormat.MJPG, SIZE, i, 0.0)
        a, b = locator.locate(frame), full.locate(frame)
        assert (a.x_px, a.y_px) == pytest.approx((b.x_px, b.y_px), abs=1e-9)
