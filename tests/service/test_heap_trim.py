"""HeapTrim: glibc's malloc_trim at most once per period, counted for the health record."""

from __future__ import annotations

import sys
import threading

import pytest

from alice.service.heap_trim import HeapTrim, _rss_kib


def test_trims_at_most_once_per_period() -> None:
    """Mutant: no period check (a trim on every health record) → fails."""
    now = [0.0]
    calls: list[int] = []

    def trim(pad: int) -> int:
        calls.append(pad)
        return 1

    heap = HeapTrim(period_s=10.0, clock=lambda: now[0], trim=trim)
    for t_s in (0.0, 1.0, 9.9):
        now[0] = t_s
        assert not heap.maybe()
    now[0] = 10.0
    assert heap.maybe() and calls == [0]
    now[0] = 15.0
    assert not heap.maybe()
    now[0] = 20.5
    assert heap.maybe() and len(calls) == 2
    counters = heap.counters()
    assert counters["heap_trims"] == 2 and type(counters["heap_trim_released_kib"]) is int
    assert isinstance(counters["heap_trim_max_ms"], float)


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="glibc's malloc_trim")
def test_frames_freed_on_another_thread_go_back_to_the_kernel() -> None:
    """What the camera's reader does: frame-sized blocks from a thread's arena, freed; the
    trim hands their pages back (the RSS drops by most of them)."""
    np = pytest.importorskip("numpy")
    heap = HeapTrim(period_s=0.0)
    if not heap.available:
        pytest.skip("no malloc_trim in this C library")
    held: list[object] = []

    def reader() -> None:
        first = np.ones((480, 640, 3), np.uint8)  # mmapped; its free raises the threshold
        del first
        held.extend(np.ones((480, 640, 3), np.uint8) for _ in range(12))

    thread = threading.Thread(target=reader)
    thread.start()
    thread.join()
    keep = held[-1]  # the arena's top stays in use: only a trim inside it helps
    held.clear()
    before_kib = _rss_kib()
    assert heap.maybe()
    assert before_kib - _rss_kib() > 4 * 900, "fewer than 4 of 11 freed frames went back"
    assert heap.counters()["heap_trims"] == 1
    del keep
