"""The temporal-difference update rules of SPEC §3, batched and in place.

Tables are stored action-major: ``q`` and ``p`` are (A, B·9) arrays whose column
``run·9 + state`` holds one state's action values, ``v`` is a (B·9,) array. Gathering one
column per run and reducing over actions is then a fast contiguous-row operation; the
learner shows the same memory as (B, 9, A) views (``natural_view``). A ``Transition`` holds
(B,) arrays s, a, r, s'; the step sizes are (B,) float arrays (the RF variants pass
α_eff = (1 − ν̄)·α per run).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import numpy.typing as npt

from alice.learning.grid import GOAL_STATE, N_STATES

FloatArray = npt.NDArray[np.float64]
IntArray = npt.NDArray[np.int64]


@dataclass(frozen=True)
class TableIndex:
    """Flat indices into action-major tables for one state (and action) per run."""

    batch: int
    n_actions: int
    _base: IntArray = field(init=False, repr=False)

    def __post_init__(self) -> None:
        object.__setattr__(self, "_base", np.arange(self.batch, dtype=np.int64) * N_STATES)

    @property
    def n_columns(self) -> int:
        return self.batch * N_STATES

    def columns(self, s: IntArray) -> IntArray:
        """Column of (run, s) in an (A, B·9) table, or index into a (B·9,) table."""
        return self._base + s

    def cells(self, s: IntArray, a: IntArray) -> IntArray:
        """Index of (run, s, a) in an (A, B·9) table viewed flat."""
        return a * self.n_columns + self._base + s


def zero_table(ix: TableIndex, with_actions: bool = True) -> FloatArray:
    """A zeroed (A, B·9) action table, or a (B·9,) state table."""
    return np.zeros((ix.n_actions, ix.n_columns) if with_actions else ix.n_columns)


def natural_view(table: FloatArray, ix: TableIndex) -> FloatArray:
    """The same memory seen as (B, 9, A) (action tables) or (B, 9) (state tables)."""
    if table.ndim == 1:
        return table.reshape(ix.batch, N_STATES)
    return np.moveaxis(table.reshape(ix.n_actions, ix.batch, N_STATES), 0, -1)


def action_columns(table: FloatArray, ix: TableIndex, s: IntArray) -> FloatArray:
    """table[:, run·9 + s[run]] for every run: the actions of each run's state, (A, B)."""
    return table.take(ix.columns(s), axis=1)


def state_values(table: FloatArray, ix: TableIndex, s: IntArray, mode: str = "max") -> FloatArray:
    """max_a (or mean_a) Q(s, a) over the actions that exist in s; A(S4) = {hold}."""
    values = action_columns(table, ix, s)
    over_actions = values.mean(axis=0) if mode == "mean" else values.max(axis=0)
    return np.where(s == GOAL_STATE, values[0], over_actions)


@dataclass(frozen=True, slots=True)
class Transition:
    """One step of B runs: in state ``s`` action ``a`` earned reward ``r`` and led to ``s2``."""

    s: IntArray
    a: IntArray
    r: FloatArray
    s2: IntArray


def q_learning_update(
    q: FloatArray, ix: TableIndex, t: Transition, *, alpha: FloatArray, gamma: float
) -> None:
    """Q(s,a) += α·[r + γ·max_a' Q(s',a') − Q(s,a)]   (eq. 4, Algorithm 2)."""
    flat = q.reshape(-1)
    cell = ix.cells(t.s, t.a)
    target = t.r + gamma * state_values(q, ix, t.s2)
    flat[cell] += alpha * (target - flat[cell])


def sarsa_update(
    q: FloatArray,
    ix: TableIndex,
    t: Transition,
    a2: IntArray,
    *,
    alpha: FloatArray,
    gamma: float,
) -> None:
    """Q(s,a) += α·[r + γ·Q(s',a') − Q(s,a)] with a' already chosen   (eq. 5, Algorithm 3)."""
    flat = q.reshape(-1)
    cell = ix.cells(t.s, t.a)
    target = t.r + gamma * flat[ix.cells(t.s2, a2)]
    flat[cell] += alpha * (target - flat[cell])


def actor_critic_update(
    v: FloatArray,
    p: FloatArray,
    ix: TableIndex,
    t: Transition,
    *,
    alpha: FloatArray,
    beta: FloatArray,
    gamma: float,
) -> FloatArray:
    """δ = r + γV(s') − V(s); V(s) += α·δ; p(s,a) += β·δ   (Algorithm 1). Returns δ."""
    here = ix.columns(t.s)
    delta = t.r + gamma * v[ix.columns(t.s2)] - v[here]
    v[here] += alpha * delta
    p.reshape(-1)[ix.cells(t.s, t.a)] += beta * delta
    return np.asarray(delta)
