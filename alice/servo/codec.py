"""Sans-IO framing of the PIC link (firmware_proto/SPEC.md §2): bytes in, frames out.

``encode`` builds one frame; ``FrameDecoder`` is the streaming decoder every receiver
uses. It never raises on line noise: it resynchronises on the next SOF and counts what it
threw away. ``parse`` turns a CRC-valid frame into a message, or into a ``Malformed``
naming the NACK code the receiver should answer with.
"""

from __future__ import annotations

import binascii
import struct
from dataclasses import dataclass

from alice.servo.protocol import MESSAGE_CLASSES, Message, NackCode, unpack

SOF = 0xA5
MAX_PAYLOAD = 32
OVERHEAD = 6
MAX_FRAME = OVERHEAD + MAX_PAYLOAD
_COUNTER_MOD = 1 << 16


def crc16(data: bytes | bytearray | memoryview, crc: int = 0xFFFF) -> int:
    """CRC-16/CCITT-FALSE (poly 0x1021, init 0xFFFF, no reflection, no final XOR).

    ``binascii.crc_hqx`` is exactly this CRC, in C: a Python byte loop cost the daemon and
    the virtual PIC ~2 % of their interpreter time (tests/servo/test_crc.py checks it
    against a bit-wise implementation of the SPEC's definition).
    """
    return binascii.crc_hqx(data, crc)


def encode_raw(seq: int, type_code: int, payload: bytes) -> bytes:
    """One frame around ``payload``; raises ``ValueError`` for a payload over the limit."""
    if len(payload) > MAX_PAYLOAD:
        raise ValueError(f"payload of {len(payload)} bytes exceeds the {MAX_PAYLOAD}-byte limit")
    body = bytes((len(payload), seq & 0xFF, type_code & 0xFF)) + payload
    return bytes((SOF,)) + body + struct.pack("<H", crc16(body))


def encode(message: Message, seq: int) -> bytes:
    """The frame carrying ``message`` with sequence number ``seq`` (mod 256)."""
    return encode_raw(seq, message.TYPE, message.pack())


@dataclass(frozen=True, slots=True)
class RawFrame:
    """A CRC-valid frame: its sequence number, type code and payload."""

    seq: int
    type_code: int
    payload: bytes


@dataclass(frozen=True, slots=True)
class Malformed:
    """A CRC-valid frame whose type or length is wrong; ``error`` is the NACK to answer."""

    seq: int
    type_code: int
    error: NackCode


@dataclass(slots=True)
class DecoderCounters:
    """What the decoder threw away (16-bit wrapping, as the PIC reports them)."""

    crc_errors: int = 0
    length_errors: int = 0
    resyncs: int = 0
    frames: int = 0


class FrameDecoder:
    """Streaming decoder: ``feed`` any split of the byte stream, get the frames in it."""

    def __init__(self) -> None:
        self._buf = bytearray()
        self._aligned = True
        self.counters = DecoderCounters()

    @property
    def pending_bytes(self) -> int:
        """Bytes held while waiting for the rest of a candidate frame."""
        return len(self._buf)

    def _discard_first(self) -> None:
        del self._buf[0]
        if self._aligned:
            self._aligned = False
            self.counters.resyncs = (self.counters.resyncs + 1) % _COUNTER_MOD

    def feed(self, data: bytes | bytearray | memoryview) -> list[RawFrame]:
        """Add received bytes; return every frame completed by them, in order."""
        self._buf += data
        out: list[RawFrame] = []
        buf = self._buf
        while buf:
            if buf[0] != SOF:
                sof = buf.find(SOF)
                cut = len(buf) if sof < 0 else sof
                self._discard_first()
                del buf[: cut - 1]
                continue
            if len(buf) < 2:
                break
            length = buf[1]
            if length > MAX_PAYLOAD:
                self.counters.length_errors = (self.counters.length_errors + 1) % _COUNTER_MOD
                self._discard_first()
                continue
            end = OVERHEAD + length
            if len(buf) < end:
                break
            if crc16(buf[1 : end - 2]) != buf[end - 2] | (buf[end - 1] << 8):
                self.counters.crc_errors = (self.counters.crc_errors + 1) % _COUNTER_MOD
                self._discard_first()
                continue
            out.append(RawFrame(buf[2], buf[3], bytes(buf[4 : end - 2])))
            del buf[:end]
            self._aligned = True
            self.counters.frames += 1
        return out


def parse(frame: RawFrame) -> Message | Malformed:
    """The message in a CRC-valid frame, or why it cannot be one (SPEC §2 message check)."""
    cls = MESSAGE_CLASSES.get(frame.type_code)
    if cls is None:
        return Malformed(frame.seq, frame.type_code, NackCode.UNKNOWN_TYPE)
    if len(frame.payload) != cls.payload_len():
        return Malformed(frame.seq, frame.type_code, NackCode.BAD_LENGTH)
    return unpack(frame.type_code, frame.payload)
