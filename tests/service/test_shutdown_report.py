"""Shutdown tells the truth: ``alice run --sim`` as a real process whose store is a real,
tiny filesystem (a 1 MiB tmpfs, as in tests/faults/test_disk_full.py; the tests run as root,
as CI does) that is remounted read-only before SIGTERM.

Shown: ``/health``'s store component before the first save (nothing saved yet, no age) and
after it (the controller, its age); the final saves fail with EROFS, the daemon exits
``ExitStatus.NOT_SAVED`` and its last line names every table that was not saved and why,
and says the servos were parked. ``ShutdownReport`` itself is checked for the other outcomes.
"""

from __future__ import annotations

import errno
import os
import re
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any, TypeVar

import httpx
import pytest

from alice.service.shutdown import ExitStatus, ShutdownReport
from tests.api_answers import api_answers

pytestmark = [pytest.mark.slow, pytest.mark.timeout(150)]

TOKEN = "shutdown-token-0123456789abcdef"
AUTH = {"Authorization": f"Bearer {TOKEN}"}
READY_RE = re.compile(r"control API\s+http://127\.0\.0\.1:(\d+)")
T = TypeVar("T")


def wait_until(probe: Callable[[], T], timeout_s: float, what: str) -> T:
    deadline_s = time.monotonic() + timeout_s
    while not (value := probe()):
        if time.monotonic() > deadline_s:
            raise AssertionError(f"timed out after {timeout_s:g} s waiting for {what}")
        time.sleep(0.05)
    return value


@pytest.fixture
def small_disk(tmp_path: Path) -> Iterator[Path]:
    """A 1 MiB tmpfs at ``tmp_path / "state"``."""
    mount_point = tmp_path / "state"
    mount_point.mkdir()
    done = subprocess.run(
        ["mount", "-t", "tmpfs", "-o", "size=1m,mode=0755", "tmpfs", str(mount_point)],
        capture_output=True,
        text=True,
        check=False,
    )
    assert done.returncode == 0, (
        f"this test mounts a tmpfs and needs root (CAP_SYS_ADMIN): {done.stderr.strip()}"
    )
    try:
        yield mount_point
    finally:
        subprocess.run(["umount", "-l", str(mount_point)], check=False)


def start_daemon(tmp_path: Path, state: Path) -> tuple[subprocess.Popen[str], list[str], int]:
    config = tmp_path / "alice.toml"
    # Episodes far longer than the test: the only save before the stop is the one the test
    # asks for (POST /episode/end), so "before the first save" is a state it controls.
    config.write_text(
        f"""
[loop]
controller = "rf_q_learning"

[learning]
t_min = 1000000
t_max = 2000000

[api]
port = 0

[telemetry]
enabled = false

[store]
directory = "{state}"
""",
        encoding="utf-8",
    )
    env = {k: v for k, v in os.environ.items() if not k.startswith("ALICE_")}
    env["ALICE_API_TOKEN"] = TOKEN
    proc = subprocess.Popen(
        [sys.executable, "-m", "alice", "run", "--sim", "--config", str(config)],
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
        env=env,
    )
    lines: list[str] = []

    def collect() -> None:
        assert proc.stdout is not None
        for line in proc.stdout:
            lines.append(line)

    threading.Thread(target=collect, daemon=True).start()

    def ready() -> int | None:
        assert proc.poll() is None, "daemon exited early:\n" + "".join(lines)
        found = [m for line in list(lines) if (m := READY_RE.search(line))]
        return int(found[0].group(1)) if found else None

    port = wait_until(ready, 60, "the daemon's READY line")
    api_answers(port)  # READY does not wait for the API process: a request waits for it
    return proc, lines, port


def store_component(http: httpx.Client) -> dict[str, Any]:
    return dict(http.get("/health").json()["components"]["store"])


def test_failed_saves_at_shutdown_exit_non_zero_and_name_the_tables(
    tmp_path: Path, small_disk: Path
) -> None:
    proc, lines, port = start_daemon(tmp_path, small_disk)
    try:
        with httpx.Client(base_url=f"http://127.0.0.1:{port}", timeout=30) as http:
            before = store_component(http)
            assert before["ok"] is True and before["age_s"] is None, before
            assert before["detail"].startswith("nothing saved yet"), before
            assert "tables saved" not in before["detail"]

            assert http.post("/episode/end", headers=AUTH).status_code == 202
            after = wait_until(
                lambda: (c := store_component(http))["age_s"] is not None and c,
                30,
                "the first save on /health",
            )
            assert after["ok"] is True and 0.0 <= after["age_s"] < 30.0, after
            assert re.fullmatch(r"rf_q_learning saved \d+\.\d s ago", after["detail"]), after
            assert (small_disk / "rf_q_learning.npz").is_file()

            put = http.put("/controller", json={"name": "sarsa"}, headers=AUTH)
            assert put.status_code == 200
            subprocess.run(["mount", "-o", "remount,ro", str(small_disk)], check=True)
        proc.send_signal(signal.SIGTERM)
        code = proc.wait(timeout=30)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    time.sleep(0.2)  # the reader thread takes the last lines
    output = "".join(lines)
    assert code == ExitStatus.NOT_SAVED == 10, output[-3000:]
    last = [line for line in lines if line.strip()][-1].strip()
    erofs = os.strerror(errno.EROFS)
    assert last.startswith("alice: stopped, exit 10: servos parked; tables NOT saved: "), last
    for name in ("rf_q_learning", "sarsa"):
        assert re.search(rf"{name} \(cannot save {name} tables to [^)]*: {erofs};", last), last
    assert "tables saved:" not in last  # nothing was
    assert "\n" not in last


def test_the_report_names_each_outcome() -> None:
    clean = ShutdownReport(None, ("sarsa", "classical"), ())
    assert clean.exit_status is ExitStatus.OK
    assert clean.line() == "alice: stopped: servos parked; tables saved: sarsa, classical"

    mixed = ShutdownReport(None, ("sarsa",), (("q_learning", "disk full"),))
    assert mixed.exit_status is ExitStatus.NOT_SAVED
    assert mixed.line() == (
        "alice: stopped, exit 10: servos parked; tables saved: sarsa; "
        "tables NOT saved: q_learning (disk full)"
    )

    unparked = ShutdownReport("no answer", ("sarsa",), ())
    assert unparked.exit_status is ExitStatus.NOT_PARKED
    assert unparked.line() == (
        "alice: stopped, exit 9: servos NOT parked (no answer); tables saved: sarsa"
    )

    neither = ShutdownReport("no answer", (), (("sarsa", "read-only"),))
    assert neither.exit_status is ExitStatus.NOT_PARKED_NOT_SAVED == 11
    assert "servos NOT parked (no answer)" in neither.line()
    assert "tables NOT saved: sarsa (read-only)" in neither.line()
    assert ShutdownReport(None, (), ()).line() == "alice: stopped: servos parked; no tables to save"
