"""Batched action selection: greedy with random ties, ε-greedy, softmax sampling.

Values come as (A, B) arrays — one column of action values per run — because numpy
reduces across contiguous rows far faster than along short ones. Uniform deviates in
[0, 1) come from each run's own generator, so a run's choices never depend on the other
runs of its batch. The caller restricts the goal state S4 to its single action
(``ActionSet.restrict``).
"""

from __future__ import annotations

import math

import numpy as np
import numpy.typing as npt

FloatArray = npt.NDArray[np.float64]
IntArray = npt.NDArray[np.int64]
BoolArray = npt.NDArray[np.bool_]


def kth_true(mask: BoolArray, k: IntArray) -> IntArray:
    """Row index of the k-th (0-based) True in each column of ``mask`` (A, B)."""
    return np.asarray(np.argmax(mask.cumsum(axis=0) > k, axis=0), dtype=np.int64)


def uniform_action(n_actions: int, u: FloatArray) -> IntArray:
    """An action index in [0, n_actions), uniformly, chosen by ``u`` ∈ [0, 1) (u·n < n)."""
    return (u * n_actions).astype(np.int64)


def greedy(values: FloatArray, u: FloatArray) -> IntArray:
    """argmax of each column of ``values`` (A, B); ties broken uniformly at random by ``u``."""
    ties = values == values.max(axis=0)
    chosen = np.asarray(ties.argmax(axis=0), dtype=np.int64)
    if np.count_nonzero(ties) == ties.shape[1]:  # one maximum per column: no ties anywhere
        return chosen
    n_ties = ties.sum(axis=0)
    several = np.flatnonzero(n_ties > 1)
    k = (u[several] * n_ties[several]).astype(np.int64)  # u < 1, so k < n_ties
    chosen[several] = kth_true(ties[:, several], k)
    return chosen


def epsilon_greedy(
    values: FloatArray, epsilon: float, u_explore: FloatArray, u_pick: FloatArray
) -> IntArray:
    """With probability ε a uniformly random action, else greedy (random ties)."""
    explore = u_explore < epsilon
    return np.where(explore, uniform_action(values.shape[0], u_pick), greedy(values, u_pick))


def softmax_probabilities(preferences: FloatArray) -> FloatArray:
    """π(s, ·) = softmax of each column of preferences (A, B)."""
    weights = np.exp(preferences - preferences.max(axis=0))
    return np.asarray(weights / weights.sum(axis=0), dtype=np.float64)


def softmax_sample(preferences: FloatArray, u: FloatArray) -> IntArray:
    """An action per column drawn from softmax(preferences) by inverting the cumulative sum."""
    cumulative = np.exp(preferences - preferences.max(axis=0)).cumsum(axis=0)
    return np.asarray(np.argmax(cumulative > u * cumulative[-1], axis=0), dtype=np.int64)


# ---------------------------------------------------------------------- one run (B = 1)
# The same choices on a plain list of one state's action values, in Python floats: at B = 1
# numpy's per-call overhead is most of a step's cost. Each mirrors its batched namesake
# above operation for operation (same comparisons, same truncations, same summation order),
# so a run's choices are the batched code's (tests/learning/test_scalar_step.py).


def greedy_one(values: list[float], u: float) -> int:
    """``greedy`` for one run: the first maximum, or the ⌊u·n⌋-th of n tied maxima."""
    best = max(values)
    ties = [i for i, v in enumerate(values) if v == best]
    if len(ties) == 1:
        return ties[0]
    return ties[int(u * len(ties))]


def epsilon_greedy_one(values: list[float], epsilon: float, u_explore: float, u_pick: float) -> int:
    """``epsilon_greedy`` for one run."""
    if u_explore < epsilon:
        return int(u_pick * len(values))
    return greedy_one(values, u_pick)


def softmax_sample_one(preferences: list[float], u: float) -> int:
    """``softmax_sample`` for one run: exp(p − max p), summed in order, inverted at u·total."""
    top = max(preferences)
    cumulative = []
    total = 0.0
    for p in preferences:
        total += math.exp(p - top)
        cumulative.append(total)
    threshold = u * total
    for i, c in enumerate(cumulative):
        if c > threshold:
            return i
    return 0  # argmax of an all-False mask
