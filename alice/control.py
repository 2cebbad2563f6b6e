"""What the control API may ask of the running robot: snapshots and intents, nothing more.

The daemon implements :class:`RobotControl`; the HTTP layer (``alice.api.app``) only
talks to this protocol, so a fake in ``tests/`` stands in for the daemon. Every method is
called on the daemon's event loop and must return promptly: a read returns the newest
snapshot the stages already published, a write posts an intent (a mailbox write, a flag) that
the owning stage picks up on its next cycle. Nothing here may wait on the control loop.

The protocol is split into small groups (read-outs, controller choice, parameters, target,
motion); ``RobotControl`` is their union.

A method that cannot honour a well-formed request *right now* (no frame yet to lock onto, a
template larger than the processed image, servos faulted) raises :class:`ControlRejectedError`
with an operator-readable reason; the API answers 409 with that reason.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from enum import IntEnum
from typing import Literal, Protocol, get_args

import numpy as np
import numpy.typing as npt
from pydantic import BaseModel, ConfigDict, Field, field_validator, model_validator

from alice.errors import AliceError

ControllerName = Literal[
    "classical",
    "actor_critic",
    "q_learning",
    "sarsa",
    "rf_actor_critic",
    "rf_q_learning",
    "rf_sarsa",
]
CONTROLLER_NAMES: tuple[str, ...] = get_args(ControllerName)

Grid = Literal["deadband", "thirds"]
NuBarVariant = Literal["literal", "objects", "inclusion"]
LocatorMethod = Literal["ssd", "grey"]
DECIMATION_FACTORS = (1, 2, 4, 8)


class ControlRejectedError(AliceError):
    """The robot cannot carry out a well-formed request now; the message says why."""


class Params(BaseModel):
    """The run-time tunable parameters (SPEC §2–§5), validated as a whole.

    ``delta_px`` is the half-width of the S4 dead-band in processed pixels (used when
    ``grid == "deadband"``); episode bounds are in controller steps.
    """

    model_config = ConfigDict(strict=True, extra="forbid", frozen=True)

    alpha: float = Field(0.1, ge=0.0, le=1.0, description="critic / Q step size α")
    beta: float = Field(0.1, ge=0.0, le=10.0, description="actor preference step size β")
    gamma: float = Field(0.1, ge=0.0, le=1.0, description="discount γ")
    epsilon: float = Field(0.1, ge=0.0, le=1.0, description="exploration ε")
    delta_px: float = Field(
        2.0, ge=0.0, le=1000.0, description="S4 dead-band half-width δ (processed px)"
    )
    grid: Grid = Field("deadband", description="state grid: dead-band or uniform thirds")
    nu_bar_variant: NuBarVariant = Field("literal", description="average rough coverage form")
    t_min_steps: int = Field(5000, ge=1, le=10_000_000, description="episode lower bound T_min")
    t_max_steps: int = Field(10000, ge=1, le=10_000_000, description="episode upper bound T_max")
    decimation: int = Field(4, description="block-averaging factor: 1, 2, 4 or 8")
    locator: LocatorMethod = Field("ssd", description="target locator: SSD or grey-level")

    @field_validator("decimation")
    @classmethod
    def _decimation_factor(cls, value: int) -> int:
        if value not in DECIMATION_FACTORS:
            raise ValueError(f"decimation must be one of {DECIMATION_FACTORS}, found {value}")
        return value

    @model_validator(mode="after")
    def _bounds_ordered(self) -> Params:
        if self.t_min_steps > self.t_max_steps:
            raise ValueError(
                f"t_min_steps ({self.t_min_steps}) must not exceed t_max_steps "
                f"({self.t_max_steps}); raise t_max_steps or lower t_min_steps"
            )
        return self


class Region(BaseModel):
    """A rectangle of the full-resolution camera frame (OpenCV pixels, top-left origin)."""

    model_config = ConfigDict(strict=True, extra="forbid", frozen=True)

    x_px: int = Field(ge=0, description="left edge")
    y_px: int = Field(ge=0, description="top edge")
    w_px: int = Field(ge=4, le=4096, description="width")
    h_px: int = Field(ge=4, le=4096, description="height")


class EpisodeSummary(BaseModel):
    """The newest finished episode, as its telemetry record said (for the live view)."""

    model_config = ConfigDict(frozen=True)

    episode: int = Field(ge=0)
    controller: str
    length_steps: int = Field(ge=0)
    rms_error_px: float | None = Field(None, description="RMS tracking error")
    nu_bar: float = Field(description="ν̄ the episode's ethogram gave")
    alpha_eff: float = Field(description="α_eff the episode ran with")


class Status(BaseModel):
    """A snapshot of the robot for operators; ``None`` means "not known yet"."""

    model_config = ConfigDict(frozen=True)

    controller: ControllerName
    episode: int = Field(ge=0, description="index of the running episode")
    episode_steps: int = Field(ge=0, description="steps taken in the running episode")
    steps_total: int = Field(ge=0, description="controller steps since start")
    state: int | None = Field(None, ge=0, le=8, description="grid cell S0..S8")
    action: int | None = Field(None, description="servo steps of the last action (0 = hold)")
    reward: float | None = None
    offset_x_px: float | None = Field(None, description="target − centre, x right")
    offset_y_px: float | None = Field(None, description="target − centre, y up")
    target_lost: bool = True
    nu_bar: float = Field(0.0, description="average rough coverage ν̄ in use")
    alpha_eff: float = Field(0.0, description="effective step size α_eff")
    pan_steps: int | None = None
    tilt_steps: int | None = None
    servos_parked: bool = False
    template_set: bool = False
    frame_width_px: int | None = Field(None, ge=1, description="camera frame width")
    frame_height_px: int | None = Field(None, ge=1, description="camera frame height")
    uptime_s: float = Field(0.0, ge=0.0)
    cycle_lateness_ms: float | None = Field(None, description="newest servo cycle's lateness")
    last_episode: EpisodeSummary | None = Field(None, description="newest finished episode")


class ComponentHealth(BaseModel):
    """One stage's health: ``age_s`` is how old its newest output is, if it has one."""

    model_config = ConfigDict(frozen=True)

    ok: bool
    detail: str = ""
    age_s: float | None = None


class Health(BaseModel):
    """Overall health; ``ok`` is false when any component that matters is not ok."""

    model_config = ConfigDict(frozen=True)

    ok: bool
    components: dict[str, ComponentHealth] = Field(default_factory=dict)


class MetricKind(IntEnum):
    """Prometheus metric types the robot reports."""

    COUNTER = 1
    GAUGE = 2


@dataclass(frozen=True, slots=True)
class Metric:
    """One sample; samples sharing a ``name`` must share ``help`` and ``kind``."""

    name: str
    help: str
    kind: MetricKind
    value: float
    labels: Mapping[str, str] = field(default_factory=dict)


@dataclass(frozen=True, slots=True)
class JpegFrame:
    """An annotated camera frame, already JPEG-encoded by the daemon (never by the API)."""

    seq: int
    t_s: float
    data: bytes


class RobotReadout(Protocol):
    """Snapshots: what the robot is doing and how healthy it is."""

    def status(self) -> Status: ...

    def health(self) -> Health: ...

    def metrics(self) -> Sequence[Metric]: ...

    def latest_jpeg(self) -> JpegFrame | None: ...


class ControllerSelect(Protocol):
    """Which of the seven controllers acts; each keeps its own learned tables."""

    def controller(self) -> ControllerName: ...

    def select_controller(self, name: ControllerName) -> None: ...


class ParamsControl(Protocol):
    """Read and replace the tunable parameters (the API merges and validates patches)."""

    def params(self) -> Params: ...

    def set_params(self, params: Params) -> Params: ...


class TargetControl(Protocol):
    """What the locator tracks: an uploaded template or a region of the current frame."""

    def set_template(self, image: npt.NDArray[np.uint8]) -> None:
        """``image`` is a decoded BGR uint8 array (H × W × 3) at camera resolution."""
        ...

    def lock_region(self, region: Region | None) -> Region:
        """Take the template from the newest frame; ``None`` = a centred default region.

        Returns the region actually used.
        """
        ...


class MotionControl(Protocol):
    """Episode and servo intents."""

    def end_episode(self) -> None: ...

    def centre_servos(self) -> None: ...

    def park_servos(self) -> None: ...


class RobotControl(
    RobotReadout, ControllerSelect, ParamsControl, TargetControl, MotionControl, Protocol
):
    """Everything the control API can ask of the running robot."""
