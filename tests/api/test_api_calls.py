"""The table of robot calls (``alice.api.calls``), walked call by call against the REAL robot:
the daemon's ``TaskGraph`` built in-process on the simulated devices (a real ``SimCamera``,
a ``VirtualPic`` behind a real pty), its ``Robot`` on this test's event loop (the control
loop), and every call sent from an event loop on another thread (the API's) through each
isolation:

* process: the real channel — a unix socket pair, ``ControlEndpoint`` on the control loop,
  ``RemoteControl`` in a child process (and, for the metrics of each call, on an event loop
  of another thread here), every call and answer JSON + blob on the wire;
* thread: ``LoopCrossingControl``, the value itself crossing to the control loop.

Each answer must be what the robot itself says (read straight from it on the control loop)
and each intent must have reached the robot's stages.
"""

from __future__ import annotations

import asyncio
import json
import socket
import sys
import threading
from collections.abc import AsyncIterator, Awaitable, Callable, Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from alice.api.calls import (
    CALLS,
    ApiControl,
    Call,
    CentreServos,
    EndEpisode,
    GetController,
    GetHealth,
    GetLatestJpeg,
    GetMetrics,
    GetParams,
    GetStatus,
    LockRegion,
    ParkServos,
    SelectController,
    SetParams,
    SetTemplate,
)
from alice.api.crossing import LoopCrossingControl
from alice.api.ipc import ControlEndpoint, RemoteControl
from alice.control import ControlRejectedError, Region
from alice.devices import open_devices
from alice.service.coverage import coverage_pool
from alice.service.daemon import TaskGraph
from alice.service.notify import SystemdNotifier
from alice.service.robot import Robot
from alice.service.settings import AliceSettings
from alice.telemetry.publisher import telemetry_sink

pytestmark = pytest.mark.timeout(120)

TEMPLATE = np.random.default_rng(7).integers(0, 256, (40, 48, 3), dtype=np.uint8)

# one example of every call, in the table's order (the intents depend on it: sarsa first)
EXAMPLES: dict[str, Call[Any]] = {
    "status": GetStatus(),
    "health": GetHealth(),
    "metrics": GetMetrics(),
    "latest_jpeg": GetLatestJpeg(),
    "controller": GetController(),
    "params": GetParams(),
    "select_controller": SelectController(name="sarsa"),
    "set_params": SetParams(patch={"alpha": 0.25, "t_max_steps": 20_000}),
    "set_template": SetTemplate.of(TEMPLATE),
    "lock_region": LockRegion(region=Region(x_px=4000, y_px=10, w_px=40, h_px=30)),
    "end_episode": EndEpisode(),
    "centre_servos": CentreServos(),
    "park_servos": ParkServos(),
}


def check(name: str, answer: Any, robot: Robot) -> None:
    """``answer`` is what the robot says itself, or the intent reached its stages."""
    p = robot.parts
    if name == "status":
        mine = robot.status()
        assert answer.model_dump(exclude={"uptime_s"}) == mine.model_dump(exclude={"uptime_s"})
    elif name == "health":
        assert answer.ok == robot.health().ok
        assert answer.components.keys() == robot.health().components.keys()
    elif name == "metrics":
        assert {m.name for m in robot.metrics()} < {m.name for m in answer}
        assert "alice_api_control_calls_total" in {m.name for m in answer}
    elif name == "latest_jpeg":
        assert answer == robot.latest_jpeg()
    elif name == "controller":
        assert answer == robot.controller() == p.bank.active
    elif name == "params":
        assert answer == robot.params()
    elif name == "select_controller":
        assert answer is None and p.bank.active == "sarsa"
    elif name == "set_params":
        assert answer == robot.params()
        assert (p.bank.params().alpha, p.bank.params().t_max) == (0.25, 20_000)
    elif name == "set_template":  # the 48 × 40 upload, not the 640 × 480 frame's lock-on
        template = p.target._template
        assert (
            answer is None and template is not None and (template.w_px, template.h_px) == (48, 40)
        )
    elif name == "lock_region":  # fitted into the 640-wide frame by the robot itself
        assert answer == Region(x_px=600, y_px=10, w_px=40, h_px=30)
    elif name == "end_episode":
        assert answer is None and p.bank._end_requested
    elif name == "centre_servos":
        assert answer is None and not p.loop.paused
    elif name == "park_servos":
        assert answer is None and p.loop.paused
    else:
        raise AssertionError(f"no check for {name}")


@pytest.fixture
async def robot(tmp_path: Path) -> AsyncIterator[Robot]:
    settings = AliceSettings.model_validate(
        {
            "loop": {"controller": "q_learning"},
            "telemetry": {"enabled": False},
            "api": {"enabled": False},  # the test carries the calls itself
            "store": {"directory": str(tmp_path / "state"), "load_at_start": False},
        }
    )
    pool = coverage_pool(settings.coverage)  # never started: no episodes
    async with (
        open_devices(settings) as devices,
        telemetry_sink(settings.telemetry) as telemetry,
    ):
        graph = TaskGraph(settings, devices, telemetry, pool, SystemdNotifier(None))
        await graph.prepare()  # the first frame: frame size, image size, lock-on
        try:
            yield graph.robot
        finally:
            await pool.aclose()


@pytest.fixture
def api_loop() -> Iterator[asyncio.AbstractEventLoop]:
    """The API's event loop, on a thread of its own."""
    loop = asyncio.new_event_loop()
    thread = threading.Thread(target=loop.run_forever, name="api", daemon=True)
    thread.start()
    yield loop
    loop.call_soon_threadsafe(loop.stop)
    thread.join(10)
    loop.close()


Ask = Callable[[Call[Any]], Awaitable[Any]]


def on(loop: asyncio.AbstractEventLoop, control: ApiControl) -> Ask:
    async def ask(call: Call[Any]) -> Any:
        return await asyncio.wrap_future(asyncio.run_coroutine_threadsafe(control.ask(call), loop))

    return ask


async def walk(ask: Ask, robot: Robot) -> list[str]:
    assert list(EXAMPLES) == list(CALLS), "every call of the table has an example here"
    walked = []
    for name, call in EXAMPLES.items():
        assert type(call) is CALLS[name]
        check(name, await ask(call), robot)
        walked.append(name)
    return walked


async def test_every_call_round_trips_through_the_process_channel(
    robot: Robot, api_loop: asyncio.AbstractEventLoop
) -> None:
    endpoint = ControlEndpoint(robot, max_blob_bytes=640 * 640 * 3)
    ours, theirs = socket.socketpair()
    theirs.setblocking(False)
    hellos: list[int] = []

    async def serve() -> None:
        reader, writer = await asyncio.open_unix_connection(sock=theirs)
        try:
            await endpoint.serve(reader, writer, hellos.append)
        finally:
            writer.close()

    served = asyncio.create_task(serve())
    control = RemoteControl(ours, max_age_s=0.0)
    await asyncio.wrap_future(asyncio.run_coroutine_threadsafe(control.start(99), api_loop))
    assert hellos == [99]
    walked = await walk(on(api_loop, control), robot)
    assert set(endpoint.dispatcher.loop_s) == set(walked)  # each ran as itself on the loop
    await asyncio.wrap_future(asyncio.run_coroutine_threadsafe(control.aclose(), api_loop))
    await asyncio.wait_for(served, 10)
    endpoint.close()


# The child: sends each example, prints its answer as the result type's JSON, waits for "next".
CHILD = """
import asyncio, json, os, socket, sys
from alice.api.ipc import RemoteControl
from tests.api.test_api_calls import EXAMPLES

async def main():
    control = RemoteControl(socket.socket(fileno=int(sys.argv[1])), max_age_s=0.0)
    await control.start(os.getpid())
    for name, call in EXAMPLES.items():
        wire, blob = type(call).result_to_wire(await control.ask(call))
        print(json.dumps({"name": name, "answer": wire, "blob": blob.hex()}), flush=True)
        await asyncio.to_thread(sys.stdin.readline)
    await control.aclose()

asyncio.run(main())
"""


async def test_every_call_round_trips_through_the_channel_to_a_child_process(
    robot: Robot,
) -> None:
    endpoint = ControlEndpoint(robot, max_blob_bytes=640 * 640 * 3)
    ours, theirs = socket.socketpair()
    theirs.setblocking(False)
    hellos: list[int] = []

    async def serve() -> None:
        reader, writer = await asyncio.open_unix_connection(sock=theirs)
        try:
            await endpoint.serve(reader, writer, hellos.append)
        finally:
            writer.close()

    served = asyncio.create_task(serve())
    child = await asyncio.create_subprocess_exec(
        sys.executable,
        "-c",
        CHILD,
        str(ours.fileno()),
        pass_fds=[ours.fileno()],
        stdin=asyncio.subprocess.PIPE,
        stdout=asyncio.subprocess.PIPE,
        cwd=Path(__file__).resolve().parents[2],
    )
    ours.close()
    assert child.stdin is not None and child.stdout is not None
    walked = []
    for name, call in EXAMPLES.items():
        line = await asyncio.wait_for(child.stdout.readline(), 60)
        assert line, f"the child ended before {name}"
        got = json.loads(line)
        assert got["name"] == name
        check(name, type(call).result_from_wire(got["answer"], bytes.fromhex(got["blob"])), robot)
        walked.append(name)
        child.stdin.write(b"next\n")
    assert await asyncio.wait_for(child.wait(), 60) == 0
    assert hellos == [child.pid] and walked == list(CALLS)
    await asyncio.wait_for(served, 10)  # the child closed its end
    endpoint.close()


async def test_every_call_round_trips_through_the_thread_crossing(
    robot: Robot, api_loop: asyncio.AbstractEventLoop
) -> None:
    control = LoopCrossingControl(robot, asyncio.get_running_loop(), max_age_s=0.0)
    walked = await walk(on(api_loop, control), robot)
    assert set(control.dispatcher.loop_s) == set(walked)
    control.dispatcher.close()


async def test_the_robot_merges_a_patch_and_validates_it_once_naming_what_is_wrong(
    robot: Robot,
) -> None:
    before = robot.params()
    for patch, reason in [
        ({"nope": 1}, "nope: Extra inputs are not permitted"),
        ({"alpha": 2.0}, "alpha: 2.0 is outside the allowed range [0.0, 1.0]"),
        ({"t_min_steps": 20_000}, "t_min_steps (20000) must not exceed t_max_steps (10000)"),
    ]:
        with pytest.raises(ControlRejectedError) as refused:
            robot.set_params(patch)
        assert reason in str(refused.value)
        assert robot.params() == before  # nothing of a refused patch is taken
    both = robot.set_params({"t_min_steps": 20_000, "t_max_steps": 30_000})
    assert (both.t_min_steps, both.t_max_steps) == (20_000, 30_000)
    assert both.model_dump() == before.model_dump() | {"t_min_steps": 20_000, "t_max_steps": 30_000}
