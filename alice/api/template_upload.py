"""Checking an uploaded template image before anything trusts it.

Only PNG and JPEG are accepted. The image size is read from the file header *before*
decoding, so a tiny file that declares a huge image (a decompression bomb) is refused without
allocating it; then OpenCV must decode it, to the size the header declared, and a truncated
file (no PNG ``IEND`` / JPEG end-of-image marker) is refused rather than decoded half-grey.
"""

from __future__ import annotations

import struct
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    import numpy as np
    import numpy.typing as npt

PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"
JPEG_SOI = b"\xff\xd8"
JPEG_EOI = b"\xff\xd9"
# Start-of-frame markers carry the image size; C4 (DHT), C8 (JPG) and CC (DAC) do not.
_JPEG_SOF = frozenset(
    {0xC0, 0xC1, 0xC2, 0xC3, 0xC5, 0xC6, 0xC7, 0xC9, 0xCA, 0xCB, 0xCD, 0xCE, 0xCF}
)
_JPEG_STANDALONE = frozenset({0x01, *range(0xD0, 0xD8)})
_JPEG_SOS = 0xDA


class TemplateRejectedError(ValueError):
    """The upload is not an acceptable template; the message says why and what to send."""


def _png_size(data: bytes) -> tuple[int, int]:
    if len(data) < 33 or data[12:16] != b"IHDR":
        raise TemplateRejectedError("PNG file has no IHDR header; it is damaged")
    width, height = struct.unpack(">II", data[16:24])
    if not data.rstrip(b"\x00").endswith(b"IEND\xaeB`\x82"):
        raise TemplateRejectedError("PNG file ends before its IEND chunk; it is truncated")
    return int(width), int(height)


def _jpeg_size(data: bytes) -> tuple[int, int]:
    i = 2
    while i + 4 <= len(data):
        if data[i] != 0xFF:
            raise TemplateRejectedError(f"JPEG marker expected at byte {i}; the file is damaged")
        marker = data[i + 1]
        if marker == 0xFF:  # fill byte
            i += 1
            continue
        if marker in _JPEG_STANDALONE:
            i += 2
            continue
        if marker == _JPEG_SOS:
            break
        (length,) = struct.unpack(">H", data[i + 2 : i + 4])
        if marker in _JPEG_SOF and i + 9 <= len(data):
            height, width = struct.unpack(">HH", data[i + 5 : i + 9])
            if not data.rstrip(b"\x00").endswith(JPEG_EOI):
                raise TemplateRejectedError("JPEG file has no end-of-image marker; truncated")
            return int(width), int(height)
        i += 2 + length
    raise TemplateRejectedError("JPEG file has no frame header before its image data")


def image_size(data: bytes) -> tuple[str, int, int]:
    """``(format, width_px, height_px)`` from the header of a PNG or JPEG file."""
    if data.startswith(PNG_SIGNATURE):
        return ("png", *_png_size(data))
    if data.startswith(JPEG_SOI):
        return ("jpeg", *_jpeg_size(data))
    head = data[:8].hex(" ") if data else "nothing"
    raise TemplateRejectedError(
        f"expected a PNG or JPEG image, found a file starting with {head}; "
        "send the template as .png or .jpg"
    )


def decode_template(
    data: bytes, min_side_px: int, max_width_px: int, max_height_px: int
) -> tuple[str, npt.NDArray[np.uint8]]:
    """Check and decode an upload into a BGR uint8 image (H × W × 3)."""
    kind, width_px, height_px = image_size(data)
    if min(width_px, height_px) < min_side_px:
        raise TemplateRejectedError(
            f"template is {width_px}×{height_px} px; each side must be at least {min_side_px} px"
        )
    if width_px > max_width_px or height_px > max_height_px:
        raise TemplateRejectedError(
            f"template is {width_px}×{height_px} px; at most {max_width_px}×{max_height_px} px "
            "(it must fit inside the camera frame) — crop it around the target"
        )
    # OpenCV and numpy are loaded by the first upload, not with the API process: an idle
    # API child stays smaller and starts sooner, and a hostile file is still decoded here,
    # not in the daemon
    import cv2
    import numpy as np

    image = cv2.imdecode(np.frombuffer(data, dtype=np.uint8), cv2.IMREAD_COLOR)
    if image is None:
        raise TemplateRejectedError(f"OpenCV cannot decode this {kind} file; it is damaged")
    if image.shape[:2] != (height_px, width_px):
        raise TemplateRejectedError(
            f"{kind} header says {width_px}×{height_px} px but it decodes to "
            f"{image.shape[1]}×{image.shape[0]} px; the file is damaged"
        )
    return kind, np.ascontiguousarray(image, dtype=np.uint8)
