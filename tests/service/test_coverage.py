"""The coverage worker: real worker processes, killed and hung on purpose.

The updater's tests run on the default worker (``process``: one plain child process) and on
the multiprocessing pool (``forkserver``) the other start methods use. The plain worker's
own behaviours (its pipe protocol, names, signals) are in ``test_coverage_process.py``.
"""

from __future__ import annotations

import asyncio
import os
import signal
import sys
from collections.abc import AsyncIterator
from pathlib import Path

import numpy as np
import pytest

from alice.learning.rough_sets import CoverageRequest, CoverageVariant, Probe, compute_nu_bar
from alice.service.coverage import (
    CoverageOutcome,
    CoveragePool,
    CoverageSettings,
    CoverageUpdater,
    StartMethod,
    UpdateStatus,
    coverage_pool,
)
from alice.service.coverage_process import CoverageProcess

pytestmark = pytest.mark.timeout(90)

# Four rows by hand: classes over (state, action, reward bin) = (4,0,9) {0,1}, (1,3,5) {2},
# (7,2,3) {3}; mean reward = (0.95+0.92+0.55+0.30)/4 = 0.68 -> D = {0,1} = B_*D.
# literal 1/3; objects (1 + 1 + 0 + 0)/4 = 1/2; inclusion 1/3.
SMALL = np.array(
    [[0, 4, 0, 0.95], [5, 4, 0, 0.92], [10, 1, 3, 0.55], [15, 7, 2, 0.30]], dtype=np.float64
)


def big_request(n_rows: int = 600_000, seed: int = 0) -> CoverageRequest:
    """A request that keeps the worker busy for a while (every row its own class)."""
    rng = np.random.default_rng(seed)
    rows = np.column_stack(
        [
            np.arange(n_rows),
            rng.integers(0, 9, n_rows),
            rng.integers(1, 12, n_rows),
            rng.random(n_rows),
        ]
    )
    return CoverageRequest(rows, probes=tuple(Probe), tag="big")


async def gone(pid: int, within_s: float = 10.0) -> bool:
    """Whether process ``pid`` disappears (killed and reaped) within ``within_s``."""
    loop = asyncio.get_running_loop()
    deadline_s = loop.time() + within_s
    while loop.time() < deadline_s:
        try:
            os.kill(pid, 0)
        except ProcessLookupError:
            return True
        await asyncio.sleep(0.02)
    return False


def pool_of(start_method: StartMethod, nice: int = 0) -> CoveragePool:
    return coverage_pool(CoverageSettings(start_method=start_method, worker_nice=nice))


@pytest.fixture(params=["process", "forkserver"])
async def pool(request: pytest.FixtureRequest) -> AsyncIterator[CoveragePool]:
    p = pool_of(request.param)
    await p.start()
    yield p
    await p.aclose()


class Outcomes:
    """Collects outcomes and lets a test wait for the n-th one."""

    def __init__(self) -> None:
        self.items: list[CoverageOutcome] = []
        self._changed = asyncio.Event()

    def __call__(self, outcome: CoverageOutcome) -> None:
        self.items.append(outcome)
        self._changed.set()

    async def wait_for(self, n: int) -> list[CoverageOutcome]:
        async with asyncio.timeout(60):
            while len(self.items) < n:
                self._changed.clear()
                await self._changed.wait()
        return self.items


@pytest.mark.parametrize("start_method", ["process", "forkserver", "fork", "spawn"])
async def test_worker_computes_what_the_hand_calculation_says(start_method: StartMethod) -> None:
    p = pool_of(start_method)
    try:
        await p.start()
        assert p.worker_pid is not None and p.worker_pid != os.getpid()
        literal = await p.compute(CoverageRequest(SMALL), timeout_s=30)
        objects = await p.compute(
            CoverageRequest(SMALL, variant=CoverageVariant.OBJECTS), timeout_s=30
        )
    finally:
        await p.aclose()
    assert literal.n_classes == 3
    assert literal.nu_bar == pytest.approx(1 / 3)
    assert objects.nu_bar == pytest.approx(1 / 2)


@pytest.mark.parametrize("start_method", ["process", "forkserver"])
async def test_the_worker_runs_below_the_control_loops_priority(start_method: StartMethod) -> None:
    # mutant (process): the worker ignores --nice -> its nice is the test's own -> fails
    p = pool_of(start_method, nice=7)
    try:
        await p.start()
        assert p.worker_pid is not None
        worker_nice = os.getpriority(os.PRIO_PROCESS, p.worker_pid)
    finally:
        await p.aclose()
    assert worker_nice == min(19, os.getpriority(os.PRIO_PROCESS, 0) + 7)


async def test_killed_worker_is_replaced_and_the_update_retried(
    pool: CoveragePool,
) -> None:
    outcomes = Outcomes()
    updater = CoverageUpdater(pool, outcomes, CoverageSettings(timeout_s=60, retries=1))
    first_pid = pool.worker_pid
    assert first_pid is not None
    request = big_request()
    updater.submit("rf_sarsa", 1, request)
    await asyncio.sleep(0.05)  # the job is queued or running in the worker: either way it dies
    os.kill(first_pid, signal.SIGKILL)
    (retried,) = await outcomes.wait_for(1)
    assert retried.status is UpdateStatus.DONE
    assert retried.attempts == 2
    assert retried.result == compute_nu_bar(request)
    assert pool.restarts == 1
    assert pool.worker_pid not in (None, first_pid)
    assert await gone(first_pid)
    updater.submit("rf_sarsa", 2, CoverageRequest(SMALL))
    done = (await outcomes.wait_for(2))[1]
    assert (done.status, done.attempts, done.episode) == (UpdateStatus.DONE, 1, 2)
    assert done.result is not None and done.result.nu_bar == pytest.approx(1 / 3)


async def test_without_retries_a_killed_update_is_skipped_with_a_reason(
    pool: CoveragePool,
) -> None:
    outcomes = Outcomes()
    updater = CoverageUpdater(pool, outcomes, CoverageSettings(timeout_s=60, retries=0))
    pid = pool.worker_pid
    assert pid is not None
    updater.submit("rf_q_learning", 7, big_request())
    await asyncio.sleep(0.05)
    os.kill(pid, signal.SIGKILL)
    (skipped,) = await outcomes.wait_for(1)
    assert skipped.status is UpdateStatus.SKIPPED_WORKER_DIED
    assert skipped.result is None and skipped.episode == 7
    assert "died" in skipped.reason
    updater.submit("rf_q_learning", 8, CoverageRequest(SMALL))
    assert (await outcomes.wait_for(2))[1].status is UpdateStatus.DONE
    assert updater.counts[UpdateStatus.SKIPPED_WORKER_DIED] == 1


async def test_an_overrunning_update_is_killed_skipped_and_the_next_succeeds(
    pool: CoveragePool,
) -> None:
    outcomes = Outcomes()
    # 2 M rows take seconds in the worker (pickling alone ~0.1 s); 20 ms cannot suffice.
    updater = CoverageUpdater(pool, outcomes, CoverageSettings(timeout_s=0.02, retries=1))
    pid = pool.worker_pid
    assert pid is not None
    updater.submit("rf_actor_critic", 1, big_request(2_000_000))
    (late,) = await outcomes.wait_for(1)
    assert late.status is UpdateStatus.SKIPPED_TIMEOUT
    assert late.attempts == 1  # a timeout is not retried
    assert "longer than 0.02 s" in late.reason
    assert pool.worker_pid not in (None, pid)
    updater.settings = CoverageSettings(timeout_s=30)
    updater.submit("rf_actor_critic", 2, CoverageRequest(SMALL))
    assert (await outcomes.wait_for(2))[1].status is UpdateStatus.DONE


async def test_newer_episodes_supersede_waiting_ones_and_order_is_kept(
    pool: CoveragePool,
) -> None:
    outcomes = Outcomes()
    updater = CoverageUpdater(pool, outcomes, CoverageSettings(timeout_s=60))
    updater.submit("sarsa", 1, big_request(300_000))
    assert updater.in_flight("sarsa")
    updater.submit("sarsa", 2, CoverageRequest(SMALL))  # waits behind 1
    updater.submit("sarsa", 3, CoverageRequest(SMALL, variant=CoverageVariant.OBJECTS))
    updater.submit("q_learning", 1, CoverageRequest(SMALL))  # another key runs independently
    await outcomes.wait_for(4)
    await updater.drain()
    sarsa = [(o.episode, o.status) for o in outcomes.items if o.key == "sarsa"]
    assert sarsa == [
        (2, UpdateStatus.SUPERSEDED),  # reported as soon as 3 replaced it
        (1, UpdateStatus.DONE),
        (3, UpdateStatus.DONE),
    ]
    last = [o for o in outcomes.items if o.key == "sarsa"][-1]
    assert last.result is not None and last.result.nu_bar == pytest.approx(1 / 2)
    assert not updater.in_flight("sarsa")
    assert [o.status for o in outcomes.items if o.key == "q_learning"] == [UpdateStatus.DONE]


async def test_caller_keeps_its_nu_bar_until_the_result_arrives(
    pool: CoveragePool,
) -> None:
    held = {"nu_bar": 0.25}

    def apply(outcome: CoverageOutcome) -> None:
        if outcome.result is not None:
            held["nu_bar"] = outcome.result.nu_bar

    updater = CoverageUpdater(pool, apply)
    updater.submit("rf_sarsa", 1, CoverageRequest(SMALL))  # returns before any work is done
    assert held["nu_bar"] == 0.25
    await updater.drain()
    assert held["nu_bar"] == pytest.approx(1 / 3)


async def test_a_failing_outcome_handler_does_not_stop_later_updates(
    pool: CoveragePool,
) -> None:
    seen: list[int] = []

    def fragile(outcome: CoverageOutcome) -> None:
        seen.append(outcome.episode)
        if outcome.episode == 1:
            raise RuntimeError("handler bug")

    updater = CoverageUpdater(pool, fragile)
    updater.submit("sarsa", 1, CoverageRequest(SMALL))
    await updater.drain()
    updater.submit("sarsa", 2, CoverageRequest(SMALL))
    await updater.drain()
    assert seen == [1, 2]
    assert updater.counts[UpdateStatus.DONE] == 2


POOL_SCRIPT = """
import asyncio, sys
from alice.service.coverage import CoverageSettings, coverage_pool

async def main():
    pool = coverage_pool(CoverageSettings(start_method=sys.argv[1]))
    await pool.start()
    print(pool.worker_pid, flush=True)
    await asyncio.sleep(60)

if __name__ == "__main__":
    asyncio.run(main())
"""


# mutant (process): the worker keeps waiting at the end of its stdin -> never gone -> fails
@pytest.mark.parametrize("start_method", ["process", "forkserver", "fork"])
async def test_the_worker_exits_when_the_daemon_is_killed(
    tmp_path: Path, start_method: str
) -> None:
    script = tmp_path / "pool_owner.py"
    script.write_text(POOL_SCRIPT, encoding="utf-8")
    owner = await asyncio.create_subprocess_exec(
        sys.executable, str(script), start_method, stdout=asyncio.subprocess.PIPE
    )
    assert owner.stdout is not None
    async with asyncio.timeout(30):
        worker_pid = int(await owner.stdout.readline())
    owner.kill()  # SIGKILL: no shutdown code runs in the owner
    await owner.wait()
    assert await gone(worker_pid)


async def test_close_stops_a_busy_worker() -> None:
    p = CoverageProcess(shutdown_grace_s=0.1)
    await p.start()
    pid = p.worker_pid
    assert pid is not None
    updater = CoverageUpdater(p, lambda _: None, CoverageSettings(timeout_s=60))
    updater.submit("sarsa", 1, big_request(2_000_000))
    await asyncio.sleep(0.2)
    await updater.aclose()
    await p.aclose()
    assert await gone(pid)
