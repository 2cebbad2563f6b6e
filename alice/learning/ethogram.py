"""The ethogram: a behaviour table of (t, state, action, reward) rows, one per sampled step.

SPEC §4: during an episode the learner records a sample of its transitions; at the episode
end the rows go to the rough-coverage computation and the table is cleared. The experiment
engine runs B independent runs in lock-step, so ``BatchEthogram`` keeps B tables in one
preallocated array and records a whole batch per call without a Python loop over runs. The
service uses B = 1.

Which steps are kept is a sampling policy: ``EveryK`` (default, every 5th step of the
episode), ``Bernoulli`` (each step with probability p, drawn from a numpy ``Generator`` so it
is deterministic under a seed) or ``FirstN`` (the first N steps of the episode).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from enum import IntEnum
from typing import Protocol

import numpy as np
import numpy.typing as npt

from alice.errors import ConfigError

IntArray = npt.NDArray[np.int64]
BoolArray = npt.NDArray[np.bool_]
FloatArray = npt.NDArray[np.float64]


class Column(IntEnum):
    """Column indices of an ethogram row."""

    T = 0
    STATE = 1
    ACTION = 2
    REWARD = 3


N_COLUMNS = len(Column)


class SamplingPolicy(Protocol):
    """Decides, for every run of a batch at once, whether this step is recorded."""

    def select(self, step_index: IntArray, counts: IntArray, rng: np.random.Generator) -> BoolArray:
        """Boolean mask (B,) of the runs whose current step is to be recorded."""
        ...

    def capacity_for(self, max_steps: int) -> int:
        """Rows a table needs so that an episode of ``max_steps`` steps never overflows."""
        ...


@dataclass(frozen=True, slots=True)
class EveryK:
    """Record the steps whose episode step index is a multiple of ``k`` (0, k, 2k, ...)."""

    k: int = 5

    def __post_init__(self) -> None:
        if self.k < 1:
            raise ConfigError(f"ethogram every-k sampling: k must be >= 1 (got {self.k})")

    def select(self, step_index: IntArray, counts: IntArray, rng: np.random.Generator) -> BoolArray:
        return np.asarray(step_index % self.k == 0, dtype=np.bool_)

    def capacity_for(self, max_steps: int) -> int:
        return max(1, math.ceil(max_steps / self.k))


@dataclass(frozen=True, slots=True)
class Bernoulli:
    """Record each step independently with probability ``p``."""

    p: float = 0.2

    def __post_init__(self) -> None:
        if not 0.0 <= self.p <= 1.0:
            raise ConfigError(f"ethogram Bernoulli sampling: p must be in [0, 1] (got {self.p})")

    def select(self, step_index: IntArray, counts: IntArray, rng: np.random.Generator) -> BoolArray:
        return np.asarray(rng.random(counts.shape[0]) < self.p, dtype=np.bool_)

    def capacity_for(self, max_steps: int) -> int:
        return max(1, max_steps)


@dataclass(frozen=True, slots=True)
class FirstN:
    """Record the first ``n`` steps of each episode, then nothing until the table is cleared."""

    n: int = 1000

    def __post_init__(self) -> None:
        if self.n < 1:
            raise ConfigError(f"ethogram first-N sampling: n must be >= 1 (got {self.n})")

    def select(self, step_index: IntArray, counts: IntArray, rng: np.random.Generator) -> BoolArray:
        return counts < self.n

    def capacity_for(self, max_steps: int) -> int:
        return max(1, min(self.n, max_steps))


class BatchEthogram:
    """B independent ethograms in one preallocated ``(B, capacity, 4)`` float64 array.

    Rows beyond ``capacity`` are not stored; they are counted in ``overflow`` so a caller
    can see that the table was too small (size it with ``policy.capacity_for(T_max)``).
    """

    def __init__(
        self,
        batch: int,
        capacity: int,
        policy: SamplingPolicy | None = None,
        rng: np.random.Generator | None = None,
    ) -> None:
        if batch < 1:
            raise ConfigError(f"ethogram batch must be >= 1 (got {batch})")
        if capacity < 1:
            raise ConfigError(f"ethogram capacity must be >= 1 row (got {capacity})")
        self.batch = batch
        self.capacity = capacity
        self.policy: SamplingPolicy = policy if policy is not None else EveryK()
        self._rng = rng if rng is not None else np.random.default_rng(0)
        self._rows: FloatArray = np.zeros((batch, capacity, N_COLUMNS), dtype=np.float64)
        self._counts: IntArray = np.zeros(batch, dtype=np.int64)
        self._overflow: IntArray = np.zeros(batch, dtype=np.int64)
        self._flat = self._rows.reshape(batch * capacity, N_COLUMNS)  # a view, row-major
        self._step_rows: FloatArray = np.zeros((batch, N_COLUMNS), dtype=np.float64)

    def record(
        self,
        step_index: int | npt.ArrayLike,
        states: npt.ArrayLike,
        actions: npt.ArrayLike,
        rewards: npt.ArrayLike,
        active_mask: npt.ArrayLike | None = None,
    ) -> None:
        """Offer one step of every run; the policy picks which runs store a row.

        ``step_index`` is the step within the current episode (a scalar shared by all runs
        or one per run); it becomes the row's ``t``. ``states``, ``actions`` and ``rewards``
        have shape (B,) (a scalar is shared by all runs). Runs where ``active_mask`` is
        False record nothing.
        """
        steps = np.asarray(step_index, dtype=np.int64)
        if steps.ndim == 0:
            steps = np.full(self.batch, steps, dtype=np.int64)
        selected = self.policy.select(steps, self._counts, self._rng)
        if active_mask is not None:
            selected &= np.asarray(active_mask, dtype=np.bool_)
        if not selected.any():
            return
        full = self._counts >= self.capacity
        if full.any():
            self._overflow += selected & full
            selected &= ~full
        chosen = np.flatnonzero(selected)
        if chosen.size == 0:
            return
        step_rows = self._step_rows
        step_rows[:, Column.T] = steps
        step_rows[:, Column.STATE] = states
        step_rows[:, Column.ACTION] = actions
        step_rows[:, Column.REWARD] = rewards
        self._flat[chosen * self.capacity + self._counts[chosen]] = step_rows[chosen]
        self._counts[chosen] += 1

    def record_one(self, step_index: int, state: int, action: int, reward: float) -> None:
        """``record`` for a batch of one (all runs active), without numpy's per-call cost
        for the every-k and first-N policies; other policies go through ``record``."""
        policy = self.policy
        if self.batch != 1 or not isinstance(policy, EveryK | FirstN):
            self.record(step_index, state, action, reward)
            return
        count = int(self._counts[0])
        if isinstance(policy, EveryK) and step_index % policy.k:
            return
        if isinstance(policy, FirstN) and count >= policy.n:
            return
        if count >= self.capacity:
            self._overflow[0] += 1
            return
        self._rows[0, count] = (step_index, state, action, reward)
        self._counts[0] = count + 1

    def rows(self, i: int) -> FloatArray:
        """A copy of run ``i``'s rows, shape (n, 4): columns t, state, action, reward."""
        return self._rows[i, : self._counts[i]].copy()

    def clear(self, i: int | IntArray | BoolArray) -> None:
        """Empty the tables of run ``i`` (an index, an index array or a boolean mask)."""
        self._counts[i] = 0
        self._overflow[i] = 0

    @property
    def counts(self) -> IntArray:
        """Rows held by each run, shape (B,) (a copy)."""
        return self._counts.copy()

    @property
    def overflow(self) -> IntArray:
        """Selected steps that found the table full since the last clear, shape (B,)."""
        return self._overflow.copy()
