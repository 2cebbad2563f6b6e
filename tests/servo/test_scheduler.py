"""ServoScheduler on a manual clock: cadence, coalescing, stale → hold, slew, resync."""

from __future__ import annotations

import asyncio
from collections.abc import Awaitable, Callable

import pytest

from alice.clock import ManualClock
from alice.latest import Stamped
from alice.servo.limits import ChannelLimits, ServoLimits
from alice.servo.protocol import Channel, ParkMode, Pulses, Status
from alice.servo.scheduler import CycleReport, ServoScheduler


class RecordingLink:
    """A link that records what the scheduler sends (the PIC is not needed here)."""

    def __init__(self, positions: Pulses = (1500, 1500, 1500, 1500, 1500)) -> None:
        self.session = 1
        self.sent: list[tuple[Pulses, int]] = []
        self._status = Stamped(Status(0, positions, 0, 0, 1, 0, 0, 0), 1, 0.0)

    def report(self, positions: Pulses, new_session: bool) -> None:
        self._status = Stamped(Status(0, positions, 0, 0, 1, 0, 0, 0), 2, 0.0)
        self.session += new_session

    def send_cycle(self, pulse_us: Pulses, host_cycle: int) -> bool:
        if self.session == 0:
            return False
        self.sent.append((pulse_us, host_cycle))
        return True

    def status(self) -> Stamped[Status] | None:
        return self._status


LIMITS = ChannelLimits(
    pan=ServoLimits(min_pulse_us=600, max_pulse_us=2400, max_slew_us=100),
    tilt=ServoLimits(min_pulse_us=900, max_pulse_us=2100, max_slew_us=40),
)
PERIOD_S = 0.020


async def _settle() -> None:
    for _ in range(10):
        await asyncio.sleep(0)


Runner = Callable[..., Awaitable[tuple[ServoScheduler, RecordingLink, ManualClock]]]


@pytest.fixture
async def running() -> object:
    tasks: list[asyncio.Task[None]] = []

    async def start(
        link: RecordingLink | None = None, stale_after_s: float = 0.050, **kw: object
    ) -> tuple[ServoScheduler, RecordingLink, ManualClock]:
        clock = ManualClock()
        link = link or RecordingLink()
        sched = ServoScheduler(
            link, LIMITS, clock, period_s=PERIOD_S, stale_after_s=stale_after_s, **kw
        )
        tasks.append(asyncio.create_task(sched.run()))
        await _settle()
        return sched, link, clock

    yield start
    for task in tasks:
        task.cancel()


async def _advance(clock: ManualClock, dt_s: float) -> None:
    # +1 ns so float round-off of summed steps never lands just short of a deadline
    clock.advance(dt_s + 1e-9)
    await _settle()


async def test_one_frame_per_window_on_absolute_deadlines(running: Runner) -> None:
    reports: list[CycleReport] = []
    _, link, clock = await running(on_cycle=reports.append)
    await _advance(clock, 0.010)
    assert link.sent == []  # half a window: nothing yet
    await _advance(clock, 0.010)
    assert len(link.sent) == 1
    for _ in range(9):
        await _advance(clock, PERIOD_S)
    assert len(link.sent) == 10
    assert [r.deadline_s for r in reports] == pytest.approx([0.02 * k for k in range(1, 11)])
    assert [host_cycle for _, host_cycle in link.sent] == list(range(1, 11))
    assert all(r.kept_deadline and abs(r.lateness_s) < 1e-6 for r in reports)


async def test_setpoints_are_coalesced_newest_wins(running: Runner) -> None:
    sched, link, clock = await running()
    for pulse in (1450, 1520, 1530):
        sched.set_target_us(Channel.PAN, pulse)
    await _advance(clock, PERIOD_S)
    assert len(link.sent) == 1
    assert link.sent[0][0][Channel.PAN] == 1530


async def test_stale_setpoint_holds_where_the_servo_is(running: Runner) -> None:
    reports: list[CycleReport] = []
    sched, link, clock = await running(stale_after_s=0.050, on_cycle=reports.append)
    sched.set_target_us(Channel.PAN, 2400)  # at t = 0, far away: the ramp takes 9 cycles
    for _ in range(6):
        await _advance(clock, PERIOD_S)
    pans = [pulses[Channel.PAN] for pulses, _ in link.sent]
    # ages 0.02 and 0.04 s are fresh (ramp +100 each), from 0.06 s on the setpoint is stale
    assert pans == [1600, 1700, 1700, 1700, 1700, 1700]
    assert [r.held[Channel.PAN] for r in reports] == [False, False, True, True, True, True]
    assert all(r.held[Channel.TILT] for r in reports)  # never set → held from the start
    sched.set_target_us(Channel.PAN, 1650)  # a fresh setpoint moves it again
    await _advance(clock, PERIOD_S)
    assert link.sent[-1][0][Channel.PAN] == 1650


async def test_slew_and_travel_limits_per_channel(running: Runner) -> None:
    sched, link, clock = await running(stale_after_s=10.0)
    sched.set_target_us(Channel.PAN, 9999)  # beyond max 2400
    sched.set_target_us(Channel.TILT, 0)  # below min 900
    for _ in range(20):
        await _advance(clock, PERIOD_S)
    pans = [p[Channel.PAN] for p, _ in link.sent]
    tilts = [p[Channel.TILT] for p, _ in link.sent]
    assert pans[:3] == [1600, 1700, 1800] and pans[-1] == 2400  # +100/cycle, then max
    assert tilts[:3] == [1460, 1420, 1380]  # −40/cycle
    assert tilts[-1] == 900  # (1500 − 900) / 40 = 15 cycles, then held at min
    assert min(tilts) == 900 and max(pans) == 2400


async def test_steps_are_converted_to_pulses(running: Runner) -> None:
    sched, link, clock = await running()
    sched.set_target_steps(Channel.PAN, 12.0)  # 12 × 0.375° × 11.11 µs/° = 50 µs
    await _advance(clock, PERIOD_S)
    assert link.sent[0][0][Channel.PAN] == 1550


async def test_new_session_ramps_from_reported_positions(running: Runner) -> None:
    sched, link, clock = await running(stale_after_s=10.0)
    sched.set_target_us(Channel.PAN, 2000)
    for _ in range(3):
        await _advance(clock, PERIOD_S)
    assert link.sent[-1][0][Channel.PAN] == 1800
    link.report((1000, 1500, 1500, 1500, 1500), new_session=True)  # PIC parked elsewhere
    await _advance(clock, PERIOD_S)
    assert link.sent[-1][0][Channel.PAN] == 1100  # from the reported 1000, not 1800 + 100


async def test_no_session_sends_nothing(running: Runner) -> None:
    link = RecordingLink()
    link.session = 0
    sched, _, clock = await running(link=link)
    await _advance(clock, PERIOD_S)
    assert link.sent == []
    assert sched.stats.cycles == 1 and sched.stats.cycles_unsent == 1


async def test_late_wakeup_counts_missed_windows_and_skips_ahead(running: Runner) -> None:
    reports: list[CycleReport] = []
    sched, link, clock = await running(on_cycle=reports.append)
    await _advance(clock, 0.070)  # deadline 0.02 served 50 ms late: windows 0.04, 0.06 missed
    await _advance(clock, 0.010)  # next deadline is 0.08, not 0.04
    assert [r.deadline_s for r in reports] == pytest.approx([0.02, 0.08])
    assert [r.missed_windows for r in reports] == [2, 0]
    assert [r.kept_deadline for r in reports] == [False, True]
    assert reports[0].lateness_s == pytest.approx(0.050)
    assert sched.stats.missed_windows == 2
    assert len(link.sent) == 2


async def test_park_pose_ramps_and_does_not_go_stale(running: Runner) -> None:
    link = RecordingLink(positions=(1800, 1500, 1500, 1500, 1500))
    sched, _, clock = await running(link=link, stale_after_s=0.030)
    sched.go_to(ParkMode.PARK)
    for _ in range(5):
        await _advance(clock, PERIOD_S)
    assert [p[Channel.PAN] for p, _ in link.sent] == [1700, 1600, 1500, 1500, 1500]
    sched.go_to(ParkMode.CENTRE)
    await _advance(clock, PERIOD_S)
    assert link.sent[-1][0][Channel.PAN] == 1500  # (600 + 2400) / 2


def test_stats_percentiles_nearest_rank() -> None:
    from alice.servo.scheduler import SchedulerStats

    stats = SchedulerStats()
    for i in range(1, 101):
        stats.record(CycleReport(i, 0.0, i / 1000.0, 0, True, (False,) * 5, None))
    assert stats.lateness_percentile_s(50) == pytest.approx(0.050)
    assert stats.lateness_percentile_s(99) == pytest.approx(0.099)
    assert stats.snapshot()["lateness_max_ms"] == pytest.approx(100.0)


def test_stats_remember_which_cycle_was_the_latest() -> None:
    from alice.servo.scheduler import SchedulerStats

    stats = SchedulerStats()
    for i, late_ms in enumerate([1.0, 9.0, 2.0, 9.0, 3.0], start=1):
        stats.record(CycleReport(i, 0.0, late_ms / 1000.0, 0, True, (False,) * 5, None))
    assert stats.snapshot()["lateness_max_cycle"] == 2  # the first of two equal maxima
    assert stats.snapshot()["lateness_max_ms"] == pytest.approx(9.0)


def test_stats_remember_when_the_latest_and_the_newest_missed_cycles_were_due() -> None:
    from alice.servo.scheduler import SchedulerStats

    stats = SchedulerStats()
    rows = [(0.02, 1.0, 0), (0.04, 31.0, 1), (0.10, 2.0, 0), (0.12, 25.0, 1), (0.14, 1.0, 0)]
    for i, (deadline_s, late_ms, missed) in enumerate(rows, start=1):
        stats.record(CycleReport(i, deadline_s, late_ms / 1e3, missed, True, (False,) * 5, None))
    snap = stats.snapshot()
    assert snap["lateness_max_at_s"] == pytest.approx(0.04)
    assert snap["missed_last_at_s"] == pytest.approx(0.12)


def test_lateness_histogram_is_cumulative_by_upper_bound() -> None:
    from alice.servo.scheduler import LATENESS_BUCKETS_MS, SchedulerStats

    stats = SchedulerStats()
    for i, late_ms in enumerate([0.1, 0.5, 0.6, 3.0, 7000.0], start=1):
        stats.record(CycleReport(i, 0.0, late_ms / 1000.0, 0, True, (False,) * 5, None))
    counts = dict(zip(LATENESS_BUCKETS_MS, stats.lateness_le, strict=True))
    assert counts[0.25] == 1 and counts[0.5] == 2 and counts[0.75] == 3  # ≤ the bound
    assert counts[2.0] == 3 and counts[3.0] == 4 and counts[5000.0] == 4  # 7 s is beyond all
