"""State encoding, action sets and reward of SPEC §2, checked by hand."""

from __future__ import annotations

import numpy as np
import pytest

from alice.learning.grid import STATE_DIRECTION, ActionSet, Grid, max_distance_px, reward
from alice.learning.params import LearningParams


def test_deadband_states_number_bottom_left_to_top_right() -> None:
    grid = Grid.from_params(LearningParams(deadband_px=2.0))
    offsets = np.array(
        [[-5, -5], [0, -5], [5, -5], [-5, 0], [0, 0], [5, 0], [-5, 5], [0, 5], [5, 5]], float
    )
    assert grid.encode(offsets).tolist() == list(range(9))


def test_deadband_edges_belong_to_the_centre() -> None:
    grid = Grid.from_params(LearningParams(deadband_px=2.0))
    offsets = np.array([[2.0, -2.0], [2.01, 0.0], [0.0, -2.01], [-2.0, 2.0]])
    assert grid.encode(offsets).tolist() == [4, 5, 1, 4]


def test_zero_deadband_only_the_exact_centre_is_the_goal() -> None:
    grid = Grid.from_params(LearningParams(deadband_px=0.0))
    assert grid.encode(np.array([[0.0, 0.0], [0.1, 0.0], [0.0, -0.1]])).tolist() == [4, 5, 1]


def test_thirds_grid_uses_a_sixth_of_the_image_each_side() -> None:
    grid = Grid.from_params(LearningParams(grid="thirds"))  # 160×120: ±26.67 × ±20
    offsets = np.array([[26.0, 19.0], [27.0, 0.0], [0.0, -21.0], [-30.0, 25.0]])
    assert grid.encode(offsets).tolist() == [4, 5, 1, 6]


def test_directions_point_toward_the_target() -> None:
    assert STATE_DIRECTION[0].tolist() == [-1, -1]  # bottom-left
    assert STATE_DIRECTION[4].tolist() == [0, 0]
    assert STATE_DIRECTION[5].tolist() == [1, 0]
    assert STATE_DIRECTION[7].tolist() == [0, 1]


def test_action_sets_and_moves() -> None:
    actions = ActionSet(11, include_zero=False)
    assert actions.steps.tolist() == list(range(1, 12))
    valid = actions.valid
    assert valid[4].tolist() == [True] + [False] * 10
    assert valid[0].all()
    states = np.array([8, 1, 4, 3])
    chosen = np.array([10, 0, 0, 4])
    assert actions.moves(states, chosen).tolist() == [[11, 11], [0, -1], [0, 0], [-5, 0]]
    assert actions.step_counts(states, chosen).tolist() == [11, 1, 0, 5]
    assert actions.restrict(np.array([4, 2]), np.array([6, 6])).tolist() == [0, 6]


def test_include_zero_adds_a_hold_to_every_state() -> None:
    actions = ActionSet(11, include_zero=True)
    assert actions.n_actions == 12
    assert actions.steps.tolist() == list(range(12))
    assert actions.moves(np.array([2]), np.array([0])).tolist() == [[0, 0]]


def test_reward_is_one_minus_normalised_distance_clipped() -> None:
    assert max_distance_px(160, 120) == pytest.approx(100.0)
    r = reward(np.array([[0.0, 0.0], [30.0, 40.0], [80.0, 60.0], [200.0, 0.0]]), 100.0)
    assert r.tolist() == pytest.approx([1.0, 0.5, 0.0, 0.0])
