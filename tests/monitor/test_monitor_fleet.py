"""Three ``alice run --sim`` robots in client mode through a Zenoh router the test runs; the
monitor connects to the router only, lists all three, loses the one killed with SIGKILL
within its liveliness timeout, and opens the dashboard of the one chosen."""

from __future__ import annotations

import json
import re
import time
from collections.abc import Iterator
from typing import Any

import pytest
import zenoh

from tests.monitor.conftest import Monitor, SimRobot, free_port, wait_until

pytestmark = [pytest.mark.slow, pytest.mark.timeout(180)]

HEADER_RE = re.compile(r"^fleet: (\d+) alive via \S+(?: — (.*))?$")
MARGIN_S = 5.0  # scheduling on a shared 2-core VM, the monitor's 1 s print period


@pytest.fixture
def router() -> Iterator[tuple[str, Any]]:
    """A Zenoh router on a loopback port: the operator station's, in this process."""
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    config = zenoh.Config()
    config.insert_json5("mode", json.dumps("router"))
    config.insert_json5("listen/endpoints", json.dumps([endpoint]))
    config.insert_json5("scouting/multicast/enabled", "false")
    config.insert_json5("adminspace/enabled", "false")
    session = zenoh.open(config)
    try:
        yield endpoint, config
    finally:
        session.close()


def listed(m: Monitor) -> list[list[str]]:
    """Robot ids of each fleet table the monitor printed so far, in order."""
    out = []
    for line in m.out.snapshot():
        found = HEADER_RE.match(line.rstrip("\n"))
        if found:
            out.append(sorted((found.group(2) or "").split()))
    return out


def test_three_robots_through_a_router(
    router: tuple[str, Any], sim_robots: Any, monitors: Any
) -> None:
    endpoint, config = router
    client = {"mode": "client", "connect": [endpoint]}
    robots: dict[str, SimRobot] = {rid: sim_robots(rid, client) for rid in ("r1", "r2", "r3")}
    for robot in robots.values():
        robot.wait_ready()
    m: Monitor = monitors("--fleet", "--mode", "client", "--connect", endpoint)
    wait_until(lambda: ["r1", "r2", "r3"] in listed(m), 60, "all three robots listed")

    def rows() -> dict[str, str] | None:
        """The rows of the newest table, once every row shows what its robot does."""
        table = m.out.text().rsplit("fleet:", 1)[1].splitlines()[1:]
        found = {rid: next((x for x in table if f"│ {rid} " in x), "") for rid in robots}
        ok = all("rf_actor_critic" in r and re.search(r"\d+\.\d+ s", r) for r in found.values())
        return found if ok else None

    # controller, tracking error, ν̄, health and last message age on each robot's line
    for row in wait_until(rows, 30, "every robot's line filled in").values():
        assert re.search(r"│ (\d+\.\d+ px|LOST)\s+│ \d\.\d{4}\s+│ (ok|DEGRADED)", row), row

    lease_s = json.loads(config.get_json("transport/link/tx/lease")) / 1e3
    robots["r2"].kill()
    killed_s = time.monotonic()
    wait_until(
        lambda: listed(m)[-1] == ["r1", "r3"], lease_s + MARGIN_S, "r2 to leave the fleet list"
    )
    assert time.monotonic() - killed_s <= lease_s + MARGIN_S

    m.send("2")  # the second robot listed is now r3: open its dashboard
    wait_until(lambda: "fleet:" in m.out.text(), 5, "the fleet table")
    time.sleep(2.0)  # let the dashboard gather some state
    assert m.stop() == 0, m.err.text()
    dashboard = m.out.text().rsplit("fleet:", 1)[1]
    assert "robot r3 via" in dashboard and "rf_actor_critic" in dashboard
