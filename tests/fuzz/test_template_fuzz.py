"""Fuzzing the template upload check: any bytes, and damaged real PNG/JPEG files, either
decode to a BGR image of the declared size within the limits or are refused with a
``TemplateRejectedError`` (the API's 422). Anything else (a ``cv2.error``, an
``IndexError`` from a header parser) would be a 500. Real images in other formats (BMP,
TIFF, WebP, PPM) are refused too: only PNG and JPEG are templates.

``tests/api/test_api.py`` and ``test_api_template.py`` already cover oversized uploads
(413), text, GIF, truncation, tiny/huge sizes and header bombs by example.
"""

from __future__ import annotations

import cv2
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from alice.api.template_upload import TemplateRejectedError, decode_template

MIN_PX, MAX_W_PX, MAX_H_PX = 8, 640, 480


def encoded(ext: str, w_px: int = 40, h_px: int = 30) -> bytes:
    image = np.random.default_rng(3).integers(0, 256, (h_px, w_px, 3), dtype=np.uint8)
    ok, buf = cv2.imencode(ext, image)
    assert ok
    return buf.tobytes()


SEEDS = [encoded(".png"), encoded(".jpg"), encoded(".png", 9, 700), encoded(".jpg", 8, 8)]


def assert_decodes_or_is_refused(data: bytes) -> None:
    try:
        kind, image = decode_template(data, MIN_PX, MAX_W_PX, MAX_H_PX)
    except TemplateRejectedError as exc:
        assert str(exc).strip()
        return
    assert kind in ("png", "jpeg")
    assert image.dtype == np.uint8 and image.ndim == 3 and image.shape[2] == 3
    assert MIN_PX <= image.shape[1] <= MAX_W_PX and MIN_PX <= image.shape[0] <= MAX_H_PX


@settings(max_examples=200, deadline=None, derandomize=True)
@given(st.binary(max_size=400))
def test_random_bytes_are_refused_or_decoded(data: bytes) -> None:
    assert_decodes_or_is_refused(data)


@settings(max_examples=200, deadline=None, derandomize=True)
@given(
    st.sampled_from(SEEDS),
    st.lists(
        st.tuples(st.integers(0, 10**5), st.integers(0, 255), st.sampled_from(["x", "cut", "ins"])),
        min_size=1,
        max_size=6,
    ),
)
def test_damaged_png_and_jpeg_files_are_refused_or_decoded(
    seed: bytes, edits: list[tuple[int, int, str]]
) -> None:
    data = bytearray(seed)
    for position, value, kind in edits:
        at = position % (len(data) + 1)
        if kind == "x" and at < len(data):
            data[at] ^= value or 1
        elif kind == "cut":
            del data[at:]
        else:
            data[at:at] = bytes((value,))
    assert_decodes_or_is_refused(bytes(data))


@pytest.mark.parametrize("ext", [".bmp", ".tiff", ".webp", ".ppm"])
def test_real_images_in_other_formats_are_refused(ext: str) -> None:
    with pytest.raises(TemplateRejectedError, match="expected a PNG or JPEG"):
        decode_template(encoded(ext), MIN_PX, MAX_W_PX, MAX_H_PX)


def test_a_png_that_is_also_a_zip_or_script_is_checked_as_a_png() -> None:
    # a polyglot: a valid PNG with a payload appended after IEND decodes as the PNG only
    polyglot = encoded(".png") + b"PK\x03\x04#!/bin/sh\nrm -rf /\n"
    with pytest.raises(TemplateRejectedError, match="IEND"):
        decode_template(polyglot, MIN_PX, MAX_W_PX, MAX_H_PX)
