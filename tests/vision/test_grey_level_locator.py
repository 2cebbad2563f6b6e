"""The average grey-level locator on rendered frames: coarse but right, and its lost decision."""

from __future__ import annotations

import numpy as np
import pytest

from alice.errors import ConfigError
from alice.messages import Frame
from alice.sim.sim_camera import SimCamera
from alice.vision.grey_level_locator import GreyLevelLocator, cell_means
from alice.vision.preprocess import to_processed_px
from alice.vision.template import Template

TARGETS = [(0.0, 0.0), (41.0, -13.0), (-120.0, 60.0), (150.0, 90.0), (-75.5, -101.25)]


@pytest.mark.parametrize("k", [2, 4])
def test_finds_the_target_to_within_a_processed_pixel(
    sim_camera: SimCamera, template: Template, k: int
) -> None:
    locator = GreyLevelLocator(template, k)
    for target in TARGETS:
        found = locator.locate(Frame(sim_camera.render((0.0, 0.0), target, 0.0), 0, 0.0))
        x, y = sim_camera.image_position((0.0, 0.0), target)
        assert not found.lost
        assert abs(found.x_px - to_processed_px(x, k)) <= 1.0
        assert abs(found.y_px - to_processed_px(y, k)) <= 1.0


def test_lost_out_of_view_and_found_again(sim_camera: SimCamera, template: Template) -> None:
    locator = GreyLevelLocator(template, 4)
    states = [
        locator.locate(Frame(sim_camera.render((0.0, 0.0), t, 0.0), 0, 0.0)).lost
        for t in [(0.0, 0.0), (900.0, 0.0), (0.0, -800.0), (10.0, 10.0)]
    ]
    assert states == [False, True, True, False]


def test_cell_means_by_hand() -> None:
    image = np.arange(16, dtype=np.uint8).reshape(4, 4)
    means = cell_means(image, 2, 2)
    assert means.shape == (3, 3)
    assert means[0, 0] == pytest.approx((0 + 1 + 4 + 5) / 4)
    assert means[2, 1] == pytest.approx((9 + 10 + 13 + 14) / 4)


def test_too_many_cells_is_rejected(template: Template) -> None:
    with pytest.raises(ConfigError, match="cells must be between 1 and"):
        GreyLevelLocator(template, 8, cells=6)
