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
from typing import TYPE_CHECKING, Annotated, Any, Literal, Protocol, get_args

from pydantic import (
    BaseModel,
    BeforeValidator,
    ConfigDict,
    Field,
    GetCoreSchemaHandler,
    GetJsonSchemaHandler,
    model_validator,
)
from pydantic.json_schema import JsonSchemaValue
from pydantic_core import PydanticCustomError, core_schema

from alice.errors import AliceError

if TYPE_CHECKING:  # numpy only in annotations: the API process never imports it
    import numpy as np
    import numpy.typing as npt

ControllerName = Literal[
    "classical",
    "actor_critic",
    "q_learning",
    "sarsa",
    "rf_actor_critic",
    "rf_q_learning",
    "rf_sarsa",
    "predictive",
]
CONTROLLER_NAMES: tuple[str, ...] = get_args(ControllerName)

Grid = Literal["deadband", "thirds"]
NuBarVariant = Literal["literal", "objects", "inclusion", "reference_sum", "reference_mean"]
LocatorMethod = Literal["ssd", "grey"]
DECIMATION_FACTORS = (1, 2, 4, 8)


class ControlRejectedError(AliceError):
    """The robot cannot carry out a well-formed request now; the message says why."""


@dataclass(frozen=True, slots=True)
class Range:
    """``Annotated`` metadata: the value must lie in [lo, hi]; the schema says so
    (``minimum``/``maximum``) and a 422 names the whole range, not just the bound crossed."""

    lo: float
    hi: float

    def __get_pydantic_core_schema__(
        self, source: Any, handler: GetCoreSchemaHandler
    ) -> core_schema.CoreSchema:
        return core_schema.no_info_after_validator_function(self._check, handler(source))

    def __get_pydantic_json_schema__(
        self, schema: core_schema.CoreSchema, handler: GetJsonSchemaHandler
    ) -> JsonSchemaValue:
        out = handler(schema)
        out.update(minimum=self.lo, maximum=self.hi)
        return out

    def _check(self, value: float) -> float:
        if not self.lo <= value <= self.hi:  # NaN too
            raise PydanticCustomError(
                "out_of_range",
                "{value} is outside the allowed range [{lo}, {hi}]",
                {"value": value, "lo": self.lo, "hi": self.hi},
            )
        return value


@dataclass(frozen=True, slots=True)
class OneOf:
    """``Annotated`` metadata: the value must be one of ``values``; the schema's ``enum``."""

    values: tuple[int, ...]

    def __get_pydantic_core_schema__(
        self, source: Any, handler: GetCoreSchemaHandler
    ) -> core_schema.CoreSchema:
        return core_schema.no_info_after_validator_function(self._check, handler(source))

    def __get_pydantic_json_schema__(
        self, schema: core_schema.CoreSchema, handler: GetJsonSchemaHandler
    ) -> JsonSchemaValue:
        out = handler(schema)
        out["enum"] = list(self.values)
        return out

    def _check(self, value: int) -> int:
        if value not in self.values:
            raise PydanticCustomError(
                "not_one_of",
                "{value} is not one of {allowed}",
                {"value": value, "allowed": ", ".join(map(str, self.values))},
            )
        return value


def _whole(value: Any) -> Any:
    """``2.0`` for an integer field is the integer 2: JSON has one number type and JSON
    Schema counts 2.0 as an integer, so the schema cannot tell the two apart and neither
    may the server. ``2.5``, ``"2"`` and ``true`` stay wrong (strict validation)."""
    if isinstance(value, float) and value.is_integer():
        return int(value)
    return value


WHOLE = BeforeValidator(_whole)

# One type per tunable, shared by ``Params`` (GET) and ``alice.api.models.ParamsPatch``
# (PATCH), so both state the same ranges: those the settings allow (``[learning]`` =
# ``alice.learning.params.LearningParams``, ``[vision]`` decimation; tests/api check it).
Alpha = Annotated[float, Range(0.0, 1.0), Field(description="critic / Q step size α")]
Beta = Annotated[float, Range(0.0, 10.0), Field(description="actor preference step size β")]
Gamma = Annotated[float, Range(0.0, 1.0), Field(description="discount γ")]
Epsilon = Annotated[float, Range(0.0, 1.0), Field(description="exploration ε")]
DeltaPx = Annotated[
    float, Range(0.0, 1000.0), Field(description="S4 dead-band half-width δ (processed px)")
]
TMinSteps = Annotated[
    int,
    WHOLE,
    Range(1, 100_000_000),
    Field(description="episode lower bound T_min (controller steps); at most t_max_steps"),
]
TMaxSteps = Annotated[
    int,
    WHOLE,
    Range(1, 100_000_000),
    Field(description="episode upper bound T_max (controller steps); at least t_min_steps"),
]
Decimation = Annotated[
    int,
    WHOLE,
    OneOf(DECIMATION_FACTORS),
    Field(description="block-averaging factor: 1, 2, 4 or 8 (must divide the camera frame)"),
]
GridField = Annotated[Grid, Field(description="state grid: dead-band or uniform thirds")]
NuBarVariantField = Annotated[NuBarVariant, Field(description="average rough coverage form")]
LocatorField = Annotated[LocatorMethod, Field(description="target locator: SSD or grey-level")]


class Params(BaseModel):
    """The run-time tunable parameters (SPEC §2–§5) in use, validated as a whole.

    The learning parameters (all but ``decimation`` and ``locator``) are the active
    controller's own: each controller keeps its own set. ``delta_px`` is the half-width of
    the S4 dead-band in processed pixels (used when ``grid == "deadband"``); episode bounds
    are in controller steps.
    """

    model_config = ConfigDict(strict=True, extra="forbid", frozen=True)

    alpha: Alpha = 0.1
    beta: Beta = 0.1
    gamma: Gamma = 0.1
    epsilon: Epsilon = 0.1
    delta_px: DeltaPx = 2.0
    grid: GridField = "deadband"
    nu_bar_variant: NuBarVariantField = "literal"
    t_min_steps: TMinSteps = 5000
    t_max_steps: TMaxSteps = 10000
    decimation: Decimation = 4
    locator: LocatorField = "ssd"

    @model_validator(mode="after")
    def _bounds_ordered(self) -> Params:
        if self.t_min_steps > self.t_max_steps:
            raise ValueError(
                f"t_min_steps ({self.t_min_steps}) must not exceed t_max_steps "
                f"({self.t_max_steps}); raise t_max_steps or lower t_min_steps"
            )
        return self


class Region(BaseModel):
    """A rectangle of the full-resolution camera frame (OpenCV pixels, top-left origin).

    As a request (``POST /template/lock``) a region reaching past the frame is moved inside
    it, and cut to the frame where it is larger; the answer is the region used.
    """

    model_config = ConfigDict(strict=True, extra="forbid", frozen=True)

    x_px: Annotated[int, WHOLE] = Field(ge=0, le=4095, description="left edge")
    y_px: Annotated[int, WHOLE] = Field(ge=0, le=4095, description="top edge")
    w_px: Annotated[int, WHOLE] = Field(ge=4, le=4096, description="width")
    h_px: Annotated[int, WHOLE] = Field(ge=4, le=4096, description="height")

    def within(self, width_px: int, height_px: int) -> Region:
        """This region moved inside a ``width_px`` × ``height_px`` frame (and cut to it
        where larger)."""
        w_px, h_px = min(self.w_px, width_px), min(self.h_px, height_px)
        x_px, y_px = min(self.x_px, width_px - w_px), min(self.y_px, height_px - h_px)
        return Region(x_px=x_px, y_px=y_px, w_px=w_px, h_px=h_px)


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

    controller: ControllerName = Field(description="the controller acting")
    episode: int = Field(ge=0, description="index of the running episode")
    episode_steps: int = Field(ge=0, description="steps taken in the running episode")
    steps_total: int = Field(ge=0, description="controller steps since start")
    state: int | None = Field(None, ge=0, le=8, description="grid cell S0..S8")
    action: int | None = Field(None, description="servo steps of the last action (0 = hold)")
    reward: float | None = Field(None, description="reward of the last step")
    offset_x_px: float | None = Field(None, description="target − centre, x right")
    offset_y_px: float | None = Field(None, description="target − centre, y up")
    target_lost: bool = Field(True, description="the locator has lost the target")
    nu_bar: float = Field(0.0, description="average rough coverage ν̄ in use")
    alpha_eff: float = Field(0.0, description="effective step size α_eff")
    pan_steps: int | None = Field(None, description="pan servo position as last commanded")
    tilt_steps: int | None = Field(None, description="tilt servo position as last commanded")
    servos_parked: bool = Field(False, description="parked: not acting until centred")
    template_set: bool = Field(False, description="the locator has a template")
    frame_width_px: int | None = Field(None, ge=1, description="camera frame width")
    frame_height_px: int | None = Field(None, ge=1, description="camera frame height")
    uptime_s: float = Field(0.0, ge=0.0, description="time since the daemon started")
    cycle_lateness_ms: float | None = Field(None, description="newest servo cycle's lateness")
    last_episode: EpisodeSummary | None = Field(None, description="newest finished episode")


class ComponentHealth(BaseModel):
    """One stage's health: ``age_s`` is how old its newest output is, if it has one."""

    model_config = ConfigDict(frozen=True)

    ok: bool = Field(description="the component works")
    detail: str = Field(default="", description="a short human-readable state")
    age_s: float | None = Field(default=None, description="age of its newest output; null if none")


class Health(BaseModel):
    """Overall health; ``ok`` is false when any component that matters is not ok."""

    model_config = ConfigDict(frozen=True)

    ok: bool = Field(description="false when camera, link or servo is not ok")
    components: dict[str, ComponentHealth] = Field(
        default_factory=dict, description="camera, locator, link, servo, coverage, store, api"
    )


class MetricKind(IntEnum):
    """Prometheus metric types the robot reports."""

    COUNTER = 1
    GAUGE = 2
    HISTOGRAM = 3


@dataclass(frozen=True, slots=True)
class Metric:
    """One sample; samples sharing a ``name`` must share ``help``, ``kind`` and label names.

    A ``HISTOGRAM`` (``alice.histogram.Histogram``, base unit seconds) carries its
    cumulative ``buckets`` (finite ``le`` → observations ≤ it), their number in ``count``
    (the +Inf bucket) and their sum in ``value``.
    """

    name: str
    help: str
    kind: MetricKind
    value: float
    labels: Mapping[str, str] = field(default_factory=dict)
    buckets: tuple[tuple[float, int], ...] = ()
    count: int = 0


@dataclass(frozen=True, slots=True)
class JpegFrame:
    """A camera frame as JPEG, encoded by the daemon or the camera (never by the API).

    ``overlay_drawn`` is false when the camera's own JPEG is forwarded as captured: then the
    viewer draws ``box_px`` (x, y, width, height in the JPEG's pixels, top-left origin).
    """

    seq: int
    t_s: float
    data: bytes
    overlay_drawn: bool = True
    box_px: tuple[float, float, float, float] | None = None
    target_lost: bool = False
    label: str = ""


class RobotReadout(Protocol):
    """Snapshots: what the robot is doing and how healthy it is."""

    def status(self) -> Status: ...

    def health(self) -> Health: ...

    def metrics(self) -> Sequence[Metric]: ...

    def latest_jpeg(self) -> JpegFrame | None: ...


class ControllerSelect(Protocol):
    """Which controller acts (``CONTROLLER_NAMES``); each keeps its own learned tables."""

    def controller(self) -> ControllerName: ...

    def select_controller(self, name: ControllerName) -> None: ...


class ParamsControl(Protocol):
    """Read and change the tunable parameters (the robot merges and validates patches)."""

    def params(self) -> Params:
        """The values in use, exactly (what ``set_params`` was given, not a rounded view)."""
        ...

    def set_params(self, patch: Mapping[str, Any]) -> Params:
        """Change the parameters ``patch`` names to its values; every other one stays as it
        is. The result is validated as a whole, once, here (``ControlRejectedError`` naming
        what breaks, e.g. T_min ≤ T_max). Returns the parameters now in use."""
        ...


class TargetControl(Protocol):
    """What the locator tracks: an uploaded template or a region of the current frame."""

    def set_template(self, image: npt.NDArray[np.uint8]) -> None:
        """``image`` is a decoded BGR uint8 array (H × W × 3) at camera resolution."""
        ...

    def lock_region(self, region: Region | None) -> Region:
        """Take the template from the newest frame; ``None`` = a centred default region.
        A region reaching past the frame is moved inside it (:meth:`Region.within`).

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
