"""Settings of the telemetry stage (the ``[telemetry]`` table of ``alice.toml``)."""

from __future__ import annotations

from pydantic import BaseModel, ConfigDict, Field, field_validator, model_validator

from alice.telemetry.schema import ROBOT_ID_PATTERN, is_robot_id
from alice.telemetry.zenoh_config import ZenohSettings


class TelemetrySettings(BaseModel):
    """What the robot publishes over Zenoh, how often, and how it joins the network.

    ``enabled = false`` runs the daemon with a null sink (no Zenoh session at all).
    ``jpeg_width_px`` scales frames down before encoding (``0`` keeps the camera size).
    """

    model_config = ConfigDict(frozen=True, extra="forbid")

    enabled: bool = True
    robot_id: str = Field(
        default="alice2", description=f"one key chunk matching {ROBOT_ID_PATTERN}"
    )
    zenoh: ZenohSettings = ZenohSettings()
    frame_rate_hz: float = Field(default=10.0, ge=0.0, le=60.0, description="0 disables frames")
    jpeg_quality: int = Field(default=80, ge=10, le=100)
    jpeg_width_px: int = Field(default=640, ge=0, le=4096)
    forward_camera_jpeg: bool = Field(
        default=True,
        description="send a camera's own JPEG as captured when it is already jpeg_width_px "
        "wide (the viewer draws the box); false: decode, draw and re-encode every frame sent",
    )
    reconnect_min_s: float = Field(default=1.0, gt=0.0, le=60.0)
    reconnect_max_s: float = Field(default=30.0, gt=0.0, le=600.0)

    @field_validator("robot_id")
    @classmethod
    def _robot_id(cls, value: str) -> str:
        if not is_robot_id(value):
            raise ValueError(
                f"robot_id {value!r} must be one Zenoh key chunk: letters, digits, '_', '.', '-' "
                "(no '/', '*', '$', '?', '#', spaces), at most 64 characters"
            )
        return value

    @model_validator(mode="after")
    def _backoff_ordered(self) -> TelemetrySettings:
        if self.reconnect_min_s > self.reconnect_max_s:
            raise ValueError("reconnect_min_s must not exceed reconnect_max_s")
        return self

    @property
    def frame_period_s(self) -> float | None:
        """Seconds between published frames, or ``None`` when frames are off."""
        return None if self.frame_rate_hz == 0 else 1.0 / self.frame_rate_hz
