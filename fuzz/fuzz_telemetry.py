"""Coverage-guided fuzzing of the monitor's telemetry decoders (atheris): any key, payload
and attachment decode to a record or a reason, never an exception; recording the message
and reading the line back never raises either.

Run by ``make fuzz`` (``fuzz/run.py``, which seeds the corpus with real records).
"""

from __future__ import annotations

import json
import sys

import atheris

with atheris.instrument_imports():
    from alice.monitor.dashboard import MonitorView, decode_sample
    from alice.monitor.record import message_from_line, record_line
    from alice.telemetry.schema import RecordKind

KINDS = ("state", "episode", "health", "frame", "alive")


def test_one_input(data: bytes) -> None:
    fdp = atheris.FuzzedDataProvider(data)
    kind = KINDS[fdp.ConsumeIntInRange(0, len(KINDS) - 1)]
    key = f"alice/r1/{kind}" if fdp.ConsumeBool() else fdp.ConsumeUnicodeNoSurrogates(24)
    attachment = fdp.ConsumeBytes(fdp.ConsumeIntInRange(0, 512)) if fdp.ConsumeBool() else None
    payload = fdp.ConsumeBytes(fdp.remaining_bytes())
    msg = decode_sample(key, payload, attachment, 1.0)
    if msg.kind is not None and msg.kind is not RecordKind.ALIVE:
        assert (msg.record is None) != (msg.error is None), msg
    MonitorView(msg.robot_id, "fuzz").apply(msg)
    again = message_from_line(json.loads(record_line(msg)))
    assert again.key == msg.key


if __name__ == "__main__":
    atheris.Setup(sys.argv, test_one_input)
    atheris.Fuzz()
