"""Coverage worker: start-up cost per start method, round trip, and control-loop lateness.

    .venv/bin/python benchmarks/bench_coverage.py [--seconds 4] [--rows 2000]

1. Pool start (first worker, and a replacement after SIGKILL) for process (the default),
   forkserver, fork, spawn.
2. Warm round trip of one ethogram (default 2000 rows = every 5th step of T_max) to ν̄.
3. Lateness of a 20 ms absolute-deadline loop (the servo cycle's shape) for ``--seconds``
   each: with no updates (baseline), with a worker update every 100 ms (20× the service's
   worst episode rate), and with the same computation inline on the loop (what the paper's
   robot did: the stall we remove).
"""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import logging
import os
import platform
import signal
import statistics
import time
from collections.abc import Callable

import numpy as np

from alice.learning.rough_sets import CoverageRequest, compute_nu_bar
from alice.service.coverage import (
    CoveragePool,
    CoverageSettings,
    CoverageUpdater,
    CoverageWorkerError,
    StartMethod,
    coverage_pool,
)

PERIOD_S = 0.020


def ethogram(n_rows: int, seed: int = 0) -> CoverageRequest:
    rng = np.random.default_rng(seed)
    rows = np.column_stack(
        [
            np.arange(n_rows) * 5,
            rng.integers(0, 9, n_rows),
            rng.integers(1, 12, n_rows),
            rng.random(n_rows),
        ]
    )
    return CoverageRequest(rows)


def quantile(values: list[float], q: float) -> float:
    return float(np.quantile(np.asarray(values), q))


async def start_costs(method: StartMethod, repeats: int) -> tuple[float, float]:
    """(first start, median replacement) in ms."""
    pool = coverage_pool(CoverageSettings(start_method=method, worker_nice=0))
    t0 = time.perf_counter()
    await pool.start()
    first_ms = (time.perf_counter() - t0) * 1e3
    replace_ms = []
    for _ in range(repeats):
        pid = pool.worker_pid
        assert pid is not None
        os.kill(pid, signal.SIGKILL)
        t0 = time.perf_counter()
        with contextlib.suppress(CoverageWorkerError):  # the kill surfaces here; pool replaced
            await pool.compute(ethogram(10), timeout_s=30)
        replace_ms.append((time.perf_counter() - t0) * 1e3)
    await pool.aclose()
    return first_ms, statistics.median(replace_ms)


async def round_trips(pool: CoveragePool, request: CoverageRequest, n: int) -> list[float]:
    out = []
    for _ in range(n):
        t0 = time.perf_counter()
        await pool.compute(request, timeout_s=30)
        out.append((time.perf_counter() - t0) * 1e3)
    return out


async def lateness(seconds: float, on_tick: object = None) -> list[float]:
    """Lateness (ms) of each tick of a 20 ms absolute-deadline loop; ``on_tick(i)`` per tick."""
    loop = asyncio.get_running_loop()
    late_ms = []
    deadline = loop.time() + PERIOD_S
    for i in range(int(seconds / PERIOD_S)):
        while (remaining := deadline - loop.time()) > 0:
            await asyncio.sleep(remaining)
        late_ms.append((loop.time() - deadline) * 1e3)
        if callable(on_tick):
            on_tick(i)
        deadline += PERIOD_S
    return late_ms


def row(name: str, late: list[float]) -> str:
    return (
        f"| {name} | {quantile(late, 0.5):.2f} | {quantile(late, 0.99):.2f} | {max(late):.2f}"
        f" | {sum(v > PERIOD_S * 1e3 for v in late)} |"
    )


async def main(seconds: float, n_rows: int) -> None:
    print(f"machine: {platform.machine()} {os.cpu_count()} cpu, Python {platform.python_version()}")
    print(f"load average at start: {os.getloadavg()}")
    print("\n| start method | first start ms | replacement after SIGKILL ms (median of 3) |")
    print("|---|---|---|")
    methods: tuple[StartMethod, ...] = ("process", "forkserver", "fork", "spawn")
    for method in methods:
        first, again = await start_costs(method, 3)
        print(f"| {method} | {first:.0f} | {again:.0f} |")

    request = ethogram(n_rows)
    t0 = time.perf_counter()
    for _ in range(20):
        compute_nu_bar(request)
    inline_ms = (time.perf_counter() - t0) / 20 * 1e3
    pool = coverage_pool(CoverageSettings(worker_nice=0))
    await pool.start()
    trips = await round_trips(pool, request, 200)
    print(
        f"\nν̄ of {n_rows} rows: inline {inline_ms:.2f} ms; worker round trip"
        f" p50 {quantile(trips, 0.5):.2f} ms, p99 {quantile(trips, 0.99):.2f} ms"
    )

    done = 0

    def count(_: object) -> None:
        nonlocal done
        done += 1

    updater = CoverageUpdater(pool, count, CoverageSettings(timeout_s=30))
    blocked: dict[str, list[float]] = {"worker": [], "inline": []}

    def timed(kind: str, work: Callable[[], object]) -> Callable[[int], None]:
        def on_tick(i: int) -> None:
            if i % 5 == 0:
                t0 = time.perf_counter()
                work()
                blocked[kind].append((time.perf_counter() - t0) * 1e3)

        return on_tick

    base = await lateness(seconds)
    worker = await lateness(
        seconds, timed("worker", lambda: updater.submit("bench", done, request))
    )
    await updater.drain()
    inline = await lateness(seconds, timed("inline", lambda: compute_nu_bar(request)))
    await pool.aclose()
    print(f"\n20 ms loop lateness over {seconds:g} s each ({done} worker updates ran)")
    print(
        "| condition | p50 ms | p99 ms | max ms | ticks later than a period | loop blocked"
        " per update, median ms |"
    )
    print("|---|---|---|---|---|---|")
    print(row("no updates (baseline)", base) + " – |")
    print(
        row("worker update every 100 ms", worker) + f" {statistics.median(blocked['worker']):.3f} |"
    )
    print(
        row("same computation inline on the loop", inline)
        + f" {statistics.median(blocked['inline']):.3f} |"
    )
    print(f"load average at end: {os.getloadavg()}")


if __name__ == "__main__":
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seconds", type=float, default=4.0)
    parser.add_argument("--rows", type=int, default=2000)
    opts = parser.parse_args()
    logging.basicConfig(level=logging.ERROR)
    asyncio.run(main(opts.seconds, opts.rows))
