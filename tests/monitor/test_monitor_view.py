"""The monitor without a network: decoding, the view, the dashboard, recordings."""

from __future__ import annotations

import json
import math
import re
from pathlib import Path

import cv2
import numpy as np
import pytest
from rich.console import Console

from alice.errors import InputFileError
from alice.monitor.dashboard import (
    MonitorMessage,
    MonitorView,
    decode_sample,
    render_dashboard,
    rms,
    sparkline,
)
from alice.monitor.record import FrameSaver, Recorder, read_recording, record_line
from alice.telemetry.schema import (
    ComponentStatus,
    EpisodeRecord,
    FrameInfo,
    HealthRecord,
    LoopTiming,
    RecordKind,
    StateRecord,
    TargetBox,
    TelemetryStats,
)

JPEG = bytes(cv2.imencode(".jpg", np.full((48, 64, 3), 90, np.uint8))[1])


def state_msg(i: int, ex: float, ey: float, lost: bool = False, late_ms: float = 0.5) -> bytes:
    return StateRecord(
        t_s=i * 0.02,
        controller="actor_critic",
        episode=3,
        episode_steps=i,
        state=4,
        action=0,
        reward=0.97,
        offset_x_px=ex,
        offset_y_px=ey,
        target_lost=lost,
        alpha_eff=0.0975,
        nu_bar=0.025,
        pan_steps=5,
        tilt_steps=-7,
        timing=LoopTiming(cycle_lateness_ms=late_ms, locate_ms=0.21),
    ).to_json_bytes()


def episode_msg(n: int) -> bytes:
    return EpisodeRecord(
        t_s=float(n),
        controller="actor_critic",
        episode=n,
        length_steps=5000 + n,
        mean_reward=0.9,
        nu_bar=0.0312,
        alpha_eff=0.0969,
        rms_error_px=2.5,
        reason="v_drop",
    ).to_json_bytes()


def frame_info(seq: int) -> bytes:
    box = TargetBox(x_px=10, y_px=12, width_px=20, height_px=16)
    return FrameInfo(
        seq=seq, t_s=1.0, width_px=64, height_px=48, jpeg_quality=80, encode_ms=0.4, target=box
    ).to_json_bytes()


def health_msg(ok: bool = True) -> bytes:
    return HealthRecord(
        t_s=5.0,
        ok=ok,
        uptime_s=123.0,
        components={
            "camera": ComponentStatus(ok=True, age_s=0.03, counters={"fps": 29.5}),
            "link": ComponentStatus(ok=ok, detail="reply timeout" if not ok else "/dev/pic"),
        },
        telemetry=TelemetryStats(connected=True, state_sent=77, frames_sent=9),
    ).to_json_bytes()


def text_of(view: MonitorView, now_s: float) -> str:
    console = Console(record=True, width=140, color_system=None)
    console.print(render_dashboard(view, now_s))
    return console.export_text()


# -- decoding ------------------------------------------------------------------------------


def test_decode_state_uses_the_shared_model() -> None:
    msg = decode_sample("alice/r1/state", state_msg(1, 3.0, 4.0), None, 100.0)
    assert msg.error is None and msg.kind is RecordKind.STATE and msg.robot_id == "r1"
    assert isinstance(msg.record, StateRecord) and msg.record.offset_y_px == 4.0


@pytest.mark.parametrize(
    ("key", "payload", "attachment", "fragment"),
    [
        ("alice/r1/state", b"{not json", None, "not JSON"),
        ("alice/r1/state", b"[1, 2]", None, "not an object"),
        ("alice/r1/state", b'{"t_s": 1, "controller": "q"}', None, 'no integer "schema"'),
        ("alice/r1/state", b'{"schema": 2, "t_s": 1, "controller": "q"}', None, "newer"),
        ("alice/r1/state", b'{"schema": 1, "t_s": "x", "controller": "q"}', None, "t_s"),
        ("alice/r1/frame", JPEG, None, "no attachment"),
        ("alice/r1/frame", b"PNG...", frame_info(1), "not a JPEG"),
        ("alice/r1/other", b"{}", None, "unknown key"),
    ],
)
def test_unreadable_samples_become_messages_that_say_why(
    key: str, payload: bytes, attachment: bytes | None, fragment: str
) -> None:
    msg = decode_sample(key, payload, attachment, 1.0)
    assert msg.record is None and msg.error is not None and fragment in msg.error


def test_unknown_fields_of_schema_1_are_ignored() -> None:
    data = json.loads(state_msg(1, 0.0, 0.0))
    data["added_in_a_later_version"] = 7
    msg = decode_sample("alice/r1/state", json.dumps(data).encode(), None, 1.0)
    assert msg.error is None


# -- the view and its rendering ------------------------------------------------------------


def build_view() -> MonitorView:
    view = MonitorView("r1", "tcp/127.0.0.1:7447")
    for i in range(50):  # |e| = 5 for 50 steps
        view.apply(decode_sample("alice/r1/state", state_msg(i, 3.0, 4.0), None, 100 + i / 50))
    for i in range(50, 100):  # then |e| = 10 for 50 steps, lateness 2.0 ms
        msg = state_msg(i, -6.0, 8.0, late_ms=2.0)
        view.apply(decode_sample("alice/r1/state", msg, None, 100 + i / 50))
    lost = state_msg(100, 40.0, 40.0, lost=True)  # a lost target adds no error sample
    view.apply(decode_sample("alice/r1/state", lost, None, 102.0))
    for n in range(10):  # more than the 8 rows kept
        view.apply(decode_sample("alice/r1/episode", episode_msg(n), None, 102.0))
    view.apply(decode_sample("alice/r1/health", health_msg(ok=False), None, 102.0))
    view.apply(decode_sample("alice/r1/frame", JPEG, frame_info(33), 102.0))
    view.apply(decode_sample("alice/r1/state", b"garbage", None, 102.0))
    view.apply(decode_sample("alice/r2/state", state_msg(1, 99.0, 99.0), None, 102.0))
    return view


def test_view_keeps_bounded_history_and_ignores_other_robots() -> None:
    view = build_view()
    assert len(view.errors_px) == 100  # the lost step and robot r2 added nothing
    assert [e.episode for e in view.episodes] == list(range(2, 10))
    assert view.counts[RecordKind.STATE] == 101 and view.unreadable == 1
    assert view.state is not None and view.state.target_lost
    assert view.frame is not None and view.frame.seq == 33 and view.frame_bytes == len(JPEG)


def test_dashboard_shows_hand_computed_figures() -> None:
    text = text_of(build_view(), now_s=104.5)
    # the last 50 error samples are all |(-6, 8)| = 10; the max over 100 samples is 10
    assert re.search(r"RMS \|e\| last 50\s+10\.00 px", text)
    assert re.search(r"max \|e\| last 100\s+10\.00 px", text)
    # 101 lateness samples (the lost step has one too): 51 × 0.5 ms and 50 × 2.0 ms, so the
    # median (the 51st sorted value) is 0.5 and the max 2.0
    assert re.search(r"lateness p50/max \(101\)\s+0\.50 / 2\.00 ms", text)
    assert "actor_critic" in text and "LOST" in text and "S4" in text
    assert re.search(r"α_eff\s+0\.0975", text) and re.search(r"ν̄\s+0\.0250", text)
    # episodes newest first, only the last eight: 9 … 2
    rows = re.findall(r"^\W*(\d)\s+actor_critic\s+50\d\d", text, flags=re.M)
    assert rows == [str(n) for n in range(9, 1, -1)]
    assert "DEGRADED" in text and "FAULT" in text and "reply timeout" in text
    assert "fps=29.5" in text and "sent 77 state, 9 frames" in text
    assert "#33  64×48 q80" in text and "20×16 px" in text
    assert "unreadable 1" in text and "last message 2.5 s ago" in text
    # state rate: 101 records between rx 100.0 and 102.0 → (101 − 1) / 2.0 s = 50 Hz
    assert "state 50.0 Hz" in text
    assert "ALIVE" in text


def test_dashboard_before_any_data() -> None:
    text = text_of(MonitorView("r9", "tcp/10.0.0.2:7447"), now_s=0.0)
    assert "waiting for state" in text and "no health record yet" in text
    assert "no episode finished yet" in text and "UNKNOWN" in text and "never" in text


def test_robot_gone_is_shown() -> None:
    view = build_view()
    view.apply(decode_sample("alice/r1/alive", b"", None, 103.0, alive=False))
    assert "GONE" in text_of(view, 103.0)


def test_rms_and_sparkline() -> None:
    assert rms([3.0, 4.0]) == pytest.approx(math.sqrt(12.5))
    assert rms([]) is None
    assert sparkline([0.0, 1.0, 2.0]) == "▁▄█"
    assert sparkline([0.0, 0.0]) == "▁▁"


# -- recordings ----------------------------------------------------------------------------


def sample_messages() -> list[MonitorMessage]:
    return [
        decode_sample("alice/r1/alive", b"", None, 1.0, alive=True),
        decode_sample("alice/r1/state", state_msg(1, 1.0, -2.0), None, 1.1),
        decode_sample("alice/r1/episode", episode_msg(4), None, 1.2),
        decode_sample("alice/r1/health", health_msg(), None, 1.3),
        decode_sample("alice/r1/frame", JPEG, frame_info(8), 1.4),
        decode_sample("alice/r1/state", b"\xff\x00 not json", None, 1.5),
    ]


def test_recording_round_trips(tmp_path: Path) -> None:
    path = tmp_path / "run.jsonl"
    sent = sample_messages()
    with Recorder(path) as recorder:
        for msg in sent:
            recorder.write(msg)
    assert recorder.lines == len(sent)
    lines = [json.loads(line) for line in path.read_text().splitlines()]
    assert lines[4]["attachment"]["seq"] == 8 and "jpeg_b64" in lines[4]  # frames inline
    assert lines[1]["payload"]["schema"] == 1 and "payload_b64" in lines[5]
    back = list(read_recording(path))
    assert [m.key for m in back] == [m.key for m in sent]
    assert [m.rx_unix_s for m in back] == [m.rx_unix_s for m in sent]
    assert [m.record for m in back] == [m.record for m in sent]
    assert back[0].alive is True and back[4].payload == JPEG
    assert back[5].error is not None and back[5].payload == sent[5].payload


def test_a_truncated_last_line_is_skipped_but_a_bad_middle_line_is_named(tmp_path: Path) -> None:
    good = [record_line(m) for m in sample_messages()[:3]]
    cut = tmp_path / "cut.jsonl"
    cut.write_text("\n".join([*good, good[1][:17]]) + "\n")
    assert len(list(read_recording(cut))) == 3
    bad = tmp_path / "bad.jsonl"
    bad.write_text("\n".join([good[0], "{oops", good[1]]) + "\n")
    with pytest.raises(InputFileError, match="line 2"):
        list(read_recording(bad))
    with pytest.raises(InputFileError, match="does not exist"):
        list(read_recording(tmp_path / "missing.jsonl"))


def test_frame_saver_writes_the_exact_jpeg(tmp_path: Path) -> None:
    saver = FrameSaver(tmp_path / "frames")
    assert saver.save(decode_sample("alice/r1/frame", JPEG, frame_info(8), 1.0)) is not None
    assert saver.save(decode_sample("alice/r1/state", state_msg(1, 0, 0), None, 1.0)) is None
    assert (tmp_path / "frames" / "frame_00000008.jpg").read_bytes() == JPEG
    assert saver.saved == 1
    not_dir = tmp_path / "file"
    not_dir.write_text("x")
    with pytest.raises(InputFileError, match="not a directory"):
        FrameSaver(not_dir)
