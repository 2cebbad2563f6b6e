"""Per-run random streams for batched code: one numpy Generator per run, drawn in chunks.

A run's deviates come only from its own generator, so its numbers do not depend on which
other runs share the batch. Drawing a chunk of steps per generator keeps the per-step cost
to one array slice however large the batch is.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import numpy.typing as npt

FloatArray = npt.NDArray[np.float64]
Seed = int | np.random.SeedSequence


def generator(seed: Seed) -> np.random.Generator:
    """The PCG64 generator of one seed (an int or a SeedSequence)."""
    return np.random.Generator(np.random.PCG64(seed))


class UniformStreams:
    """Uniform deviates in [0, 1), ``width`` per step for each of B runs."""

    def __init__(self, seeds: Sequence[Seed], width: int, chunk_steps: int = 1024) -> None:
        if not seeds:
            raise ValueError("UniformStreams needs at least one seed")
        self._generators = [generator(s) for s in seeds]
        self._width = width
        self._chunk = chunk_steps
        self._buffer: FloatArray = np.empty((len(seeds), 0, width))
        self._rows: list[tuple[float, ...]] | None = None  # run 0's buffer as Python floats
        self._next = 0

    @property
    def batch(self) -> int:
        return len(self._generators)

    def next(self) -> FloatArray:
        """The next step's deviates, shape (B, width)."""
        if self._next >= self._buffer.shape[1]:
            self._refill()
        out = self._buffer[:, self._next]
        self._next += 1
        return out

    def next_one(self) -> tuple[float, ...]:
        """The next step's deviates of a batch of one, as Python floats: the same numbers
        ``next`` gives (the two share one position in the stream)."""
        if self._next >= self._buffer.shape[1]:
            self._refill()
        if self._rows is None:
            self._rows = [tuple(row) for row in self._buffer[0].tolist()]
        out = self._rows[self._next]
        self._next += 1
        return out

    def _refill(self) -> None:
        self._buffer = np.stack([g.random((self._chunk, self._width)) for g in self._generators])
        self._rows = None
        self._next = 0
