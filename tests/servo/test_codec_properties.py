"""Property tests of the streaming decoder: random noise, random corruption and random
splits of valid streams. It must never raise, and every valid frame in the noise must come
out (the frames are built with the standard library's CRC, not the codec's)."""

from __future__ import annotations

import binascii
import struct

from hypothesis import given, settings
from hypothesis import strategies as st

from alice.servo.codec import MAX_PAYLOAD, SOF, FrameDecoder


def _frame(seq: int, type_code: int, payload: bytes) -> bytes:
    body = bytes((len(payload), seq, type_code)) + payload
    return bytes((SOF,)) + body + struct.pack("<H", binascii.crc_hqx(body, 0xFFFF))


frames_st = st.tuples(
    st.integers(0, 255), st.integers(0, 255), st.binary(min_size=0, max_size=MAX_PAYLOAD)
)
# noise without SOF can never start a false candidate, so every frame must be recovered
clean_noise = st.binary(max_size=60).map(lambda b: b.replace(bytes((SOF,)), b"\x00"))


def _feed_in_pieces(decoder: FrameDecoder, data: bytes, cuts: list[int]) -> list[bytes]:
    points = sorted({min(c, len(data)) for c in cuts})
    out, start = [], 0
    for point in [*points, len(data)]:
        out += [_frame(f.seq, f.type_code, f.payload) for f in decoder.feed(data[start:point])]
        start = point
    return out


@settings(max_examples=200, deadline=None)
@given(st.binary(max_size=2000), st.lists(st.integers(0, 2000), max_size=20))
def test_random_bytes_never_raise(data: bytes, cuts: list[int]) -> None:
    decoder = FrameDecoder()
    _feed_in_pieces(decoder, data, cuts)
    assert decoder.pending_bytes <= 6 + MAX_PAYLOAD


@settings(max_examples=200, deadline=None)
@given(
    st.lists(st.tuples(clean_noise, frames_st), min_size=1, max_size=12),
    clean_noise,
    st.lists(st.integers(0, 3000), max_size=30),
)
def test_every_frame_inside_noise_is_recovered(
    parts: list[tuple[bytes, tuple[int, int, bytes]]], tail: bytes, cuts: list[int]
) -> None:
    frames = [_frame(*f) for _, f in parts]
    stream = b"".join(noise + frame for (noise, _), frame in zip(parts, frames, strict=True))
    decoder = FrameDecoder()
    got = _feed_in_pieces(decoder, stream + tail, cuts)
    assert got == frames
    assert decoder.counters.crc_errors == 0


@settings(max_examples=200, deadline=None)
@given(
    st.lists(frames_st, min_size=2, max_size=15),
    st.data(),
    st.lists(st.integers(0, 3000), max_size=30),
)
def test_corruption_loses_only_corrupted_frames(
    specs: list[tuple[int, int, bytes]], data: st.DataObject, cuts: list[int]
) -> None:
    frames = [_frame(*f) for f in specs]
    hit = data.draw(st.sets(st.integers(0, len(frames) - 1), max_size=len(frames) - 1))
    corrupted = []
    for i, frame in enumerate(frames):
        if i in hit:
            pos = data.draw(st.integers(1, len(frame) - 1))
            bit = data.draw(st.integers(0, 7))
            corrupted.append(frame[:pos] + bytes((frame[pos] ^ (1 << bit),)) + frame[pos + 1 :])
        else:
            corrupted.append(frame)
    # a flush of SOF-free filler makes any candidate still waiting at the end complete
    filler = b"\x00" * (6 + MAX_PAYLOAD)
    decoder = FrameDecoder()
    got = _feed_in_pieces(decoder, b"".join(corrupted) + filler, cuts)
    intact = [f for i, f in enumerate(frames) if i not in hit]
    # every intact frame is recovered, in order; nothing that was not sent comes out
    # (a corrupted frame can only come out if the flip hit its SEQ/TYPE/LEN and the CRC
    # still matched, which a single-bit flip never allows for CRC-16)
    assert got == intact
    assert decoder.counters.crc_errors + decoder.counters.length_errors >= len(hit)


# noise rich in SOF bytes and small LEN values makes false candidates that overlap the real
# frames; they must fail their CRC and be rescanned. (A false candidate passes its CRC with
# probability 2^-16; derandomize keeps this test deterministic rather than rarely flaky.)
sof_noise = st.lists(
    st.one_of(st.just(SOF), st.integers(0, MAX_PAYLOAD + 2), st.integers(0, 255)), max_size=12
).map(bytes)


@settings(max_examples=200, deadline=None, derandomize=True)
@given(
    st.lists(st.tuples(sof_noise, frames_st), min_size=1, max_size=10),
    st.lists(st.integers(0, 3000), max_size=30),
)
def test_frames_survive_noise_full_of_false_frame_starts(
    parts: list[tuple[bytes, tuple[int, int, bytes]]], cuts: list[int]
) -> None:
    frames = [_frame(*f) for _, f in parts]
    stream = b"".join(noise + frame for (noise, _), frame in zip(parts, frames, strict=True))
    decoder = FrameDecoder()
    got = _feed_in_pieces(decoder, stream + b"\x00" * (6 + MAX_PAYLOAD), cuts)
    assert got == frames
