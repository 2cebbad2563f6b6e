"""Settings of the telemetry stage (the ``[telemetry]`` table of ``alice.toml``)."""

from __future__ import annotations

import shlex

from pydantic import BaseModel, ConfigDict, Field, field_validator, model_validator

from alice.telemetry.schema import ROBOT_ID_PATTERN, is_robot_id
from alice.telemetry.zenoh_config import DEFAULT_LISTEN, ZenohMode, ZenohSettings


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


_ANY_HOST = {"0.0.0.0": "127.0.0.1", "[::]": "[::1]"}


def _reachable(endpoint: str) -> str:
    """A listen endpoint as a local client connects to it (``0.0.0.0`` → ``127.0.0.1``)."""
    proto, _, rest = endpoint.partition("/")
    host, colon, port = rest.partition("#")[0].partition("?")[0].rpartition(":")
    if colon and host in _ANY_HOST:
        return f"{proto}/{_ANY_HOST[host]}:{port}"
    return endpoint


def monitor_command(settings: TelemetrySettings) -> str:
    """The ``alice monitor`` command that reaches this robot from its own machine.

    ``--connect`` names the robot's first listen endpoint (any-address made loopback), or,
    when it listens nowhere (client mode, or a peer of a router), the router it connects to;
    it is left out for the monitor's default (``tcp/127.0.0.1:7447``). TLS and user/password
    options follow the robot's settings (the password only ever as a file).
    """
    zenoh = settings.zenoh
    args = ["alice", "monitor", "--robot", settings.robot_id]
    listen = zenoh.active_listen()
    if listen:
        endpoint = _reachable(listen[0])
    elif zenoh.connect:
        endpoint = zenoh.connect[0]
        if zenoh.mode is ZenohMode.CLIENT:
            args += ["--mode", "client"]
    else:
        return shlex.join(args) + "  # unreachable: [telemetry.zenoh] neither listens nor connects"
    if endpoint != DEFAULT_LISTEN:
        args += ["--connect", endpoint]
    if endpoint.startswith("tls/"):
        ca = zenoh.tls_root_ca_path
        args += ["--tls-root-ca", str(ca) if ca is not None else "CA.pem"]
    if zenoh.username is not None:
        password_file = zenoh.password_file
        args += ["--user", zenoh.username, "--password-file", str(password_file or "FILE")]
    return shlex.join(args)
