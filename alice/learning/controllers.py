"""The tabular controllers of SPEC §3 behind one small protocol, batched over B runs.

A controller owns its tables (zeroed: uniform initial policy) and three operations:
``act`` picks the first action, ``step`` learns from one transition and returns the next
action in the order its algorithm box prescribes, ``values`` gives V(s) for the episode rule.
RF variants use the same classes; they differ only in the step sizes the caller passes.
Classical tracking has no tables and no actions: it lives in ``alice.learning.learner``.
"""

from __future__ import annotations

from typing import Protocol

import numpy as np
import numpy.typing as npt

from alice.learning.grid import ActionSet
from alice.learning.params import Algorithm, LearningParams
from alice.learning.selection import epsilon_greedy, softmax_sample
from alice.learning.td_rules import (
    TableIndex,
    Transition,
    action_columns,
    actor_critic_update,
    natural_view,
    q_learning_update,
    sarsa_update,
    state_values,
    zero_table,
)

FloatArray = npt.NDArray[np.float64]
IntArray = npt.NDArray[np.int64]

# Columns of the per-step uniform deviates every controller receives, shape (B, N_UNIFORMS).
U_EXPLORE, U_PICK, U_ETHOGRAM = 0, 1, 2
N_UNIFORMS = 3


class Controller(Protocol):
    """A batched tabular controller.

    ``tables`` maps a name to a writable (B, 9, A) or (B, 9) view of the controller's memory.
    """

    params: LearningParams

    @property
    def tables(self) -> dict[str, FloatArray]: ...

    def act(self, states: IntArray, u: FloatArray) -> IntArray:
        """Choose actions (B,) in ``states`` without learning (the first step of a run)."""
        ...

    def step(self, t: Transition, u: FloatArray, alpha: FloatArray, beta: FloatArray) -> IntArray:
        """Learn from t = (s, a, r, s') with step sizes α, β per run; return a' for s'."""
        ...

    def values(self, states: IntArray) -> FloatArray:
        """V(s) per run as the episode rule sees it."""
        ...


class _ActionValueController:
    """Shared parts of Q-learning and sarsa: the Q table, ε-greedy choice, V = max or mean Q."""

    def __init__(self, batch: int, params: LearningParams, actions: ActionSet) -> None:
        self.params = params
        self._actions = actions
        self._ix = TableIndex(batch, actions.n_actions)
        self.q = zero_table(self._ix)

    @property
    def tables(self) -> dict[str, FloatArray]:
        return {"q": natural_view(self.q, self._ix)}

    def act(self, states: IntArray, u: FloatArray) -> IntArray:
        rows = action_columns(self.q, self._ix, states)
        chosen = epsilon_greedy(rows, self.params.epsilon, u[:, U_EXPLORE], u[:, U_PICK])
        return self._actions.restrict(states, chosen)

    def values(self, states: IntArray) -> FloatArray:
        return state_values(self.q, self._ix, states, self.params.v_mode)


class QLearning(_ActionValueController):
    """Algorithm 2: update with max_a' Q(s', a'), then choose a' ε-greedily from the new Q."""

    def step(self, t: Transition, u: FloatArray, alpha: FloatArray, beta: FloatArray) -> IntArray:
        q_learning_update(self.q, self._ix, t, alpha=alpha, gamma=self.params.gamma)
        return self.act(t.s2, u)


class Sarsa(_ActionValueController):
    """Algorithm 3: choose a' ε-greedily in s' first, update with Q(s', a'), execute a'."""

    def step(self, t: Transition, u: FloatArray, alpha: FloatArray, beta: FloatArray) -> IntArray:
        a2 = self.act(t.s2, u)
        sarsa_update(self.q, self._ix, t, a2, alpha=alpha, gamma=self.params.gamma)
        return a2


class ActorCritic:
    """Algorithm 1: critic V, actor preferences p, π = softmax(p) (or ε-greedy on π)."""

    def __init__(self, batch: int, params: LearningParams, actions: ActionSet) -> None:
        self.params = params
        self._actions = actions
        self._ix = TableIndex(batch, actions.n_actions)
        self.v = zero_table(self._ix, with_actions=False)
        self.p = zero_table(self._ix)

    @property
    def tables(self) -> dict[str, FloatArray]:
        return {"v": natural_view(self.v, self._ix), "p": natural_view(self.p, self._ix)}

    def act(self, states: IntArray, u: FloatArray) -> IntArray:
        prefs = action_columns(self.p, self._ix, states)
        if self.params.ac_selection == "epsilon_greedy":
            chosen = epsilon_greedy(prefs, self.params.epsilon, u[:, U_EXPLORE], u[:, U_PICK])
        else:
            chosen = softmax_sample(prefs, u[:, U_PICK])
        return self._actions.restrict(states, chosen)

    def step(self, t: Transition, u: FloatArray, alpha: FloatArray, beta: FloatArray) -> IntArray:
        gamma = self.params.gamma
        actor_critic_update(self.v, self.p, self._ix, t, alpha=alpha, beta=beta, gamma=gamma)
        return self.act(t.s2, u)

    def values(self, states: IntArray) -> FloatArray:
        return np.asarray(self.v[self._ix.columns(states)])


def make_controller(
    algorithm: Algorithm, batch: int, params: LearningParams, actions: ActionSet
) -> Controller | None:
    """The controller of an algorithm (RF variants share their base's), None for classical."""
    base = algorithm.base
    if base is Algorithm.CLASSICAL:
        return None
    if base is Algorithm.ACTOR_CRITIC:
        return ActorCritic(batch, params, actions)
    if base is Algorithm.Q_LEARNING:
        return QLearning(batch, params, actions)
    return Sarsa(batch, params, actions)
