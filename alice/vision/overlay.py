"""Drawing a located target onto a frame (for pictures, the live view and footage checks)."""

from __future__ import annotations

from typing import cast

import cv2
import numpy as np
import numpy.typing as npt

from alice.messages import Target
from alice.vision.preprocess import to_full_px

FOUND_BGR = (40, 220, 40)
LOST_BGR = (40, 40, 230)


def draw_target(
    image: npt.NDArray[np.uint8], target: Target, factor: int, box_px: tuple[int, int]
) -> npt.NDArray[np.uint8]:
    """A copy of ``image`` with the template box (full-resolution ``box_px`` = w, h) at the
    located centre, a line from the image centre (the offset the controller sees) and the
    score; green when found, red when lost."""
    grey = image.ndim == 2
    out = cast(
        npt.NDArray[np.uint8], cv2.cvtColor(image, cv2.COLOR_GRAY2BGR) if grey else image.copy()
    )
    colour = LOST_BGR if target.lost else FOUND_BGR
    shift = 4  # sub-pixel drawing: coordinates × 16
    x = to_full_px(target.x_px, factor)
    y = to_full_px(target.y_px, factor)
    w, h = box_px
    top_left = (round((x - (w - 1) / 2) * 16), round((y - (h - 1) / 2) * 16))
    bottom_right = (round((x + (w - 1) / 2) * 16), round((y + (h - 1) / 2) * 16))
    cv2.rectangle(out, top_left, bottom_right, colour, 2, cv2.LINE_AA, shift)
    centre = (round(x * 16), round(y * 16))
    cv2.drawMarker(out, (round(x), round(y)), colour, cv2.MARKER_CROSS, 12, 1, cv2.LINE_AA)
    cv2.circle(out, centre, 2 * 16, colour, -1, cv2.LINE_AA, shift)
    cy, cx = (out.shape[0] - 1) / 2, (out.shape[1] - 1) / 2
    cv2.line(out, (round(cx * 16), round(cy * 16)), centre, (255, 255, 255), 1, cv2.LINE_AA, shift)
    cv2.drawMarker(
        out, (round(cx), round(cy)), (255, 255, 255), cv2.MARKER_TILTED_CROSS, 10, 1, cv2.LINE_AA
    )
    label = f"{'lost, ' if target.lost else ''}score {target.score:.2f}"
    origin = (round(x - w / 2), max(14, round(y - h / 2) - 8))
    cv2.putText(out, label, origin, cv2.FONT_HERSHEY_SIMPLEX, 0.5, (0, 0, 0), 3, cv2.LINE_AA)
    cv2.putText(out, label, origin, cv2.FONT_HERSHEY_SIMPLEX, 0.5, colour, 1, cv2.LINE_AA)
    return out
