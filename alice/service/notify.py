"""systemd's notify protocol (``sd_notify``), without libsystemd.

Under ``Type=notify`` systemd passes a unix datagram socket in ``NOTIFY_SOCKET`` (a path, or
an abstract-namespace name starting with ``@``); the service sends newline-separated
``KEY=value`` assignments to it: ``READY=1`` once the devices are up, ``STATUS=…`` for
``systemctl status``, ``WATCHDOG=1`` keep-alives and ``STOPPING=1`` on shutdown. With
``WatchdogSec=`` set, systemd also passes ``WATCHDOG_USEC`` (and ``WATCHDOG_PID``) and kills
the service if no keep-alive arrives within that time.

Outside systemd (no ``NOTIFY_SOCKET``) every call is a no-op. A send never raises and never
blocks: the keep-alive is sent from the servo cycle, which must not stall on it.
"""

from __future__ import annotations

import errno
import logging
import os
import socket
from collections.abc import Mapping

from alice.errors import ConfigError

log = logging.getLogger(__name__)

#: Fraction of ``WATCHDOG_USEC`` between keep-alives. sd_watchdog_enabled(3) advises at most
#: half; a quarter (0.75 s under ``WatchdogSec=3s``) lets one late keep-alive be told from a
#: stall long before systemd's limit (a silence over 1.5 s is already two missed pings).
PING_FRACTION = 0.25


def socket_address(notify_socket: str) -> str | bytes:
    """The ``sendto`` address for a ``NOTIFY_SOCKET`` value ('@name' → abstract b'\\0name')."""
    if notify_socket.startswith("@"):
        return b"\0" + notify_socket[1:].encode()
    if notify_socket.startswith("/"):
        return notify_socket
    raise ConfigError(
        f"NOTIFY_SOCKET must be an absolute path or start with '@', found {notify_socket!r}; "
        "it is set by systemd — unset it when running outside systemd"
    )


def watchdog_interval_s(environ: Mapping[str, str], pid: int | None = None) -> float | None:
    """How often to send ``WATCHDOG=1``, or ``None`` if the watchdog is not enabled for us.

    ``WATCHDOG_USEC`` is systemd's timeout in microseconds; we ping at a quarter of it. If
    ``WATCHDOG_PID`` names another process the watchdog is not ours.
    """
    raw_usec = environ.get("WATCHDOG_USEC")
    if raw_usec is None:
        return None
    raw_pid = environ.get("WATCHDOG_PID")
    if raw_pid is not None:
        if not raw_pid.strip().isdigit():
            raise ConfigError(f"WATCHDOG_PID must be a process id, found {raw_pid!r}")
        if int(raw_pid) != (os.getpid() if pid is None else pid):
            return None
    if not raw_usec.strip().isdigit() or int(raw_usec) == 0:
        raise ConfigError(
            f"WATCHDOG_USEC must be a positive number of microseconds, found {raw_usec!r}; "
            "check WatchdogSec= in the unit"
        )
    return int(raw_usec) * 1e-6 * PING_FRACTION


def _one_line(text: str) -> str:
    return " ".join(text.split())


class SystemdNotifier:
    """Sends notify messages to systemd; does nothing when not started by systemd."""

    def __init__(self, notify_socket: str | None) -> None:
        self._address = None if not notify_socket else socket_address(notify_socket)
        self._sock: socket.socket | None = None
        self._failures = 0

    @classmethod
    def from_environ(cls, environ: Mapping[str, str] | None = None) -> SystemdNotifier:
        """A notifier for ``NOTIFY_SOCKET`` in ``environ`` (default: ``os.environ``)."""
        env = os.environ if environ is None else environ
        return cls(env.get("NOTIFY_SOCKET"))

    @property
    def enabled(self) -> bool:
        """True when running under systemd's notify protocol."""
        return self._address is not None

    @property
    def failures(self) -> int:
        """How many sends failed (the socket went away, the buffer was full)."""
        return self._failures

    def send(self, **fields: str | int) -> bool:
        """Send ``KEY=value`` lines (keys upper-cased); True if delivered or disabled."""
        if self._address is None:
            return True
        lines = [f"{key.upper()}={_one_line(str(value))}" for key, value in fields.items()]
        payload = "\n".join(lines).encode()
        try:
            if self._sock is None:
                self._sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM | socket.SOCK_CLOEXEC)
                self._sock.setblocking(False)
            self._sock.sendto(payload, self._address)
        except OSError as exc:
            self._failures += 1
            if self._failures == 1 or exc.errno not in {errno.EAGAIN, errno.ENOBUFS}:
                log.warning("sd_notify %s failed: %s", ",".join(fields), exc)
            return False
        return True

    def ready(self, status: str | None = None) -> bool:
        """``READY=1`` (with an optional status line): the service is up."""
        return self.send(READY=1) if status is None else self.send(READY=1, STATUS=status)

    def status(self, text: str) -> bool:
        """``STATUS=…``: a one-line description shown by ``systemctl status``."""
        return self.send(STATUS=text)

    def watchdog(self) -> bool:
        """``WATCHDOG=1``: the keep-alive."""
        return self.send(WATCHDOG=1)

    def stopping(self, status: str | None = None) -> bool:
        """``STOPPING=1``: shutdown has begun."""
        return self.send(STOPPING=1) if status is None else self.send(STOPPING=1, STATUS=status)

    def close(self) -> None:
        """Release the socket (further sends reopen it)."""
        if self._sock is not None:
            self._sock.close()
            self._sock = None


class WatchdogPinger:
    """Rate-limits keep-alives and sends them only while the caller is keeping its deadlines.

    Call :meth:`tick` from the servo cycle with the cycle's monotonic time and whether the
    cycle met its deadline. A missed deadline withholds pings; if the loop stays late for
    longer than ``WatchdogSec`` systemd restarts the service, which is the point.
    """

    def __init__(self, notifier: SystemdNotifier, interval_s: float | None) -> None:
        if interval_s is not None and interval_s <= 0:
            raise ConfigError(f"watchdog interval must be > 0 s, found {interval_s}")
        self._notifier = notifier
        self._interval_s = interval_s
        self._last_ping_s: float | None = None
        self.pings = 0

    @property
    def interval_s(self) -> float | None:
        """Seconds between keep-alives, or ``None`` when the watchdog is off."""
        return self._interval_s

    def tick(self, now_s: float, on_time: bool) -> bool:
        """Ping if the watchdog is on, ``on_time`` holds and the interval has passed."""
        if self._interval_s is None or not self._notifier.enabled or not on_time:
            return False
        if self._last_ping_s is not None and now_s - self._last_ping_s < self._interval_s:
            return False
        self._last_ping_s = now_s
        self.pings += 1
        return self._notifier.watchdog()
