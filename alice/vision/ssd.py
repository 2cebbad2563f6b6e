"""Sum-of-squared-differences surfaces and sub-pixel refinement of their minimum (pure).

``ssd_surface(image, template)[v, u]`` is Σ (image[v+j, u+i] − template[j, i])² over the
template, for every placement that lies wholly inside the image. Three ways to compute it
are offered because their speed differs a lot between OpenCV builds and template sizes
(measured in benchmarks/bench_vision.py, recorded in docs/BENCHMARKS.md):

* ``SQDIFF``: ``cv2.matchTemplate(TM_SQDIFF)``;
* ``CCORR_BOX``: Σ I² from ``cv2.sqrBoxFilter`` − 2·``matchTemplate(TM_CCORR)`` + Σ T²;
* ``FILTER2D_BOX``: the same with the correlation from ``cv2.filter2D``, whose direct
  (non-DFT) kernel path is fastest for small templates (≤ 11×11 processed pixels).

``AUTO`` picks ``FILTER2D_BOX`` for small templates and ``CCORR_BOX`` otherwise: on the
installed OpenCV 5.1 both beat ``SQDIFF`` (see docs/BENCHMARKS.md for the figures).
"""

from __future__ import annotations

from dataclasses import dataclass
from enum import IntEnum
from typing import cast

import cv2
import numpy as np
import numpy.typing as npt

FloatImage = npt.NDArray[np.float32]

# Largest template (w·h, processed pixels) for which cv2.filter2D correlates directly.
FILTER2D_MAX_AREA_PX = 121


class SsdMethod(IntEnum):
    """How the SSD surface is computed."""

    AUTO = 0
    SQDIFF = 1
    CCORR_BOX = 2
    FILTER2D_BOX = 3


def resolve_method(method: SsdMethod, template_w_px: int, template_h_px: int) -> SsdMethod:
    """The concrete method ``AUTO`` stands for at this template size."""
    if method != SsdMethod.AUTO:
        return method
    if template_w_px * template_h_px <= FILTER2D_MAX_AREA_PX:
        return SsdMethod.FILTER2D_BOX
    return SsdMethod.CCORR_BOX


class SsdMatcher:
    """A template prepared once (float kernel, Σ T², method) for many SSD surfaces.

    With ``zero_mean`` the surface is the zero-mean SSD, Σ ((I − Ī) − (T − T̄))² =
    SSD − (Σ I − Σ T)² / n over each placement: a uniform brightness offset between the
    template and the image costs nothing (one extra box sum per frame). The paper's method
    is plain SSD (the default).
    """

    def __init__(
        self,
        template: npt.NDArray[np.uint8],
        method: SsdMethod = SsdMethod.AUTO,
        *,
        zero_mean: bool = False,
    ) -> None:
        self.template = np.ascontiguousarray(template)
        self.h_px, self.w_px = (int(n) for n in self.template.shape[:2])
        self.method = resolve_method(method, self.w_px, self.h_px)
        self.zero_mean = zero_mean
        self._kernel = self.template.astype(np.float32)
        flat = self.template.ravel().astype(np.float64)
        self.sum_t2 = float(np.dot(flat, flat))
        self.sum_t = float(flat.sum())

    def surface(self, image: npt.NDArray[np.uint8]) -> FloatImage:
        """SSD of the template at every valid placement in ``image`` (grey uint8).

        Returns float32 of shape (H − h + 1, W − w + 1). The composed methods subtract
        large sums in float32, so values carry an absolute error of a few grey levels² and
        may dip just below 0 at a perfect match; where a distinct minimum is, is unaffected.
        """
        th, tw = self.h_px, self.w_px
        valid_h = image.shape[0] - th + 1
        valid_w = image.shape[1] - tw + 1
        if self.method == SsdMethod.SQDIFF:
            ssd = cv2.matchTemplate(image, self.template, cv2.TM_SQDIFF)
        else:
            if self.method == SsdMethod.CCORR_BOX:
                corr = cv2.matchTemplate(image, self.template, cv2.TM_CCORR)
            else:
                full = cv2.filter2D(
                    image.astype(np.float32),
                    cv2.CV_32F,
                    self._kernel,
                    anchor=(0, 0),
                    borderType=cv2.BORDER_CONSTANT,
                )
                corr = full[:valid_h, :valid_w]
            box = cv2.sqrBoxFilter(image, cv2.CV_32F, (tw, th), anchor=(0, 0), normalize=False)
            ssd = cv2.addWeighted(box[:valid_h, :valid_w], 1.0, corr, -2.0, self.sum_t2)
        if self.zero_mean:
            sums = cv2.boxFilter(image, cv2.CV_32F, (tw, th), anchor=(0, 0), normalize=False)
            excess = sums[:valid_h, :valid_w] - np.float32(self.sum_t)
            ssd = cv2.scaleAdd(excess * excess, -1.0 / (tw * th), ssd)
        return cast(FloatImage, ssd)


def ssd_surface(
    image: npt.NDArray[np.uint8],
    template: npt.NDArray[np.uint8],
    method: SsdMethod = SsdMethod.AUTO,
) -> FloatImage:
    """``SsdMatcher(template, method).surface(image)`` for one-off use."""
    return SsdMatcher(template, method).surface(image)


@dataclass(frozen=True, slots=True)
class Minimum:
    """The refined minimum of an SSD surface: placement (top-left, sub-pixel) and value there."""

    u_px: float
    v_px: float
    ssd: float


def parabola_offset(left: float, centre: float, right: float) -> float:
    """Vertex of the parabola through (−1, left), (0, centre), (1, right), clamped to ±0.5."""
    curvature = left - 2.0 * centre + right
    if curvature <= 0.0:
        return 0.0
    return min(0.5, max(-0.5, (left - right) / (2.0 * curvature)))


def parabola_drop(left: float, centre: float, right: float, offset: float) -> float:
    """How far the parabola through the three samples falls from ``centre`` at ``offset``."""
    curvature = left - 2.0 * centre + right
    slope = (right - left) / 2.0
    return -(slope * offset + 0.5 * curvature * offset * offset)


def refined_minimum(surface: FloatImage) -> Minimum:
    """The surface's lowest cell, refined to sub-pixel by a parabola along each axis.

    ``ssd`` is the interpolated value at the refined position (the cell's value minus what
    each axis's parabola falls by), so a target between pixel centres is not penalised for
    the sampling phase. At the surface's edge that axis is not refined.
    """
    min_val, _, (u, v), _ = cv2.minMaxLoc(surface)
    h, w = surface.shape
    du = 0.0
    dv = 0.0
    drop = 0.0
    if 0 < u < w - 1:
        left, right = float(surface[v, u - 1]), float(surface[v, u + 1])
        du = parabola_offset(left, min_val, right)
        drop += parabola_drop(left, min_val, right, du)
    if 0 < v < h - 1:
        up, down = float(surface[v - 1, u]), float(surface[v + 1, u])
        dv = parabola_offset(up, min_val, down)
        drop += parabola_drop(up, min_val, down, dv)
    return Minimum(u + du, v + dv, max(0.0, float(min_val) - drop))
