"""SerialLink ↔ VirtualPic over a real pty behind an FTDI-like adapter at its default 16 ms
latency timer (issue 11 item 5): the link keeps its 20 ms window and its session.

Every figure asserted is a behaviour counter; the only time bound is the adapter's own hold
limit (its model time, derived from the configured latency)."""

from __future__ import annotations

import asyncio
import time
from collections.abc import AsyncIterator, Iterator
from pathlib import Path

import pytest

from alice.clock import MonotonicClock
from alice.servo.protocol import Channel, FaultCode
from alice.servo.scheduler import CycleReport, ServoScheduler
from alice.servo.serial_link import SerialLink
from alice.servo.settings import ServoSettings
from alice.sim.virtual_pic import VirtualPic

LATENCY_MS = 16.0
RUN_S = 3.0  # 150 windows


@pytest.fixture
def pic(tmp_path: Path) -> Iterator[VirtualPic]:
    with VirtualPic(tmp_path / "pic", seed=5, adapter_latency_ms=LATENCY_MS) as virtual:
        yield virtual


@pytest.fixture
async def link(pic: VirtualPic) -> AsyncIterator[SerialLink]:
    async with SerialLink(ServoSettings(device=pic.path)) as serial_link:
        yield serial_link


async def _track(sched: ServoScheduler, for_s: float) -> None:
    """A target sweeping pan to and fro, a new setpoint every 10 ms."""
    end, k = time.monotonic() + for_s, 0
    while time.monotonic() < end:
        sched.set_target_us(Channel.PAN, 1200 + 40 * (k % 20))
        k += 1
        await asyncio.sleep(0.01)


async def test_the_window_and_the_session_hold_at_16_ms_adapter_latency(
    pic: VirtualPic, link: SerialLink
) -> None:
    statuses: set[int] = set()

    def on_cycle(report: CycleReport) -> None:
        status = link.status()
        if status is not None:
            statuses.add(status.value.host_cycle)

    sched = ServoScheduler(link, link.settings.limits, MonotonicClock(), on_cycle=on_cycle)
    task = asyncio.create_task(sched.run())
    try:
        await _track(sched, RUN_S)
    finally:
        task.cancel()
    await asyncio.sleep(0.1)  # the last frames reach the PIC, the last STATUS the host
    stats, adapter = link.stats, pic.adapter_stats()
    # the latency model really held the replies, and never longer than its timer
    assert adapter.packets > 0 and adapter.max_hold_s > LATENCY_MS / 2e3
    assert adapter.max_hold_s <= LATENCY_MS / 1e3 + 1e-9
    # the window: every cycle ran on time and sent, none was skipped
    assert sched.stats.cycles >= RUN_S / 0.020 * 0.9
    # Strictly 0 failed 1 run in 4 at load average 9 on this shared 2-core VM: the process is
    # not scheduled for > 20 ms now and then, whatever the link does. At most 1 % of windows
    # (1 of 150 here); a link that held its cycle for the replies would miss far more.
    # benchmarks/bench_adapter_latency.py counts them over 3000 cycles per latency.
    assert sched.stats.missed_windows <= sched.stats.cycles // 100
    assert sched.stats.cycles_unsent == 0 and stats.cycles_skipped_busy == 0
    # the session: the first and only one; no reply ever timed out
    assert link.session == 1 and stats.sessions == 1
    assert stats.reconnect_attempts == 0 and stats.reply_timeouts == 0
    assert link.connected and pic.snapshot().fault == FaultCode.NONE
    # every cycle's targets reached the PIC, and replies kept coming (a STATUS per cycle)
    assert pic.snapshot().frames_applied == sched.stats.frames_sent
    assert len(statuses) >= sched.stats.cycles * 0.9


async def test_a_pic_reset_behind_the_adapter_starts_exactly_one_new_session(
    pic: VirtualPic, link: SerialLink
) -> None:
    sched = ServoScheduler(link, link.settings.limits, MonotonicClock())
    task = asyncio.create_task(sched.run())
    try:
        await _track(sched, 0.3)
        pic.reset()
        await _track(sched, 1.2)
    finally:
        task.cancel()
    # the session start's requests (50 ms timeout each) wait out the adapter and succeed
    assert link.session == 2 and link.stats.reconnect_attempts == 0
    assert link.stats.reply_timeouts == 0
    assert pic.snapshot().limits[Channel.PAN] == (600, 2400, 1500, 100)
    assert pic.snapshot().fault == FaultCode.NONE
