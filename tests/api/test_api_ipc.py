"""``RemoteControl`` ↔ ``ControlEndpoint``: the API process's calls over a real socket pair,
answered on an event loop of their own (the control loop's stand-in), in one process."""

from __future__ import annotations

import asyncio
import concurrent.futures
import contextlib
import json
import socket
import struct
import threading
import time
from collections.abc import Iterator
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt
import pytest

from alice.api.ipc import BadRequestError, ControlEndpoint, RemoteControl, encode_request
from alice.control import ControlRejectedError, Params, Region
from tests.api.test_api import FakeRobot


class RecordingRobot(FakeRobot):
    """Notes which thread prepared and which installed a template."""

    def reset(self) -> None:
        super().reset()
        self.threads: dict[str, str] = {}

    def park_servos(self) -> None:
        self.threads["park"] = threading.current_thread().name
        super().park_servos()

    def prepare_template(self, image: npt.NDArray[np.uint8]) -> npt.NDArray[np.uint8]:
        self.threads["prepare"] = threading.current_thread().name
        return image

    def install_template(self, prepared: npt.NDArray[np.uint8]) -> None:
        self.threads["install"] = threading.current_thread().name
        self.templates.append(prepared)


@dataclass
class Pair:
    robot: RecordingRobot
    endpoint: ControlEndpoint
    loop: asyncio.AbstractEventLoop
    ours: socket.socket  # the child's end
    served: concurrent.futures.Future[None]


@pytest.fixture
def pair() -> Iterator[Pair]:
    robot = RecordingRobot()
    endpoint = ControlEndpoint(robot, max_blob_bytes=640 * 640 * 3)
    loop = asyncio.new_event_loop()
    thread = threading.Thread(target=loop.run_forever, name="control-loop", daemon=True)
    thread.start()
    ours, theirs = socket.socketpair()
    theirs.setblocking(False)

    async def serve() -> None:
        reader, writer = await asyncio.open_unix_connection(sock=theirs)
        try:
            await endpoint.serve(reader, writer, lambda _pid: None)
        finally:
            writer.close()

    served = asyncio.run_coroutine_threadsafe(serve(), loop)
    yield Pair(robot, endpoint, loop, ours, served)
    ours.close()
    with contextlib.suppress(Exception):  # ended by the EOF, or by what the test did
        served.result(timeout=10)
    loop.call_soon_threadsafe(loop.stop)
    thread.join(10)
    endpoint.close()
    loop.close()


def test_intents_run_on_the_control_loop_and_reads_come_back_typed(pair: Pair) -> None:
    control = RemoteControl(pair.ours, max_age_s=0.0)
    control.park_servos()
    assert pair.robot.intents == ["park"] and pair.robot.threads["park"] == "control-loop"
    assert control.status().steps_total == 1017
    assert control.controller() == "classical"
    control.select_controller("sarsa")
    assert pair.robot.active == "sarsa"
    new = control.set_params(Params(alpha=0.5), frozenset({"alpha"}))
    assert new.alpha == 0.5 and pair.robot.current.alpha == 0.5
    assert control.lock_region(Region(x_px=1, y_px=2, w_px=8, h_px=9)).h_px == 9
    names = {m.name for m in control.metrics()}
    assert {"alice_steps_total", "alice_api_control_loop_seconds_total"} <= names
    assert pair.endpoint.loop_s.keys() >= {"park_servos", "status", "set_params"}


def test_a_refusal_is_the_same_error_with_the_robots_reason(pair: Pair) -> None:
    pair.robot.refuse_lock = True
    with pytest.raises(ControlRejectedError, match="no camera frame yet"):
        RemoteControl(pair.ours, max_age_s=0.0).lock_region(None)


def test_a_template_is_prepared_off_the_loop_and_installed_on_it(pair: Pair) -> None:
    image = np.random.default_rng(1).integers(0, 256, (30, 40, 3), dtype=np.uint8)
    RemoteControl(pair.ours, max_age_s=0.0).set_template(image)
    assert pair.robot.threads["prepare"].startswith("api-template")
    assert pair.robot.threads["install"] == "control-loop"
    assert np.array_equal(pair.robot.templates[-1], image)


def test_an_installed_template_hands_its_freed_heap_back(pair: Pair) -> None:
    image = np.random.default_rng(2).integers(0, 256, (30, 40, 3), dtype=np.uint8)
    control = RemoteControl(pair.ours, max_age_s=0.0)
    memory = pair.endpoint.memory
    memory.every_s = 0.2
    control.set_template(image)
    control.set_template(image)  # the second's trim waits `every_s` after the first's
    deadline = time.monotonic() + 10
    while memory.trims < 2 and time.monotonic() < deadline:
        time.sleep(0.01)
    assert memory.trims == 2
    control.park_servos()  # not a template: no trim of its own
    time.sleep(memory.every_s + 0.3)
    assert memory.trims == 2


def test_a_stalled_loop_is_a_refusal_and_the_intent_never_runs_late(pair: Pair) -> None:
    control = RemoteControl(pair.ours, max_age_s=0.0, timeout_s=0.1)
    pair.loop.call_soon_threadsafe(time.sleep, 0.5)  # the control loop is stuck for 0.5 s
    with pytest.raises(ControlRejectedError, match=r"within 0\.1 s"):
        control.park_servos()
    time.sleep(0.7)
    control.centre_servos()  # the stale answer to the park is skipped, this one's is read
    assert pair.robot.intents == ["centre"]
    assert pair.endpoint.late == 1


def test_reads_are_kept_for_their_age_and_dropped_by_any_write(pair: Pair) -> None:
    control = RemoteControl(pair.ours, max_age_s=60.0)
    assert control.controller() == "classical"
    pair.robot.active = "q_learning"
    assert control.controller() == "classical"
    control.select_controller("sarsa")
    assert control.controller() == "sarsa"
    before = pair.endpoint.calls
    for _ in range(50):
        control.params()
    assert pair.endpoint.calls == before + 1


def test_the_daemon_refuses_what_is_not_a_robot_call(pair: Pair) -> None:
    frame = encode_request(1, "__class__", {}, time.monotonic() + 10)
    pair.ours.sendall(frame)
    with pytest.raises(BadRequestError, match="unknown call"):
        pair.served.result(timeout=10)


def test_the_daemon_refuses_a_frame_over_its_limits(pair: Pair) -> None:
    pair.ours.sendall(struct.pack(">II", 10, 640 * 640 * 3 + 1))
    with pytest.raises(BadRequestError, match="too large"):
        pair.served.result(timeout=10)


def test_the_daemon_checks_every_argument(pair: Pair) -> None:
    head = json.dumps(
        {"id": 1, "call": "select_controller", "args": {"name": "rm -rf"}, "deadline": 1e12}
    ).encode()
    pair.ours.sendall(struct.pack(">II", len(head), 0) + head)
    with pytest.raises(BadRequestError, match="unknown controller"):
        pair.served.result(timeout=10)
    assert pair.robot.intents == []


def test_a_closed_channel_is_a_refusal_and_is_reported(pair: Pair) -> None:
    closed: list[bool] = []
    control = RemoteControl(pair.ours, max_age_s=0.0, on_closed=lambda: closed.append(True))
    pair.served.cancel()  # the daemon's side ends and closes its end
    time.sleep(0.5)
    with pytest.raises(ControlRejectedError, match="not reachable"):
        control.park_servos()
    assert closed == [True]
    with pytest.raises(ControlRejectedError, match="not reachable"):
        control.status()  # and stays so, without trying again
