"""A control step that raises at the frame rate writes one traceback and then a count, not
one traceback per frame (issue 21, "the journal loses the levels").

First on the real daemon path: the task graph runs on the simulated devices (SimCamera, the
locate thread, a VirtualPic behind a real pty) with the learner made to raise on every
step; the journal gets the first failure with its traceback and, at shutdown, one line with
how many more there were. Then the window rule of ``RepeatedFaults`` on a manual clock.
"""

from __future__ import annotations

import asyncio
import logging
import re
from collections.abc import Iterator
from pathlib import Path

import pytest

from alice.clock import ManualClock
from alice.devices import open_devices
from alice.service.coverage_process import CoverageProcess
from alice.service.daemon import TaskGraph
from alice.service.fault_log import RepeatedFaults
from alice.service.notify import SystemdNotifier
from alice.service.settings import load_settings
from alice.telemetry.publisher import NullTelemetry

pytestmark = pytest.mark.timeout(90)

WHAT = "control step failed"


def tracebacks(records: list[logging.LogRecord]) -> list[logging.LogRecord]:
    return [r for r in records if r.getMessage() == WHAT and r.exc_info is not None]


def summaries(records: list[logging.LogRecord]) -> list[str]:
    return [r.getMessage() for r in records if r.getMessage().startswith(WHAT + " ")]


@pytest.fixture
def journal(caplog: pytest.LogCaptureFixture) -> Iterator[pytest.LogCaptureFixture]:
    caplog.set_level(logging.INFO, logger="alice")
    yield caplog


async def test_a_step_raising_on_every_frame_logs_one_traceback_and_a_count(
    tmp_path: Path, journal: pytest.LogCaptureFixture
) -> None:
    env = {
        "ALICE_STORE__DIRECTORY": str(tmp_path),
        "ALICE_API__ENABLED": "false",
        "ALICE_TELEMETRY__ENABLED": "false",
        "ALICE_LOOP__CONTROLLER": "q_learning",
    }
    settings = load_settings(environ=env)
    stop = asyncio.Event()
    calls = 0

    def broken_step(
        offset_px: tuple[float, float],
        pose_px: tuple[float, float] | None = None,
        t_s: float | None = None,
    ) -> object:
        nonlocal calls
        calls += 1
        raise ZeroDivisionError(f"injected fault {calls}")

    async with open_devices(settings) as devices:
        graph = TaskGraph(
            settings,
            devices,
            NullTelemetry(),
            CoverageProcess(),
            SystemdNotifier(None),
            stop=stop,
        )
        await graph.prepare()
        graph.bank.step = broken_step  # type: ignore[method-assign,assignment]
        run = asyncio.create_task(graph.run())
        async with asyncio.timeout(30):
            while calls < 20:  # frames at 30 Hz, each one's step raising
                assert not run.done(), "the task graph ended by itself"
                await asyncio.sleep(0.05)
        stop.set()
        await asyncio.wait_for(run, 30)

    assert graph.report is not None and graph.report.park_error is None  # the stages went on
    records = journal.records
    assert len(tracebacks(records)) == 1, [r.getMessage() for r in records]
    first = tracebacks(records)[0]
    assert first.levelno == logging.ERROR and isinstance(first.exc_info, tuple)
    assert str(first.exc_info[1]) == "injected fault 1"
    # The rest, counted: one line at shutdown (the whole run was inside one 10 s window).
    (told,) = summaries(records)
    expected = rf"{WHAT} {calls - 1} more times in the last \d+ s; the last: "
    assert re.fullmatch(expected + f"ZeroDivisionError: injected fault {calls}", told), told
    assert graph.loop_state.frames_located >= calls  # every failing frame was still located


def test_one_traceback_per_burst_and_one_count_per_window(
    journal: pytest.LogCaptureFixture,
) -> None:
    clock = ManualClock(100.0)
    faults = RepeatedFaults(logging.getLogger("alice.test"), WHAT, clock, every_s=10.0)

    def fail(n: int, dt_s: float) -> None:
        for _ in range(n):
            clock.advance(dt_s)
            try:
                raise ValueError("bad offset")
            except ValueError as exc:
                faults.failed(exc)

    fail(10, 0.5)  # t = 100.5 … 105: the first with its traceback, 9 counted
    assert len(tracebacks(journal.records)) == 1
    assert summaries(journal.records) == [] and faults.untold == 9
    fail(11, 0.5)  # t = 105.5 … 110.5: 10 s after the traceback, one count line
    assert summaries(journal.records) == [
        f"{WHAT} 20 more times in the last 10 s; the last: ValueError: bad offset"
    ]
    fail(5, 0.5)  # t = 111 … 113: counted, no line (the last one was 2.5 s ago)
    faults.flush()
    assert len(summaries(journal.records)) == 1 and faults.untold == 5
    clock.advance(10.0)
    faults.flush()  # the burst has ended: its count is still written, once
    faults.flush()
    told = summaries(journal.records)
    assert len(told) == 2 and told[1].startswith(f"{WHAT} 5 more times in the last 1")
    assert faults.untold == 0
    clock.advance(10.0)
    fail(1, 0.0)  # after a quiet window: a new burst, with its traceback
    assert len(tracebacks(journal.records)) == 2
    assert len(summaries(journal.records)) == 2
