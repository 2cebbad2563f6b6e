"""MCAP recordings: what ``alice monitor --record FILE.mcap`` writes and ``--replay`` reads.

The file is chunked (zstd) and indexed, with a summary, statistics and summary offsets, so
Foxglove and the ``mcap`` CLI can seek in it. Channels and their schemas are those of
:mod:`alice.monitor.channels`; JSON records are stored byte for byte as the robot published
them. A metadata record ``alice`` holds the robot id, the telemetry schema number and when
the recording started; a second one, ``alice.monitor``, written on close, holds the
monitor's own message counters.

Ctrl-C and SIGTERM finish the file properly. A monitor killed with SIGKILL leaves a file
without summary, and the chunk being filled (up to ``CHUNK_BYTES``, a few seconds) is lost;
reading such a file fails with an ``InputFileError`` that says so.
"""

from __future__ import annotations

import base64
import json
import struct
from collections import Counter
from collections.abc import Iterator
from pathlib import Path
from types import TracebackType
from typing import IO, Any, Self

from alice.errors import InputFileError
from alice.monitor.channels import (
    ChannelMessage,
    channel_messages,
    protobuf_bytes_field,
    schema_for,
    split_topic,
    zenoh_key,
)
from alice.monitor.dashboard import MonitorMessage, decode_sample
from alice.telemetry.schema import SCHEMA_VERSION, RecordKind, key_for

CHUNK_BYTES = 512 * 1024
MCAP_MAGIC = b"\x89MCAP0\r\n"
LIBRARY = "alice monitor"


class McapRecorder:
    """Writes every message of one monitor session to an MCAP file (see the module doc)."""

    def __init__(self, path: Path, robot_id: str, endpoint: str = "") -> None:
        self.path = path
        self.robot_id = robot_id
        self.endpoint = endpoint
        self.messages = 0
        self.counts: Counter[str] = Counter()  # per topic, as written
        self._file: IO[bytes] | None = None
        self._writer: Any = None
        self._channels: dict[str, int] = {}
        self._schemas: dict[str, int] = {}
        self._sequence = 0
        self.started_unix_s: float | None = None

    def __enter__(self) -> Self:
        from mcap.writer import CompressionType, Writer

        try:
            self._file = self.path.open("wb")
        except OSError as exc:
            raise InputFileError(f"cannot write recording {str(self.path)!r}: {exc}") from None
        self._writer = Writer(self._file, chunk_size=CHUNK_BYTES, compression=CompressionType.ZSTD)
        self._writer.start(profile="", library=LIBRARY)
        return self

    def __exit__(
        self, et: type[BaseException] | None, e: BaseException | None, tb: TracebackType | None
    ) -> None:
        self.close()

    def close(self, counters: dict[str, int] | None = None) -> None:
        """Finish the file (summary and indexes); ``counters`` go into ``alice.monitor``."""
        if self._writer is None or self._file is None:
            return
        writer, self._writer = self._writer, None
        try:
            if self.started_unix_s is None:
                self._write_metadata(0.0)
            data = {k: str(v) for k, v in (counters or {}).items()}
            data["messages_written"] = str(self.messages)
            writer.add_metadata("alice.monitor", data)
            writer.finish()
        except OSError as exc:
            raise InputFileError(f"finishing recording {str(self.path)!r} failed: {exc}") from None
        finally:
            self._file.close()
            self._file = None

    def _write_metadata(self, started_unix_s: float) -> None:
        self.started_unix_s = started_unix_s
        self._writer.add_metadata(
            "alice",
            {
                "robot_id": self.robot_id,
                "telemetry_schema": str(SCHEMA_VERSION),
                "started_unix_s": f"{started_unix_s:.6f}",
                "endpoint": self.endpoint,
            },
        )

    def _channel(self, cm: ChannelMessage) -> int:
        name = cm.topic
        if name in self._channels:
            return self._channels[name]
        spec = schema_for(cm.suffix)
        if spec.name not in self._schemas:
            self._schemas[spec.name] = self._writer.register_schema(
                spec.name, spec.encoding, spec.data
            )
        meta = {"robot_id": cm.robot_id}
        if (key := zenoh_key(cm.robot_id, cm.suffix)) is not None:
            meta["zenoh_key"] = key
        channel_id = self._writer.register_channel(
            name, spec.message_encoding, self._schemas[spec.name], meta
        )
        self._channels[name] = channel_id
        return int(channel_id)

    def write(self, msg: MonitorMessage) -> None:
        """Write one message (as one or more channel messages)."""
        if self._writer is None:
            raise RuntimeError("McapRecorder.write outside its with-block")
        if self.started_unix_s is None:
            self._write_metadata(msg.rx_unix_s)
        self._sequence += 1
        try:
            for cm in channel_messages(msg, self._sequence):
                self._writer.add_message(
                    self._channel(cm),
                    log_time=cm.log_time_ns,
                    data=cm.data,
                    publish_time=cm.publish_time_ns,
                    sequence=cm.sequence,
                )
                self.counts[cm.topic] += 1
        except OSError as exc:
            raise InputFileError(f"writing recording {str(self.path)!r} failed: {exc}") from None
        self.messages += 1


def is_mcap(path: Path) -> bool:
    """Whether ``path`` starts with the MCAP magic (``False`` if unreadable)."""
    try:
        with path.open("rb") as f:
            return f.read(len(MCAP_MAGIC)) == MCAP_MAGIC
    except OSError:
        return False


def _bad(path: Path, why: str) -> InputFileError:
    return InputFileError(
        f"recording {str(path)!r} is not a readable MCAP file ({why}); was it written by "
        "`alice monitor --record FILE.mcap`? If that monitor was killed mid-recording, "
        "`mcap recover` (the mcap CLI) salvages its complete chunks"
    )


def _rebuild(
    where: tuple[str, str], message: Any, frames: dict[tuple[str, int], bytes]
) -> MonitorMessage | None:
    """The monitor message a channel message was written from (``None``: derived channels)."""
    (robot_id, suffix), data, sequence = where, bytes(message.data), message.sequence
    rx_s = message.log_time / 1e9
    if suffix == "alive":
        alive = json.loads(data)["alive"]
        return decode_sample(key_for(robot_id, RecordKind.ALIVE), b"", None, rx_s, bool(alive))
    if suffix == "unreadable":
        body = json.loads(data)
        attachment = body.get("attachment_b64")
        return decode_sample(
            str(body["key"]),
            base64.b64decode(body["payload_b64"]),
            None if attachment is None else base64.b64decode(attachment),
            rx_s,
        )
    if suffix == "frame/info":
        frames[(robot_id, sequence)] = data
        return None
    if suffix == "frame":
        jpeg = protobuf_bytes_field(data, 2) or b""
        info = frames.pop((robot_id, sequence), None)
        return decode_sample(key_for(robot_id, RecordKind.FRAME), jpeg, info, rx_s)
    if suffix == "frame/annotations":
        return None
    kind = {"state": RecordKind.STATE, "episode": RecordKind.EPISODE}.get(suffix)
    return decode_sample(key_for(robot_id, kind or RecordKind.HEALTH), data, None, rx_s)


def read_mcap(path: Path) -> Iterator[MonitorMessage]:
    """The monitor messages of an MCAP recording, in receive order (``InputFileError`` if
    the file is not one)."""
    from mcap.exceptions import McapError
    from mcap.reader import make_reader
    from zstandard import ZstdError

    try:
        stream = path.open("rb")
    except FileNotFoundError:
        raise InputFileError(f"recording {str(path)!r} does not exist; check the path") from None
    except OSError as exc:
        raise InputFileError(f"recording {str(path)!r} cannot be read: {exc}") from None
    frames: dict[tuple[str, int], bytes] = {}
    with stream:
        if stream.read(len(MCAP_MAGIC)) != MCAP_MAGIC:
            raise _bad(path, "it does not start with the MCAP magic bytes")
        stream.seek(0)
        try:
            reader = make_reader(stream)
            for _, channel, message in reader.iter_messages(log_time_order=True):
                parsed = split_topic(channel.topic)
                if parsed is None:
                    continue
                msg = _rebuild(parsed, message, frames)
                if msg is not None:
                    yield msg
        except (McapError, ValueError, KeyError, TypeError, EOFError, OSError) as exc:
            raise _bad(path, f"{type(exc).__name__}: {exc}") from None
        except (struct.error, ZstdError) as exc:  # raised bare by the mcap reader
            raise _bad(path, f"{type(exc).__name__}: {exc}") from None
