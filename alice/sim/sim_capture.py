"""The simulated camera behind the real camera's supervision, with switchable faults.

``SimCapture`` is a ``Capture`` (the part of ``cv2.VideoCapture`` that ``OpenCvCamera``
uses) whose frames are rendered by a ``SimCamera``. Wrapped in an ``OpenCvCamera`` it runs
the same reader and supervisor threads as the robot's camera, so stale, frozen and vanished
cameras are detected and reopened by the production code, not by the simulator.

Faults come from a control file (``[sim] camera_fault_file``) holding one word:

* ``freeze`` — the open capture keeps returning its last image as a new frame (OpenCV's
  frozen-driver failure); a reopened capture works again;
* ``stall`` — the open capture's ``read()`` hangs (until the file changes); a reopened
  capture works again;
* ``vanish`` — the device is gone: reads fail and opening fails while the file says so;
* ``none`` or an empty / missing file — no fault.

``freeze`` and ``stall`` hit only a capture opened before the word was written, so the
supervisor's reopen is what ends them, as it does for a real glitching driver.

Frames come as a V4L2 capture with ``CAP_PROP_CONVERT_RGB`` off gives them, in the
camera's ``pixel_format`` (``SimCamera.raw_frame``: MJPG bytes by default), so the
camera's reader and decoders run exactly as on the robot.
"""

from __future__ import annotations

import logging
import threading
import time
from dataclasses import dataclass
from enum import IntEnum
from pathlib import Path
from typing import Any

import cv2

from alice.errors import DeviceError
from alice.sim.sim_camera import SimCamera
from alice.vision.acquisition import PixelFormat, fourcc_code
from alice.vision.camera_controls import CameraControls

log = logging.getLogger(__name__)

SOURCE_TEXT = "sim://camera"
_POLL_S = 0.01  # how often the control file is looked at, at most
_STALL_STEP_S = 0.02


class CameraFault(IntEnum):
    """What the simulated camera is made to do."""

    NONE = 0
    FREEZE = 1
    STALL = 2
    VANISH = 3


@dataclass(frozen=True, slots=True)
class FaultReading:
    """The fault now, and a generation that grows every time the file's command changes."""

    fault: CameraFault
    generation: int


class FaultSwitch:
    """Reads the control file (at most every 10 ms); thread-safe."""

    def __init__(self, path: Path) -> None:
        self.path = path
        self._lock = threading.Lock()
        self._checked_s = float("-inf")
        self._reading = FaultReading(CameraFault.NONE, 0)
        self._warned = ""

    def current(self) -> FaultReading:
        with self._lock:
            now_s = time.monotonic()
            if now_s - self._checked_s >= _POLL_S:
                self._checked_s = now_s
                fault = self._read_file()
                if fault != self._reading.fault:
                    self._reading = FaultReading(fault, self._reading.generation + 1)
                    log.warning("simulated camera fault: %s", fault.name.lower())
            return self._reading

    def _read_file(self) -> CameraFault:
        try:
            word = self.path.read_text(encoding="utf-8").strip().lower()
        except FileNotFoundError:
            return CameraFault.NONE
        except (OSError, UnicodeDecodeError) as exc:
            self._warn(f"cannot read {self.path}: {exc}")
            return self._reading.fault
        if not word:
            return CameraFault.NONE
        try:
            return CameraFault[word.upper()]
        except KeyError:
            allowed = ", ".join(f.name.lower() for f in CameraFault)
            self._warn(f"{self.path} says {word!r}; write one of {allowed} (ignored)")
            return self._reading.fault

    def _warn(self, message: str) -> None:
        if message != self._warned:
            log.warning("simulated camera fault file: %s", message)
            self._warned = message


class SimCapture:
    """One opened simulated capture: paced at the camera's frame rate, faults applied."""

    def __init__(self, camera: SimCamera, switch: FaultSwitch) -> None:
        self._camera = camera
        self._switch = switch
        self._opened_generation = switch.current().generation
        self._period_s = 1.0 / camera.settings.fps
        self.pixel_format = camera.pixel_format
        self.controls: CameraControls | None = None  # the simulation has no controls to set
        self._next_s = time.monotonic()
        self._last: Any = None

    def read(self) -> tuple[bool, Any]:
        reading = self._switch.current()
        if reading.fault == CameraFault.VANISH:
            return False, None
        hit = reading.generation > self._opened_generation
        if hit and reading.fault == CameraFault.STALL:
            while self._switch.current().generation == reading.generation:
                time.sleep(_STALL_STEP_S)  # a driver stuck inside read()
            return False, None
        self._next_s = max(self._next_s + self._period_s, time.monotonic())
        time.sleep(max(0.0, self._next_s - time.monotonic()))
        if hit and reading.fault == CameraFault.FREEZE and self._last is not None:
            return True, self._last.copy()
        self._last = self._camera.read_raw()
        return True, self._last

    def get(self, prop_id: int) -> float:
        s = self._camera.settings
        values = {
            cv2.CAP_PROP_FRAME_WIDTH: float(s.width_px),
            cv2.CAP_PROP_FRAME_HEIGHT: float(s.height_px),
            cv2.CAP_PROP_FPS: s.fps,
            cv2.CAP_PROP_CONVERT_RGB: float(self.pixel_format == PixelFormat.BGR),
        }
        if self.pixel_format != PixelFormat.BGR:
            values[cv2.CAP_PROP_FOURCC] = float(fourcc_code(self.pixel_format))
        return values.get(prop_id, 0.0)

    def release(self) -> None:
        self._last = None


def sim_capture_opener(camera: SimCamera, switch: FaultSwitch) -> SimCapture:
    """Open a capture of ``camera``; fails like an unplugged device while it has vanished."""
    if switch.current().fault == CameraFault.VANISH:
        raise DeviceError(
            f"camera {SOURCE_TEXT!r} cannot be opened (simulated unplug: {switch.path}"
            " says 'vanish'); write 'none' to plug it back"
        )
    return SimCapture(camera, switch)
