"""Each TD update rule against numbers worked out by hand for a few steps."""

from __future__ import annotations

import numpy as np
import pytest

from alice.learning.td_rules import (
    TableIndex,
    Transition,
    actor_critic_update,
    natural_view,
    q_learning_update,
    sarsa_update,
    state_values,
    zero_table,
)

A_ = 11


def _t(s: int, a: int, r: float, s2: int) -> Transition:
    return Transition(np.array([s]), np.array([a]), np.array([r]), np.array([s2]))


def test_q_learning_three_steps_by_hand() -> None:
    ix = TableIndex(1, A_)
    q = zero_table(ix)
    alpha = np.array([0.1])
    q_learning_update(q, ix, _t(0, 2, 0.5, 1), alpha=alpha, gamma=0.1)
    # Q(0,2) = 0 + 0.1·(0.5 + 0.1·0 − 0) = 0.05
    assert natural_view(q, ix)[0, 0, 2] == pytest.approx(0.05)
    q_learning_update(q, ix, _t(1, 0, 1.0, 0), alpha=alpha, gamma=0.1)
    # Q(1,0) = 0.1·(1 + 0.1·max Q(0,·) = 0.1·0.05) = 0.1·1.005 = 0.1005
    assert natural_view(q, ix)[0, 1, 0] == pytest.approx(0.1005)
    q_learning_update(q, ix, _t(0, 2, 0.5, 1), alpha=alpha, gamma=0.1)
    # Q(0,2) = 0.05 + 0.1·(0.5 + 0.1·0.1005 − 0.05) = 0.05 + 0.1·0.46005 = 0.096005
    assert natural_view(q, ix)[0, 0, 2] == pytest.approx(0.096005)
    # nothing else moved
    assert np.count_nonzero(q) == 2


def test_sarsa_uses_the_chosen_next_action_not_the_max() -> None:
    ix = TableIndex(1, A_)
    q = zero_table(ix)
    view = natural_view(q, ix)
    view[0, 1, 0] = 1.0  # the best action in state 1
    view[0, 1, 5] = 0.2
    alpha = np.array([0.5])
    sarsa_update(q, ix, _t(0, 3, 0.4, 1), np.array([5]), alpha=alpha, gamma=0.5)
    # Q(0,3) = 0 + 0.5·(0.4 + 0.5·Q(1,5)=0.1 − 0) = 0.25   (Q-learning would use 1.0 → 0.45)
    assert view[0, 0, 3] == pytest.approx(0.25)
    sarsa_update(q, ix, _t(0, 3, 0.0, 1), np.array([0]), alpha=alpha, gamma=0.5)
    # Q(0,3) = 0.25 + 0.5·(0 + 0.5·1.0 − 0.25) = 0.375
    assert view[0, 0, 3] == pytest.approx(0.375)


def test_actor_critic_two_steps_by_hand() -> None:
    ix = TableIndex(1, A_)
    v = zero_table(ix, with_actions=False)
    p = zero_table(ix)
    a, b = np.array([0.1]), np.array([0.2])
    d1 = actor_critic_update(v, p, ix, _t(2, 4, 0.8, 5), alpha=a, beta=b, gamma=0.1)
    # δ = 0.8 + 0.1·0 − 0 = 0.8; V(2) = 0.08; p(2,4) = 0.2·0.8 = 0.16
    assert d1[0] == pytest.approx(0.8)
    assert v[2] == pytest.approx(0.08)
    assert natural_view(p, ix)[0, 2, 4] == pytest.approx(0.16)
    d2 = actor_critic_update(v, p, ix, _t(5, 1, 0.3, 2), alpha=a, beta=b, gamma=0.1)
    # δ = 0.3 + 0.1·V(2)=0.008 − V(5)=0 = 0.308; V(5) = 0.0308; p(5,1) = 0.0616
    assert d2[0] == pytest.approx(0.308)
    assert v[5] == pytest.approx(0.0308)
    assert natural_view(p, ix)[0, 5, 1] == pytest.approx(0.0616)


def test_updates_touch_only_their_own_run_and_use_per_run_step_sizes() -> None:
    ix = TableIndex(3, A_)
    q = zero_table(ix)
    t = Transition(
        np.array([0, 0, 7]), np.array([1, 1, 2]), np.array([1.0, 1.0, 0.5]), np.array([3, 3, 8])
    )
    q_learning_update(q, ix, t, alpha=np.array([0.1, 0.05, 0.2]), gamma=0.1)
    view = natural_view(q, ix)
    assert view[0, 0, 1] == pytest.approx(0.1)
    assert view[1, 0, 1] == pytest.approx(0.05)  # α_eff = (1 − 0.5)·0.1
    assert view[2, 7, 2] == pytest.approx(0.1)
    assert np.count_nonzero(q) == 3


def test_goal_state_value_is_its_single_hold_action() -> None:
    ix = TableIndex(2, A_)
    q = zero_table(ix)
    view = natural_view(q, ix)
    view[:, 4, 0] = 0.3
    view[:, 4, 7] = 9.0  # a value where no action exists must be ignored
    view[:, 0, :] = np.linspace(0, 1, A_)
    s = np.array([4, 0])
    assert state_values(q, ix, s).tolist() == pytest.approx([0.3, 1.0])
    assert state_values(q, ix, s, "mean").tolist() == pytest.approx([0.3, 0.5])
