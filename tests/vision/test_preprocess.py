"""Grey conversion and block-average decimation against hand-computed references."""

from __future__ import annotations

import numpy as np
import pytest

from alice.errors import ConfigError
from alice.vision.preprocess import (
    decimate,
    preprocess,
    to_full_px,
    to_grey,
    to_processed_px,
)


def block_mean(grey: np.ndarray, k: int) -> np.ndarray:
    h, w = grey.shape
    return grey.reshape(h // k, k, w // k, k).astype(np.float64).mean(axis=(1, 3))


@pytest.fixture
def grey() -> np.ndarray:
    return np.random.default_rng(3).integers(0, 256, (96, 128), dtype=np.uint8)


def test_grey_uses_bt601_weights() -> None:
    bgr = np.array([[[0, 0, 200], [0, 200, 0], [200, 0, 0], [10, 20, 30]]], np.uint8)
    expected = [0.299 * 200, 0.587 * 200, 0.114 * 200, 0.299 * 30 + 0.587 * 20 + 0.114 * 10]
    assert np.abs(to_grey(bgr)[0].astype(float) - expected).max() <= 0.5 + 1e-9


def test_grey_passes_grey_through_and_rejects_odd_channel_counts(grey: np.ndarray) -> None:
    assert to_grey(grey) is grey
    with pytest.raises(ConfigError, match="2 channels"):
        to_grey(np.zeros((4, 4, 2), np.uint8))


def test_factor_one_is_identity(grey: np.ndarray) -> None:
    assert np.array_equal(decimate(grey, 1), grey)


def test_factor_two_is_the_rounded_block_mean(grey: np.ndarray) -> None:
    out = decimate(grey, 2)
    assert out.shape == (48, 64)
    assert np.abs(out - block_mean(grey, 2)).max() <= 0.5


@pytest.mark.parametrize("k", [4, 8])
def test_cascaded_factors_round_at_most_half_a_level_per_halving(grey: np.ndarray, k: int) -> None:
    out = decimate(grey, k)
    assert out.shape == (96 // k, 128 // k)
    halvings = {4: 2, 8: 3}[k]
    assert np.abs(out - block_mean(grey, k)).max() <= 0.5 * halvings


def test_uniform_blocks_decimate_exactly() -> None:
    blocks = np.kron(np.arange(12, dtype=np.uint8).reshape(3, 4) * 20, np.ones((8, 8), np.uint8))
    for k in (2, 4, 8):
        assert np.array_equal(decimate(blocks, k)[:: 8 // k, :: 8 // k], blocks[::8, ::8])


def test_factor_that_does_not_divide_names_size_and_allowed() -> None:
    with pytest.raises(
        ConfigError, match=r"8 does not divide the 644×484 frame; use one of 1, 2, 4"
    ):
        decimate(np.zeros((484, 644), np.uint8), 8)


def test_unknown_factor_is_rejected() -> None:
    with pytest.raises(ConfigError, match="one of 1, 2, 4, 8; got 3"):
        preprocess(np.zeros((48, 48, 3), np.uint8), 3)


def test_coordinate_mapping_by_hand() -> None:
    # processed pixel 0 at ×4 covers full pixels 0..3, centre 1.5
    assert to_full_px(0.0, 4) == 1.5
    assert to_full_px(10.0, 2) == 20.5
    assert to_processed_px(319.5, 4) == 79.5
    assert to_processed_px(to_full_px(12.25, 8), 8) == 12.25
