"""alice.ring: the newest values in a fixed allocation, read like a deque(maxlen=n).

The memory tests are issue 24's: a window that fills after start made the daemon's RSS
grow for minutes (a deque of 3000 floats is ≈ 100 KiB once full, of 10 000 servo-pulse
tuples ≈ 2.3 MiB); a ring's traced memory must not change however many values it takes.
"""

from __future__ import annotations

import random
import tracemalloc
from collections import deque
from collections.abc import Callable
from typing import TypeVar

import numpy as np
import pytest

from alice.ring import FloatRing, IntRowRing

T = TypeVar("T")


def test_float_ring_reads_like_a_deque() -> None:
    rng = random.Random(7)
    for maxlen in (1, 2, 5, 64):
        ring, ref = FloatRing(maxlen), deque[float](maxlen=maxlen)
        assert len(ring) == 0 and not ring and ring.values() == []
        for _ in range(3 * maxlen + 1):
            v = rng.random()
            ring.append(v)
            ref.append(v)
            assert list(ring) == list(ref)
            assert ring.values() == list(ref)
            assert len(ring) == len(ref)
            assert ring[-1] == ref[-1] and ring[0] == ref[0]
            assert [ring[i] for i in range(-len(ref), len(ref))] == [
                ref[i] for i in range(-len(ref), len(ref))
            ]
            assert ring[1:] == list(ref)[1:]
            assert ring.packed().tolist() == list(ref)
            assert np.asarray(ring).tolist() == list(ref)
        with pytest.raises(IndexError):
            ring[len(ref)]
        with pytest.raises(IndexError):
            ring[-len(ref) - 1]
    with pytest.raises(ValueError):
        FloatRing(0)


def test_int_row_ring_reads_like_a_deque_of_tuples() -> None:
    rng = random.Random(3)
    for maxlen in (1, 3, 10):
        ring, ref = IntRowRing(maxlen, 5), deque[tuple[int, ...]](maxlen=maxlen)
        assert ring.rows() == []
        for _ in range(2 * maxlen + 3):
            row = tuple(rng.randrange(500, 2500) for _ in range(5))
            ring.append(row)
            ref.append(row)
            assert ring.rows() == list(ref) == list(ring)
            assert ring[-1] == ref[-1] and ring[0] == ref[0] and len(ring) == len(ref)
            assert ring[-2:] == list(ref)[-2:]
    with pytest.raises(ValueError):
        IntRowRing(4, 5).append((1, 2, 3))


def _traced_growth(make: Callable[[], T], fill: Callable[[T, int], None]) -> int:
    """Bytes still allocated after ``fill(window, k)`` for k < 12 000, beyond ``make()``'s."""
    tracemalloc.start()
    try:
        window = make()
        fill(window, 0)  # one value in: any lazily made state exists now
        before = tracemalloc.get_traced_memory()[0]
        for k in range(1, 12_000):
            fill(window, k)
        return tracemalloc.get_traced_memory()[0] - before
    finally:
        tracemalloc.stop()


def test_a_full_ring_costs_no_more_memory_than_an_empty_one() -> None:
    floats = _traced_growth(lambda: FloatRing(3000), lambda r, k: r.append(k * 1e-3))
    rows = _traced_growth(
        lambda: IntRowRing(10_000, 5),
        lambda r, k: r.append((1000 + k % 997, 1500, 1500 + k % 13, 2000, 1000 + k)),
    )
    assert floats < 1024 and rows < 1024, (floats, rows)
    # what the ring replaces grows by ≈ 100 KiB and ≈ 2 MiB: the measure can tell
    deque_floats = _traced_growth(
        lambda: deque[float](maxlen=3000),
        lambda d, k: d.append(k * 1e-3),
    )
    assert deque_floats > 50_000


def test_the_daemons_windows_stay_the_same_size_as_they_fill() -> None:
    """The scheduler's lateness window, the control loop's frame → command window and the
    sim PIC's applied targets: none grows after start (mutant: any of them a deque again →
    fails)."""
    from alice.service.robot import LoopState
    from alice.servo.scheduler import CycleReport, SchedulerStats
    from alice.sim.virtual_pic_model import PicModel

    def cycle(stats: SchedulerStats, k: int) -> None:
        report = CycleReport(k + 1, k * 0.02, 1e-4 * (k % 50), 0, True, (False,) * 5, None)
        stats.record(report)

    assert _traced_growth(SchedulerStats, cycle) < 2048
    assert _traced_growth(LoopState, lambda s, k: s.frame_to_command_ms.append(k * 0.01)) < 1024
    assert (
        _traced_growth(
            lambda: PicModel(0.0), lambda m, k: m.applied_targets.append((1000 + k % 900,) * 5)
        )
        < 1024
    )
