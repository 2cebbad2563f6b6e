"""Servo limits and unit conversion: degrees ↔ pulse µs ↔ servo steps, clamping, slew.

One servo step is one pixel of the processed (160×120) image (SPEC §2): ``deg_per_step``
is the camera's field of view divided by the processed image size (60°/160 px horizontally,
45°/120 px vertically → 0.375°/step), and ``us_per_deg`` the servo's pulse width per degree
(a 180° servo over 500..2500 µs: 11.1 µs/°). Positions are measured from
``centre_pulse_us``; ``direction`` = −1 flips a servo mounted the other way round.
"""

from __future__ import annotations

from typing import Literal

from pydantic import BaseModel, ConfigDict, Field, model_validator

from alice.servo.protocol import HARDWARE_MAX_PULSE_US as _HW_MAX
from alice.servo.protocol import HARDWARE_MIN_PULSE_US as _HW_MIN
from alice.servo.protocol import Channel


class ServoLimits(BaseModel):
    """One channel's limits (all pulses in µs) and its unit conversion."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    min_pulse_us: int = 1000
    max_pulse_us: int = 2000
    park_pulse_us: int = 1500
    centre_pulse_us: int = 1500
    max_slew_us: int = Field(default=100, ge=1, le=2000, description="per 20 ms cycle")
    servo_min_pulse_us: int = Field(default=500, ge=_HW_MIN, le=_HW_MAX)
    servo_max_pulse_us: int = Field(default=2500, ge=_HW_MIN, le=_HW_MAX)
    us_per_deg: float = Field(default=2000.0 / 180.0, gt=0)
    deg_per_step: float = Field(default=0.375, gt=0)
    direction: Literal[1, -1] = 1
    speed_us_per_s: float = Field(
        default=6000.0,
        gt=0,
        le=100_000,
        description="the servo's own speed, pulse µs per second (its datasheet's no-load"
        " figure: 60° in 0.11 s is 6060 µs/s at 11.1 µs/°); the pose-at-capture estimate"
        " follows the driven pulse at this speed",
    )

    @model_validator(mode="after")
    def _consistent(self) -> ServoLimits:
        lo, hi = self.servo_min_pulse_us, self.servo_max_pulse_us
        if lo >= hi:
            raise ValueError(
                f"servo_min_pulse_us={lo} must be below servo_max_pulse_us={hi} "
                "(the servo's own range from its datasheet)"
            )
        for name in ("min_pulse_us", "max_pulse_us"):
            value = getattr(self, name)
            if not lo <= value <= hi:
                raise ValueError(
                    f"{name}={value} is outside the servo's range {lo}..{hi} µs; set it "
                    "inside that range (or widen servo_min/max_pulse_us if the datasheet allows)"
                )
        if self.min_pulse_us >= self.max_pulse_us:
            raise ValueError(
                f"min_pulse_us={self.min_pulse_us} must be below max_pulse_us={self.max_pulse_us}"
            )
        for name in ("park_pulse_us", "centre_pulse_us"):
            value = getattr(self, name)
            if not self.min_pulse_us <= value <= self.max_pulse_us:
                raise ValueError(
                    f"{name}={value} must lie within min_pulse_us..max_pulse_us "
                    f"({self.min_pulse_us}..{self.max_pulse_us})"
                )
        return self

    @property
    def us_per_step(self) -> float:
        return self.us_per_deg * self.deg_per_step


def deg_to_us(limits: ServoLimits, deg: float) -> float:
    """Pulse width of an angle from centre (not clamped)."""
    return limits.centre_pulse_us + limits.direction * deg * limits.us_per_deg


def us_to_deg(limits: ServoLimits, pulse_us: float) -> float:
    return limits.direction * (pulse_us - limits.centre_pulse_us) / limits.us_per_deg


def steps_to_us(limits: ServoLimits, steps: float) -> float:
    """Pulse width of a position in servo steps from centre (not clamped)."""
    return deg_to_us(limits, steps * limits.deg_per_step)


def us_to_steps(limits: ServoLimits, pulse_us: float) -> float:
    return us_to_deg(limits, pulse_us) / limits.deg_per_step


def clamp_us(limits: ServoLimits, pulse_us: float) -> float:
    return min(max(pulse_us, limits.min_pulse_us), limits.max_pulse_us)


def slew_limit(previous_us: float, target_us: float, max_step_us: float) -> float:
    """Move from ``previous_us`` toward ``target_us`` by at most ``max_step_us``."""
    delta = target_us - previous_us
    if delta > max_step_us:
        return previous_us + max_step_us
    if delta < -max_step_us:
        return previous_us - max_step_us
    return target_us


def _camera_axis(min_us: int, max_us: int) -> ServoLimits:
    return ServoLimits(min_pulse_us=min_us, max_pulse_us=max_us, max_slew_us=100)


class ChannelLimits(BaseModel):
    """Limits of the five channels, in wire order."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    pan: ServoLimits = Field(default_factory=lambda: _camera_axis(600, 2400))
    tilt: ServoLimits = Field(default_factory=lambda: _camera_axis(900, 2100))
    grip_left: ServoLimits = Field(default_factory=lambda: ServoLimits(max_slew_us=50))
    grip_right: ServoLimits = Field(default_factory=lambda: ServoLimits(max_slew_us=50))
    drive: ServoLimits = Field(default_factory=lambda: ServoLimits(max_slew_us=20))

    def of(self, channel: Channel) -> ServoLimits:
        limits: ServoLimits = getattr(self, channel.name.lower())
        return limits

    def in_order(self) -> tuple[ServoLimits, ...]:
        return tuple(self.of(channel) for channel in Channel)
