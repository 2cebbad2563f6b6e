"""The start-up check that one cycle's traffic fits the 20 ms window."""

from __future__ import annotations

import pytest

from alice.errors import ConfigError
from alice.servo.codec import encode
from alice.servo.protocol import Heartbeat, SetTargets, Status
from alice.servo.serial_link import SerialLink
from alice.servo.settings import ServoSettings
from alice.servo.window import (
    HOST_BYTES_PER_CYCLE,
    PIC_BYTES_PER_CYCLE,
    check_cycle_fits,
    cycle_time_s,
)


def test_bytes_per_cycle_match_the_frames() -> None:
    assert (
        HOST_BYTES_PER_CYCLE
        == 24
        == len(encode(SetTargets((0,) * 5), 0)) + len(encode(Heartbeat(0), 0))
    )
    assert PIC_BYTES_PER_CYCLE == 27 == len(encode(Status(0, (0,) * 5, 0, 0, 0, 0, 0, 0), 0))


def test_fits_at_default_baud() -> None:
    # 27 bytes × 10 bits / 115200 baud = 2.34 ms of a 20 ms window
    assert cycle_time_s(115_200) == pytest.approx(270 / 115_200)
    assert check_cycle_fits(115_200, 0.020) == pytest.approx(270 / 115_200 / 0.020)


def test_too_low_baud_is_refused_with_the_minimum() -> None:
    with pytest.raises(ConfigError) as err:
        check_cycle_fits(19_200, 0.020)  # 14.1 ms > 10 ms allowed
    text = str(err.value)
    assert "servo.baud=19200" in text
    assert "at least 27000 baud" in text


def test_serial_link_refuses_too_low_baud_before_opening_anything() -> None:
    with pytest.raises(ConfigError, match=r"servo\.baud=9600"):
        SerialLink(ServoSettings(device="/nonexistent/pic", baud=9600))
