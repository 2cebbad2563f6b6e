"""The default coverage worker (``CoverageProcess``): real child processes, real pipes.

Each behaviour is checked against a named mutant (in the comment above its test) that was
tried and made the test fail. Fake workers are small Python programs on the same pipes.
Every test runs on asyncio's own event loop and on uvloop (``conftest.py``).
"""

from __future__ import annotations

import asyncio
import os
import signal
import sys
import textwrap
from pathlib import Path

import numpy as np
import pytest

from alice.learning.rough_sets import CoverageRequest, Probe
from alice.service.coverage import (
    CoverageSettings,
    CoverageTimeoutError,
    CoverageUpdater,
    CoverageWorkerError,
    UpdateStatus,
)
from alice.service.coverage_process import (
    CoverageComputationError,
    CoverageProcess,
    CoverageProtocolError,
    worker_command,
)
from tests.service.test_coverage import SMALL, Outcomes, big_request, gone

pytestmark = pytest.mark.timeout(90)


def fake_worker(tmp_path: Path, body: str) -> list[str]:
    """The command of a Python program ``body`` standing in for the worker."""
    script = tmp_path / "fake_worker.py"
    script.write_text(textwrap.dedent(body), encoding="utf-8")
    return [sys.executable, str(script)]


# Answers the warm-up like the worker, then answers every later request with ``GARBAGE``.
GARBLES_AFTER_WARM_UP = """
import sys
from alice.learning.rough_sets import compute_nu_bar
from alice.service import coverage_wire as wire

GARBAGE = {garbage!r}
def read(n):
    data = sys.stdin.buffer.read(n)
    if len(data) < n:
        sys.exit(0)
    return data

answered = 0
while True:
    _, length = wire.parse_header(read(wire.HEADER.size), frozenset({{wire.REQUEST}}))
    request = wire.decode_request(read(length))
    reply = wire.encode_result(compute_nu_bar(request)) if answered == 0 else GARBAGE
    sys.stdout.buffer.write(reply)
    sys.stdout.buffer.flush()
    answered += 1
"""

# A header whose kind is not a reply's but whose length is small: a decoder that trusted it
# would wait for 100 bytes that never come.
WRONG_KIND = b"HTTP" + (100).to_bytes(8, "big") + b"/1.1 200 OK"


def comm(pid: int) -> str:
    return Path(f"/proc/{pid}/comm").read_text(encoding="ascii").strip()


async def test_the_worker_is_named_and_ignores_sigint() -> None:
    # mutant: no signal.signal(SIGINT, SIG_IGN) in coverage_worker -> the worker dies of
    # KeyboardInterrupt -> the next compute finds it dead (CoverageWorkerError) -> fails
    # mutant: no name_process(WORKER_NAME) -> comm "python" -> fails
    p = CoverageProcess()
    try:
        await p.start()
        pid = p.worker_pid
        assert pid is not None
        assert comm(pid) == "alice-coverage"
        os.kill(pid, signal.SIGINT)  # what a terminal's Ctrl-C sends the process group
        await asyncio.sleep(0.3)
        result = await p.compute(CoverageRequest(SMALL), timeout_s=30)
        assert result.nu_bar == pytest.approx(1 / 3)
        assert (p.worker_pid, p.restarts) == (pid, 0)
    finally:
        await p.aclose()
    assert await gone(pid)


async def test_the_worker_imports_nothing_but_nu_bar() -> None:
    # mutant: coverage_worker imports alice.service.coverage (pydantic) -> fails
    probe = (
        "import sys; sys.argv = ['w']; sys.stdin = open('/dev/null');"
        " import alice.service.coverage_worker as w;"
        " w.serve(sys.stdin.buffer, sys.stdout.buffer);"
        " print(sorted(m for m in sys.modules if m.startswith(('alice', 'pydantic', 'cv2',"
        " 'zenoh', 'multiprocessing', 'concurrent'))))"
    )
    proc = await asyncio.create_subprocess_exec(
        sys.executable, "-c", probe, stdout=asyncio.subprocess.PIPE
    )
    out, _ = await proc.communicate()
    modules = eval(out.decode())  # a printed list of str
    assert [m for m in modules if not m.startswith("alice")] == []
    assert set(modules) <= {
        "alice",
        "alice.errors",
        "alice.learning",
        "alice.learning.ethogram",
        "alice.learning.rough_sets",
        "alice.service",
        "alice.service.coverage_wire",
        "alice.service.coverage_worker",
    }, modules


async def test_a_garbled_reply_is_a_clear_error_and_the_worker_is_replaced(
    tmp_path: Path,
) -> None:
    # mutant: parse_header accepts any kind -> it waits for WRONG_KIND's 100 bytes -> hangs
    # until timeout_s -> CoverageTimeoutError, not CoverageProtocolError -> fails
    garbles = GARBLES_AFTER_WARM_UP.format(garbage=WRONG_KIND)
    p = CoverageProcess(command=fake_worker(tmp_path, garbles))
    try:
        await p.start()
        first = p.worker_pid
        assert first is not None
        async with asyncio.timeout(20):
            with pytest.raises(CoverageProtocolError, match=r"not the protocol.*HTTP"):
                await p.compute(CoverageRequest(SMALL), timeout_s=15)
        assert p.restarts == 1 and p.worker_pid not in (None, first)
        assert await gone(first)
    finally:
        await p.aclose()


async def test_a_garbled_warm_up_fails_the_start_at_once(tmp_path: Path) -> None:
    # mutant: _launch lets WireError escape unnamed -> not a CoverageWorkerError -> fails
    command = fake_worker(
        tmp_path,
        """
        import sys, time
        sys.stdin.buffer.read(1)
        sys.stdout.buffer.write(b"hello, world! " * 4)
        sys.stdout.buffer.flush()
        time.sleep(60)
        """,
    )
    p = CoverageProcess(command=command)
    try:
        async with asyncio.timeout(20):
            with pytest.raises(CoverageProtocolError, match="warm-up with bytes"):
                await p.start()
        assert p.worker_pid is None
    finally:
        await p.aclose()


async def test_a_worker_that_never_answers_its_warm_up_is_killed(tmp_path: Path) -> None:
    # mutant: _launch awaits the warm-up without start_timeout_s -> start() hangs -> fails
    command = fake_worker(tmp_path, "import time\ntime.sleep(60)\n")
    p = CoverageProcess(command=command, start_timeout_s=0.5)
    try:
        async with asyncio.timeout(20):
            with pytest.raises(CoverageWorkerError, match=r"did not answer .* within 0\.5 s"):
                await p.start()
    finally:
        await p.aclose()


async def test_a_worker_that_dies_while_starting_is_a_worker_error(tmp_path: Path) -> None:
    # mutant: _launch lets the end of stdout escape as IncompleteReadError -> fails
    p = CoverageProcess(command=fake_worker(tmp_path, "import sys\nsys.exit(3)\n"))
    try:
        # 3, its own status; 255 is what Python 3.11's asyncio reports for a child whose status
        # its watcher lost (seen once in a fresh-clone CI run)
        died = r"died while starting \(exit status (3|255);"
        with pytest.raises(CoverageWorkerError, match=died):
            await p.start()
        # the updater treats it as a death: retried, then skipped with the reason
        outcomes = Outcomes()
        updater = CoverageUpdater(p, outcomes, CoverageSettings(retries=1))
        updater.submit("sarsa", 1, CoverageRequest(SMALL))
        (skipped,) = await outcomes.wait_for(1)
        assert (skipped.status, skipped.attempts) == (UpdateStatus.SKIPPED_WORKER_DIED, 2)
    finally:
        await p.aclose()


async def test_a_computation_that_raises_is_reported_and_the_worker_lives_on() -> None:
    # mutant: the worker lets compute_nu_bar's exception end it (no ERR1 frame) -> a worker
    # death, retried and replaced -> restarts 1, status SKIPPED_WORKER_DIED -> fails
    p = CoverageProcess()
    broken = CoverageRequest(SMALL)
    # past the daemon-side checks (column 3 missing); the worker rebuilds the request from the
    # pipe's data and its check refuses it: an answered error, not a dead worker
    object.__setattr__(broken, "rows", np.zeros((3, 2)))
    try:
        await p.start()
        pid = p.worker_pid
        with pytest.raises(CoverageComputationError, match="EthogramError"):
            await p.compute(broken, timeout_s=30)
        outcomes = Outcomes()
        updater = CoverageUpdater(p, outcomes, CoverageSettings(retries=1))
        updater.submit("sarsa", 1, broken)
        updater.submit("q_learning", 1, CoverageRequest(SMALL))
        first, second = await outcomes.wait_for(2)
        assert (first.status, first.attempts) == (UpdateStatus.FAILED, 1)
        assert "EthogramError" in first.reason
        assert second.status is UpdateStatus.DONE
        assert (p.worker_pid, p.restarts) == (pid, 0)
    finally:
        await p.aclose()


async def test_a_cancelled_computation_leaves_no_stale_reply() -> None:
    # mutant: no CancelledError branch in compute (the worker is kept) -> the next compute
    # reads the big request's reply (600 000 rows, tag "big") -> fails
    p = CoverageProcess()
    try:
        await p.start()
        first = p.worker_pid
        # Cancel while the exchange is under way (being written or computed): 0.3 s was
        # enough for the whole exchange on a quiet machine (the test then saw no cancel),
        # so cancel sooner and, should it still be done, try a bigger request.
        for rows in (600_000, 2_400_000, 9_600_000):
            busy = asyncio.create_task(p.compute(big_request(rows), timeout_s=60))
            await asyncio.sleep(0.05)
            if not busy.done():
                break
            await busy
        busy.cancel()
        with pytest.raises(asyncio.CancelledError):
            await busy
        result = await p.compute(CoverageRequest(SMALL, tag="small"), timeout_s=30)
        assert (result.tag, result.n_rows) == ("small", 4)
        assert p.worker_pid not in (None, first)
    finally:
        await p.aclose()


async def test_two_computations_at_once_take_turns_on_the_pipe() -> None:
    # mutant: no lock around the exchange -> the second request's frame interleaves with the
    # first's (or its reply is read by the other) -> wrong results or a protocol error -> fails
    p = CoverageProcess()
    try:
        await p.start()
        requests = [big_request(200_000, seed=s) for s in range(3)]
        requests.append(CoverageRequest(SMALL, tag="small"))
        results = await asyncio.gather(*(p.compute(r, timeout_s=60) for r in requests))
        assert [r.n_rows for r in results] == [200_000, 200_000, 200_000, 4]
        assert results[-1].tag == "small" and p.restarts == 0
    finally:
        await p.aclose()


async def test_replacing_a_dead_worker_never_holds_the_event_loop() -> None:
    # mutant: _launch waits for the new interpreter on the loop thread (time.sleep(1) after
    # create_subprocess_exec, standing in for a blocking Popen + read) -> no ticks -> fails
    p = CoverageProcess()
    ticks = 0

    async def tick() -> None:
        nonlocal ticks
        while True:
            await asyncio.sleep(0.01)
            ticks += 1

    try:
        await p.start()
        pid = p.worker_pid
        assert pid is not None
        os.kill(pid, signal.SIGKILL)
        assert await gone(pid)
        ticker = asyncio.create_task(tick())
        with pytest.raises(CoverageWorkerError, match="died during the computation"):
            await p.compute(CoverageRequest(SMALL), timeout_s=30)  # replaces it, then raises
        ticker.cancel()
        # a replacement is an interpreter start and numpy's import, hundreds of ms; the
        # loop ran through it (a blocked loop would have ticked at most once)
        assert ticks >= 5, ticks
        assert p.restarts == 1
        assert (await p.compute(CoverageRequest(SMALL), timeout_s=30)).nu_bar == pytest.approx(
            1 / 3
        )
    finally:
        await p.aclose()


async def test_close_kills_a_worker_still_computing_after_the_grace() -> None:
    # mutant: aclose waits for the worker without the grace (no kill) -> waits for the whole
    # 2 M-row computation -> over the 3 s bound -> fails
    p = CoverageProcess(shutdown_grace_s=0.1)
    await p.start()
    pid = p.worker_pid
    assert pid is not None
    busy = asyncio.create_task(p.compute(big_request(2_000_000), timeout_s=60))
    await asyncio.sleep(1.0)  # written (64 MB) and computing
    loop = asyncio.get_running_loop()
    t0 = loop.time()
    await p.aclose()
    closed_in_s = loop.time() - t0
    with pytest.raises(CoverageWorkerError):
        await busy  # the computation ends with the worker; no replacement is started
    assert await gone(pid)
    assert p.worker_pid is None and p.restarts == 0
    assert closed_in_s < 3.0, closed_in_s


async def test_a_timeout_kills_the_worker_and_the_next_computation_succeeds() -> None:
    # mutant: the timeout branch raises without _replace -> the old worker's late reply is
    # read by the next compute (wrong n_rows), or it is reused busy -> fails
    p = CoverageProcess()
    try:
        await p.start()
        first = p.worker_pid
        assert first is not None
        with pytest.raises(CoverageTimeoutError, match=r"longer than 0\.05 s"):
            await p.compute(big_request(2_000_000), timeout_s=0.05)
        assert await gone(first)
        assert p.worker_pid not in (None, first) and p.restarts == 1
        result = await p.compute(CoverageRequest(SMALL, probes=tuple(Probe)), timeout_s=30)
        assert result.n_rows == 4
    finally:
        await p.aclose()


def test_the_worker_command_runs_the_worker_module_at_its_nice() -> None:
    assert worker_command(7)[1:] == ["-m", "alice.service.coverage_worker", "--nice", "7"]


async def test_a_worker_killed_while_idle_is_a_worker_death_even_once_its_pipe_closed() -> None:
    # Found by tests/service/test_daemon_e2e.py: once the event loop has seen the dead
    # worker's pipes close, writing to its stdin raised RuntimeError ("the handler is
    # closed"), an update FAILED and the worker was never replaced.
    # mutant: no stdin.is_closing() check in _exchange -> RuntimeError (uvloop) -> fails
    p = CoverageProcess()
    try:
        await p.start()
        pid = p.worker_pid
        assert pid is not None
        os.kill(pid, signal.SIGKILL)
        assert await gone(pid)
        await asyncio.sleep(1.0)  # the loop notices the closed pipes meanwhile
        with pytest.raises(CoverageWorkerError, match="died during the computation"):
            await p.compute(CoverageRequest(SMALL), timeout_s=30)
        assert p.restarts == 1
        assert (await p.compute(CoverageRequest(SMALL), timeout_s=30)).n_rows == 4
    finally:
        await p.aclose()


async def test_a_worker_that_cannot_be_started_is_a_worker_error() -> None:
    # mutant: _launch lets the OSError of create_subprocess_exec escape -> fails
    p = CoverageProcess(command=["/nonexistent/alice-python", "-m", "x"])
    with pytest.raises(CoverageWorkerError, match="could not start the coverage worker"):
        await p.start()
    await p.aclose()


def children_running(module: str) -> list[int]:
    """This process's children whose command line names ``module``."""
    found = []
    for entry in os.listdir("/proc"):
        if not entry.isdigit():
            continue
        try:
            stat = Path(f"/proc/{entry}/stat").read_text(encoding="ascii")
            cmd = Path(f"/proc/{entry}/cmdline").read_bytes()
        except OSError:
            continue
        if int(stat.rpartition(")")[2].split()[1]) == os.getpid() and module.encode() in cmd:
            found.append(int(entry))
    return found


async def test_a_close_during_the_start_leaves_no_worker_behind() -> None:
    # mutant: _ensure_started keeps a worker that finished starting after aclose() ->
    # a child alice.service.coverage_worker is still running -> fails
    p = CoverageProcess()
    starting = asyncio.create_task(p.start())
    await asyncio.sleep(0.05)  # spawned, importing numpy
    await p.aclose()
    with pytest.raises(CoverageWorkerError, match="stopped"):
        await starting
    assert p.worker_pid is None
    await asyncio.sleep(0.2)
    assert children_running("alice.service.coverage_worker") == []
