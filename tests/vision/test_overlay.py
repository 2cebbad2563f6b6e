"""The target overlay: box where the target is, green when found, red when lost."""

from __future__ import annotations

import numpy as np

from alice.messages import Target
from alice.vision.overlay import FOUND_BGR, LOST_BGR, draw_target


def target(lost: bool) -> Target:
    # processed (×4) centre 49.625, 29.625 → full resolution 200, 120
    return Target(49.625, 29.625, 0.9, lost, 160, 120)


def test_box_is_drawn_around_the_full_resolution_centre() -> None:
    image = np.zeros((480, 640, 3), np.uint8)
    out = draw_target(image, target(False), 4, (40, 40))
    assert image.max() == 0  # the input is untouched
    green = np.all(out == FOUND_BGR, axis=2)
    green[:96] = False  # the score label sits above the box
    ys, xs = np.nonzero(green)
    # the box edges run through x = 200 ± 19.5 and y = 120 ± 19.5 (2 px wide lines)
    assert abs(np.percentile(xs, 1) - 180.5) <= 2.0
    assert abs(np.percentile(xs, 99) - 219.5) <= 2.0
    assert abs(np.percentile(ys, 1) - 100.5) <= 2.0
    assert abs(np.percentile(ys, 99) - 139.5) <= 2.0


def test_lost_targets_are_drawn_red_and_grey_input_is_accepted() -> None:
    out = draw_target(np.zeros((480, 640), np.uint8), target(True), 4, (40, 40))
    assert out.shape == (480, 640, 3)
    assert np.all(out == LOST_BGR, axis=2).sum() > 100
    assert not np.all(out == FOUND_BGR, axis=2).any()
