"""``FrameArrivals``: a camera thread's frames reach a tap on that thread and wake the event
loop only while something waits on it."""

from __future__ import annotations

import asyncio
import threading

import numpy as np
import pytest

from alice.messages import Frame
from alice.vision.arrivals import FrameArrivals

pytestmark = pytest.mark.timeout(30)

IMAGE = np.zeros((4, 4, 3), np.uint8)


def frame(seq: int) -> Frame:
    return Frame(IMAGE, seq, float(seq))


def from_thread(target: object, *args: object) -> None:
    t = threading.Thread(target=target, args=args, name="camera-thread")  # type: ignore[arg-type]
    t.start()
    t.join(10)


def test_the_tap_gets_every_frame_on_the_cameras_thread() -> None:
    arrivals = FrameArrivals("test camera")
    got: list[tuple[int, str]] = []
    arrivals.set_tap(lambda f: got.append((f.seq, threading.current_thread().name)))

    def deliver() -> None:
        for seq in range(1, 6):
            arrivals.arrived(frame(seq))

    from_thread(deliver)
    assert got == [(seq, "camera-thread") for seq in range(1, 6)]
    arrivals.set_tap(None)
    from_thread(arrivals.arrived, frame(6))
    assert len(got) == 5


def test_a_failing_tap_is_counted_and_the_frames_go_on(caplog: pytest.LogCaptureFixture) -> None:
    arrivals = FrameArrivals("test camera")
    seen: list[int] = []

    def tap(f: Frame) -> None:
        seen.append(f.seq)
        if f.seq % 2:
            raise ValueError("odd frame")

    arrivals.set_tap(tap)
    from_thread(lambda: [arrivals.arrived(frame(seq)) for seq in range(1, 7)])
    assert seen == [1, 2, 3, 4, 5, 6]
    assert arrivals.tap_faults == 3
    logged = [r for r in caplog.records if "frame tap failed" in r.getMessage()]
    assert len(logged) == 1 and "ValueError: odd frame" in logged[0].getMessage()


async def test_a_waiter_wakes_on_the_first_frame_that_is_ready() -> None:
    arrivals = FrameArrivals("test camera")
    newest: list[Frame] = []

    def ready() -> Frame | None:
        return newest[-1] if newest and newest[-1].seq >= 3 else None

    def deliver() -> None:
        for seq in range(1, 5):
            newest.append(frame(seq))
            arrivals.arrived(newest[-1])
            threading.Event().wait(0.01)

    waiter = asyncio.create_task(arrivals.until(ready, 10.0))
    await asyncio.sleep(0)  # the waiter is armed before the first frame
    await asyncio.to_thread(deliver)
    got = await waiter
    assert got is not None and got.seq >= 3


async def test_a_waiter_times_out_with_none() -> None:
    arrivals = FrameArrivals("test camera")
    assert await arrivals.until(lambda: None, 0.05) is None


async def test_the_loop_is_woken_only_while_something_waits() -> None:
    arrivals = FrameArrivals("test camera")
    loop = asyncio.get_running_loop()
    wakes = 0
    original = loop.call_soon_threadsafe

    def counting(*args: object, **kwargs: object) -> object:
        nonlocal wakes
        wakes += 1
        return original(*args, **kwargs)  # type: ignore[arg-type]

    loop.call_soon_threadsafe = counting  # type: ignore[method-assign]
    try:
        delivered: list[Frame] = []

        def ready() -> Frame | None:
            return delivered[-1] if delivered else None

        waiter = asyncio.create_task(arrivals.until(ready, 10.0))
        await asyncio.sleep(0)
        delivered.append(frame(1))
        await asyncio.to_thread(arrivals.arrived, delivered[-1])
        assert (await waiter) is delivered[-1]
        while_waiting = wakes
        from_thread(lambda: [arrivals.arrived(frame(s)) for s in range(2, 50)])  # loop blocked
        await asyncio.sleep(0.05)
        assert while_waiting >= 1
        assert wakes == while_waiting  # 48 frames with nobody waiting: no wake-up
    finally:
        loop.call_soon_threadsafe = original  # type: ignore[method-assign]
