"""LocateWorker: the newest offered frame is located on thread ``locate`` and the result
comes back to the event loop as one callback; older frames are skipped, faults skip one."""

from __future__ import annotations

import asyncio
import threading

import numpy as np

from alice.messages import Frame, Target
from alice.service.locate_worker import LocateWorker


def _frame(seq: int) -> Frame:
    return Frame(np.zeros((4, 4), dtype=np.uint8), seq, float(seq))


async def test_results_come_back_on_the_loop_in_order_and_a_busy_thread_takes_the_newest() -> None:
    gate = threading.Event()
    threads: set[str] = set()
    got: list[tuple[int, float]] = []
    loop_thread = threading.get_ident()
    on_loop: list[bool] = []
    done = asyncio.Event()

    def locate(frame: Frame) -> Target | None:
        threads.add(threading.current_thread().name)
        gate.wait(5)
        return None

    def located(frame: Frame, target: Target | None, locate_ms: float) -> None:
        on_loop.append(threading.get_ident() == loop_thread)
        got.append((frame.seq, locate_ms))
        if frame.seq == 5:
            done.set()

    worker = LocateWorker(locate, located, lambda exc: None)
    worker.start(asyncio.get_running_loop())
    try:
        worker.offer(_frame(1))  # taken at once; the thread then waits at the gate
        await asyncio.sleep(0.05)
        for seq in (2, 3, 4, 5):  # offered while it is busy: only the newest is located
            worker.offer(_frame(seq))
        gate.set()
        await asyncio.wait_for(done.wait(), 5)
    finally:
        worker.stop()
        worker.join(5)
    assert [seq for seq, _ in got] == [1, 5]
    assert worker.skipped == 3
    assert all(on_loop) and threads == {"locate"}
    assert all(ms >= 0 for _, ms in got)


async def test_a_locator_fault_skips_that_frame_only() -> None:
    faults: list[Exception] = []
    got: list[int] = []
    done = asyncio.Event()

    def locate(frame: Frame) -> Target | None:
        if frame.seq == 1:
            raise ValueError("bad frame")
        return None

    def located(frame: Frame, target: Target | None, locate_ms: float) -> None:
        got.append(frame.seq)
        done.set()

    worker = LocateWorker(locate, located, faults.append)
    worker.start(asyncio.get_running_loop())
    try:
        worker.offer(_frame(1))
        await asyncio.sleep(0.05)
        worker.offer(_frame(2))
        await asyncio.wait_for(done.wait(), 5)
    finally:
        worker.stop()
        worker.join(5)
    assert got == [2] and [str(e) for e in faults] == ["bad frame"]


def test_stop_ends_the_thread_even_with_frames_waiting() -> None:
    worker = LocateWorker(lambda frame: None, lambda *a: None, lambda exc: None)
    loop = asyncio.new_event_loop()
    try:
        worker.start(loop)
        worker.offer(_frame(1))
        worker.offer(_frame(2))
        worker.stop()
        worker.join(5)
        assert worker._thread is not None and not worker._thread.is_alive()
    finally:
        loop.close()
