"""From what a camera delivers to the grey, decimated image the locators need.

A UVC camera sends MJPG (a JPEG per frame) or YUYV (packed 4:2:2: Y0 U Y1 V per two
pixels); OpenCV either converts that to BGR for us (``CAP_PROP_CONVERT_RGB`` on: a full
JPEG decode or a YUYV→BGR conversion per frame) or hands over the buffer as it came
(``CAP_PROP_CONVERT_RGB`` off: a 1×N byte array for MJPG, an H×W×2 array for YUYV). From
the raw buffer each format has a cheaper route to the grey ÷k image than the *reference
route* (full decode → BGR → grey → INTER_AREA halvings, ``preprocess``), chosen by
measurement (``benchmarks/bench_acquisition.py``, docs/BENCHMARKS.md):

* **MJPG** → ``cv2.imdecode`` with ``IMREAD_REDUCED_GRAYSCALE_2/4/8``: libjpeg decodes the
  luma only and scales in the DCT domain (÷8 keeps just each block's DC term, its mean).
  Within 1 grey level of the reference on rendered scenes.
* **YUYV** → the Y plane (every other byte) → INTER_AREA halvings → a lookup table that
  maps video-range luma (16–235) to full range, as OpenCV's YUYV→BGR conversion does, so
  the grey levels match the reference route (within 2) and a template cut from a BGR
  frame still matches.
* **BGR** (a camera or file OpenCV already converted) → ``preprocess``: the reference.

Bad buffers raise ``FrameDecodeError`` (a ``DeviceError``) saying what was wrong and what
to do; ``delivered_frame`` checks what is cheap to check (sizes, JPEG markers) before a
frame is published, the decoders check the rest when they run.
"""

from __future__ import annotations

from enum import IntEnum
from typing import cast

import cv2
import numpy as np
import numpy.typing as npt

from alice.errors import DeviceError
from alice.messages import Frame
from alice.vision.preprocess import GreyImage, check_divides, decimate, preprocess

Image = npt.NDArray[np.uint8]

_REDUCED_GREY = {
    1: cv2.IMREAD_GRAYSCALE,
    2: cv2.IMREAD_REDUCED_GRAYSCALE_2,
    4: cv2.IMREAD_REDUCED_GRAYSCALE_4,
    8: cv2.IMREAD_REDUCED_GRAYSCALE_8,
}
_JPEG_SOI = b"\xff\xd8"
_JPEG_EOI = b"\xff\xd9"
_JPEG_PAD_BYTES = 1024  # drivers may pad a frame's buffer with zeros after the end marker

# Video-range luma (16–235) → full range (0–255), rounded: what OpenCV's YUYV→BGR assumes.
_Y_TO_FULL = np.clip(np.rint((np.arange(256) - 16) * 255.0 / 219.0), 0, 255).astype(np.uint8)


class PixelFormat(IntEnum):
    """What a capture delivers per frame."""

    BGR = 0  # decoded by the driver or OpenCV: H×W×3 (or H×W grey)
    MJPG = 1  # the camera's JPEG, as sent: 1×N (OpenCV) or N bytes
    YUYV = 2  # packed 4:2:2, as sent: H×W×2 (OpenCV) or W·H·2 bytes


class FrameDecodeError(DeviceError):
    """A camera buffer that cannot be decoded (truncated, wrong size, not a JPEG)."""


def fourcc_code(fmt: PixelFormat) -> int:
    """The V4L2/OpenCV FOURCC of a raw pixel format."""
    if fmt == PixelFormat.BGR:
        raise ValueError("BGR is OpenCV's converted output, not a camera pixel format")
    return int(cv2.VideoWriter.fourcc(*fmt.name))


def fourcc_text(code: float) -> str:
    """A FOURCC code as its four characters ("MJPG"); ``"?"`` when the backend gave none."""
    value = int(code)
    if value <= 0:
        return "?"
    chars = "".join(chr((value >> (8 * i)) & 0xFF) for i in range(4))
    return chars if chars.isprintable() else f"0x{value:08x}"


class MjpgImage:
    """A camera's JPEG: the bytes kept for telemetry, decoded on demand."""

    __slots__ = ("_data", "_name", "_size_px")

    def __init__(self, data: bytes, size_px: tuple[int, int], name: str = "camera") -> None:
        self._data = data
        self._size_px = size_px
        self._name = name

    @property
    def size_px(self) -> tuple[int, int]:
        return self._size_px

    @property
    def jpeg(self) -> bytes:
        return self._data

    def bgr(self) -> Image:
        return self._decode(cv2.IMREAD_COLOR, 1)

    def grey(self, factor: int) -> GreyImage:
        """Luma only, scaled in the DCT domain to ÷``factor`` (1, 2, 4, 8)."""
        w, h = self._size_px
        check_divides(w, h, factor)
        return self._decode(_REDUCED_GREY[factor], factor)

    def _decode(self, flags: int, factor: int) -> Image:
        buf = np.frombuffer(self._data, np.uint8)
        image = cv2.imdecode(buf, flags)
        w, h = self._size_px
        if image is None:
            raise FrameDecodeError(
                f"{self._name}: a {len(self._data)}-byte MJPG frame could not be decoded "
                f"(corrupt JPEG data); the frame is skipped — if this repeats, check the "
                f"USB cable and bandwidth or try fourcc = 'YUYV'"
            )
        got_w, got_h = image.shape[1], image.shape[0]
        if (got_w * factor, got_h * factor) != (w, h):
            raise FrameDecodeError(
                f"{self._name}: the camera sent a {got_w * factor}×{got_h * factor} JPEG "
                f"but the capture reports {w}×{h}; set [devices.opencv] width_px/height_px "
                f"to a size the camera sends (v4l2-ctl --list-formats-ext)"
            )
        return cast(Image, image)


class YuyvImage:
    """A packed 4:2:2 (Y0 U Y1 V) buffer, H×W×2."""

    __slots__ = ("_name", "_yuyv")

    def __init__(self, yuyv: Image, name: str = "camera") -> None:
        self._yuyv = yuyv
        self._name = name

    @property
    def size_px(self) -> tuple[int, int]:
        return int(self._yuyv.shape[1]), int(self._yuyv.shape[0])

    @property
    def jpeg(self) -> None:
        return None

    def bgr(self) -> Image:
        return cast(Image, cv2.cvtColor(self._yuyv, cv2.COLOR_YUV2BGR_YUYV))

    def grey(self, factor: int) -> GreyImage:
        """The Y plane, decimated, mapped from video range to full range."""
        luma = np.ascontiguousarray(self._yuyv[:, :, 0])
        return cast(GreyImage, cv2.LUT(decimate(luma, factor), _Y_TO_FULL))


def delivered_frame(
    raw: Image,
    fmt: PixelFormat,
    size_px: tuple[int, int],
    seq: int,
    t_s: float,
    *,
    name: str = "camera",
) -> Frame:
    """A ``Frame`` from one buffer a capture delivered in ``fmt`` at ``size_px`` (w, h).

    Raises ``FrameDecodeError`` for a buffer that cannot be a frame of that format and size:
    the caller skips it and carries on.
    """
    if fmt == PixelFormat.BGR:
        return Frame(raw, seq, t_s)
    if fmt == PixelFormat.MJPG:
        return Frame(None, seq, t_s, raw=MjpgImage(_jpeg_bytes(raw, name), size_px, name))
    return Frame(None, seq, t_s, raw=YuyvImage(_yuyv_array(raw, size_px, name), name))


def grey_for(frame: Frame, factor: int) -> GreyImage:
    """The grey image of ``frame`` decimated by ``factor``, by its format's cheapest route."""
    if frame.raw is not None:
        return frame.raw.grey(factor)
    return preprocess(frame.image, factor)


def reference_grey(frame: Frame, factor: int) -> GreyImage:
    """The reference route: full decode to BGR, grey, INTER_AREA decimation."""
    image = frame.image if frame.raw is None else frame.raw.bgr()
    return preprocess(image, factor)


def _jpeg_bytes(raw: Image, name: str) -> bytes:
    data = raw.tobytes()
    if len(data) < 4 or not data.startswith(_JPEG_SOI):
        raise FrameDecodeError(
            f"{name}: an MJPG frame of {len(data)} bytes does not start with a JPEG start "
            f"marker (FF D8); the frame is skipped — check fourcc matches what the camera "
            f"sends (v4l2-ctl --get-fmt-video)"
        )
    if not data[-_JPEG_PAD_BYTES:].rstrip(b"\0").endswith(_JPEG_EOI):
        raise FrameDecodeError(
            f"{name}: an MJPG frame of {len(data)} bytes has no JPEG end marker (FF D9): it "
            f"was truncated; the frame is skipped — if this repeats, lower the frame size or "
            f"rate, or move the camera to its own USB port"
        )
    return data


def _yuyv_array(raw: Image, size_px: tuple[int, int], name: str) -> Image:
    w, h = size_px
    if w % 2:
        raise FrameDecodeError(
            f"{name}: YUYV needs an even width (two pixels share U and V); got {w}×{h}: "
            f"request an even width_px"
        )
    expected = w * h * 2
    if raw.size != expected:
        raise FrameDecodeError(
            f"{name}: a YUYV frame of {raw.size} bytes, but {w}×{h}×2 = {expected} were "
            f"expected; the frame is skipped — check width_px/height_px match the camera's "
            f"format (v4l2-ctl --get-fmt-video)"
        )
    if raw.shape == (h, w, 2) and raw.flags.c_contiguous:
        return raw
    return np.ascontiguousarray(raw).reshape(h, w, 2)
