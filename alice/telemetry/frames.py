"""The frame path of telemetry: annotate, scale and JPEG-encode off the event loop, or drop.

Three small parts:

* :func:`render_frame` and :func:`encode_jpeg` — pure image functions (OpenCV releases the
  GIL while it works, so they run well on a worker thread);
* :class:`RateGate` — admits at most one frame per period on the monotonic clock, without
  drifting below the rate when camera frames arrive with jitter;
* :class:`LatestOnlyWorker` — one worker thread that takes a job only when idle: a frame
  offered while the previous one is still being encoded is *dropped*, never queued.
"""

from __future__ import annotations

import logging
import threading
from collections.abc import Callable
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from typing import Generic, TypeVar

import cv2
import numpy as np
import numpy.typing as npt

from alice.clock import Clock
from alice.messages import Target
from alice.telemetry.schema import TargetBox
from alice.threads import named_executor

log = logging.getLogger(__name__)
T = TypeVar("T")

_GREEN = (60, 220, 60)
_RED = (40, 40, 230)
_GREY = (170, 170, 170)


@dataclass(frozen=True, slots=True)
class FrameAnnotations:
    """What to draw on a frame; ``target`` is in the offered image's pixels."""

    seq: int
    t_s: float
    target: TargetBox | None = None
    target_lost: bool = False
    score: float | None = None
    label: str = ""

    @classmethod
    def from_target(
        cls,
        target: Target,
        image_size_px: tuple[int, int],
        box_size_px: tuple[int, int],
        label: str = "",
    ) -> FrameAnnotations:
        """Map a locator's ``Target`` (processed-image pixels) onto the camera image.

        ``image_size_px`` and ``box_size_px`` are (width, height) at camera resolution. A
        processed pixel ``i`` averages camera pixels ``[i·k, (i+1)·k)``, so its centre is at
        ``i·k + (k − 1)/2`` with ``k`` the decimation factor.
        """
        width_px, height_px = image_size_px
        kx = width_px / target.width_px
        ky = height_px / target.height_px
        cx = target.x_px * kx + (kx - 1) / 2
        cy = target.y_px * ky + (ky - 1) / 2
        bw, bh = box_size_px
        box = TargetBox(x_px=cx - bw / 2, y_px=cy - bh / 2, width_px=bw, height_px=bh)
        return cls(target.frame_seq, target.t_s, box, target.lost, target.score, label)


def check_image(image: object) -> npt.NDArray[np.uint8]:
    """A BGR (H×W×3) or grey (H×W) uint8 array, or ``ValueError`` saying what it is instead."""
    if not isinstance(image, np.ndarray) or image.dtype != np.uint8:
        kind = getattr(image, "dtype", type(image).__name__)
        raise ValueError(f"frame must be a uint8 numpy array, got {kind}")
    if (image.ndim == 3 and image.shape[2] == 3) or image.ndim == 2:
        if min(image.shape[:2]) < 1:
            raise ValueError(f"frame is empty (shape {image.shape})")
        return image
    raise ValueError(f"frame must be H×W×3 (BGR) or H×W (grey), got shape {image.shape}")


def render_frame(
    image: npt.NDArray[np.uint8], annotations: FrameAnnotations, width_px: int
) -> tuple[npt.NDArray[np.uint8], TargetBox | None]:
    """A new BGR image scaled to ``width_px`` (0 = as is) with centre cross, box and label.

    Returns the image and the target box in *its* pixels. The input is never modified.
    """
    src = check_image(image)
    h, w = src.shape[:2]
    scale = 1.0 if width_px in (0, w) else width_px / w
    if scale != 1.0:
        size = (round(w * scale), max(1, round(h * scale)))
        out = cv2.resize(src, size, interpolation=cv2.INTER_AREA)
    else:
        out = src.copy()
    if out.ndim == 2:
        out = cv2.cvtColor(out, cv2.COLOR_GRAY2BGR)
    oh, ow = out.shape[:2]
    cx, cy = ow // 2, oh // 2
    cv2.line(out, (cx - 8, cy), (cx + 8, cy), _GREY, 1)
    cv2.line(out, (cx, cy - 8), (cx, cy + 8), _GREY, 1)
    box = None
    if annotations.target is not None:
        t = annotations.target
        box = TargetBox(
            x_px=t.x_px * scale,
            y_px=t.y_px * scale,
            width_px=t.width_px * scale,
            height_px=t.height_px * scale,
        )
        p0 = (round(box.x_px), round(box.y_px))
        p1 = (round(box.x_px + box.width_px) - 1, round(box.y_px + box.height_px) - 1)
        cv2.rectangle(out, p0, p1, _RED if annotations.target_lost else _GREEN, 2)
    if annotations.label:
        cv2.putText(out, annotations.label, (6, 16), cv2.FONT_HERSHEY_SIMPLEX, 0.45, _GREY, 1)
    return np.ascontiguousarray(out, dtype=np.uint8), box


def encode_jpeg(image: npt.NDArray[np.uint8], quality: int) -> bytes:
    """JPEG bytes of ``image`` at ``quality`` (1..100)."""
    ok, buf = cv2.imencode(".jpg", image, [cv2.IMWRITE_JPEG_QUALITY, int(quality)])
    if not ok:
        raise ValueError(f"OpenCV could not JPEG-encode an image of shape {image.shape}")
    return bytes(buf)


class RateGate:
    """Admit at most one event per ``period_s``, on average exactly that many.

    An event is admitted from a quarter period before its due time, so a 30 fps camera
    gated to 10 Hz yields every third frame despite jitter; the next due time advances by
    one period from the previous one (no drift), but never lags ``now`` by more than that.
    """

    def __init__(self, period_s: float, clock: Clock) -> None:
        if period_s <= 0:
            raise ValueError(f"period_s must be > 0, got {period_s}")
        self._period_s = period_s
        self._tolerance_s = period_s / 4
        self._clock = clock
        self._due_s: float | None = None

    def is_due(self) -> bool:
        """Whether an event now would be admitted (nothing is counted)."""
        return self._due_s is None or self._clock.now_s() >= self._due_s - self._tolerance_s

    def admit(self) -> bool:
        """True if an event now is within the rate (and counts it), False otherwise."""
        if not self.is_due():
            return False
        now_s = self._clock.now_s()
        previous_s = now_s if self._due_s is None else self._due_s
        self._due_s = max(previous_s + self._period_s, now_s + self._period_s - self._tolerance_s)
        return True


class LatestOnlyWorker(Generic[T]):
    """Run ``job(item)`` on one worker thread, accepting an item only while idle.

    ``try_submit`` returns at once: True if the item was taken, False if the worker is still
    busy with the previous one (the item is dropped, never queued). ``job`` must handle its
    own errors; anything it lets escape is logged and the worker stays usable.
    """

    def __init__(self, job: Callable[[T], None], name: str) -> None:
        self._job = job
        self._name = name
        self._idle = threading.Event()
        self._idle.set()
        self._executor: ThreadPoolExecutor | None = named_executor(name)

    @property
    def busy(self) -> bool:
        return not self._idle.is_set()

    def try_submit(self, item: T) -> bool:
        if self._executor is None or not self._idle.is_set():
            return False
        self._idle.clear()
        try:
            self._executor.submit(self._run, item)
        except RuntimeError:  # shut down between the check and the submit
            self._idle.set()
            return False
        return True

    def wait_idle(self, timeout_s: float) -> bool:
        """Block until the current job (if any) is done; True if idle within the timeout."""
        return self._idle.wait(timeout_s)

    def close(self) -> None:
        """Stop taking jobs and wait for the one in flight."""
        executor, self._executor = self._executor, None
        if executor is not None:
            executor.shutdown(wait=True, cancel_futures=True)

    def _run(self, item: T) -> None:
        try:
            self._job(item)
        except Exception:
            log.exception("%s: frame job failed", self._name)
        finally:
            self._idle.set()


@dataclass(frozen=True, slots=True)
class EncodedFrame:
    """A frame ready to publish: the JPEG and what describes it."""

    jpeg: bytes
    width_px: int
    height_px: int
    target: TargetBox | None


class JpegFrameEncoder:
    """The default frame encoder: :func:`render_frame` then :func:`encode_jpeg`."""

    def __init__(self, quality: int, width_px: int) -> None:
        self.quality = quality
        self.width_px = width_px

    def __call__(self, image: npt.NDArray[np.uint8], annotations: FrameAnnotations) -> EncodedFrame:
        out, box = render_frame(image, annotations, self.width_px)
        return EncodedFrame(encode_jpeg(out, self.quality), out.shape[1], out.shape[0], box)
