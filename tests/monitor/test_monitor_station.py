"""The operator's station against a real ``alice run --sim``: an MCAP recording read back with
the ``mcap`` reader, and a Foxglove WebSocket client (``foxglove.websocket.v1``, over
``websockets``) subscribed to ``alice monitor --foxglove``."""

from __future__ import annotations

import asyncio
import json
import re
import struct
from collections import Counter
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import pytest
import websockets
from mcap.reader import make_reader

from alice.cli import main
from alice.errors import InputFileError
from alice.monitor.channels import protobuf_bytes_field, record_json_schema
from alice.monitor.mcap_record import read_mcap
from alice.telemetry.schema import FrameInfo, RecordKind, StateRecord
from tests.monitor.conftest import Monitor, SimRobot, wait_until

pytestmark = [pytest.mark.slow, pytest.mark.timeout(150)]

RECORD_S = 10.0
SUMMARY_RE = re.compile(
    r"recorded .*: state (\d+), frame (\d+), episode (\d+), health (\d+), alive (\d+), "
    r"unreadable (\d+)"
)


def test_ten_seconds_of_a_sim_robot_recorded_to_mcap(
    lone_robot: SimRobot, monitors: Any, tmp_path: Path
) -> None:
    path = tmp_path / "run.mcap"
    m: Monitor = monitors(
        "--connect", lone_robot.zenoh_endpoint, "--duration", str(RECORD_S), "--record", str(path)
    )  # fmt: skip
    assert m.finish() == 0, m.err.text()
    found = SUMMARY_RE.search(m.out.text())
    assert found, m.out.text()
    counts = dict(zip(("state", "frame", "episode", "health", "alive", "unreadable"),
                      map(int, found.groups()), strict=True))  # fmt: skip
    assert counts["state"] > 100 and counts["frame"] > 10 and counts["health"] >= 5
    assert counts["episode"] >= 1 and counts["alive"] == 1 and counts["unreadable"] == 0

    with path.open("rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        assert summary is not None and summary.chunk_indexes  # chunked and indexed
        topics = {c.topic: c for c in summary.channels.values()}
        expected = {
            "state",
            "episode",
            "health",
            "frame",
            "frame/annotations",
            "frame/info",
            "alive",
        }
        assert set(topics) == {f"/alice/lone/{s}" for s in expected}
        schema = {t: summary.schemas[c.schema_id] for t, c in topics.items()}
        assert schema["/alice/lone/frame"].name == "foxglove.CompressedImage"
        assert schema["/alice/lone/frame/annotations"].name == "foxglove.ImageAnnotations"
        assert schema["/alice/lone/state"].encoding == "jsonschema"
        assert schema["/alice/lone/state"].data == record_json_schema(StateRecord)
        assert json.loads(schema["/alice/lone/health"].data)["title"] == "HealthRecord"
        assert topics["/alice/lone/state"].message_encoding == "json"
        assert topics["/alice/lone/state"].metadata["zenoh_key"] == "alice/lone/state"
        per_topic = {topics_by_id: n for topics_by_id, n in
                     summary.statistics.channel_message_counts.items()}  # fmt: skip
        by_name = {
            summary.channels[i].topic.rsplit("/lone/", 1)[1]: n for i, n in per_topic.items()
        }
        for kind in ("state", "episode", "health", "alive"):
            assert by_name[kind] == counts[kind], kind  # what the monitor counted
        for suffix in ("frame", "frame/annotations", "frame/info"):
            assert by_name[suffix] == counts["frame"], suffix
        meta = {r.name: r.metadata for r in reader.iter_metadata()}
        assert meta["alice"]["robot_id"] == "lone" and meta["alice"]["telemetry_schema"] == "1"
        assert int(meta["alice.monitor"]["state"]) == counts["state"]

        seen: Counter[str] = Counter()
        last_log = 0
        last_publish: dict[str, int] = {}
        for _, channel, message in reader.iter_messages(log_time_order=False):
            suffix = channel.topic.rsplit("/lone/", 1)[1]
            seen[suffix] += 1
            assert message.log_time >= last_log  # the monitor's receive clock never steps back
            last_log = message.log_time
            if suffix in ("state", "frame"):
                assert message.publish_time >= last_publish.get(suffix, 0)  # robot's clock
                last_publish[suffix] = message.publish_time
            if suffix == "frame":
                jpeg = protobuf_bytes_field(message.data, 2)
                assert jpeg is not None and jpeg.startswith(b"\xff\xd8")
                image = cv2.imdecode(np.frombuffer(jpeg, np.uint8), cv2.IMREAD_COLOR)
                assert image is not None and image.shape[2] == 3
            elif suffix == "state":
                StateRecord.model_validate_json(message.data)
        assert seen == Counter(by_name)

    replayed = list(read_mcap(path))  # and the monitor reads its own file back
    frames = [r.record for r in replayed if isinstance(r.record, FrameInfo)]
    assert len(frames) == counts["frame"] and all(r.error is None for r in replayed)
    assert sum(r.kind is RecordKind.STATE for r in replayed) == counts["state"]


def test_a_recording_replays_into_the_dashboard(
    lone_robot: SimRobot, monitors: Any, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    path = tmp_path / "short.mcap"
    m = monitors("--connect", lone_robot.zenoh_endpoint, "--duration", "2", "--record", str(path))
    assert m.finish() == 0, m.err.text()
    assert main(["monitor", "--replay", str(path), "--speed", "0"]) == 0
    out = capsys.readouterr().out
    assert "robot lone via replay of" in out and "ALIVE" in out


@pytest.mark.parametrize(
    ("content", "fragment"),
    [
        (b"not an mcap file\n", "does not start with the MCAP magic"),
        (b"\x89MCAP0\r\n" + b"\x01" * 40, "not a readable MCAP file"),
    ],
)
def test_a_bad_mcap_file_is_a_clear_input_error(
    tmp_path: Path, content: bytes, fragment: str
) -> None:
    path = tmp_path / "bad.mcap"
    path.write_bytes(content)
    with pytest.raises(InputFileError, match=fragment):
        list(read_mcap(path))
    assert main(["monitor", "--replay", str(path)]) == 2


# -- Foxglove WebSocket protocol (foxglove.websocket.v1), client side -------------------------


async def _advertised(ws: Any, topics: set[str], timeout_s: float) -> dict[str, dict[str, Any]]:
    channels: dict[str, dict[str, Any]] = {}
    async with asyncio.timeout(timeout_s):
        while not topics <= set(channels):
            raw = await ws.recv()
            if isinstance(raw, str):
                msg = json.loads(raw)
                if msg["op"] == "advertise":
                    channels.update({c["topic"]: c for c in msg["channels"]})
    return channels


async def _messages(ws: Any, wanted: set[int], timeout_s: float) -> dict[int, list[bytes]]:
    got: dict[int, list[bytes]] = {sub: [] for sub in wanted}
    async with asyncio.timeout(timeout_s):
        while not all(len(v) >= 2 for v in got.values()):
            raw = await ws.recv()
            if isinstance(raw, bytes) and raw[0] == 0x01:  # Message Data
                sub, _log_time_ns = struct.unpack_from("<IQ", raw, 1)
                if sub in got:
                    got[sub].append(raw[13:])
    return got


async def _subscribe_and_receive(url: str, robot: str) -> dict[int, list[bytes]]:
    """Connect, subscribe to the robot's image and state channels, and take two of each."""
    async with websockets.connect(url, subprotocols=["foxglove.websocket.v1"]) as ws:
        assert ws.subprotocol == "foxglove.websocket.v1"
        info = json.loads(await ws.recv())
        assert info["op"] == "serverInfo"
        image_t, state_t = f"/alice/{robot}/frame", f"/alice/{robot}/state"
        channels = await _advertised(ws, {image_t, state_t}, 30)
        assert channels[image_t]["schemaName"] == "foxglove.CompressedImage"
        assert channels[image_t]["encoding"] == "protobuf"
        assert channels[state_t]["encoding"] == "json"
        assert json.loads(channels[state_t]["schema"])["title"] == "StateRecord"
        subs = [{"id": 1, "channelId": channels[image_t]["id"]},
                {"id": 2, "channelId": channels[state_t]["id"]}]  # fmt: skip
        await ws.send(json.dumps({"op": "subscribe", "subscriptions": subs}))
        got = await _messages(ws, {1, 2}, 30)
    jpeg = protobuf_bytes_field(got[1][0], 2)
    assert jpeg is not None
    assert cv2.imdecode(np.frombuffer(jpeg, np.uint8), cv2.IMREAD_COLOR) is not None
    state = StateRecord.model_validate_json(got[2][-1])
    assert state.controller and state.t_s > 0
    return got


def _foxglove_url(m: Monitor) -> str:
    return wait_until(
        lambda: (found := re.search(r"foxglove: (ws://\S+)", m.err.text())) and found.group(1),
        60,
        "the monitor to start its Foxglove server",
    )


async def test_foxglove_client_receives_image_and_state(
    lone_robot: SimRobot, monitors: Any
) -> None:
    m: Monitor = monitors("--connect", lone_robot.zenoh_endpoint, "--foxglove", "0")
    await _subscribe_and_receive(_foxglove_url(m), "lone")
    assert m.stop() == 0, m.err.text()  # SIGTERM ends it like Ctrl-C


async def test_a_replay_feeds_the_foxglove_server(
    lone_robot: SimRobot, monitors: Any, tmp_path: Path
) -> None:
    path = tmp_path / "for-foxglove.mcap"
    rec = monitors("--connect", lone_robot.zenoh_endpoint, "--duration", "4", "--record", str(path))
    assert rec.finish() == 0, rec.err.text()
    m: Monitor = monitors("--replay", str(path), "--speed", "1", "--foxglove", "0")
    await _subscribe_and_receive(_foxglove_url(m), "lone")
    assert m.finish() == 0, m.err.text()  # the replay ends by itself
    assert "robot lone via replay of" in m.out.text()
