"""The lost decision's hysteresis on hand-written score sequences."""

from __future__ import annotations

import pytest

from alice.errors import ConfigError
from alice.vision.locator import LostHysteresis


def test_starts_lost_and_needs_the_upper_threshold_to_be_found() -> None:
    h = LostHysteresis(lose_below=0.4, regain_above=0.6)
    states = [h.update(s) for s in (0.5, 0.59, 0.6, 0.45, 0.41, 0.39, 0.5, 0.55, 0.61)]
    assert states == [True, True, False, False, False, True, True, True, False]


def test_reset_forgets_the_found_state() -> None:
    h = LostHysteresis(0.4, 0.6)
    assert h.update(0.9) is False
    h.reset()
    assert h.lost is True


@pytest.mark.parametrize(("low", "high"), [(0.7, 0.5), (-0.1, 0.5), (0.2, 1.2)])
def test_inconsistent_thresholds_are_rejected(low: float, high: float) -> None:
    with pytest.raises(ConfigError, match="lose_below"):
        LostHysteresis(low, high)
