"""The default ν̄ worker: one plain child process speaking frames over its stdin and stdout.

``CoverageProcess`` starts ``python -m alice.service.coverage_worker`` (asyncio's
subprocess support: the event loop never waits for it), sends it the warm-up request and
then one request at a time (``alice.service.coverage_wire``). One process in the daemon's
tree, where a ``ProcessPoolExecutor`` costs three (fork server, worker, resource tracker).

* A worker that dies (its stdout ends) is replaced at once: ``CoverageWorkerError``, which
  the updater retries. A reply that is not a frame of the protocol is a
  ``CoverageProtocolError`` (a ``CoverageWorkerError``): the worker is killed and replaced.
* A computation that overruns ``timeout_s`` has its worker killed and replaced:
  ``CoverageTimeoutError``. Waiting for a computation that is already running (two
  controllers' episodes ending together) does not count against the limit.
* A worker that raises (a malformed ethogram) answers with its message:
  ``CoverageComputationError``; the worker lives on.
* A start (or replacement) whose warm-up does not answer within ``start_timeout_s`` is
  killed: ``CoverageWorkerError``; the next computation starts another.
* A computation cancelled half-way leaves a reply nobody will read: its worker is killed and
  the next computation starts a new one.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import sys
from collections.abc import Sequence

from alice.errors import AliceError
from alice.learning.rough_sets import CoverageRequest, CoverageResult
from alice.service import coverage_wire as wire
from alice.service.coverage import (
    WARM_UP_REQUEST,
    CoverageTimeoutError,
    CoverageWorkerError,
)

log = logging.getLogger(__name__)

WORKER_MODULE = "alice.service.coverage_worker"


class CoverageProtocolError(CoverageWorkerError):
    """The worker's reply is not a frame of the protocol; the worker has been replaced."""


class CoverageComputationError(AliceError):
    """The worker's ``compute_nu_bar`` raised (a malformed request); the worker lives on."""


def worker_command(nice: int = 0) -> list[str]:
    """The command line of a coverage worker that lowers its priority by ``nice``."""
    return [sys.executable, "-m", WORKER_MODULE, "--nice", str(nice)]


class _WorkerExitedError(Exception):
    """The worker's stdout ended (it exited or was killed)."""


class CoverageProcess:
    """One ``alice-coverage`` worker process running ``compute_nu_bar``; replaced when it breaks."""

    def __init__(
        self,
        shutdown_grace_s: float = 2.0,
        *,
        nice: int = 0,
        start_timeout_s: float = 60.0,
        command: Sequence[str] | None = None,
    ) -> None:
        self.nice = nice
        self.shutdown_grace_s = shutdown_grace_s
        self.start_timeout_s = start_timeout_s
        self.command = list(command) if command is not None else worker_command(nice)
        self._proc: asyncio.subprocess.Process | None = None
        self._launches = 0
        self._closed = False
        self._lock = asyncio.Lock()  # one exchange on the pipe at a time, and one start

    @property
    def worker_pid(self) -> int | None:
        """The worker's process id (known once started)."""
        return self._proc.pid if self._proc is not None else None

    @property
    def restarts(self) -> int:
        """How many times a broken or hung worker was replaced (every start after the first)."""
        return max(0, self._launches - 1)

    async def start(self) -> None:
        """Start the worker and run the warm-up, so the first real update pays no start-up."""
        async with self._lock:
            await self._ensure_started()

    async def _ensure_started(self) -> asyncio.subprocess.Process:
        if self._closed:
            raise CoverageWorkerError("the coverage worker has been stopped (the daemon stops)")
        if self._proc is None:
            proc = await self._launch()
            if self._closed:  # stopped while it started: it must not outlive aclose()
                await _kill(proc)
                raise CoverageWorkerError("the coverage worker was stopped while it started")
            self._proc = proc
        return self._proc

    async def _launch(self) -> asyncio.subprocess.Process:
        self._launches += 1
        try:
            proc = await asyncio.create_subprocess_exec(
                *self.command, stdin=asyncio.subprocess.PIPE, stdout=asyncio.subprocess.PIPE
            )
        except OSError as exc:
            raise CoverageWorkerError(
                f"could not start the coverage worker ({' '.join(self.command)}): {exc}; check"
                " that the daemon's Python and its venv are intact"
            ) from None
        try:
            reply = await asyncio.wait_for(_exchange(proc, WARM_UP_REQUEST), self.start_timeout_s)
        except BaseException as exc:
            if isinstance(exc, _WorkerExitedError):  # it is exiting: let it, for its status
                with contextlib.suppress(TimeoutError):
                    await asyncio.wait_for(proc.wait(), 1.0)
            await _kill(proc)
            if isinstance(exc, _WorkerExitedError):
                raise CoverageWorkerError(
                    f"a new coverage worker process (pid {proc.pid}) died while starting"
                    f" (exit status {proc.returncode}; its error is in the daemon's log);"
                    " another one is started for the next computation"
                ) from None
            if isinstance(exc, TimeoutError):
                raise CoverageWorkerError(
                    f"a new coverage worker process (pid {proc.pid}) did not answer its"
                    f" warm-up within {self.start_timeout_s:g} s and was killed; another one"
                    " is started for the next computation"
                ) from None
            if isinstance(exc, wire.WireError):
                raise CoverageProtocolError(
                    f"a new coverage worker process (pid {proc.pid}) answered its warm-up"
                    f" with bytes that are not the protocol ({exc}); it was killed"
                ) from None
            raise
        if isinstance(reply, str):
            await _kill(proc)
            raise CoverageWorkerError(f"the coverage worker's warm-up failed: {reply}")
        return proc

    async def compute(self, request: CoverageRequest, timeout_s: float) -> CoverageResult:
        """ν̄ of ``request`` from the worker, within ``timeout_s`` of the worker starting it."""
        async with self._lock:
            proc = await self._ensure_started()
            try:
                reply = await asyncio.wait_for(_exchange(proc, request), timeout_s)
            except _WorkerExitedError:
                await self._replace(proc, "died during the computation")
                raise CoverageWorkerError(
                    "the coverage worker process died during the computation; a new one was started"
                ) from None
            except TimeoutError:
                await self._replace(proc, f"overran {timeout_s:g} s")
                raise CoverageTimeoutError(
                    f"the coverage computation took longer than {timeout_s:g} s; the worker was"
                    " killed and replaced (raise coverage.timeout_s if episodes are this large)"
                ) from None
            except wire.WireError as exc:
                await self._replace(proc, "sent a garbled reply")
                raise CoverageProtocolError(
                    f"the coverage worker's reply is not the protocol ({exc}); the worker was"
                    " killed and replaced"
                ) from None
            except asyncio.CancelledError:
                self._proc = None  # its reply would come to the next request: drop the worker
                await _kill(proc)
                raise
        if isinstance(reply, str):
            raise CoverageComputationError(f"the coverage computation failed: {reply}")
        return reply

    async def _replace(self, broken: asyncio.subprocess.Process, why: str) -> None:
        """Kill ``broken`` and start its replacement (or leave that to the next computation)."""
        self._proc = None
        await _kill(broken)
        if self._closed:
            return
        try:
            replacement = await self._launch()
        except CoverageWorkerError as exc:
            log.warning("coverage worker %s %s; its replacement failed: %s", broken.pid, why, exc)
            return
        if self._closed:  # stopped while the replacement started
            await _kill(replacement)
            return
        self._proc = replacement
        log.warning(
            "coverage worker %s %s: replaced by %s (restart %d)",
            broken.pid,
            why,
            self._proc.pid,
            self.restarts,
        )

    async def aclose(self) -> None:
        """Stop the worker (end of its stdin); one still computing after a short grace is killed."""
        self._closed = True
        proc, self._proc = self._proc, None
        if proc is None:
            return
        if proc.stdin is not None:
            proc.stdin.close()
        try:
            await asyncio.wait_for(proc.wait(), self.shutdown_grace_s)
        except TimeoutError:
            await _kill(proc)


async def _exchange(
    proc: asyncio.subprocess.Process, request: CoverageRequest
) -> CoverageResult | str:
    """Send ``request`` to the worker and read its reply (or raise: it exited, or garbled)."""
    assert proc.stdin is not None and proc.stdout is not None
    if proc.stdin.is_closing():  # the loop saw its pipe close: writing would raise (uvloop)
        raise _WorkerExitedError("its stdin pipe is closed")
    try:
        proc.stdin.write(wire.encode_request(request))
        await proc.stdin.drain()
        header = await proc.stdout.readexactly(wire.HEADER.size)
        kind, length = wire.parse_header(header, wire.REPLIES)
        payload = await proc.stdout.readexactly(length)
    except (asyncio.IncompleteReadError, ConnectionError) as exc:
        raise _WorkerExitedError(str(exc)) from None
    return wire.decode_reply(kind, payload)


async def _kill(proc: asyncio.subprocess.Process) -> None:
    """SIGKILL ``proc`` (if it still runs) and reap it."""
    with contextlib.suppress(ProcessLookupError):
        proc.kill()
    await proc.wait()
