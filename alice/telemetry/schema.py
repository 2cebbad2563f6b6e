"""The telemetry contract: key expressions and payload schemas, shared by robot and monitor.

Everything the robot publishes lives under ``alice/<robot_id>/``:

============================  =========================================================
key expression                payload
============================  =========================================================
``alice/<id>/state``          :class:`StateRecord` JSON, one per controller step (50 Hz)
``alice/<id>/frame``          annotated JPEG bytes; attachment = :class:`FrameInfo` JSON
``alice/<id>/episode``        :class:`EpisodeRecord` JSON, one per finished episode
``alice/<id>/health``         :class:`HealthRecord` JSON, about once a second
``alice/<id>/alive``          liveliness token (no payload): present while the robot runs
============================  =========================================================

Every JSON object carries ``"schema": 1``. Within schema 1 fields are only ever *added*
(readers ignore fields they do not know); a change that would break a reader bumps the
number, and a reader refuses a schema newer than its own (:func:`check_schema`).
"""

from __future__ import annotations

import re
from enum import IntEnum
from typing import Any

from pydantic import BaseModel, ConfigDict, Field

SCHEMA_VERSION = 1
KEY_ROOT = "alice"
ROBOT_ID_PATTERN = r"^[A-Za-z0-9][A-Za-z0-9_.-]{0,63}$"
_ROBOT_ID_RE = re.compile(ROBOT_ID_PATTERN)


class RecordKind(IntEnum):
    """What a telemetry message is; the key expression's last chunk names it."""

    STATE = 1
    FRAME = 2
    EPISODE = 3
    HEALTH = 4
    ALIVE = 5


KIND_CHUNK: dict[RecordKind, str] = {
    RecordKind.STATE: "state",
    RecordKind.FRAME: "frame",
    RecordKind.EPISODE: "episode",
    RecordKind.HEALTH: "health",
    RecordKind.ALIVE: "alive",
}
CHUNK_KIND: dict[str, RecordKind] = {chunk: kind for kind, chunk in KIND_CHUNK.items()}


def is_robot_id(text: str) -> bool:
    """A robot id is one key-expression chunk: letters, digits, ``_ . -``; no ``/ * $ ?``."""
    return bool(_ROBOT_ID_RE.match(text))


def key_for(robot_id: str, kind: RecordKind) -> str:
    """``alice/<robot_id>/<kind>``; ``robot_id`` may be ``*`` for a subscriber."""
    return f"{KEY_ROOT}/{robot_id}/{KIND_CHUNK[kind]}"


def parse_key(key: str) -> tuple[str, RecordKind] | None:
    """``alice/<id>/<kind>`` → ``(id, kind)``; ``None`` for any other key."""
    parts = key.split("/")
    if len(parts) != 3 or parts[0] != KEY_ROOT or parts[2] not in CHUNK_KIND:
        return None
    return parts[1], CHUNK_KIND[parts[2]]


class TelemetryRecord(BaseModel):
    """Base of every JSON payload: the schema number, and unknown fields ignored."""

    model_config = ConfigDict(frozen=True, extra="ignore", populate_by_name=True)

    schema_version: int = Field(default=SCHEMA_VERSION, alias="schema", ge=1)

    def to_json_bytes(self) -> bytes:
        """The wire form: compact JSON with ``"schema"`` spelled as on the wire."""
        return self.model_dump_json(by_alias=True).encode()


class LoopTiming(BaseModel):
    """How the control step that produced a state record went (all optional)."""

    model_config = ConfigDict(frozen=True, extra="ignore")

    cycle_lateness_ms: float | None = Field(
        default=None, description="servo window start − deadline"
    )
    locate_ms: float | None = Field(default=None, description="time spent locating the target")
    decide_ms: float | None = Field(default=None, description="controller act + learn")
    frame_age_ms: float | None = Field(default=None, description="age of the frame acted on")
    frame_to_command_ms: float | None = Field(default=None, description="capture → servo command")


class StateRecord(TelemetryRecord):
    """One controller step (SPEC §2–§3). Offsets follow SPEC: target − centre, x right, y up."""

    t_s: float = Field(description="robot monotonic time of the step")
    controller: str = Field(description="one of the seven controller names")
    episode: int = Field(default=0, ge=0, description="index of the running episode")
    episode_steps: int = Field(default=0, ge=0, description="steps taken in the running episode")
    state: int | None = Field(default=None, ge=0, le=8, description="grid cell S0..S8")
    action: int | None = Field(default=None, description="servo steps of the action (0 = hold)")
    reward: float | None = None
    offset_x_px: float | None = Field(
        default=None, description="perceived target − centre, x right"
    )
    offset_y_px: float | None = Field(default=None, description="perceived target − centre, y up")
    target_lost: bool = False
    pan_steps: int | None = Field(default=None, description="pan servo position")
    tilt_steps: int | None = Field(default=None, description="tilt servo position")
    alpha_eff: float | None = Field(default=None, description="effective step size α_eff")
    nu_bar: float | None = Field(default=None, description="average rough coverage ν̄ in use")
    timing: LoopTiming = LoopTiming()


class EpisodeRecord(TelemetryRecord):
    """One finished episode (SPEC §5)."""

    t_s: float = Field(description="robot monotonic time the episode ended")
    controller: str
    episode: int = Field(ge=0, description="index of the finished episode")
    length_steps: int = Field(ge=0)
    mean_reward: float
    nu_bar: float = Field(description="ν̄ computed from this episode's ethogram")
    alpha_eff: float = Field(description="α_eff the episode ran with")
    rms_error_px: float | None = Field(default=None, ge=0.0, description="RMS tracking error")
    reason: str = Field(default="", description="why it ended: v_drop, t_max, operator, ...")


class ComponentStatus(BaseModel):
    """One part of the robot (camera, servo link, coverage worker, ...)."""

    model_config = ConfigDict(frozen=True, extra="ignore")

    ok: bool
    detail: str = ""
    age_s: float | None = Field(default=None, description="age of the component's newest output")
    counters: dict[str, float] = Field(default_factory=dict, description="e.g. fps, errors")


class TelemetryStats(BaseModel):
    """The publisher's own counters: what was sent, skipped, dropped or failed."""

    model_config = ConfigDict(frozen=True, extra="ignore")

    connected: bool = False
    has_subscribers: bool = False
    session_error: str | None = None
    state_sent: int = 0
    episode_sent: int = 0
    health_sent: int = 0
    frames_sent: int = 0
    frames_offered: int = 0
    frames_skipped_rate: int = 0
    frames_dropped_busy: int = 0
    frame_errors: int = 0
    put_errors: int = 0
    invalid_records: int = 0
    offline_drops: int = 0
    last_error: str | None = None


class HealthRecord(TelemetryRecord):
    """The robot's health: ``components`` by name (``camera``, ``link``, ...) and our stats."""

    t_s: float = Field(description="robot monotonic time of the snapshot")
    ok: bool
    uptime_s: float = Field(default=0.0, ge=0.0)
    components: dict[str, ComponentStatus] = Field(default_factory=dict)
    telemetry: TelemetryStats | None = Field(default=None, description="filled in by the publisher")


class TargetBox(BaseModel):
    """The target rectangle drawn on a frame, in that JPEG's pixels (top-left origin)."""

    model_config = ConfigDict(frozen=True, extra="ignore")

    x_px: float
    y_px: float
    width_px: float = Field(ge=0.0)
    height_px: float = Field(ge=0.0)


class FrameInfo(TelemetryRecord):
    """The attachment of a frame sample; the payload itself is the JPEG."""

    seq: int = Field(ge=0, description="camera frame sequence number")
    t_s: float = Field(description="robot monotonic capture time")
    width_px: int = Field(ge=1, description="JPEG width")
    height_px: int = Field(ge=1, description="JPEG height")
    jpeg_quality: int | None = Field(
        default=None, ge=1, le=100, description="None: the camera's own JPEG, sent as captured"
    )
    encode_ms: float = Field(ge=0.0, description="annotate + resize + encode time (0: forwarded)")
    overlay_drawn: bool = Field(
        default=True,
        description="the box and label are drawn into the JPEG; if false the viewer draws `target`",
    )
    target: TargetBox | None = None
    target_lost: bool = False
    score: float | None = None
    label: str = ""


def check_schema(data: dict[str, Any]) -> int:
    """The payload's schema number, or ``ValueError`` if missing or newer than ours."""
    version = data.get("schema")
    if not isinstance(version, int) or isinstance(version, bool):
        raise ValueError(f'payload has no integer "schema" field (got {version!r})')
    if version > SCHEMA_VERSION:
        raise ValueError(
            f"payload schema {version} is newer than this reader's {SCHEMA_VERSION}; "
            "upgrade alice on the monitoring side"
        )
    return version
