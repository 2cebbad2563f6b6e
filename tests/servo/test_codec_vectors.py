"""The Python codec against the golden vectors of firmware_proto/vectors/ (the same files
the C reference test reads)."""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path
from typing import Any

import pytest

from alice.servo.codec import FrameDecoder, Malformed, crc16, encode, parse
from alice.servo.protocol import MESSAGE_CLASSES, MsgType, Status, unpack

VECTOR_DIR = Path(__file__).resolve().parents[2] / "firmware_proto" / "vectors"
FILES = ("host_to_pic.json", "pic_to_host.json", "errors.json")


def _vectors() -> list[Any]:
    out = []
    for name in FILES:
        doc = json.loads((VECTOR_DIR / name).read_text(encoding="utf-8"))
        out += [pytest.param(v, id=f"{name}:{v['name']}") for v in doc["vectors"]]
    return out


def _fields(message: object) -> dict[str, Any]:
    return {
        k: list(v) if isinstance(v, tuple) else v for k, v in dataclasses.asdict(message).items()
    }


def _check_decoded(decoder: FrameDecoder, frames: list[Any], vector: dict[str, Any]) -> None:
    assert len(frames) == len(vector["frames"])
    for frame, want in zip(frames, vector["frames"], strict=True):
        assert frame.seq == want["seq"]
        assert frame.type_code == want["type_code"]
        message = parse(frame)
        if "message_error" in want:
            assert isinstance(message, Malformed)
            assert message.error.name == want["message_error"]
        else:
            assert not isinstance(message, Malformed)
            assert MsgType(message.TYPE).name == want["type"]
            assert _fields(message) == want["fields"]
    counters = decoder.counters
    assert {
        "crc_errors": counters.crc_errors,
        "length_errors": counters.length_errors,
        "resyncs": counters.resyncs,
    } == vector["counters"]
    assert decoder.pending_bytes == vector["pending_bytes"]


@pytest.mark.parametrize("vector", _vectors())
def test_decode_whole(vector: dict[str, Any]) -> None:
    decoder = FrameDecoder()
    frames = decoder.feed(bytes.fromhex(vector["hex"]))
    _check_decoded(decoder, frames, vector)


@pytest.mark.parametrize("vector", _vectors())
def test_decode_byte_by_byte(vector: dict[str, Any]) -> None:
    decoder = FrameDecoder()
    frames = []
    for byte in bytes.fromhex(vector["hex"]):
        frames += decoder.feed(bytes([byte]))
    _check_decoded(decoder, frames, vector)


@pytest.mark.parametrize("vector", [v for v in _vectors() if v.values[0]["encode"]])
def test_encode(vector: dict[str, Any]) -> None:
    want = vector["frames"][0]
    cls = MESSAGE_CLASSES[want["type_code"]]
    fields = {k: tuple(v) if isinstance(v, list) else v for k, v in want["fields"].items()}
    message = cls(**fields)
    assert encode(message, want["seq"]).hex() == vector["hex"]


def test_crc_check_value() -> None:
    # the catalogued check value of CRC-16/CCITT-FALSE
    assert crc16(b"123456789") == 0x29B1


def test_status_layout_by_hand() -> None:
    # STATUS payload from SPEC §4 laid out byte by byte: host_cycle=0x0102, pulses 1500
    # (0x05DC) x5, moving=0b101, fault=1, watchdog=2, crc_errors=3, resyncs=4, seq_gaps=5
    payload = bytes.fromhex("0201" + "dc05" * 5 + "05" + "01" + "02" + "0300" + "0400" + "0500")
    message = unpack(MsgType.STATUS, payload)
    assert message == Status(0x0102, (1500,) * 5, 0b101, 1, 2, 3, 4, 5)
    assert message.pack() == payload
