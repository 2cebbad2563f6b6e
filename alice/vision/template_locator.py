"""SSD template matching with sub-pixel refinement, a confidence score and lost hysteresis.

Score: ``1 − SSD / E``, where ``E = Σ (T − mean T)²`` is the processed template's contrast
energy, clipped to [0, 1]. A perfect match scores 1; a flat patch at the template's mean
grey level scores 0 (it matches no better than a blank wall); a uniform brightness change
of Δ grey levels costs Δ² / var(T).

With ``search_radius_px`` set, a found target is first searched for within that many
processed pixels of its last placement — only that part of the frame is converted to grey
and decimated — and if the best match there is weak or on the window's edge, the whole
frame is searched in the same call.

``zero_mean`` switches to zero-mean SSD (see ``SsdMatcher``): not the paper's method, but
immune to uniform brightness changes — the illumination drift the paper blames.
"""

from __future__ import annotations

import numpy as np

from alice.errors import ConfigError
from alice.messages import Frame, Target
from alice.vision.acquisition import grey_for
from alice.vision.locator import LostHysteresis
from alice.vision.preprocess import GreyImage, check_divides, check_factor, decimate, preprocess
from alice.vision.ssd import Minimum, SsdMatcher, SsdMethod, refined_minimum
from alice.vision.template import Template


def trim_to_factor(template: Template, factor: int) -> GreyImage:
    """Drop the right/bottom rows and columns that do not fill a whole k×k block."""
    w_px = template.w_px - template.w_px % factor
    h_px = template.h_px - template.h_px % factor
    if w_px == 0 or h_px == 0:
        raise ConfigError(
            f"template {template.w_px}×{template.h_px} is smaller than one {factor}×{factor} "
            f"block; use a larger template or a smaller decimation factor"
        )
    return np.ascontiguousarray(template.image[:h_px, :w_px])


class TemplateLocator:
    """Finds a template in each frame by SSD (``cv2.matchTemplate`` family)."""

    def __init__(
        self,
        template: Template,
        factor: int = 4,
        *,
        method: SsdMethod = SsdMethod.AUTO,
        hysteresis: LostHysteresis | None = None,
        search_radius_px: int | None = None,
        zero_mean: bool = False,
    ) -> None:
        self._factor = check_factor(factor)
        if search_radius_px is not None and search_radius_px < 1:
            raise ConfigError(f"search radius must be ≥ 1 processed pixel; got {search_radius_px}")
        processed = decimate(trim_to_factor(template, factor), factor)
        self._matcher = SsdMatcher(processed, method, zero_mean=zero_mean)
        centred = processed.astype(np.float64) - processed.mean()
        self._energy = max(float(np.sum(centred * centred)), 1.0)
        self._hysteresis = hysteresis or LostHysteresis()
        self._search_radius_px = search_radius_px
        self._last: Minimum | None = None

    @property
    def factor(self) -> int:
        return self._factor

    @property
    def template_size_px(self) -> tuple[int, int]:
        """(w, h) of the decimated template."""
        return self._matcher.w_px, self._matcher.h_px

    def reset(self) -> None:
        self._last = None
        self._hysteresis.reset()

    def locate(self, frame: Frame) -> Target:
        k = self._factor
        w_px, h_px = frame.size_px
        check_divides(w_px, h_px, k)
        self._check_fits(w_px // k, h_px // k)
        # A decoded frame is converted only under the search window; a camera's raw frame
        # is decoded once, straight to the grey ÷k image (acquisition's cheapest route).
        grey = None if frame.raw is None else grey_for(frame, k)
        best = None
        if self._window_usable():
            best = self._search_window(frame.image if grey is None else grey, processed=grey)
        if best is None:
            whole = preprocess(frame.image, k) if grey is None else grey
            best = refined_minimum(self._matcher.surface(whole))
        return self._target(best, w_px // k, h_px // k, frame.seq, frame.t_s)

    def locate_processed(self, image: GreyImage, frame_seq: int = 0, t_s: float = 0.0) -> Target:
        """Locate in an already grey, decimated image (always a whole-image search)."""
        self._check_fits(image.shape[1], image.shape[0])
        best = refined_minimum(self._matcher.surface(image))
        return self._target(best, image.shape[1], image.shape[0], frame_seq, t_s)

    def _target(self, best: Minimum, w_px: int, h_px: int, frame_seq: int, t_s: float) -> Target:
        score = self._score(best.ssd)
        self._last = best
        return Target(
            x_px=best.u_px + (self._matcher.w_px - 1) / 2.0,
            y_px=best.v_px + (self._matcher.h_px - 1) / 2.0,
            score=score,
            lost=self._hysteresis.update(score),
            width_px=w_px,
            height_px=h_px,
            frame_seq=frame_seq,
            t_s=t_s,
        )

    def _score(self, ssd: float) -> float:
        return min(1.0, max(0.0, 1.0 - ssd / self._energy))

    def _window_usable(self) -> bool:
        windowed = self._search_radius_px is not None and self._last is not None
        return windowed and not self._hysteresis.lost

    def _search_window(self, image: np.ndarray, processed: GreyImage | None) -> Minimum | None:
        """Best placement within the radius of the last one, or ``None`` to search everywhere.

        ``image`` is the full-resolution frame, of which only the region under the window
        is converted and decimated, or (``processed`` given) the grey ÷k image itself.
        """
        assert self._last is not None and self._search_radius_px is not None
        k, r = self._factor, self._search_radius_px
        tw, th = self.template_size_px
        if processed is not None:
            max_u = processed.shape[1] - tw
            max_v = processed.shape[0] - th
        else:
            max_u = image.shape[1] // k - tw
            max_v = image.shape[0] // k - th
        u0 = max(0, round(self._last.u_px) - r)
        v0 = max(0, round(self._last.v_px) - r)
        u1 = min(max_u, round(self._last.u_px) + r)
        v1 = min(max_v, round(self._last.v_px) + r)
        if u1 < u0 or v1 < v0:
            return None
        if processed is not None:
            window = np.ascontiguousarray(processed[v0 : v1 + th, u0 : u1 + tw])
        else:
            crop = image[v0 * k : (v1 + th) * k, u0 * k : (u1 + tw) * k]
            window = preprocess(np.ascontiguousarray(crop), k)
        found = refined_minimum(self._matcher.surface(window))
        cu, cv = round(found.u_px), round(found.v_px)
        on_edge = (
            (cu == 0 and u0 > 0)
            or (cu == u1 - u0 and u1 < max_u)
            or (cv == 0 and v0 > 0)
            or (cv == v1 - v0 and v1 < max_v)
        )
        if on_edge or self._score(found.ssd) < self._hysteresis.lose_below:
            return None
        return Minimum(found.u_px + u0, found.v_px + v0, found.ssd)

    def _check_fits(self, w_px: int, h_px: int) -> None:
        tw, th = self.template_size_px
        if tw > w_px or th > h_px:
            k = self._factor
            raise ConfigError(
                f"template {tw * k}×{th * k} px is larger than the {w_px * k}×{h_px * k} px "
                f"frame; cut a template smaller than the frame"
            )
