"""The request gate: the outermost ASGI layer, which refuses on the request head alone.

It sits ahead of everything else (the hot reads, FastAPI and its middleware) and runs, like
them, on the API server's own thread. In order:

1. **Token**: a request with any method other than GET, HEAD or OPTIONS needs
   ``Authorization: Bearer <token>``; without it the answer is 401 before one byte of the
   body is read (and the connection then discards the body, see
   ``alice.api.connections``), so an unauthenticated client cannot make the server parse a
   multipart or JSON body at all.
2. **Declared size**: a ``Content-Length`` over the path's limit is 413 at once, naming the
   limit and the setting; a malformed one is 400.
3. **Body**: read up to the limit (chunked bodies too); one byte more is 413.
4. **Multipart parts**: a multipart body with more than ``max_multipart_parts`` parts (files
   and fields together) is 413 — counted with one ``bytes.count`` of the boundary, before
   python-multipart parses anything.

Template uploads, even with the token, are taken one at a time and at most one per
``template_interval_s``: each costs the API thread ~10 ms of locator set-up and a decode, and
an operator needs one now and then; another one meanwhile is 429 on its headers.

Only then does the request reach the application, with the buffered body replayed.
"""

from __future__ import annotations

import asyncio
import ctypes
import ctypes.util
import json
import sys
import time
from collections import Counter
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

from alice.api.access import ApiToken

ASGIApp = Callable[..., Any]
Scope = dict[str, Any]
Message = dict[str, Any]

READ_METHODS = frozenset({"GET", "HEAD", "OPTIONS"})
NO_TOKEN = "missing or wrong bearer token: send 'Authorization: Bearer <token>'"
CHALLENGE = (b"www-authenticate", b'Bearer realm="alice"')


@dataclass(frozen=True, slots=True)
class GateLimits:
    """Body limits: ``template_bytes`` for ``template_path``, ``json_bytes`` elsewhere."""

    json_bytes: int
    template_bytes: int
    multipart_parts: int
    template_interval_s: float = 0.0
    template_path: str = "/template"

    def body_limit(self, path: str) -> tuple[int, str]:
        """The limit for ``path`` and the setting that sets it."""
        if path == self.template_path:
            return self.template_bytes, "[api] max_template_bytes"
        return self.json_bytes, "[api] max_json_bytes"


class MemoryTrim:
    """Hands freed heap memory back to the OS after large bodies (glibc ``malloc_trim``).

    A 1 MB upload is buffered, parsed, spooled and decoded on the API thread and a worker
    thread; glibc keeps what they freed in its per-thread arenas, so without this the
    daemon's RSS stays ~16 MiB higher after a burst of uploads (bench_attack.py). At most one
    trim per ``every_s``, on a worker thread, never on a control path.
    """

    LARGE_BYTES = 256 * 1024

    def __init__(self, every_s: float = 2.0) -> None:
        self.every_s = every_s
        self._last_s = -every_s
        self._pending = False
        libc = ctypes.util.find_library("c") if sys.platform == "linux" else None
        self._trim = getattr(ctypes.CDLL(libc), "malloc_trim", None) if libc else None
        self.trims = 0

    def after(self, body_bytes: int) -> None:
        """Note a body of ``body_bytes`` just handled; maybe schedule a trim."""
        if body_bytes >= self.LARGE_BYTES:
            self.soon()

    def soon(self) -> None:
        """Schedule a trim (at most one per ``every_s``) on a worker thread."""
        if self._trim is None or self._pending:
            return
        self._pending = True
        delay_s = max(0.0, self._last_s + self.every_s - time.monotonic())
        asyncio.get_running_loop().call_later(delay_s, self._run)

    def _run(self) -> None:
        self._last_s = time.monotonic()
        self._pending = False
        if self._trim is not None:
            self.trims += 1
            asyncio.get_running_loop().run_in_executor(None, self._trim, 0)


def _header(scope: Scope, wanted: bytes) -> bytes | None:
    for name, value in scope.get("headers", ()):
        if name == wanted:
            return bytes(value)
    return None


def _boundary(content_type: bytes) -> bytes | None:
    kind, _, params = content_type.partition(b";")
    if kind.strip().lower() != b"multipart/form-data":
        return None
    for param in params.split(b";"):
        key, _, value = param.strip().partition(b"=")
        if key.strip().lower() == b"boundary" and value.strip(b' "'):
            return value.strip(b' "')
    return None


class RequestGate:
    """See the module docstring. ``counts`` / ``failures`` are the app's request counters."""

    def __init__(
        self,
        app: ASGIApp,
        *,
        token: ApiToken,
        limits: GateLimits,
        counts: Counter[tuple[str, str, int]],
        failures: Counter[str],
        routes: frozenset[str] = frozenset(),
    ) -> None:
        self.app = app
        self.token = token
        self.limits = limits
        self.counts = counts
        self.failures = failures
        self.routes = routes
        self.memory = MemoryTrim()
        self._template_busy = False
        self._template_next_s = 0.0

    async def __call__(
        self, scope: Scope, receive: Callable[[], Any], send: Callable[[Message], Any]
    ) -> None:
        if scope["type"] != "http":
            await self.app(scope, receive, send)
            return
        method, path = scope["method"], scope["path"]
        length = _header(scope, b"content-length")
        chunked = b"chunked" in (_header(scope, b"transfer-encoding") or b"").lower()
        has_body = chunked or (length is not None and length.strip() not in (b"", b"0"))
        if method not in READ_METHODS and not self.token.matches(
            (_header(scope, b"authorization") or b"").decode("latin-1")
        ):
            self.failures["auth"] += 1
            await self._answer(scope, send, 401, NO_TOKEN, close=has_body, extra=[CHALLENGE])
            return
        if method == "POST" and path == self.limits.template_path:
            await self._one_template_at_a_time(scope, receive, send, has_body=has_body)
            return
        await self._checked(scope, receive, send, has_body=has_body)

    async def _one_template_at_a_time(
        self,
        scope: Scope,
        receive: Callable[[], Any],
        send: Callable[[Message], Any],
        *,
        has_body: bool,
    ) -> None:
        now_s = time.monotonic()
        if self._template_busy or now_s < self._template_next_s:
            wait_s = max(self._template_next_s - now_s, self.limits.template_interval_s)
            detail = (
                "another template upload is being handled or was just taken; one is accepted "
                f"per {self.limits.template_interval_s:g} s ([api] template_upload_interval_s) "
                f"— retry in {wait_s:.1f} s"
            )
            retry = (b"retry-after", b"%d" % max(1, round(wait_s)))
            await self._answer(scope, send, 429, detail, close=has_body, extra=[retry])
            return
        self._template_busy = True
        try:
            await self._checked(scope, receive, send, has_body=has_body)
        finally:
            self._template_busy = False
            self._template_next_s = time.monotonic() + self.limits.template_interval_s

    async def _checked(
        self,
        scope: Scope,
        receive: Callable[[], Any],
        send: Callable[[Message], Any],
        *,
        has_body: bool,
    ) -> None:
        """Size and part limits, then the application."""
        path = scope["path"]
        if not has_body:
            await self.app(scope, receive, send)
            return
        length = _header(scope, b"content-length")
        limit, setting = self.limits.body_limit(path)
        if length is not None:
            text = length.strip()
            if not text.isdigit():
                await self._answer(scope, send, 400, "Content-Length is not a number", close=True)
                return
            if int(text) > limit:
                detail = f"request body of {int(text)} bytes exceeds {limit} bytes ({setting})"
                await self._answer(scope, send, 413, detail, close=True)
                return
        body = await self._read(receive, limit)
        if body is None:
            return  # the client went away
        if isinstance(body, str):
            await self._answer(scope, send, 413, f"{body} ({setting})", close=True)
            return
        refusal = self._parts_refusal(scope, body)
        if refusal is not None:
            await self._answer(scope, send, 422, refusal, close=False)  # the body, not its size
            return
        replay: list[Message] = [{"type": "http.request", "body": body, "more_body": False}]

        async def replayed() -> Message:
            if replay:
                return replay.pop()
            message: Message = await receive()
            return message

        try:
            await self.app(scope, replayed, send)
        finally:
            self.memory.after(len(body))

    @staticmethod
    async def _read(receive: Callable[[], Any], limit: int) -> bytes | str | None:
        """The whole body; a str saying what was exceeded; None if the client left."""
        chunks: list[bytes] = []
        total = 0
        while True:
            message = await receive()
            if message["type"] == "http.disconnect":
                return None
            chunk = message.get("body", b"")
            total += len(chunk)
            if total > limit:
                return f"request body exceeds {limit} bytes"
            chunks.append(chunk)
            if not message.get("more_body", False):
                return b"".join(chunks)

    def _parts_refusal(self, scope: Scope, body: bytes) -> str | None:
        boundary = _boundary(_header(scope, b"content-type") or b"")
        if boundary is None:
            return None
        parts = body.count(b"--" + boundary) - 1  # the closing delimiter ends the last part
        most = self.limits.multipart_parts
        if parts <= most:
            return None
        return (
            f"multipart body has {parts} parts (files and fields); at most {most} are "
            "accepted ([api] max_multipart_parts) — send the template as the one 'file' part"
        )

    async def _answer(
        self,
        scope: Scope,
        send: Callable[[Message], Any],
        status: int,
        detail: str,
        *,
        close: bool,
        extra: list[tuple[bytes, bytes]] | None = None,
    ) -> None:
        if status == 422:  # the same shape as every other 422 (FastAPI's validation body)
            error = {"loc": ["body"], "msg": detail, "type": "value_error"}
            body = json.dumps({"detail": [error], "message": f"body: {detail}"}).encode()
        else:
            body = json.dumps({"detail": detail}).encode()
        headers = [(b"content-type", b"application/json"), (b"content-length", b"%d" % len(body))]
        headers += extra or []
        if close:  # the body was not read: the connection discards it and closes
            headers.append((b"connection", b"close"))
        await send({"type": "http.response.start", "status": status, "headers": headers})
        await send({"type": "http.response.body", "body": body})
        route = scope["path"] if scope["path"] in self.routes else "unmatched"
        self.counts[(scope["method"], route, status)] += 1
