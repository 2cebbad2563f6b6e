"""A slow robot call delays no other request, against the real robot and the real API process.

The daemon's ``TaskGraph`` is built in-process on the simulated devices, and its real
``Robot`` is served by ``ApiProcess``: the real ``python -m alice.api.child`` (uvicorn, the
gate, FastAPI) on a listening socket bound here, the real socket-pair channel, the
``ControlEndpoint`` on this test's event loop (the control loop). The test hook: the
robot's ``prepare_template`` — the half of a template upload that runs on a worker thread of
the daemon — is made to take a second. While one client's upload waits on it, another
client's ``GET /health`` and ``GET /status`` must be answered (both before the upload is):
neither the child's event loop nor the channel waits on the slow call.

No duration is asserted; the order of the answers is.
"""

from __future__ import annotations

import asyncio
import threading
import time
from collections.abc import AsyncIterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import cv2
import httpx
import numpy as np
import numpy.typing as npt
import pytest
from pydantic import SecretStr

from alice.api.access import resolve_token
from alice.api.listen import bind_api_socket
from alice.api.models import ApiSettings
from alice.api.process import ApiProcess
from alice.devices import open_devices
from alice.service.coverage import coverage_pool
from alice.service.daemon import TaskGraph
from alice.service.notify import SystemdNotifier
from alice.service.robot import Robot
from alice.service.settings import AliceSettings
from alice.telemetry.publisher import telemetry_sink
from tests.api_answers import api_answers

pytestmark = [pytest.mark.slow, pytest.mark.timeout(180)]

TOKEN = "slow-call-token-0123456789"
AUTH = {"Authorization": f"Bearer {TOKEN}"}
SLOW_S = 1.0  # the robot call's duration (the API waits up to 2 s for any call)


@dataclass
class Served:
    url: str
    robot: Robot
    preparing: threading.Event  # set when the slow half has begun


@pytest.fixture
async def served(tmp_path: Path) -> AsyncIterator[Served]:
    settings = AliceSettings.model_validate(
        {
            "telemetry": {"enabled": False},
            "api": {"enabled": False},  # served below, by the test
            "store": {"directory": str(tmp_path / "state"), "load_at_start": False},
        }
    )
    api = ApiSettings(
        port=0, token=SecretStr(TOKEN), template_upload_interval_s=0.0, process_nice=0
    )
    pool = coverage_pool(settings.coverage)
    async with (
        open_devices(settings) as devices,
        telemetry_sink(settings.telemetry) as telemetry,
    ):
        graph = TaskGraph(settings, devices, telemetry, pool, SystemdNotifier(None))
        await graph.prepare()
        robot = graph.robot
        preparing = threading.Event()
        prepare = robot.prepare_template

        def slow_prepare(image: npt.NDArray[np.uint8]) -> Any:  # the test hook
            preparing.set()
            time.sleep(SLOW_S)
            return prepare(image)

        robot.prepare_template = slow_prepare  # type: ignore[method-assign]
        listen = bind_api_socket(api)
        process = ApiProcess(robot, api, resolve_token(api), listen)
        robot.extra_components["api"] = process.component
        process.launch()
        supervisor = asyncio.create_task(process.run())
        # launch() does not wait for the child to serve: one request waits for it
        await asyncio.to_thread(api_answers, listen.getsockname()[1])
        try:
            yield Served(f"http://127.0.0.1:{listen.getsockname()[1]}", robot, preparing)
        finally:
            await process.stop(5.0)
            await asyncio.wait_for(supervisor, 10)
            listen.close()
            await pool.aclose()


def png() -> bytes:
    noise = np.random.default_rng(3).integers(0, 256, (40, 48, 3), dtype=np.uint8)
    return bytes(cv2.imencode(".png", noise)[1].tobytes())


async def test_health_and_another_clients_status_are_answered_during_a_slow_call(
    served: Served,
) -> None:
    answered: list[str] = []
    async with (
        httpx.AsyncClient(base_url=served.url, timeout=30) as uploader,
        httpx.AsyncClient(base_url=served.url, timeout=30) as watcher,
    ):
        assert (await watcher.get("/status")).status_code == 200  # the child serves

        async def upload() -> httpx.Response:
            files = {"file": ("t.png", png(), "image/png")}
            response = await uploader.post("/template", files=files, headers=AUTH)
            answered.append("template")
            return response

        slow = asyncio.create_task(upload())
        # the upload has reached the robot's slow half (on the daemon's worker thread)
        assert await asyncio.to_thread(served.preparing.wait, 60)
        health = await watcher.get("/health")
        answered.append("health")
        status = await watcher.get("/status")
        answered.append("status")
        template = await slow
    assert health.status_code in (200, 503) and "api" in health.json()["components"]
    assert status.status_code == 200 and status.json()["template_set"]
    assert template.status_code == 202, template.text
    assert answered == ["health", "status", "template"]
