"""Q-learning and sarsa converge to the action values of a tiny known MDP; actor-critic
learns to prefer the better action. Expected values come from value iteration here."""

from __future__ import annotations

import numpy as np
import pytest

from alice.learning.controllers import N_UNIFORMS, ActorCritic, QLearning, Sarsa
from alice.learning.grid import ActionSet
from alice.learning.params import LearningParams
from alice.learning.selection import softmax_probabilities
from alice.learning.td_rules import Transition

ACTIONS = ActionSet(3, False)  # three actions per state keeps convergence quick
# Two states, S0 and S2. In S0 action a pays R0[a] and leads to S2; in S2 it pays R2[a] and
# leads back to S0.
R0 = np.array([0.1, 0.9, 0.4])
R2 = np.array([0.7, 0.2, 0.5])
NEXT = {0: 2, 2: 0}
GAMMA = 0.5


def _reward(s: int, a: int) -> float:
    return float(R0[a] if s == 0 else R2[a])


def _value_iteration(epsilon: float | None) -> dict[int, np.ndarray]:
    """Q* (epsilon None) or Q of the ε-greedy policy (sarsa's fixed point)."""
    q = {0: np.zeros(3), 2: np.zeros(3)}
    for _ in range(500):
        new = {}
        for s in (0, 2):
            nq = q[NEXT[s]]
            greedy_part = nq.max()
            v_next = (
                greedy_part
                if epsilon is None
                else (1 - epsilon) * greedy_part + epsilon * nq.mean()
            )
            new[s] = (R0 if s == 0 else R2) + GAMMA * v_next
        q = new
    return q


def _run(controller: QLearning | Sarsa | ActorCritic, steps: int, seed: int) -> None:
    rng = np.random.default_rng(seed)
    s = np.array([0])
    a = controller.act(s, rng.random((1, N_UNIFORMS)))
    alpha = np.array([controller.params.alpha])
    beta = np.array([controller.params.beta])
    for _ in range(steps):
        r = np.array([_reward(int(s[0]), int(a[0]))])
        s2 = np.array([NEXT[int(s[0])]])
        a = controller.step(Transition(s, a, r, s2), rng.random((1, N_UNIFORMS)), alpha, beta)
        s = s2


def test_q_learning_converges_to_q_star() -> None:
    params = LearningParams(alpha=0.1, gamma=GAMMA, epsilon=0.3, max_move_steps=3)
    ql = QLearning(1, params, ACTIONS)
    _run(ql, 10_000, seed=1)
    expected = _value_iteration(None)
    for s in (0, 2):
        assert ql.tables["q"][0, s] == pytest.approx(expected[s], abs=1e-6)


def test_sarsa_converges_to_the_values_of_its_epsilon_greedy_policy() -> None:
    params = LearningParams(alpha=0.02, gamma=GAMMA, epsilon=0.3, max_move_steps=3)
    sarsa = Sarsa(1, params, ACTIONS)
    _run(sarsa, 40_000, seed=2)
    expected = _value_iteration(0.3)
    q_star = _value_iteration(None)
    for s in (0, 2):
        assert sarsa.tables["q"][0, s] == pytest.approx(expected[s], abs=0.02)
    # and it is not Q*: on-policy values are lower because of the exploring policy
    assert sarsa.tables["q"][0, 0].max() < q_star[0].max() - 0.02


def test_actor_critic_comes_to_prefer_the_better_action() -> None:
    params = LearningParams(alpha=0.1, beta=0.1, gamma=GAMMA, max_move_steps=3)
    ac = ActorCritic(1, params, ACTIONS)
    _run(ac, 5_000, seed=3)
    prefs = ac.tables["p"][0]
    pi0 = softmax_probabilities(prefs[0][:, None])[:, 0]
    pi2 = softmax_probabilities(prefs[2][:, None])[:, 0]
    assert int(np.argmax(pi0)) == 1 and pi0[1] > 0.6  # R0 best at action 1
    assert int(np.argmax(pi2)) == 0 and pi2[0] > 0.6  # R2 best at action 0
