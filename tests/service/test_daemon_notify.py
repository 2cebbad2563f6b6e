"""``alice run`` speaks the systemd notify protocol to a real unix datagram socket."""

from __future__ import annotations

import os
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import pytest

pytestmark = [pytest.mark.slow, pytest.mark.timeout(120)]


def receive_until(sock: socket.socket, wanted: str, timeout_s: float) -> list[str]:
    """Datagrams received until one contains ``wanted`` (or the time is up)."""
    got: list[str] = []
    deadline_s = time.monotonic() + timeout_s
    while time.monotonic() < deadline_s:
        sock.settimeout(max(0.01, deadline_s - time.monotonic()))
        try:
            got.append(sock.recv(4096).decode())
        except TimeoutError:
            break
        if wanted in got[-1]:
            break
    return got


def test_ready_watchdog_and_stopping(tmp_path: Path) -> None:
    address = str(tmp_path / "notify.sock")
    sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
    sock.bind(address)
    env = {k: v for k, v in os.environ.items() if not k.startswith("ALICE_")}
    env.update(
        NOTIFY_SOCKET=address,
        WATCHDOG_USEC="1000000",  # pings every 0.5 s while the servo cycle keeps its deadline
        ALICE_API__PORT="0",
        ALICE_TELEMETRY__ENABLED="false",
        ALICE_STORE__DIRECTORY=str(tmp_path / "state"),
    )
    proc = subprocess.Popen(
        [sys.executable, "-m", "alice", "run", "--sim"],
        env=env,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.PIPE,
    )
    try:
        before_ready = receive_until(sock, "READY=1", 40)
        assert any("READY=1" in m for m in before_ready), before_ready
        after_ready = receive_until(sock, "WATCHDOG=1", 10)
        assert any("WATCHDOG=1" in m for m in after_ready), after_ready
        proc.send_signal(signal.SIGTERM)
        stopping = receive_until(sock, "STOPPING=1", 20)
        assert any("STOPPING=1" in m for m in stopping), stopping
        assert proc.wait(timeout=30) == 0
    finally:
        if proc.poll() is None:
            proc.kill()
        assert proc.stderr is not None
        proc.stderr.close()
        sock.close()
