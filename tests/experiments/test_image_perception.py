"""Image-level perception: the Table I loop closed through rendered frames and a locator."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from alice.errors import ConfigError
from alice.experiments.engine import run_specs as run_geometric
from alice.experiments.image_perception import (
    ImagePerceptionSettings,
    ImageWorld,
    run_specs,
    run_specs_with_stats,
    settings_from_env,
)
from alice.experiments.table1 import COLUMNS, RunSpec
from alice.learning.params import Algorithm


def short_specs(column: str, algorithms: list[Algorithm], seconds: float = 2.0) -> list[RunSpec]:
    scenario = dataclasses.replace(COLUMNS[column], duration_s=seconds)
    return [RunSpec(a, column, 3, scenario) for a in algorithms]


def test_located_offset_equals_the_true_offset_in_clean_frames() -> None:
    world = ImageWorld(ImagePerceptionSettings(), (160, 120), seed=0)
    camera = np.array([50.0, 0.0])
    for target in ([50.0, 0.0], [52.0, -3.0], [41.5, 6.25]):
        ex, ey = world.offset(camera, np.array(target), 0.0)
        assert (ex, ey) == pytest.approx((target[0] - 50.0, target[1]), abs=0.35)
    assert world.stats().lost_fraction == 0.0


def test_clean_image_loop_tracks_like_the_geometric_one() -> None:
    specs = short_specs("1min", [Algorithm.CLASSICAL, Algorithm.ACTOR_CRITIC])
    image = run_specs_with_stats(specs, ImagePerceptionSettings())
    geometric = run_geometric(specs)
    for (record, stats), geo in zip(image, geometric, strict=True):
        assert (record.algorithm, record.column, record.seed) == (geo.algorithm, geo.column, 3)
        assert record.n_steps == geo.n_steps == 100
        assert record.summary().keys() == geo.summary().keys()
        assert stats.lost_fraction == 0.0 and stats.perception_rms_px < 0.5
        assert record.rms_px == pytest.approx(geo.rms_px, abs=0.3)


def test_noise_column_adds_its_perception_noise_on_top() -> None:
    specs = short_specs("noise", [Algorithm.CLASSICAL])
    ((_, stats),) = run_specs_with_stats(specs, ImagePerceptionSettings())
    assert stats.perception_rms_px < 0.5  # the locator itself; the column's noise comes after
    (record,) = run_specs(specs)
    (geo,) = run_geometric(specs)
    assert record.rms_px == pytest.approx(geo.rms_px, abs=0.5)


def test_settings_come_from_alice_image_variables() -> None:
    s = settings_from_env({"ALICE_IMAGE__DRIFT_GAIN": "0.2", "ALICE_IMAGE__LOCATOR": "zssd"})
    assert (s.drift_gain, s.locator) == (0.2, "zssd")
    with pytest.raises(ConfigError, match="drift_gain"):
        settings_from_env({"ALICE_IMAGE__DRIFT_GAIN": "2"})
