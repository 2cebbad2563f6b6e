"""The monitor's loops: a live robot, the fleet, and a recording played back.

Each loop moves messages from their source (Zenoh ring channels, a recording) to a
:class:`Sink` (view, recorder, frame saver, Foxglove server) and calls ``show`` a few times a
second; none of them blocks on the network for longer than one drain period.
"""

from __future__ import annotations

import math
import queue
import sys
import threading
import time
from collections.abc import Callable, Iterable
from dataclasses import dataclass, field
from typing import Any, Protocol

from alice.monitor.channels import ReceiveClock
from alice.monitor.dashboard import MonitorMessage, MonitorView, decode_sample
from alice.monitor.fleet import FleetView
from alice.monitor.record import FrameSaver
from alice.telemetry.schema import RecordKind, key_for

DRAIN_PERIOD_S = 0.02
REFRESH_HZ = 4.0


class MessageWriter(Protocol):
    def write(self, msg: MonitorMessage) -> None: ...


class MessageTaker(Protocol):
    def take(self, msg: Any) -> None: ...


@dataclass
class Sink:
    """Everything a received message goes to: the view, the recorder, the frame saver and
    the Foxglove server, each optional but the view."""

    view: MonitorView | FleetView
    recorder: MessageWriter | None = None
    saver: FrameSaver | None = None
    live: MessageTaker | None = None

    def take(self, msg: MonitorMessage) -> None:
        if self.recorder is not None:
            self.recorder.write(msg)
        saved = self.saver is not None and self.saver.save(msg) is not None
        if saved and self.saver is not None and isinstance(self.view, MonitorView):
            self.view.frames_saved = self.saver.saved
        if self.live is not None:
            self.live.take(msg)
        self.view.apply(msg)


@dataclass
class Subscriptions:
    """Ring-channel subscribers of one watch: data keys and the liveliness key."""

    data: list[Any] = field(default_factory=list)
    alive: list[Any] = field(default_factory=list)

    @classmethod
    def declare(cls, session: Any, robot: str, kinds: Iterable[str]) -> Subscriptions:
        import zenoh

        subs = cls()
        for kind in kinds:
            key = f"alice/{robot}/{kind}"
            subs.data.append(session.declare_subscriber(key, zenoh.handlers.RingChannel(1024)))
        subs.alive.append(
            session.liveliness().declare_subscriber(
                key_for(robot, RecordKind.ALIVE), zenoh.handlers.RingChannel(64), history=True
            )
        )
        return subs

    def drain(self, sink: Sink, clock: ReceiveClock) -> None:
        import zenoh

        for handler in self.alive:
            while (sample := handler.try_recv()) is not None:
                alive = sample.kind == zenoh.SampleKind.PUT
                rx = clock.now_unix_s()
                sink.take(decode_sample(str(sample.key_expr), b"", None, rx, alive=alive))
        for handler in self.data:
            while (sample := handler.try_recv()) is not None:
                attachment = sample.attachment.to_bytes() if sample.attachment is not None else None
                payload = sample.payload.to_bytes()
                rx = clock.now_unix_s()
                sink.take(decode_sample(str(sample.key_expr), payload, attachment, rx))

    def undeclare(self) -> None:
        for handler in self.data + self.alive:
            handler.undeclare()
        self.data.clear()
        self.alive.clear()


def watch(
    subs: Subscriptions,
    sink: Sink,
    clock: ReceiveClock,
    *,
    stop_s: float,
    show: Callable[[], None],
    done: Callable[[], bool] = lambda: False,
) -> None:
    """Drain into ``sink`` until ``time.monotonic() >= stop_s`` or ``done()``."""
    next_show_s = time.monotonic()
    while time.monotonic() < stop_s:
        subs.drain(sink, clock)
        if done():
            break
        if time.monotonic() >= next_show_s:
            show()
            next_show_s += 1.0 / REFRESH_HZ
        time.sleep(DRAIN_PERIOD_S)
    subs.drain(sink, clock)


class LineReader:
    """Lines typed on stdin, read on a daemon thread (the loops only poll)."""

    def __init__(self) -> None:
        self._lines: queue.SimpleQueue[str] = queue.SimpleQueue()
        self._thread = threading.Thread(target=self._read, name="monitor-stdin", daemon=True)
        self._thread.start()

    def _read(self) -> None:
        stdin = sys.stdin
        if stdin is None:
            return
        for line in stdin:
            self._lines.put(line)

    def poll(self) -> str | None:
        try:
            return self._lines.get_nowait()
        except queue.Empty:
            return None


def fleet_until_chosen(
    subs: Subscriptions,
    sink: Sink,
    clock: ReceiveClock,
    *,
    stop_s: float,
    show: Callable[[], None],
    lines: LineReader | None,
) -> str | None:
    """Run the fleet view; the robot the operator chose, or ``None`` at ``stop_s``."""
    assert isinstance(sink.view, FleetView)
    fleet = sink.view
    chosen: list[str] = []

    def answered() -> bool:
        while lines is not None and (line := lines.poll()) is not None:
            rid = fleet.choose(line)
            if rid is not None:
                chosen.append(rid)
                return True
        return False

    watch(subs, sink, clock, stop_s=stop_s, show=show, done=answered)
    return chosen[0] if chosen else None


def replay(
    messages: Iterable[MonitorMessage],
    sink: Sink,
    speed: float,
    show: Callable[[], None],
    stop_s: float = math.inf,
) -> int:
    """Feed recorded messages to ``sink``, ``speed`` × as fast as they were received
    (``speed = 0``: no pacing). Returns how many were fed."""
    start_s = time.monotonic()
    first_rx: float | None = None
    next_show_s = start_s
    fed = 0
    for msg in messages:
        if first_rx is None:
            first_rx = msg.rx_unix_s
        if speed > 0:
            due_s = start_s + (msg.rx_unix_s - first_rx) / speed
            while (now_s := time.monotonic()) < due_s:
                if now_s >= next_show_s:
                    show()
                    next_show_s += 1.0 / REFRESH_HZ
                time.sleep(min(DRAIN_PERIOD_S, due_s - now_s))
        if time.monotonic() >= stop_s:
            break
        sink.take(msg)
        fed += 1
    show()
    return fed
