"""Shared fixtures for fault injection: the REAL service, in simulation, as subprocesses.

Two processes, like on the robot:

- ``PicProcess`` — the virtual PIC (``tests/faults/pic_process.py``: ``alice.sim.VirtualPic``
  behind a real pty) in its own process, so it keeps running while the host is stopped or
  killed. It writes a JSON-lines trace of its state every 10 ms and takes fault commands
  (corrupt, drop, delay, reset, unplug) on its stdin.
- ``AliceService`` — ``python -m alice run --config FILE`` with ``[devices] pic = "serial"``
  pointed at that PIC's link and a simulated camera, the API on a free loopback port, the
  store in a temporary directory, output in log files. Helpers read ``/status``,
  ``/health`` and ``/metrics`` from the real API.

Fixtures: ``pic`` (a running ``PicProcess``), ``alice_service`` (a factory: call it with
config overrides to start a service; every service it made is killed at teardown),
``notify_socket`` (a real unix datagram ``NOTIFY_SOCKET`` recording what arrives).
"""

from __future__ import annotations

import contextlib
import itertools
import json
import os
import re
import shutil
import signal
import socket
import subprocess
import sys
import tempfile
import threading
import time
from collections.abc import Callable, Iterator, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, TypeVar

import httpx
import pytest

from tests.api_answers import api_answers

HERE = Path(__file__).resolve().parent
TOKEN = "faults-token-0123456789abcdef"
AUTH = {"Authorization": f"Bearer {TOKEN}"}
READY_RE = re.compile(r"control API\s+http://127\.0\.0\.1:(\d+)")
START_TIMEOUT_S = 60.0  # generous: the VM is shared and noisy
T = TypeVar("T")


def free_port() -> int:
    """A TCP port on 127.0.0.1 that was free a moment ago."""
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def wait_until(
    probe: Callable[[], T | None], timeout_s: float, what: str, poll_s: float = 0.02
) -> T:
    """Call ``probe`` until it returns something truthy; that value, or AssertionError."""
    deadline_s = time.monotonic() + timeout_s
    while True:
        value = probe()
        if value:
            return value
        if time.monotonic() > deadline_s:
            raise AssertionError(f"timed out after {timeout_s:g} s waiting for {what}")
        time.sleep(poll_s)


def read_json_lines(path: Path) -> list[dict[str, Any]]:
    """Every complete JSON line of ``path`` (a line being written is left out)."""
    if not path.exists():
        return []
    text = path.read_text(encoding="utf-8")
    out = []
    for line in text.splitlines(keepends=True):
        if line.endswith("\n"):
            out.append(json.loads(line))
    return out


def applied_frames(records: list[dict[str, Any]]) -> list[tuple[float, list[int]]]:
    """Every SET_TARGETS the PIC applied in a trace, with the time of its sample."""
    return [(r["t_s"], pulses) for r in records for pulses in r["applied"]]


def slew_violations(
    frames: list[tuple[float, list[int]]],
    max_slew_us: list[int],
    period_s: float = 0.020,
    slack_cycles: int = 2,
) -> list[str]:
    """Consecutive applied frames that moved a channel further than the host's slew limit
    allows in the cycles between them (a jump, or a corrupted frame taken for a good one).
    Trace samples are 10 ms apart and may bunch on a busy VM, hence ``slack_cycles``."""
    out = []
    for (t0_s, p0), (t1_s, p1) in itertools.pairwise(frames):
        cycles = max(1, round((t1_s - t0_s) / period_s)) + slack_cycles
        for channel, (a, b, limit) in enumerate(zip(p0, p1, max_slew_us, strict=True)):
            if abs(b - a) > limit * cycles:
                out.append(f"channel {channel}: {a} → {b} µs within {cycles} cycles at {t1_s:.3f}")
    return out


def _child_env(extra: Mapping[str, str] | None = None) -> dict[str, str]:
    dropped = ("ALICE_", "NOTIFY_SOCKET", "WATCHDOG_")
    env = {k: v for k, v in os.environ.items() if not k.startswith(dropped)}
    env["PYTHONUNBUFFERED"] = "1"
    env.update(extra or {})
    return env


# ---------------------------------------------------------------------------- the PIC
class PicProcess:
    """The virtual PIC in its own process; ``trace()`` is its state history."""

    def __init__(self, directory: Path, seed: int = 0) -> None:
        directory.mkdir(parents=True, exist_ok=True)
        self.link = directory / "pic"
        self.trace_path = directory / "pic-trace.jsonl"
        self.stderr_path = directory / "pic-stderr.log"
        self._stderr = self.stderr_path.open("w")
        self.proc = subprocess.Popen(
            [
                sys.executable,
                str(HERE / "pic_process.py"),
                "--link",
                str(self.link),
                "--trace",
                str(self.trace_path),
                "--seed",
                str(seed),
            ],
            stdin=subprocess.PIPE,
            stdout=subprocess.PIPE,
            stderr=self._stderr,
            env=_child_env(),
            text=True,
            bufsize=1,
        )
        first = self._readline(20.0)
        if first.strip() != str(self.link):
            raise AssertionError(f"virtual PIC did not start: {first!r}\n{self.stderr()}")

    def _readline(self, timeout_s: float) -> str:
        assert self.proc.stdout is not None
        box: list[str] = []
        reader = threading.Thread(target=lambda: box.append(self.proc.stdout.readline()))  # type: ignore[union-attr]
        reader.start()
        reader.join(timeout_s)
        if not box:
            raise AssertionError(f"virtual PIC did not answer in {timeout_s:g} s\n{self.stderr()}")
        return box[0]

    def command(self, line: str) -> None:
        """Send one fault command (``corrupt 0.01``, ``reset``, ``unplug 2``…) and wait for it."""
        assert self.proc.stdin is not None
        self.proc.stdin.write(line + "\n")
        self.proc.stdin.flush()
        answer = self._readline(10.0).strip()
        if answer != f"ok {line}":
            raise AssertionError(f"virtual PIC refused {line!r}: {answer!r}")

    def trace(self) -> list[dict[str, Any]]:
        return read_json_lines(self.trace_path)

    def latest(self) -> dict[str, Any]:
        """The newest trace sample (waits for the first one)."""
        records = wait_until(self.trace, 10.0, "the virtual PIC's first trace sample")
        return records[-1]

    def stderr(self) -> str:
        return self.stderr_path.read_text(errors="replace") if self.stderr_path.exists() else ""

    def stop(self) -> None:
        if self.proc.poll() is None:
            with contextlib.suppress(BrokenPipeError, OSError):
                assert self.proc.stdin is not None
                self.proc.stdin.write("quit\n")
                self.proc.stdin.flush()
            try:
                self.proc.wait(timeout=10)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait()
        for stream in (self.proc.stdin, self.proc.stdout):
            if stream is not None:
                with contextlib.suppress(OSError):
                    stream.close()
        self._stderr.close()


# ---------------------------------------------------------------------------- config
def _toml_value(value: Any) -> str:
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, int | float):
        return repr(value)
    if isinstance(value, str | Path):
        return json.dumps(str(value))
    if isinstance(value, list | tuple):
        return "[" + ", ".join(_toml_value(v) for v in value) + "]"
    raise TypeError(f"cannot write {value!r} as TOML")


def to_toml(tables: Mapping[str, Any], prefix: str = "") -> str:
    """Nested dicts of scalars and lists as TOML (enough for alice.toml)."""
    scalars = [f"{k} = {_toml_value(v)}" for k, v in tables.items() if not isinstance(v, Mapping)]
    out = []
    if scalars:
        out.append((f"[{prefix}]\n" if prefix else "") + "\n".join(scalars) + "\n")
    for key, value in tables.items():
        if isinstance(value, Mapping):
            out.append(to_toml(value, f"{prefix}.{key}" if prefix else key))
    return "\n".join(out)


def merged(base: Mapping[str, Any], over: Mapping[str, Any]) -> dict[str, Any]:
    out = dict(base)
    for key, value in over.items():
        if isinstance(value, Mapping) and isinstance(out.get(key), Mapping):
            out[key] = merged(out[key], value)
        else:
            out[key] = value
    return out


def base_config(pic_link: Path, state_dir: Path) -> dict[str, Any]:
    """Simulated camera, the PIC process at ``pic_link``, API on a free port, no Zenoh."""
    return {
        "devices": {"camera": "sim", "pic": "serial"},
        "servo": {"device": str(pic_link)},
        "api": {"port": 0},
        "telemetry": {"enabled": False},
        "store": {"directory": str(state_dir)},
        "loop": {"controller": "rf_q_learning"},
    }


# ---------------------------------------------------------------------------- the service
@dataclass
class AliceService:
    """``python -m alice run --config FILE`` as a subprocess, output in log files."""

    config: dict[str, Any]
    directory: Path
    env: dict[str, str] = field(default_factory=dict)
    preexec_fn: Callable[[], None] | None = None
    proc: subprocess.Popen[bytes] | None = None
    port: int | None = None
    http: httpx.Client | None = None

    @property
    def stdout_path(self) -> Path:
        return self.directory / "alice-stdout.log"

    @property
    def stderr_path(self) -> Path:
        return self.directory / "alice-stderr.log"

    def start(self, wait_ready: bool = True) -> AliceService:
        self.directory.mkdir(parents=True, exist_ok=True)
        config_path = self.directory / "alice.toml"
        config_path.write_text(to_toml(self.config), encoding="utf-8")
        env = _child_env({"ALICE_API_TOKEN": TOKEN, **self.env})
        with self.stdout_path.open("ab") as out, self.stderr_path.open("ab") as err:
            self.proc = subprocess.Popen(
                [sys.executable, "-m", "alice", "run", "--config", str(config_path)],
                stdout=out,
                stderr=err,
                stdin=subprocess.DEVNULL,
                env=env,
                preexec_fn=self.preexec_fn,  # noqa: PLW1509 (only resource limits)
                start_new_session=True,  # its own process group, like systemd's cgroup
            )
        self._started_at_log = self.stdout_path.stat().st_size if self.stdout_path.exists() else 0
        if wait_ready:
            self.wait_ready()
        return self

    def wait_ready(self, timeout_s: float = START_TIMEOUT_S) -> int:
        def ready() -> int | None:
            assert self.proc is not None
            text = self.stdout_path.read_text(errors="replace")[self._started_at_log :]
            if match := READY_RE.search(text):
                return int(match.group(1))
            if self.proc.poll() is not None:
                raise AssertionError(f"alice exited early ({self.proc.returncode}):\n{self.logs()}")
            return None

        self.port = wait_until(ready, timeout_s, "alice run to print its control API", 0.05)
        api_answers(self.port, timeout_s)  # READY does not wait for the API process
        if self.http is not None:
            self.http.close()
        self.http = httpx.Client(base_url=f"http://127.0.0.1:{self.port}", timeout=10.0)
        return self.port

    # --- the real API -------------------------------------------------------------
    def get(self, path: str) -> httpx.Response:
        assert self.http is not None, "the service is not ready"
        return self.http.get(path)

    def post(self, path: str) -> httpx.Response:
        assert self.http is not None, "the service is not ready"
        return self.http.post(path, headers=AUTH)

    def status(self) -> dict[str, Any]:
        response = self.get("/status")
        assert response.status_code == 200, response.text
        return dict(response.json())

    def health(self) -> dict[str, Any]:
        """``/health`` (200 or 503 — both carry the components)."""
        response = self.get("/health")
        assert response.status_code in (200, 503), response.text
        return dict(response.json())

    def metrics(self) -> dict[str, float]:
        """``/metrics`` as ``name{labels}`` → value."""
        response = self.get("/metrics")
        assert response.status_code == 200, response.text
        out: dict[str, float] = {}
        for line in response.text.splitlines():
            if line and not line.startswith("#"):
                name, _, value = line.rpartition(" ")
                out[name] = float(value)
        return out

    # --- the process ---------------------------------------------------------------
    @property
    def pid(self) -> int:
        assert self.proc is not None
        return self.proc.pid

    def signal(self, signum: int) -> None:
        assert self.proc is not None
        self.proc.send_signal(signum)

    def stop(self, timeout_s: float = 30.0) -> int:
        """SIGTERM and wait; the exit code (AssertionError, and a kill, on a hang)."""
        assert self.proc is not None
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGCONT)  # in case a test left it stopped
            self.proc.send_signal(signal.SIGTERM)
        try:
            code = self.proc.wait(timeout=timeout_s)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            self.proc.wait()
            raise AssertionError(f"no exit {timeout_s:g} s after SIGTERM:\n{self.logs()}") from None
        finally:
            self.kill_leftovers()
        self.close_http()
        return code

    def kill(self) -> None:
        """SIGKILL the daemon (no clean-up at all), reap it, then SIGKILL what is left of its
        process group (the coverage worker, any API child), as systemd does with the rest
        of the unit's cgroup once the main process died."""
        if self.proc is not None and self.proc.poll() is None:
            self.proc.kill()
            self.proc.wait()
        self.kill_leftovers()
        self.close_http()

    def kill_leftovers(self) -> None:
        """SIGKILL every process still in the daemon's process group (by its group id)."""
        if self.proc is not None:
            with contextlib.suppress(ProcessLookupError, PermissionError):
                os.killpg(self.proc.pid, signal.SIGKILL)

    def close_http(self) -> None:
        if self.http is not None:
            self.http.close()
            self.http = None

    def logs(self, tail_chars: int = 6000) -> str:
        err = self.stderr_path.read_text(errors="replace") if self.stderr_path.exists() else ""
        return err[-tail_chars:]


# ---------------------------------------------------------------------------- systemd
@dataclass
class NotifySocket:
    """A real ``NOTIFY_SOCKET``: every datagram with its arrival time (monotonic)."""

    path: Path
    messages: list[tuple[float, str]] = field(default_factory=list)

    def __post_init__(self) -> None:
        self._sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
        self._sock.bind(str(self.path))
        self._sock.settimeout(0.1)
        self._lock = threading.Lock()
        self._done = threading.Event()
        self._thread = threading.Thread(target=self._receive, daemon=True)
        self._thread.start()

    def _receive(self) -> None:
        while not self._done.is_set():
            try:
                data = self._sock.recv(4096)
            except TimeoutError:
                continue
            except OSError:
                return
            with self._lock:
                self.messages.append((time.monotonic(), data.decode(errors="replace")))

    def times_of(self, field_text: str) -> list[float]:
        """Arrival times of datagrams carrying ``field_text`` (e.g. ``WATCHDOG=1``)."""
        with self._lock:
            return [t for t, m in self.messages if field_text in m.split("\n")]

    def close(self) -> None:
        self._done.set()
        self._thread.join(timeout=2)
        self._sock.close()


# ---------------------------------------------------------------------------- fixtures
@pytest.fixture
def pic(tmp_path: Path) -> Iterator[PicProcess]:
    process = PicProcess(tmp_path / "pic")
    try:
        yield process
    finally:
        process.stop()


ServiceFactory = Callable[..., AliceService]


@pytest.fixture
def alice_service(tmp_path: Path, pic: PicProcess) -> Iterator[ServiceFactory]:
    """``alice_service(overrides={...}, env={...}, preexec_fn=None, wait_ready=True)``."""
    made: list[AliceService] = []
    state_dir = tmp_path / "state"

    def make(
        overrides: Mapping[str, Any] | None = None,
        env: Mapping[str, str] | None = None,
        preexec_fn: Callable[[], None] | None = None,
        wait_ready: bool = True,
    ) -> AliceService:
        config = merged(base_config(pic.link, state_dir), overrides or {})
        service = AliceService(config, tmp_path / f"alice-{len(made)}", dict(env or {}), preexec_fn)
        made.append(service)
        return service.start(wait_ready)

    try:
        yield make
    finally:
        for service in made:
            if service.proc is not None and service.proc.poll() is None:
                service.proc.send_signal(signal.SIGCONT)
            service.kill()


@pytest.fixture
def notify_socket() -> Iterator[NotifySocket]:
    # a short directory: a unix socket path must fit in 108 bytes, tmp_path may not
    directory = Path(tempfile.mkdtemp(prefix="alice-notify-"))
    sock = NotifySocket(directory / "notify.sock")
    try:
        yield sock
    finally:
        sock.close()
        shutil.rmtree(directory, ignore_errors=True)
