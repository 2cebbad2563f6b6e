"""Template acquisition: lock-on regions, save/load round trip, and bad template files."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from alice.errors import ConfigError, InputFileError
from alice.vision.template import Region, Template, load_template, lock_on, save_template


@pytest.fixture
def frame() -> np.ndarray:
    return np.random.default_rng(11).integers(0, 256, (480, 640, 3), dtype=np.uint8)


def test_default_lock_on_is_the_centre_40_by_40(frame: np.ndarray) -> None:
    grey = (0.114 * frame[..., 0] + 0.587 * frame[..., 1] + 0.299 * frame[..., 2]).round()
    t = lock_on(frame)
    assert (t.w_px, t.h_px) == (40, 40)
    assert np.abs(t.image.astype(float) - grey[220:260, 300:340]).max() <= 1.0


def test_lock_on_a_given_region(frame: np.ndarray) -> None:
    t = lock_on(frame[:, :, 1], Region(10, 20, 30, 16))
    assert np.array_equal(t.image, frame[20:36, 10:40, 1])


@pytest.mark.parametrize(
    "region", [Region(620, 0, 40, 40), Region(-1, 0, 10, 10), Region(0, 0, 0, 5)]
)
def test_lock_on_outside_the_frame_is_rejected(frame: np.ndarray, region: Region) -> None:
    with pytest.raises(ConfigError, match="inside the 640×480 frame"):
        lock_on(frame, region)


def test_save_then_load_round_trips(tmp_path: Path, frame: np.ndarray) -> None:
    t = lock_on(frame)
    path = save_template(t, tmp_path / "insulator.png")
    assert np.array_equal(load_template(path).image, t.image)


def test_save_needs_an_image_suffix(tmp_path: Path) -> None:
    with pytest.raises(ConfigError, match="no image suffix"):
        save_template(Template(np.zeros((8, 8), np.uint8)), tmp_path / "template.txt")


def test_missing_template_file(tmp_path: Path) -> None:
    with pytest.raises(InputFileError, match="does not exist"):
        load_template(tmp_path / "nope.png")


def test_empty_template_file(tmp_path: Path) -> None:
    (tmp_path / "empty.png").write_bytes(b"")
    with pytest.raises(InputFileError, match="is empty"):
        load_template(tmp_path / "empty.png")


def test_non_image_template_file(tmp_path: Path) -> None:
    (tmp_path / "notes.png").write_text("this is not a picture\n")
    with pytest.raises(InputFileError, match="not an image OpenCV can read"):
        load_template(tmp_path / "notes.png")
