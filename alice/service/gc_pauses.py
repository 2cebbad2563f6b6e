"""Garbage-collector pauses: measured, and kept short.

CPython's cyclic collector stops the whole interpreter while it runs, so a collection on any
thread is a pause of the event loop. In the running daemon a young (gen 0/1) collection takes
0.1–2 ms, but a full (gen 2) collection walks every object made since start-up — the imported
modules, FastAPI's routes, pydantic's validators — and took ~24 ms on this machine: longer
than a servo window, so each one was a missed window (docs/BENCHMARKS.md).

:func:`freeze_start_up_objects` runs one full collection at the end of start-up and then moves
every survivor to the permanent generation (``gc.freeze``), so later full collections only see
objects made while tracking. :class:`GcPauses` times every collection through ``gc.callbacks``
for the health record and ``/metrics``.
"""

from __future__ import annotations

import gc
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

GENERATIONS = (0, 1, 2)


def freeze_start_up_objects() -> tuple[float, int]:
    """Collect once, then freeze what survived; returns (ms taken, objects frozen)."""
    start_s = time.perf_counter()
    gc.collect()
    gc.freeze()
    return (time.perf_counter() - start_s) * 1e3, gc.get_freeze_count()


@dataclass
class GcPauses:
    """Counts and times collections per generation while installed."""

    clock: Callable[[], float] = time.perf_counter
    collections: dict[int, int] = field(default_factory=lambda: dict.fromkeys(GENERATIONS, 0))
    max_ms: dict[int, float] = field(default_factory=lambda: dict.fromkeys(GENERATIONS, 0.0))
    # when (time.monotonic(), the daemon's clock) each generation's longest pause began: a
    # soak tells from it whether a late servo cycle was a collection
    max_at_s: dict[int, float] = field(default_factory=lambda: dict.fromkeys(GENERATIONS, 0.0))
    total_ms: float = 0.0
    frozen_objects: int = 0  # counted once at the freeze; get_freeze_count() is O(n)
    _started_s: float | None = field(default=None, init=False)
    _started_at_s: float = field(default=0.0, init=False)

    def __call__(self, phase: str, info: dict[str, Any]) -> None:
        if phase == "start":
            self._started_s = self.clock()
            self._started_at_s = time.monotonic()
            return
        if self._started_s is None:  # installed while a collection was running
            return
        pause_ms = (self.clock() - self._started_s) * 1e3
        self._started_s = None
        generation = int(info.get("generation", 2))
        self.collections[generation] = self.collections.get(generation, 0) + 1
        if pause_ms > self.max_ms.get(generation, 0.0):
            self.max_ms[generation] = pause_ms
            self.max_at_s[generation] = self._started_at_s
        self.total_ms += pause_ms

    def install(self) -> None:
        if self not in gc.callbacks:
            gc.callbacks.append(self)

    def uninstall(self) -> None:
        while self in gc.callbacks:
            gc.callbacks.remove(self)

    def counters(self) -> dict[str, int | float]:
        """Flat counters for the health record (``gc0_collections``, ``gc2_max_ms``, …)."""
        out: dict[str, int | float] = {}
        for generation in GENERATIONS:
            out[f"gc{generation}_collections"] = self.collections.get(generation, 0)
            out[f"gc{generation}_max_ms"] = round(self.max_ms.get(generation, 0.0), 3)
            out[f"gc{generation}_max_at_s"] = round(self.max_at_s.get(generation, 0.0), 4)
        out["gc_total_ms"] = round(self.total_ms, 3)
        return out
