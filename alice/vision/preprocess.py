"""Grey conversion and decimation by block averaging (the paper's ToGrayAndDecimateAndAverage).

Decimation by ``k`` replaces each k×k block of the grey image with its mean. Factor 2 is one
``cv2.resize(INTER_AREA)`` halving, which OpenCV computes as the mean of the 2×2 block
rounded to the nearest grey level. Factors 4 and 8 cascade that halving (3–6× faster on
OpenCV 5.1 than a single INTER_AREA resize by 4 or 8, see docs/BENCHMARKS.md); each stage
rounds, so a pixel may differ from the exact block mean by up to 0.5 grey level per halving
(1 at ×4, 1.5 at ×8).

Coordinates: processed pixel ``j`` covers full-resolution pixels ``[j·k, j·k + k − 1]``,
so its centre is at full-resolution ``j·k + (k − 1)/2`` (see ``to_full_px``).
"""

from __future__ import annotations

from typing import cast

import cv2
import numpy as np
import numpy.typing as npt

from alice.errors import ConfigError

DECIMATION_FACTORS: tuple[int, ...] = (1, 2, 4, 8)

GreyImage = npt.NDArray[np.uint8]


def check_factor(factor: int) -> int:
    """Return ``factor`` if it is an allowed decimation factor, else raise ``ConfigError``."""
    if factor not in DECIMATION_FACTORS:
        allowed = ", ".join(str(k) for k in DECIMATION_FACTORS)
        raise ConfigError(f"decimation factor must be one of {allowed}; got {factor!r}")
    return factor


def check_divides(width_px: int, height_px: int, factor: int) -> None:
    """Raise ``ConfigError`` unless ``factor`` divides both image dimensions."""
    check_factor(factor)
    if width_px % factor or height_px % factor:
        allowed = [k for k in DECIMATION_FACTORS if width_px % k == 0 and height_px % k == 0]
        raise ConfigError(
            f"decimation factor {factor} does not divide the {width_px}×{height_px} frame; "
            f"use one of {', '.join(map(str, allowed))} for this source"
        )


def to_grey(image: npt.NDArray[np.uint8]) -> GreyImage:
    """BGR (H×W×3), BGRA (H×W×4) or grey (H×W) uint8 → grey uint8 (ITU-R 601 weights)."""
    if image.ndim == 2:
        return image
    channels = image.shape[2]
    if channels == 3:
        return cast(GreyImage, cv2.cvtColor(image, cv2.COLOR_BGR2GRAY))
    if channels == 4:
        return cast(GreyImage, cv2.cvtColor(image, cv2.COLOR_BGRA2GRAY))
    if channels == 1:
        return image[:, :, 0]
    raise ConfigError(f"expected a grey, BGR or BGRA image; got {channels} channels")


def decimate(grey: GreyImage, factor: int) -> GreyImage:
    """Block-average ``grey`` by ``factor`` (1, 2, 4, 8); the factor must divide its size."""
    height_px, width_px = grey.shape[:2]
    check_divides(width_px, height_px, factor)
    out = grey
    while factor > 1:
        height_px //= 2
        width_px //= 2
        out = cast(GreyImage, cv2.resize(out, (width_px, height_px), interpolation=cv2.INTER_AREA))
        factor //= 2
    return out


def preprocess(image: npt.NDArray[np.uint8], factor: int) -> GreyImage:
    """Grey conversion then decimation by ``factor``: what every locator sees."""
    return decimate(to_grey(image), factor)


def to_full_px(processed_px: float, factor: int) -> float:
    """A processed-image coordinate → the full-resolution coordinate of the same point."""
    return processed_px * factor + (factor - 1) / 2.0


def to_processed_px(full_px: float, factor: int) -> float:
    """A full-resolution coordinate → the processed-image coordinate of the same point."""
    return (full_px - (factor - 1) / 2.0) / factor
