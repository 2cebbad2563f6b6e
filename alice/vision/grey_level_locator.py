"""The paper's average grey-level locator: compare block means with the template's.

Cheaper and coarser than SSD. The template is summarised by the mean grey level of each
cell of a ``cells``×``cells`` grid (default 3×3; ``cells=1`` is a single mean, which cannot
tell a centred dark object from a patch of the same average grey). The image is first
visited on a coarse grid of placements every ``stride_px`` processed pixels (default: one
cell), as the paper's image sub-blocks; the best coarse placement is then refined to the
best whole pixel within one stride around it. No sub-pixel refinement. Score:
``1 − rms(cell difference) / std(template)``, clipped to [0, 1].
"""

from __future__ import annotations

from typing import cast

import cv2
import numpy as np
import numpy.typing as npt
from numpy.lib.stride_tricks import as_strided

from alice.errors import ConfigError
from alice.messages import Frame, Target
from alice.vision.acquisition import grey_for
from alice.vision.locator import LostHysteresis
from alice.vision.preprocess import GreyImage, check_factor, decimate
from alice.vision.template import Template
from alice.vision.template_locator import trim_to_factor

FloatArray = npt.NDArray[np.float32]


def cell_means(image: GreyImage, cell_w_px: int, cell_h_px: int) -> FloatArray:
    """``out[v, u]`` = mean of the ``cell_h_px``×``cell_w_px`` block whose top-left is (u, v)."""
    box = cv2.boxFilter(image, cv2.CV_32F, (cell_w_px, cell_h_px), anchor=(0, 0), normalize=True)
    return cast(FloatArray, box[: image.shape[0] - cell_h_px + 1, : image.shape[1] - cell_w_px + 1])


class GreyLevelLocator:
    """Finds the placement whose block mean grey levels best match the template's."""

    def __init__(
        self,
        template: Template,
        factor: int = 4,
        *,
        cells: int = 3,
        stride_px: int | None = None,
        hysteresis: LostHysteresis | None = None,
    ) -> None:
        self._factor = check_factor(factor)
        self._template = decimate(trim_to_factor(template, factor), factor)
        th, tw = self._template.shape
        if cells < 1 or tw < cells or th < cells:
            raise ConfigError(
                f"grey-level cells must be between 1 and the decimated template size "
                f"({tw}×{th}); got {cells}"
            )
        if stride_px is not None and stride_px < 1:
            raise ConfigError(f"grey-level stride must be ≥ 1 pixel; got {stride_px}")
        self._cells = cells
        self._cell_w_px = tw // cells
        self._cell_h_px = th // cells
        self._stride_px = stride_px or min(self._cell_w_px, self._cell_h_px)
        means = cell_means(self._template, self._cell_w_px, self._cell_h_px)
        self._signature = np.array(
            [
                [means[i * self._cell_h_px, j * self._cell_w_px] for j in range(cells)]
                for i in range(cells)
            ],
            np.float32,
        )[:, :, None, None]
        self._scale = max(float(self._template.std()), 1.0)
        self._hysteresis = hysteresis or LostHysteresis()

    @property
    def factor(self) -> int:
        return self._factor

    def reset(self) -> None:
        self._hysteresis.reset()

    def locate(self, frame: Frame) -> Target:
        image = grey_for(frame, self._factor)
        return self.locate_processed(image, frame.seq, frame.t_s)

    def locate_processed(self, image: GreyImage, frame_seq: int = 0, t_s: float = 0.0) -> Target:
        """Locate in an already grey, decimated image."""
        th, tw = self._template.shape
        if tw > image.shape[1] or th > image.shape[0]:
            k = self._factor
            raise ConfigError(
                f"template {tw * k}×{th * k} px is larger than the "
                f"{image.shape[1] * k}×{image.shape[0] * k} px frame; cut a smaller template"
            )
        means = cell_means(image, self._cell_w_px, self._cell_h_px)
        max_u, max_v = image.shape[1] - tw, image.shape[0] - th
        s = self._stride_px
        u, v, _ = self._best(means, (0, 0), (max_u // s + 1, max_v // s + 1), s)
        u0, v0 = max(0, u - s + 1), max(0, v - s + 1)
        u1, v1 = min(max_u, u + s - 1), min(max_v, v + s - 1)
        u, v, cost = self._best(means, (u0, v0), (u1 - u0 + 1, v1 - v0 + 1), 1)
        rms = (cost / (self._cells * self._cells)) ** 0.5
        score = min(1.0, max(0.0, 1.0 - rms / self._scale))
        return Target(
            x_px=u + (tw - 1) / 2.0,
            y_px=v + (th - 1) / 2.0,
            score=score,
            lost=self._hysteresis.update(score),
            width_px=int(image.shape[1]),
            height_px=int(image.shape[0]),
            frame_seq=frame_seq,
            t_s=t_s,
        )

    def _best(
        self, means: FloatArray, origin: tuple[int, int], count: tuple[int, int], stride: int
    ) -> tuple[int, int, float]:
        """Best placement among ``origin + (i, j)·stride`` for ``count`` = (n_u, n_v):
        (u, v, Σ cell diff²). All cells of all placements are one strided view of ``means``."""
        (u0, v0), (n_u, n_v) = origin, count
        rs, cs = means.strides
        cells = as_strided(
            means[v0:, u0:],
            shape=(self._cells, self._cells, n_v, n_u),
            strides=(self._cell_h_px * rs, self._cell_w_px * cs, stride * rs, stride * cs),
            writeable=False,
        )
        diff = (cells - self._signature).reshape(-1, n_v, n_u)
        np.square(diff, out=diff)
        cost = diff.sum(axis=0)
        best, _, (iu, iv), _ = cv2.minMaxLoc(cost)
        return u0 + iu * stride, v0 + iv * stride, float(best)
