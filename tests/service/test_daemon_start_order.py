"""The coverage worker starts alongside the devices, and READY waits for both (issue 24).

``alice run --sim`` as a real process tree. A ``sitecustomize`` module, put on
``PYTHONPATH`` by this test only, holds the coverage worker's process (the fork server, or
any process with ``coverage`` on its command line) at its start-up until the test removes
a file, and writes ``held`` when it holds. Meanwhile the daemon's other start-up goes on:
its devices and Zenoh open (the Zenoh listen port accepts a connection), the API serves
(its start is the last step before the worker is waited for) — but no READY comes until
the worker is released.

No timing is asserted: every wait is a generous bound on something that must happen.
"""

from __future__ import annotations

import contextlib
import os
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import pytest

from tests.api_answers import api_answers
from tests.monitor.conftest import free_port, wait_until

pytestmark = [pytest.mark.slow, pytest.mark.timeout(180)]

GATE_VAR = "ALICE_TEST_COVERAGE_GATE"  # no "__": not a setting (alice.service.settings)
HOOK = f'''
import os, sys, time

_gate = os.environ.get("{GATE_VAR}")
_words = " ".join(sys.orig_argv)
if _gate and ("multiprocessing.forkserver" in _words or "coverage" in _words):
    open(os.path.join(_gate, "held"), "w").close()
    _deadline = time.monotonic() + 120
    while os.path.exists(os.path.join(_gate, "hold")) and time.monotonic() < _deadline:
        time.sleep(0.02)
'''
WAIT_S = 60.0


def accepts(port: int) -> bool:
    with contextlib.suppress(OSError), socket.create_connection(("127.0.0.1", port), 1.0):
        return True
    return False


def datagrams(sock: socket.socket) -> list[str]:
    """The notify datagrams that came so far (without waiting)."""
    got = []
    sock.setblocking(False)
    with contextlib.suppress(BlockingIOError):
        while True:
            got.append(sock.recv(4096).decode())
    return got


def test_the_devices_open_while_the_coverage_worker_starts_and_ready_waits_for_it(
    tmp_path: Path,
) -> None:
    hook, gate = tmp_path / "hook", tmp_path / "gate"
    hook.mkdir()
    gate.mkdir()
    (hook / "sitecustomize.py").write_text(HOOK, encoding="utf-8")
    (gate / "hold").touch()
    notify = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
    notify.bind(str(tmp_path / "notify.sock"))
    zenoh_port, api_port = free_port(), free_port()
    env = {k: v for k, v in os.environ.items() if not k.startswith("ALICE_")}
    env.update(
        PYTHONPATH=os.pathsep.join([str(hook), *filter(None, [env.get("PYTHONPATH")])]),
        NOTIFY_SOCKET=str(tmp_path / "notify.sock"),
        ALICE_API__PORT=str(api_port),
        ALICE_TELEMETRY__ZENOH__LISTEN=f'["tcp/127.0.0.1:{zenoh_port}"]',
        ALICE_STORE__DIRECTORY=str(tmp_path / "state"),
    )
    env[GATE_VAR] = str(gate)
    proc = subprocess.Popen(
        [sys.executable, "-m", "alice", "run", "--sim"],
        env=env,
        stdin=subprocess.DEVNULL,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
    )
    try:
        wait_until((gate / "held").exists, WAIT_S, "the coverage worker to start")
        # held at its start-up: the devices and Zenoh open all the same
        wait_until(lambda: accepts(zenoh_port), WAIT_S, "Zenoh to listen (devices opened)")
        answer = api_answers(api_port)
        assert answer.status_code in (200, 503), answer.text  # the daemon's loop answers
        assert proc.poll() is None
        assert not [d for d in datagrams(notify) if "READY=1" in d.split("\n")]
        (gate / "hold").unlink()
        notify.settimeout(WAIT_S)
        ready = False
        deadline_s = time.monotonic() + WAIT_S
        while not ready and time.monotonic() < deadline_s:
            notify.setblocking(True)
            notify.settimeout(max(0.1, deadline_s - time.monotonic()))
            with contextlib.suppress(TimeoutError):
                ready = "READY=1" in notify.recv(4096).decode().split("\n")
        assert ready, f"no READY=1 after the coverage worker was released (exit {proc.poll()})"
    finally:
        with contextlib.suppress(FileNotFoundError):
            (gate / "hold").unlink()
        if proc.poll() is None:
            proc.send_signal(signal.SIGTERM)
        try:
            proc.wait(30)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()
        notify.close()
