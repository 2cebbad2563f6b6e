"""Does one servo cycle's traffic fit the window at the configured baud rate?"""

from __future__ import annotations

from alice.errors import ConfigError
from alice.servo.codec import OVERHEAD
from alice.servo.protocol import Heartbeat, SetTargets, Status

BITS_PER_BYTE = 10  # 8N1: start + 8 data + stop
HOST_BYTES_PER_CYCLE = 2 * OVERHEAD + SetTargets.payload_len() + Heartbeat.payload_len()
PIC_BYTES_PER_CYCLE = OVERHEAD + Status.payload_len()


def cycle_time_s(baud: int) -> float:
    """Wire time of the busier direction of one cycle (SET_TARGETS + HEARTBEAT vs STATUS)."""
    return max(HOST_BYTES_PER_CYCLE, PIC_BYTES_PER_CYCLE) * BITS_PER_BYTE / baud


def check_cycle_fits(baud: int, period_s: float, budget: float = 0.5) -> float:
    """The share of the window one cycle uses; ``ConfigError`` if above ``budget``."""
    used = cycle_time_s(baud) / period_s
    if used > budget:
        bytes_ = max(HOST_BYTES_PER_CYCLE, PIC_BYTES_PER_CYCLE)
        min_baud = bytes_ * BITS_PER_BYTE / (budget * period_s)
        raise ConfigError(
            f"servo.baud={baud}: one {period_s * 1e3:g} ms cycle sends {bytes_} bytes, which take "
            f"{cycle_time_s(baud) * 1e3:.1f} ms at that rate ({used:.0%} of the window, more than "
            f"the {budget:.0%} allowed); use at least {min_baud:.0f} baud (115200 is the default)"
        )
    return used
