"""ASGI middleware of the control API: request body limits and request counting.

:class:`BodyLimit` reads a request body up to a per-path limit before the application sees
it and answers 413 past it, so no upload (declared or chunked) can make the service buffer or
spool more than the limit. :class:`RequestCounter` counts answers by method, route template
and status code for ``/metrics`` (templates, not raw paths, so the label set stays bounded).
"""

from __future__ import annotations

import json
from collections import Counter
from collections.abc import Callable
from typing import Any

ASGIApp = Callable[..., Any]
Scope = dict[str, Any]
Message = dict[str, Any]


async def _answer(send: Callable[[Message], Any], status: int, detail: str) -> None:
    body = json.dumps({"detail": detail}).encode()
    headers = [(b"content-type", b"application/json"), (b"content-length", b"%d" % len(body))]
    headers.append((b"connection", b"close"))
    await send({"type": "http.response.start", "status": status, "headers": headers})
    await send({"type": "http.response.body", "body": body})


def _declared_length(scope: Scope) -> int | None:
    for name, value in scope.get("headers", []):
        if name == b"content-length":
            text = value.decode("latin-1").strip()
            return int(text) if text.isdigit() else -1
    return None


class BodyLimit:
    """Buffers at most ``limit_for(path)`` bytes of body; more is a 413, never read."""

    def __init__(self, app: ASGIApp, limit_for: Callable[[str], int]) -> None:
        self.app = app
        self.limit_for = limit_for

    async def __call__(
        self, scope: Scope, receive: Callable[[], Any], send: Callable[[Message], Any]
    ) -> None:
        if scope["type"] != "http":
            await self.app(scope, receive, send)
            return
        limit = self.limit_for(scope["path"])
        declared = _declared_length(scope)
        if declared == -1:
            await _answer(send, 400, "Content-Length header is not a number")
            return
        if declared is not None and declared > limit:
            await _answer(send, 413, f"request body of {declared} bytes exceeds {limit} bytes")
            return
        chunks: list[bytes] = []
        total = 0
        more = True
        while more:
            message = await receive()
            if message["type"] == "http.disconnect":
                return
            chunk = message.get("body", b"")
            total += len(chunk)
            if total > limit:
                await _answer(send, 413, f"request body exceeds {limit} bytes")
                return
            chunks.append(chunk)
            more = bool(message.get("more_body", False))
        buffered: list[Message] = [
            {"type": "http.request", "body": b"".join(chunks), "more_body": False}
        ]

        async def replay() -> Message:
            if buffered:
                return buffered.pop()
            result: Message = await receive()
            return result

        await self.app(scope, replay, send)


class RequestCounter:
    """Counts ``(method, route, status)`` of every answered HTTP request."""

    def __init__(self, app: ASGIApp, counts: Counter[tuple[str, str, int]]) -> None:
        self.app = app
        self.counts = counts

    async def __call__(
        self, scope: Scope, receive: Callable[[], Any], send: Callable[[Message], Any]
    ) -> None:
        if scope["type"] != "http":
            await self.app(scope, receive, send)
            return
        status: list[int] = []

        async def counted_send(message: Message) -> None:
            if message["type"] == "http.response.start":
                status.append(int(message["status"]))
            await send(message)

        try:
            await self.app(scope, receive, counted_send)
        finally:
            route = getattr(scope.get("route"), "path", "unmatched")
            self.counts[(scope["method"], route, status[0] if status else 0)] += 1
