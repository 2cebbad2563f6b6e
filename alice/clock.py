"""The monotonic clock seam.

Deadlines, watchdogs and timestamps use a ``Clock``: the real one reads
``time.monotonic`` and sleeps on the event loop; ``ManualClock`` lets tests advance time by
hand so cadence and staleness logic are checked without sleeping.
"""

from __future__ import annotations

import asyncio
import time
from typing import Protocol


class Clock(Protocol):
    """Monotonic time in seconds and a way to wait until an absolute deadline."""

    def now_s(self) -> float: ...

    async def sleep_until(self, deadline_s: float) -> None: ...


class MonotonicClock:
    """The real clock: ``time.monotonic`` and ``asyncio.sleep`` to an absolute deadline.

    ``asyncio.sleep`` may wake a little early (the selector rounds timeouts); the loop here
    re-sleeps until the deadline has really passed, so callers can trust ``now >= deadline``.
    """

    def now_s(self) -> float:
        return time.monotonic()

    async def sleep_until(self, deadline_s: float) -> None:
        while True:
            remaining_s = deadline_s - time.monotonic()
            if remaining_s <= 0:
                return
            await asyncio.sleep(remaining_s)


class ManualClock:
    """A clock that moves only when told to; ``sleep_until`` waits for ``advance``."""

    def __init__(self, start_s: float = 0.0) -> None:
        self._now_s = start_s
        self._changed = asyncio.Event()

    def now_s(self) -> float:
        return self._now_s

    def advance(self, dt_s: float) -> None:
        if dt_s < 0:
            raise ValueError(f"a clock cannot go backwards (dt_s={dt_s})")
        self._now_s += dt_s
        self._changed.set()
        self._changed = asyncio.Event()

    async def sleep_until(self, deadline_s: float) -> None:
        while self._now_s < deadline_s:
            changed = self._changed
            await changed.wait()
