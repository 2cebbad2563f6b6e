"""Fixed-size rings of the newest values, allocated whole when made.

A ``deque(maxlen=n)`` of floats (or of tuples of ints) holds one Python object per value —
a float is 24 bytes beside its 8-byte slot, a 5-tuple of servo pulses ≈ 220 — and grows
until it is full: the daemon's memory rose for minutes after start while its windows of
recent lateness filled (issue 24). These rings keep the values unboxed in one
``array.array`` of the full capacity from the start, so their memory never changes; they
read like the deques they replace (``len``, ``r[-1]``, iteration oldest first).
"""

from __future__ import annotations

from array import array
from collections.abc import Iterator, Sequence
from typing import Any, overload


class FloatRing(Sequence[float]):
    """The newest ``maxlen`` floats, oldest first."""

    __slots__ = ("_count", "_data", "_next")

    def __init__(self, maxlen: int) -> None:
        if maxlen < 1:
            raise ValueError(f"a ring holds at least one value, got maxlen={maxlen}")
        self._data = array("d", bytes(8 * maxlen))
        self._next = 0  # where the next value goes
        self._count = 0

    @property
    def maxlen(self) -> int:
        return len(self._data)

    def append(self, value: float) -> None:
        self._data[self._next] = value
        self._next = (self._next + 1) % len(self._data)
        if self._count < len(self._data):
            self._count += 1

    def __len__(self) -> int:
        return self._count

    @overload
    def __getitem__(self, index: int) -> float: ...
    @overload
    def __getitem__(self, index: slice) -> list[float]: ...
    def __getitem__(self, index: int | slice) -> float | list[float]:
        if isinstance(index, slice):
            return self.values()[index]
        if not -self._count <= index < self._count:
            raise IndexError("ring index out of range")
        oldest = (self._next - self._count) % len(self._data)
        return self._data[(oldest + index % self._count) % len(self._data)]

    def __iter__(self) -> Iterator[float]:
        return iter(self.values())

    def values(self) -> list[float]:
        """The values, oldest first (a copy)."""
        return self.packed().tolist()

    def packed(self) -> array[float]:
        """The values, oldest first, as one ``array('d')`` (a copy; no float objects)."""
        if self._count < len(self._data):
            return self._data[: self._count]
        return self._data[self._next :] + self._data[: self._next]

    def __array__(self, dtype: Any = None, copy: Any = None) -> Any:
        """``np.asarray(ring)``: the values, oldest first, from one buffer copy."""
        import numpy as np  # only a numpy caller gets here, and it has numpy loaded

        return np.frombuffer(self.packed(), dtype=np.float64).astype(dtype or np.float64)


class IntRowRing(Sequence[tuple[int, ...]]):
    """The newest ``maxlen`` rows of ``width`` ints (``typecode`` of :mod:`array`), oldest
    first, each read back as a tuple."""

    __slots__ = ("_count", "_data", "_maxlen", "_next", "_width")

    def __init__(self, maxlen: int, width: int, typecode: str = "i") -> None:
        if maxlen < 1 or width < 1:
            raise ValueError(f"a ring holds at least one row of one value, got {maxlen}×{width}")
        self._data = array(typecode, bytes(array(typecode).itemsize * maxlen * width))
        self._width, self._maxlen = width, maxlen
        self._next = 0
        self._count = 0

    @property
    def maxlen(self) -> int:
        return self._maxlen

    def append(self, row: Sequence[int]) -> None:
        if len(row) != self._width:
            raise ValueError(f"a row of this ring has {self._width} values, got {len(row)}")
        at = self._next * self._width
        self._data[at : at + self._width] = array(self._data.typecode, row)
        self._next = (self._next + 1) % self._maxlen
        if self._count < self._maxlen:
            self._count += 1

    def __len__(self) -> int:
        return self._count

    @overload
    def __getitem__(self, index: int) -> tuple[int, ...]: ...
    @overload
    def __getitem__(self, index: slice) -> list[tuple[int, ...]]: ...
    def __getitem__(self, index: int | slice) -> tuple[int, ...] | list[tuple[int, ...]]:
        if isinstance(index, slice):
            return self.rows()[index]
        if not -self._count <= index < self._count:
            raise IndexError("ring index out of range")
        oldest = (self._next - self._count) % self._maxlen
        at = (oldest + index % self._count) % self._maxlen * self._width
        return tuple(self._data[at : at + self._width])

    def __iter__(self) -> Iterator[tuple[int, ...]]:
        return iter(self.rows())

    def rows(self) -> list[tuple[int, ...]]:
        """The rows, oldest first (a copy)."""
        w = self._width
        flat = self._data[self._next * w :] + self._data[: self._next * w]
        flat = flat[(self._maxlen - self._count) * w :]
        return [tuple(flat[i : i + w]) for i in range(0, len(flat), w)]
