"""Freed heap pages handed back to the kernel now and then (glibc's ``malloc_trim``).

The camera's reader thread gets every frame as a fresh array (640×480 BGR: 0.9 MiB) from
its own glibc malloc arena. glibc serves such a block by ``mmap`` only until the first one
is freed; then it raises its mmap threshold above the frame's size, and later frames come
from the arena, which keeps the pages of freed frames and gives back only what is free at
its top. The arena's resident size is so the most frames ever alive at once, and it rises
with every burst that delays their consumers (a busy core, a camera reopen): measured on
the robot's path, the daemon's RSS grew by 1.4–1.7 MiB over ten minutes, the camera arena
holding 4–7 MiB of which a ``malloc_trim(0)`` handed back 1.5 MiB at once (issue 24,
docs/BENCHMARKS.md). Nothing leaked: the memory was free, only not returned.

:class:`HeapTrim` calls ``malloc_trim(0)`` (in every arena, the whole pages inside free
chunks go back to the kernel by ``madvise``) at most once per ``period_s``. Forcing the
mmap threshold low instead (``M_MMAP_THRESHOLD``) would fault in every frame's 225 pages
anew: +0.7 ms of CPU per frame-sized buffer here, where a trim costs well under a
millisecond every 10 s.
Without glibc (musl, macOS) it does nothing.
"""

from __future__ import annotations

import ctypes
import ctypes.util
import time
from collections.abc import Callable

PAGE_KIB = 4


def _malloc_trim() -> Callable[[int], int] | None:
    name = ctypes.util.find_library("c")
    try:
        libc = ctypes.CDLL(name)
        trim = libc.malloc_trim
    except (OSError, AttributeError, TypeError):
        return None
    trim.argtypes = [ctypes.c_size_t]
    trim.restype = ctypes.c_int
    return trim


def _rss_kib() -> int:
    try:
        with open("/proc/self/statm", encoding="ascii") as f:
            return int(f.read().split()[1]) * PAGE_KIB
    except (OSError, IndexError, ValueError):
        return 0


class HeapTrim:
    """``maybe()`` trims the heap when ``period_s`` has passed since the last trim."""

    def __init__(
        self,
        period_s: float = 10.0,
        clock: Callable[[], float] = time.monotonic,
        trim: Callable[[int], int] | None = None,
    ) -> None:
        self.period_s = period_s
        self._clock = clock
        self._trim = _malloc_trim() if trim is None else trim
        self._next_s = clock() + period_s
        self.trims = 0
        self.max_ms = 0.0
        self.released_kib = 0  # RSS before − after, summed over the trims

    @property
    def available(self) -> bool:
        return self._trim is not None

    def maybe(self) -> bool:
        """Trim if it is time; True if it trimmed."""
        now_s = self._clock()
        if self._trim is None or now_s < self._next_s:
            return False
        self._next_s = now_s + self.period_s
        before_kib = _rss_kib()
        start_s = time.perf_counter()
        self._trim(0)
        self.max_ms = max(self.max_ms, (time.perf_counter() - start_s) * 1e3)
        self.released_kib += max(0, before_kib - _rss_kib())
        self.trims += 1
        return True

    def counters(self) -> dict[str, int | float]:
        return {
            "heap_trims": self.trims,
            "heap_trim_max_ms": round(self.max_ms, 3),
            "heap_trim_released_kib": self.released_kib,
        }
