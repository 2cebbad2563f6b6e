"""Coverage-guided fuzzing of the PIC wire decoder and both receivers (atheris).

Run by ``make fuzz`` (``fuzz/run.py``), or by hand: ``python fuzz/fuzz_wire.py -runs=100000``.
The first input byte picks a mode:

* odd: the rest is line noise, fed to ``FrameDecoder`` in fuzzer-chosen pieces. Every frame
  it emits must be a CRC-valid (``binascii.crc_hqx``), byte-exact substring of the input;
  it never holds more than one frame; ``parse`` never raises.
* even: the rest describes frames (type, seq, length, payload) between SOF-free noise; they
  are built here with a correct CRC so the fuzzer reaches message handling. Every one must
  come out, in order; then the same stream goes through the host's receive path
  (``SerialLink``) and the PIC model, which must not raise.
"""

from __future__ import annotations

import binascii
import struct
import sys

import atheris

with atheris.instrument_imports():
    from alice.servo.codec import MAX_PAYLOAD, SOF, FrameDecoder, Malformed, parse
    from alice.servo.protocol import MESSAGE_CLASSES
    from alice.servo.serial_link import SerialLink, _Port
    from alice.servo.settings import ServoSettings
    from alice.sim.virtual_pic_model import PicModel

MAX_FRAME = 6 + MAX_PAYLOAD
SETTINGS = ServoSettings(device="/dev/null-fuzz")


def frame(seq: int, type_code: int, payload: bytes) -> bytes:
    body = bytes((len(payload), seq, type_code)) + payload
    return bytes((SOF,)) + body + struct.pack("<H", binascii.crc_hqx(body, 0xFFFF))


def feed_in_pieces(
    fdp: atheris.FuzzedDataProvider, decoder: FrameDecoder, data: bytes
) -> list[bytes]:
    out, start = [], 0
    while start < len(data):
        step = fdp.ConsumeIntInRange(1, 64) if fdp.remaining_bytes() else len(data)
        for f in decoder.feed(data[start : start + step]):
            out.append(frame(f.seq, f.type_code, f.payload))
            parse(f)
        assert decoder.pending_bytes < MAX_FRAME, decoder.pending_bytes
        start += step
    return out


def check_noise(fdp: atheris.FuzzedDataProvider) -> None:
    data = fdp.ConsumeBytes(fdp.ConsumeIntInRange(0, 4096))
    for emitted in feed_in_pieces(fdp, FrameDecoder(), data):
        assert emitted in data, emitted.hex()


def build_frames(fdp: atheris.FuzzedDataProvider) -> tuple[bytes, list[bytes]]:
    stream, sent = b"", []
    while fdp.remaining_bytes() > 3 and len(sent) < 64:
        noise = fdp.ConsumeBytes(fdp.ConsumeIntInRange(0, 12)).replace(bytes((SOF,)), b"\x5a")
        type_code, seq = fdp.ConsumeInt(1) & 0xFF, fdp.ConsumeInt(1) & 0xFF
        cls = MESSAGE_CLASSES.get(type_code)
        if cls is not None and fdp.ConsumeBool():
            length = cls.payload_len()  # the right length: reaches unpack and the handlers
        else:
            length = fdp.ConsumeIntInRange(0, MAX_PAYLOAD)
        payload = fdp.ConsumeBytes(length).ljust(length, b"\x00")
        sent.append(frame(seq, type_code, payload))
        stream += noise + sent[-1]
    return stream, sent


def check_frames(fdp: atheris.FuzzedDataProvider) -> None:
    stream, sent = build_frames(fdp)
    decoder = FrameDecoder()
    raw_frames = decoder.feed(stream)
    assert [frame(f.seq, f.type_code, f.payload) for f in raw_frames] == sent
    assert decoder.counters.crc_errors == decoder.counters.length_errors == 0
    link = SerialLink(SETTINGS)
    _Port(link).data_received(stream)  # what the serial transport calls on received bytes
    well_formed = [f for f in raw_frames if not isinstance(parse(f), Malformed)]
    assert link.stats.rx_frames == len(well_formed)
    pic = PicModel(0.0)
    now_s = 0.0
    for raw in sent:
        now_s += 0.02
        for reply in pic.receive(raw, now_s) + pic.advance(now_s):
            assert FrameDecoder().feed(reply), reply.hex()  # replies are valid frames


def test_one_input(data: bytes) -> None:
    fdp = atheris.FuzzedDataProvider(data)
    if fdp.ConsumeIntInRange(0, 1):
        check_noise(fdp)
    else:
        check_frames(fdp)


if __name__ == "__main__":
    atheris.Setup(sys.argv, test_one_input)
    atheris.Fuzz()
