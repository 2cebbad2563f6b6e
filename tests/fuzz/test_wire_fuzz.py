"""Fuzzing the PIC wire decoder past the CRC, into message handling, on both sides.

``tests/servo/test_codec_properties.py`` already feeds noise, corruption and splits to the
framing layer. This adds what it leaves out:

* a differential check of three decoders on hostile streams full of false frame starts:
  ``FrameDecoder``, the C reference (``firmware_proto/c``, through ``fuzz/c/decode_stream.c``)
  and a literal reading of SPEC §2 written here, must emit the same frames and counters;
* frames built with a correct CRC (``binascii.crc_hqx``) around random type codes and
  payloads, with layouts typed from SPEC §4 here rather than taken from ``protocol.py``:
  every one comes out of noise, ``parse`` gives the right message or the right NACK code;
* the host's receive path (``SerialLink``) and the PIC model take any such stream without
  raising, keep the newest STATUS, and the PIC answers each frame with its own SEQ.
"""

from __future__ import annotations

import binascii
import random
import shutil
import struct
import subprocess
from dataclasses import astuple
from pathlib import Path

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from alice.servo.codec import FrameDecoder, Malformed, parse
from alice.servo.protocol import MsgType, NackCode, Status
from alice.servo.serial_link import SerialLink, _Port
from alice.servo.settings import ServoSettings
from alice.sim.virtual_pic_model import PicModel

SOF, MAX_PAYLOAD = 0xA5, 32
ROOT = Path(__file__).resolve().parents[2]
# SPEC §4, typed again from the tables: TYPE -> little-endian payload layout
HOST_LAYOUTS = {0x01: "<B", 0x02: "<5H", 0x03: "<BHHHH", 0x04: "<H", 0x05: "<B", 0x06: "<"}
HOST_LAYOUTS |= {0x07: "<H"}
PIC_LAYOUTS = {0x81: "<BBHB", 0x82: "<H5HBBBHHH", 0x83: "<B", 0x84: "<BBB", 0x85: "<BB"}
LAYOUTS = HOST_LAYOUTS | PIC_LAYOUTS

Decoded = tuple[list[tuple[int, int, bytes]], tuple[int, int, int], int]


def frame(seq: int, type_code: int, payload: bytes) -> bytes:
    body = bytes((len(payload), seq, type_code)) + payload
    return bytes((SOF,)) + body + struct.pack("<H", binascii.crc_hqx(body, 0xFFFF))


def spec_decode(stream: bytes) -> Decoded:
    """SPEC §2's six steps applied to a whole stream, written for clarity, not speed."""
    frames: list[tuple[int, int, bytes]] = []
    crc_errors = length_errors = resyncs = 0
    aligned, i = True, 0
    while i < len(stream):
        held = stream[i:]
        if held[0] != SOF:
            pass  # step 1: skipped byte
        elif len(held) < 2:
            break  # step 2
        elif held[1] > MAX_PAYLOAD:
            length_errors += 1  # step 3
        elif len(held) < 6 + held[1]:
            break  # step 4
        elif binascii.crc_hqx(held[1 : 4 + held[1]], 0xFFFF) != int.from_bytes(
            held[4 + held[1] : 6 + held[1]], "little"
        ):
            crc_errors += 1  # step 5
        else:
            frames.append((held[2], held[3], bytes(held[4 : 4 + held[1]])))  # step 6
            i += 6 + held[1]
            aligned = True
            continue
        resyncs += aligned
        aligned = False
        i += 1
    return frames, (crc_errors, length_errors, resyncs), len(stream) - i


def python_decode(stream: bytes, cuts: list[int]) -> Decoded:
    decoder = FrameDecoder()
    frames: list[tuple[int, int, bytes]] = []
    start = 0
    for point in [*sorted(c % (len(stream) + 1) for c in cuts), len(stream)]:
        frames += [(f.seq, f.type_code, f.payload) for f in decoder.feed(stream[start:point])]
        start = max(start, point)
    c = decoder.counters
    return frames, (c.crc_errors, c.length_errors, c.resyncs), decoder.pending_bytes


@pytest.fixture(scope="module")
def c_decoder(tmp_path_factory: pytest.TempPathFactory) -> Path:
    compiler = shutil.which("cc")
    assert compiler, "a C compiler (cc) is needed to test firmware_proto/c"
    exe = tmp_path_factory.mktemp("c") / "decode_stream"
    sources = [ROOT / "fuzz" / "c" / "decode_stream.c", ROOT / "firmware_proto/c/alice_proto.c"]
    flags = ["-std=c99", "-O1", "-Wall", "-Wextra", "-Werror", "-I", str(ROOT / "firmware_proto/c")]
    subprocess.run([compiler, *flags, "-o", str(exe), *map(str, sources)], check=True, timeout=120)
    return exe


def c_decode_all(exe: Path, streams: list[bytes]) -> list[Decoded]:
    records = b"".join(len(s).to_bytes(4, "little") + s for s in streams)
    out = subprocess.run([str(exe)], input=records, capture_output=True, check=True, timeout=60)
    results: list[Decoded] = []
    frames: list[tuple[int, int, bytes]] = []
    for line in out.stdout.decode().splitlines():
        kind, *fields = line.split(" ")
        if kind == "F":
            frames.append((int(fields[0]), int(fields[1]), bytes.fromhex(fields[2])))
        else:
            crc, length, resyncs, pending = map(int, fields)
            results.append((frames, (crc, length, resyncs), pending))
            frames = []
    return results


# hostile noise: SOF bytes and small LEN values everywhere, so false candidates overlap
# real frames and must be rescanned; plus real frames, some cut short or bit-flipped
byte_soup = st.lists(
    st.one_of(st.just(SOF), st.integers(0, MAX_PAYLOAD + 2), st.integers(0, 255)), max_size=40
).map(bytes)
valid_frames = st.builds(
    frame, st.integers(0, 255), st.integers(0, 255), st.binary(max_size=MAX_PAYLOAD)
)
damaged_frames = st.tuples(valid_frames, st.integers(0, 40), st.integers(0, 7)).map(
    lambda f: f[0][: f[1]] + bytes((f[0][f[1] % len(f[0])] ^ (1 << f[2]),)) + f[0][f[1] + 1 :]
)
hostile_streams = st.lists(st.one_of(byte_soup, valid_frames, damaged_frames), max_size=12).map(
    b"".join
)


@settings(max_examples=300, deadline=None, derandomize=True)
@given(hostile_streams, st.lists(st.integers(0, 600), max_size=12))
def test_the_python_decoder_follows_the_spec_on_hostile_streams(
    stream: bytes, cuts: list[int]
) -> None:
    expected = spec_decode(stream)
    assert python_decode(stream, cuts) == expected
    assert expected[2] <= 6 + MAX_PAYLOAD


def random_hostile_stream(rng: random.Random) -> bytes:
    """The same mix as ``hostile_streams``, drawn from a seeded generator so thousands of
    streams go to the C decoder in one process."""
    parts = []
    for _ in range(rng.randrange(13)):
        kind = rng.randrange(3)
        if kind == 0:
            soup = [
                rng.choice((SOF, rng.randrange(MAX_PAYLOAD + 3), rng.randrange(256)))
                for _ in range(rng.randrange(41))
            ]
            parts.append(bytes(soup))
            continue
        payload = rng.randbytes(rng.randrange(MAX_PAYLOAD + 1))
        f = bytearray(frame(rng.randrange(256), rng.randrange(256), payload))
        if kind == 2:
            f[rng.randrange(len(f))] ^= 1 << rng.randrange(8)
        parts.append(bytes(f))
    return b"".join(parts)


def test_c_python_and_spec_decoders_agree_on_hostile_streams(c_decoder: Path) -> None:
    rng = random.Random(20261214)
    streams = [random_hostile_stream(rng) for _ in range(3000)]
    from_c = c_decode_all(c_decoder, streams)
    assert len(from_c) == len(streams)
    emitted = errors = 0
    for stream, c_result in zip(streams, from_c, strict=True):
        expected = spec_decode(stream)
        assert c_result == expected, stream.hex()
        assert python_decode(stream, [rng.randrange(600) for _ in range(8)]) == expected
        emitted += len(expected[0])
        errors += sum(expected[1])
    assert emitted > 3000 and errors > 3000  # the mix exercised both paths


def typed_frame(seq: int, type_code: int, values: list[int], size: int | None) -> bytes:
    """A CRC-valid frame of ``type_code``: its SPEC payload length filled with ``values``
    (every field is an unsigned integer, so any bytes fit), or, when ``size`` is given or
    the type is unknown, ``size`` bytes of payload."""
    layout = LAYOUTS.get(type_code)
    length = struct.calcsize(layout) if layout is not None and size is None else size or 0
    return frame(seq, type_code, bytes(values[:length]))


message_frames = st.builds(
    typed_frame,
    st.integers(0, 255),
    st.one_of(st.sampled_from(sorted(LAYOUTS)), st.integers(0, 255)),
    st.lists(st.integers(0, 255), min_size=MAX_PAYLOAD, max_size=MAX_PAYLOAD),
    st.one_of(st.none(), st.none(), st.integers(0, MAX_PAYLOAD)),
)
clean_noise = st.binary(max_size=30).map(lambda b: b.replace(bytes((SOF,)), b"\x5a"))


def expected_parse(seq: int, type_code: int, payload: bytes) -> tuple[str, object]:
    layout = LAYOUTS.get(type_code)
    if layout is None:
        return ("nack", NackCode.UNKNOWN_TYPE)
    if len(payload) != struct.calcsize(layout):
        return ("nack", NackCode.BAD_LENGTH)
    return ("message", struct.unpack(layout, payload))


def flat(values: tuple[object, ...]) -> tuple[int, ...]:
    out: list[int] = []
    for v in values:
        out.extend(v if isinstance(v, tuple) else (v,))
    return tuple(out)


@settings(max_examples=100, deadline=None, derandomize=True)
@given(
    st.lists(st.tuples(clean_noise, message_frames), min_size=1, max_size=12),
    st.lists(st.integers(0, 800), max_size=20),
)
def test_valid_frames_in_noise_reach_message_handling_intact(
    parts: list[tuple[bytes, bytes]], cuts: list[int]
) -> None:
    stream = b"".join(noise + f for noise, f in parts) + b"\x00" * (6 + MAX_PAYLOAD)
    got, _, _ = python_decode(stream, cuts)
    sent = [(f[2], f[3], f[4:-2]) for _, f in parts]
    assert got == sent  # every frame recovered, in order, nothing else
    decoder = FrameDecoder()
    for raw in decoder.feed(stream):
        message = parse(raw)
        kind, detail = expected_parse(raw.seq, raw.type_code, raw.payload)
        if kind == "nack":
            assert isinstance(message, Malformed) and message.error == detail
            assert (message.seq, message.type_code) == (raw.seq, raw.type_code)
        else:
            assert not isinstance(message, Malformed)
            assert int(message.TYPE) == raw.type_code
            assert flat(astuple(message)) == detail
            assert message.pack() == raw.payload


@settings(max_examples=80, deadline=None, derandomize=True)
@given(
    st.lists(st.tuples(clean_noise, message_frames), min_size=1, max_size=12),
    st.lists(st.integers(0, 800), max_size=20),
)
def test_the_host_link_takes_any_pic_stream_and_keeps_the_newest_status(
    parts: list[tuple[bytes, bytes]], cuts: list[int]
) -> None:
    link = SerialLink(ServoSettings(device="/dev/null-fuzz"))
    port = _Port(link)  # what the asyncio serial transport calls with received bytes
    stream = b"".join(noise + f for noise, f in parts)
    start = 0
    for point in [*sorted(c % (len(stream) + 1) for c in cuts), len(stream)]:
        port.data_received(stream[start:point])
        start = max(start, point)
    statuses = [
        f[4:-2] for _, f in parts if f[3] == MsgType.STATUS and len(f) - 6 == 21 and f[1] == 21
    ]
    newest = link.status()
    if statuses:
        assert newest is not None and isinstance(newest.value, Status)
        assert newest.value.pack() == statuses[-1]
    else:
        assert newest is None
    well_formed = [
        f for _, f in parts if f[3] in LAYOUTS and f[1] == struct.calcsize(LAYOUTS[f[3]])
    ]
    assert link.stats.rx_frames == len(well_formed)


@settings(max_examples=80, deadline=None, derandomize=True)
@given(
    st.lists(st.tuples(clean_noise, message_frames), min_size=1, max_size=12),
    st.floats(0.0, 0.5),
)
def test_the_pic_answers_every_host_frame_with_its_seq_and_never_raises(
    parts: list[tuple[bytes, bytes]], dt_s: float
) -> None:
    model = PicModel(0.0)
    now_s = 0.0
    for noise, f in parts:
        now_s += dt_s
        replies = model.receive(noise + f, now_s)
        model.advance(now_s)
        seq, type_code, length = f[2], f[3], f[1]
        answers = [r for chunk in replies for r in spec_decode(chunk)[0]]
        assert all(a[0] == seq for a in answers), (answers, seq)
        assert all(a[1] in PIC_LAYOUTS for a in answers)
        well_formed = type_code in HOST_LAYOUTS and length == struct.calcsize(
            HOST_LAYOUTS[type_code]
        )
        if type_code == MsgType.SET_TARGETS and well_formed:
            assert [a[1] for a in answers] in ([], [MsgType.NACK])  # refused, or no reply
        else:
            assert len(answers) == 1  # an answer, or a NACK naming why
            if not well_formed:
                nack_type, code, _ = struct.unpack("<BBB", answers[0][2])
                assert answers[0][1] == MsgType.NACK and nack_type == type_code
                assert code in expected_nacks(type_code, length)


def expected_nacks(type_code: int, length: int) -> set[int]:
    """SPEC §2 message check on the PIC: a PIC→host TYPE is not a host message."""
    if type_code in HOST_LAYOUTS:
        return {NackCode.BAD_LENGTH}
    if type_code in PIC_LAYOUTS and length != struct.calcsize(PIC_LAYOUTS[type_code]):
        return {NackCode.UNKNOWN_TYPE, NackCode.BAD_LENGTH}  # either reading of the SPEC
    return {NackCode.UNKNOWN_TYPE}
