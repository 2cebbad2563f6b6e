"""The ν̄ worker in a multiprocessing pool: ``start_method`` forkserver, fork or spawn.

Kept for configurations that name one of them; the default is ``process``
(``alice.service.coverage_process``: one plain child process). Here one worker runs behind
a ``concurrent.futures.ProcessPoolExecutor``; with ``forkserver`` that is three processes
(the fork server, the worker, multiprocessing's resource tracker). The fork server and its
worker import only what ν̄ needs (``coverage_mp_worker.WORKER_MODULES``: numpy and the
rough-set code, no pydantic, OpenCV, Zenoh or web stack); the worker's first submit, which
waits for the server, runs on a thread so the event loop never waits for it. A worker that
dies (``BrokenProcessPool``) is replaced and reported as ``CoverageWorkerError``; one that
overruns is killed and reported as ``CoverageTimeoutError``.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import multiprocessing
import os
import signal
from concurrent.futures import ProcessPoolExecutor
from concurrent.futures.process import BrokenProcessPool
from typing import Literal

from alice.learning.rough_sets import CoverageRequest, CoverageResult, compute_nu_bar
from alice.service.coverage import WARM_UP_REQUEST, CoverageTimeoutError, CoverageWorkerError
from alice.service.coverage_mp_worker import WORKER_MODULES, worker_init

log = logging.getLogger(__name__)

PoolStartMethod = Literal["forkserver", "fork", "spawn"]


def _context(start_method: PoolStartMethod) -> multiprocessing.context.BaseContext:
    context = multiprocessing.get_context(start_method)
    if start_method == "forkserver":
        # Workers fork from a server that already imported numpy and the rough-set code,
        # and nothing else the daemon has (pydantic, OpenCV, Zenoh, the API): ν̄ needs none.
        # Each worker also re-runs the parent's main script (as __mp_main__); CPython 3.11's
        # "__main__" preload never applies (it looks for a 'main_path' key that is not
        # there), so the modules a main script imports are preloaded by name instead.
        context.set_forkserver_preload(list(WORKER_MODULES))
    return context


class ProcessCoveragePool:
    """One worker process running ``compute_nu_bar``; replaced whenever it breaks."""

    def __init__(
        self,
        start_method: PoolStartMethod = "forkserver",
        shutdown_grace_s: float = 2.0,
        *,
        nice: int = 0,
    ) -> None:
        self.start_method: PoolStartMethod = start_method
        self.nice = nice
        self.shutdown_grace_s = shutdown_grace_s
        self._pool: ProcessPoolExecutor | None = None
        self._worker_pid: int | None = None
        self._generation = 0
        self._launches = 0
        self._lock = asyncio.Lock()

    @property
    def worker_pid(self) -> int | None:
        """The worker's process id (known once started)."""
        return self._worker_pid

    @property
    def restarts(self) -> int:
        """How many times a broken or hung worker was replaced (every start after the first)."""
        return max(0, self._launches - 1)

    async def start(self) -> None:
        """Start the worker and run a warm-up job so the first real update pays no start-up."""
        async with self._lock:
            if self._pool is None:
                await self._launch()

    async def _launch(self) -> None:
        pool = ProcessPoolExecutor(
            max_workers=1,
            mp_context=_context(self.start_method),
            initializer=worker_init,
            initargs=(self.nice,),
        )
        self._launches += 1
        loop = asyncio.get_running_loop()
        try:
            # The first submit starts the worker and waits until it is forked (the whole
            # fork server start-up the first time): on a thread, never on the control loop.
            first = await asyncio.to_thread(pool.submit, os.getpid)
            self._worker_pid = await asyncio.wrap_future(first)
            await loop.run_in_executor(pool, compute_nu_bar, WARM_UP_REQUEST)
        except BaseException:
            pool.shutdown(wait=False, cancel_futures=True)
            raise
        self._pool = pool
        self._generation += 1

    async def compute(self, request: CoverageRequest, timeout_s: float) -> CoverageResult:
        """ν̄ of ``request`` from the worker, within ``timeout_s``."""
        try:
            await self.start()
        except BrokenProcessPool:  # the new worker died while starting: try again next time
            raise CoverageWorkerError(
                "a new coverage worker process died while starting; another one is started"
                " for the next computation"
            ) from None
        pool, generation = self._pool, self._generation
        assert pool is not None
        loop = asyncio.get_running_loop()
        try:
            future = loop.run_in_executor(pool, compute_nu_bar, request)
            return await asyncio.wait_for(future, timeout_s)
        except BrokenProcessPool:
            await self._replace(generation)
            raise CoverageWorkerError(
                "the coverage worker process died during the computation; a new one was started"
            ) from None
        except TimeoutError:
            self._kill_worker(generation)
            await self._replace(generation)
            raise CoverageTimeoutError(
                f"the coverage computation took longer than {timeout_s:g} s; the worker was"
                " killed and replaced (raise coverage.timeout_s if episodes are this large)"
            ) from None

    def _kill_worker(self, generation: int) -> None:
        if generation == self._generation and self._worker_pid is not None:
            with contextlib.suppress(ProcessLookupError):
                os.kill(self._worker_pid, signal.SIGKILL)

    async def _replace(self, generation: int) -> None:
        async with self._lock:
            if generation != self._generation or self._pool is None:
                return  # someone else already replaced it (or we are closing)
            old, self._pool = self._pool, None
            old.shutdown(wait=False, cancel_futures=True)
            dead = self._worker_pid
            try:
                await self._launch()
            except BrokenProcessPool:  # left to start() at the next computation
                log.warning("coverage worker %s: its replacement died while starting", dead)
                return
            log.warning("coverage worker %s replaced (restart %d)", dead, self.restarts)

    async def aclose(self) -> None:
        """Stop the worker; a computation still running after a short grace is killed."""
        async with self._lock:
            pool, self._pool = self._pool, None
            if pool is None:
                return
            waiting = asyncio.ensure_future(
                asyncio.to_thread(pool.shutdown, wait=True, cancel_futures=True)
            )
            try:
                await asyncio.wait_for(asyncio.shield(waiting), self.shutdown_grace_s)
            except TimeoutError:
                self._kill_worker(self._generation)
                await waiting
