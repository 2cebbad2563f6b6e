"""Fault row: the coverage worker process is killed (SIGKILL), again and again.

Expected: the worker is replaced (a new process id, the restart counter grows); learning
continues (episodes end and ν̄ updates keep completing afterwards); no stall (control steps
and servo cycles go on between each kill and its replacement; their pace is measured by
``benchmarks/bench_faults.py``); nothing saved is lost.
"""

from __future__ import annotations

import os
import signal
import time
from pathlib import Path

import numpy as np
import pytest

from alice.learning.rough_sets import CoverageRequest, CoverageResult, compute_nu_bar
from alice.service import coverage, coverage_mp
from alice.service.coverage import CoverageWorkerError
from alice.service.coverage_mp import ProcessCoveragePool
from alice.service.coverage_process import CoverageProcess, worker_command
from alice.service.store import LoadStatus, NpzTableStore
from tests.faults.conftest import AliceService, ServiceFactory, wait_until

pytestmark = [pytest.mark.timeout(180)]

KILLS = 5


def worker_pid(service: AliceService) -> int | None:
    detail = service.health()["components"]["coverage"]["detail"]  # "worker <pid>, <n> restarts"
    word = detail.split(",")[0].split()[-1]
    return int(word) if word.isdigit() else None


def updates(service: AliceService, outcome: str) -> float:
    metrics = service.metrics()
    return metrics.get(f'alice_coverage_updates_total{{outcome="{outcome}"}}', 0.0)


def control_counts(service: AliceService) -> tuple[float, float]:
    """Control steps and servo cycles so far."""
    metrics = service.metrics()
    return metrics["alice_steps_total"], metrics["alice_servo_cycles_total"]


def pace(service: AliceService, seconds: float) -> tuple[float, float]:
    """Control steps and servo cycles per second over ``seconds`` (for the log)."""
    (steps0, cycles0), t0 = control_counts(service), time.monotonic()
    time.sleep(seconds)
    (steps1, cycles1), t1 = control_counts(service), time.monotonic()
    return (steps1 - steps0) / (t1 - t0), (cycles1 - cycles0) / (t1 - t0)


@pytest.mark.slow
def test_killed_coverage_worker_is_replaced_and_learning_continues(
    alice_service: ServiceFactory,
) -> None:
    service = alice_service(overrides={"learning": {"t_min": 15, "t_max": 30}})
    wait_until(lambda: updates(service, "done") >= 3, 40, "ν̄ updates from the worker")
    steps_rate_before, cycles_rate_before = pace(service, 2.0)
    assert steps_rate_before > 0 and cycles_rate_before > 0  # control and the servo cycle run

    killed: list[int] = []
    restarts_before = service.metrics()["alice_coverage_worker_restarts_total"]
    t0 = time.monotonic()
    steps_at_kill: list[tuple[float, float]] = []
    steps_at_replacement: list[tuple[float, float]] = []
    for _ in range(KILLS):
        pid = wait_until(
            lambda: (p := worker_pid(service)) not in (None, *killed) and p, 20, "a live worker"
        )
        assert pid != os.getpid()
        steps_at_kill.append(control_counts(service))
        os.kill(pid, signal.SIGKILL)
        killed.append(pid)
        # the next episode end finds the pool broken, replaces the worker and retries
        wait_until(
            lambda: (
                service.metrics()["alice_coverage_worker_restarts_total"]
                >= restarts_before + len(killed)
            ),
            30,
            f"replacement #{len(killed)}",
        )
        steps_at_replacement.append(control_counts(service))
    kill_phase_s = time.monotonic() - t0
    assert len(set(killed)) == KILLS
    wait_until(
        lambda: (p := worker_pid(service)) is not None and p not in killed, 20, "a new worker pid"
    )

    # learning continues: updates keep completing with the replacement worker
    done_after_kills = updates(service, "done")
    wait_until(lambda: updates(service, "done") >= done_after_kills + 3, 40, "updates after kills")
    health = service.health()
    assert health["components"]["coverage"]["ok"]

    # no stall: the control and servo pace while workers died is the usual one
    steps_rate_after, cycles_rate_after = pace(service, 2.0)
    total = service.metrics()
    print(
        f"coverage: {KILLS} kills in {kill_phase_s:.1f} s; steps/s {steps_rate_before:.1f} → "
        f"{steps_rate_after:.1f}; cycles/s {cycles_rate_before:.1f} → {cycles_rate_after:.1f}; "
        f"done {updates(service, 'done'):.0f}, skipped(died) "
        f"{updates(service, 'skipped_worker_died'):.0f}, restarts "
        f"{total['alice_coverage_worker_restarts_total']:.0f}"
    )
    # no stall: control stepped and the servo cycle ran through the kills (the episode ends
    # that found the pool broken did not hold the loop). Per kill they may not have moved: a
    # replacement can come within one 20 ms cycle. How fast, against the pace before, is
    # benchmarks/bench_faults.py's figure.
    (s_first, c_first), (s_last, c_last) = steps_at_kill[0], steps_at_replacement[-1]
    assert s_last > s_first and c_last > c_first, "no control steps or cycles through the kills"
    moved = sum(
        s1 > s0 for (s0, _), (s1, _) in zip(steps_at_kill, steps_at_replacement, strict=True)
    )
    print(f"control stepped between the kill and the replacement for {moved} of {KILLS} kills")
    assert steps_rate_after > 0 and cycles_rate_after > 0
    # a kill is retried once on a fresh worker, so at most a few updates are skipped
    assert updates(service, "skipped_worker_died") <= KILLS
    assert updates(service, "failed") == 0

    # nothing saved is lost
    episodes_seen = service.status()["episode"]
    steps_at_stop = service.status()["steps_total"]
    assert service.stop() == 0, service.logs()
    result = NpzTableStore(service.config["store"]["directory"]).load("rf_q_learning")
    assert result.status is LoadStatus.LOADED, result.reason
    assert result.tables is not None and result.tables.steps >= steps_at_stop
    assert result.tables.episodes >= episodes_seen - 1


# -- regression: a replacement worker that dies while it starts ------------------------------
# Found by the test above: a worker killed during its warm-up made the update FAILED (the
# BrokenProcessPool escaped the replacement) and the replacement was not counted.
DIE_FLAG = "ALICE_TEST_DIE_ON_WARM_UP"


def _dies_on_warm_up(request: CoverageRequest) -> CoverageResult:
    """In the worker: the warm-up job (tagged WARM_UP_TAG) dies while the flag file exists."""
    flag = os.environ.get(DIE_FLAG)
    if request.tag == coverage.WARM_UP_TAG and flag and Path(flag).exists():
        os._exit(1)
    return compute_nu_bar(request)


async def test_replacement_dying_while_starting_is_a_worker_death(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    flag = tmp_path / "die"
    monkeypatch.setenv(DIE_FLAG, str(flag))
    monkeypatch.setattr(coverage_mp, "compute_nu_bar", _dies_on_warm_up)
    pool = ProcessCoveragePool("fork")  # the child has this test module and the patch
    request = CoverageRequest(np.array([[0.0, 1.0, 2.0, 0.5], [1.0, 4.0, 0.0, 1.0]]))
    expected = compute_nu_bar(request).nu_bar
    try:
        await pool.start()
        first = pool.worker_pid
        assert first is not None
        flag.touch()
        os.kill(first, signal.SIGKILL)
        # the dead worker is noticed, its replacement dies in its warm-up: a worker death
        with pytest.raises(CoverageWorkerError, match="died during the computation"):
            await pool.compute(request, 10.0)
        # the next start dies too while the flag is up
        with pytest.raises(CoverageWorkerError, match="died while starting"):
            await pool.compute(request, 10.0)
        flag.unlink()
        result = await pool.compute(request, 10.0)
        assert result.nu_bar == expected
        assert pool.worker_pid not in (None, first)
        assert pool.restarts == 3  # two replacements that died starting, one that lives
    finally:
        await pool.aclose()


# The same for the default worker (a plain process): a wrapper that exits while the flag file
# exists, else becomes the worker. Mutant tried: _replace lets the replacement's
# CoverageWorkerError escape -> the first compute says "died while starting" -> fails.
DIES_WHILE_FLAGGED = """
import os, sys
if os.path.exists(sys.argv[1]):
    sys.exit(1)
os.execv(sys.executable, [sys.executable, *sys.argv[2:]])
"""


async def test_process_replacement_dying_while_starting_is_a_worker_death(
    tmp_path: Path,
) -> None:
    flag = tmp_path / "die"
    wrapper = tmp_path / "dies_while_flagged.py"
    wrapper.write_text(DIES_WHILE_FLAGGED, encoding="utf-8")
    command = [worker_command()[0], str(wrapper), str(flag), *worker_command()[1:]]
    pool = CoverageProcess(command=command)
    request = CoverageRequest(np.array([[0.0, 1.0, 2.0, 0.5], [1.0, 4.0, 0.0, 1.0]]))
    expected = compute_nu_bar(request).nu_bar
    try:
        await pool.start()
        first = pool.worker_pid
        assert first is not None
        flag.touch()
        os.kill(first, signal.SIGKILL)
        with pytest.raises(CoverageWorkerError, match="died during the computation"):
            await pool.compute(request, 10.0)
        with pytest.raises(CoverageWorkerError, match="died while starting"):
            await pool.compute(request, 10.0)
        flag.unlink()
        assert (await pool.compute(request, 10.0)).nu_bar == expected
        assert pool.worker_pid not in (None, first)
        assert pool.restarts == 3  # two replacements that died starting, one that lives
    finally:
        await pool.aclose()
