"""Settings and request/response bodies of the control API.

Request bodies are strict (``"1"`` for an int, ``1.0`` for an int or ``true`` for a number is
a 422, not a silent coercion) and forbid unknown fields. :class:`ApiSettings` is not strict:
it is filled from TOML and from ``ALICE_API__*`` environment variables, whose values are
strings.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

from pydantic import BaseModel, ConfigDict, Field, SecretStr, field_validator

from alice.control import (
    CONTROLLER_NAMES,
    ControllerName,
    Grid,
    LocatorMethod,
    NuBarVariant,
)


class ApiSettings(BaseModel):
    """The ``[api]`` section of ``alice.toml``."""

    model_config = ConfigDict(extra="forbid")

    enabled: bool = True
    host: str = Field("127.0.0.1", min_length=1, description="listen address")
    port: int = Field(8080, ge=0, le=65535, description="listen port (0 = any free port)")
    token: SecretStr | None = Field(None, description="bearer token for mutating endpoints")
    token_file: Path | None = Field(None, description="file holding the bearer token")
    max_template_bytes: int = Field(2 * 1024 * 1024, ge=1024, le=32 * 1024 * 1024)
    min_template_px: int = Field(8, ge=2, le=256, description="smallest template side")
    max_template_px: int = Field(640, ge=8, le=4096, description="largest template side")
    max_json_bytes: int = Field(64 * 1024, ge=1024, le=1024 * 1024)
    stream_fps: float = Field(10.0, gt=0.0, le=30.0, description="MJPEG frames per second")
    max_stream_clients: int = Field(4, ge=1, le=64)
    max_connections: int = Field(
        512,
        ge=4,
        le=1024,
        description="open connections at most; at the cap a new one first reclaims an idle "
        "keep-alive connection, then the oldest one still sending its headers",
    )
    max_connections_per_peer: int = Field(
        8, ge=1, le=1024, description="open connections from one client address at most"
    )
    max_requests_in_flight: int = Field(
        16,
        ge=1,
        le=1024,
        description="requests being handled at once; beyond it 503, except GET /health and "
        "requests carrying the valid token (the operator's reserve)",
    )
    header_timeout_s: float = Field(
        3.0, gt=0.0, le=60.0, description="the request line and headers must arrive within this"
    )
    body_timeout_s: float = Field(
        30.0, gt=0.0, le=600.0, description="the whole body must arrive within this after them"
    )
    keep_alive_s: float = Field(5.0, gt=0.0, le=300.0, description="idle keep-alive is closed")
    max_header_bytes: int = Field(
        16 * 1024, ge=1024, le=1024 * 1024, description="request line + headers (431 beyond)"
    )
    max_header_count: int = Field(64, ge=8, le=1000, description="header lines (431 beyond)")
    max_multipart_parts: int = Field(
        4, ge=1, le=1000, description="parts of a multipart body, files and fields (413 beyond)"
    )
    template_upload_interval_s: float = Field(
        0.5,
        ge=0.0,
        le=60.0,
        description="template uploads are taken one at a time and at most one per this "
        "(429 otherwise), token or not: each costs ~10 ms of locator set-up",
    )
    drain_max_bytes: int = Field(
        64 * 1024 * 1024,
        ge=0,
        le=1024 * 1024 * 1024,
        description="after an answer given before the body was read (401, 413, 431), read and "
        "discard up to this much of it so the client sees the answer, not a reset",
    )
    drain_timeout_s: float = Field(5.0, ge=0.0, le=60.0, description="…for at most this long")
    thread_nice: int = Field(
        0,
        ge=0,
        le=19,
        description="nice value of the API thread (and the decode threads it starts); "
        "higher lets the kernel favour the control loop under CPU contention",
    )
    switch_interval_ms: float = Field(
        0.2,
        ge=0.0,
        le=100.0,
        description="sys.setswitchinterval while the API thread runs (0 = Python's 5 ms): how "
        "long the API thread may keep the GIL from the servo loop",
    )
    graceful_shutdown_s: float = Field(2.0, gt=0.0, le=30.0)
    snapshot_max_age_s: float = Field(
        0.02,
        ge=0.0,
        le=10.0,
        description="GET /status and /health answer from a snapshot at most this old "
        "(0 = rebuild on every request); any mutating request refreshes it",
    )


def _reject_null(value: Any) -> Any:
    if value is None:
        raise ValueError("null is not allowed; leave the field out to keep its current value")
    return value


class ParamsPatch(BaseModel):
    """Fields to change; omitted fields keep their values. Ranges are those of GET /params."""

    model_config = ConfigDict(strict=True, extra="forbid")

    alpha: float | None = None
    beta: float | None = None
    gamma: float | None = None
    epsilon: float | None = None
    delta_px: int | None = None
    grid: Grid | None = None
    nu_bar_variant: NuBarVariant | None = None
    t_min_steps: int | None = None
    t_max_steps: int | None = None
    decimation: int | None = None
    locator: LocatorMethod | None = None

    @field_validator("*", mode="before")
    @classmethod
    def _no_null(cls, value: Any) -> Any:
        return _reject_null(value)


class ControllerChoice(BaseModel):
    """Body of PUT /controller."""

    model_config = ConfigDict(strict=True, extra="forbid")

    name: ControllerName = Field(description="one of " + ", ".join(CONTROLLER_NAMES))


class ControllerState(BaseModel):
    active: ControllerName
    available: list[str] = Field(default_factory=lambda: list(CONTROLLER_NAMES))


class TemplateAccepted(BaseModel):
    format: str
    width_px: int
    height_px: int


class Ack(BaseModel):
    """An intent was posted; the owning stage carries it out on its next cycle."""

    intent: str
    accepted: bool = True


class Problem(BaseModel):
    """Error body for 401/409/413/503 answers."""

    detail: str
