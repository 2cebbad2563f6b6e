"""Where the control API runs: one small protocol, a process and a thread implementation.

- :class:`ProcessApiHost` (``[api] isolation = "process"``, the default): the daemon binds
  the listening socket and ``alice.api.process.ApiProcess`` runs the HTTP server in a child
  process; what the child asks of the robot is answered on this loop, one bounded call at
  a time (``alice/api/ipc.py``).
- :class:`ThreadApiHost` (``isolation = "thread"``): the same FastAPI app served by uvicorn
  on a thread of its own with its own event loop; its calls cross to this loop
  (``alice/api/crossing.py``). ``alice.api.app`` (FastAPI, Starlette, uvicorn) is imported
  only here, when this host starts, so the daemon of the default set-up does not load
  FastAPI for it.

Either way the port is bound in :meth:`ApiHost.start`, before READY: a port in use fails the
start-up with a message naming it. The process host does not wait for its child to serve
(a second interpreter importing FastAPI and uvicorn, ~0.8 s of CPU): a request sent at READY
waits in the listen backlog until the child accepts it. The daemon runs
:meth:`ApiHost.serve` as its ``api`` task and calls :meth:`ApiHost.stop` first thing at
shutdown.
"""

from __future__ import annotations

import asyncio
import socket
import sys
from typing import TYPE_CHECKING, Protocol

from alice.api.access import ApiToken, check_bind, resolve_token
from alice.api.listen import bind_api_socket
from alice.api.models import ApiSettings
from alice.api.process import ApiProcess
from alice.control import ComponentHealth, RobotControl

if TYPE_CHECKING:
    from alice.api.server import UvicornApiServer


class ApiHost(Protocol):
    """The control API of a running daemon, wherever it is served from."""

    token: ApiToken

    @property
    def port(self) -> int:
        """The port the API listens on (bound by :meth:`start`)."""
        ...

    def component(self) -> ComponentHealth:
        """The ``api`` entry of ``/health`` and of the telemetry health record."""
        ...

    async def start(self) -> None:
        """Bind the socket and get the server going; an error says why not. A client that
        connects before the server accepts waits in the socket's backlog."""
        ...

    async def serve(self) -> None:
        """The daemon's ``api`` task: serve until :meth:`stop`."""
        ...

    async def stop(self, serving: asyncio.Task[None], timeout_s: float) -> None:
        """End the serving (the ``api`` task ``serving``) within about ``timeout_s``."""
        ...


def _bound_port(sock: socket.socket | None) -> int:
    if sock is None:
        raise RuntimeError("the control API is not started: no port bound yet")
    return int(sock.getsockname()[1])


class ProcessApiHost:
    """The API in a child process (see the module docstring)."""

    def __init__(self, robot: RobotControl, settings: ApiSettings, token: ApiToken) -> None:
        self._robot = robot
        self._settings = settings
        self.token = token
        self._socket: socket.socket | None = None
        self._process: ApiProcess | None = None

    @property
    def port(self) -> int:
        return _bound_port(self._socket)

    def component(self) -> ComponentHealth:
        if self._process is None:
            return ComponentHealth(ok=False, detail="not started")
        return self._process.component()

    async def start(self) -> None:
        self._socket = bind_api_socket(self._settings)  # a port in use fails here, before READY
        self._process = ApiProcess(self._robot, self._settings, self.token, self._socket)
        self._process.launch()  # READY need not wait for its imports: clients wait in the backlog

    async def serve(self) -> None:
        if self._process is None:
            raise RuntimeError("the control API process was never started")
        await self._process.run()

    async def stop(self, serving: asyncio.Task[None], timeout_s: float) -> None:
        if self._process is not None:
            await self._process.stop(timeout_s)
        if self._socket is not None:
            self._socket.close()  # new connections are refused, not left to queue


class ThreadApiHost:
    """The API on a thread of the daemon (see the module docstring)."""

    def __init__(self, robot: RobotControl, settings: ApiSettings, token: ApiToken) -> None:
        self._robot = robot
        self._settings = settings
        self.token = token
        self._socket: socket.socket | None = None
        self._server: UvicornApiServer | None = None

    @property
    def port(self) -> int:
        return _bound_port(self._socket)

    def component(self) -> ComponentHealth:
        return ComponentHealth(ok=True, detail='thread "api" of the daemon (isolation = thread)')

    async def start(self) -> None:
        from alice.api.app import create_app
        from alice.api.crossing import LoopCrossingControl
        from alice.api.server import build_server

        settings = self._settings
        control = LoopCrossingControl(
            self._robot, asyncio.get_running_loop(), max_age_s=settings.snapshot_max_age_s
        )
        self._server = build_server(create_app(control, settings, self.token), settings)
        self._socket = self._server.bind()  # a port in use fails here, before READY
        self._server.config.load()  # uvicorn's set-up now, not in the first servo cycles

    async def serve(self) -> None:
        if self._server is None or self._socket is None:
            raise RuntimeError("the control API server was never started")
        await self._server.serve_in_thread([self._socket])

    async def stop(self, serving: asyncio.Task[None], timeout_s: float) -> None:
        if self._server is not None:
            self._server.should_exit = True
            await asyncio.wait([serving], timeout=timeout_s)


async def start_api(robot: RobotControl, settings: ApiSettings) -> ApiHost:
    """The configured token checked against the listen address, then the API started where
    ``[api] isolation`` says."""
    token = resolve_token(settings)
    check_bind(settings.host, token)
    host: ApiHost
    if settings.isolation == "process":
        host = ProcessApiHost(robot, settings, token)
    else:
        host = ThreadApiHost(robot, settings, token)
    await host.start()
    if settings.switch_interval_ms > 0:  # how long another thread may hold the GIL
        sys.setswitchinterval(settings.switch_interval_ms / 1e3)
    return host
