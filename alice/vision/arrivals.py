"""How a camera's own thread tells the rest of the robot that a frame arrived.

Two listeners, both optional:

* a **tap** — one callable run on the camera's thread with each new frame. The daemon's
  tap hands the frame straight to the locate thread, so a frame reaches the locator
  without the event loop waking at all (issue 11: the loop's time is the servo cycle's);
* **waiters** on the event loop (``frame_after``, ``until``) — the start-up frame, tests,
  the experiments. The loop is woken (one ``call_soon_threadsafe``) only while somebody
  waits, so a tapped camera costs the loop nothing per frame.

A tap that raises is logged once per distinct error and the camera goes on: a fault in
one stage never stops the frames.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import threading
from collections.abc import Callable
from typing import TypeVar

from alice.messages import Frame

log = logging.getLogger(__name__)

FrameTap = Callable[[Frame], None]
T = TypeVar("T")


class FrameArrivals:
    """The camera thread's ``arrived(frame)``; the loop's ``until``; the optional tap."""

    def __init__(self, name: str) -> None:
        self.name = name
        self._lock = threading.Lock()
        self._tap: FrameTap | None = None
        self._loop: asyncio.AbstractEventLoop | None = None
        self._event: asyncio.Event | None = None  # exists while the loop waits
        self._waiters = 0
        self._tap_error = ""
        self.tap_faults = 0

    def set_tap(self, tap: FrameTap | None) -> None:
        """Run ``tap(frame)`` on the camera's thread for every new frame (``None``: stop)."""
        with self._lock:
            self._tap = tap

    def arrived(self, frame: Frame) -> None:
        """Called by the camera's thread once per new frame."""
        with self._lock:
            tap, loop, event = self._tap, self._loop, self._event
        if tap is not None:
            try:
                tap(frame)
            except Exception as exc:  # the camera keeps delivering; the fault is logged
                self.tap_faults += 1
                message = f"{type(exc).__name__}: {exc}"
                if message != self._tap_error:
                    self._tap_error = message
                    log.error("%s: the frame tap failed: %s", self.name, message)
        if event is not None and loop is not None and not loop.is_closed():
            with contextlib.suppress(RuntimeError):  # the loop closed meanwhile
                loop.call_soon_threadsafe(event.set)

    async def frame_after(
        self,
        newest: Callable[[], Frame | None],
        after_seq: int,
        max_age_ms: float | None,
        timeout_ms: float | None,
        now_s: Callable[[], float],
    ) -> Frame | None:
        """On the event loop: the camera's ``newest()`` frame once its seq is past
        ``after_seq`` and it is no older than ``max_age_ms`` (by ``now_s``); ``None`` after
        ``timeout_ms``. What a camera's ``wait_frame`` waits for."""

        def fresh() -> Frame | None:
            frame = newest()
            if frame is None or frame.seq <= after_seq:
                return None
            if max_age_ms is not None and (now_s() - frame.t_s) * 1e3 > max_age_ms:
                return None
            return frame

        return await self.until(fresh, None if timeout_ms is None else timeout_ms / 1e3)

    async def until(self, ready: Callable[[], T | None], timeout_s: float | None) -> T | None:
        """On the event loop: ``ready()``'s first non-``None`` value, checked now and after
        each arrival; ``None`` if ``timeout_s`` passes first."""
        loop = asyncio.get_running_loop()
        deadline_s = None if timeout_s is None else loop.time() + timeout_s
        with self._lock:
            self._loop = loop
            self._waiters += 1
        try:
            while True:
                with self._lock:  # armed before ``ready`` looks: no arrival falls between
                    if self._event is None or self._event.is_set():
                        self._event = asyncio.Event()
                    event = self._event
                value = ready()
                if value is not None:
                    return value
                remaining_s = None if deadline_s is None else deadline_s - loop.time()
                if remaining_s is not None and remaining_s <= 0:
                    return None
                with contextlib.suppress(TimeoutError):
                    await asyncio.wait_for(event.wait(), remaining_s)
        finally:
            with self._lock:
                self._waiters -= 1
                if self._waiters == 0:
                    self._event = None  # nobody waits: the camera thread stops waking the loop
