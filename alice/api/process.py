"""The control API in a process of its own (``[api] isolation = "process"``, the default).

The daemon binds the listening socket (a port in use fails before READY), then
:class:`ApiProcess` starts ``python -m alice.api.child`` — a fresh interpreter (fork + exec,
never a bare fork of the threaded daemon) that inherits the socket and one end of a unix
socket pair, receives its settings and token over the pair, lowers its own priority
(``[api] process_nice``), builds the same FastAPI app (``create_app``, ``build_server``) over
an ``alice.api.ipc.RemoteControl`` and serves. The daemon's end of the pair is read on the
control loop by an ``alice.api.ipc.ControlEndpoint``: only the child parses HTTP.

The daemon does not wait for the child to serve (:meth:`ApiProcess.launch`): READY comes
once the socket listens, and a client that connects meanwhile waits in the backlog (2048)
until the child accepts — answered a little later, never refused. A child that ends before
it served, or has not served ``start_timeout_s`` (60 s) after it started, is logged (with
the hint that ``[api] isolation = "thread"`` serves from inside the daemon), shown on
``/health`` and replaced like any other.

Supervision, all on the control loop and never waiting on the child: when the pair closes
(the child exited or was killed), the exit is reaped, logged and shown on ``/health``
(component ``api``) and in the telemetry health record, and a new child is started after a
back-off (0.5 s doubling to 30 s, back to 0.5 s after a minute of service; the first
replacement of a hung child starts at once, its silence was the wait). At shutdown
:meth:`ApiProcess.stop` sends SIGTERM (uvicorn's graceful shutdown), waits, then SIGKILL.
A child that has said hello but then sends nothing, not even the ping its event loop sends
every ``alice.api.ipc.PING_S``, for ``hung_after_s`` (1.5 s: stopped with SIGSTOP, or its
loop blocked) is SIGKILLed at once and replaced like a dead one; the listening socket stays
the daemon's, so clients reconnect to the same port, and ``/health`` counts the hangs.
If the daemon dies, the child dies with it (``PR_SET_PDEATHSIG``, and a parent watch).
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import os
import signal
import socket
import subprocess
import sys
import time
from dataclasses import dataclass
from typing import Any

from alice.api.access import ApiToken
from alice.api.ipc import (
    HUNG_AFTER_S,
    BadRequestError,
    ChildHungError,
    ControlEndpoint,
    encode_frame,
)
from alice.api.models import ApiSettings
from alice.backoff import Backoff
from alice.control import ComponentHealth, Metric, MetricKind, RobotControl

log = logging.getLogger(__name__)

RESTART_MIN_S = 0.5
RESTART_MAX_S = 30.0
RESET_AFTER_S = 60.0  # a child that served this long starts the back-off afresh
START_TIMEOUT_S = 60.0  # a child that has not said hello by then is killed and replaced
_REAP_GRACE_S = 2.0
_NEVER_SERVED_HINT = (
    ' (see its lines above; if no process ever serves, set [api] isolation = "thread" to'
    " serve the API inside the daemon)"
)
_POLL_S = 0.05


@dataclass(frozen=True)
class ChildConfig:
    """What the daemon sends its API child first, over the pair (never on its command line
    or in its environment, where other users could read the token)."""

    settings: ApiSettings
    token: ApiToken
    parent_pid: int

    def frame(self) -> bytes:
        settings = self.settings.model_dump(mode="json", exclude={"token"})
        token = {
            "value": self.token.value,
            "source": self.token.source,
            "generated": self.token.generated,
        }
        return encode_frame(
            {"config": {"settings": settings, "token": token, "parent_pid": self.parent_pid}}
        )

    @classmethod
    def from_wire(cls, head: dict[str, Any]) -> ChildConfig:
        config = head["config"]
        token = config["token"]
        return cls(
            ApiSettings.model_validate(config["settings"]),
            ApiToken(str(token["value"]), str(token["source"]), bool(token["generated"])),
            int(config["parent_pid"]),
        )


def exit_text(returncode: int | None) -> str:
    """How a child ended, for a log line and ``/health``."""
    if returncode is None:
        return "is still running"
    if returncode < 0:
        try:
            return f"was killed by {signal.Signals(-returncode).name}"
        except ValueError:
            return f"was killed by signal {-returncode}"
    return f"exited with status {returncode}"


class ApiProcess:
    """Starts, watches, restarts and stops the API child (see the module docstring)."""

    def __init__(
        self,
        control: RobotControl,
        settings: ApiSettings,
        token: ApiToken,
        listen: socket.socket,
        *,
        restart_min_s: float = RESTART_MIN_S,
        restart_max_s: float = RESTART_MAX_S,
        hung_after_s: float = HUNG_AFTER_S,
        start_timeout_s: float = START_TIMEOUT_S,
    ) -> None:
        self.settings = settings
        self.token = token
        self.listen = listen
        side = settings.max_template_px
        self.endpoint = ControlEndpoint(
            control,
            max_blob_bytes=side * side * 3,
            extra_metrics=self.metrics,
            hung_after_s=hung_after_s,
        )
        self.restart_min_s = restart_min_s
        self.restart_max_s = restart_max_s
        self.start_timeout_s = start_timeout_s
        self.ever_served = False
        self.pid: int | None = None
        self.restarts = 0
        self.hangs = 0  # children killed for silence (stopped, or their loop blocked)
        self._hung_last = False  # the child that just ended was killed for silence
        self.last_hang = ""
        self.serving = False
        self.detail = "not started"
        self.last_exit = ""  # how the previous child ended, shown until the next one does
        self._proc: subprocess.Popen[bytes] | None = None
        self._session: asyncio.Task[None] | None = None
        self._hello: asyncio.Future[int] | None = None
        self._hello_timer: asyncio.TimerHandle | None = None
        self._start_failure = ""  # why the child that just ended never served
        self._started_at = 0.0
        self._stopping = False
        self._stop_event: asyncio.Event | None = None

    # ------------------------------------------------------------------ read-outs
    def component(self) -> ComponentHealth:
        """The ``api`` entry of ``/health`` and of the telemetry health record."""
        return ComponentHealth(ok=self.serving, detail=self.detail)

    def metrics(self) -> list[Metric]:
        return [
            Metric(
                "alice_api_process_up",
                "1 while the API process serves",
                MetricKind.GAUGE,
                1.0 if self.serving else 0.0,
            ),
            Metric(
                "alice_api_process_restarts_total",
                "API processes started after one ended",
                MetricKind.COUNTER,
                float(self.restarts),
            ),
            Metric(
                "alice_api_process_hangs_total",
                "API processes killed because they fell silent (stopped or blocked)",
                MetricKind.COUNTER,
                float(self.hangs),
            ),
            Metric(
                "alice_api_calls_late_total",
                "API requests the control loop reached after the API stopped waiting",
                MetricKind.COUNTER,
                float(self.endpoint.late),
            ),
        ]

    # ------------------------------------------------------------------ life cycle
    def launch(self) -> None:
        """Start the first child and return at once: :meth:`run` watches it from here on.

        The listening socket is already bound, so a client that connects before the child
        accepts waits in its backlog and is answered once the child serves; a child that
        ends before it served (or does not serve within ``start_timeout_s``) is logged,
        shown on ``/health`` and replaced like any other."""
        self._stop_event = asyncio.Event()
        self._spawn()

    def _spawn(self) -> None:
        ours, theirs = socket.socketpair(socket.AF_UNIX, socket.SOCK_STREAM)
        try:
            fds = (self.listen.fileno(), theirs.fileno())
            command = [
                sys.executable,
                "-m",
                "alice.api.child",
                "--listen-fd",
                str(fds[0]),
                "--channel-fd",
                str(fds[1]),
            ]
            # From the daemon's main thread: PR_SET_PDEATHSIG fires when the *thread* that
            # started the child ends, and this one lives as long as the daemon.
            proc = subprocess.Popen(command, pass_fds=fds, stdin=subprocess.DEVNULL)
        except BaseException:
            ours.close()
            raise
        finally:
            theirs.close()
        ours.sendall(ChildConfig(self.settings, self.token, os.getpid()).frame())
        ours.setblocking(False)
        self._proc, self.pid = proc, proc.pid
        self._started_at = time.monotonic()
        self.serving = False
        self.detail = f"starting process {proc.pid}, {self.restarts} restarts"
        loop = asyncio.get_running_loop()
        self._hello = loop.create_future()
        self._hello_timer = loop.call_later(self.start_timeout_s, self._hello_overdue, proc)
        self._session = loop.create_task(self._serve(ours), name="api-channel")

    def _hello_overdue(self, proc: subprocess.Popen[bytes]) -> None:
        """SIGKILL a child that has not served ``start_timeout_s`` after it was started."""
        if proc is not self._proc or proc.poll() is not None:
            return
        self._start_failure = f"did not serve within {self.start_timeout_s:g} s"
        log.error("control API: process %s %s; killing it", proc.pid, self._start_failure)
        with contextlib.suppress(ProcessLookupError):
            proc.kill()

    async def _serve(self, sock: socket.socket) -> None:
        reader, writer = await asyncio.open_unix_connection(sock=sock)
        try:
            await self.endpoint.serve(reader, writer, self._on_hello)
        except ChildHungError as exc:
            self._kill_hung(str(exc))
        finally:
            self.serving = False
            writer.close()

    def _kill_hung(self, why: str) -> None:
        """SIGKILL a child that fell silent; :meth:`run` then reaps and replaces it."""
        self.hangs += 1
        self._hung_last = True
        self.last_hang = f"; {self.hangs} hung, the last one (process {self.pid}) {why}"
        self.serving = False
        self.detail = f"hung: process {self.pid} {why}; killing it"
        log.error("control API: process %s %s; killing it", self.pid, why)
        proc = self._proc
        with contextlib.suppress(ProcessLookupError):
            if proc is not None and proc.poll() is None:
                proc.kill()

    def _on_hello(self, pid: int) -> None:
        if self._hello_timer is not None:
            self._hello_timer.cancel()
        self.serving = True
        self.ever_served = True
        self.detail = (
            f"process {self.pid}, {self.restarts} restarts{self.last_exit}{self.last_hang}"
        )
        if self._hello is not None and not self._hello.done():
            self._hello.set_result(pid)
        if self.restarts:
            log.info("control API: process %s serves again", self.pid)

    async def run(self) -> None:
        """Watch the child and start a new one whenever it ends, until :meth:`stop`."""
        backoff = Backoff(self.restart_min_s, self.restart_max_s)
        recent_hangs = 0  # children killed for silence since the back-off was last reset
        while not self._stopping:
            session = self._session
            if session is not None:
                try:
                    await session
                except BadRequestError as exc:
                    log.error("control API process %s sent %s; stopping it", self.pid, exc)
                except Exception:  # never let the API's supervision end the task group
                    log.exception("control API channel to process %s failed", self.pid)
                await self._reap()
            if self._stopping:
                break
            if time.monotonic() - self._started_at >= RESET_AFTER_S:
                backoff.reset()  # it served long enough: a new failure starts afresh
                recent_hangs = 0
            # a hung child was already waited for (hung_after_s): the first one's replacement
            # starts at once; children that keep hanging (or dying) back off as usual
            hung_first = self._hung_last and recent_hangs == 0
            recent_hangs += self._hung_last
            self._hung_last = False
            backoff_s = 0.0 if hung_first else backoff.delay_s
            how = self._how_it_ended()
            self.last_exit = f" (the last one, process {self.pid}, {how})"
            self.detail = f"down: process {self.pid} {how}; restarting in {backoff_s:g} s"
            log.error(
                "control API: process %s %s; starting another in %g s%s",
                self.pid,
                how,
                backoff_s,
                "" if self.ever_served else _NEVER_SERVED_HINT,
            )
            assert self._stop_event is not None
            if backoff_s > 0.0:
                with contextlib.suppress(TimeoutError):
                    await asyncio.wait_for(self._stop_event.wait(), backoff_s)
            if self._stopping:
                break
            backoff.double()
            self.restarts += 1
            try:
                self._spawn()
            except Exception as exc:  # logged and retried: never the task group's end
                log.error("control API: cannot start a process: %s", exc)
                self._session = None
                self._started_at = time.monotonic()
        self.endpoint.close()

    def _how_it_ended(self) -> str:
        """The exit of the child that just ended, and whether it ended before it served."""
        if self._hello_timer is not None:
            self._hello_timer.cancel()
        proc = self._proc
        how = exit_text(proc.returncode if proc is not None else None)
        if self._hello is not None and not self._hello.done():
            why, self._start_failure = self._start_failure, ""
            how = f"{why}: it {how}" if why else f"{how} before it served"
        return how

    async def _reap(self) -> None:
        """Wait (polling, never blocking the loop) for the child to exit; SIGKILL it after
        ``_REAP_GRACE_S``."""
        proc = self._proc
        if proc is None:
            return
        deadline = time.monotonic() + _REAP_GRACE_S
        while proc.poll() is None and time.monotonic() < deadline:
            await asyncio.sleep(_POLL_S)
        if proc.poll() is None:
            log.error("control API: process %s did not exit; killing it", proc.pid)
            with contextlib.suppress(ProcessLookupError):
                proc.kill()
            while proc.poll() is None:
                await asyncio.sleep(_POLL_S)

    async def stop(self, timeout_s: float) -> None:
        """SIGTERM the child (uvicorn finishes what it is answering), SIGKILL after
        ``timeout_s``; no restart follows."""
        self._stopping = True
        if self._stop_event is not None:
            self._stop_event.set()
        proc = self._proc
        if proc is None:
            return
        if proc.poll() is None:
            with contextlib.suppress(ProcessLookupError):
                proc.send_signal(signal.SIGTERM)
        deadline = time.monotonic() + timeout_s
        while proc.poll() is None and time.monotonic() < deadline:
            await asyncio.sleep(_POLL_S)
        if proc.poll() is None:
            log.error(
                "control API: process %s did not stop in %g s; killing it", proc.pid, timeout_s
            )
            with contextlib.suppress(ProcessLookupError):
                proc.kill()
            while proc.poll() is None:
                await asyncio.sleep(_POLL_S)
        self.serving = False
        self.detail = f"stopped: process {proc.pid} {exit_text(proc.returncode)}"
        if self._session is not None:
            with contextlib.suppress(asyncio.CancelledError, Exception):
                await asyncio.wait_for(self._session, 1.0)
