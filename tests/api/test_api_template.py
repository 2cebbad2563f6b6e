"""Template upload checks on real PNG/JPEG files written by OpenCV."""

from __future__ import annotations

import struct
import zlib

import cv2
import numpy as np
import pytest

from alice.api.template_upload import TemplateRejectedError, decode_template, image_size


def encoded(ext: str, w: int, h: int, params: list[int] | None = None) -> bytes:
    image = np.random.default_rng(3).integers(0, 256, (h, w, 3), dtype=np.uint8)
    ok, buf = cv2.imencode(ext, image, params or [])
    assert ok
    return buf.tobytes()


@pytest.mark.parametrize(
    ("data", "expected"),
    [
        (encoded(".png", 37, 21), ("png", 37, 21)),
        (encoded(".jpg", 64, 48), ("jpeg", 64, 48)),
        (encoded(".jpg", 33, 17, [cv2.IMWRITE_JPEG_PROGRESSIVE, 1]), ("jpeg", 33, 17)),
        (encoded(".jpg", 50, 40, [cv2.IMWRITE_JPEG_OPTIMIZE, 1]), ("jpeg", 50, 40)),
    ],
    ids=["png", "jpeg", "progressive", "optimised"],
)
def test_size_is_read_from_the_header(data: bytes, expected: tuple[str, int, int]) -> None:
    assert image_size(data) == expected


def png_declaring(w: int, h: int) -> bytes:
    """A tiny but well-formed PNG that declares a w × h image (a decompression bomb)."""

    def chunk(kind: bytes, body: bytes) -> bytes:
        crc = zlib.crc32(kind + body) & 0xFFFFFFFF
        return struct.pack(">I", len(body)) + kind + body + struct.pack(">I", crc)

    ihdr = struct.pack(">IIBBBBB", w, h, 8, 0, 0, 0, 0)
    idat = zlib.compress(b"\0" * 64)
    return b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", ihdr) + chunk(b"IDAT", idat) + chunk(b"IEND", b"")


def test_a_bomb_is_refused_from_its_header_without_decoding() -> None:
    bomb = png_declaring(60_000, 60_000)  # 10 GB of pixels in ~100 bytes
    assert len(bomb) < 200
    assert image_size(bomb) == ("png", 60_000, 60_000)
    with pytest.raises(TemplateRejectedError, match="at most 640×480"):
        decode_template(bomb, 8, 640, 480)


def test_decoded_image_is_bgr_at_the_declared_size() -> None:
    image = np.zeros((20, 30, 3), np.uint8)
    image[:, :, 2] = 255  # red in BGR order
    ok, buf = cv2.imencode(".png", image)
    assert ok
    kind, decoded = decode_template(buf.tobytes(), 8, 640, 480)
    assert kind == "png" and decoded.shape == (20, 30, 3) and decoded.dtype == np.uint8
    assert decoded[0, 0].tolist() == [0, 0, 255]


def test_grey_png_decodes_to_three_channels() -> None:
    ok, buf = cv2.imencode(".png", np.full((16, 16), 77, np.uint8))
    assert ok
    _, decoded = decode_template(buf.tobytes(), 8, 640, 480)
    assert decoded.shape == (16, 16, 3) and int(decoded[5, 5, 1]) == 77


@pytest.mark.parametrize(
    ("data", "message"),
    [
        (b"", "found a file starting with nothing"),
        (b"BM" + bytes(60), "expected a PNG or JPEG"),
        (encoded(".png", 40, 40)[:-12], "IEND"),
        (encoded(".jpg", 40, 40)[:-100], "end-of-image"),
        (b"\xff\xd8\xff\xda" + bytes(20), "no frame header"),
        (b"\xff\xd8\x00\x00" + bytes(20), "marker expected at byte 2"),
        (png_declaring(40, 40), "cannot decode"),  # header fine, image data garbage
        (encoded(".png", 7, 40), "at least 8 px"),
        (encoded(".png", 40, 481), "at most 640×480"),
    ],
    ids=[
        "empty",
        "bmp",
        "png-truncated",
        "jpeg-truncated",
        "jpeg-no-sof",
        "jpeg-junk",
        "png-bad-data",
        "too-small",
        "too-tall",
    ],
)
def test_bad_uploads_are_refused_with_a_reason(data: bytes, message: str) -> None:
    with pytest.raises(TemplateRejectedError, match=message):
        decode_template(data, 8, 640, 480)
