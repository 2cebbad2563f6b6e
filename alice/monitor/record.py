"""Recording telemetry to a file, reading it back, and saving the JPEG stream.

A recording is JSON lines, one object per received message, self-contained:

``{"rx_unix_s": 1765690000.123, "key": "alice/alice2/state", "payload": {...}}``
    a JSON record (state, episode, health) exactly as published, parsed into the line;
``{"rx_unix_s": ..., "key": "alice/alice2/frame", "attachment": {...}, "jpeg_b64": "..."}``
    a frame: its FrameInfo and the JPEG bytes inline as base64 (so one file holds all);
``{"rx_unix_s": ..., "key": "alice/alice2/alive", "alive": true}``
    the robot's liveliness token appeared (``true``) or went away (``false``);
``{"rx_unix_s": ..., "key": ..., "payload_b64": "..."}``
    a payload that was not JSON, kept verbatim for later inspection.

:func:`read_recording` rebuilds each sample and decodes it with the same
:func:`~alice.monitor.dashboard.decode_sample` the live monitor uses.
"""

from __future__ import annotations

import base64
import json
from collections.abc import Iterator
from pathlib import Path
from types import TracebackType
from typing import IO, Any, Self

from alice.errors import InputFileError
from alice.monitor.dashboard import MonitorMessage, decode_sample
from alice.telemetry.schema import FrameInfo, RecordKind


def _json_or_none(data: bytes | None) -> Any:
    if data is None:
        return None
    try:
        return json.loads(data)
    except (UnicodeDecodeError, json.JSONDecodeError, RecursionError):
        return None  # recorded verbatim as base64 instead


def record_line(msg: MonitorMessage) -> str:
    """The JSON line for one message (see the module docstring)."""
    line: dict[str, Any] = {"rx_unix_s": msg.rx_unix_s, "key": msg.key}
    if msg.kind is RecordKind.ALIVE and msg.alive is not None:  # (a put there is a payload)
        line["alive"] = msg.alive
    elif msg.kind is RecordKind.FRAME:
        attachment = _json_or_none(msg.attachment)
        if attachment is None and msg.attachment is not None:
            line["attachment_b64"] = base64.b64encode(msg.attachment).decode()
        else:
            line["attachment"] = attachment
        line["jpeg_b64"] = base64.b64encode(msg.payload).decode()
    else:
        payload = _json_or_none(msg.payload)
        if payload is None:
            line["payload_b64"] = base64.b64encode(msg.payload).decode()
        else:
            line["payload"] = payload
    return json.dumps(line, separators=(",", ":"), ensure_ascii=False)


def _bytes_field(line: dict[str, Any], name: str) -> bytes | None:
    if name in line and line[name] is not None:
        return json.dumps(line[name]).encode()
    encoded = line.get(name + "_b64")
    return None if encoded is None else base64.b64decode(encoded)


def message_from_line(line: dict[str, Any]) -> MonitorMessage:
    """Rebuild the sample a line was recorded from and decode it."""
    key = str(line["key"])
    rx = float(line["rx_unix_s"])
    if "alive" in line:
        return decode_sample(key, b"", None, rx, alive=bool(line["alive"]))
    if "jpeg_b64" in line:
        jpeg = base64.b64decode(line["jpeg_b64"])
        return decode_sample(key, jpeg, _bytes_field(line, "attachment"), rx)
    return decode_sample(key, _bytes_field(line, "payload") or b"", None, rx)


def read_recording(path: Path) -> Iterator[MonitorMessage]:
    """Messages of a recording in order. A truncated *last* line (the recorder was killed
    mid-write) is skipped; any other bad line is an ``InputFileError`` naming it."""
    try:
        lines = path.read_text(encoding="utf-8").splitlines()
    except FileNotFoundError:
        raise InputFileError(f"recording {str(path)!r} does not exist; check the path") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise InputFileError(f"recording {str(path)!r} cannot be read: {exc}") from None
    for number, text in enumerate(lines, start=1):
        if not text.strip():
            continue
        try:
            line = json.loads(text)
            msg = message_from_line(line)
        except (json.JSONDecodeError, KeyError, TypeError, ValueError, RecursionError) as exc:
            if number == len(lines):
                return
            raise InputFileError(
                f"recording {str(path)!r} line {number} is not a monitor record ({exc}); "
                "was it written by `alice monitor --record`?"
            ) from None
        yield msg


class Recorder:
    """Appends every message to a JSON-lines file, one flushed line per message."""

    def __init__(self, path: Path) -> None:
        self.path = path
        self.lines = 0
        self._file: IO[str] | None = None

    def __enter__(self) -> Self:
        try:
            self._file = self.path.open("a", encoding="utf-8", buffering=1)
        except OSError as exc:
            raise InputFileError(f"cannot write recording {str(self.path)!r}: {exc}") from None
        return self

    def __exit__(
        self, et: type[BaseException] | None, e: BaseException | None, tb: TracebackType | None
    ) -> None:
        if self._file is not None:
            self._file.close()
            self._file = None

    def write(self, msg: MonitorMessage) -> None:
        if self._file is None:
            raise RuntimeError("Recorder.write outside its with-block")
        try:
            self._file.write(record_line(msg) + "\n")
        except OSError as exc:
            raise InputFileError(f"writing recording {str(self.path)!r} failed: {exc}") from None
        self.lines += 1


class FrameSaver:
    """Writes each received JPEG as ``<dir>/frame_<seq>.jpg`` (``seq`` zero-padded)."""

    def __init__(self, directory: Path) -> None:
        if directory.exists() and not directory.is_dir():
            raise InputFileError(f"--save-frames {str(directory)!r} exists and is not a directory")
        try:
            directory.mkdir(parents=True, exist_ok=True)
        except OSError as exc:
            raise InputFileError(f"cannot create {str(directory)!r}: {exc}") from None
        self.directory = directory
        self.saved = 0

    def save(self, msg: MonitorMessage) -> Path | None:
        """Save a readable frame message; other messages are ignored (``None``)."""
        if not isinstance(msg.record, FrameInfo):
            return None
        path = self.directory / f"frame_{msg.record.seq:08d}.jpg"
        try:
            path.write_bytes(msg.payload)
        except OSError as exc:
            raise InputFileError(f"saving {str(path)!r} failed: {exc}") from None
        self.saved += 1
        return path
