"""``python -m alice.api.child``: the control API's own process (started by
``alice.api.process.ApiProcess``, never by hand).

It inherits the daemon's listening socket (``--listen-fd``) and its end of the control
channel (``--channel-fd``), reads its settings and token from the channel, takes the nice
value ``[api] process_nice``, names itself ``alice-api`` for ``ps``/``top``, and serves the
same app as the thread design over an ``alice.api.ipc.RemoteControl`` (whose ping tells the
daemon that this process's event loop is alive). It ends on SIGTERM
(uvicorn's graceful shutdown), ignores SIGINT (a Ctrl-C in the terminal reaches the whole
process group; the daemon stops its child itself, in order), and dies with the daemon
(``PR_SET_PDEATHSIG`` = SIGKILL, and a thread that watches the parent's pid in case the
parent went before the request was made). It imports no numpy, OpenCV or Zenoh at start (a
template upload loads OpenCV and numpy on first use). The nice value is taken after its
imports, not before: on a machine busy with other work, imports at nice 10 wait behind all
of it while clients wait in the backlog (READY does not wait for this process).
"""

from __future__ import annotations

import argparse
import asyncio
import ctypes
import ctypes.util
import logging
import os
import signal
import socket
import sys
import threading
import time

import uvloop

from alice.api.app import create_app
from alice.api.ipc import FrameReader, RemoteControl
from alice.api.process import ChildConfig
from alice.api.server import build_server
from alice.journal import configure_logging
from alice.threads import name_os_thread

log = logging.getLogger("alice.api.child")

PROCESS_NAME = "alice-api"
_PR_SET_PDEATHSIG = 1
_PARENT_POLL_S = 0.25


def _die_with(parent_pid: int) -> None:
    if sys.platform == "linux":
        libc = ctypes.CDLL(ctypes.util.find_library("c"), use_errno=True)
        libc.prctl(_PR_SET_PDEATHSIG, signal.SIGKILL, 0, 0, 0)

    def watch() -> None:
        while os.getppid() == parent_pid:
            time.sleep(_PARENT_POLL_S)
        os._exit(70)  # the daemon is gone: nobody to serve for

    threading.Thread(target=watch, name="parent-watch", daemon=True).start()


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m alice.api.child")
    parser.add_argument("--listen-fd", type=int, required=True)
    parser.add_argument("--channel-fd", type=int, required=True)
    args = parser.parse_args(argv)
    name_os_thread(PROCESS_NAME)
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    configure_logging(  # <N> priority prefixes when stderr is the journal
        logging.INFO, f"%(asctime)s %(levelname)s api[{os.getpid()}] %(name)s: %(message)s"
    )
    channel = socket.socket(fileno=args.channel_fd)
    listen = socket.socket(fileno=args.listen_fd)
    channel.settimeout(30)
    head, _ = FrameReader(channel).frame()
    config = ChildConfig.from_wire(head)
    settings = config.settings
    # Linux nice is per thread: set it before any thread starts, so that all inherit it
    inherited = os.getpriority(os.PRIO_PROCESS, 0)
    if settings.process_nice > inherited:  # the value itself, as thread_nice; never lower
        os.setpriority(os.PRIO_PROCESS, 0, settings.process_nice)
    _die_with(config.parent_pid)
    if settings.switch_interval_ms > 0:
        sys.setswitchinterval(settings.switch_interval_ms / 1e3)
    server_box: list[object] = []

    def channel_closed() -> None:
        for server in server_box:
            server.should_exit = True  # type: ignore[attr-defined]

    control = RemoteControl(
        channel, max_age_s=settings.snapshot_max_age_s, on_closed=channel_closed
    )
    app = create_app(control, settings, config.token)
    server = build_server(app, settings)
    server_box.append(server)
    signal.signal(signal.SIGTERM, lambda _s, _f: setattr(server, "should_exit", True))
    listen.setblocking(False)
    app.openapi()  # before the first connection, as in the thread design
    server.config.load()

    async def serve() -> None:
        await control.start(os.getpid())  # hello, then the channel's reader and ping
        try:
            await server.serve([listen])
        finally:
            await control.aclose()

    with asyncio.Runner(loop_factory=uvloop.new_event_loop) as runner:
        runner.run(serve())
    return 0


if __name__ == "__main__":
    sys.exit(main())
