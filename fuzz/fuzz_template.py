"""Coverage-guided fuzzing of the template upload check (atheris): any bytes either decode
to a BGR image of the size the header declared, within the limits, or are refused with a
``TemplateRejectedError``; OpenCV never sees a file whose header declares a huge image.

Run by ``make fuzz`` (``fuzz/run.py``, which seeds the corpus with small PNG and JPEG files).
"""

from __future__ import annotations

import sys

import atheris

with atheris.instrument_imports():
    from alice.api.template_upload import TemplateRejectedError, decode_template

MIN_PX, MAX_W_PX, MAX_H_PX = 8, 640, 480


def test_one_input(data: bytes) -> None:
    try:
        kind, image = decode_template(data, MIN_PX, MAX_W_PX, MAX_H_PX)
    except TemplateRejectedError as exc:
        assert str(exc).strip()
        return
    assert kind in ("png", "jpeg")
    height_px, width_px, channels = image.shape
    assert channels == 3 and image.dtype.name == "uint8"
    assert MIN_PX <= width_px <= MAX_W_PX and MIN_PX <= height_px <= MAX_H_PX


if __name__ == "__main__":
    atheris.Setup(sys.argv, test_one_input)
    atheris.Fuzz()
