"""The PIC's behaviour (firmware_proto/SPEC.md §5) as a sans-IO state machine.

Bytes and the time in, reply bytes out: output pulses that slew toward their targets once
per 20 ms refresh, the watchdog that parks and latches a fault, and the receive counters
the STATUS reports. It is the same algorithm as ``firmware_proto/c/alice_pic.c`` (integer
microseconds throughout), and both pass the scenarios of ``vectors/pic_scenarios.json``.

Beside the PIC it simulates the hobby servos it drives (``servo_positions_us``): each one
follows its output pulse at ``servo_speed_us_per_s``. The PIC never reads them — STATUS
reports the pulse it drives — except once at boot, as the measured position (§5). The
simulated camera looks through them. ``VirtualPic`` runs this behind a pseudo-terminal.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

from alice.ring import IntRowRing
from alice.servo.codec import FrameDecoder, Malformed, encode, parse
from alice.servo.protocol import (
    CHANNEL_COUNT,
    HARDWARE_MAX_PULSE_US,
    HARDWARE_MIN_PULSE_US,
    NO_DETAIL,
    PROTOCOL_VERSION,
    Ack,
    ClearFault,
    FaultCode,
    FaultReport,
    Heartbeat,
    Hello,
    HelloReply,
    Message,
    MsgType,
    Nack,
    NackCode,
    Park,
    ParkMode,
    Pulses,
    SetLimits,
    SetTargets,
    SetWatchdog,
    Status,
    WatchdogState,
)

REFRESH_US = 20_000
REFRESH_S = REFRESH_US / 1e6
DEFAULT_WATCHDOG_MS = 250
FIRST_POWER_UP_US = 1500  # where the servos are at first power-up: the default park
WATCHDOG_WAKE_US = 100  # next_event_s() wakes this long after the timeout (never early)
MAX_CATCH_UP_REFRESHES = 50  # a caller that was away longer restarts the refresh grid
HOST_TYPES = frozenset(t for t in MsgType if t < 0x80)


def to_us(now_s: float) -> int:
    """The PIC's clock: integer microseconds (the C reference takes the same numbers)."""
    return round(now_s * 1_000_000)


def _step(current: int, target: int, max_step: int) -> int:
    return current + max(-max_step, min(max_step, target - current))


@dataclass(slots=True)
class ChannelState:
    """One channel as the PIC holds it: limits, target and the output pulse it drives."""

    min_pulse_us: int = 1000
    max_pulse_us: int = 2000
    park_pulse_us: int = 1500
    max_slew_us: int = 10
    target_us: int = FIRST_POWER_UP_US
    output_us: int = FIRST_POWER_UP_US


@dataclass(frozen=True, slots=True)
class PicSnapshot:
    """A consistent copy of what the PIC is doing (for tests, telemetry, the sim camera)."""

    positions_us: tuple[float, ...]  # the simulated servos' physical positions
    outputs_us: tuple[int, ...]  # the pulses the PIC drives (what STATUS reports)
    targets_us: tuple[int, ...]
    fault: FaultCode
    watchdog: WatchdogState
    watchdog_ms: int
    crc_errors: int
    resyncs: int
    seq_gaps: int
    frames_applied: int
    resets: int
    limits: tuple[tuple[int, int, int, int], ...]  # (min, max, park, max_slew) µs per channel
    next_refresh_s: float = 0.0  # when the next 20 ms refresh falls (the PIC's clock)


class PicModel:
    """One PIC and its servos: call ``receive`` with line bytes and ``advance`` with the time."""

    def __init__(self, now_s: float, servo_speed_us_per_s: float = 6000.0) -> None:
        self.servo_speed_us_per_s = servo_speed_us_per_s
        self.servo_positions_us = [float(FIRST_POWER_UP_US)] * CHANNEL_COUNT
        # the newest 10 000 (200 s at 50 Hz) as unboxed ints: fixed memory from the start
        self.applied_targets = IntRowRing(10_000, CHANNEL_COUNT)
        self.frames_applied = 0
        self.resets = -1
        self.boot(now_s, (FIRST_POWER_UP_US,) * CHANNEL_COUNT)

    def reset(self, now_s: float) -> list[bytes]:
        """Reboot mid-run: the PIC measures where each servo is and starts there."""
        return self.boot(now_s, [round(p) for p in self.servo_positions_us])

    def boot(self, now_s: float, measured_us: Sequence[int]) -> list[bytes]:
        """SPEC §5 boot: RAM cleared (counters 0, FAULT SEQ 0), default limits and watchdog,
        fault RESET latched, and every target and output at the measured position clamped
        to the hardware range only (the boot hold: a reboot never moves a servo, even one
        outside the default limits). Returns the FAULT(RESET) frame the PIC sends."""
        self.channels = [ChannelState() for _ in range(CHANNEL_COUNT)]
        for ch, measured in zip(self.channels, measured_us, strict=True):
            held = min(max(int(measured), HARDWARE_MIN_PULSE_US), HARDWARE_MAX_PULSE_US)
            ch.target_us = ch.output_us = held
        now_us = to_us(now_s)
        self.decoder = FrameDecoder()
        self.watchdog_ms = DEFAULT_WATCHDOG_MS
        self.watchdog = WatchdogState.DISARMED
        self.fault = FaultCode.RESET
        self.last_valid_rx_us = now_us
        self.next_refresh_us = now_us + REFRESH_US
        self.last_seq: int | None = None
        self.seq_gaps = 0
        self.own_seq = 0
        self.resets += 1
        return [self._unsolicited(FaultReport(FaultCode.RESET, NO_DETAIL))]

    # --- time -------------------------------------------------------------------------
    def advance(self, now_s: float) -> list[bytes]:
        """Run the PIC's clock to ``now_s``, in time order: every 20 ms refresh due at or
        before ``now_s``, each after the watchdog check at its instant, then the watchdog
        check at ``now_s`` (a late caller sees what a PIC ticking every µs would have done).
        Returns the frames to send."""
        now_us = to_us(now_s)
        out: list[bytes] = []
        done = 0
        while self.next_refresh_us <= now_us:
            if done == MAX_CATCH_UP_REFRESHES:
                self.next_refresh_us = now_us + REFRESH_US
                break
            out += self._check_watchdog(self.next_refresh_us)
            self._refresh()
            self.next_refresh_us += REFRESH_US
            done += 1
        out += self._check_watchdog(now_us)
        return out

    def _check_watchdog(self, now_us: int) -> list[bytes]:
        if (
            self.watchdog != WatchdogState.ARMED
            or now_us - self.last_valid_rx_us <= self.watchdog_ms * 1000
        ):
            return []
        self._trip()
        return [self._unsolicited(FaultReport(FaultCode.WATCHDOG, NO_DETAIL))]

    def next_event_s(self) -> float:
        """When ``advance`` next has something to do (a refresh or the watchdog)."""
        due_us = self.next_refresh_us
        if self.watchdog == WatchdogState.ARMED:
            timeout_us = self.last_valid_rx_us + self.watchdog_ms * 1000 + WATCHDOG_WAKE_US
            due_us = min(due_us, timeout_us)
        return due_us / 1e6

    def _refresh(self) -> None:
        servo_step_us = self.servo_speed_us_per_s * REFRESH_S
        for index, ch in enumerate(self.channels):
            ch.output_us = _step(ch.output_us, ch.target_us, ch.max_slew_us)
            position = self.servo_positions_us[index]
            delta = max(-servo_step_us, min(servo_step_us, ch.output_us - position))
            self.servo_positions_us[index] = position + delta

    def _trip(self) -> None:
        for ch in self.channels:
            ch.target_us = ch.park_pulse_us
        self.fault = FaultCode.WATCHDOG
        self.watchdog = WatchdogState.TRIPPED

    # --- bytes --------------------------------------------------------------------------
    def receive(self, data: bytes, now_s: float) -> list[bytes]:
        """Decode received bytes, act on every valid frame, return the replies."""
        now_us = to_us(now_s)
        out: list[bytes] = []
        for frame in self.decoder.feed(data):
            self.last_valid_rx_us = now_us
            if self.watchdog == WatchdogState.DISARMED:
                self.watchdog = WatchdogState.ARMED
            if self.last_seq is not None:
                lost = (frame.seq - self.last_seq - 1) & 0xFF
                if lost != 0xFF:  # 255 is a repeated SEQ: a duplicate, nothing lost
                    self.seq_gaps = (self.seq_gaps + lost) & 0xFFFF
            self.last_seq = frame.seq
            reply: Message | None
            if frame.type_code not in HOST_TYPES:
                reply = Nack(frame.type_code, NackCode.UNKNOWN_TYPE, NO_DETAIL)
            else:
                message = parse(frame)
                if isinstance(message, Malformed):
                    reply = Nack(frame.type_code, message.error, NO_DETAIL)
                else:
                    reply = self._handle(message)
            if reply is not None:
                out.append(encode(reply, frame.seq))
        return out

    def _unsolicited(self, message: Message) -> bytes:
        frame = encode(message, self.own_seq)
        self.own_seq = (self.own_seq + 1) & 0xFF
        return frame

    def _handle(self, message: Message) -> Message | None:
        if isinstance(message, SetTargets):
            return self._set_targets(message.pulse_us)
        if isinstance(message, Heartbeat):
            return self.status(message.host_cycle)
        if isinstance(message, Hello):
            if message.version != PROTOCOL_VERSION:
                return Nack(MsgType.HELLO, NackCode.BAD_VERSION, NO_DETAIL)
            return HelloReply(PROTOCOL_VERSION, CHANNEL_COUNT, self.watchdog_ms, self.fault)
        if isinstance(message, SetLimits):
            return self._set_limits(message)
        if isinstance(message, Park):
            return self._park(message.mode)
        if isinstance(message, ClearFault):
            self.fault = FaultCode.NONE
            self.watchdog = WatchdogState.ARMED
            for ch in self.channels:  # any ramp (park, watchdog) stops where it is
                ch.target_us = ch.output_us
            return Ack(MsgType.CLEAR_FAULT)
        if isinstance(message, SetWatchdog):
            if not 20 <= message.timeout_ms <= 10_000:
                return Nack(MsgType.SET_WATCHDOG, NackCode.BAD_VALUE, NO_DETAIL)
            self.watchdog_ms = message.timeout_ms
            return Ack(MsgType.SET_WATCHDOG)
        return Nack(message.TYPE, NackCode.UNKNOWN_TYPE, NO_DETAIL)

    def _set_targets(self, pulse_us: Pulses) -> Message | None:
        if self.fault != FaultCode.NONE:  # checked before the values: nothing is looked at
            return Nack(MsgType.SET_TARGETS, NackCode.FAULT_LATCHED, NO_DETAIL)
        for index, (ch, pulse) in enumerate(zip(self.channels, pulse_us, strict=True)):
            if not ch.min_pulse_us <= pulse <= ch.max_pulse_us:
                return Nack(MsgType.SET_TARGETS, NackCode.OUT_OF_RANGE, index)
        for ch, pulse in zip(self.channels, pulse_us, strict=True):
            ch.target_us = pulse
        self.applied_targets.append(pulse_us)
        self.frames_applied += 1
        return None

    def _set_limits(self, m: SetLimits) -> Message:
        if m.channel >= CHANNEL_COUNT:  # checked before the values; detail = channel byte
            return Nack(MsgType.SET_LIMITS, NackCode.BAD_CHANNEL, m.channel)
        valid = (
            HARDWARE_MIN_PULSE_US <= m.min_pulse_us < m.max_pulse_us <= HARDWARE_MAX_PULSE_US
            and m.min_pulse_us <= m.park_pulse_us <= m.max_pulse_us
            and 1 <= m.max_slew_us <= 2000
        )
        if not valid:
            return Nack(MsgType.SET_LIMITS, NackCode.BAD_VALUE, m.channel)
        ch = self.channels[m.channel]
        ch.min_pulse_us, ch.max_pulse_us = m.min_pulse_us, m.max_pulse_us
        ch.park_pulse_us, ch.max_slew_us = m.park_pulse_us, m.max_slew_us
        ch.target_us = min(max(ch.target_us, ch.min_pulse_us), ch.max_pulse_us)
        ch.output_us = min(max(ch.output_us, ch.min_pulse_us), ch.max_pulse_us)
        return Ack(MsgType.SET_LIMITS)

    def _park(self, mode: int) -> Message:
        if mode not in (ParkMode.PARK, ParkMode.CENTRE):
            return Nack(MsgType.PARK, NackCode.BAD_VALUE, NO_DETAIL)
        for ch in self.channels:
            if mode == ParkMode.PARK:
                ch.target_us = ch.park_pulse_us
            else:  # an odd sum rounds down, as the firmware's integer division does
                ch.target_us = (ch.min_pulse_us + ch.max_pulse_us) // 2
        return Ack(MsgType.PARK)

    def status(self, host_cycle: int) -> Status:
        a, b, c, d, e = (ch.output_us for ch in self.channels)
        moving = 0
        for index, ch in enumerate(self.channels):
            if ch.output_us != ch.target_us:
                moving |= 1 << index
        counters = self.decoder.counters
        return Status(
            host_cycle & 0xFFFF,
            (a, b, c, d, e),
            moving,
            self.fault,
            self.watchdog,
            counters.crc_errors,
            counters.resyncs,
            self.seq_gaps,
        )

    def snapshot(self) -> PicSnapshot:
        counters = self.decoder.counters
        return PicSnapshot(
            positions_us=tuple(self.servo_positions_us),
            outputs_us=tuple(ch.output_us for ch in self.channels),
            targets_us=tuple(ch.target_us for ch in self.channels),
            fault=self.fault,
            watchdog=self.watchdog,
            watchdog_ms=self.watchdog_ms,
            crc_errors=counters.crc_errors,
            resyncs=counters.resyncs,
            seq_gaps=self.seq_gaps,
            frames_applied=self.frames_applied,
            resets=self.resets,
            limits=tuple(
                (ch.min_pulse_us, ch.max_pulse_us, ch.park_pulse_us, ch.max_slew_us)
                for ch in self.channels
            ),
            next_refresh_s=self.next_refresh_us / 1e6,
        )
