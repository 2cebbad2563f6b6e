"""Value types passed between stages: frozen, slotted, units in field names.

Image coordinates follow OpenCV: x to the right, y down, origin at the top-left pixel's
centre. The learner's *offsets* (target − image centre) use x right, y **up** (SPEC §2);
``Target.offset_px`` does that conversion so no stage repeats it.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol

import numpy as np
import numpy.typing as npt


class RawImage(Protocol):
    """A camera image as the camera delivered it, decoded on demand.

    ``alice.vision.acquisition`` implements it for MJPG and YUYV; this module only needs
    its shape, so value types stay free of OpenCV.
    """

    @property
    def size_px(self) -> tuple[int, int]:
        """(width, height) of the full-resolution image."""
        ...

    @property
    def jpeg(self) -> bytes | None:
        """The camera's own JPEG bytes (MJPG), or ``None``."""
        ...

    def bgr(self) -> npt.NDArray[np.uint8]:
        """The full-resolution BGR image (the expensive decode)."""
        ...

    def grey(self, factor: int) -> npt.NDArray[np.uint8]:
        """The grey image decimated by ``factor`` by this format's cheapest correct route."""
        ...


class Frame:
    """One camera image with its capture sequence number and monotonic capture time.

    Built from a decoded image — ``Frame(image, seq, t_s)``, BGR (H×W×3) or grey (H×W) at
    full resolution — or from what a camera delivered — ``Frame(None, seq, t_s, raw=…)``,
    see ``alice.vision.acquisition.delivered_frame``. For the latter:

    * ``image`` is the full-resolution BGR image, decoded on first use and kept (a JPEG
      decode costs about 1 ms at 640×480: stages on the control path should not touch it);
    * ``jpeg`` holds the camera's own JPEG bytes when it sent MJPG, so telemetry can
      forward them without re-encoding (``None`` otherwise);
    * ``alice.vision.acquisition.grey_for(frame, k)`` gives the grey image decimated by
      ``k`` — what the locators see — by the cheapest route for the format.

    ``size_px`` is known without decoding. Immutable; the lazy decode is a cache (two
    threads racing on it decode twice and keep one of two equal images).
    """

    __slots__ = ("_image", "raw", "seq", "t_s")

    _image: npt.NDArray[np.uint8] | None
    raw: RawImage | None
    seq: int
    t_s: float

    def __init__(
        self,
        image: npt.NDArray[np.uint8] | None,
        seq: int,
        t_s: float,
        *,
        raw: RawImage | None = None,
    ) -> None:
        if image is None and raw is None:
            raise ValueError("a Frame needs a decoded image or the camera's raw image")
        object.__setattr__(self, "_image", image)
        object.__setattr__(self, "raw", raw)
        object.__setattr__(self, "seq", seq)
        object.__setattr__(self, "t_s", t_s)

    def __setattr__(self, name: str, value: object) -> None:
        raise AttributeError(f"Frame is immutable; cannot set {name!r}")

    @property
    def image(self) -> npt.NDArray[np.uint8]:
        """The full-resolution image (BGR or grey); decoded from ``raw`` on first use."""
        image = self._image
        if image is None:
            assert self.raw is not None
            image = self.raw.bgr()
            object.__setattr__(self, "_image", image)
        return image

    @property
    def size_px(self) -> tuple[int, int]:
        """(width, height) of the full-resolution image, without decoding it."""
        if self.raw is not None:
            return self.raw.size_px
        assert self._image is not None
        return int(self._image.shape[1]), int(self._image.shape[0])

    @property
    def jpeg(self) -> bytes | None:
        """The camera's JPEG bytes when it delivered MJPG, else ``None``."""
        return None if self.raw is None else self.raw.jpeg

    def __repr__(self) -> str:
        w, h = self.size_px
        kind = "decoded" if self.raw is None else type(self.raw).__name__
        return f"Frame(seq={self.seq}, t_s={self.t_s:.6f}, {w}×{h}, {kind})"


@dataclass(frozen=True, slots=True)
class Target:
    """Where a locator found the target in one processed (grey, decimated) image.

    ``x_px``/``y_px`` are the target's centre in processed-image pixels (sub-pixel),
    ``width_px``/``height_px`` the processed image size, ``score`` the locator's confidence
    in [0, 1], ``lost`` whether the locator decided the target is not in view.
    """

    x_px: float
    y_px: float
    score: float
    lost: bool
    width_px: int
    height_px: int
    frame_seq: int = 0
    t_s: float = 0.0

    @property
    def offset_px(self) -> tuple[float, float]:
        """(ex, ey): target − image centre, x right and y up, in processed pixels."""
        cx = (self.width_px - 1) / 2.0
        cy = (self.height_px - 1) / 2.0
        return (self.x_px - cx, cy - self.y_px)
