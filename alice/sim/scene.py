"""The procedurally drawn world the simulated camera looks at (pure drawing, no state).

A scene is a large BGR canvas — sky gradient with soft clouds, a lattice tower with a
crossarm, sagging sky wires — plus an insulator-stack sprite (the target) with an alpha
mask, drawn at 4× supersampling and averaged down so edges are anti-aliased.

Scene coordinates: full-resolution pixels, x right and y up, origin at the canvas centre.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass

import cv2
import numpy as np
import numpy.typing as npt

BgrImage = npt.NDArray[np.uint8]
SUPERSAMPLE = 4


@dataclass(frozen=True, slots=True)
class Sprite:
    """A target image with premultiplied colour and its coverage (alpha) in [0, 1]."""

    colour: npt.NDArray[np.float32]  # H×W×3, premultiplied by alpha
    alpha: npt.NDArray[np.float32]  # H×W

    @property
    def size_px(self) -> tuple[int, int]:
        return int(self.alpha.shape[1]), int(self.alpha.shape[0])


def sky(w_px: int, h_px: int, seed: int) -> BgrImage:
    """Vertical blue-to-pale gradient with low-frequency cloud texture."""
    top = np.array([190.0, 130.0, 60.0])
    horizon = np.array([235.0, 215.0, 195.0])
    t = np.linspace(0.0, 1.0, h_px, dtype=np.float32)[:, None, None]
    img = top.astype(np.float32) * (1.0 - t) + horizon.astype(np.float32) * t
    rng = np.random.default_rng(seed)
    # clouds: a coarse random grid, smoothed at 1/8 scale, then enlarged (cheap and smooth)
    coarse = rng.random((max(2, h_px // 96), max(2, w_px // 96))).astype(np.float32)
    eighth = (max(1, w_px // 8), max(1, h_px // 8))
    small = cv2.GaussianBlur(cv2.resize(coarse, eighth, interpolation=cv2.INTER_CUBIC), (0, 0), 3)
    clouds = cv2.resize(small, (w_px, h_px), interpolation=cv2.INTER_LINEAR)
    cover = np.clip((clouds - 0.55) * 2.0, 0.0, 1.0)[:, :, None]
    img = img * (1.0 - 0.35 * cover) + np.float32(245.0 * 0.35) * cover
    return np.clip(img, 0, 255).astype(np.uint8)


def draw_tower(canvas: BgrImage, base_x_px: int, top_y_px: int, width_px: int) -> int:
    """A tapering lattice tower standing on the canvas bottom; returns the crossarm row."""
    h_px = canvas.shape[0]
    steel = (70, 75, 80)
    half_bottom = width_px // 2
    half_top = max(6, width_px // 8)

    def left(y: int) -> int:
        return int(
            base_x_px - half_top - (half_bottom - half_top) * (y - top_y_px) // (h_px - top_y_px)
        )

    def right(y: int) -> int:
        return 2 * base_x_px - left(y)

    cv2.line(canvas, (left(top_y_px), top_y_px), (left(h_px - 1), h_px - 1), steel, 4, cv2.LINE_AA)
    cv2.line(
        canvas, (right(top_y_px), top_y_px), (right(h_px - 1), h_px - 1), steel, 4, cv2.LINE_AA
    )
    step_px = 60
    for y in range(top_y_px, h_px - step_px, step_px):
        y2 = y + step_px
        cv2.line(canvas, (left(y), y), (right(y2), y2), steel, 2, cv2.LINE_AA)
        cv2.line(canvas, (right(y), y), (left(y2), y2), steel, 2, cv2.LINE_AA)
        cv2.line(canvas, (left(y), y), (right(y), y), steel, 2, cv2.LINE_AA)
    arm_y_px = top_y_px + step_px
    arm_half_px = width_px * 2
    cv2.line(
        canvas, (base_x_px - arm_half_px, arm_y_px), (base_x_px + arm_half_px, arm_y_px), steel, 6
    )
    return arm_y_px


def draw_wires(canvas: BgrImage, anchors_px: list[tuple[int, int]], sag_px: int) -> None:
    """Sagging wires from each anchor point across the canvas to its right edge."""
    w_px = canvas.shape[1]
    for x0, y0 in anchors_px:
        xs = np.arange(x0, w_px, 8, dtype=np.float64)
        s = (xs - x0) / max(1, w_px - x0)
        ys = y0 + sag_px * 4.0 * s * (1.0 - s)
        pts = np.stack([xs, ys], axis=1).round().astype(np.int32)
        cv2.polylines(canvas, [pts], False, (40, 40, 45), 2, cv2.LINE_AA)


@functools.lru_cache(maxsize=4)
def background(w_px: int, h_px: int, seed: int = 0) -> BgrImage:
    """The whole static scene (cached, read-only): sky, a tower, two wires from its crossarm.

    The tower stands 360 px left of the scene origin and the wires run above y = +250, so
    a target moving within ~230 px of the origin (the Table I circle is 200 px at ×4) is
    seen against sky, as the robot sees insulators.
    """
    canvas = sky(w_px, h_px, seed)
    base_x = w_px // 2 - 360
    tower_w = 120
    top_y = h_px // 2 - 380
    arm_y = draw_tower(canvas, base_x_px=base_x, top_y_px=top_y, width_px=tower_w)
    anchors = [(base_x - 2 * tower_w, arm_y), (base_x + 2 * tower_w, arm_y)]
    draw_wires(canvas, anchors, sag_px=60)
    canvas.flags.writeable = False  # cached and shared: views copy what they show
    return canvas


def insulator(discs: int = 3, disc_w_px: int = 26, pitch_px: int = 8) -> Sprite:
    """A suspension insulator string: a rod, ``discs`` glazed discs, a clamp at the bottom."""
    s = SUPERSAMPLE
    w_px = disc_w_px + 4
    h_px = discs * pitch_px + 14
    big_w, big_h = w_px * s, h_px * s
    colour = np.zeros((big_h, big_w, 3), np.uint8)
    alpha = np.zeros((big_h, big_w), np.uint8)
    cx = big_w // 2
    rod = (60, 60, 60)
    for img, c in ((colour, rod), (alpha, 255)):
        cv2.rectangle(img, (cx - 2 * s, 0), (cx + 2 * s, big_h - 1), c, -1)
    glaze_dark = (35, 55, 95)
    glaze_light = (90, 120, 170)
    for i in range(discs):
        cy = (6 + i * pitch_px) * s + s * pitch_px // 2
        axes = (disc_w_px * s // 2, pitch_px * s * 2 // 5)
        for img, c in ((colour, glaze_dark), (alpha, 255)):
            cv2.ellipse(img, (cx, cy), axes, 0, 0, 360, c, -1)
        hi_axes = (axes[0] * 2 // 3, max(1, axes[1] // 3))
        cv2.ellipse(
            colour, (cx - axes[0] // 5, cy - axes[1] // 3), hi_axes, 0, 0, 360, glaze_light, -1
        )
    clamp_y = big_h - 5 * s
    for img, c in ((colour, (25, 25, 25)), (alpha, 255)):
        cv2.rectangle(img, (cx - 5 * s, clamp_y), (cx + 5 * s, big_h - 1), c, -1)
    a = cv2.resize(alpha, (w_px, h_px), interpolation=cv2.INTER_AREA).astype(np.float32) / 255.0
    premult = colour.astype(np.float32) * (alpha.astype(np.float32) / 255.0)[:, :, None]
    col = cv2.resize(premult, (w_px, h_px), interpolation=cv2.INTER_AREA)
    return Sprite(col.astype(np.float32), a)
