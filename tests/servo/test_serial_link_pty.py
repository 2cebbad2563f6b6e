"""SerialLink ↔ VirtualPic over a real pseudo-terminal (and a real host process)."""

from __future__ import annotations

import asyncio
import itertools
import os
import signal
import subprocess
import sys
import time
from collections.abc import AsyncIterator, Iterator
from pathlib import Path

import pytest

from alice.clock import MonotonicClock
from alice.errors import DeviceError
from alice.servo.protocol import Channel, FaultCode, SetLimits, WatchdogState
from alice.servo.scheduler import CycleReport, ServoScheduler
from alice.servo.serial_link import PicNackError, SerialLink
from alice.servo.settings import ServoSettings
from alice.sim.virtual_pic import VirtualPic
from tests.timing import bound_s

PAN, TILT = Channel.PAN, Channel.TILT


@pytest.fixture
def pic(tmp_path: Path) -> Iterator[VirtualPic]:
    with VirtualPic(tmp_path / "pic", seed=4) as virtual:
        yield virtual


@pytest.fixture
async def link(pic: VirtualPic) -> AsyncIterator[SerialLink]:
    async with SerialLink(ServoSettings(device=pic.path)) as serial_link:
        yield serial_link


async def _until(predicate: object, timeout_s: float, what: str) -> float:
    """Poll ``predicate`` until true; returns the time it took (fails after timeout)."""
    assert callable(predicate)
    start = time.monotonic()
    while not predicate():
        if time.monotonic() - start > timeout_s:
            pytest.fail(f"timed out after {timeout_s} s waiting for {what}")
        await asyncio.sleep(0.005)
    return time.monotonic() - start


def _scheduler(link: SerialLink, **kw: object) -> tuple[ServoScheduler, asyncio.Task[None]]:
    sched = ServoScheduler(link, link.settings.limits, MonotonicClock(), **kw)  # type: ignore[arg-type]
    return sched, asyncio.create_task(sched.run())


async def _hold(sched: ServoScheduler, channel: Channel, pulse_us: float, for_s: float) -> None:
    end = time.monotonic() + for_s
    while time.monotonic() < end:
        sched.set_target_us(channel, pulse_us)
        await asyncio.sleep(0.01)


async def test_commands_reach_the_virtual_servos(pic: VirtualPic, link: SerialLink) -> None:
    # the session sent the configured limits: (min, max, park, max_slew) of pan and tilt
    assert pic.snapshot().limits[PAN] == (600, 2400, 1500, 100)
    assert pic.snapshot().limits[TILT] == (900, 2100, 1500, 100)
    assert pic.snapshot().fault == FaultCode.NONE  # the boot RESET was cleared
    sched, task = _scheduler(link)
    try:
        sched.set_target_us(PAN, 1900)
        sched.set_target_us(TILT, 1200)
        await _until(lambda: pic.positions_us()[PAN] == 1900.0, 3.0, "pan at 1900")
        assert pic.positions_us()[TILT] == 1200.0
        status = link.status()
        assert status is not None and status.value.pulse_us[PAN] >= 1800
    finally:
        task.cancel()


async def test_unplug_and_replug_reconnects_and_resumes_without_a_jump(
    pic: VirtualPic, link: SerialLink
) -> None:
    sched, task = _scheduler(link)
    try:
        await _hold(sched, PAN, 2000, 0.6)
        assert pic.positions_us()[PAN] == 2000.0
        pic.unplug(0.6)  # longer than the 250 ms watchdog: the PIC parks on its own
        await _until(lambda: pic.pty_path is None, 1.0, "unplug")
        before = len(pic.applied_targets())  # nothing can arrive while unplugged
        await _until(lambda: pic.snapshot().watchdog == WatchdogState.TRIPPED, 1.0, "watchdog")
        await _until(lambda: pic.pty_path is not None, 2.0, "replug")
        took_s = await _until(lambda: link.session == 2, 3.0, "reconnect")
        # the next attempt comes within the longest configured backoff after the replug
        assert took_s <= bound_s(link.settings.reconnect_max_ms / 1e3), took_s
        await _hold(sched, PAN, 2000, 0.3)
        resumed = pic.applied_targets()[before:]
        assert resumed, "no command reached the PIC after the reconnect"
        # the PIC parked pan at 1500; the host restarts from there, +100 µs/cycle at most
        assert 1500 <= resumed[0][PAN] <= 1600
        pans = [t[PAN] for t in resumed]
        assert all(abs(b - a) <= 100 for a, b in itertools.pairwise(pans))
        assert pic.snapshot().fault == FaultCode.NONE
    finally:
        task.cancel()


async def test_one_percent_byte_corruption_never_applies_a_wrong_command(
    pic: VirtualPic, link: SerialLink
) -> None:
    sent: set[tuple[int, ...]] = set()

    def remember(report: CycleReport) -> None:
        if report.sent and report.pulse_us is not None:
            sent.add(report.pulse_us)

    sched, task = _scheduler(link, on_cycle=remember)
    try:
        pic.faults.corrupt_byte_rate = 0.01
        for k in range(40):  # a new target every 50 ms: every frame differs from the last
            sched.set_target_us(PAN, 1000 + 30 * k)
            sched.set_target_us(TILT, 2000 - 25 * k)
            await asyncio.sleep(0.05)
    finally:
        task.cancel()
    pic.faults.corrupt_byte_rate = 0.0
    applied = pic.applied_targets()
    snap = pic.snapshot()
    assert snap.crc_errors > 0, "the corruption did not happen"
    assert link.decoder_counters.crc_errors > 0
    wrong = [t for t in applied if t not in sent]
    assert wrong == []
    assert 0 < snap.frames_applied < sched.stats.frames_sent  # some lost, most applied


async def test_pic_reset_mid_run_resends_limits_and_resumes(
    pic: VirtualPic, link: SerialLink
) -> None:
    sched, task = _scheduler(link)
    try:
        await _hold(sched, PAN, 1700, 0.3)
        pic.reset()
        await _until(lambda: link.session == 2, 2.0, "a new session after the reset")
        assert pic.snapshot().limits[PAN] == (600, 2400, 1500, 100)  # configured again
        await _hold(sched, PAN, 1900, 0.5)
        assert pic.positions_us()[PAN] == 1900.0
        assert pic.snapshot().resets == 1 and pic.snapshot().fault == FaultCode.NONE
    finally:
        task.cancel()


async def test_reply_delays_beyond_the_timeout_drop_the_link(
    pic: VirtualPic, link: SerialLink
) -> None:
    sched, task = _scheduler(link)
    try:
        await _hold(sched, PAN, 1600, 0.1)
        pic.faults.delay_reply_ms = 400.0  # STATUS arrives after reply_timeout_ms (200)
        await _until(lambda: not link.connected, 2.0, "the link to notice")
        assert "no STATUS" in link.stats.last_error
        pic.faults.delay_reply_ms = 0.0
        await _until(lambda: link.connected, 3.0, "the link to come back")
    finally:
        task.cancel()


async def test_a_nack_from_the_pic_is_a_clear_error(link: SerialLink) -> None:
    with pytest.raises(PicNackError) as err:
        await link.request(SetLimits(TILT, 2100, 900, 1500, 50))
    text = str(err.value)
    assert "NACK BAD_VALUE" in text and "channel tilt" in text and "min < max" in text


async def test_unknown_device_path_is_a_clear_error(tmp_path: Path) -> None:
    missing = tmp_path / "serial" / "by-id" / "usb-PIC-if00"
    settings = ServoSettings(device=str(missing), connect_timeout_ms=300)
    with pytest.raises(DeviceError) as err:
        await SerialLink(settings).start()
    text = str(err.value)
    assert str(missing) in text and "does not exist" in text and "servo.device" in text


async def test_a_path_that_is_not_a_serial_port_is_a_clear_error(tmp_path: Path) -> None:
    not_a_tty = tmp_path / "notes.txt"
    not_a_tty.write_text("hello")
    settings = ServoSettings(device=str(not_a_tty), connect_timeout_ms=300)
    with pytest.raises(DeviceError) as err:
        await SerialLink(settings).start()
    assert "cannot open" in str(err.value) and str(not_a_tty) in str(err.value)


HOST_SCRIPT = """
import asyncio, sys
from alice.clock import MonotonicClock
from alice.servo.protocol import Channel
from alice.servo.scheduler import ServoScheduler
from alice.servo.serial_link import SerialLink
from alice.servo.settings import ServoSettings

async def main():
    async with SerialLink(ServoSettings(device=sys.argv[1])) as link:
        sched = ServoScheduler(link, link.settings.limits, MonotonicClock())
        task = asyncio.create_task(sched.run())
        print("connected", flush=True)
        while True:
            sched.set_target_us(Channel.PAN, 2000)
            await asyncio.sleep(0.01)

asyncio.run(main())
"""


def test_killing_the_host_process_parks_within_the_watchdog_time(pic: VirtualPic) -> None:
    host = subprocess.Popen(
        [sys.executable, "-c", HOST_SCRIPT, pic.path], stdout=subprocess.PIPE, text=True
    )
    try:
        assert host.stdout is not None and host.stdout.readline().strip() == "connected"
        deadline = time.monotonic() + 5.0
        while pic.positions_us()[PAN] != 2000.0 and time.monotonic() < deadline:
            time.sleep(0.01)
        assert pic.positions_us()[PAN] == 2000.0
        os.kill(host.pid, signal.SIGKILL)
        killed_s = time.monotonic()
        while pic.snapshot().watchdog != WatchdogState.TRIPPED:
            assert time.monotonic() - killed_s < 2.0, "the PIC never tripped its watchdog"
            time.sleep(0.002)
        tripped_after_s = time.monotonic() - killed_s
        # the watchdog the host configured (the PIC's 2 ms tick is inside the margin)
        assert tripped_after_s <= bound_s(ServoSettings().watchdog_ms / 1e3), tripped_after_s
        snap = pic.snapshot()
        assert snap.fault == FaultCode.WATCHDOG and snap.targets_us[PAN] == 1500.0
    finally:
        host.kill()
        host.wait(timeout=5)


def test_a_stalled_host_is_parked_and_resumes_without_a_jump(pic: VirtualPic) -> None:
    host = subprocess.Popen(
        [sys.executable, "-c", HOST_SCRIPT, pic.path], stdout=subprocess.PIPE, text=True
    )
    try:
        assert host.stdout is not None and host.stdout.readline().strip() == "connected"
        deadline = time.monotonic() + 5.0
        while pic.positions_us()[PAN] != 2000.0 and time.monotonic() < deadline:
            time.sleep(0.01)
        os.kill(host.pid, signal.SIGSTOP)  # the host's loop stalls; the PIC must not
        while pic.snapshot().watchdog != WatchdogState.TRIPPED:
            assert time.monotonic() < deadline + 2.0, "the PIC never tripped its watchdog"
            time.sleep(0.005)
        while pic.positions_us()[PAN] != 1500.0:  # parked (park pulse 1500)
            assert time.monotonic() < deadline + 4.0, "the PIC did not park"
            time.sleep(0.005)
        before = len(pic.applied_targets())
        os.kill(host.pid, signal.SIGCONT)
        while pic.positions_us()[PAN] != 2000.0:
            assert time.monotonic() < deadline + 10.0, "control did not resume"
            time.sleep(0.01)
        resumed = [t[PAN] for t in pic.applied_targets()[before:]]
        assert 1500 <= resumed[0] <= 1600  # from the parked position, one slew step
        assert all(abs(b - a) <= 100 for a, b in itertools.pairwise(resumed))
        assert pic.snapshot().fault == FaultCode.NONE
    finally:
        host.kill()
        host.wait(timeout=5)


async def test_a_replug_behind_the_same_path_is_noticed(pic: VirtualPic, link: SerialLink) -> None:
    first = pic.pty_path
    pic.unplug(0.0)  # a new pty behind the same symlink almost at once
    await _until(lambda: link.session == 2, 3.0, "a new session on the new pty")
    assert pic.pty_path != first and link.connected


async def test_a_pic_speaking_another_protocol_version_is_refused(
    pic: VirtualPic, monkeypatch: pytest.MonkeyPatch
) -> None:
    import alice.sim.virtual_pic_model as firmware

    monkeypatch.setattr(firmware, "PROTOCOL_VERSION", 2)  # "newer firmware" on the PIC
    with pytest.raises(PicNackError) as err:
        await SerialLink(ServoSettings(device=pic.path, connect_timeout_ms=2000)).start()
    assert "NACK BAD_VERSION" in str(err.value) and "flash the firmware" in str(err.value)
