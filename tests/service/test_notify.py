"""sd_notify against real unix datagram sockets (path and abstract namespace)."""

from __future__ import annotations

import os
import socket
import subprocess
import sys
from collections.abc import Iterator
from pathlib import Path

import pytest

from alice.errors import ConfigError
from alice.service.notify import (
    SystemdNotifier,
    WatchdogPinger,
    socket_address,
    watchdog_interval_s,
)


@pytest.fixture
def path_socket(tmp_path: Path) -> Iterator[tuple[str, socket.socket]]:
    path = str(tmp_path / "notify.sock")
    sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
    sock.bind(path)
    sock.settimeout(5.0)
    yield path, sock
    sock.close()


@pytest.fixture
def abstract_socket() -> Iterator[tuple[str, socket.socket]]:
    name = f"alice-test-notify-{os.getpid()}-{id(object())}"
    sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
    sock.bind(b"\0" + name.encode())
    sock.settimeout(5.0)
    yield "@" + name, sock
    sock.close()


def test_each_message_arrives_as_one_datagram_on_a_path_socket(
    path_socket: tuple[str, socket.socket],
) -> None:
    path, sock = path_socket
    notifier = SystemdNotifier(path)
    assert notifier.enabled
    assert notifier.ready("devices up")
    assert notifier.status("tracking")
    assert notifier.watchdog()
    assert notifier.stopping()
    received = [sock.recv(4096) for _ in range(4)]
    assert received == [
        b"READY=1\nSTATUS=devices up",
        b"STATUS=tracking",
        b"WATCHDOG=1",
        b"STOPPING=1",
    ]
    notifier.close()


def test_abstract_namespace_socket(abstract_socket: tuple[str, socket.socket]) -> None:
    name, sock = abstract_socket
    notifier = SystemdNotifier.from_environ({"NOTIFY_SOCKET": name})
    assert notifier.ready()
    assert sock.recv(4096) == b"READY=1"
    notifier.close()


def test_status_text_is_kept_on_one_line(path_socket: tuple[str, socket.socket]) -> None:
    path, sock = path_socket
    # A newline would start a new assignment (an injection); it is folded into a space.
    SystemdNotifier(path).status("camera\nREADY=1  lost")
    assert sock.recv(4096) == b"STATUS=camera READY=1 lost"


def test_bytes_match_what_systemd_notify_sends(path_socket: tuple[str, socket.socket]) -> None:
    path, sock = path_socket
    # systemd's own client is the independent reference for the wire format.
    subprocess.run(
        ["systemd-notify", "--no-block", "--ready", "--status=hello robot"],
        env={"NOTIFY_SOCKET": path, "PATH": os.environ.get("PATH", "")},
        check=False,
        capture_output=True,
        timeout=10,
    )
    reference = sock.recv(4096)
    SystemdNotifier(path).ready("hello robot")
    assert sock.recv(4096) == reference


def test_a_child_process_finds_the_socket_in_its_environment(
    path_socket: tuple[str, socket.socket],
) -> None:
    path, sock = path_socket
    code = (
        "from alice.service.notify import SystemdNotifier\nSystemdNotifier.from_environ().ready()\n"
    )
    env = {**os.environ, "NOTIFY_SOCKET": path}
    subprocess.run([sys.executable, "-c", code], env=env, check=True, timeout=30)
    assert sock.recv(4096) == b"READY=1"


def test_without_notify_socket_everything_is_a_quiet_no_op() -> None:
    notifier = SystemdNotifier.from_environ({})
    assert not notifier.enabled
    assert notifier.ready("x") and notifier.watchdog() and notifier.stopping()
    assert notifier.failures == 0


def test_a_vanished_socket_is_counted_not_raised(tmp_path: Path) -> None:
    notifier = SystemdNotifier(str(tmp_path / "gone.sock"))
    assert notifier.watchdog() is False
    assert notifier.watchdog() is False
    assert notifier.failures == 2


def test_socket_address_forms() -> None:
    assert socket_address("/run/systemd/notify") == "/run/systemd/notify"
    assert socket_address("@abc") == b"\0abc"
    with pytest.raises(ConfigError, match="absolute path"):
        socket_address("relative/notify")


def test_watchdog_interval_is_a_quarter_of_watchdog_usec() -> None:
    assert watchdog_interval_s({}) is None
    assert watchdog_interval_s({"WATCHDOG_USEC": "2000000"}) == pytest.approx(0.5)
    # 30 s WatchdogSec → ping every 7.5 s
    env = {"WATCHDOG_USEC": "30000000", "WATCHDOG_PID": "4242"}
    assert watchdog_interval_s(env, pid=4242) == pytest.approx(7.5)
    assert watchdog_interval_s(env, pid=4243) is None  # the watchdog is another process's


@pytest.mark.parametrize("bad", ["", "abc", "-5", "0", "1.5"])
def test_malformed_watchdog_usec_is_a_config_error(bad: str) -> None:
    with pytest.raises(ConfigError, match="WATCHDOG_USEC"):
        watchdog_interval_s({"WATCHDOG_USEC": bad})


def test_malformed_watchdog_pid_is_a_config_error() -> None:
    with pytest.raises(ConfigError, match="WATCHDOG_PID"):
        watchdog_interval_s({"WATCHDOG_USEC": "1000000", "WATCHDOG_PID": "me"})


def test_pinger_pings_at_the_interval_only_while_on_time(
    path_socket: tuple[str, socket.socket],
) -> None:
    path, sock = path_socket
    pinger = WatchdogPinger(SystemdNotifier(path), interval_s=1.0)
    # A 20 ms cycle for 3.5 s; deadlines missed from t = 1.5 s to t = 2.8 s.
    sent_at: list[float] = []
    for i in range(175):
        now_s = i * 0.02
        on_time = not (1.5 <= now_s < 2.8)
        if pinger.tick(now_s, on_time):
            sent_at.append(round(now_s, 2))
    # Expected by hand: 0.0, 1.0, then nothing while late, then the first on-time tick
    # (2.8) because more than 1 s has passed since 1.0, then nothing before 3.8.
    assert sent_at == [0.0, 1.0, 2.8]
    sock.settimeout(1.0)
    assert [sock.recv(64) for _ in range(3)] == [b"WATCHDOG=1"] * 3


def test_pinger_is_off_without_a_watchdog_or_socket() -> None:
    assert not WatchdogPinger(SystemdNotifier("/nonexistent.sock"), None).tick(0.0, True)
    assert not WatchdogPinger(SystemdNotifier(None), 1.0).tick(0.0, True)
    with pytest.raises(ConfigError, match=r"watchdog interval must be > 0 s, found 0\.0"):
        WatchdogPinger(SystemdNotifier(None), 0.0)
