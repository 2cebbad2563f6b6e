"""Settings of the PIC link and the servo scheduler (the ``[servo]`` table of alice.toml)."""

from __future__ import annotations

from pydantic import BaseModel, ConfigDict, Field

from alice.servo.limits import ChannelLimits


class ServoSettings(BaseModel):
    """Where the PIC is, how fast the link runs, and how the 20 ms cycle behaves."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    device: str = Field(
        default="/dev/alice-pic", description="stable path: /dev/serial/by-id/... or a udev symlink"
    )
    baud: int = Field(default=115_200, gt=0)
    period_ms: float = Field(default=20.0, gt=0, description="servo refresh window")
    stale_after_ms: float = Field(default=100.0, gt=0, description="older: hold")
    watchdog_ms: int = Field(default=250, ge=20, le=10_000, description="PIC watchdog timeout")
    request_timeout_ms: float = Field(default=50.0, gt=0, description="wait for one reply")
    request_attempts: int = Field(default=3, ge=1)
    reply_timeout_ms: float = Field(
        default=200.0, gt=0, description="no STATUS for this long after a heartbeat → device lost"
    )
    connect_timeout_ms: float = Field(
        default=5000.0, gt=0, description="first connection: give up (with an error) after this"
    )
    reconnect_min_ms: float = Field(default=50.0, gt=0)
    reconnect_max_ms: float = Field(default=800.0, gt=0)
    window_budget: float = Field(
        default=0.5, gt=0, le=1.0, description="share of the window one cycle's bytes may use"
    )
    auto_clear_faults: bool = Field(
        default=True,
        description="on a latched fault: restart the session",
    )
    limits: ChannelLimits = Field(default_factory=ChannelLimits)
