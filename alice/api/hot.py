"""Hot read-only endpoints of the control API, answered from pre-serialised snapshots.

A monitoring client may poll ``GET /status`` or ``GET /health`` many times a second. Through
FastAPI each such request costs 0.29–0.45 ms of the event loop's CPU for the framework alone
(middleware chain, routing, dependency solving; httptools / h11 parser), before the model
is built and serialised; answered here it costs 0.16 ms (``benchmarks/bench_status.py``).
That CPU is spent on the same thread as the servo cycle.

Two pieces make those reads cheap without a second implementation of what they return:

* :class:`Snapshot` holds a read-out's JSON bytes and rebuilds them from the model at most
  once per ``max_age_s`` (one control period), or at once after :meth:`Snapshot.invalidate`.
  The FastAPI routes answer from it too, so both paths send the same bytes, and the OpenAPI
  schema still describes them.
* :class:`HotReads` wraps the whole application (outside FastAPI's middleware): an exact
  ``GET`` of a hot path from an allowed ``Host`` is answered straight from its
  snapshot and counted like any other request; everything else goes to the application. Any
  request that is not a read invalidates every snapshot as its answer starts (and again when
  it is done), so a client reads its own writes (``PUT /controller`` then ``GET /status``
  shows the switch).
"""

from __future__ import annotations

import re
import time
from collections import Counter
from collections.abc import Callable, Collection, Mapping
from dataclasses import dataclass, field
from typing import Any

from pydantic import BaseModel

ASGIApp = Callable[..., Any]
Scope = dict[str, Any]
Message = dict[str, Any]

_READS = frozenset({"GET", "HEAD", "OPTIONS"})
_JSON = (b"content-type", b"application/json")


@dataclass(frozen=True)
class Answer:
    """One serialised read-out: the HTTP status and the JSON body."""

    status: int
    body: bytes


@dataclass
class Snapshot:
    """A read-out serialised at most once per ``max_age_s``.

    ``build`` returns the model and the HTTP status it is answered with (e.g. 503 for an
    unhealthy ``/health``). ``clock`` is monotonic seconds.
    """

    build: Callable[[], tuple[BaseModel, int]]
    max_age_s: float
    clock: Callable[[], float] = time.monotonic
    _answer: Answer | None = field(default=None, init=False)
    _built_s: float = field(default=0.0, init=False)

    def answer(self) -> Answer:
        now_s = self.clock()
        if self._answer is None or now_s - self._built_s >= self.max_age_s:
            model, status = self.build()
            self._answer = Answer(status, model.model_dump_json().encode())
            self._built_s = now_s
        return self._answer

    def invalidate(self) -> None:
        self._answer = None


_HOST = re.compile(r"(\[[0-9a-f:.]+\]|[a-z0-9.\-]+)(?::[0-9]{1,5})?")


def _host(scope: Scope) -> str | None:
    """The host of the ``Host`` header without its port (``[::1]`` keeps its brackets), or
    None when there is none or it is malformed (such a request is the application's to judge)."""
    for name, value in scope.get("headers", ()):
        if name == b"host":
            match = _HOST.fullmatch(value.decode("latin-1").lower())
            return None if match is None else match[1]
    return None


class HotReads:
    """Answers exact reads of ``snapshots`` paths itself; passes every other request on.

    ``allowed_hosts`` (None: any) mirrors the application's TrustedHost policy: a read with
    another ``Host`` goes to the application, which refuses it. ``counts`` is the
    application's request counter, keyed ``(method, route, status)``.
    """

    def __init__(
        self,
        app: ASGIApp,
        snapshots: Mapping[str, Snapshot],
        counts: Counter[tuple[str, str, int]],
        allowed_hosts: Collection[str] | None = None,
    ) -> None:
        self.app = app
        self.snapshots = dict(snapshots)
        self.counts = counts
        self.allowed_hosts = None if allowed_hosts is None else frozenset(allowed_hosts)

    async def __call__(
        self, scope: Scope, receive: Callable[[], Any], send: Callable[[Message], Any]
    ) -> None:
        if scope["type"] != "http":
            await self.app(scope, receive, send)
            return
        method = scope["method"]
        snapshot = self.snapshots.get(scope["path"]) if method == "GET" else None
        if snapshot is not None and (
            self.allowed_hosts is None or _host(scope) in self.allowed_hosts
        ):
            answer = snapshot.answer()
            headers = [_JSON, (b"content-length", b"%d" % len(answer.body))]
            await send({"type": "http.response.start", "status": answer.status, "headers": headers})
            await send({"type": "http.response.body", "body": answer.body})
            self.counts[(method, scope["path"], answer.status)] += 1
            return
        if method in _READS:
            await self.app(scope, receive, send)
            return

        async def send_fresh(message: Message) -> None:
            # The intent has been posted once the answer starts: from here on a read must
            # see it, even one the client sends before this request's task has finished.
            if message["type"] == "http.response.start":
                self._invalidate()
            await send(message)

        try:
            await self.app(scope, receive, send_fresh)
        finally:
            self._invalidate()

    def _invalidate(self) -> None:
        for each in self.snapshots.values():
            each.invalidate()
