"""Servo limits, unit conversion, clamping and slew (expected values worked by hand)."""

from __future__ import annotations

import pytest

from alice.config import validate
from alice.errors import ConfigError
from alice.servo.limits import (
    ChannelLimits,
    ServoLimits,
    clamp_us,
    deg_to_us,
    slew_limit,
    steps_to_us,
    us_to_deg,
    us_to_steps,
)
from alice.servo.protocol import Channel
from alice.servo.settings import ServoSettings


def test_default_conversion_chain() -> None:
    lim = ServoLimits()
    # 180° over 2000 µs → 11.11 µs/°; 0.375 °/step → 4.1667 µs/step
    assert deg_to_us(lim, 90.0) == pytest.approx(2500.0)
    assert deg_to_us(lim, -45.0) == pytest.approx(1000.0)
    assert us_to_deg(lim, 1000.0) == pytest.approx(-45.0)
    assert lim.us_per_step == pytest.approx(2000.0 / 180.0 * 0.375)
    assert steps_to_us(lim, 12.0) == pytest.approx(1550.0)  # 12 × 4.1667 = 50 µs
    assert us_to_steps(lim, 1450.0) == pytest.approx(-12.0)


def test_reversed_servo_and_other_centre() -> None:
    lim = ServoLimits(centre_pulse_us=1600, direction=-1, us_per_deg=10.0, deg_per_step=0.5)
    assert steps_to_us(lim, 4.0) == pytest.approx(1580.0)  # 4 × 0.5° × 10 µs, flipped
    assert us_to_steps(lim, 1580.0) == pytest.approx(4.0)


def test_clamp_and_slew() -> None:
    lim = ServoLimits(min_pulse_us=900, max_pulse_us=2100)
    assert clamp_us(lim, 2500.0) == 2100
    assert clamp_us(lim, 100.0) == 900
    assert clamp_us(lim, 1234.5) == 1234.5
    assert slew_limit(1500.0, 1800.0, 100.0) == 1600.0
    assert slew_limit(1500.0, 1000.0, 100.0) == 1400.0
    assert slew_limit(1500.0, 1550.0, 100.0) == 1550.0


def test_channels_in_wire_order() -> None:
    limits = ChannelLimits()
    assert limits.of(Channel.TILT) is limits.tilt
    assert limits.in_order()[Channel.DRIVE] is limits.drive
    assert (limits.pan.min_pulse_us, limits.pan.max_pulse_us) == (600, 2400)


@pytest.mark.parametrize(
    ("fields", "needle"),
    [
        ({"max_pulse_us": 2600}, "max_pulse_us=2600 is outside the servo's range 500..2500"),
        ({"min_pulse_us": 400}, "min_pulse_us=400 is outside the servo's range"),
        (
            {"servo_max_pulse_us": 2000, "max_pulse_us": 2100},
            "max_pulse_us=2100 is outside the servo's range 500..2000",
        ),
        ({"min_pulse_us": 1800, "max_pulse_us": 1700}, "min_pulse_us=1800 must be below"),
        ({"park_pulse_us": 2200}, "park_pulse_us=2200 must lie within"),
        ({"max_slew_us": 0}, "max_slew_us"),
        ({"servo_max_pulse_us": 3000}, "servo_max_pulse_us"),
    ],
)
def test_limits_outside_the_servo_range_are_refused(fields: dict[str, int], needle: str) -> None:
    with pytest.raises(ConfigError) as err:
        validate(ServoSettings, {"limits": {"tilt": fields}}, source="alice.toml [servo]")
    text = str(err.value)
    assert needle in text
    assert "limits.tilt" in text
