"""Value types passed between stages: frozen, slotted, units in field names.

Image coordinates follow OpenCV: x to the right, y down, origin at the top-left pixel's
centre. The learner's *offsets* (target − image centre) use x right, y **up** (SPEC §2);
``Target.offset_px`` does that conversion so no stage repeats it.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import numpy.typing as npt


@dataclass(frozen=True, slots=True)
class Frame:
    """One camera image with its capture sequence number and monotonic capture time."""

    image: npt.NDArray[np.uint8]
    seq: int
    t_s: float


@dataclass(frozen=True, slots=True)
class Target:
    """Where a locator found the target in one processed (grey, decimated) image.

    ``x_px``/``y_px`` are the target's centre in processed-image pixels (sub-pixel),
    ``width_px``/``height_px`` the processed image size, ``score`` the locator's confidence
    in [0, 1], ``lost`` whether the locator decided the target is not in view.
    """

    x_px: float
    y_px: float
    score: float
    lost: bool
    width_px: int
    height_px: int
    frame_seq: int = 0
    t_s: float = 0.0

    @property
    def offset_px(self) -> tuple[float, float]:
        """(ex, ey): target − image centre, x right and y up, in processed pixels."""
        cx = (self.width_px - 1) / 2.0
        cy = (self.height_px - 1) / 2.0
        return (self.x_px - cx, cy - self.y_px)
