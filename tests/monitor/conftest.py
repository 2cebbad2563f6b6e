"""Real ``alice run --sim`` robots and ``alice monitor`` processes for the station tests.

``SimRobot`` starts the daemon with its own robot id, API port, Zenoh endpoints and store
(``ALICE_<SECTION>__<KEY>`` variables), in its own process group so that its coverage worker
goes with it at teardown; it is ready when it has printed its control API URL (at READY)
and the API answers.
"""

from __future__ import annotations

import contextlib
import json
import os
import re
import signal
import socket
import subprocess
import sys
import threading
import time
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import TypeVar

import pytest

from tests.api_answers import api_answers

READY_RE = re.compile(r"control API\s+http://127\.0\.0\.1:(\d+)")
START_TIMEOUT_S = 60.0  # the VM is shared and noisy
TOKEN = "station-token-0123456789abcdef"
T = TypeVar("T")


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def wait_until(probe: Callable[[], T | None], timeout_s: float, what: str) -> T:
    deadline_s = time.monotonic() + timeout_s
    while True:
        value = probe()
        if value:
            return value
        if time.monotonic() > deadline_s:
            raise AssertionError(f"timed out after {timeout_s:g} s waiting for {what}")
        time.sleep(0.05)


class Lines:
    """A process's output stream, collected line by line on a thread."""

    def __init__(self, stream: object) -> None:
        self.lines: list[str] = []
        self._lock = threading.Lock()
        self._thread = threading.Thread(target=self._read, args=(stream,), daemon=True)
        self._thread.start()

    def _read(self, stream: object) -> None:
        for line in stream:  # type: ignore[attr-defined]
            with self._lock:
                self.lines.append(line)

    def text(self) -> str:
        with self._lock:
            return "".join(self.lines)

    def snapshot(self) -> list[str]:
        with self._lock:
            return list(self.lines)


class SimRobot:
    """``python -m alice run --sim`` with settings from the environment."""

    def __init__(self, tmp: Path, robot_id: str, zenoh: dict[str, object], **extra: str) -> None:
        self.robot_id = robot_id
        self.api_port = free_port()
        listen = zenoh.get("listen")
        self.zenoh_endpoint = str(listen[0]) if isinstance(listen, list) and listen else ""
        env = {k: v for k, v in os.environ.items() if not k.startswith("ALICE_")}
        env.update(
            {
                "ALICE_API_TOKEN": TOKEN,
                "ALICE_API__PORT": str(self.api_port),
                "ALICE_TELEMETRY__ROBOT_ID": robot_id,
                "ALICE_STORE__DIRECTORY": str(tmp / f"state-{robot_id}"),
            }
        )
        for key, value in zenoh.items():
            text = value if isinstance(value, str) else json.dumps(value)  # lists as JSON
            env[f"ALICE_TELEMETRY__ZENOH__{key.upper()}"] = text
        env.update(extra)
        self.proc = subprocess.Popen(
            [sys.executable, "-m", "alice", "run", "--sim"],
            env=env,
            stdin=subprocess.DEVNULL,
            stdout=subprocess.PIPE,
            stderr=subprocess.STDOUT,
            text=True,
            start_new_session=True,
        )
        self.output = Lines(self.proc.stdout)

    def wait_ready(self) -> SimRobot:
        def ready() -> bool:
            if self.proc.poll() is not None:
                raise AssertionError(f"robot {self.robot_id} exited:\n{self.output.text()}")
            return bool(READY_RE.search(self.output.text()))

        wait_until(ready, START_TIMEOUT_S, f"robot {self.robot_id} to start")
        api_answers(self.api_port)
        return self

    @property
    def url(self) -> str:
        return f"http://127.0.0.1:{self.api_port}"

    def kill(self) -> None:
        """SIGKILL the daemon alone, as a crash would (its worker is reaped at teardown)."""
        self.proc.send_signal(signal.SIGKILL)
        self.proc.wait(10)

    def close(self) -> None:
        with contextlib.suppress(ProcessLookupError):
            os.killpg(self.proc.pid, signal.SIGKILL)  # the group we started, worker included
        self.proc.wait(10)


@pytest.fixture
def sim_robots(tmp_path: Path) -> Iterator[Callable[..., SimRobot]]:
    """A factory of started robots; all of them are killed at teardown."""
    made: list[SimRobot] = []

    def start(robot_id: str, zenoh: dict[str, object], **extra: str) -> SimRobot:
        robot = SimRobot(tmp_path, robot_id, zenoh, **extra)
        made.append(robot)
        return robot

    yield start
    for robot in made:
        robot.close()


@pytest.fixture(scope="module")
def lone_robot(tmp_path_factory: pytest.TempPathFactory) -> Iterator[SimRobot]:
    """One robot (id ``lone``) listening on its own loopback port, shared by a module;
    short episodes (t_min 100, t_max 150 steps) so episodes finish within seconds."""
    port = free_port()
    robot = SimRobot(
        tmp_path_factory.mktemp("lone"),
        "lone",
        {"listen": [f"tcp/127.0.0.1:{port}"]},
        ALICE_LEARNING__T_MIN="100",
        ALICE_LEARNING__T_MAX="150",
    )
    try:
        yield robot.wait_ready()
    finally:
        robot.close()


class Monitor:
    """``python -m alice monitor ARGS`` with stdin, stdout and stderr as pipes."""

    def __init__(self, *args: str) -> None:
        self.proc = subprocess.Popen(
            [sys.executable, "-m", "alice", "monitor", *args],
            stdin=subprocess.PIPE,
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            text=True,
        )
        self.out = Lines(self.proc.stdout)
        self.err = Lines(self.proc.stderr)

    def send(self, line: str) -> None:
        assert self.proc.stdin is not None
        self.proc.stdin.write(line + "\n")
        self.proc.stdin.flush()

    def finish(self, timeout_s: float = 60.0) -> int:
        """Wait for the exit status (the process ends by itself: ``--duration``/SIGTERM)."""
        return self.proc.wait(timeout_s)

    def stop(self) -> int:
        self.proc.send_signal(signal.SIGTERM)
        return self.finish()

    def close(self) -> None:
        if self.proc.poll() is None:
            self.proc.kill()
            self.proc.wait(10)


@pytest.fixture
def monitors() -> Iterator[Callable[..., Monitor]]:
    made: list[Monitor] = []

    def start(*args: str) -> Monitor:
        m = Monitor(*args)
        made.append(m)
        return m

    yield start
    for m in made:
        m.close()
