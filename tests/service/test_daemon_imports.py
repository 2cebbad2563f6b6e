"""What the running daemon's processes have imported: a lean tree on the robot.

``alice run --sim`` runs as a real process tree: the daemon, its API child and its coverage
worker (one plain process, ``python -m alice.service.coverage_worker``: no multiprocessing
fork server, no resource tracker). Each process of it is asked for its ``sys.modules``
while it runs: a ``sitecustomize`` module, put on ``PYTHONPATH`` by this test only, makes
every Python of the tree write ``sorted(sys.modules)`` to ``<dir>/<pid>.modules`` on SIGUSR2
(Python runs ``sitecustomize`` at start-up, before the program; nothing in alice knows
about it).

Issue 24: the daemon imports none of fastapi, starlette, scipy, matplotlib, rich, mcap or
foxglove, nor multiprocessing's pool, fork server or resource tracker; the coverage worker
only what ν̄ needs (numpy and the rough-set code: no pydantic, OpenCV, Zenoh, web stack or
multiprocessing); the API process only the API (no numpy, OpenCV, Zenoh, scipy or
matplotlib: a template upload loads OpenCV and numpy on first use).
"""

from __future__ import annotations

import os
import signal
import socket
import subprocess
import sys
import time
from collections.abc import Iterator
from pathlib import Path

import pytest

from tests.api_answers import api_answers

pytestmark = [pytest.mark.slow, pytest.mark.timeout(180)]

DUMP_VAR = "ALICE_TEST_MODULES_DIR"  # no "__": not a setting (alice.service.settings)
HOOK = f'''
import os, signal, sys

_dir = os.environ.get("{DUMP_VAR}")


def _dump(_signum, _frame):
    path = os.path.join(_dir, f"{{os.getpid()}}.modules")
    with open(path + ".part", "w", encoding="utf-8") as f:
        f.write("\\n".join(sorted(sys.modules)))
    os.replace(path + ".part", path)


if _dir:
    signal.signal(signal.SIGUSR2, _dump)
'''

NEVER_IN_DAEMON = (
    "fastapi",
    "starlette",
    "scipy",
    "matplotlib",
    "rich",
    "mcap",
    "foxglove",
    # the coverage worker is a plain process: no ProcessPoolExecutor and what it brings
    "concurrent.futures.process",
    "multiprocessing.forkserver",
    "multiprocessing.resource_tracker",
)
NEVER_IN_COVERAGE = (
    *NEVER_IN_DAEMON,
    "multiprocessing",
    "uvicorn",
    "pydantic",
    "pydantic_core",
    "cv2",
    "zenoh",
    "alice.service.daemon",
    "alice.api",
)
NEVER_IN_API = ("numpy", "scipy", "matplotlib", "rich", "mcap", "foxglove", "cv2", "zenoh")


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def imported(modules: set[str], packages: tuple[str, ...]) -> list[str]:
    """The modules of ``modules`` that are ``packages`` or inside one of them."""
    return sorted(m for m in modules if any(m == p or m.startswith(p + ".") for p in packages))


def ppid(pid: int) -> int:
    stat = Path(f"/proc/{pid}/stat").read_text(encoding="ascii")
    return int(stat.rpartition(")")[2].split()[1])


def cmdline(pid: int) -> str:
    return Path(f"/proc/{pid}/cmdline").read_bytes().replace(b"\0", b" ").decode()


def descendants(root: int) -> Iterator[int]:
    for entry in os.listdir("/proc"):
        if not entry.isdigit():
            continue
        pid = int(entry)
        try:
            chain = pid
            while chain > 1:
                chain = ppid(chain)
                if chain == root:
                    yield pid
                    break
        except (OSError, IndexError, ValueError):
            continue  # the process ended while we looked


def roles(root: int) -> dict[str, list[int]]:
    """The daemon's processes by what they are (named from their command lines)."""
    found: dict[str, list[int]] = {"daemon": [root]}
    for pid in descendants(root):
        try:
            words, parent_words = cmdline(pid), cmdline(ppid(pid))
        except OSError:
            continue
        if "alice.api.child" in words:
            role = "api"
        elif "alice.service.coverage_worker" in words:
            role = "coverage worker"
        elif "multiprocessing.resource_tracker" in words:
            role = "resource tracker"
        elif "multiprocessing.forkserver" in words:
            # a worker forked by the server keeps the server's command line
            server = "multiprocessing.forkserver" in parent_words
            role = "forked coverage worker" if server else "fork server"
        else:
            role = words
        found.setdefault(role, []).append(pid)
    return found


def modules_of(pid: int, dump_dir: Path, timeout_s: float = 20.0) -> set[str]:
    """``sys.modules`` of the running process ``pid`` (SIGUSR2, re-sent until it answers)."""
    path = dump_dir / f"{pid}.modules"
    deadline_s = time.monotonic() + timeout_s
    while time.monotonic() < deadline_s:
        os.kill(pid, signal.SIGUSR2)
        for _ in range(20):
            if path.exists():
                return set(path.read_text(encoding="utf-8").split("\n"))
            time.sleep(0.05)
    raise AssertionError(f"process {pid} ({cmdline(pid)}) never wrote its modules")


@pytest.fixture(scope="module")
def running_daemon(tmp_path_factory: pytest.TempPathFactory) -> Iterator[tuple[int, Path]]:
    """One ``alice run --sim`` for the module's tests: (its pid, where the dumps go)."""
    tmp_path = tmp_path_factory.mktemp("daemon")
    hook_dir, dump_dir = tmp_path / "hook", tmp_path / "modules"
    hook_dir.mkdir()
    dump_dir.mkdir()
    (hook_dir / "sitecustomize.py").write_text(HOOK, encoding="utf-8")
    notify_path = tmp_path / "notify.sock"
    notify = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
    notify.bind(str(notify_path))
    env = {k: v for k, v in os.environ.items() if not k.startswith("ALICE_")}
    port = free_port()
    env.update(
        PYTHONPATH=os.pathsep.join([str(hook_dir), *filter(None, [env.get("PYTHONPATH")])]),
        NOTIFY_SOCKET=str(notify_path),
        ALICE_API__PORT=str(port),
        ALICE_TELEMETRY__ZENOH__LISTEN=f'["tcp/127.0.0.1:{free_port()}"]',
        ALICE_STORE__DIRECTORY=str(tmp_path / "state"),
    )
    env[DUMP_VAR] = str(dump_dir)
    proc = subprocess.Popen(
        [sys.executable, "-m", "alice", "run", "--sim"],
        env=env,
        stdin=subprocess.DEVNULL,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.PIPE,
    )
    try:
        deadline_s = time.monotonic() + 60
        ready = False
        while not ready and time.monotonic() < deadline_s and proc.poll() is None:
            notify.settimeout(0.5)
            try:
                ready = "READY=1" in notify.recv(4096).decode().split("\n")
            except TimeoutError:
                continue
        assert ready, f"no READY=1 from the daemon (exit {proc.poll()})"
        # READY comes once the API's socket listens; its process may still be importing.
        # Its modules are read once it serves: any answer to a request sent now says so.
        api_answers(port)
        yield proc.pid, dump_dir
    finally:
        if proc.poll() is None:
            proc.send_signal(signal.SIGTERM)
        try:
            proc.wait(30)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()
        assert proc.stderr is not None
        proc.stderr.close()
        notify.close()


def tree_of(root: int) -> dict[str, list[int]]:
    """The tree once its coverage worker and API child are up (both start before READY;
    the fixture waited until the API child served)."""
    deadline_s = time.monotonic() + 20
    found = roles(root)
    while not ("coverage worker" in found and "api" in found) and time.monotonic() < deadline_s:
        time.sleep(0.2)
        found = roles(root)
    return found


@pytest.fixture(scope="module")
def tree(running_daemon: tuple[int, Path]) -> dict[str, list[int]]:
    return tree_of(running_daemon[0])


def test_the_tree_is_the_daemon_one_coverage_worker_and_one_api_process(
    tree: dict[str, list[int]],
) -> None:
    # mutant: [coverage] start_method defaults to "forkserver" again -> a fork server, a
    # forked worker and a resource tracker appear -> fails
    assert sorted(tree) == ["api", "coverage worker", "daemon"], tree
    assert len(tree["coverage worker"]) == 1, tree
    assert len(tree["api"]) == 1, tree
    assert "fork server" not in tree and "resource tracker" not in tree, tree
    worker = tree["coverage worker"][0]
    assert ppid(worker) == tree["daemon"][0]  # the daemon's own child, nothing in between
    assert Path(f"/proc/{worker}/comm").read_text(encoding="ascii").strip() == "alice-coverage"


def test_the_daemon_imports_no_web_stack_plots_or_monitor(
    running_daemon: tuple[int, Path],
) -> None:
    root, dump_dir = running_daemon
    daemon = modules_of(root, dump_dir)
    # the dump is the daemon's own: the control stack is there
    assert {"alice.service.daemon", "cv2", "zenoh", "numpy"} <= daemon
    assert imported(daemon, NEVER_IN_DAEMON) == []


def test_the_coverage_worker_imports_only_what_nu_bar_needs(
    running_daemon: tuple[int, Path], tree: dict[str, list[int]]
) -> None:
    assert "coverage worker" in tree, tree
    modules = modules_of(tree["coverage worker"][0], running_daemon[1])
    assert {"numpy", "alice.learning.rough_sets"} <= modules
    assert imported(modules, NEVER_IN_COVERAGE) == []


def test_the_api_process_imports_only_the_api(
    running_daemon: tuple[int, Path], tree: dict[str, list[int]]
) -> None:
    assert "api" in tree, tree
    api = modules_of(tree["api"][0], running_daemon[1])
    assert {"alice.api.app", "uvicorn"} <= api
    assert imported(api, NEVER_IN_API) == []
