"""The one place that decides between real and simulated hardware.

``open_devices(settings)`` yields a ``Devices`` bundle: a camera (``Camera`` protocol) and
a PIC link (``SerialLink``, the ``ServoLink`` protocol). With nothing configured — the
default — both are simulated: a ``VirtualPic`` runs behind a real pseudo-terminal that the
``SerialLink`` opens like a serial port, and a ``SimCamera`` renders what a camera on the
virtual servos would see of an insulator moving on a SPEC §6 trajectory. Nothing else in
alice knows which is which.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import math
from collections.abc import AsyncIterator, Callable
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from alice.clock import Clock, MonotonicClock
from alice.service.settings import AliceSettings, SimSettings
from alice.servo.limits import us_to_steps
from alice.servo.protocol import Channel
from alice.servo.serial_link import SerialLink
from alice.sim.sim_camera import SimCamera
from alice.sim.sim_capture import SOURCE_TEXT, FaultSwitch, sim_capture_opener
from alice.sim.trajectories import circle_path, diamond_path, random_walk_draws, random_walks
from alice.sim.truth import NoisyTarget, TruthRecorder
from alice.sim.virtual_pic import VirtualPic, VirtualPicSettings
from alice.vision.camera import Camera
from alice.vision.opencv_camera import OpenCvCamera

MOVE_PERIOD_S = 0.050  # SPEC §6: the target moves every 50 ms
LINK_CLOSE_TIMEOUT_S = 1.0
log = logging.getLogger(__name__)
PoseFn = Callable[[], tuple[float, float]]


@dataclass(frozen=True, slots=True)
class Devices:
    """What the daemon drives; ``pic`` is the simulator when the PIC is simulated."""

    camera: Camera
    link: SerialLink
    pic: VirtualPic | None
    description: str


def target_path(sim: SimSettings, n_moves: int) -> npt.NDArray[np.float64]:
    """The target's positions (servo steps, x right / y up) for ``n_moves`` moves, starting
    at (0, 0): the camera starts centred on the target (SPEC §6).

    Circle and diamond are turned half a turn about their start (still clockwise), so they
    run to the right of it, in front of open sky rather than the tower left of the centre.
    """
    if sim.trajectory == "still":
        return np.zeros((1, 2))
    if sim.trajectory == "random":
        redraw, signs = random_walk_draws(n_moves, 0.2, np.random.default_rng(sim.seed))
        return random_walks(redraw[None], signs[None], sim.speed_px, sim.radius_px)[0]
    shape = circle_path if sim.trajectory == "circle" else diamond_path
    path = shape(n_moves, sim.speed_px, sim.radius_px)
    return np.asarray(path[0] - path, dtype=np.float64)


class SimTarget:
    """Where the insulator is now (camera pixels, x right / y up); moves every 50 ms.

    The path starts at the first call (the first frame: the camera starts centred on the
    target) and is precomputed for ``sim.path_minutes``, then repeats.
    """

    def __init__(self, sim: SimSettings, full_px_per_step: float, clock: Clock) -> None:
        n_moves = max(1, math.ceil(sim.path_minutes * 60.0 / MOVE_PERIOD_S))
        self._path = target_path(sim, n_moves) * full_px_per_step
        self._clock = clock
        self._t0_s: float | None = None

    def started_s(self) -> float | None:
        """When the path started (the first call), or None before it."""
        return self._t0_s

    def __call__(self) -> tuple[float, float]:
        now_s = self._clock.now_s()
        if self._t0_s is None:
            self._t0_s = now_s
        k = int((now_s - self._t0_s) / MOVE_PERIOD_S) % len(self._path)
        x, y = self._path[k]
        return float(x), float(y)


def _pic_clocks(pic: VirtualPic | None) -> Callable[[], dict[str, float]] | None:
    """The virtual PIC's clock facts for the truth file's sidecar (None without one)."""
    if pic is None:
        return None
    return lambda: {"pic_next_refresh_s": pic.snapshot().next_refresh_s}


def servo_pose(positions_us: Callable[[], tuple[float, ...]], settings: AliceSettings) -> PoseFn:
    """The camera's pose (camera pixels, x right / y up) from the servo positions."""
    pan, tilt = settings.servo.limits.pan, settings.servo.limits.tilt
    scale = settings.loop.full_px_per_servo_step

    def pose() -> tuple[float, float]:
        us = positions_us()
        return (
            us_to_steps(pan, us[Channel.PAN]) * scale,
            us_to_steps(tilt, us[Channel.TILT]) * scale,
        )

    return pose


def _reported_positions(
    link: SerialLink, settings: AliceSettings
) -> Callable[[], tuple[float, ...]]:
    """Servo positions from the real PIC's STATUS (park pulses before the first)."""
    park = tuple(float(lim.park_pulse_us) for lim in settings.servo.limits.in_order())

    def positions() -> tuple[float, ...]:
        status = link.status()
        return park if status is None else tuple(float(p) for p in status.value.pulse_us)

    return positions


async def _close_link(link: SerialLink) -> None:
    """Close the link without hanging the shutdown.

    On Python 3.11 ``asyncio.wait_for`` can swallow a cancellation that arrives as its
    awaitable completes, so the link task may survive ``aclose``'s single cancel and
    ``aclose`` then waits forever. A time limit makes ``aclose`` cancel it again.
    """
    try:
        await asyncio.wait_for(link.aclose(), LINK_CLOSE_TIMEOUT_S)
    except TimeoutError:
        log.warning("the PIC link did not stop within %.1f s; leaving it", LINK_CLOSE_TIMEOUT_S)


@contextlib.asynccontextmanager
async def open_devices(
    settings: AliceSettings, clock: Clock | None = None
) -> AsyncIterator[Devices]:
    """Open the camera and the PIC link that ``settings`` ask for; close them on exit."""
    clock = clock or MonotonicClock()
    async with contextlib.AsyncExitStack() as stack:
        pic: VirtualPic | None = None
        servo = settings.servo
        if settings.devices.pic == "sim":
            sim = settings.sim
            pic = VirtualPic.from_settings(
                VirtualPicSettings(
                    servo_speed_us_per_s=sim.servo_speed_us_per_s,
                    adapter_latency_ms=sim.adapter_latency_ms,
                    adapter_packet_bytes=sim.adapter_packet_bytes,
                ),
                seed=sim.seed,
            )
            servo = servo.model_copy(update={"device": pic.start()})
            stack.callback(pic.stop)
        link = SerialLink(servo, clock)
        await link.start()
        stack.push_async_callback(_close_link, link)
        camera: Camera
        if settings.devices.camera == "sim":
            positions = pic.positions_us if pic is not None else _reported_positions(link, settings)
            target = SimTarget(settings.sim, settings.loop.full_px_per_servo_step, clock)
            pose = servo_pose(positions, settings)
            px_scale = float(settings.vision.decimation)  # full-resolution px per processed px
            drawn: PoseFn = target
            if settings.sim.noise_px > 0:
                drawn = NoisyTarget(
                    target,
                    settings.sim.noise_px,
                    settings.sim.noise_probability,
                    px_scale,
                    settings.sim.seed,
                )
            # Built on a worker thread: the first SimCamera renders its scene (~0.2 s), and the
            # link is already up — a loop blocked that long trips the PIC's 250 ms watchdog.
            sim_camera = await asyncio.to_thread(SimCamera, pose, drawn, settings.sim.camera, clock)
            if settings.sim.truth_file is not None:
                truth = TruthRecorder(
                    settings.sim.truth_file,
                    target,
                    pose,
                    target.started_s,
                    px_scale,
                    clocks=_pic_clocks(pic),
                )
                truth.start()
                stack.callback(truth.stop)
            camera = sim_camera
            stack.push_async_callback(sim_camera.aclose)
            if settings.sim.camera_fault_file is not None:
                # The production camera supervision around the simulated frames.
                switch = FaultSwitch(settings.sim.camera_fault_file)
                supervised = OpenCvCamera(
                    SOURCE_TEXT,
                    settings.devices.opencv,
                    opener=lambda: sim_capture_opener(sim_camera, switch),
                )
                camera = await stack.enter_async_context(supervised)
        else:
            opencv = OpenCvCamera(settings.devices.camera_source, settings.devices.opencv)
            camera = await stack.enter_async_context(opencv)
        description = (
            f"camera: {settings.devices.camera}"
            f"{'' if settings.devices.camera == 'sim' else ' ' + settings.devices.camera_source}"
            f", PIC: {'VirtualPic on ' + str(servo.device) if pic else servo.device}"
        )
        yield Devices(camera, link, pic, description)
