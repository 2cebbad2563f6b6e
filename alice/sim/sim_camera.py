"""SimCamera: what the pan/tilt camera sees of the procedural scene, rendered per frame.

The camera's pose and the target's position come from callables, so the control loop is
closed through real pixels: ``pose() -> (pan_px, tilt_px)`` is where the camera points and
``target() -> (x_px, y_px)`` where the insulator is, both in full-resolution scene pixels,
x right and y up, origin at the scene centre. The target appears in the image at
``centre + (x − pan, −(y − tilt))`` (sub-pixel exact); the background is shifted by the
pose rounded to whole pixels, which only moves texture.

What it delivers is what a UVC webcam sends (``pixel_format``): by default MJPG — each
render JPEG-encoded at ``jpeg_quality`` — or YUYV (packed 4:2:2), or BGR (a camera whose
frames OpenCV already converted). ``raw_frame`` gives the buffer as ``cv2.VideoCapture``
would with ``CAP_PROP_CONVERT_RGB`` off (``SimCapture`` serves it), and ``read`` turns it
into a ``Frame`` with ``alice.vision.acquisition.delivered_frame``, the code the robot's
camera uses: the simulated daemon pays the decode a real camera costs. The encode is the
simulated camera's own cost (about 0.7 ms at 640×480 q80), on its own thread.

Two ways to take frames, as from the robot's camera: ``wait_frame`` on the event loop (the
frame is rendered on a worker thread when asked for, paced at ``fps``), or a ``tap``: the
camera then renders on its own paced thread and hands each frame to the tap there, and the
event loop is woken only while something waits (``alice.vision.arrivals``) — what
``OpenCvCamera``'s reader thread does, so the simulated daemon's loop pays what the robot's
pays.

Options: illumination drift (a global gain ``1 + drift_gain·sin(2π t / drift_period_s)``,
the time-of-day lighting the paper blames for its classical tracker's error), sensor noise
(Gaussian, σ in grey levels, drawn from a pre-generated bank at a random offset each frame)
and Gaussian blur (σ in pixels).
"""

from __future__ import annotations

import asyncio
import math
import threading
import time
from collections import deque
from collections.abc import Callable
from concurrent.futures import ThreadPoolExecutor
from typing import Literal, cast

import cv2
import numpy as np
from pydantic import BaseModel, ConfigDict, Field, model_validator

from alice.clock import Clock, MonotonicClock
from alice.errors import DeviceError
from alice.messages import Frame
from alice.sim.scene import BgrImage, Sprite, background, insulator
from alice.threads import name_os_thread, named_executor
from alice.vision.acquisition import PixelFormat, delivered_frame
from alice.vision.arrivals import FrameArrivals, FrameTap
from alice.vision.camera import CameraHealth, CameraState
from alice.vision.camera_controls import CameraControls

PoseFn = Callable[[], tuple[float, float]]
NOISE_MARGIN_PX = 32


class SimCameraSettings(BaseModel):
    """How the simulated camera renders."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    width_px: int = Field(default=640, ge=16, le=4096)
    height_px: int = Field(default=480, ge=16, le=4096)
    fps: float = Field(default=30.0, gt=0.0, le=1000.0)
    scene_margin_px: int = Field(default=640, ge=0, le=8192)
    drift_gain: float = Field(default=0.0, ge=0.0, lt=1.0)
    drift_period_s: float = Field(default=60.0, gt=0.0)
    noise_sigma: float = Field(default=0.0, ge=0.0, le=64.0)
    blur_sigma_px: float = Field(default=0.0, ge=0.0, le=16.0)
    seed: int = 0
    delay_frames: int = Field(
        default=0,
        ge=0,
        le=30,
        description="latency: each frame shows the view this many"
        " frames earlier, stamped when delivered (as a camera's pipeline would)",
    )
    # What the simulated camera sends: a UVC webcam's MJPG by default.
    pixel_format: Literal["MJPG", "YUYV", "BGR"] = "MJPG"
    jpeg_quality: int = Field(default=80, ge=1, le=100)

    @model_validator(mode="after")
    def _even_yuyv_width(self) -> SimCameraSettings:
        if self.pixel_format == "YUYV" and self.width_px % 2:
            raise ValueError(
                f"YUYV needs an even width_px (two pixels share U and V); got {self.width_px}"
            )
        return self


class SimCamera:
    """Renders frames of the scene as seen from ``pose()``, with the target at ``target()``."""

    def __init__(
        self,
        pose: PoseFn,
        target: PoseFn,
        settings: SimCameraSettings | None = None,
        clock: Clock | None = None,
    ) -> None:
        self.settings = s = settings or SimCameraSettings()
        self._pose = pose
        self._target = target
        self._clock: Clock = clock or MonotonicClock()
        cw = s.width_px + 2 * s.scene_margin_px
        ch = s.height_px + 2 * s.scene_margin_px
        self._canvas = background(cw, ch, s.seed)
        self._sprite: Sprite = insulator()
        self._rng = np.random.default_rng(s.seed)
        self._noise: tuple[BgrImage, BgrImage] | None = (
            self._noise_bank() if s.noise_sigma > 0 else None
        )
        self._seq = 0
        self._last: Frame | None = None
        self._closed = False
        self._executor: ThreadPoolExecutor | None = None  # made by the first wait_frame
        self._pipeline: deque[BgrImage] | None = None  # frames in flight (delay_frames)
        self._arrivals = FrameArrivals("sim camera")
        self._pacer: threading.Thread | None = None  # renders at fps once tapped
        self._stop = threading.Event()

    # -- the Camera protocol ------------------------------------------------------------
    def read(self) -> Frame:
        """Render the view now (about 1 ms at 640×480, see docs/BENCHMARKS.md) and deliver it
        in the camera's pixel format."""
        return self._deliver()[0]

    def read_raw(self) -> BgrImage:
        """Like ``read``, but the buffer as a capture returns it (see ``raw_frame``)."""
        return self._deliver()[1]

    def _deliver(self) -> tuple[Frame, BgrImage]:
        t_s = self._clock.now_s()
        image = self.render(self._pose(), self._target(), t_s)
        if self.settings.delay_frames:
            image = self._delayed(image)
        raw = self.raw_frame(image)
        self._seq += 1
        s = self.settings
        self._last = delivered_frame(
            raw, self.pixel_format, (s.width_px, s.height_px), self._seq, t_s, name="sim camera"
        )
        return self._last, raw

    @property
    def pixel_format(self) -> PixelFormat:
        return PixelFormat[self.settings.pixel_format]

    def raw_frame(self, image: BgrImage) -> BgrImage:
        """``image`` as the camera sends it: a 1×N JPEG, an H×W×2 YUYV array, or as is."""
        fmt = self.pixel_format
        if fmt == PixelFormat.MJPG:
            quality = [cv2.IMWRITE_JPEG_QUALITY, self.settings.jpeg_quality]
            ok, buf = cv2.imencode(".jpg", image, quality)
            if not ok:
                raise ValueError(f"OpenCV could not JPEG-encode a {image.shape} frame")
            return cast(BgrImage, buf.reshape(1, -1))
        if fmt == PixelFormat.YUYV:
            return cast(BgrImage, cv2.cvtColor(image, cv2.COLOR_BGR2YUV_YUYV))
        return image

    async def wait_frame(
        self, after_seq: int = 0, max_age_ms: float | None = None, timeout_ms: float | None = None
    ) -> Frame:
        """The next frame at the camera's frame rate, rendered off the event loop."""
        last = self._last
        if last is not None and last.seq > after_seq:
            age_ms = (self._clock.now_s() - last.t_s) * 1000.0
            if max_age_ms is None or age_ms <= max_age_ms:
                return last
        if self._pacer is not None:
            return await self._wait_paced(after_seq, max_age_ms, timeout_ms)
        if last is not None:
            await self._clock.sleep_until(last.t_s + 1.0 / self.settings.fps)
        if self._executor is None:
            self._executor = named_executor("sim-camera")
        return await asyncio.get_running_loop().run_in_executor(self._executor, self.read)

    def tap(self, on_frame: FrameTap | None) -> None:
        """Render on the camera's own thread at ``fps`` from now on, and call
        ``on_frame(frame)`` there with each frame (``None`` removes the tap; the thread goes
        on rendering for ``wait_frame`` until the camera closes)."""
        self._arrivals.set_tap(on_frame)
        if on_frame is not None and self._pacer is None and not self._closed:
            self._pacer = threading.Thread(target=self._pace, name="sim-camera", daemon=True)
            self._pacer.start()

    async def _wait_paced(
        self, after_seq: int, max_age_ms: float | None, timeout_ms: float | None
    ) -> Frame:
        frame = await self._arrivals.frame_after(
            lambda: self._last, after_seq, max_age_ms, timeout_ms, self._clock.now_s
        )
        if frame is None:
            raise DeviceError(f"sim camera: no frame after #{after_seq} within {timeout_ms:g} ms")
        return frame

    def _pace(self) -> None:
        name_os_thread("sim-camera")
        period_s = 1.0 / self.settings.fps
        next_s = time.monotonic()
        while not self._stop.is_set():
            frame = self.read()
            self._arrivals.arrived(frame)
            next_s += period_s
            now_s = time.monotonic()
            if next_s < now_s - period_s:  # fell behind by more than a frame: start afresh
                next_s = now_s
            self._stop.wait(max(0.0, next_s - now_s))

    def health(self) -> CameraHealth:
        last = self._last
        age_ms = None if last is None else (self._clock.now_s() - last.t_s) * 1000.0
        state = CameraState.CLOSED if self._closed else CameraState.OK
        return CameraHealth(state, age_ms, self._seq, 0, "")

    def controls(self) -> CameraControls | None:
        """The simulation has no exposure or white balance to set."""
        return None

    async def aclose(self) -> None:
        self._closed = True
        self._stop.set()
        self._arrivals.set_tap(None)
        if self._pacer is not None:
            await asyncio.to_thread(self._pacer.join, 2.0)
        if self._executor is not None:
            self._executor.shutdown(wait=False)
            self._executor = None

    async def __aenter__(self) -> SimCamera:
        return self

    async def __aexit__(self, *exc: object) -> None:
        await self.aclose()

    def _delayed(self, image: BgrImage) -> BgrImage:
        """The frame rendered ``delay_frames`` reads ago (the first one until there is one)."""
        if self._pipeline is None:
            self._pipeline = deque(maxlen=self.settings.delay_frames + 1)
        self._pipeline.append(image)
        return self._pipeline[0]

    # -- rendering ------------------------------------------------------------------------
    def image_position(
        self, pose_px: tuple[float, float], target_px: tuple[float, float]
    ) -> tuple[float, float]:
        """Where (column, row; x right, y down) the target centre appears in the image."""
        s = self.settings
        cx = (s.width_px - 1) / 2.0
        cy = (s.height_px - 1) / 2.0
        return cx + target_px[0] - pose_px[0], cy - (target_px[1] - pose_px[1])

    def render(
        self, pose_px: tuple[float, float], target_px: tuple[float, float], t_s: float
    ) -> BgrImage:
        """One BGR frame of the view from ``pose_px`` with the target at ``target_px``."""
        s = self.settings
        image = self._crop(round(pose_px[0]), round(pose_px[1]))
        self._paste_target(image, *self.image_position(pose_px, target_px))
        if s.drift_gain > 0:
            gain = 1.0 + s.drift_gain * math.sin(2.0 * math.pi * t_s / s.drift_period_s)
            image = cast(BgrImage, cv2.convertScaleAbs(image, alpha=gain))
        if s.blur_sigma_px > 0:
            image = cast(BgrImage, cv2.GaussianBlur(image, (0, 0), s.blur_sigma_px))
        if self._noise is not None:
            pos, neg = self._noise
            dy, dx = self._rng.integers(0, NOISE_MARGIN_PX, 2)
            h, w = s.height_px, s.width_px
            image = cast(BgrImage, cv2.add(image, pos[dy : dy + h, dx : dx + w]))
            image = cast(BgrImage, cv2.subtract(image, neg[dy : dy + h, dx : dx + w]))
        return image

    def _crop(self, pan_px: int, tilt_px: int) -> BgrImage:
        """The background seen at an integer pose; outside the canvas shows the edge colour."""
        s = self.settings
        col0 = s.scene_margin_px + pan_px
        row0 = s.scene_margin_px - tilt_px
        ch, cw = self._canvas.shape[:2]
        if col0 >= 0 and col0 + s.width_px <= cw and row0 >= 0 and row0 + s.height_px <= ch:
            return self._canvas[row0 : row0 + s.height_px, col0 : col0 + s.width_px].copy()
        out = np.empty((s.height_px, s.width_px, 3), np.uint8)
        out[:] = self._canvas[ch // 2, 0]
        r0, r1 = max(0, row0), min(ch, row0 + s.height_px)
        c0, c1 = max(0, col0), min(cw, col0 + s.width_px)
        if r0 < r1 and c0 < c1:
            out[r0 - row0 : r1 - row0, c0 - col0 : c1 - col0] = self._canvas[r0:r1, c0:c1]
        return out

    def _paste_target(self, image: BgrImage, x_px: float, y_px: float) -> None:
        """Composite the sprite centred at (x_px, y_px), shifted by the sub-pixel remainder."""
        sw, sh = self._sprite.size_px
        left = x_px - (sw - 1) / 2.0
        top = y_px - (sh - 1) / 2.0
        c0, r0 = math.floor(left) - 1, math.floor(top) - 1
        roi_w, roi_h = sw + 3, sh + 3
        shift = np.array([[1.0, 0.0, left - c0], [0.0, 1.0, top - r0]], np.float32)
        colour = cv2.warpAffine(self._sprite.colour, shift, (roi_w, roi_h), flags=cv2.INTER_LINEAR)
        alpha = cv2.warpAffine(self._sprite.alpha, shift, (roi_w, roi_h), flags=cv2.INTER_LINEAR)
        h, w = image.shape[:2]
        ir0, ir1 = max(0, r0), min(h, r0 + roi_h)
        ic0, ic1 = max(0, c0), min(w, c0 + roi_w)
        if ir0 >= ir1 or ic0 >= ic1:
            return
        sl = (slice(ir0 - r0, ir1 - r0), slice(ic0 - c0, ic1 - c0))
        a = alpha[sl][:, :, None]
        region = image[ir0:ir1, ic0:ic1].astype(np.float32)
        image[ir0:ir1, ic0:ic1] = np.clip(region * (1.0 - a) + colour[sl] + 0.5, 0, 255).astype(
            np.uint8
        )

    def _noise_bank(self) -> tuple[BgrImage, BgrImage]:
        """Positive and negative parts of one Gaussian noise field, larger than a frame."""
        s = self.settings
        shape = (s.height_px + NOISE_MARGIN_PX, s.width_px + NOISE_MARGIN_PX, 3)
        noise = self._rng.normal(0.0, s.noise_sigma, shape)
        pos = np.clip(np.rint(noise), 0, 255).astype(np.uint8)
        neg = np.clip(np.rint(-noise), 0, 255).astype(np.uint8)
        return pos, neg
