"""The PIC's watchdog during the host's start-up: the link keeps it fed until the servo
cycle takes over, and from then on only the cycle does (a real pty and VirtualPic)."""

from __future__ import annotations

import asyncio
from collections.abc import Iterator
from pathlib import Path

import pytest

from alice.clock import MonotonicClock
from alice.servo.protocol import FaultCode, WatchdogState
from alice.servo.scheduler import ServoScheduler
from alice.servo.serial_link import SerialLink
from alice.servo.settings import ServoSettings
from alice.sim.virtual_pic import VirtualPic


@pytest.fixture
def pic(tmp_path: Path) -> Iterator[VirtualPic]:
    with VirtualPic(tmp_path / "pic", seed=9) as virtual:
        yield virtual


async def test_a_connected_link_without_a_cycle_keeps_the_watchdog_quiet(pic: VirtualPic) -> None:
    async with SerialLink(ServoSettings(device=pic.path)) as link:
        await asyncio.sleep(0.8)  # > 3 watchdog periods of 250 ms with no servo cycle
        snap = pic.snapshot()
        assert snap.fault == FaultCode.NONE
        assert snap.watchdog == WatchdogState.ARMED
        assert link.stats.sessions == 1  # no latched fault, so no session restart


async def test_once_the_cycle_has_run_only_the_cycle_feeds_the_watchdog(pic: VirtualPic) -> None:
    async with SerialLink(ServoSettings(device=pic.path)) as link:
        sched = ServoScheduler(link, link.settings.limits, MonotonicClock())
        task = asyncio.create_task(sched.run())
        await asyncio.sleep(0.2)
        task.cancel()  # the cycle dies while the event loop (and the link) live on
        with pytest.raises(asyncio.CancelledError):
            await task
        deadline = asyncio.get_running_loop().time() + 2.0
        while pic.snapshot().watchdog != WatchdogState.TRIPPED:
            assert asyncio.get_running_loop().time() < deadline, "the PIC never parked"
            await asyncio.sleep(0.01)
