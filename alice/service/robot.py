"""``Robot``: the daemon's implementation of ``RobotControl`` for the control API.

Every method runs on the event loop and returns at once: reads copy what the stages last
published (``LoopState``, the stages' own counters), writes post intents — a controller
switch, new parameters, a template, "end the episode", "park" — that the control stage
picks up on its next step. Nothing here waits for the control loop.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import numpy.typing as npt
from pydantic import ValidationError

from alice.clock import Clock
from alice.control import (
    ComponentHealth,
    ControllerName,
    ControlRejectedError,
    EpisodeSummary,
    Health,
    JpegFrame,
    Metric,
    Params,
    Region,
    Status,
)
from alice.errors import AliceError
from alice.histogram import Histogram
from alice.latest import Latest
from alice.messages import Frame
from alice.ring import FloatRing
from alice.service.controller_bank import ControllerBank
from alice.service.coverage import CoveragePool, CoverageUpdater
from alice.service.gc_pauses import GcPauses
from alice.service.metrics import FRAME_TO_COMMAND_BUCKETS_S, LOCATE_BUCKETS_S, robot_metrics
from alice.service.target_stage import PreparedTemplate, TargetStage
from alice.servo.limits import us_to_steps
from alice.servo.protocol import Channel, ParkMode
from alice.servo.scheduler import ServoScheduler
from alice.servo.serial_link import SerialLink
from alice.telemetry.publisher import TelemetrySink
from alice.vision.camera import Camera, CameraHealth, CameraState
from alice.vision.camera_controls import CameraControls
from alice.vision.preprocess import DECIMATION_FACTORS

CENTRE_SETTLE_S = 1.0
# API parameter name → the learner's (alice.learning.params.LearningParams)
_LEARNING_NAMES = {
    "alpha": "alpha",
    "beta": "beta",
    "gamma": "gamma",
    "epsilon": "epsilon",
    "delta_px": "deadband_px",
    "grid": "grid",
    "nu_bar_variant": "nu_variant",
    "t_min_steps": "t_min",
    "t_max_steps": "t_max",
}


@dataclass(slots=True)
class LoopState:
    """What the control stage last did; written by it, read by the API and telemetry."""

    state: int | None = None
    action: int | None = None
    reward: float | None = None
    offset_px: tuple[float, float] | None = None
    target_lost: bool = True
    target_t_s: float | None = None
    paused: bool = False  # parked: no setpoints until centred again
    setpoint_steps: tuple[float, float] | None = None  # pan, tilt last commanded
    hold_until_s: float = 0.0  # after "centre": let the servos get there before acting
    episodes_finished: int = 0
    frames_located: int = 0
    # camera frames never located: seq gaps the camera's tap (or the capture task) saw (the
    # camera replaced a frame before it was handed on) + frames the locate thread never took
    # (replaced by a newer one)
    frames_dropped_capture: int = 0
    frames_dropped_locate: int = 0
    frame_to_command_ms: FloatRing = field(default_factory=lambda: FloatRing(3000))  # fixed size
    # since start, for /metrics (seconds): capture → servo command, and locating a frame
    frame_to_command_s: Histogram = field(
        default_factory=lambda: Histogram(FRAME_TO_COMMAND_BUCKETS_S)
    )
    locate_s: Histogram = field(default_factory=lambda: Histogram(LOCATE_BUCKETS_S))
    frame_size_px: tuple[int, int] | None = None
    # controller → clock time of its newest successful table save / why its newest save
    # failed (kept until a save of that controller works)
    saved_at_s: dict[str, float] = field(default_factory=dict)
    save_errors: dict[str, str] = field(default_factory=dict)
    saves_failed: int = 0
    last_episode: EpisodeSummary | None = None  # the newest one published


def camera_detail(cam: CameraHealth, controls: CameraControls | None) -> str:
    """State, reopens, bad buffers and what the camera accepted (format, exposure, ...)."""
    detail = f"{cam.state.name.lower()}, {cam.reopen_count} reopens"
    if cam.bad_frames:
        detail += f", {cam.bad_frames} bad buffers skipped"
    return detail if controls is None else f"{detail}; {controls.summary()}"


def store_health(loop: LoopState, now_s: float) -> ComponentHealth:
    """Each controller's newest successful save and its age, or why its saves fail.

    ``age_s`` is the age of the newest successful save of any controller (None before the
    first); ``ok`` is false while some controller's newest save failed.
    """
    names = sorted({*loop.saved_at_s, *loop.save_errors})
    if not names:
        return ComponentHealth(
            ok=True, detail="nothing saved yet (tables are saved at each episode end)"
        )
    parts = []
    for name in names:
        saved_at_s = loop.saved_at_s.get(name)
        age = None if saved_at_s is None else f"{now_s - saved_at_s:.1f} s ago"
        error = loop.save_errors.get(name)
        if error is None:
            parts.append(f"{name} saved {age}")
        else:
            last = "never saved" if age is None else f"last saved {age}"
            parts.append(f"{name} NOT saved ({last}): {error}")
    newest_s = max(loop.saved_at_s.values(), default=None)
    return ComponentHealth(
        ok=not loop.save_errors,
        detail="; ".join(parts),
        age_s=None if newest_s is None else now_s - newest_s,
    )


@dataclass(slots=True)
class RobotParts:
    """The stages the robot's read-outs and intents reach."""

    bank: ControllerBank
    target: TargetStage
    scheduler: ServoScheduler
    camera: Camera
    link: SerialLink
    telemetry: TelemetrySink
    pool: CoveragePool
    updater: CoverageUpdater
    frames: Latest[Frame]
    loop: LoopState
    clock: Clock
    started_s: float
    gc: GcPauses = field(default_factory=GcPauses)


def _reasons(exc: ValidationError) -> str:
    """What is wrong with a merged parameter set, field by field ("alpha: …"), or as a
    whole ("t_min_steps (…) must not exceed …")."""
    out = []
    for error in exc.errors():
        msg = str(error["msg"]).removeprefix("Value error, ")
        where = ".".join(str(part) for part in error["loc"])
        out.append(f"{where}: {msg}" if where else msg)
    return "; ".join(out)


def _api_off() -> ComponentHealth:
    return ComponentHealth(ok=True, detail="not served ([api] enabled = false)")


class Robot:
    """``RobotControl`` over the daemon's stages (see the module docstring)."""

    def __init__(self, parts: RobotParts) -> None:
        self.parts = parts
        # components the daemon adds beside the stages' own: "api", how the control API is
        # served (its process's state with isolation = "process")
        self.extra_components: dict[str, Callable[[], ComponentHealth]] = {"api": _api_off}

    # ---------------------------------------------------------------- read-outs
    def status(self) -> Status:
        p = self.parts
        loop = p.loop
        w_h = loop.frame_size_px
        recent = p.scheduler.stats.recent_lateness_s
        return Status(
            **self.state_fields(),
            steps_total=p.bank.steps_total,
            servos_parked=loop.paused,
            template_set=p.target.has_template,
            frame_width_px=None if w_h is None else w_h[0],
            frame_height_px=None if w_h is None else w_h[1],
            uptime_s=max(0.0, p.clock.now_s() - p.started_s),
            cycle_lateness_ms=recent[-1] * 1e3 if recent else None,
            last_episode=loop.last_episode,
        )

    def state_fields(self) -> dict[str, Any]:
        """The fields of ``Status`` that a state record carries, as a plain dict: what the
        control loop publishes once per frame without building (and dumping) a ``Status``."""
        p = self.parts
        loop, bank = p.loop, p.bank
        learner = bank.learner
        pan, tilt = self.servo_steps()
        offset = loop.offset_px
        return {
            "controller": bank.active,
            "episode": learner.episode_index,
            "episode_steps": bank.episode_steps(),
            "state": loop.state,
            "action": loop.action,
            "reward": loop.reward,
            "offset_x_px": None if offset is None else offset[0],
            "offset_y_px": None if offset is None else offset[1],
            "target_lost": loop.target_lost,
            "nu_bar": learner.nu_bar,
            "alpha_eff": learner.alpha_eff,
            "pan_steps": pan,
            "tilt_steps": tilt,
        }

    def servo_steps(self) -> tuple[int | None, int | None]:
        """Pan and tilt as last commanded, in servo steps from centre."""
        commanded = self.parts.scheduler.commanded_us()
        if commanded is None:
            return None, None
        limits = self.parts.link.settings.limits
        return (
            round(us_to_steps(limits.pan, commanded[Channel.PAN])),
            round(us_to_steps(limits.tilt, commanded[Channel.TILT])),
        )

    def components(self) -> dict[str, ComponentHealth]:
        p = self.parts
        now_s = p.clock.now_s()
        cam = p.camera.health()
        cam_age_s = None if cam.last_frame_age_ms is None else cam.last_frame_age_ms / 1e3
        target_age_s = None if p.loop.target_t_s is None else now_s - p.loop.target_t_s
        sched = p.scheduler.stats
        status = p.link.status()
        link_age_s = None if status is None else now_s - status.t_s
        return {
            "camera": ComponentHealth(
                ok=cam.state == CameraState.OK,
                detail=camera_detail(cam, p.camera.controls()),
                age_s=cam_age_s,
            ),
            "locator": ComponentHealth(
                ok=p.target.has_template and not p.loop.target_lost,
                detail="no template"
                if not p.target.has_template
                else ("target lost" if p.loop.target_lost else "tracking"),
                age_s=target_age_s,
            ),
            "link": ComponentHealth(
                ok=p.link.connected,
                detail=p.link.stats.last_error or ("connected" if p.link.connected else "down"),
                age_s=link_age_s,
            ),
            "servo": ComponentHealth(
                ok=sched.cycles > 0, detail=f"{sched.missed_windows} missed windows"
            ),
            "coverage": ComponentHealth(
                ok=p.pool.worker_pid is not None,
                detail=f"worker {p.pool.worker_pid}, {p.pool.restarts} restarts",
            ),
            "store": store_health(p.loop, now_s),
            **{name: component() for name, component in self.extra_components.items()},
        }

    def health(self) -> Health:
        components = self.components()
        vital = ("camera", "link", "servo")
        return Health(ok=all(components[name].ok for name in vital), components=components)

    def metrics(self) -> Sequence[Metric]:
        return robot_metrics(self.parts)

    def latest_jpeg(self) -> JpegFrame | None:
        return self.parts.telemetry.latest_jpeg()

    # ---------------------------------------------------------------- controller
    def controller(self) -> ControllerName:
        return self.parts.bank.active

    def select_controller(self, name: ControllerName) -> None:
        self.parts.bank.select(name)

    # ---------------------------------------------------------------- parameters
    def params(self) -> Params:
        """The active controller's learning parameters and the shared vision ones, as in
        use (nothing rounded or capped: the API ranges are the settings' ranges)."""
        p = self.parts
        lp = p.bank.params()
        return Params(
            alpha=lp.alpha,
            beta=lp.beta,
            gamma=lp.gamma,
            epsilon=lp.epsilon,
            delta_px=lp.deadband_px,
            grid=lp.grid,
            nu_bar_variant=lp.nu_variant,
            t_min_steps=lp.t_min,
            t_max_steps=lp.t_max,
            decimation=p.target.decimation,
            locator=p.target.method,
        )

    def set_params(self, patch: Mapping[str, Any]) -> Params:
        """Merge ``patch`` with the values in use and validate the result once: learning
        fields go to the active controller, ``decimation`` and ``locator`` to all
        (``ControlRejectedError`` naming what breaks, or what the robot cannot take)."""
        p = self.parts
        try:
            params = Params.model_validate({**self.params().model_dump(), **patch})
        except ValidationError as exc:
            raise ControlRejectedError(_reasons(exc)) from None
        fields = set(patch)
        size = p.loop.frame_size_px
        k = params.decimation
        if "decimation" in fields and size is not None and (size[0] % k or size[1] % k):
            fits = [str(f) for f in DECIMATION_FACTORS if not size[0] % f and not size[1] % f]
            raise ControlRejectedError(
                f"decimation {k} does not divide the {size[0]}×{size[1]} camera frame; "
                f"choose one of {', '.join(fits)}"
            )
        changes = {
            _LEARNING_NAMES[name]: getattr(params, name) for name in fields & set(_LEARNING_NAMES)
        }
        try:
            if changes:
                p.bank.set_params(changes)
            if {"decimation", "locator"} & fields:
                p.target.configure(params.decimation, params.locator)
        except AliceError as exc:
            raise ControlRejectedError(str(exc)) from None
        if "decimation" in fields and size is not None:
            p.bank.set_image_size(*p.target.processed_size(*size))
        return self.params()

    # ---------------------------------------------------------------- target
    def set_template(self, image: npt.NDArray[np.uint8]) -> None:
        self.parts.target.set_template_image(image)

    def prepare_template(self, image: npt.NDArray[np.uint8]) -> PreparedTemplate:
        """``set_template`` in two halves: this one on any thread (the API's)…"""
        return self.parts.target.prepare_template(image)

    def install_template(self, prepared: PreparedTemplate) -> None:
        """…and this one on the control loop (``alice.api.crossing``)."""
        self.parts.target.install_template(prepared)

    def lock_region(self, region: Region | None) -> Region:
        """Lock on the newest frame; a region reaching past it is moved inside it here, on
        the frame size in use (the caller never reads it to fit the region itself)."""
        item = self.parts.frames.peek()
        size = self.parts.loop.frame_size_px
        if region is not None and size is not None:
            region = region.within(*size)
        return self.parts.target.lock_on_frame(None if item is None else item.value, region)

    # ---------------------------------------------------------------- motion
    def end_episode(self) -> None:
        if not self.parts.bank.has_episodes():
            active = self.parts.bank.active
            raise ControlRejectedError(f"{active} tracking has no episodes; select a learner")
        self.parts.bank.request_end_episode()

    def centre_servos(self) -> None:
        self.parts.loop.paused = False
        self.parts.loop.hold_until_s = self.parts.clock.now_s() + CENTRE_SETTLE_S
        self.parts.scheduler.go_to(ParkMode.CENTRE)

    def park_servos(self) -> None:
        self.parts.loop.paused = True
        self.parts.scheduler.go_to(ParkMode.PARK)
