"""Average rough coverage ν̄ computed in a worker process, off the control path.

At each episode end the learner hands its ethogram (a ``CoverageRequest``: plain data) to a
``CoverageUpdater``. The updater runs ``compute_nu_bar`` in a ``CoveragePool`` (one worker
process; ``coverage_pool`` builds the one the settings name) and reports a
``CoverageOutcome`` through a callback; until then the controller keeps its current ν̄.

* At most one computation per controller key is in flight. A request that arrives while one
  runs waits in a single slot; a newer one replaces it (the older is reported SUPERSEDED).
  Outcomes for one key are delivered in submission order.
* A worker that dies (``CoverageWorkerError``) is replaced at once and the update is retried
  up to ``retries`` times, then skipped with a logged reason. A computation that overruns
  ``timeout_s`` has its worker killed and replaced, and is skipped (it would overrun again).
* Start method: ``process`` by default — one plain child process,
  ``python -m alice.service.coverage_worker``, speaking length-prefixed frames over its
  stdin and stdout (``alice.service.coverage_process``): one process in the daemon's tree,
  no multiprocessing, no fork server, no resource tracker. It exits at the end of its stdin,
  so even a SIGKILLed daemon leaves no worker behind. Its start (an interpreter and numpy,
  ~0.3 s on a PC) is paid before READY and again only when a worker dies or hangs.
  ``forkserver``, ``fork`` and ``spawn`` run the worker in a ``ProcessPoolExecutor`` instead
  (``alice.service.coverage_mp``, kept for existing configurations): a fork server
  replaces a dead worker in ~30 ms instead of an interpreter start but adds the fork server
  and multiprocessing's resource tracker (≈ 20 MiB PSS); ``fork`` forks a parent that runs
  Zenoh, OpenCV and executor threads (unsafe: a child can inherit a lock held by a thread
  that no longer exists); ``spawn`` pays ~0.4 s per worker (docs/BENCHMARKS.md).
* Every worker first computes ``WARM_UP_REQUEST``, shaped like an episode's ethogram, before
  the daemon reports READY, so its memory settles before the first real update.
"""

from __future__ import annotations

import asyncio
import logging
from collections.abc import Callable
from dataclasses import dataclass
from enum import IntEnum
from typing import Literal, Protocol

import numpy as np
from pydantic import BaseModel, ConfigDict, Field

from alice.clock import Clock, MonotonicClock
from alice.errors import AliceError
from alice.learning.rough_sets import CoverageRequest, CoverageResult

log = logging.getLogger(__name__)

StartMethod = Literal["process", "forkserver", "fork", "spawn"]


class CoverageSettings(BaseModel):
    """Settings of the coverage worker (``[coverage]`` in alice.toml)."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    start_method: StartMethod = Field(
        default="process",
        description="how the worker is started: process (one plain child process), or a"
        " multiprocessing pool's forkserver, fork or spawn (two more processes)",
    )
    timeout_s: float = Field(default=5.0, gt=0.0, le=600.0, description="limit for one computation")
    retries: int = Field(default=1, ge=0, le=3, description="re-runs after a worker died")
    worker_nice: int = Field(
        default=10,
        ge=0,
        le=19,
        description="the worker's nice value: below the control loop, so a ν̄ computation"
        " never takes the CPU from a servo window on a small board",
    )


class CoverageWorkerError(AliceError):
    """The worker process died while computing; it has been replaced."""


class CoverageTimeoutError(AliceError):
    """A computation overran its time limit; the worker has been killed and replaced."""


class UpdateStatus(IntEnum):
    """What became of one submitted update."""

    DONE = 0
    SKIPPED_WORKER_DIED = 1
    SKIPPED_TIMEOUT = 2
    SUPERSEDED = 3
    FAILED = 4


@dataclass(frozen=True, slots=True)
class CoverageOutcome:
    """The fate of the update of controller ``key`` for its episode ``episode``."""

    key: str
    episode: int
    status: UpdateStatus
    result: CoverageResult | None
    attempts: int
    latency_s: float
    reason: str = ""


class CoverageComputer(Protocol):
    """Computes one ν̄, raising ``CoverageWorkerError`` / ``CoverageTimeoutError``."""

    async def compute(self, request: CoverageRequest, timeout_s: float) -> CoverageResult: ...


WARM_UP_TAG = "warm-up"  # the tag of the start-up's own request


def _warm_up_request(n_rows: int = 64) -> CoverageRequest:
    """An ethogram shaped like an episode's (t, state 0–8, action 1–11, reward in [0, 1)),
    so the warm-up takes the code path of a real ν̄ and the worker's first real update pays
    no first-use costs (numpy's code pages, the ``numpy.ma`` that ``np.unique`` imports):
    its memory settles before READY instead of growing at the first episode end."""
    k = np.arange(n_rows, dtype=np.float64)
    rows = np.column_stack([k * 5, k % 9, 1 + (k * 7) % 11, (k * 37) % 100 / 100])
    return CoverageRequest(rows, tag=WARM_UP_TAG)


WARM_UP_REQUEST = _warm_up_request()


class CoveragePool(CoverageComputer, Protocol):
    """One worker process for ν̄, as the daemon holds it."""

    @property
    def worker_pid(self) -> int | None: ...

    @property
    def restarts(self) -> int: ...

    async def start(self) -> None: ...

    async def aclose(self) -> None: ...


def coverage_pool(settings: CoverageSettings) -> CoveragePool:
    """The worker ``settings.start_method`` names, at ``settings.worker_nice`` (not started)."""
    if settings.start_method == "process":
        from alice.service.coverage_process import CoverageProcess

        return CoverageProcess(nice=settings.worker_nice)
    from alice.service.coverage_mp import ProcessCoveragePool  # multiprocessing: only then

    return ProcessCoveragePool(settings.start_method, nice=settings.worker_nice)


OutcomeSink = Callable[[CoverageOutcome], None]


@dataclass(slots=True)
class _Job:
    episode: int
    request: CoverageRequest
    submitted_s: float


class CoverageUpdater:
    """Runs at most one ν̄ update per controller at a time and reports each one's fate."""

    def __init__(
        self,
        computer: CoverageComputer,
        on_outcome: OutcomeSink,
        settings: CoverageSettings | None = None,
        clock: Clock | None = None,
    ) -> None:
        self._computer = computer
        self._on_outcome = on_outcome
        self.settings = settings or CoverageSettings()
        self._clock: Clock = clock or MonotonicClock()
        self._running: dict[str, asyncio.Task[None]] = {}
        self._pending: dict[str, _Job] = {}
        self.counts: dict[UpdateStatus, int] = dict.fromkeys(UpdateStatus, 0)

    def submit(self, key: str, episode: int, request: CoverageRequest) -> None:
        """Queue the update of ``key`` for ``episode``; returns at once (never blocks)."""
        job = _Job(episode, request, self._clock.now_s())
        if key not in self._running:
            self._running[key] = asyncio.get_running_loop().create_task(
                self._serve(key, job), name=f"coverage:{key}"
            )
            return
        older = self._pending.get(key)
        self._pending[key] = job
        if older is not None:
            reason = f"episode {episode} ended before episode {older.episode}'s update started"
            self._emit(
                CoverageOutcome(key, older.episode, UpdateStatus.SUPERSEDED, None, 0, 0.0, reason)
            )

    def in_flight(self, key: str) -> bool:
        """Whether an update of ``key`` is running or waiting."""
        return key in self._running

    async def _serve(self, key: str, job: _Job) -> None:
        try:
            next_job: _Job | None = job
            while next_job is not None:
                self._emit(await self._run(key, next_job))
                next_job = self._pending.pop(key, None)
        finally:
            self._running.pop(key, None)

    async def _run(self, key: str, job: _Job) -> CoverageOutcome:
        attempts = 0
        while True:
            attempts += 1
            try:
                result = await self._computer.compute(job.request, self.settings.timeout_s)
            except CoverageWorkerError as exc:
                if attempts <= self.settings.retries:
                    log.warning("coverage %s episode %d: %s; retrying", key, job.episode, exc)
                    continue
                return self._outcome(key, job, UpdateStatus.SKIPPED_WORKER_DIED, attempts, exc)
            except CoverageTimeoutError as exc:
                return self._outcome(key, job, UpdateStatus.SKIPPED_TIMEOUT, attempts, exc)
            except Exception as exc:  # a bug or a bad request: report it, keep the service up
                log.exception("coverage %s episode %d failed", key, job.episode)
                return self._outcome(key, job, UpdateStatus.FAILED, attempts, exc)
            latency_s = self._clock.now_s() - job.submitted_s
            return CoverageOutcome(key, job.episode, UpdateStatus.DONE, result, attempts, latency_s)

    def _outcome(
        self, key: str, job: _Job, status: UpdateStatus, attempts: int, exc: BaseException
    ) -> CoverageOutcome:
        reason = f"{type(exc).__name__}: {exc}"
        log.warning(
            "coverage %s episode %d skipped (%s): %s", key, job.episode, status.name, reason
        )
        latency_s = self._clock.now_s() - job.submitted_s
        return CoverageOutcome(key, job.episode, status, None, attempts, latency_s, reason)

    def _emit(self, outcome: CoverageOutcome) -> None:
        self.counts[outcome.status] += 1
        try:
            self._on_outcome(outcome)
        except Exception:  # the receiver's fault must not stop later updates
            log.exception("coverage outcome handler failed for %s", outcome.key)

    async def drain(self) -> None:
        """Wait until every submitted update has been reported."""
        while self._running:
            await asyncio.gather(*list(self._running.values()), return_exceptions=True)

    async def aclose(self) -> None:
        """Cancel the updates still running or waiting (their outcomes are not reported)."""
        self._pending.clear()
        tasks = list(self._running.values())
        for task in tasks:
            task.cancel()
        await asyncio.gather(*tasks, return_exceptions=True)
