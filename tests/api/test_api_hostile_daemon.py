"""Hostile clients against the real daemon: ``alice run --sim`` as a process, real sockets.

* an unauthenticated multipart upload is refused (401) on its headers alone: the client
  sends the headers, with a ``Content-Length``, and then only waits;
* slowloris connections (silent, or sending a header byte now and then) are closed by the
  server once ``[api] header_timeout_s`` has passed — bound: that timeout plus
  ``MARGIN_S``, for a loaded 2-core machine;
* with every connection slot held by such clients, and every request slot by MJPEG
  viewers, an authenticated ``POST /servos/park`` and ``GET /health`` still get through.
"""

from __future__ import annotations

import os
import re
import signal
import socket
import subprocess
import sys
import threading
import time
from collections.abc import Iterator
from dataclasses import dataclass, field

import httpx
import pytest

from tests.api_answers import api_answers

pytestmark = [pytest.mark.slow, pytest.mark.timeout(180)]

TOKEN = "hostile-token-0123456789abcdef"
AUTH = {"Authorization": f"Bearer {TOKEN}"}
READY = re.compile(r"control API\s+http://127\.0\.0\.1:(\d+)")
HEADER_TIMEOUT_S = 1.5
MARGIN_S = 2.0  # scheduling on a shared, loaded 2-core VM; the timer itself is exact
MAX_CONNECTIONS = 16
PER_PEER = 4
IN_FLIGHT = 2


@dataclass
class Daemon:
    port: int
    proc: subprocess.Popen[str]
    log: list[str] = field(default_factory=list)

    @property
    def url(self) -> str:
        return f"http://127.0.0.1:{self.port}"


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


@pytest.fixture(scope="module")
def daemon(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Daemon]:
    tmp = tmp_path_factory.mktemp("hostile")
    config = tmp / "alice.toml"
    config.write_text(
        f"""
[api]
port = {free_port()}
header_timeout_s = {HEADER_TIMEOUT_S}
max_connections = {MAX_CONNECTIONS}
max_connections_per_peer = {PER_PEER}
max_requests_in_flight = {IN_FLIGHT}
max_stream_clients = {IN_FLIGHT}
[telemetry]
enabled = false
[store]
directory = "{tmp / "state"}"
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
    log: list[str] = []
    threading.Thread(target=lambda: log.extend(proc.stdout or ()), daemon=True).start()
    deadline = time.monotonic() + 60
    port = 0
    while not port:
        assert proc.poll() is None, "daemon exited early:\n" + "".join(log)
        assert time.monotonic() < deadline, "daemon did not start:\n" + "".join(log)
        for line in list(log):
            if match := READY.search(line):
                port = int(match.group(1))
                api_answers(port)  # READY does not wait for the API process
        time.sleep(0.05)
    yield Daemon(port, proc, log)
    proc.send_signal(signal.SIGTERM)
    try:
        assert proc.wait(timeout=30) == 0, "".join(log[-40:])
    finally:
        if proc.poll() is None:
            proc.kill()
    assert not any("Traceback" in line for line in log), "".join(log)


def connect(port: int, source: str) -> socket.socket:
    sock = socket.create_connection(("127.0.0.1", port), timeout=10, source_address=(source, 0))
    sock.settimeout(10)
    return sock


def answer_of(sock: socket.socket) -> bytes:
    """Everything the server sends until it closes (or 10 s pass)."""
    data = b""
    while chunk := sock.recv(65536):
        data += chunk
    return data


def test_an_unauthenticated_upload_is_refused_before_its_body_is_sent(daemon: Daemon) -> None:
    with connect(daemon.port, "127.0.0.1") as sock:
        sock.sendall(
            b"POST /template HTTP/1.1\r\nHost: 127.0.0.1\r\n"
            b"Content-Type: multipart/form-data; boundary=xyz\r\n"
            b"Content-Length: 500000\r\n\r\n"  # ... and not one byte of those 500 000
        )
        answer = answer_of(sock)  # read until the server closes its side
    assert answer.startswith(b"HTTP/1.1 401 "), answer
    assert b'www-authenticate: Bearer realm="alice"' in answer
    assert b"Authorization: Bearer <token>" in answer  # the answer says what to send
    assert b"connection: close" in answer  # the unread body will not be parsed later
    metrics = httpx.get(f"{daemon.url}/metrics", timeout=10).text
    assert re.search(
        r'alice_api_requests_total\{code="401",method="POST",route="/template"\}', metrics
    )


def slow_client(port: int, source: str, dribble: bool) -> tuple[float, bytes]:
    """Open a connection, send a never-ending header (or nothing); (seconds open, answer)."""
    with connect(port, source) as sock:
        t0 = time.monotonic()
        if dribble:
            sock.sendall(b"GET /status HTTP/1.1\r\nHost: 127.0.0.1\r\nX-Slow: ")
        data = b""
        sock.settimeout(0.4)
        while time.monotonic() - t0 < HEADER_TIMEOUT_S + MARGIN_S + 5:
            try:
                chunk = sock.recv(65536)
            except TimeoutError:
                if dribble:
                    with_error = False
                    try:
                        sock.sendall(b"x")  # one byte more of the header, never its end
                    except OSError:
                        with_error = True
                    if with_error:
                        break
                continue
            except OSError:
                break
            if not chunk:
                break
            data += chunk
        return time.monotonic() - t0, data


def test_slowloris_connections_are_closed_after_the_header_timeout(daemon: Daemon) -> None:
    results: list[tuple[bool, float, bytes]] = []

    def one(i: int) -> None:
        source = f"127.0.0.{20 + i % 3}"  # 3 addresses × 4: within the per-peer cap
        seconds, data = slow_client(daemon.port, source, dribble=i % 2 == 0)
        results.append((i % 2 == 0, seconds, data))

    threads = [threading.Thread(target=one, args=(i,)) for i in range(12)]
    for thread in threads:
        thread.start()
    for thread in threads:
        thread.join()
    assert len(results) == 12
    for dribbled, seconds, data in results:
        assert HEADER_TIMEOUT_S - 0.2 <= seconds <= HEADER_TIMEOUT_S + MARGIN_S, (dribbled, seconds)
        if dribbled:  # something had arrived: told why
            assert data.startswith(b"HTTP/1.1 408 "), data
            assert b"header_timeout_s" in data
        else:
            assert data == b""  # nothing had arrived: just closed


def test_park_and_health_get_through_while_every_slot_is_held(daemon: Daemon) -> None:
    stop = threading.Event()
    held = threading.Semaphore(0)

    def hog(source: str) -> None:  # keeps re-opening slowloris connections until told to stop
        while not stop.is_set():
            try:
                with connect(daemon.port, source) as sock:
                    sock.sendall(b"GET /status HTTP/1.1\r\nHost: 127.0.0.1\r\n")
                    held.release()
                    sock.settimeout(0.2)
                    while not stop.is_set():
                        try:
                            if not sock.recv(4096):
                                break
                        except TimeoutError:
                            continue
            except OSError:
                time.sleep(0.05)

    sources = [f"127.0.0.{30 + i // PER_PEER}" for i in range(MAX_CONNECTIONS)]
    hogs = [threading.Thread(target=hog, args=(s,), daemon=True) for s in sources]
    for thread in hogs:
        thread.start()
    for _ in range(MAX_CONNECTIONS):
        assert held.acquire(timeout=10), "the hostile connections could not all be opened"
    time.sleep(0.2)  # older than MIN_HEAD_AGE_S: stalled connections, as slowloris keeps them
    with httpx.Client(base_url=daemon.url, timeout=10) as viewer:
        streams = [viewer.stream("GET", "/stream.mjpg") for _ in range(IN_FLIGHT)]
        for stream in streams:  # every request slot is now busy for as long as they last
            assert stream.__enter__().status_code == 200
        try:
            fresh = {"Connection": "close"}
            with httpx.Client(base_url=daemon.url, timeout=10) as operator:
                status = operator.get("/status", headers=fresh)
                assert status.status_code == 503, status.text  # no reserve for plain reads
                assert "max_requests_in_flight" in status.json()["detail"]
                for _ in range(3):
                    park = operator.post("/servos/park", headers=AUTH | fresh)
                    assert park.status_code == 202, park.text
                    health = operator.get("/health", headers=fresh)
                    assert health.status_code in (200, 503), health.text
                    assert "components" in health.json()  # the health answer, not "busy"
        finally:
            for stream in streams:
                stream.__exit__(None, None, None)
    stop.set()
    for thread in hogs:
        thread.join(timeout=10)
    metrics = httpx.get(f"{daemon.url}/metrics", timeout=10).text
    reclaimed = re.search(
        r'alice_api_connection_events_total\{reason="reclaimed_head"\} (\d+)', metrics
    )
    assert reclaimed and int(reclaimed.group(1)) > 0  # the cap was reached: slots were reclaimed
    assert httpx.post(f"{daemon.url}/servos/centre", headers=AUTH, timeout=10).status_code == 202
