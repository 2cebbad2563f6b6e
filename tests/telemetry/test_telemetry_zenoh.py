"""ZenohTelemetry against real Zenoh sessions on loopback (a second session subscribes)."""

from __future__ import annotations

import asyncio
import json
import socket
import threading
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from typing import Any

import cv2
import numpy as np
import pytest
import zenoh

from alice.clock import ManualClock
from alice.messages import Frame
from alice.telemetry.frames import EncodedFrame, FrameAnnotations, JpegFrameEncoder
from alice.telemetry.publisher import FrameOutcome, NullTelemetry, ZenohTelemetry, telemetry_sink
from alice.telemetry.schema import (
    ComponentStatus,
    EpisodeRecord,
    FrameInfo,
    HealthRecord,
    LoopTiming,
    StateRecord,
    TargetBox,
)
from alice.telemetry.settings import TelemetrySettings
from alice.telemetry.zenoh_config import ZenohMode, ZenohSettings, open_session
from alice.vision.acquisition import PixelFormat, delivered_frame

WAIT_S = 10.0  # upper bound for deliveries on a loaded machine; passing tests take ms


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def robot_settings(port: int, **extra: Any) -> TelemetrySettings:
    zenoh_settings = ZenohSettings(listen=[f"tcp/127.0.0.1:{port}"])
    return TelemetrySettings(robot_id="r1", zenoh=zenoh_settings, **extra)


@dataclass
class Received:
    """What a plain Zenoh subscriber saw: (key, payload, attachment, encoding) tuples."""

    samples: list[tuple[str, bytes, bytes | None, str]] = field(default_factory=list)
    lock: threading.Lock = field(default_factory=threading.Lock)

    def __call__(self, sample: zenoh.Sample) -> None:
        attachment = sample.attachment.to_bytes() if sample.attachment is not None else None
        item = (str(sample.key_expr), sample.payload.to_bytes(), attachment, str(sample.encoding))
        with self.lock:
            self.samples.append(item)

    def on(self, key: str) -> list[tuple[str, bytes, bytes | None, str]]:
        with self.lock:
            return [s for s in self.samples if s[0] == key]


@pytest.fixture
def port() -> int:
    return free_port()


@pytest.fixture
def open_viewer(port: int) -> Iterator[Callable[[], Any]]:
    """Opens a second Zenoh session (the operator's side) connected to the robot's port.

    Call it once the robot listens: a peer that connects before that waits for its retry.
    """
    sessions: list[Any] = []

    def open_() -> Any:
        sessions.append(open_session(ZenohSettings(listen=[], connect=[f"tcp/127.0.0.1:{port}"])))
        return sessions[-1]

    yield open_
    for session in sessions:
        session.close()


async def until(condition: Callable[[], bool], timeout_s: float = WAIT_S) -> None:
    deadline_s = time.monotonic() + timeout_s
    while not condition():
        if time.monotonic() > deadline_s:
            raise AssertionError("condition not met in time")
        await asyncio.sleep(0.01)


async def connected(tel: ZenohTelemetry) -> None:
    await until(lambda: tel.stats().has_subscribers)


def state(i: int) -> StateRecord:
    return StateRecord(
        t_s=float(i),
        controller="rf_sarsa",
        episode=2,
        episode_steps=i,
        state=i % 9,
        action=3,
        reward=0.75,
        offset_x_px=1.5,
        offset_y_px=-2.0,
        pan_steps=12,
        tilt_steps=-3,
        alpha_eff=0.096,
        nu_bar=0.04,
        timing=LoopTiming(cycle_lateness_ms=0.3, locate_ms=0.15),
    )


async def test_a_subscriber_receives_every_record_kind_with_the_documented_schema(
    port: int, open_viewer: Callable[[], Any]
) -> None:
    got = Received()
    async with ZenohTelemetry(robot_settings(port)) as tel:
        viewer = open_viewer()
        viewer.declare_subscriber("alice/r1/*", got)
        await connected(tel)
        assert tel.publish_state(state(5))
        episode = EpisodeRecord(
            t_s=9.0,
            controller="rf_sarsa",
            episode=1,
            length_steps=5123,
            mean_reward=0.8,
            nu_bar=0.05,
            alpha_eff=0.095,
            rms_error_px=3.1,
            reason="v_drop",
        )
        assert tel.publish_episode(episode)
        components = {"camera": ComponentStatus(ok=True, age_s=0.02, counters={"fps": 30.0})}
        assert tel.publish_health({"t_s": 10.0, "ok": True, "components": components})
        image = np.full((480, 640, 3), 128, np.uint8)
        box = TargetBox(x_px=300, y_px=220, width_px=40, height_px=40)
        assert (
            tel.offer_frame(Frame(image, 42, 8.5), FrameAnnotations(42, 8.5, box))
            is FrameOutcome.ACCEPTED
        )
        await until(lambda: len(got.samples) == 4)

    [(_, raw_state, att, enc)] = got.on("alice/r1/state")
    assert att is None and enc == "application/json"
    wire = json.loads(raw_state)
    assert wire["schema"] == 1  # spelled "schema" on the wire
    assert wire["controller"] == "rf_sarsa" and wire["offset_y_px"] == -2.0
    assert StateRecord.model_validate(wire) == state(5)

    [(_, raw_episode, _, _)] = got.on("alice/r1/episode")
    assert EpisodeRecord.model_validate_json(raw_episode) == episode

    [(_, raw_health, _, _)] = got.on("alice/r1/health")
    health = HealthRecord.model_validate_json(raw_health)
    assert health.components["camera"].counters == {"fps": 30.0}
    assert health.telemetry is not None and health.telemetry.state_sent == 1

    [(_, jpeg, raw_info, enc)] = got.on("alice/r1/frame")
    assert enc == "image/jpeg" and raw_info is not None
    info = FrameInfo.model_validate_json(raw_info)
    assert (info.seq, info.t_s, info.width_px, info.height_px) == (42, 8.5, 640, 480)
    assert info.target == box and info.jpeg_quality == 80
    decoded = cv2.imdecode(np.frombuffer(jpeg, np.uint8), cv2.IMREAD_COLOR)
    assert decoded.shape == (480, 640, 3)
    assert abs(int(decoded[10, 10, 0]) - 128) <= 3  # the grey background survives JPEG


async def test_liveliness_token_present_while_running_and_gone_after(
    port: int, open_viewer: Callable[[], Any]
) -> None:
    events: list[tuple[str, zenoh.SampleKind]] = []
    async with ZenohTelemetry(robot_settings(port)):
        viewer = open_viewer()
        viewer.liveliness().declare_subscriber(
            "alice/*/alive", lambda s: events.append((str(s.key_expr), s.kind)), history=True
        )
        await until(lambda: len(events) == 1)
        replies = list(viewer.liveliness().get("alice/*/alive", timeout=WAIT_S))
        assert [str(r.ok.key_expr) for r in replies if r.ok] == ["alice/r1/alive"]
    await until(lambda: len(events) == 2)
    assert events == [
        ("alice/r1/alive", zenoh.SampleKind.PUT),
        ("alice/r1/alive", zenoh.SampleKind.DELETE),
    ]


class GatedEncoder:
    """The real encoder, held at a gate: simulates an encode that takes as long as we like."""

    def __init__(self) -> None:
        self.inner = JpegFrameEncoder(80, 320)
        self.entered = threading.Event()
        self.release = threading.Event()

    def __call__(self, image: Any, annotations: FrameAnnotations) -> EncodedFrame:
        self.entered.set()
        self.release.wait(WAIT_S)
        return self.inner(image, annotations)


async def test_frames_offered_during_a_slow_encode_are_dropped_not_queued(
    port: int, open_viewer: Callable[[], Any]
) -> None:
    got = Received()
    clock = ManualClock()
    encoder = GatedEncoder()
    image = np.zeros((480, 640, 3), np.uint8)
    async with ZenohTelemetry(robot_settings(port), clock=clock, encoder=encoder) as tel:
        viewer = open_viewer()
        viewer.declare_subscriber("alice/r1/frame", got)
        await connected(tel)
        assert (
            tel.offer_frame(Frame(image, 1, 0.0), FrameAnnotations(1, 0.0)) is FrameOutcome.ACCEPTED
        )
        assert await asyncio.to_thread(encoder.entered.wait, WAIT_S)
        outcomes = []
        for seq in range(2, 7):  # each one is due by the rate, but the encoder is busy
            clock.advance(0.1)
            outcomes.append(tel.offer_frame(Frame(image, seq, 0.0), FrameAnnotations(seq, 0.0)))
        assert outcomes == [FrameOutcome.DROPPED_BUSY] * 5
        encoder.release.set()
        await until(lambda: tel.stats().frames_sent == 1)
        assert (
            tel.offer_frame(Frame(image, 7, 0.0), FrameAnnotations(7, 0.0)) is FrameOutcome.ACCEPTED
        )
        await until(lambda: len(got.samples) == 2)
        # same instant as frame 7: within the rate period, so skipped (not dropped)
        assert (
            tel.offer_frame(Frame(image, 8, 0.0), FrameAnnotations(8, 0.0))
            is FrameOutcome.SKIPPED_RATE
        )
        stats = tel.stats()
    seqs = [FrameInfo.model_validate_json(att or b"").seq for _, _, att, _ in got.samples]
    assert seqs == [1, 7]  # 2..6 were dropped, none was sent late
    assert stats.frames_offered == 8
    assert (stats.frames_dropped_busy, stats.frames_skipped_rate, stats.frames_sent) == (5, 1, 2)
    latest = tel.latest_jpeg()
    assert latest is not None and latest.seq == 7 and latest.data[:2] == b"\xff\xd8"


async def test_a_slow_subscriber_does_not_slow_the_publisher(
    port: int, open_viewer: Callable[[], Any]
) -> None:
    # The subscriber is stuck in its first callback until the publisher has finished: if a
    # put waited for it, the 300 publishes could not complete before the release. (How
    # fast they complete is a speed: benchmarks/bench_telemetry.py, "slow subscriber".)
    seen: list[int] = []
    release = threading.Event()

    def stuck(sample: zenoh.Sample) -> None:
        seen.append(1)
        release.wait(WAIT_S)

    async with ZenohTelemetry(robot_settings(port)) as tel:
        viewer = open_viewer()
        viewer.declare_subscriber("alice/r1/*", stuck)
        await connected(tel)
        assert tel.publish_state(state(0))
        await until(lambda: bool(seen))  # the subscriber is there, and now stuck
        big = np.random.default_rng(0).integers(0, 255, (480, 640, 3), dtype=np.uint8)
        try:
            results = []
            for i in range(1, 301):
                results.append(tel.publish_state(state(i)))
                tel.offer_frame(Frame(big, i, float(i)), FrameAnnotations(i, float(i)))
            taken_while_publishing = len(seen)
            stats = tel.stats()
        finally:
            release.set()
    assert all(results) and stats.put_errors == 0 and stats.state_sent == 301
    assert taken_while_publishing == 1, "the subscriber took more samples while it was stuck"


async def test_a_broken_session_is_counted_never_raised(port: int) -> None:
    async with ZenohTelemetry(robot_settings(port)) as tel:
        assert tel.publish_state(state(0))
        tel._session.close()  # the session breaks underneath the publisher
        results = [tel.publish_state(state(i)) for i in range(1, 11)]
        assert not tel.publish_episode(
            EpisodeRecord(
                t_s=0,
                controller="q",
                episode=0,
                length_steps=1,
                mean_reward=0,
                nu_bar=0,
                alpha_eff=0.1,
            )
        )
        stats = tel.stats()
    assert results == [False] * 10
    assert stats.put_errors == 11 and stats.state_sent == 1
    assert stats.last_error is not None and "alice/r1/episode" in stats.last_error


async def test_peer_gone_changes_nothing_for_the_caller(
    port: int, open_viewer: Callable[[], Any]
) -> None:
    got = Received()
    async with ZenohTelemetry(robot_settings(port)) as tel:
        viewer = open_viewer()
        viewer.declare_subscriber("alice/r1/state", got)
        await connected(tel)
        assert tel.publish_state(state(0))
        await until(lambda: len(got.samples) == 1)
        viewer.close()
        await until(lambda: not tel.stats().has_subscribers)
        assert all(tel.publish_state(state(i)) for i in range(1, 51))
        stats = tel.stats()
    assert stats.put_errors == 0 and stats.state_sent == 51


async def test_invalid_records_are_counted_not_raised(port: int) -> None:
    async with ZenohTelemetry(robot_settings(port)) as tel:
        assert not tel.publish_state({"t_s": "soon", "controller": "q"})
        assert not tel.publish_episode({"episode": -1})
        assert not tel.publish_health({"ok": "perhaps"})
        bad = tel.offer_frame(Frame(np.zeros((4, 4), np.float64), 1, 0.0), FrameAnnotations(1, 0.0))  # type: ignore[arg-type]
        assert bad is FrameOutcome.ACCEPTED  # taken by the worker, which fails to encode it
        await until(lambda: tel.stats().frame_errors == 1)
        stats = tel.stats()
    assert stats.invalid_records == 3 and stats.state_sent == 0
    assert "uint8" in (stats.last_error or "")


async def test_client_without_router_runs_on_and_connects_when_the_router_appears(
    port: int,
) -> None:
    settings = TelemetrySettings(
        robot_id="r1",
        zenoh=ZenohSettings(
            mode=ZenohMode.CLIENT, connect=[f"tcp/127.0.0.1:{port}"], connect_timeout_ms=200
        ),
        reconnect_min_s=0.05,
        reconnect_max_s=0.2,
    )
    async with ZenohTelemetry(settings) as tel:
        stats = tel.stats()
        assert not stats.connected
        assert stats.session_error is not None and f"127.0.0.1:{port}" in stats.session_error
        assert not tel.publish_state(state(0))  # returns at once, counted
        assert tel.stats().offline_drops == 1

        router_config = zenoh.Config()
        router_config.insert_json5("mode", '"router"')
        router_config.insert_json5("listen/endpoints", json.dumps([f"tcp/127.0.0.1:{port}"]))
        router_config.insert_json5("scouting/multicast/enabled", "false")
        router = zenoh.open(router_config)
        try:
            await until(lambda: tel.stats().connected)
            got = Received()
            router.declare_subscriber("alice/r1/state", got)
            await connected(tel)
            assert tel.publish_state(state(1))
            await until(lambda: len(got.samples) == 1)
        finally:
            router.close()
    assert StateRecord.model_validate_json(got.samples[0][1]).t_s == 1.0


async def test_listen_port_taken_degrades_instead_of_failing(port: int) -> None:
    with socket.socket() as squatter:
        squatter.bind(("127.0.0.1", port))
        squatter.listen()
        settings = robot_settings(port, reconnect_min_s=5.0, reconnect_max_s=5.0)
        async with ZenohTelemetry(settings) as tel:
            assert not tel.publish_state(state(0))
            stats = tel.stats()
    assert not stats.connected and stats.offline_drops == 1
    assert "in use" in (stats.session_error or "")


async def test_null_sink_has_the_same_surface_and_validates() -> None:
    sink = telemetry_sink(TelemetrySettings(enabled=False))
    assert isinstance(sink, NullTelemetry)
    async with sink:
        assert not sink.publish_state(state(1))
        assert not sink.publish_state({"t_s": "x"})
        image = np.zeros((4, 4, 3), np.uint8)
        assert (
            sink.offer_frame(Frame(image, 1, 0.0), FrameAnnotations(1, 0.0))
            is FrameOutcome.DISABLED
        )
        assert sink.latest_jpeg() is None
        stats = sink.stats()
    assert stats.invalid_records == 1 and stats.frames_offered == 1 and not stats.connected
    assert isinstance(telemetry_sink(TelemetrySettings()), ZenohTelemetry)


def camera_jpeg_frame(seq: int) -> tuple[Frame, bytes]:
    """A frame as an MJPG camera delivers it: the camera's own JPEG bytes, undecoded."""
    image = np.full((480, 640, 3), 90, np.uint8)
    cv2.rectangle(image, (300, 220), (340, 260), (250, 250, 250), -1)
    ok, buf = cv2.imencode(".jpg", image, [cv2.IMWRITE_JPEG_QUALITY, 70])
    assert ok
    frame = delivered_frame(buf.reshape(1, -1), PixelFormat.MJPG, (640, 480), seq, 1.0)
    return frame, buf.tobytes()


@pytest.mark.parametrize(
    ("extra", "forwarded"),
    [
        ({}, True),  # the camera's JPEG is already the size asked for: sent as captured
        ({"jpeg_width_px": 0}, True),  # 0 keeps the camera's size
        ({"jpeg_width_px": 320}, False),  # a smaller view needs a re-encode
        ({"forward_camera_jpeg": False}, False),  # drawn into the picture, as before
    ],
)
async def test_a_camera_jpeg_is_forwarded_unless_it_must_change(
    port: int, open_viewer: Callable[[], Any], extra: dict[str, Any], forwarded: bool
) -> None:
    got = Received()
    frame, camera_bytes = camera_jpeg_frame(3)
    box = TargetBox(x_px=300, y_px=220, width_px=40, height_px=40)
    async with ZenohTelemetry(robot_settings(port, **extra)) as tel:
        viewer = open_viewer()
        viewer.declare_subscriber("alice/r1/frame", got)
        await connected(tel)
        assert tel.offer_frame(frame, FrameAnnotations(3, 1.0, box)) is FrameOutcome.ACCEPTED
        await until(lambda: len(got.samples) == 1)
        latest = tel.latest_jpeg()
    [(_, jpeg, raw_info, _)] = got.samples
    info = FrameInfo.model_validate_json(raw_info or b"")
    assert latest is not None and latest.data == jpeg and latest.overlay_drawn is not forwarded
    assert (jpeg == camera_bytes) is forwarded
    assert info.overlay_drawn is not forwarded
    if forwarded:
        assert (info.jpeg_quality, info.encode_ms, info.target) == (None, 0.0, box)
        assert latest.box_px == (300.0, 220.0, 40.0, 40.0)
    else:
        assert info.jpeg_quality == 80
        assert info.width_px == extra.get("jpeg_width_px", 640)


async def test_the_schemas_answer_a_late_query_and_are_put_once_per_session(
    port: int, open_viewer: Callable[[], Any]
) -> None:
    """Every checked-in JSON Schema is on ``alice/r1/schema/<Record>``: a queryable answers
    a reader that joins later, and each (re)opened session puts them once."""
    from alice.contract import documents

    expected = {f"alice/r1/schema/{name}": raw for name, raw in documents().items()}
    assert "alice/r1/schema/StateRecord" in expected and "alice/r1/schema/index" in expected
    async with ZenohTelemetry(robot_settings(port)):
        viewer = open_viewer()
        replies = await asyncio.to_thread(
            lambda: list(viewer.get("alice/r1/schema/*", timeout=WAIT_S))
        )
        answers = {str(r.ok.key_expr): r.ok for r in replies if r.ok is not None}
        assert {k: s.payload.to_bytes() for k, s in answers.items()} == expected
        assert {str(s.encoding) for s in answers.values()} == {"application/json"}
        one = await asyncio.to_thread(
            lambda: list(viewer.get("alice/r1/schema/Status", timeout=WAIT_S))
        )
        assert [str(r.ok.key_expr) for r in one if r.ok is not None] == ["alice/r1/schema/Status"]
        # the state stream's subscribers do not see them: one chunk deeper than alice/r1/*
        got = Received()
        viewer.declare_subscriber("alice/r1/*", got)
        assert got.samples == []
    # a subscriber present when the session opens receives the one put of each
    got = Received()
    listener = open_session(ZenohSettings(listen=[f"tcp/127.0.0.1:{port}"]))
    try:
        listener.declare_subscriber("alice/r1/schema/*", got)
        connect = ZenohSettings(listen=[], connect=[f"tcp/127.0.0.1:{port}"])
        async with ZenohTelemetry(TelemetrySettings(robot_id="r1", zenoh=connect)):
            await until(lambda: len(got.samples) == len(expected))
        assert {key: raw for key, raw, _, _ in got.samples} == expected
    finally:
        listener.close()
