"""The pure parts of the station: telemetry → Foxglove channels, the fleet view, the layout."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
from foxglove.messages import CompressedImage, Timestamp
from rich.console import Console

from alice.cli import main
from alice.monitor.channels import (
    channel_messages,
    protobuf_bytes_field,
    record_json_schema,
    split_topic,
)
from alice.monitor.dashboard import decode_sample
from alice.monitor.fleet import FleetView, render_fleet
from alice.monitor.foxglove_layout import layout_json
from alice.telemetry.schema import (
    ComponentStatus,
    FrameInfo,
    HealthRecord,
    StateRecord,
    TargetBox,
)

ROOT = Path(__file__).resolve().parents[2]
JPEG = b"\xff\xd8\xff\xe0fake-jpeg-body\xff\xd9"


CONTRACT_V1 = Path(__file__).resolve().parents[2] / "alice" / "contract" / "v1"


def test_a_frame_becomes_image_annotations_and_info_with_both_times() -> None:
    info = FrameInfo(seq=7, t_s=12.5, width_px=320, height_px=240, jpeg_quality=80,
                     encode_ms=1.0, target=TargetBox(x_px=10, y_px=20, width_px=30, height_px=40),
                     label="ssd", score=0.9)  # fmt: skip
    msg = decode_sample("alice/r1/frame", JPEG, info.to_json_bytes(), 1000.25)
    out = channel_messages(msg, sequence=3)
    assert [m.topic for m in out] == [
        "/alice/r1/frame/info", "/alice/r1/frame", "/alice/r1/frame/annotations"
    ]  # fmt: skip
    assert all(m.log_time_ns == 1_000_250_000_000 and m.sequence == 3 for m in out)
    assert all(m.publish_time_ns == 12_500_000_000 for m in out)  # the robot's capture time
    assert protobuf_bytes_field(out[1].data, 2) == JPEG
    assert b"ssd 0.90" in out[2].data  # the label drawn beside the box
    assert FrameInfo.model_validate_json(out[0].data) == info


def test_records_pass_through_byte_for_byte_and_bad_ones_are_kept_aside() -> None:
    state = StateRecord(t_s=3.0, controller="sarsa").to_json_bytes()
    (m,) = channel_messages(decode_sample("alice/r1/state", state, None, 5.0), 1)
    assert (m.topic, m.data, m.publish_time_ns) == ("/alice/r1/state", state, 3_000_000_000)
    (bad,) = channel_messages(decode_sample("alice/r1/health", b"{not json", None, 5.0), 2)
    body = json.loads(bad.data)
    assert bad.topic == "/alice/r1/unreadable" and "not JSON" in body["error"]
    assert channel_messages(decode_sample("elsewhere/x", b"", None, 5.0), 3) == []


def test_protobuf_field_reader_matches_the_sdk_encoding_and_refuses_garbage() -> None:
    encoded = CompressedImage(timestamp=Timestamp(sec=1, nsec=2), frame_id="camera",
                              data=JPEG, format="jpeg").encode()  # fmt: skip
    assert protobuf_bytes_field(encoded, 2) == JPEG
    assert protobuf_bytes_field(encoded, 3) == b"jpeg"
    with pytest.raises(ValueError, match="past the end"):
        protobuf_bytes_field(b"\x12\x7f" + b"x" * 3, 2)


def test_json_schema_is_the_record_model_and_topics_parse_back() -> None:
    raw = record_json_schema(HealthRecord)
    assert raw == (CONTRACT_V1 / "HealthRecord.json").read_bytes()  # the robot's own bytes
    schema = json.loads(raw)
    assert schema["title"] == "HealthRecord" and "schema" in schema["properties"]
    assert split_topic("/alice/r-1.a/frame/annotations") == ("r-1.a", "frame/annotations")
    assert split_topic("/alice/r1/cmd") is None and split_topic("alice/r1/state") is None


def _state(rid: str, ex: float, ey: float) -> bytes:
    rec = StateRecord(t_s=1.0, controller="q_learning", offset_x_px=ex, offset_y_px=ey,
                      nu_bar=0.0125)  # fmt: skip
    return rec.to_json_bytes()


def test_the_fleet_lists_robots_alive_and_drops_one_whose_token_goes() -> None:
    fleet = FleetView("tcp/127.0.0.1:7447")
    for rid in ("b", "a", "c"):
        fleet.apply(decode_sample(f"alice/{rid}/alive", b"", None, 100.0, alive=True))
        fleet.apply(decode_sample(f"alice/{rid}/state", _state(rid, 3.0, 4.0), None, 100.0))
    bad = ComponentStatus(ok=False, detail="down")
    health = HealthRecord(t_s=1.0, ok=False, components={"link": bad}).to_json_bytes()
    fleet.apply(decode_sample("alice/c/health", health, None, 101.0))
    console = Console(width=120, record=True)
    console.print(render_fleet(fleet, 102.5))
    text = console.export_text()
    assert text.splitlines()[0] == "fleet: 3 alive via tcp/127.0.0.1:7447 — a b c"
    row_c = next(line for line in text.splitlines() if "│ c " in line)
    assert "q_learning" in row_c and "5.00 px" in row_c and "0.0125" in row_c
    assert "DEGRADED link" in row_c and "1.5 s" in row_c
    assert fleet.choose("2") == "b" and fleet.choose("c") == "c" and fleet.choose("9") is None
    fleet.apply(decode_sample("alice/b/alive", b"", None, 103.0, alive=False))
    assert fleet.alive_ids() == ["a", "c"] and fleet.choose("2") == "c"


def test_the_shipped_foxglove_layout_is_the_generated_one(tmp_path: Path) -> None:
    shipped = ROOT / "docs" / "foxglove" / "alice-layout.json"
    assert json.loads(shipped.read_text(encoding="utf-8")) == json.loads(layout_json("alice2"))
    out = tmp_path / "r7.json"
    assert main(["monitor", "--foxglove-layout", str(out), "--robot", "r7"]) == 0
    layout = json.loads(out.read_text(encoding="utf-8"))
    image = layout["content"]["items"][0]["content"]["config"]["imageMode"]
    assert image["imageTopic"] == "/alice/r7/frame"
    assert list(image["annotations"]) == ["/alice/r7/frame/annotations"]
