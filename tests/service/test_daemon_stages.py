"""The control stage of the task graph on the real simulated devices (VirtualPic on a pty,
SerialLink, SimCamera): stale or lost targets are not acted on, and a move is added to
the camera's pose at the frame's capture time."""

from __future__ import annotations

import asyncio
from collections.abc import AsyncIterator
from pathlib import Path

import numpy as np
import pytest

from alice.devices import open_devices
from alice.errors import DeviceError
from alice.messages import Frame, Target
from alice.service.coverage_process import CoverageProcess
from alice.service.daemon import TaskGraph
from alice.service.notify import SystemdNotifier
from alice.service.settings import load_settings
from alice.servo.scheduler import CycleReport
from alice.telemetry.publisher import NullTelemetry

pytestmark = pytest.mark.timeout(60)

CX, CY = (160 - 1) / 2, (120 - 1) / 2  # the processed image's centre


def target(t_s: float, ex: float = 0.0, ey: float = 0.0, lost: bool = False) -> Target:
    """A located target ``(ex, ey)`` processed px from the centre (x right, y up)."""
    return Target(CX + ex, CY - ey, 1.0, lost, 160, 120, frame_seq=1, t_s=t_s)


@pytest.fixture
async def graph(tmp_path: Path) -> AsyncIterator[TaskGraph]:
    env = {
        "ALICE_STORE__DIRECTORY": str(tmp_path),
        "ALICE_API__ENABLED": "false",
        "ALICE_TELEMETRY__ENABLED": "false",
        "ALICE_LOOP__CONTROLLER": "classical",
    }
    settings = load_settings(environ=env)
    async with open_devices(settings) as devices:
        g = TaskGraph(settings, devices, NullTelemetry(), CoverageProcess(), SystemdNotifier(None))
        await g.prepare()
        yield g


async def test_old_lost_or_parked_targets_move_nothing(graph: TaskGraph) -> None:
    now_s = graph.clock.now_s()
    graph.step.act(target(now_s - 0.5, ex=8.0))  # 500 ms old: older than max_target_age_ms
    graph.step.act(target(now_s, ex=8.0, lost=True))
    graph.robot.park_servos()
    graph.step.act(target(now_s, ex=8.0))
    assert graph.bank.steps_total == 0
    assert graph.loop_state.setpoint_steps is None
    graph.robot.centre_servos()
    graph.step.act(target(graph.clock.now_s(), ex=8.0))  # inside the 1 s centring hold
    assert graph.bank.steps_total == 0


async def test_a_move_adds_to_the_pose_at_capture_time(graph: TaskGraph) -> None:
    now_s = graph.clock.now_s()
    graph.poses.add(now_s - 0.040, 10.0, -4.0)  # where the camera was at capture
    graph.poses.add(now_s - 0.010, 25.0, 3.0)  # where it went afterwards
    # Classical tracking moves by the whole perceived offset (8, −3) steps; 1 step = 1
    # processed px at decimation 4 with 4 camera px per step: 10 + 8, −4 − 3.
    graph.step.act(target(now_s - 0.030, ex=8.0, ey=-3.0))
    assert graph.bank.steps_total == 1
    assert graph.loop_state.setpoint_steps == pytest.approx((18.0, -7.0))
    assert graph.loop_state.state == 2  # bottom-right cell S2: x > δ, y < −δ


async def test_the_published_state_record_is_the_one_built_from_the_status(
    graph: TaskGraph,
) -> None:
    from alice.service.records import state_data
    from alice.telemetry.schema import StateRecord
    from tests.service.state_reference import state_record

    graph.step.act(target(graph.clock.now_s(), ex=8.0, ey=-3.0))  # a step: every field known
    assert graph.bank.steps_total == 1
    now_s = graph.clock.now_s()
    data = state_data(now_s, graph.robot.state_fields(), graph.timing, 0.02)
    reference = state_record(now_s, graph.robot.status(), graph.timing, 0.02)
    assert StateRecord.model_validate(data).to_json_bytes() == reference.to_json_bytes()


async def test_the_pose_history_holds_what_each_cycle_sent(graph: TaskGraph) -> None:
    """The base of a move is where the pulses the host *sent* put the camera — on time, not
    a STATUS that trails them — with the servo arriving at its own speed."""
    limits = graph.settings.servo.limits
    pan_speed = limits.pan.speed_us_per_s / (limits.pan.us_per_deg * limits.pan.deg_per_step)
    t_s = graph.clock.now_s()
    graph.poses.clear()
    unsent = CycleReport(1, t_s, 0.0, 0, False, (True,) * 5, None)
    graph._on_cycle(unsent)
    assert graph.poses.at(t_s) is None  # nothing went out: nothing to follow
    centre = CycleReport(2, t_s, 0.0, 0, True, (False,) * 5, (1500, 1500, 1500, 1500, 1500))
    graph._on_cycle(centre)
    assert graph.poses.at(t_s) == pytest.approx((0.0, 0.0))
    # +100 µs of pan (24 steps at 11.1 µs/° and 0.375°/step), −50 µs of tilt
    moved = CycleReport(3, t_s + 0.02, 0.0, 0, True, (False,) * 5, (1600, 1450, 1500, 1500, 1500))
    graph._on_cycle(moved)
    assert graph.poses.at(t_s + 0.02) == pytest.approx((0.0, 0.0))  # not there yet
    pan, tilt = graph.poses.at(t_s + 0.025) or (None, None)
    assert pan == pytest.approx(pan_speed * 0.005)
    assert graph.poses.at(t_s + 0.2) == pytest.approx((24.0, -12.0))
    assert tilt is not None and -12.0 < tilt < 0.0


async def test_camera_frames_the_capture_stage_never_read_are_counted_dropped(
    graph: TaskGraph,
) -> None:
    """Every camera frame is located or counted as dropped: a seq gap between two reads is
    frames the camera replaced before the capture stage took them."""
    image = np.zeros((120, 160, 3), np.uint8)
    delivered = iter([Frame(image, seq, graph.clock.now_s()) for seq in (1, 2, 5, 6, 10)])

    class GappyCamera:
        async def wait_frame(self, after_seq: int = 0, **_: object) -> Frame:
            try:
                return next(delivered)
            except StopIteration:
                graph._running = False
                raise DeviceError("no more frames") from None

    graph.intake.camera = GappyCamera()  # type: ignore[assignment]
    graph.intake.handed_seq = 0  # no start-up frame: the first read starts the count
    graph._running = True
    await asyncio.wait_for(graph.intake.capture(), 10)
    assert graph.loop_state.frames_dropped_capture == 2 + 3  # 3, 4 and 7, 8, 9
    names = {m.name: m.value for m in graph.robot.metrics()}
    assert names["alice_frames_dropped_total"] == 5 + graph.intake.worker.skipped


async def test_seq_gaps_seen_by_the_cameras_tap_are_counted_dropped(graph: TaskGraph) -> None:
    """The tap path (the camera's own thread hands frames on) counts gaps as capture does."""
    image = np.zeros((120, 160, 3), np.uint8)
    graph.intake.handed_seq = 0  # no start-up frame: the first tapped frame starts the count
    for seq in (1, 2, 5, 6, 10):
        graph.intake.camera_frame(Frame(image, seq, graph.clock.now_s()))
    assert graph.loop_state.frames_dropped_capture == 2 + 3
    assert graph.intake.handed_seq == 10
