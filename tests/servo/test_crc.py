"""The codec's CRC against a bit-wise implementation of firmware_proto/SPEC.md's definition."""

from __future__ import annotations

from hypothesis import given
from hypothesis import strategies as st

from alice.servo.codec import crc16


def crc16_bitwise(data: bytes, crc: int = 0xFFFF) -> int:
    """CRC-16/CCITT-FALSE one bit at a time, as the PIC computes it (no table)."""
    for byte in data:
        crc ^= byte << 8
        for _ in range(8):
            crc = ((crc << 1) ^ 0x1021) if crc & 0x8000 else crc << 1
            crc &= 0xFFFF
    return crc


@given(st.binary(max_size=64), st.integers(0, 0xFFFF))
def test_crc16_is_ccitt_false(data: bytes, start: int) -> None:
    assert crc16(data, start) == crc16_bitwise(data, start)


@given(st.binary(max_size=40), st.binary(max_size=40))
def test_crc16_continues_across_chunks(head: bytes, tail: bytes) -> None:
    assert crc16(tail, crc16(head)) == crc16(head + tail)


def test_crc16_accepts_every_buffer_type() -> None:
    data = b"\xa5\x04\x01\x10abcd"
    assert crc16(bytearray(data)) == crc16(memoryview(data)) == crc16_bitwise(data)
