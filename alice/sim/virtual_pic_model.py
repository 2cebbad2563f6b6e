"""The PIC's behaviour (firmware_proto/SPEC.md §5) as a sans-IO state machine.

Bytes and the time in, reply bytes out: servo outputs that slew toward their targets once
per 20 ms refresh, a physical servo position that follows the output at the servo's
speed, the watchdog that parks and latches a fault, and the receive counters the STATUS
reports. ``VirtualPic`` runs it behind a pseudo-terminal; tests can drive it directly.
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass

from alice.servo.codec import FrameDecoder, Malformed, encode, parse
from alice.servo.limits import slew_limit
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

REFRESH_S = 0.020
DEFAULT_WATCHDOG_MS = 250
_MAX_CATCH_UP_REFRESHES = 50


@dataclass(slots=True)
class ChannelState:
    min_pulse_us: int = 1000
    max_pulse_us: int = 2000
    park_pulse_us: int = 1500
    max_slew_us: int = 10
    target_us: float = 1500.0
    output_us: float = 1500.0
    position_us: float = 1500.0


@dataclass(frozen=True, slots=True)
class PicSnapshot:
    """A consistent copy of what the PIC is doing (for tests, telemetry, the sim camera)."""

    positions_us: tuple[float, ...]
    targets_us: tuple[float, ...]
    fault: FaultCode
    watchdog: WatchdogState
    watchdog_ms: int
    crc_errors: int
    resyncs: int
    seq_gaps: int
    frames_applied: int
    resets: int
    limits: tuple[tuple[int, int, int, int], ...]  # (min, max, park, max_slew) µs per channel


class PicModel:
    """One PIC: call ``receive`` with line bytes and ``advance`` with the time."""

    def __init__(self, now_s: float, servo_speed_us_per_s: float = 6000.0) -> None:
        self.servo_speed_us_per_s = servo_speed_us_per_s
        self.channels = [ChannelState() for _ in range(CHANNEL_COUNT)]
        self.applied_targets: deque[Pulses] = deque(maxlen=10_000)
        self.frames_applied = 0
        self.resets = -1
        self.reset(now_s, keep_positions=False)

    def reset(self, now_s: float, keep_positions: bool = True) -> list[bytes]:
        """Reboot: default limits and watchdog, fault RESET latched. The firmware reads
        each servo's position feedback and starts its output there (no jump); at first
        power-up (``keep_positions=False``) everything starts at park."""
        positions = [ch.position_us for ch in self.channels]
        self.channels = [ChannelState() for _ in range(CHANNEL_COUNT)]
        if keep_positions:
            for ch, position in zip(self.channels, positions, strict=True):
                ch.position_us = ch.output_us = ch.target_us = position
        self.decoder = FrameDecoder()
        self.watchdog_ms = DEFAULT_WATCHDOG_MS
        self.watchdog = WatchdogState.DISARMED
        self.fault = FaultCode.RESET
        self.last_valid_rx_s = now_s
        self.next_refresh_s = now_s + REFRESH_S
        self.last_seq: int | None = None
        self.seq_gaps = 0
        self.own_seq = 0
        self.resets += 1
        return [self._unsolicited(FaultReport(FaultCode.RESET, NO_DETAIL))]

    # --- time -------------------------------------------------------------------------
    def advance(self, now_s: float) -> list[bytes]:
        """Run the refreshes due by ``now_s`` and the watchdog; returns frames to send."""
        out: list[bytes] = []
        if (
            self.watchdog == WatchdogState.ARMED
            and now_s - self.last_valid_rx_s > self.watchdog_ms / 1e3
        ):
            self._trip()
            out.append(self._unsolicited(FaultReport(FaultCode.WATCHDOG, NO_DETAIL)))
        done = 0
        while self.next_refresh_s <= now_s:
            if done == _MAX_CATCH_UP_REFRESHES:
                self.next_refresh_s = now_s + REFRESH_S
                break
            self._refresh()
            self.next_refresh_s += REFRESH_S
            done += 1
        return out

    def next_event_s(self) -> float:
        """When ``advance`` next has something to do (a refresh or the watchdog)."""
        due_s = self.next_refresh_s
        if self.watchdog == WatchdogState.ARMED:
            due_s = min(due_s, self.last_valid_rx_s + self.watchdog_ms / 1e3 + 1e-4)
        return due_s

    def _refresh(self) -> None:
        servo_step_us = self.servo_speed_us_per_s * REFRESH_S
        for ch in self.channels:
            stepped_us = slew_limit(ch.output_us, ch.target_us, ch.max_slew_us)
            ch.output_us = min(max(stepped_us, ch.min_pulse_us), ch.max_pulse_us)
            ch.position_us = slew_limit(ch.position_us, ch.output_us, servo_step_us)

    def _trip(self) -> None:
        for ch in self.channels:
            ch.target_us = float(ch.park_pulse_us)
        self.fault = FaultCode.WATCHDOG
        self.watchdog = WatchdogState.TRIPPED

    # --- bytes --------------------------------------------------------------------------
    def receive(self, data: bytes, now_s: float) -> list[bytes]:
        """Decode received bytes, act on every valid frame, return the replies."""
        out: list[bytes] = []
        for frame in self.decoder.feed(data):
            self.last_valid_rx_s = now_s
            if self.watchdog == WatchdogState.DISARMED:
                self.watchdog = WatchdogState.ARMED
            if self.last_seq is not None:
                self.seq_gaps = (self.seq_gaps + ((frame.seq - self.last_seq - 1) & 0xFF)) & 0xFFFF
            self.last_seq = frame.seq
            message = parse(frame)
            if isinstance(message, Malformed):
                reply: Message | None = Nack(frame.type_code, message.error, NO_DETAIL)
            elif message.TYPE >= 0x80:
                reply = Nack(frame.type_code, NackCode.UNKNOWN_TYPE, NO_DETAIL)
            else:
                reply = self._handle(message)
            if reply is not None:
                out.append(encode(reply, frame.seq))
        return out

    def _unsolicited(self, message: Message) -> bytes:
        self.own_seq = (self.own_seq + 1) & 0xFF
        return encode(message, self.own_seq)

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
            for ch in self.channels:
                ch.target_us = ch.output_us
            return Ack(MsgType.CLEAR_FAULT)
        if isinstance(message, SetWatchdog):
            if not 20 <= message.timeout_ms <= 10_000:
                return Nack(MsgType.SET_WATCHDOG, NackCode.BAD_VALUE, NO_DETAIL)
            self.watchdog_ms = message.timeout_ms
            return Ack(MsgType.SET_WATCHDOG)
        return Nack(message.TYPE, NackCode.UNKNOWN_TYPE, NO_DETAIL)

    def _set_targets(self, pulse_us: Pulses) -> Message | None:
        if self.fault != FaultCode.NONE:
            return Nack(MsgType.SET_TARGETS, NackCode.FAULT_LATCHED, NO_DETAIL)
        for index, (ch, pulse) in enumerate(zip(self.channels, pulse_us, strict=True)):
            if not ch.min_pulse_us <= pulse <= ch.max_pulse_us:
                return Nack(MsgType.SET_TARGETS, NackCode.OUT_OF_RANGE, index)
        for ch, pulse in zip(self.channels, pulse_us, strict=True):
            ch.target_us = float(pulse)
        self.applied_targets.append(pulse_us)
        self.frames_applied += 1
        return None

    def _set_limits(self, m: SetLimits) -> Message:
        if m.channel >= CHANNEL_COUNT:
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
                ch.target_us = float(ch.park_pulse_us)
            else:
                ch.target_us = (ch.min_pulse_us + ch.max_pulse_us) / 2.0
        return Ack(MsgType.PARK)

    def status(self, host_cycle: int) -> Status:
        a, b, c, d, e = (round(ch.position_us) for ch in self.channels)
        moving = 0
        for index, ch in enumerate(self.channels):
            if abs(ch.position_us - ch.target_us) >= 0.5:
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
            positions_us=tuple(ch.position_us for ch in self.channels),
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
        )
