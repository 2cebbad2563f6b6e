"""The 20 ms servo scheduler: one set-targets frame per window, on absolute deadlines.

Every cycle takes the newest setpoint of each channel (a single-slot mailbox: older ones
are overwritten, never queued), holds a channel whose setpoint is older than
``stale_after_s``, clamps to the channel's limits, slew-limits against what was sent last
cycle, and hands the link one SET_TARGETS + HEARTBEAT. When the link starts a new session
(first connect, reconnect, PIC reset) the outputs restart from the positions the PIC
reports, so the servos never jump to an old command.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field
from enum import IntEnum

from alice.clock import Clock
from alice.latest import Latest
from alice.ring import FloatRing
from alice.servo.limits import ChannelLimits, clamp_us, slew_limit, steps_to_us
from alice.servo.protocol import Channel, ParkMode, Pulses
from alice.servo.servo_link import ServoLink


class Mode(IntEnum):
    TRACK = 0  # follow the setpoint mailboxes (stale → hold)
    POSE = 1  # ramp to a fixed pose (park / centre) until the next setpoint


@dataclass(frozen=True, slots=True)
class CycleReport:
    """What one cycle did; ``kept_deadline`` is the systemd-watchdog condition."""

    cycle: int
    deadline_s: float
    lateness_s: float
    missed_windows: int
    sent: bool
    held: tuple[bool, ...]
    pulse_us: Pulses | None

    @property
    def kept_deadline(self) -> bool:
        return self.missed_windows == 0


#: Upper bounds (ms) of the cumulative lateness histogram (``SchedulerStats.lateness_le``):
#: a reader diffs two read-outs to get the lateness distribution of the time between them.
LATENESS_BUCKETS_MS = (
    0.25, 0.5, 0.75, 1.0, 1.5, 2.0, 3.0, 4.0, 5.0, 6.0, 8.0, 10.0, 12.0, 15.0, 20.0,
    25.0, 30.0, 40.0, 50.0, 75.0, 100.0, 150.0, 200.0, 300.0, 500.0, 1000.0, 2000.0, 5000.0,
)  # fmt: skip


def _zero_buckets() -> list[int]:
    return [0] * len(LATENESS_BUCKETS_MS)


@dataclass(slots=True)
class SchedulerStats:
    """Counters and a window of recent lateness samples, cheap to snapshot and publish."""

    cycles: int = 0
    missed_windows: int = 0
    frames_sent: int = 0
    cycles_unsent: int = 0
    holds: int = 0
    max_lateness_s: float = 0.0
    max_lateness_cycle: int = 0  # which cycle (1 = the first) was the latest
    max_lateness_at_s: float = 0.0  # its deadline (the scheduler's clock)
    last_missed_at_s: float = 0.0  # the deadline of the newest cycle that missed windows
    grid_origin_s: float = 0.0  # deadlines fall at grid_origin_s + k·period (the clock's time)
    # the newest 3000 (a minute at 50 Hz), unboxed: its memory is fixed from the start
    recent_lateness_s: FloatRing = field(default_factory=lambda: FloatRing(3000))
    lateness_le: list[int] = field(default_factory=_zero_buckets)  # cycles ≤ each bucket bound
    lateness_sum_s: float = 0.0  # of every cycle: the histogram's _sum

    def record(self, report: CycleReport) -> None:
        self.cycles += 1
        self.missed_windows += report.missed_windows
        self.frames_sent += report.sent
        self.cycles_unsent += not report.sent
        self.holds += sum(report.held)
        if report.lateness_s > self.max_lateness_s:
            self.max_lateness_s = report.lateness_s
            self.max_lateness_cycle = self.cycles
            self.max_lateness_at_s = report.deadline_s
        if report.missed_windows:
            self.last_missed_at_s = report.deadline_s
        self.recent_lateness_s.append(report.lateness_s)
        self.lateness_sum_s += report.lateness_s
        lateness_ms = report.lateness_s * 1e3
        for i in range(len(LATENESS_BUCKETS_MS) - 1, -1, -1):  # from the top: usually short
            if lateness_ms > LATENESS_BUCKETS_MS[i]:
                break
            self.lateness_le[i] += 1

    def lateness_percentile_s(self, q: float) -> float:
        """Nearest-rank percentile (q in [0, 100]) of the recent lateness window."""
        return _nearest_rank(sorted(self.recent_lateness_s.packed()), q)

    def snapshot(self) -> dict[str, float | int]:
        recent = sorted(self.recent_lateness_s.packed())  # one sort for both percentiles
        return {
            "cycles": self.cycles,
            "missed_windows": self.missed_windows,
            "frames_sent": self.frames_sent,
            "cycles_unsent": self.cycles_unsent,
            "holds": self.holds,
            "lateness_p50_ms": _nearest_rank(recent, 50) * 1e3,
            "lateness_p99_ms": _nearest_rank(recent, 99) * 1e3,
            "lateness_max_ms": self.max_lateness_s * 1e3,
            "lateness_max_cycle": self.max_lateness_cycle,
            "lateness_max_at_s": round(self.max_lateness_at_s, 4),
            "missed_last_at_s": round(self.last_missed_at_s, 4),
            "grid_origin_s": round(self.grid_origin_s, 6),
        }


def _nearest_rank(ordered: list[float], q: float) -> float:
    """The nearest-rank percentile (q in [0, 100]) of sorted values; 0.0 of none."""
    if not ordered:
        return 0.0
    return ordered[max(1, math.ceil(q / 100.0 * len(ordered))) - 1]


class ServoScheduler:
    """Absolute-deadline servo cycles on a ``Clock``; see the module docstring."""

    def __init__(
        self,
        link: ServoLink,
        limits: ChannelLimits,
        clock: Clock,
        *,
        period_s: float = 0.020,
        stale_after_s: float = 0.100,
        on_cycle: Callable[[CycleReport], None] | None = None,
    ) -> None:
        if period_s <= 0 or stale_after_s <= 0:
            raise ValueError("period_s and stale_after_s must be positive")
        self._link = link
        self._limits = limits.in_order()
        self._clock = clock
        self.period_s = period_s
        self.stale_after_s = stale_after_s
        self._on_cycle = on_cycle
        self._setpoints: list[Latest[float]] = [Latest(clock) for _ in Channel]
        self._mode = Mode.TRACK
        self._pose_us: list[float] = [float(lim.park_pulse_us) for lim in self._limits]
        self._output_us: list[float] | None = None
        self._session = 0
        self._cycle = 0
        self.stats = SchedulerStats()

    # --- intents (from the controller, the API) -------------------------------------
    def set_target_us(self, channel: Channel, pulse_us: float, t_s: float | None = None) -> None:
        """The newest wanted pulse of a channel (replaces any older one)."""
        self._mode = Mode.TRACK
        self._setpoints[channel].put(float(pulse_us), t_s)

    def set_target_steps(self, channel: Channel, steps: float, t_s: float | None = None) -> None:
        """The newest wanted position in servo steps from centre (1 step = 1 processed px)."""
        self.set_target_us(channel, steps_to_us(self._limits[channel], steps), t_s)

    def go_to(self, mode: ParkMode) -> None:
        """Ramp every channel to its park (or centre) pulse until the next setpoint."""
        self._mode = Mode.POSE
        if mode == ParkMode.PARK:
            self._pose_us = [float(lim.park_pulse_us) for lim in self._limits]
        else:
            self._pose_us = [(lim.min_pulse_us + lim.max_pulse_us) / 2.0 for lim in self._limits]

    def commanded_us(self) -> tuple[float, ...] | None:
        """What the last cycle sent (before rounding), or None before the first."""
        return None if self._output_us is None else tuple(self._output_us)

    # --- the cycle ----------------------------------------------------------------
    def _resync_outputs(self) -> bool:
        """Adopt the PIC's reported positions when the link started a new session."""
        session = self._link.session
        if session == self._session and self._output_us is not None:
            return True
        status = self._link.status()
        if session == 0 or status is None:
            return False
        self._output_us = [float(p) for p in status.value.pulse_us]
        self._session = session
        return True

    def _targets(self, output_us: list[float]) -> tuple[list[float], tuple[bool, ...]]:
        if self._mode == Mode.POSE:
            return list(self._pose_us), (False,) * len(output_us)
        targets, held = [], []
        for channel, current in enumerate(output_us):
            item = self._setpoints[channel].peek(max_age_s=self.stale_after_s)
            targets.append(current if item is None else item.value)
            held.append(item is None)
        return targets, tuple(held)

    def step(self, deadline_s: float, missed_windows: int = 0) -> CycleReport:
        """Run one cycle due at ``deadline_s`` now (``run`` calls this on time)."""
        self._cycle += 1
        lateness_s = self._clock.now_s() - deadline_s
        sent, held, pulses = False, (True,) * len(self._limits), None
        if self._resync_outputs() and self._output_us is not None:
            targets, held = self._targets(self._output_us)
            self._output_us = [
                slew_limit(prev, clamp_us(lim, target), lim.max_slew_us)
                for prev, target, lim in zip(self._output_us, targets, self._limits, strict=True)
            ]
            a, b, c, d, e = (round(v) for v in self._output_us)
            pulses = (a, b, c, d, e)
            sent = self._link.send_cycle(pulses, self._cycle & 0xFFFF)
        report = CycleReport(
            self._cycle, deadline_s, lateness_s, missed_windows, sent, held, pulses
        )
        self.stats.record(report)
        if self._on_cycle is not None:
            self._on_cycle(report)
        return report

    async def run(self) -> None:
        """Cycle forever on absolute deadlines ``t0 + k·period``; a late wake-up that slept
        through whole windows counts them as missed and skips to the next future one."""
        t0_s = self._clock.now_s()
        self.stats.grid_origin_s = t0_s
        k = 1
        while True:
            deadline_s = t0_s + k * self.period_s
            await self._clock.sleep_until(deadline_s)
            missed = int((self._clock.now_s() - deadline_s) // self.period_s)
            self.step(deadline_s, missed)
            k += 1 + missed
