"""The locate thread: newest frame in, one result per located frame posted to the loop.

The camera's tap, on the camera's thread (or a capture task, for a camera without one),
offers each frame (``offer``, a C-level queue put: no lock held); the thread takes the
newest frame waiting — older ones it skips, as the newest-frame mailbox did — locates it,
and posts ``(frame, target, locate_ms)`` to the event loop with one
``call_soon_threadsafe``. Before, each frame cost the loop a task wake-up on the frame
mailbox, an executor submit, a concurrent future and its completion callback; now it costs
one callback. A locator fault is posted the same way and skips that frame only.
"""

from __future__ import annotations

import asyncio
import contextlib
import queue
import threading
import time
from collections.abc import Callable

from alice.messages import Frame, Target
from alice.threads import name_os_thread

OnLocated = Callable[[Frame, "Target | None", float], None]
OnFault = Callable[[Exception], None]

_STOP = object()


class LocateWorker:
    """One daemon thread named ``locate`` running ``locate`` on the newest offered frame."""

    def __init__(
        self,
        locate: Callable[[Frame], Target | None],
        on_located: OnLocated,
        on_fault: OnFault,
        name: str = "locate",
    ) -> None:
        self._locate = locate
        self._on_located = on_located
        self._on_fault = on_fault
        self._name = name
        self._inbox: queue.SimpleQueue[object] = queue.SimpleQueue()
        self._loop: asyncio.AbstractEventLoop | None = None
        self._thread: threading.Thread | None = None
        self.skipped = 0  # frames replaced by a newer one before the thread took them

    def start(self, loop: asyncio.AbstractEventLoop) -> None:
        """Start the thread; results are posted to ``loop``."""
        if self._thread is not None:
            raise RuntimeError("the locate worker is already running")
        self._loop = loop
        self._thread = threading.Thread(target=self._run, name=self._name, daemon=True)
        self._thread.start()

    def offer(self, frame: Frame) -> None:
        """Hand over a frame; never blocks (a frame not yet taken is replaced by this one)."""
        self._inbox.put(frame)

    def stop(self) -> None:
        """Ask the thread to end after its current frame; does not wait for it."""
        self._inbox.put(_STOP)

    def join(self, timeout_s: float | None = None) -> None:
        if self._thread is not None:
            self._thread.join(timeout_s)

    def _newest(self) -> object:
        """Block for an item, then take any newer ones; the last is the one to locate."""
        inbox = self._inbox
        item = inbox.get()
        while True:
            try:
                newer = inbox.get_nowait()
            except queue.Empty:
                return item
            if item is _STOP or newer is _STOP:
                return _STOP
            self.skipped += 1
            item = newer

    def _run(self) -> None:
        name_os_thread(self._name)
        loop = self._loop
        assert loop is not None
        while True:
            item = self._newest()
            if item is _STOP or not isinstance(item, Frame):
                return
            t0 = time.perf_counter()
            try:
                target = self._locate(item)
            except Exception as exc:  # a locator fault skips this frame, never the stage
                self._post(loop, self._on_fault, exc)
                continue
            self._post(loop, self._on_located, item, target, (time.perf_counter() - t0) * 1e3)

    @staticmethod
    def _post(
        loop: asyncio.AbstractEventLoop, callback: Callable[..., None], *args: object
    ) -> None:
        # RuntimeError: the loop closed (shutdown); the result has no one to go to.
        with contextlib.suppress(RuntimeError):
            loop.call_soon_threadsafe(callback, *args)
