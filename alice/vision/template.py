"""Template acquisition: load from an image file, lock on to a region of a frame, save.

A template is kept as a full-resolution grey image; each locator decimates it with its own
factor, so one template serves every decimation.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np
import numpy.typing as npt

from alice.errors import ConfigError, InputFileError
from alice.vision.preprocess import GreyImage, to_grey

IMAGE_SUFFIXES: tuple[str, ...] = (".png", ".bmp", ".pgm", ".ppm", ".jpg", ".jpeg", ".tif", ".tiff")


@dataclass(frozen=True, slots=True)
class Region:
    """A rectangle in full-resolution pixels: top-left corner and size."""

    x_px: int
    y_px: int
    w_px: int
    h_px: int


@dataclass(frozen=True, slots=True)
class Template:
    """A full-resolution grey template image."""

    image: GreyImage

    @property
    def w_px(self) -> int:
        return int(self.image.shape[1])

    @property
    def h_px(self) -> int:
        return int(self.image.shape[0])


def centre_region(frame_w_px: int, frame_h_px: int, w_px: int = 40, h_px: int = 40) -> Region:
    """The ``w_px``×``h_px`` region centred in a frame (the default lock-on region)."""
    return Region((frame_w_px - w_px) // 2, (frame_h_px - h_px) // 2, w_px, h_px)


def lock_on(image: npt.NDArray[np.uint8], region: Region | None = None) -> Template:
    """Cut a template from ``image`` (BGR or grey) at ``region`` (default: centre 40×40)."""
    grey = to_grey(image)
    frame_h_px, frame_w_px = grey.shape
    r = region or centre_region(frame_w_px, frame_h_px)
    inside = (
        r.w_px > 0
        and r.h_px > 0
        and r.x_px >= 0
        and r.y_px >= 0
        and r.x_px + r.w_px <= frame_w_px
        and r.y_px + r.h_px <= frame_h_px
    )
    if not inside:
        raise ConfigError(
            f"lock-on region x={r.x_px} y={r.y_px} w={r.w_px} h={r.h_px} is not a non-empty "
            f"rectangle inside the {frame_w_px}×{frame_h_px} frame; pick one that fits"
        )
    patch = grey[r.y_px : r.y_px + r.h_px, r.x_px : r.x_px + r.w_px]
    return Template(np.ascontiguousarray(patch))


def load_template(path: str | Path) -> Template:
    """Read a template image file (any format OpenCV reads) as grey."""
    p = Path(path)
    if not p.is_file():
        raise InputFileError(f"template file {str(p)!r} does not exist; check the path")
    if p.stat().st_size == 0:
        raise InputFileError(f"template file {str(p)!r} is empty; expected an image (PNG, BMP…)")
    image = cv2.imread(str(p), cv2.IMREAD_GRAYSCALE)
    if image is None or image.size == 0:
        raise InputFileError(
            f"template file {str(p)!r} is not an image OpenCV can read; "
            f"expected one of {', '.join(IMAGE_SUFFIXES)}"
        )
    return Template(np.asarray(image, dtype=np.uint8))


def save_template(template: Template, path: str | Path) -> Path:
    """Write the template as an image file (lossless formats recommended: PNG, BMP, PGM)."""
    p = Path(path)
    if p.suffix.lower() not in IMAGE_SUFFIXES:
        raise ConfigError(
            f"template path {str(p)!r} has no image suffix; use one of {', '.join(IMAGE_SUFFIXES)}"
        )
    try:
        ok = cv2.imwrite(str(p), template.image)
    except cv2.error as exc:
        raise InputFileError(f"cannot write template {str(p)!r}: {exc}") from None
    if not ok:
        raise InputFileError(f"cannot write template {str(p)!r}; check the folder exists")
    return p
