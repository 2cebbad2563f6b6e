"""The latest-value mailbox: a single slot between real-time stages.

A writer replaces the value; it never queues. A reader asks for a value *newer than* the
sequence it last saw and *no older than* a maximum age, so a slow stage can never act on
old news and a fast one never builds a backlog.
"""

from __future__ import annotations

import asyncio
from dataclasses import dataclass
from typing import Generic, TypeVar

from alice.clock import Clock, MonotonicClock

T = TypeVar("T")


@dataclass(frozen=True, slots=True)
class Stamped(Generic[T]):
    """A value with the sequence number of its write and the monotonic time it was written."""

    value: T
    seq: int
    t_s: float


class Latest(Generic[T]):
    """A single-slot mailbox holding the newest value and when it was written."""

    def __init__(self, clock: Clock | None = None) -> None:
        self._clock: Clock = clock or MonotonicClock()
        self._item: Stamped[T] | None = None
        self._seq = 0
        self._written = asyncio.Event()

    def put(self, value: T, t_s: float | None = None) -> Stamped[T]:
        """Replace the held value; ``t_s`` defaults to now (pass the capture time if known)."""
        self._seq += 1
        item = Stamped(value, self._seq, self._clock.now_s() if t_s is None else t_s)
        self._item = item
        self._written.set()
        self._written = asyncio.Event()
        return item

    def peek(self, max_age_s: float | None = None) -> Stamped[T] | None:
        """The held value, or ``None`` if empty or older than ``max_age_s``."""
        item = self._item
        if item is None:
            return None
        if max_age_s is not None and self._clock.now_s() - item.t_s > max_age_s:
            return None
        return item

    @property
    def seq(self) -> int:
        """Sequence number of the newest write (0 before the first)."""
        return self._seq

    async def wait_newer(self, after_seq: int, timeout_s: float | None = None) -> Stamped[T] | None:
        """Wait for a value written after ``after_seq``; ``None`` on timeout."""
        loop = asyncio.get_running_loop()
        deadline_s = None if timeout_s is None else loop.time() + timeout_s
        while self._item is None or self._item.seq <= after_seq:
            written = self._written
            if deadline_s is None:
                await written.wait()
                continue
            remaining_s = deadline_s - loop.time()
            if remaining_s <= 0:
                return None
            # asyncio.timeout, not wait_for: on 3.11 wait_for can swallow a cancellation that
            # lands as the inner wait completes, which hangs a TaskGroup's shutdown.
            try:
                async with asyncio.timeout(remaining_s):
                    await written.wait()
            except TimeoutError:
                return None
        return self._item
