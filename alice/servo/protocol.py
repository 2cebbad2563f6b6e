"""The PIC link's messages and codes (firmware_proto/SPEC.md §4), as typed values.

Each message is a frozen dataclass with its TYPE code and its payload layout (a
little-endian ``struct`` format); ``pack``/``unpack`` turn it into payload bytes and back.
Framing (SOF, LEN, SEQ, CRC) lives in ``alice.servo.codec``.
"""

from __future__ import annotations

import struct
from dataclasses import dataclass
from enum import IntEnum
from typing import ClassVar

PROTOCOL_VERSION = 1
CHANNEL_COUNT = 5
NO_DETAIL = 0xFF
HARDWARE_MIN_PULSE_US = 500
HARDWARE_MAX_PULSE_US = 2500


class Channel(IntEnum):
    PAN = 0
    TILT = 1
    GRIP_LEFT = 2
    GRIP_RIGHT = 3
    DRIVE = 4


class MsgType(IntEnum):
    HELLO = 0x01
    SET_TARGETS = 0x02
    SET_LIMITS = 0x03
    HEARTBEAT = 0x04
    PARK = 0x05
    CLEAR_FAULT = 0x06
    SET_WATCHDOG = 0x07
    HELLO_REPLY = 0x81
    STATUS = 0x82
    ACK = 0x83
    NACK = 0x84
    FAULT = 0x85


class NackCode(IntEnum):
    UNKNOWN_TYPE = 1
    BAD_LENGTH = 2
    BAD_VERSION = 3
    BAD_CHANNEL = 4
    OUT_OF_RANGE = 5
    FAULT_LATCHED = 6
    BAD_VALUE = 7


class FaultCode(IntEnum):
    NONE = 0
    WATCHDOG = 1
    RESET = 2


class WatchdogState(IntEnum):
    DISARMED = 0
    ARMED = 1
    TRIPPED = 2


class ParkMode(IntEnum):
    PARK = 0
    CENTRE = 1


Pulses = tuple[int, int, int, int, int]


class Message:
    """Base of every message: its TYPE and payload layout, and generic pack/unpack."""

    TYPE: ClassVar[MsgType]
    FORMAT: ClassVar[str]

    def pack(self) -> bytes:
        flat: list[int] = []
        for name in self.__dataclass_fields__:  # type: ignore[attr-defined]
            value = getattr(self, name)
            flat.extend(value if isinstance(value, tuple) else (value,))
        return struct.pack(self.FORMAT, *flat)

    @classmethod
    def payload_len(cls) -> int:
        return struct.calcsize(cls.FORMAT)


def _pulses(values: tuple[int, ...]) -> Pulses:
    a, b, c, d, e = values
    return (a, b, c, d, e)


@dataclass(frozen=True, slots=True)
class Hello(Message):
    TYPE = MsgType.HELLO
    FORMAT = "<B"
    version: int


@dataclass(frozen=True, slots=True)
class SetTargets(Message):
    TYPE = MsgType.SET_TARGETS
    FORMAT = "<5H"
    pulse_us: Pulses


@dataclass(frozen=True, slots=True)
class SetLimits(Message):
    TYPE = MsgType.SET_LIMITS
    FORMAT = "<BHHHH"
    channel: int
    min_pulse_us: int
    max_pulse_us: int
    park_pulse_us: int
    max_slew_us: int


@dataclass(frozen=True, slots=True)
class Heartbeat(Message):
    TYPE = MsgType.HEARTBEAT
    FORMAT = "<H"
    host_cycle: int


@dataclass(frozen=True, slots=True)
class Park(Message):
    TYPE = MsgType.PARK
    FORMAT = "<B"
    mode: int


@dataclass(frozen=True, slots=True)
class ClearFault(Message):
    TYPE = MsgType.CLEAR_FAULT
    FORMAT = "<"


@dataclass(frozen=True, slots=True)
class SetWatchdog(Message):
    TYPE = MsgType.SET_WATCHDOG
    FORMAT = "<H"
    timeout_ms: int


@dataclass(frozen=True, slots=True)
class HelloReply(Message):
    TYPE = MsgType.HELLO_REPLY
    FORMAT = "<BBHB"
    version: int
    channels: int
    watchdog_ms: int
    fault: int


@dataclass(frozen=True, slots=True)
class Status(Message):
    TYPE = MsgType.STATUS
    FORMAT = "<H5HBBBHHH"
    host_cycle: int
    pulse_us: Pulses
    moving: int
    fault: int
    watchdog: int
    crc_errors: int
    resyncs: int
    seq_gaps: int


@dataclass(frozen=True, slots=True)
class Ack(Message):
    TYPE = MsgType.ACK
    FORMAT = "<B"
    type: int


@dataclass(frozen=True, slots=True)
class Nack(Message):
    TYPE = MsgType.NACK
    FORMAT = "<BBB"
    type: int
    error: int
    detail: int


@dataclass(frozen=True, slots=True)
class FaultReport(Message):
    TYPE = MsgType.FAULT
    FORMAT = "<BB"
    fault: int
    detail: int


MESSAGE_CLASSES: dict[int, type[Message]] = {
    cls.TYPE: cls
    for cls in (
        Hello,
        SetTargets,
        SetLimits,
        Heartbeat,
        Park,
        ClearFault,
        SetWatchdog,
        HelloReply,
        Status,
        Ack,
        Nack,
        FaultReport,
    )
}


def unpack(type_code: int, payload: bytes) -> Message:
    """Build the message of ``type_code`` from a payload of exactly its length."""
    cls = MESSAGE_CLASSES[type_code]
    values = struct.unpack(cls.FORMAT, payload)
    if cls is SetTargets:
        return SetTargets(_pulses(values))
    if cls is Status:
        return Status(values[0], _pulses(values[1:6]), *values[6:])
    return cls(*values)
