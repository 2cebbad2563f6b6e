"""The camera seam: newest frame, an async wait for a fresh one, health, close; and for
cameras with a thread of their own, a tap that gets each frame there."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from enum import IntEnum
from typing import Protocol, runtime_checkable

from alice.messages import Frame
from alice.vision.camera_controls import CameraControls


class CameraState(IntEnum):
    """What a camera is doing, as the service publishes it."""

    STARTING = 0
    OK = 1
    STALE = 2  # no new frame for longer than the stale limit
    FROZEN = 3  # frames keep coming but are identical
    VANISHED = 4  # the device or file failed to open or read; reopening with backoff
    CLOSED = 5


@dataclass(frozen=True, slots=True)
class CameraHealth:
    """A snapshot of a camera's state, safe to publish."""

    state: CameraState
    last_frame_age_ms: float | None
    frames: int
    reopen_count: int
    last_error: str
    bad_frames: int = 0  # buffers skipped because they could not be a frame (see acquisition)


class Camera(Protocol):
    """A frame source. ``read`` never blocks the event loop for long; ``wait_frame`` waits."""

    def read(self) -> Frame:
        """The newest frame (raises ``DeviceError`` if there is none yet)."""
        ...

    async def wait_frame(
        self, after_seq: int = 0, max_age_ms: float | None = None, timeout_ms: float | None = None
    ) -> Frame:
        """A frame with ``seq > after_seq`` no older than ``max_age_ms``.

        Raises ``DeviceError`` naming the camera's state if none arrives within ``timeout_ms``.
        """
        ...

    def health(self) -> CameraHealth: ...

    def controls(self) -> CameraControls | None:
        """What the camera accepted when opened (pixel format, exposure, white balance,
        gain), or ``None`` when it has no such controls (simulation, files)."""
        ...

    async def aclose(self) -> None: ...


@runtime_checkable
class TappableCamera(Protocol):
    """A camera with a thread of its own that can hand each new frame to a callable there
    (``alice.vision.arrivals``): the daemon's frames then reach the locate thread without
    waking the event loop."""

    def tap(self, on_frame: Callable[[Frame], None] | None) -> None:
        """Call ``on_frame(frame)`` on the camera's thread with each new frame from now on;
        ``None`` stops it. ``on_frame`` must be quick and must not block."""
        ...
