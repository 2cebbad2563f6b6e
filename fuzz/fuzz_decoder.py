"""Coverage-guided fuzzing of the Python wire decoder alone (atheris): the fast half of
``fuzz_wire.py`` without the receivers, so it can run millions of inputs.

Odd first byte: line noise fed in fuzzer-chosen pieces; every emitted frame must be a
CRC-valid (``binascii.crc_hqx``), byte-exact substring of the input, the decoder never
holds a whole frame, ``parse`` never raises. Even: frames built here with a correct CRC
between SOF-free noise, fed in pieces; every one must come out, in order, nothing else.
"""

from __future__ import annotations

import binascii
import struct
import sys

import atheris

with atheris.instrument_imports():
    from alice.servo.codec import MAX_PAYLOAD, SOF, FrameDecoder, parse

MAX_FRAME = 6 + MAX_PAYLOAD


def frame(seq: int, type_code: int, payload: bytes) -> bytes:
    body = bytes((len(payload), seq, type_code)) + payload
    return bytes((SOF,)) + body + struct.pack("<H", binascii.crc_hqx(body, 0xFFFF))


def decode_in_pieces(fdp: atheris.FuzzedDataProvider, data: bytes) -> list[bytes]:
    decoder, out, start = FrameDecoder(), [], 0
    while start < len(data):
        step = fdp.ConsumeIntInRange(1, 64) if fdp.remaining_bytes() else len(data)
        for f in decoder.feed(data[start : start + step]):
            out.append(frame(f.seq, f.type_code, f.payload))
            parse(f)
        assert decoder.pending_bytes < MAX_FRAME, decoder.pending_bytes
        start += step
    return out


def test_one_input(data: bytes) -> None:
    fdp = atheris.FuzzedDataProvider(data)
    if fdp.ConsumeIntInRange(0, 1):
        noise = fdp.ConsumeBytes(fdp.ConsumeIntInRange(0, 2048))
        for emitted in decode_in_pieces(fdp, noise):
            assert emitted in noise, emitted.hex()
        return
    stream, sent = b"", []
    for _ in range(fdp.ConsumeIntInRange(0, 16)):
        gap = fdp.ConsumeBytes(fdp.ConsumeIntInRange(0, 8)).replace(bytes((SOF,)), b"\x5a")
        seq, type_code = fdp.ConsumeInt(1) & 0xFF, fdp.ConsumeInt(1) & 0xFF
        sent.append(frame(seq, type_code, fdp.ConsumeBytes(fdp.ConsumeIntInRange(0, MAX_PAYLOAD))))
        stream += gap + sent[-1]
    assert decode_in_pieces(fdp, stream) == sent


if __name__ == "__main__":
    atheris.Setup(sys.argv, test_one_input)
    atheris.Fuzz()
