"""The latest-value mailbox and the manual clock."""

from __future__ import annotations

import asyncio

import pytest

from alice.clock import ManualClock
from alice.latest import Latest


def test_put_replaces_and_numbers_writes() -> None:
    clock = ManualClock(10.0)
    box: Latest[str] = Latest(clock)
    assert box.peek() is None and box.seq == 0
    box.put("a")
    clock.advance(0.5)
    item = box.put("b")
    assert (item.value, item.seq, item.t_s) == ("b", 2, 10.5)
    assert box.peek() == item


def test_peek_refuses_values_older_than_max_age() -> None:
    clock = ManualClock()
    box: Latest[int] = Latest(clock)
    box.put(1)
    clock.advance(0.05)
    assert box.peek(max_age_s=0.1) is not None
    clock.advance(0.06)
    assert box.peek(max_age_s=0.1) is None
    assert box.peek() is not None  # no age limit: still there


def test_explicit_timestamp_is_kept() -> None:
    clock = ManualClock(5.0)
    box: Latest[int] = Latest(clock)
    box.put(7, t_s=4.0)
    assert box.peek(max_age_s=0.5) is None
    assert box.peek(max_age_s=1.5) is not None


async def test_wait_newer_wakes_on_write_and_skips_seen_values() -> None:
    box: Latest[int] = Latest()
    box.put(1)

    async def writer() -> None:
        await asyncio.sleep(0.01)
        box.put(2)
        box.put(3)  # coalesced: a slow reader sees only the newest

    task = asyncio.create_task(writer())
    item = await box.wait_newer(after_seq=1, timeout_s=5.0)
    await task
    assert item is not None and item.value in {2, 3}
    newest = await box.wait_newer(after_seq=item.seq - 1, timeout_s=0.0)
    assert newest is not None and newest.value == 3


async def test_wait_newer_times_out_without_a_write() -> None:
    box: Latest[int] = Latest()
    box.put(1)
    assert await box.wait_newer(after_seq=1, timeout_s=0.02) is None


async def test_manual_clock_sleep_until_waits_for_advance() -> None:
    clock = ManualClock()
    woke: list[float] = []

    async def sleeper() -> None:
        await clock.sleep_until(0.02)
        woke.append(clock.now_s())

    task = asyncio.create_task(sleeper())
    await asyncio.sleep(0)
    clock.advance(0.01)
    await asyncio.sleep(0)
    assert woke == []
    clock.advance(0.01)
    await asyncio.wait_for(task, 1.0)
    assert woke == [pytest.approx(0.02)]


def test_manual_clock_refuses_to_go_backwards() -> None:
    with pytest.raises(ValueError, match="backwards"):
        ManualClock().advance(-1.0)


async def test_wait_newer_propagates_cancellation() -> None:
    box: Latest[int] = Latest()
    task = asyncio.create_task(box.wait_newer(after_seq=0, timeout_s=10.0))
    await asyncio.sleep(0.01)
    task.cancel()
    with pytest.raises(asyncio.CancelledError):
        await task


async def test_cancellation_racing_a_write_is_not_swallowed() -> None:
    # The write and the cancel land in the same loop iteration: the waiter must still end
    # cancelled (a TaskGroup relies on it to shut down).
    for _ in range(50):
        box: Latest[int] = Latest()
        task = asyncio.create_task(box.wait_newer(after_seq=0, timeout_s=10.0))
        await asyncio.sleep(0)
        box.put(1)
        task.cancel()
        with pytest.raises(asyncio.CancelledError):
            await task
