"""Write the golden vectors of firmware_proto/SPEC.md (run: python3 generate.py).

Deliberately independent of alice/servo/ and of c/: the layouts below are typed in from
SPEC.md §4, the CRC is the standard library's ``binascii.crc_hqx`` (CRC-16/CCITT-FALSE
with initial value 0xFFFF), and the expected decoder counters of the error vectors are
worked out by hand from SPEC.md §2 (the reasoning is in each vector's description).
"""

from __future__ import annotations

import binascii
import json
import struct
from pathlib import Path
from typing import Any

SOF = 0xA5
HERE = Path(__file__).resolve().parent

# name -> (type code, [(field, struct code, count)])  — SPEC.md §4, little-endian
LAYOUT: dict[str, tuple[int, list[tuple[str, str, int]]]] = {
    "HELLO": (0x01, [("version", "B", 1)]),
    "SET_TARGETS": (0x02, [("pulse_us", "H", 5)]),
    "SET_LIMITS": (
        0x03,
        [
            ("channel", "B", 1),
            ("min_pulse_us", "H", 1),
            ("max_pulse_us", "H", 1),
            ("park_pulse_us", "H", 1),
            ("max_slew_us", "H", 1),
        ],
    ),
    "HEARTBEAT": (0x04, [("host_cycle", "H", 1)]),
    "PARK": (0x05, [("mode", "B", 1)]),
    "CLEAR_FAULT": (0x06, []),
    "SET_WATCHDOG": (0x07, [("timeout_ms", "H", 1)]),
    "HELLO_REPLY": (
        0x81,
        [("version", "B", 1), ("channels", "B", 1), ("watchdog_ms", "H", 1), ("fault", "B", 1)],
    ),
    "STATUS": (
        0x82,
        [
            ("host_cycle", "H", 1),
            ("pulse_us", "H", 5),
            ("moving", "B", 1),
            ("fault", "B", 1),
            ("watchdog", "B", 1),
            ("crc_errors", "H", 1),
            ("resyncs", "H", 1),
            ("seq_gaps", "H", 1),
        ],
    ),
    "ACK": (0x83, [("type", "B", 1)]),
    "NACK": (0x84, [("type", "B", 1), ("error", "B", 1), ("detail", "B", 1)]),
    "FAULT": (0x85, [("fault", "B", 1), ("detail", "B", 1)]),
}


def crc16(data: bytes) -> int:
    return binascii.crc_hqx(data, 0xFFFF)


def raw_frame(seq: int, type_code: int, payload: bytes) -> bytes:
    body = bytes([len(payload), seq, type_code]) + payload
    return bytes([SOF]) + body + struct.pack("<H", crc16(body))


def payload_of(name: str, fields: dict[str, Any]) -> bytes:
    _, layout = LAYOUT[name]
    out = b""
    for field, code, count in layout:
        values = fields[field] if count > 1 else [fields[field]]
        assert len(values) == count, (name, field)
        out += struct.pack("<" + code * count, *values)
    return out


def frame(name: str, seq: int, fields: dict[str, Any]) -> bytes:
    return raw_frame(seq, LAYOUT[name][0], payload_of(name, fields))


def expect(name: str, seq: int, fields: dict[str, Any]) -> dict[str, Any]:
    return {"seq": seq, "type": name, "type_code": LAYOUT[name][0], "fields": fields}


def counters(crc: int = 0, length: int = 0, resyncs: int = 0) -> dict[str, int]:
    return {"crc_errors": crc, "length_errors": length, "resyncs": resyncs}


def single(name: str, seq: int, fields: dict[str, Any], description: str) -> dict[str, Any]:
    data = frame(name, seq, fields)
    return {
        "name": f"{name.lower()}_seq{seq}",
        "description": description,
        "hex": data.hex(),
        "encode": True,
        "frames": [expect(name, seq, fields)],
        "counters": counters(),
        "pending_bytes": 0,
    }


def host_vectors() -> list[dict[str, Any]]:
    return [
        single("HELLO", 0, {"version": 1}, "handshake, protocol version 1"),
        single(
            "SET_TARGETS",
            1,
            {"pulse_us": [1500, 1500, 1000, 2000, 1500]},
            "pan/tilt centred, grips open/closed, drive stopped",
        ),
        single(
            "SET_TARGETS",
            255,
            {"pulse_us": [500, 2500, 1234, 1777, 1600]},
            "hardware range ends; SEQ 255 (wraps to 0 next)",
        ),
        single(
            "SET_LIMITS",
            2,
            {
                "channel": 0,
                "min_pulse_us": 900,
                "max_pulse_us": 2100,
                "park_pulse_us": 1500,
                "max_slew_us": 50,
            },
            "pan limits 900..2100 us, park 1500 us, 50 us per 20 ms cycle",
        ),
        single(
            "SET_LIMITS",
            3,
            {
                "channel": 4,
                "min_pulse_us": 1000,
                "max_pulse_us": 2000,
                "park_pulse_us": 1500,
                "max_slew_us": 2000,
            },
            "drive limits, slew effectively unlimited",
        ),
        single("HEARTBEAT", 4, {"host_cycle": 0}, "first cycle"),
        single("HEARTBEAT", 200, {"host_cycle": 65535}, "cycle counter at its wrap"),
        single("PARK", 5, {"mode": 0}, "park every channel"),
        single("PARK", 6, {"mode": 1}, "centre every channel"),
        single("CLEAR_FAULT", 7, {}, "empty payload"),
        single("SET_WATCHDOG", 8, {"timeout_ms": 250}, "default watchdog"),
    ]


def pic_vectors() -> list[dict[str, Any]]:
    return [
        single(
            "HELLO_REPLY",
            0,
            {"version": 1, "channels": 5, "watchdog_ms": 250, "fault": 2},
            "reply to HELLO after a reboot: RESET latched",
        ),
        single(
            "STATUS",
            4,
            {
                "host_cycle": 4242,
                "pulse_us": [1510, 1490, 1000, 2000, 1500],
                "moving": 0b00011,
                "fault": 0,
                "watchdog": 1,
                "crc_errors": 3,
                "resyncs": 2,
                "seq_gaps": 1,
            },
            "pan and tilt still moving, watchdog armed, some receive errors",
        ),
        single(
            "STATUS",
            9,
            {
                "host_cycle": 7,
                "pulse_us": [1500, 1500, 1500, 1500, 1500],
                "moving": 0,
                "fault": 1,
                "watchdog": 2,
                "crc_errors": 65535,
                "resyncs": 0,
                "seq_gaps": 300,
            },
            "watchdog tripped and parked; crc_errors at its wrap",
        ),
        single("ACK", 2, {"type": 3}, "SET_LIMITS accepted"),
        single("NACK", 1, {"type": 2, "error": 5, "detail": 1}, "tilt target out of range"),
        single("NACK", 7, {"type": 2, "error": 6, "detail": 255}, "targets refused: fault latched"),
        single("FAULT", 0, {"fault": 1, "detail": 255}, "unsolicited watchdog fault report"),
    ]


def no_sof(data: bytes) -> bytes:
    assert SOF not in data, data.hex()
    return data


def stream(name: str, description: str, data: bytes, frames: list[dict[str, Any]],
           ctr: dict[str, int], pending: int = 0) -> dict[str, Any]:
    return {
        "name": name,
        "description": description,
        "hex": data.hex(),
        "encode": False,
        "frames": frames,
        "counters": ctr,
        "pending_bytes": pending,
    }


def error_vectors() -> list[dict[str, Any]]:
    hb_fields = {"host_cycle": 0x1234}
    hb = frame("HEARTBEAT", 16, hb_fields)
    hb2_fields = {"host_cycle": 0x1235}
    hb2 = frame("HEARTBEAT", 17, hb2_fields)
    st_fields = {"pulse_us": [1500, 1600, 1700, 1800, 1900]}
    st = frame("SET_TARGETS", 18, st_fields)
    no_sof(hb[1:] + hb2[1:] + st[1:])

    bad_crc = hb[:-1] + bytes([hb[-1] ^ 0x01])
    no_sof(bad_crc[1:])
    bad_payload = st[:6] + bytes([st[6] ^ 0x10]) + st[7:]
    no_sof(bad_payload[1:])
    false_sof = bytes([SOF, 0x03]) + hb
    trunc = st[:6] + hb + hb2
    # the 16-byte candidate starting at the truncated frame's SOF must fail its CRC
    assert crc16(trunc[1:14]) != struct.unpack("<H", trunc[14:16])[0]
    # the 9-byte candidate A5 03 | A5 02 10 04 34 | 12 <crc lo>: its CRC must not match
    assert crc16(false_sof[1:7]) != struct.unpack("<H", false_sof[7:9])[0]
    bad_len = raw_frame(19, LAYOUT["HEARTBEAT"][0], b"\x01\x02\x03")
    unknown = raw_frame(20, 0x42, b"")
    max_unknown = raw_frame(21, 0x7F, bytes(range(32)))
    noise = no_sof(bytes([0x00, 0xFF, 0x13, 0x37, 0x5A]))
    hb_e, hb2_e = expect("HEARTBEAT", 16, hb_fields), expect("HEARTBEAT", 17, hb2_fields)
    return [
        stream("two_frames", "two frames back to back: both decoded, nothing counted",
               hb + st, [hb_e, expect("SET_TARGETS", 18, st_fields)], counters()),
        stream("crc_error_last_byte", "last CRC byte flipped: one CRC error, the SOF is "
               "dropped, the rest (no SOF in it) is skipped while hunting: 1 resync",
               bad_crc, [], counters(crc=1, resyncs=1)),
        stream("crc_error_payload_then_frame", "one payload bit of SET_TARGETS flipped, then a "
               "good HEARTBEAT: 1 CRC error, 1 resync, the HEARTBEAT is recovered",
               bad_payload + hb, [hb_e], counters(crc=1, resyncs=1)),
        stream("truncated", "first 5 bytes of a SET_TARGETS frame: nothing yet, 5 bytes pending",
               st[:5], [], counters(), pending=5),
        stream("noise_then_frame", "5 noise bytes (no SOF) then a HEARTBEAT: 1 resync",
               noise + hb, [hb_e], counters(resyncs=1)),
        stream("length_error_then_frame", "SOF with LEN 0x40 > 32: 1 length error, 1 resync; "
               "the 0x40 is skipped while hunting; the HEARTBEAT after it is decoded",
               bytes([SOF, 0x40]) + hb, [hb_e], counters(length=1, resyncs=1)),
        stream("length_33_then_frame", "LEN 33 is one past the limit: length error",
               bytes([SOF, 33]) + hb, [hb_e], counters(length=1, resyncs=1)),
        stream("false_sof_swallows_frame", "a stray SOF+LEN 3 in front of a HEARTBEAT makes a "
               "9-byte candidate that overlaps the real frame; its CRC fails, only the stray SOF "
               "is dropped, and the rescan recovers the HEARTBEAT",
               false_sof, [hb_e], counters(crc=1, resyncs=1)),
        stream("truncated_then_frames", "first 6 bytes of a SET_TARGETS (LEN 10 needs 16) then "
               "two HEARTBEATs: the candidate fills up with 10 bytes of the heartbeats, fails "
               "its CRC, the SOF is dropped, the 5 remaining stale bytes are skipped, and both "
               "HEARTBEATs are recovered", st[:6] + hb + hb2, [hb_e, hb2_e],
               counters(crc=1, resyncs=1)),
        stream("truncated_waits", "the same truncated SET_TARGETS followed by only one "
               "HEARTBEAT (14 bytes < 16): the decoder must still wait", st[:6] + hb, [],
               counters(), pending=14),
        stream("bad_length_for_type", "CRC-valid HEARTBEAT with LEN 3: the frame decodes, the "
               "message check gives BAD_LENGTH", bad_len,
               [{"seq": 19, "type_code": 4, "message_error": "BAD_LENGTH"}], counters()),
        stream("unknown_type", "CRC-valid frame of TYPE 0x42: message check gives UNKNOWN_TYPE",
               unknown, [{"seq": 20, "type_code": 0x42, "message_error": "UNKNOWN_TYPE"}],
               counters()),
        stream("max_length_unknown_type", "LEN 32 (the limit) is accepted by the framing",
               max_unknown, [{"seq": 21, "type_code": 0x7F, "message_error": "UNKNOWN_TYPE"}],
               counters()),
        stream("all_noise", "noise only: 1 resync, nothing pending", noise, [],
               counters(resyncs=1)),
        stream("crc_check_value", "not a frame: the ASCII string 123456789, whose "
               "CRC-16/CCITT-FALSE is 0x29B1 (decoders just skip it)", b"123456789", [],
               counters(resyncs=1)),
    ]


def write(name: str, direction: str, vectors: list[dict[str, Any]]) -> None:
    doc = {
        "spec": "firmware_proto/SPEC.md",
        "protocol_version": 1,
        "direction": direction,
        "crc": {"name": "CRC-16/CCITT-FALSE", "check_ascii_123456789": 0x29B1},
        "vectors": vectors,
    }
    (HERE / name).write_text(json.dumps(doc, indent=1) + "\n", encoding="utf-8")


if __name__ == "__main__":
    from pic_scenarios import scenario_vectors  # SPEC.md §5 behaviour, worked out by hand

    assert crc16(b"123456789") == 0x29B1
    write("host_to_pic.json", "host_to_pic", host_vectors())
    write("pic_to_host.json", "pic_to_host", pic_vectors())
    write("errors.json", "either", error_vectors())
    doc = {"spec": "firmware_proto/SPEC.md", "protocol_version": 1,
           "scenarios": scenario_vectors()}
    (HERE / "pic_scenarios.json").write_text(json.dumps(doc, indent=1) + "\n", encoding="utf-8")
    print("wrote", ", ".join(p.name for p in sorted(HERE.glob("*.json"))))
