"""What the robot tracks and how it finds it: the template, the locator, the decimation.

The locator is rebuilt whenever the template, the decimation or the locator method
changes; the change takes effect on the next frame. Without a template no target is
reported (the controller waits and the servos hold). ``locate`` is pure CPU work on one
frame and is run off the event loop by the daemon.
"""

from __future__ import annotations

import threading
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from alice.control import ControlRejectedError, LocatorMethod
from alice.control import Region as ApiRegion
from alice.errors import AliceError
from alice.messages import Frame, Target
from alice.service.settings import VisionSettings
from alice.vision.grey_level_locator import GreyLevelLocator
from alice.vision.locator import Locator, LostHysteresis
from alice.vision.template import Region, Template, centre_region, load_template, lock_on
from alice.vision.template_locator import TemplateLocator


@dataclass(frozen=True, slots=True)
class PreparedTemplate:
    """A template and its locator, built off the control loop for ``decimation`` / ``method``."""

    template: Template
    locator: Locator
    decimation: int
    method: LocatorMethod


class TargetStage:
    """Template + locator; see the module docstring."""

    def __init__(self, settings: VisionSettings) -> None:
        self.settings = settings
        self.decimation: int = settings.decimation
        self.method: LocatorMethod = settings.locator
        self._template: Template | None = None
        self._locator: Locator | None = None
        self._lock = threading.Lock()  # locate() runs in a worker thread
        if settings.template_file is not None:
            self.set_template_image(load_template(settings.template_file).image)

    @property
    def has_template(self) -> bool:
        return self._template is not None

    def _make_locator(self, template: Template, decimation: int, method: LocatorMethod) -> Locator:
        """The locator for these choices; a template the decimation cannot take (smaller than
        one block, fewer than three grey-level cells) is a ``ControlRejectedError``."""
        s = self.settings
        hysteresis = LostHysteresis(s.lose_below, s.regain_above)
        try:
            if method == "grey":
                return GreyLevelLocator(template, decimation, hysteresis=hysteresis)
            return TemplateLocator(
                template, decimation, hysteresis=hysteresis, search_radius_px=s.search_radius_px
            )
        except AliceError as exc:
            raise ControlRejectedError(str(exc)) from None

    def _adopt(
        self,
        template: Template | None,
        decimation: int,
        method: LocatorMethod,
        locator: Locator | None,
    ) -> None:
        self._template, self.decimation, self.method = template, decimation, method
        with self._lock:
            self._locator = locator

    def _build(self, template: Template | None, decimation: int, method: LocatorMethod) -> None:
        """Make the locator for these choices and only then adopt them: a refused one leaves
        everything as it was."""
        locator = None if template is None else self._make_locator(template, decimation, method)
        self._adopt(template, decimation, method, locator)

    def set_template_image(self, image: npt.NDArray[np.uint8]) -> None:
        """Track ``image`` (BGR or grey, camera resolution) from the next frame on."""
        self.install_template(self.prepare_template(image))

    def prepare_template(self, image: npt.NDArray[np.uint8]) -> PreparedTemplate:
        """The costly half of :meth:`set_template_image` (4–23 ms for a 640×480 template:
        the SSD matcher's set-up), safe to run on any thread: it changes nothing here."""
        template = lock_on(image, Region(0, 0, image.shape[1], image.shape[0]))
        decimation, method = self.decimation, self.method
        return PreparedTemplate(
            template, self._make_locator(template, decimation, method), decimation, method
        )

    def install_template(self, prepared: PreparedTemplate) -> None:
        """Track a prepared template from the next frame on (rebuilt here only if the
        decimation or locator changed since it was prepared)."""
        if (prepared.decimation, prepared.method) != (self.decimation, self.method):
            self._build(prepared.template, self.decimation, self.method)
            return
        self._adopt(prepared.template, self.decimation, self.method, prepared.locator)

    def lock_on_frame(self, frame: Frame | None, region: ApiRegion | None) -> ApiRegion:
        """Cut the template from ``frame`` at ``region`` (default: the centred lock-on box)."""
        if frame is None:
            raise ControlRejectedError("no camera frame yet to lock on to; try again shortly")
        w_px, h_px = frame.size_px
        r = (
            Region(region.x_px, region.y_px, region.w_px, region.h_px)
            if region is not None
            else centre_region(w_px, h_px, self.settings.template_w_px, self.settings.template_h_px)
        )
        try:
            template = lock_on(frame.image, r)
        except AliceError as exc:
            raise ControlRejectedError(str(exc)) from None
        self._build(template, self.decimation, self.method)
        return ApiRegion(x_px=r.x_px, y_px=r.y_px, w_px=r.w_px, h_px=r.h_px)

    def configure(self, decimation: int, method: LocatorMethod) -> None:
        """Change decimation and/or locator method (rebuilds the locator)."""
        if (decimation, method) == (self.decimation, self.method):
            return
        self._build(self._template, decimation, method)

    def locate(self, frame: Frame) -> Target | None:
        """The target in ``frame``, or None without a template."""
        with self._lock:
            locator = self._locator
        return None if locator is None else locator.locate(frame)

    def processed_size(self, frame_w_px: int, frame_h_px: int) -> tuple[int, int]:
        return frame_w_px // self.decimation, frame_h_px // self.decimation
