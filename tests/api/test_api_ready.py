"""READY does not wait for the API process: a request sent at READY is answered, and a
child that fails to start is reported and replaced (``alice.api.process``, issue 24).

The daemon binds the API's socket, starts the child and sends READY=1 without waiting for
the child's imports; a client that connects meanwhile waits in the listen backlog. Against
the real ``alice run --sim`` with a real notify socket and real TCP connections, the API
child is held or failed by a ``sitecustomize`` module this test alone puts on
``PYTHONPATH``: Python runs it at start-up in every interpreter of the tree, and it acts
only in the API child (``alice.api.child`` on its command line), by files in a directory:

* ``hold``: the child waits, before any of its imports, until the file is removed;
* ``fail``: the child removes the file and exits with status 3 (so only the first fails).

No timing is asserted: every wait is a generous bound on something that must happen.
"""

from __future__ import annotations

import asyncio
import contextlib
import json
import os
import re
import signal
import socket
import time
from collections.abc import Iterator
from pathlib import Path

import httpx
import pytest

from tests.monitor.conftest import TOKEN, SimRobot, wait_until

pytestmark = [pytest.mark.slow, pytest.mark.timeout(240)]

GATE_VAR = "ALICE_TEST_API_GATE"  # no "__": not a setting (alice.service.settings)
HOOK = f'''
import os, sys, time

_gate = os.environ.get("{GATE_VAR}")
if _gate and "alice.api.child" in sys.orig_argv:
    _fail = os.path.join(_gate, "fail")
    if os.path.exists(_fail):
        os.remove(_fail)
        print("test hook: this API child fails at start", file=sys.stderr, flush=True)
        os._exit(3)
    _deadline = time.monotonic() + 120
    while os.path.exists(os.path.join(_gate, "hold")) and time.monotonic() < _deadline:
        time.sleep(0.02)
'''
READY_WAIT_S = 60.0  # the daemon's own start-up on a busy VM; the held child is not in it
WAIT_S = 60.0


class Gated:
    """A sim robot whose API child the test holds or fails; READY read from its socket."""

    def __init__(
        self, tmp: Path, name: str, *, hold: bool = False, fail: bool = False, **extra: str
    ) -> None:
        self.gate = tmp / "gate"
        self.gate.mkdir()
        hook = tmp / "hook"
        hook.mkdir()
        (hook / "sitecustomize.py").write_text(HOOK, encoding="utf-8")
        if hold:
            (self.gate / "hold").touch()
        if fail:
            (self.gate / "fail").touch()
        self.notify = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
        self.notify.bind(str(tmp / "notify.sock"))
        path = os.pathsep.join([str(hook), *filter(None, [os.environ.get("PYTHONPATH")])])
        self.robot = SimRobot(
            tmp,
            name,
            {},
            PYTHONPATH=path,
            NOTIFY_SOCKET=str(tmp / "notify.sock"),
            ALICE_TELEMETRY__ENABLED="false",
            **{GATE_VAR: str(self.gate), **extra},
        )

    def wait_ready(self) -> None:
        """Until READY=1 came (AssertionError if the daemon exits or it does not come)."""
        deadline_s = time.monotonic() + READY_WAIT_S
        while time.monotonic() < deadline_s:
            if self.robot.proc.poll() is not None:
                raise AssertionError(f"the daemon exited:\n{self.robot.output.text()[-3000:]}")
            self.notify.settimeout(0.2)
            try:
                if "READY=1" in self.notify.recv(4096).decode().split("\n"):
                    return
            except TimeoutError:
                continue
        raise AssertionError(
            f"no READY=1 within {READY_WAIT_S:g} s:\n{self.robot.output.text()[-3000:]}"
        )

    def release(self) -> None:
        with contextlib.suppress(FileNotFoundError):
            (self.gate / "hold").unlink()

    def close(self) -> None:
        self.release()
        self.robot.proc.send_signal(signal.SIGTERM)
        try:
            self.robot.proc.wait(60)
        finally:
            self.robot.close()
            self.notify.close()


@pytest.fixture
def gated(tmp_path: Path) -> Iterator[list[Gated]]:
    made: list[Gated] = []
    yield made
    for robot in made:
        robot.close()


def read_response(sock: socket.socket) -> tuple[int, bytes]:
    """(status, body) of one HTTP/1.1 response with a Content-Length."""
    data = b""
    while b"\r\n\r\n" not in data:
        chunk = sock.recv(65536)
        if not chunk:
            raise AssertionError(f"the connection closed after {data!r}")
        data += chunk
    head, _, body = data.partition(b"\r\n\r\n")
    status = int(head.split(b" ", 2)[1])
    length = int(re.search(rb"(?im)^content-length:\s*(\d+)", head).group(1))  # type: ignore[union-attr]
    while len(body) < length:
        chunk = sock.recv(65536)
        if not chunk:
            break
        body += chunk
    return status, body


def test_a_request_sent_at_ready_is_answered_once_the_child_serves(
    tmp_path: Path, gated: list[Gated]
) -> None:
    robot = Gated(tmp_path, "atready", hold=True)
    gated.append(robot)
    # the child is held before its imports: READY comes all the same
    robot.wait_ready()
    assert (robot.gate / "hold").exists()
    with socket.create_connection(("127.0.0.1", robot.robot.api_port), timeout=WAIT_S) as sock:
        # connected (the daemon's socket listens): the request waits in the backlog
        request = (
            f"GET /health HTTP/1.1\r\nHost: 127.0.0.1:{robot.robot.api_port}\r\n"
            f"Authorization: Bearer {TOKEN}\r\nConnection: close\r\n\r\n"
        )
        sock.sendall(request.encode())
        robot.release()
        status, body = read_response(sock)
    assert status in (200, 503), body  # 503: a stage not yet ok, still an answer
    report = json.loads(body)
    assert report["components"]["api"]["ok"] is True, report


def test_a_child_that_fails_to_start_is_reported_and_replaced(
    tmp_path: Path, gated: list[Gated]
) -> None:
    robot = Gated(tmp_path, "failing", fail=True)
    gated.append(robot)
    robot.wait_ready()  # the daemon is up: the API is one component of it
    out = robot.robot.output
    line = wait_until(
        lambda: re.search(
            r"control API: process (\d+) exited with status 3 before it served;"
            r" starting another in [\d.]+ s \(see its lines above; if no process ever serves,"
            r' set \[api\] isolation = "thread"',
            out.text(),
        ),
        WAIT_S,
        "the daemon to log the failed start",
    )
    failed = int(line.group(1))
    assert "test hook: this API child fails at start" in out.text()

    def replacement_health() -> dict[str, object] | None:
        try:
            answer = httpx.get(f"{robot.robot.url}/health", timeout=10)
        except httpx.HTTPError:
            return None
        return dict(answer.json())

    report = wait_until(replacement_health, WAIT_S, "a new API child to serve")
    api = report["components"]["api"]  # type: ignore[index]
    assert api["ok"] is True, api
    assert (
        f"(the last one, process {failed}, exited with status 3 before it served)"
        in (api["detail"])
    ), api
    assert re.search(r"\b1 restarts\b", api["detail"]), api
    assert robot.robot.proc.poll() is None


async def test_a_child_that_does_not_serve_in_time_is_killed_and_replaced(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, caplog: pytest.LogCaptureFixture
) -> None:
    """``ApiProcess`` itself, with real children: the first is held before its imports past
    ``start_timeout_s``; it is killed, reported and replaced, and the replacement serves."""
    from typing import cast

    from pydantic import SecretStr

    from alice.api.access import resolve_token
    from alice.api.listen import bind_api_socket
    from alice.api.models import ApiSettings
    from alice.api.process import ApiProcess
    from alice.control import RobotControl

    gate, hook = tmp_path / "gate", tmp_path / "hook"
    gate.mkdir()
    hook.mkdir()
    (hook / "sitecustomize.py").write_text(HOOK, encoding="utf-8")
    (gate / "hold").touch()
    monkeypatch.setenv("PYTHONPATH", os.pathsep.join([str(hook), os.environ.get("PYTHONPATH", "")]))
    monkeypatch.setenv(GATE_VAR, str(gate))
    settings = ApiSettings(port=0, token=SecretStr(TOKEN), process_nice=0)
    listen = bind_api_socket(settings)
    # no call reaches the robot here: the children only say hello
    process = ApiProcess(
        cast(RobotControl, object()), settings, resolve_token(settings), listen, start_timeout_s=1.0
    )
    process.launch()
    first = process.pid
    watching = asyncio.create_task(process.run())
    try:
        deadline_s = time.monotonic() + WAIT_S
        killed = f"process {first} did not serve within 1 s; killing it"
        while killed not in caplog.text and time.monotonic() < deadline_s:
            await asyncio.sleep(0.02)
        assert killed in caplog.text, process.detail
        # its replacement (after a 0.5 s back-off) gets all the time it needs, and no hold
        process.start_timeout_s = WAIT_S
        (gate / "hold").unlink()
        while process.restarts == 0 and time.monotonic() < deadline_s:
            await asyncio.sleep(0.05)
        assert process.restarts == 1, process.detail
        assert "did not serve within 1 s: it was killed by SIGKILL; starting another" in (
            caplog.text
        )
        while not process.serving and time.monotonic() < deadline_s:
            await asyncio.sleep(0.05)
        assert process.serving, process.detail
        assert process.pid != first
        assert (
            f"(the last one, process {first}, did not serve within 1 s: it was killed by SIGKILL)"
            in process.component().detail
        ), process.component().detail
    finally:
        await process.stop(10)
        watching.cancel()
        with contextlib.suppress(asyncio.CancelledError):
            await watching
        listen.close()
