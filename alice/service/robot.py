"""``Robot``: the daemon's implementation of ``RobotControl`` for the control API.

Every method runs on the event loop and returns at once: reads copy what the stages last
published (``LoopState``, the stages' own counters), writes post intents — a controller
switch, new parameters, a template, "end the episode", "park" — that the control stage
picks up on its next step. Nothing here waits for the control loop.
"""

from __future__ import annotations

from collections import deque
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import numpy.typing as npt

from alice.clock import Clock
from alice.control import (
    ComponentHealth,
    ControllerName,
    ControlRejectedError,
    Health,
    JpegFrame,
    Metric,
    MetricKind,
    Params,
    Region,
    Status,
)
from alice.errors import AliceError
from alice.latest import Latest
from alice.messages import Frame
from alice.service.controller_bank import ControllerBank
from alice.service.coverage import CoverageUpdater, ProcessCoveragePool
from alice.service.gc_pauses import GcPauses
from alice.service.target_stage import PreparedTemplate, TargetStage
from alice.servo.limits import us_to_steps
from alice.servo.protocol import Channel, ParkMode
from alice.servo.scheduler import LATENESS_BUCKETS_MS, ServoScheduler
from alice.servo.serial_link import SerialLink
from alice.telemetry.publisher import TelemetrySink
from alice.vision.camera import Camera, CameraState
from alice.vision.preprocess import DECIMATION_FACTORS

CENTRE_SETTLE_S = 1.0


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
    frame_to_command_ms: deque[float] = field(default_factory=lambda: deque(maxlen=3000))
    frame_size_px: tuple[int, int] | None = None
    save_error: str = ""  # why the newest table save failed; "" once one succeeds
    saves_failed: int = 0


def percentile(values: Sequence[float], q: float) -> float | None:
    """Nearest-rank percentile (q in [0, 100]) or None for no values."""
    if not values:
        return None
    return float(np.percentile(np.asarray(values), q, method="inverted_cdf"))


@dataclass(slots=True)
class RobotParts:
    """The stages the robot's read-outs and intents reach."""

    bank: ControllerBank
    target: TargetStage
    scheduler: ServoScheduler
    camera: Camera
    link: SerialLink
    telemetry: TelemetrySink
    pool: ProcessCoveragePool
    updater: CoverageUpdater
    frames: Latest[Frame]
    loop: LoopState
    clock: Clock
    started_s: float
    gc: GcPauses = field(default_factory=GcPauses)


class Robot:
    """``RobotControl`` over the daemon's stages (see the module docstring)."""

    def __init__(self, parts: RobotParts) -> None:
        self.parts = parts

    # ---------------------------------------------------------------- read-outs
    def status(self) -> Status:
        p = self.parts
        loop, bank = p.loop, p.bank
        learner = bank.learner
        pan, tilt = self.servo_steps()
        w_h = loop.frame_size_px
        return Status(
            controller=bank.active,
            episode=learner.episode_index,
            episode_steps=bank.episode_steps(),
            steps_total=bank.steps_total,
            state=loop.state,
            action=loop.action,
            reward=loop.reward,
            offset_x_px=None if loop.offset_px is None else loop.offset_px[0],
            offset_y_px=None if loop.offset_px is None else loop.offset_px[1],
            target_lost=loop.target_lost,
            nu_bar=learner.nu_bar,
            alpha_eff=learner.alpha_eff,
            pan_steps=pan,
            tilt_steps=tilt,
            servos_parked=loop.paused,
            template_set=p.target.has_template,
            frame_width_px=None if w_h is None else w_h[0],
            frame_height_px=None if w_h is None else w_h[1],
            uptime_s=max(0.0, p.clock.now_s() - p.started_s),
        )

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
                detail=f"{cam.state.name.lower()}, {cam.reopen_count} reopens",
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
            "store": ComponentHealth(
                ok=not p.loop.save_error, detail=p.loop.save_error or "tables saved"
            ),
        }

    def health(self) -> Health:
        components = self.components()
        vital = ("camera", "link", "servo")
        return Health(ok=all(components[name].ok for name in vital), components=components)

    def metrics(self) -> Sequence[Metric]:
        p = self.parts
        sched = p.scheduler.stats
        counter, gauge = MetricKind.COUNTER, MetricKind.GAUGE
        out = [
            Metric(
                "alice_steps_total", "controller steps since start", counter, p.bank.steps_total
            ),
            Metric("alice_episodes_total", "episodes finished", counter, p.loop.episodes_finished),
            Metric("alice_frames_located_total", "frames located", counter, p.loop.frames_located),
            Metric("alice_servo_cycles_total", "servo cycles run", counter, sched.cycles),
            Metric(
                "alice_servo_missed_windows_total",
                "servo windows missed",
                counter,
                sched.missed_windows,
            ),
            Metric(
                "alice_servo_lateness_p99_ms",
                "servo cycle lateness p99 (recent)",
                gauge,
                sched.lateness_percentile_s(99) * 1e3,
            ),
            Metric(
                "alice_servo_lateness_max_ms",
                "latest servo cycle since start",
                gauge,
                sched.max_lateness_s * 1e3,
            ),
            Metric(
                "alice_link_rx_crc_errors_total",
                "frames from the PIC rejected by their CRC",
                counter,
                p.link.stats.rx_crc_errors,
            ),
            Metric(
                "alice_link_rx_malformed_total",
                "frames from the PIC with a good CRC but a bad payload",
                counter,
                p.link.stats.rx_malformed,
            ),
            Metric(
                "alice_store_save_failures_total",
                "table saves that failed (disk full, read-only, permissions)",
                counter,
                p.loop.saves_failed,
            ),
            Metric("alice_nu_bar", "average rough coverage in use", gauge, p.bank.learner.nu_bar),
            Metric("alice_alpha_eff", "effective step size", gauge, p.bank.learner.alpha_eff),
            Metric(
                "alice_coverage_worker_restarts_total",
                "coverage worker replacements",
                counter,
                p.pool.restarts,
            ),
        ]
        for bound_ms, n in zip(LATENESS_BUCKETS_MS, sched.lateness_le, strict=True):
            out.append(
                Metric(
                    "alice_servo_lateness_bucket_total",
                    "servo cycles whose lateness was at most le_ms (cumulative histogram)",
                    counter,
                    n,
                    {"le_ms": f"{bound_ms:g}"},
                )
            )
        for status, n in p.updater.counts.items():
            out.append(
                Metric(
                    "alice_coverage_updates_total",
                    "coverage updates by outcome",
                    counter,
                    n,
                    {"outcome": status.name.lower()},
                )
            )
        for generation, n in p.gc.collections.items():
            labels = {"generation": str(generation)}
            out.append(Metric("alice_gc_collections_total", "GC collections", counter, n, labels))
            out.append(
                Metric(
                    "alice_gc_pause_max_ms",
                    "longest GC pause (stops the event loop)",
                    gauge,
                    p.gc.max_ms[generation],
                    labels,
                )
            )
        latency = percentile(p.loop.frame_to_command_ms, 99)
        if latency is not None:
            out.append(
                Metric(
                    "alice_frame_to_command_p99_ms", "capture to servo command p99", gauge, latency
                )
            )
        return out

    def latest_jpeg(self) -> JpegFrame | None:
        return self.parts.telemetry.latest_jpeg()

    # ---------------------------------------------------------------- controller
    def controller(self) -> ControllerName:
        return self.parts.bank.active

    def select_controller(self, name: ControllerName) -> None:
        self.parts.bank.select(name)

    # ---------------------------------------------------------------- parameters
    def params(self) -> Params:
        p = self.parts
        lp = p.bank.params()
        return Params(
            alpha=lp.alpha,
            beta=min(lp.beta, 1.0),
            gamma=lp.gamma,
            epsilon=lp.epsilon,
            delta_px=min(round(lp.deadband_px), 60),
            grid=lp.grid,
            nu_bar_variant=lp.nu_variant,
            t_min_steps=lp.t_min,
            t_max_steps=lp.t_max,
            decimation=p.target.decimation,
            locator=p.target.method,
        )

    def set_params(self, params: Params) -> Params:
        p = self.parts
        if params.decimation not in DECIMATION_FACTORS:
            allowed = ", ".join(map(str, DECIMATION_FACTORS))
            raise ControlRejectedError(f"decimation {params.decimation}: use one of {allowed}")
        size = p.loop.frame_size_px
        if size is not None and (size[0] % params.decimation or size[1] % params.decimation):
            raise ControlRejectedError(
                f"decimation {params.decimation} does not divide the {size[0]}×{size[1]} frame"
            )
        changes: dict[str, Any] = {
            "alpha": params.alpha,
            "beta": params.beta,
            "gamma": params.gamma,
            "epsilon": params.epsilon,
            "deadband_px": float(params.delta_px),
            "grid": params.grid,
            "nu_variant": params.nu_bar_variant,
            "t_min": params.t_min_steps,
            "t_max": params.t_max_steps,
        }
        try:
            p.bank.set_params(changes)
        except AliceError as exc:
            raise ControlRejectedError(str(exc)) from None
        if params.decimation != p.target.decimation and size is not None:
            p.bank.set_image_size(size[0] // params.decimation, size[1] // params.decimation)
        p.target.configure(params.decimation, params.locator)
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
        item = self.parts.frames.peek()
        return self.parts.target.lock_on_frame(None if item is None else item.value, region)

    # ---------------------------------------------------------------- motion
    def end_episode(self) -> None:
        if self.parts.bank.active == "classical":
            raise ControlRejectedError("classical tracking has no episodes; select a learner")
        self.parts.bank.request_end_episode()

    def centre_servos(self) -> None:
        self.parts.loop.paused = False
        self.parts.loop.hold_until_s = self.parts.clock.now_s() + CENTRE_SETTLE_S
        self.parts.scheduler.go_to(ParkMode.CENTRE)

    def park_servos(self) -> None:
        self.parts.loop.paused = True
        self.parts.scheduler.go_to(ParkMode.PARK)
