"""The paper's average grey-level locator: compare block means with the template's.

Cheaper and coarser than SSD: the template is summarised by the mean grey level of each
cell of a ``cells``×``cells`` grid (default 3×3; ``cells=1`` is a single mean, which cannot
tell a centred dark object from a patch of the same average grey), candidate placements are
visited every ``stride_px`` processed pixels (default 1), and the candidate whose cell means
are closest to the template's wins. No sub-pixel refinement. Score:
``1 − rms(cell difference) / std(template)``, clipped to [0, 1].
"""

from __future__ import annotations

from typing import cast

import cv2
import numpy as np
import numpy.typing as npt

from alice.errors import ConfigError
from alice.messages import Frame, Target
from alice.vision.locator import LostHysteresis
from alice.vision.preprocess import GreyImage, check_factor, decimate, preprocess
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
        self._cells = cells
        self._cell_w_px = tw // cells
        self._cell_h_px = th // cells
        if stride_px is not None and stride_px < 1:
            raise ConfigError(f"grey-level stride must be ≥ 1 pixel; got {stride_px}")
        self._stride_px = stride_px or 1
        self._signature = self._signature_at(cell_means(self._template, *self._cell_size), 0, 0)
        self._scale = max(float(self._template.std()), 1.0)
        self._hysteresis = hysteresis or LostHysteresis()

    @property
    def factor(self) -> int:
        return self._factor

    @property
    def _cell_size(self) -> tuple[int, int]:
        return self._cell_w_px, self._cell_h_px

    def reset(self) -> None:
        self._hysteresis.reset()

    def _signature_at(self, means: FloatArray, u_px: int, v_px: int) -> FloatArray:
        rows = [v_px + i * self._cell_h_px for i in range(self._cells)]
        cols = [u_px + j * self._cell_w_px for j in range(self._cells)]
        return means[np.ix_(rows, cols)].ravel()

    def locate(self, frame: Frame) -> Target:
        image = preprocess(frame.image, self._factor)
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
        means = cell_means(image, *self._cell_size)
        s = self._stride_px
        us = np.arange(0, image.shape[1] - tw + 1, s)
        vs = np.arange(0, image.shape[0] - th + 1, s)
        cost = np.zeros((vs.size, us.size), np.float32)
        for i in range(self._cells):
            for j in range(self._cells):
                grid = means[np.ix_(vs + i * self._cell_h_px, us + j * self._cell_w_px)]
                cost += (grid - self._signature[i * self._cells + j]) ** 2
        iv, iu = np.unravel_index(int(np.argmin(cost)), cost.shape)
        rms = float(np.sqrt(cost[iv, iu] / (self._cells * self._cells)))
        score = float(np.clip(1.0 - rms / self._scale, 0.0, 1.0))
        return Target(
            x_px=float(us[iu]) + (tw - 1) / 2.0,
            y_px=float(vs[iv]) + (th - 1) / 2.0,
            score=score,
            lost=self._hysteresis.update(score),
            width_px=int(image.shape[1]),
            height_px=int(image.shape[0]),
            frame_seq=frame_seq,
            t_s=t_s,
        )
