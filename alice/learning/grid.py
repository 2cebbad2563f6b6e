"""The 3×3 grid state encoding, the action sets and the reward (SPEC §2), batched.

States are numbered bottom-left to top-right: row 0 = S0 S1 S2 (bottom), row 1 = S3 S4 S5,
row 2 = S6 S7 S8 (top); S4 is the goal. Offsets are target − image centre, x right, y up.
An action is an index into the action dimension of the tables; ``ActionSet`` maps it to a
number of servo steps and, with the state, to a move (pan_steps, tilt_steps) toward the
target. All functions take arrays with a leading batch dimension B.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
import numpy.typing as npt

from alice.learning.params import LearningParams

FloatArray = npt.NDArray[np.float64]
IntArray = npt.NDArray[np.int64]
BoolArray = npt.NDArray[np.bool_]

N_STATES = 9
GOAL_STATE = 4

# (dx, dy) toward the target for each state: column − 1, row − 1 (x right, y up).
STATE_DIRECTION: IntArray = np.array(
    [(col - 1, row - 1) for row in range(3) for col in range(3)], dtype=np.int64
)


_COLUMN_ROW_WEIGHTS = np.array([1, 3], dtype=np.int64)


@dataclass(frozen=True)
class Grid:
    """Half-sizes of the centre cell S4 along x and y, in processed-image pixels."""

    half_x_px: float
    half_y_px: float
    half_px: FloatArray = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        object.__setattr__(self, "half_px", np.array([self.half_x_px, self.half_y_px]))

    @classmethod
    def from_params(cls, params: LearningParams) -> Grid:
        if params.grid == "thirds":
            return cls(params.image_width_px / 6.0, params.image_height_px / 6.0)
        return cls(params.deadband_px, params.deadband_px)

    def encode(self, offset_px: FloatArray) -> IntArray:
        """States (B,) of offsets (B, 2): each axis is below, inside or beyond the centre cell.

        Per axis, (e > h) + (e ≥ −h) is 0 below, 1 inside, 2 beyond; state = col + 3·row.
        """
        half = self.half_px
        cell = (offset_px > half).astype(np.int64) + (offset_px >= -half)
        return np.asarray(cell @ _COLUMN_ROW_WEIGHTS)

    def encode_one(self, ex: float, ey: float) -> int:
        """``encode`` for one offset, in Python numbers (the service's B = 1 step)."""
        hx, hy = self.half_x_px, self.half_y_px
        return (ex > hx) + (ex >= -hx) + 3 * ((ey > hy) + (ey >= -hy))


@dataclass(frozen=True)
class ActionSet:
    """A(s) = {1..N} servo steps along the state's direction (or {0..N}); A(S4) = {hold}."""

    max_move_steps: int
    include_zero: bool
    steps: IntArray = field(init=False, repr=False, compare=False)

    step_table: IntArray = field(init=False, repr=False, compare=False)
    move_table: IntArray = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        first = 0 if self.include_zero else 1
        steps = np.arange(first, self.max_move_steps + 1, dtype=np.int64)
        table = np.tile(steps, (N_STATES, 1))
        table[GOAL_STATE] = 0
        object.__setattr__(self, "steps", steps)  # servo steps of each action index
        object.__setattr__(self, "step_table", table)  # (9, A): steps of (state, action)
        object.__setattr__(self, "move_table", STATE_DIRECTION[:, None, :] * table[:, :, None])

    @classmethod
    def from_params(cls, params: LearningParams) -> ActionSet:
        return cls(params.max_move_steps, params.include_zero)

    @property
    def n_actions(self) -> int:
        return int(self.steps.shape[0])

    @property
    def valid(self) -> BoolArray:
        """Which action indices exist in each state, shape (9, n_actions); S4 has only 0."""
        mask = np.ones((N_STATES, self.n_actions), dtype=np.bool_)
        mask[GOAL_STATE, 1:] = False
        return mask

    def restrict(self, states: IntArray, actions: IntArray) -> IntArray:
        """Force the goal state's only action (hold, index 0); other states keep theirs."""
        return np.where(states == GOAL_STATE, 0, actions)

    def step_counts(self, states: IntArray, actions: IntArray) -> IntArray:
        """Servo steps taken by each (state, action): 0 for hold in S4."""
        return np.asarray(self.step_table[states, actions])

    def moves(self, states: IntArray, actions: IntArray) -> IntArray:
        """(pan_steps, tilt_steps) per run, shape (B, 2), x right / y up."""
        return np.asarray(self.move_table[states, actions])

    def step_count_one(self, state: int, action: int) -> int:
        """``step_counts`` for one (state, action): the action's steps, 0 in S4."""
        if state == GOAL_STATE:
            return 0
        return action + (0 if self.include_zero else 1)

    def move_one(self, state: int, steps: int) -> tuple[int, int]:
        """``moves`` for one state and its action's step count: steps along its direction."""
        return ((state % 3 - 1) * steps, (state // 3 - 1) * steps)


def max_distance_px(width_px: int, height_px: int) -> float:
    """Centre-to-corner distance of the processed image (100 px for 160×120)."""
    return math.hypot(width_px / 2.0, height_px / 2.0)


def reward(offset_px: FloatArray, max_distance: float) -> FloatArray:
    """r = 1 − distance / maxdistance, clipped to [0, 1], per run (SPEC §2)."""
    distance = np.hypot(offset_px[:, 0], offset_px[:, 1])
    return np.maximum(1.0 - distance / max_distance, 0.0)  # distance ≥ 0, so r ≤ 1


def reward_one(ex: float, ey: float, max_distance: float) -> float:
    """``reward`` for one offset. The distance is numpy's (libm's) hypot, not
    ``math.hypot``, which rounds differently in ~0.6 % of cases."""
    distance = float(np.hypot(ex, ey))
    return max(1.0 - distance / max_distance, 0.0)
