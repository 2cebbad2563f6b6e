"""The health record on the real simulated devices: every documented component, counts as
integers, and the camera's fps measured between records."""

from __future__ import annotations

import json
from collections.abc import AsyncIterator
from pathlib import Path

import pytest

from alice.devices import open_devices
from alice.service.coverage_process import CoverageProcess
from alice.service.daemon import TaskGraph
from alice.service.health_report import HealthReport
from alice.service.notify import SystemdNotifier
from alice.service.settings import load_settings
from alice.telemetry.publisher import NullTelemetry
from alice.telemetry.schema import HEALTH_COMPONENTS

pytestmark = pytest.mark.timeout(60)

COUNTS = {
    "camera": ("frames", "reopens"),
    "control": ("steps", "episodes"),
    "servo": ("cycles", "missed_windows", "frames_sent", "lateness_max_cycle"),
    "link": ("sessions", "tx_frames", "rx_bytes", "rx_crc_errors"),
    "runtime": ("gc0_collections", "gc2_collections"),
}


@pytest.fixture
async def graph(tmp_path: Path) -> AsyncIterator[TaskGraph]:
    env = {
        "ALICE_STORE__DIRECTORY": str(tmp_path),
        "ALICE_API__ENABLED": "false",
        "ALICE_TELEMETRY__ENABLED": "false",
    }
    settings = load_settings(environ=env)
    async with open_devices(settings) as devices:
        g = TaskGraph(settings, devices, NullTelemetry(), CoverageProcess(), SystemdNotifier(None))
        await g.prepare()
        yield g


async def test_every_component_with_integer_counts_and_a_camera_fps(graph: TaskGraph) -> None:
    report = HealthReport(graph.robot)
    camera = graph.devices.camera
    seq = camera.read().seq
    for _ in range(6):  # frames arrive while the record's period runs
        seq = (await camera.wait_frame(after_seq=seq, timeout_ms=2000)).seq
    record = report.record()
    assert set(record.components) == set(HEALTH_COMPONENTS)
    wire = json.loads(record.to_json_bytes())["components"]
    for component, names in COUNTS.items():
        for name in names:
            assert type(wire[component]["counters"][name]) is int, (component, name)
    counters = wire["camera"]["counters"]
    assert counters["frames"] >= 6 and counters["reopens"] == 0
    assert isinstance(counters["fps"], float) and counters["fps"] > 0
    assert type(wire["servo"]["counters"]["lateness_p99_ms"]) is float
    assert "last_error" not in wire["link"]["counters"]  # text is not a counter
    # the next record measures only the frames since this one
    assert report.record().components["camera"].counters["fps"] >= 0
