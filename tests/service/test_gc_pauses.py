"""GC pause accounting and the start-up freeze, on the real collector."""

from __future__ import annotations

import gc
from collections.abc import Iterator

import pytest

from alice.service.gc_pauses import GcPauses, freeze_start_up_objects


@pytest.fixture
def pauses() -> Iterator[GcPauses]:
    watch = GcPauses()
    watch.install()
    yield watch
    watch.uninstall()


def test_every_collection_is_counted_by_generation(pauses: GcPauses) -> None:
    gc.collect(0)
    gc.collect(1)
    gc.collect(2)
    gc.collect(2)
    assert pauses.collections[0] >= 1 and pauses.collections[1] >= 1
    assert pauses.collections[2] >= 2
    assert pauses.max_ms[2] > 0.0
    assert pauses.total_ms >= pauses.max_ms[2]
    counters = pauses.counters()
    assert counters["gc2_collections"] == pauses.collections[2]
    assert set(counters) == {
        "gc0_collections",
        "gc1_collections",
        "gc2_collections",
        "gc0_max_ms",
        "gc1_max_ms",
        "gc2_max_ms",
        "gc0_max_at_s",
        "gc1_max_at_s",
        "gc2_max_at_s",
        "gc_total_ms",
    }


def test_installing_twice_counts_once_and_uninstall_stops_counting(pauses: GcPauses) -> None:
    pauses.install()
    gc.collect(2)
    assert pauses.collections[2] == 1
    pauses.uninstall()
    gc.collect(2)
    assert pauses.collections[2] == 1
    assert pauses not in gc.callbacks


def test_a_stop_without_a_start_is_ignored() -> None:
    watch = GcPauses(clock=lambda: 5.0)
    watch("stop", {"generation": 2})
    assert watch.collections[2] == 0


def test_the_pause_is_measured_on_the_given_clock() -> None:
    times = iter([1.000, 1.024])
    watch = GcPauses(clock=lambda: next(times))
    watch("start", {"generation": 2})
    watch("stop", {"generation": 2})
    assert watch.max_ms[2] == pytest.approx(24.0)


def test_the_longest_pause_of_each_generation_is_time_stamped() -> None:
    import time

    times = iter([1.000, 1.002, 2.000, 2.030, 3.000, 3.001])
    watch = GcPauses(clock=lambda: next(times))
    before_s = time.monotonic()
    watch("start", {"generation": 0})
    watch("stop", {"generation": 0})
    watch("start", {"generation": 0})
    longest_from_s = time.monotonic()
    watch("stop", {"generation": 0})
    watch("start", {"generation": 0})  # shorter: the stamp stays on the 30 ms pause
    watch("stop", {"generation": 0})
    assert watch.max_ms[0] == pytest.approx(30.0)
    assert before_s <= watch.max_at_s[0] <= longest_from_s
    assert watch.counters()["gc0_max_at_s"] == pytest.approx(watch.max_at_s[0], abs=1e-4)


def test_freezing_moves_the_survivors_out_of_the_collectors_reach() -> None:
    keep = [[i] for i in range(10_000)]  # 10 000 tracked objects that survive
    pauses = GcPauses()  # installed last: it sees only the call's own collection
    pauses.install()
    try:
        took_ms, frozen = freeze_start_up_objects()
        pauses.uninstall()
        assert frozen >= len(keep) and frozen == gc.get_freeze_count()
        # the time reported covers the full collection it ran (timed by the GC callback on
        # the same clock, inside the call): not a figure taken before or after the work
        assert pauses.collections[2] == 1
        assert took_ms >= pauses.max_ms[2] > 0.0
        assert gc.is_tracked(keep[0])
        assert not any(obj is keep for obj in gc.get_objects(2))  # frozen, not in gen 2
    finally:
        pauses.uninstall()
        gc.unfreeze()
    assert gc.get_freeze_count() == 0
