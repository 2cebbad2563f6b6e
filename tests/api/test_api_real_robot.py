"""The parameter path against the REAL robot: the daemon's ``TaskGraph`` built in-process on
the simulated devices (a real ``SimCamera`` and a ``VirtualPic`` behind a real pty), its
``Robot`` behind the real FastAPI app served by real uvicorn on loopback, in the same loop.

What ``FakeRobot`` cannot show: GET /params reports what the learner really uses (beta 2.0 and
a fractional dead-band 2.5 from the settings, not a capped or rounded view), a PATCH changes
only the fields it names, parameters are kept per controller, and every GET body can be sent
back as it is.
"""

from __future__ import annotations

import asyncio
from collections.abc import AsyncIterator
from dataclasses import dataclass
from pathlib import Path

import httpx
import pytest
from pydantic import SecretStr

from alice.api.app import build_server, create_app
from alice.api.models import ApiSettings
from alice.devices import open_devices
from alice.service.coverage import coverage_pool
from alice.service.daemon import TaskGraph
from alice.service.notify import SystemdNotifier
from alice.service.settings import AliceSettings
from alice.telemetry.publisher import telemetry_sink

pytestmark = pytest.mark.timeout(120)

TOKEN = "real-robot-token-0123456789"
AUTH = {"Authorization": f"Bearer {TOKEN}"}


@dataclass
class RealRobot:
    graph: TaskGraph
    http: httpx.AsyncClient


@pytest.fixture
async def real(tmp_path: Path) -> AsyncIterator[RealRobot]:
    settings = AliceSettings.model_validate(
        {
            "loop": {"controller": "q_learning"},
            "learning": {"beta": 2.0, "deadband_px": 2.5},
            "telemetry": {"enabled": False},
            "api": {"enabled": False},  # the test serves the robot's API itself, below
            "store": {"directory": str(tmp_path / "state"), "load_at_start": False},
        }
    )
    api = ApiSettings(
        port=0, token=SecretStr(TOKEN), snapshot_max_age_s=0.0, template_upload_interval_s=0.0
    )
    pool = coverage_pool(settings.coverage)  # never started: no episodes
    async with (
        open_devices(settings) as devices,
        telemetry_sink(settings.telemetry) as telemetry,
    ):
        graph = TaskGraph(settings, devices, telemetry, pool, SystemdNotifier(None))
        await graph.prepare()  # the first frame: frame size, image size, lock-on
        server = build_server(create_app(graph.robot, api), api)
        task = asyncio.create_task(server.serve())
        try:
            async with asyncio.timeout(20):
                while not server.started:
                    assert not task.done(), "the API did not start"
                    await asyncio.sleep(0.01)
            url = f"http://127.0.0.1:{server.bound_port}"
            async with httpx.AsyncClient(base_url=url, timeout=10.0) as http:
                yield RealRobot(graph, http)
        finally:
            server.should_exit = True
            await asyncio.wait_for(task, 30)
            await pool.aclose()


async def test_params_report_what_is_in_use_and_a_patch_changes_only_its_fields(
    real: RealRobot,
) -> None:
    http, bank = real.http, real.graph.bank
    start = (await http.get("/params")).json()
    assert start["beta"] == 2.0 and start["delta_px"] == 2.5, start

    patched = await http.patch("/params", json={"alpha": 0.2}, headers=AUTH)
    assert patched.status_code == 200, patched.text
    after = (await http.get("/params")).json()
    assert after == patched.json() == start | {"alpha": 0.2}
    assert after["beta"] == 2.0 and after["delta_px"] == 2.5
    used = bank.params()  # what the learner really runs with
    assert (used.alpha, used.beta, used.deadband_px) == (0.2, 2.0, 2.5)

    # The ends of the settings' ranges are the API's: stored and reported as given.
    wide = await http.patch("/params", json={"beta": 10.0, "delta_px": 1000.0}, headers=AUTH)
    assert wide.status_code == 200 and (wide.json()["beta"], wide.json()["delta_px"]) == (10, 1000)
    assert (bank.params().beta, bank.params().deadband_px) == (10.0, 1000.0)
    beyond = await http.patch("/params", json={"beta": 10.5}, headers=AUTH)
    assert beyond.status_code == 422
    assert "beta: 10.5 is outside the allowed range [0.0, 10.0]" in beyond.json()["message"]
    assert bank.params().beta == 10.0


async def test_every_get_body_is_a_valid_put_or_patch_body(real: RealRobot) -> None:
    http = real.http
    params = (await http.get("/params")).json()
    echoed = await http.patch("/params", json=params, headers=AUTH)
    assert echoed.status_code == 200, echoed.text
    assert echoed.json() == params  # sent back unchanged: nothing changes

    controller = (await http.get("/controller")).json()
    assert controller["active"] == "q_learning"
    same = await http.put("/controller", json=controller, headers=AUTH)
    assert same.status_code == 200 and same.json() == controller, same.text
    switched = await http.put("/controller", json=controller | {"active": "sarsa"}, headers=AUTH)
    assert switched.status_code == 200 and switched.json()["active"] == "sarsa"
    assert real.graph.bank.active == "sarsa"


async def test_parameters_are_kept_per_controller(real: RealRobot) -> None:
    http = real.http
    answer = await http.patch("/params", json={"epsilon": 0.33, "locator": "grey"}, headers=AUTH)
    assert answer.status_code == 200
    await http.put("/controller", json={"name": "sarsa"}, headers=AUTH)
    other = (await http.get("/params")).json()
    # a controller selected for the first time starts from the [learning] settings; the
    # vision parameters (decimation, locator) are the robot's, shared by all controllers
    assert other["epsilon"] == 0.1 and other["beta"] == 2.0 and other["locator"] == "grey"
    await http.patch("/params", json={"epsilon": 0.05}, headers=AUTH)
    await http.put("/controller", json={"name": "q_learning"}, headers=AUTH)
    assert (await http.get("/params")).json()["epsilon"] == 0.33
    await http.put("/controller", json={"name": "sarsa"}, headers=AUTH)
    assert (await http.get("/params")).json()["epsilon"] == 0.05


async def test_what_the_robot_cannot_take_is_409_and_changes_nothing(real: RealRobot) -> None:
    http, bank = real.http, real.graph.bank
    before = (await http.get("/params")).json()
    # in range one by one, but T_min above the T_max it leaves alone
    crossed = await http.patch("/params", json={"t_min_steps": 20000}, headers=AUTH)
    assert crossed.status_code == 409, crossed.text
    assert "t_min_steps (20000) must not exceed t_max_steps (10000)" in crossed.json()["detail"]
    # a 4×4 template (the smallest region the schema allows) cannot be decimated by 8
    small = await http.post(
        "/template/lock", json={"x_px": 0, "y_px": 0, "w_px": 4, "h_px": 4}, headers=AUTH
    )
    assert small.status_code == 202, small.text
    coarse = await http.patch("/params", json={"decimation": 8}, headers=AUTH)
    assert coarse.status_code == 409, coarse.text
    assert "smaller than one 8×8 block" in coarse.json()["detail"]
    assert (await http.get("/params")).json() == before
    assert real.graph.target.decimation == 4 and bank.params().t_min == 5000


async def test_a_lock_region_past_the_frame_is_moved_inside_it(real: RealRobot) -> None:
    region = {"x_px": 0, "y_px": 0, "w_px": 4, "h_px": 4095}  # issue 12's example
    answer = await real.http.post("/template/lock", json=region, headers=AUTH)
    assert answer.status_code == 202, answer.text
    assert answer.json() == {"x_px": 0, "y_px": 0, "w_px": 4, "h_px": 480}
    corner = {"x_px": 4000, "y_px": 4000, "w_px": 40, "h_px": 30}
    moved = await real.http.post("/template/lock", json=corner, headers=AUTH)
    assert moved.json() == {"x_px": 600, "y_px": 450, "w_px": 40, "h_px": 30}
    assert real.graph.target.has_template
