"""The HTTP control API (FastAPI), served by uvicorn in a process or on a thread of its own.

``create_app(control, settings)`` builds the application over a :class:`RobotControl`;
``build_server(app, settings)`` wraps it in a uvicorn server. By default the daemon binds
the port (:func:`bind_api_socket`) and the API runs in its own process
(``alice.api.process``, ``alice.api.child``): there ``await server.serve([sock])`` serves on
the child's main thread over an ``alice.api.ipc.RemoteControl``. With ``[api] isolation =
"thread"`` the daemon runs ``await server.serve_in_thread(sockets)`` as one task of its
``TaskGroup``: uvicorn then parses HTTP on a thread of its own (uvloop), never on the control
loop, and the daemon hands it a ``alice.api.crossing.LoopCrossingControl`` so each robot call
runs on the control loop. Stop either with ``server.should_exit = True``. The server binds
its own socket unless given one (a port in use is a clear error, not ``sys.exit``) and
installs no signal handlers: the daemon (or the child) owns SIGTERM/SIGINT.

Reads (health, status, controller, params, metrics, view, stream) are open; every mutating
endpoint needs ``Authorization: Bearer <token>`` (see ``alice.api.access``), checked by the
gate (``alice.api.gate``) before any body byte is read; connection limits and timeouts are
``alice.api.connections``. The OpenAPI schema is built before the server accepts connections.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import math
import os
import socket
import sys
import threading
from collections import Counter
from collections.abc import AsyncIterator, Awaitable, Callable, Iterator, Sequence
from importlib import resources
from typing import Annotated, Any

import anyio
import uvicorn
import uvloop
from fastapi import Body, Depends, FastAPI, File, HTTPException, Request, Response
from fastapi import Path as PathParam
from fastapi.exceptions import RequestValidationError
from fastapi.openapi.docs import get_swagger_ui_html
from fastapi.responses import HTMLResponse, JSONResponse, StreamingResponse
from fastapi.security import HTTPAuthorizationCredentials, HTTPBearer
from pydantic import ValidationError
from starlette.middleware.trustedhost import TrustedHostMiddleware
from starlette.routing import Route
from starlette.staticfiles import StaticFiles
from swagger_ui_bundle import swagger_ui_path

from alice import __version__
from alice.api import prometheus
from alice.api.access import ApiToken, check_bind, is_loopback, resolve_token
from alice.api.connections import ConnectionBook, ConnectionLimits, guarded_protocol
from alice.api.gate import GateLimits, RequestGate
from alice.api.hot import HotReads, Snapshot
from alice.api.middleware import BodyLimit, RequestCounter
from alice.api.models import (
    Ack,
    ApiSettings,
    ControllerChoice,
    ControllerState,
    FrameOverlay,
    ParamsPatch,
    Problem,
    TemplateAccepted,
)
from alice.api.template_upload import TemplateRejectedError, decode_template
from alice.contract import INDEX, RECORD_NAME_PATTERN, documents
from alice.control import (
    ControlRejectedError,
    Health,
    JpegFrame,
    Metric,
    MetricKind,
    Params,
    Region,
    RobotControl,
    Status,
)
from alice.errors import ConfigError
from alice.threads import name_os_thread

log = logging.getLogger(__name__)

MJPEG_BOUNDARY = "frame"
LOOPBACK_NAMES = ("localhost", "127.0.0.1", "::1", "[::1]")
MULTIPART_OVERHEAD_BYTES = 64 * 1024
_GUARDED: dict[int | str, dict[str, Any]] = {
    401: {"model": Problem, "description": "missing or wrong bearer token"},
    409: {"model": Problem, "description": "the robot cannot do this now"},
}
# A body the server cannot parse at all (JSON that is not UTF-8, a broken multipart form) is
# answered 400 by FastAPI/Starlette before any validation; a body over the limit is 413.
_UNPARSABLE: dict[int | str, dict[str, Any]] = {
    400: {
        "model": Problem,
        "description": "the body cannot be parsed (not UTF-8, or a broken multipart form)",
    },
    413: {"model": Problem, "description": "the body is larger than the API accepts"},
}
_WITH_BODY = {**_GUARDED, **_UNPARSABLE}


class StreamGate:
    """Counts open MJPEG streams and tells them to end when the server shuts down."""

    def __init__(self, max_clients: int) -> None:
        self.max_clients = max_clients
        self.active = 0
        self.closing = False


def _unprocessable(field: Sequence[str | int], message: str) -> RequestValidationError:
    return RequestValidationError([{"loc": tuple(field), "msg": message, "type": "value_error"}])


def _validation_answer(_request: Request, exc: Exception) -> JSONResponse:
    assert isinstance(exc, RequestValidationError)
    errors = [
        {"loc": list(e.get("loc", ())), "msg": str(e.get("msg", "")), "type": e.get("type", "")}
        for e in exc.errors()
    ]
    summary = "; ".join(".".join(str(p) for p in e["loc"]) + ": " + e["msg"] for e in errors)
    return JSONResponse({"detail": errors, "message": summary}, status_code=422)


def _rejected_answer(_request: Request, exc: Exception) -> JSONResponse:
    return JSONResponse({"detail": str(exc)}, status_code=409)


_BEARER = HTTPBearer(auto_error=False, description="the robot's API token")
_NO_TOKEN = "missing or wrong bearer token: send 'Authorization: Bearer <token>'"
_CHALLENGE = {"WWW-Authenticate": 'Bearer realm="alice"'}
_READ_METHODS = frozenset({"GET", "HEAD", "OPTIONS"})


def _bearer_guard(token: ApiToken, failures: Counter[str]) -> Any:
    async def require_token(
        request: Request,
        _credentials: Annotated[HTTPAuthorizationCredentials | None, Depends(_BEARER)],
    ) -> None:
        if not token.matches(request.headers.get("authorization")):
            failures["auth"] += 1
            raise HTTPException(401, _NO_TOKEN, headers=_CHALLENGE)

    return Depends(require_token)


def _token_first(token: ApiToken, failures: Counter[str]) -> Any:
    """The 422 handler, but 401 for a mutating request without the token: FastAPI decodes a
    JSON body before it runs the route's dependencies, so an unparsable body would otherwise
    be judged (422) before the caller is (found by tests/api/test_schemathesis.py)."""

    def answer(request: Request, exc: Exception) -> JSONResponse:
        if request.method not in _READ_METHODS and not token.matches(
            request.headers.get("authorization")
        ):
            failures["auth"] += 1
            return JSONResponse({"detail": _NO_TOKEN}, status_code=401, headers=_CHALLENGE)
        return _validation_answer(request, exc)

    return answer


def _snapshots(control: RobotControl, max_age_s: float) -> dict[str, Snapshot]:
    """The hot reads, served from pre-serialised snapshots (see ``alice.api.hot``)."""

    def health() -> tuple[Health, int]:
        snapshot = control.health()
        return snapshot, 200 if snapshot.ok else 503

    return {
        "/health": Snapshot(health, max_age_s),
        "/status": Snapshot(lambda: (control.status(), 200), max_age_s),
    }


def _snapshot_response(snapshot: Snapshot) -> Response:
    answer = snapshot.answer()
    return Response(answer.body, status_code=answer.status, media_type="application/json")


def _read_routes(app: FastAPI, control: RobotControl, snapshots: dict[str, Snapshot]) -> None:
    kw: dict[str, Any] = {"tags": ["read"]}

    @app.get("/health", response_model=Health, responses={503: {"model": Health}}, **kw)
    async def health() -> Response:
        """Overall and per-stage health; 503 when something that matters is not ok."""
        return _snapshot_response(snapshots["/health"])

    @app.get("/status", response_model=Status, **kw)
    async def status() -> Response:
        """What the robot is doing now."""
        return _snapshot_response(snapshots["/status"])

    @app.get("/controller", response_model=ControllerState, **kw)
    async def get_controller() -> ControllerState:
        """The active controller and the seven that can be chosen."""
        return ControllerState(active=control.controller())

    @app.get("/params", response_model=Params, **kw)
    async def get_params() -> Params:
        """The tunable parameters in use."""
        return control.params()


def _fit_region(region: Region, status: Status) -> Region:
    """``region`` moved inside the frame (and cut to it where larger); as given while the
    frame size is not known yet (the robot then refuses what does not fit)."""
    width_px, height_px = status.frame_width_px, status.frame_height_px
    if width_px is None or height_px is None:
        return region
    w_px, h_px = min(region.w_px, width_px), min(region.h_px, height_px)
    x_px, y_px = min(region.x_px, width_px - w_px), min(region.y_px, height_px - h_px)
    return Region(x_px=x_px, y_px=y_px, w_px=w_px, h_px=h_px)


def _learning_routes(app: FastAPI, control: RobotControl, guard: Any) -> None:
    kw: dict[str, Any] = {"tags": ["control"], "dependencies": [guard], "responses": _WITH_BODY}
    conflict: dict[int | str, dict[str, Any]] = {
        409: {
            "model": Problem,
            "description": "well-formed but not applicable now: with the values it leaves "
            "alone the result breaks T_min ≤ T_max, or the decimation does not divide the "
            "camera frame, or the template does not fit the new decimation",
        }
    }

    @app.put("/controller", response_model=ControllerState, **kw)
    async def put_controller(choice: ControllerChoice) -> ControllerState:
        """Switch to another controller; each keeps its own learned tables."""
        control.select_controller(choice.chosen)
        return ControllerState(active=choice.chosen)

    patch_kw = {**kw, "responses": {**_WITH_BODY, **conflict}}

    @app.patch("/params", response_model=Params, **patch_kw)
    async def patch_params(patch: ParamsPatch) -> Params:
        """Change the parameters named; the others keep their values. Each field is checked
        against its range (422); the result as a whole (T_min ≤ T_max with the values not
        named) and against the robot (decimation must divide the frame) — 409 if not."""
        changes = patch.model_dump(exclude_unset=True)
        try:
            merged = Params.model_validate({**control.params().model_dump(), **changes})
        except ValidationError as exc:
            reasons = "; ".join(str(e["msg"]).removeprefix("Value error, ") for e in exc.errors())
            raise ControlRejectedError(reasons) from None
        return control.set_params(merged, frozenset(changes))


def _target_routes(app: FastAPI, control: RobotControl, settings: ApiSettings, guard: Any) -> None:
    kw: dict[str, Any] = {"tags": ["control"], "dependencies": [guard], "responses": _WITH_BODY}

    # What an upload must be, in the schema: JSON Schema cannot state an image's size, so the
    # description says it and ``x-image`` gives the numbers to a client (or a fuzzer).
    media_types = ["image/png", "image/jpeg"]
    image_rule: dict[str, Any] = {
        "media_types": media_types,
        "min_side_px": settings.min_template_px,
        "max_side_px": settings.max_template_px,
        "within_frame": True,
        "max_bytes": settings.max_template_bytes,
    }
    file_doc = (
        f"PNG or JPEG image of the target: each side {settings.min_template_px}–"
        f"{settings.max_template_px} px and no larger than the camera frame (GET /status "
        f"frame_width_px × frame_height_px), at most {settings.max_template_bytes} bytes; "
        "anything else is 422"
    )
    encoding = {"file": {"contentType": ", ".join(media_types)}}
    upload_extra = {"requestBody": {"content": {"multipart/form-data": {"encoding": encoding}}}}

    @app.post(
        "/template",
        response_model=TemplateAccepted,
        status_code=202,
        openapi_extra=upload_extra,
        **kw,
    )
    async def post_template(
        # a default, not ``Annotated``: these annotations are strings resolved in the
        # module's globals, where ``file_doc`` does not exist
        request: Request,
        file: bytes = File(description=file_doc, json_schema_extra={"x-image": image_rule}),
    ) -> TemplateAccepted:
        """Upload the template the locator searches for (see ``file`` for what it must be)."""
        extra = sorted(set((await request.form()).keys()) - {"file"})  # parsed once, cached
        if extra:
            raise _unprocessable(
                ("body", extra[0]), f"unexpected part {extra[0]!r}: send only the 'file' part"
            )
        status = control.status()
        max_w = min(settings.max_template_px, status.frame_width_px or settings.max_template_px)
        max_h = min(settings.max_template_px, status.frame_height_px or settings.max_template_px)
        try:
            kind, image = await asyncio.to_thread(
                decode_template, file, settings.min_template_px, max_w, max_h
            )
        except TemplateRejectedError as exc:
            raise _unprocessable(("body", "file"), str(exc)) from None
        control.set_template(image)
        return TemplateAccepted(format=kind, width_px=image.shape[1], height_px=image.shape[0])

    @app.post("/template/lock", response_model=Region, status_code=202, **kw)
    async def lock_template(region: Annotated[Region | None, Body()] = None) -> Region:
        """Take the template from the current frame: a region, or the centre by default.

        A region reaching past the frame is moved inside it (cut to the frame where larger);
        the answer is the region used."""
        if region is not None:
            region = _fit_region(region, control.status())
        return control.lock_region(region)


def _motion_routes(app: FastAPI, control: RobotControl, guard: Any) -> None:
    kw: dict[str, Any] = {"tags": ["control"], "dependencies": [guard], "responses": _GUARDED}

    @app.post("/episode/end", response_model=Ack, status_code=202, **kw)
    async def end_episode() -> Ack:
        """End the running episode now (ν̄ is recomputed from its ethogram)."""
        control.end_episode()
        return Ack(intent="end_episode")

    @app.post("/servos/centre", response_model=Ack, status_code=202, **kw)
    async def centre_servos() -> Ack:
        """Move pan and tilt to the centre of their travel."""
        control.centre_servos()
        return Ack(intent="centre_servos")

    @app.post("/servos/park", response_model=Ack, status_code=202, **kw)
    async def park_servos() -> Ack:
        """Park the servos and stop acting on targets until centred again."""
        control.park_servos()
        return Ack(intent="park_servos")


def _api_metrics(
    counts: Counter[tuple[str, str, int]],
    failures: Counter[str],
    gate: StreamGate,
    book: ConnectionBook,
) -> list[Metric]:
    samples = [
        Metric(
            "alice_api_requests_total",
            "HTTP requests answered by the control API",
            MetricKind.COUNTER,
            float(n),
            {"method": method, "route": route, "code": str(code)},
        )
        for (method, route, code), n in sorted(counts.items())
    ]
    samples.append(
        Metric(
            "alice_api_auth_failures_total",
            "requests refused for a missing or wrong token",
            MetricKind.COUNTER,
            float(failures["auth"]),
        )
    )
    samples.append(
        Metric("alice_api_stream_clients", "open MJPEG streams", MetricKind.GAUGE, gate.active)
    )
    samples.append(
        Metric("alice_api_connections", "open HTTP connections", MetricKind.GAUGE, len(book.open))
    )
    samples += [
        Metric(
            "alice_api_connection_events_total",
            "connections refused, reclaimed, timed out or closed lingering, by reason",
            MetricKind.COUNTER,
            float(n),
            {"reason": reason},
        )
        for reason, n in sorted(book.events.items())
    ]
    return samples


async def _mjpeg_parts(
    control: RobotControl, gate: StreamGate, period_s: float
) -> AsyncIterator[bytes]:
    gate.active += 1
    last_seq: int | None = None
    try:
        while not gate.closing:
            frame = control.latest_jpeg()
            if frame is not None and frame.seq != last_seq:
                last_seq = frame.seq
                head = (
                    f"--{MJPEG_BOUNDARY}\r\nContent-Type: image/jpeg\r\n"
                    f"Content-Length: {len(frame.data)}\r\n\r\n"
                ).encode()
                yield head + frame.data + b"\r\n"
            await asyncio.sleep(period_s)
    finally:
        gate.active -= 1


def _overlay(frame: JpegFrame) -> FrameOverlay:
    return FrameOverlay(
        seq=frame.seq,
        overlay_drawn=frame.overlay_drawn,
        box_px=None if frame.box_px is None else list(frame.box_px),
        target_lost=frame.target_lost,
        label=frame.label,
    )


def _view_routes(
    app: FastAPI,
    control: RobotControl,
    settings: ApiSettings,
    *,
    gate: StreamGate,
    counts: Counter[tuple[str, str, int]],
    failures: Counter[str],
    book: ConnectionBook,
) -> None:
    kw: dict[str, Any] = {"tags": ["view"]}
    page = resources.files("alice.api").joinpath("view.html").read_text(encoding="utf-8")

    @app.get("/metrics", response_class=Response, **kw)
    async def metrics() -> Response:
        """Prometheus text format: the robot's metrics and the API's own."""
        samples = [*control.metrics(), *_api_metrics(counts, failures, gate, book)]
        return Response(prometheus.render(samples), media_type=prometheus.CONTENT_TYPE)

    @app.get("/view", response_class=HTMLResponse, **kw)
    async def view() -> HTMLResponse:
        """A small live page: the annotated stream and the status."""
        return HTMLResponse(page)

    @app.get(
        "/frame.jpg",
        response_class=Response,
        responses={
            200: {"content": {"image/jpeg": {}}, "description": "header X-Alice-Overlay"},
            404: {"model": Problem, "description": "no frame yet"},
        },
        **kw,
    )
    async def frame_jpeg() -> Response:
        """The newest streamed JPEG, with its ``FrameOverlay`` as JSON in the
        ``X-Alice-Overlay`` header: one answer, so a viewer draws the box of this very frame."""
        frame = control.latest_jpeg()
        if frame is None:
            raise HTTPException(404, "no frame published yet; telemetry frames may be off")
        overlay = _overlay(frame).model_dump_json()
        headers = {"X-Alice-Overlay": overlay, "Cache-Control": "no-store"}
        return Response(frame.data, media_type="image/jpeg", headers=headers)

    @app.get(
        "/frame/overlay",
        responses={404: {"model": Problem, "description": "no frame yet"}},
        **kw,
    )
    async def frame_overlay() -> FrameOverlay:
        """The target box of the newest streamed frame, for a viewer that draws it itself.

        With ``[telemetry] forward_camera_jpeg`` the stream carries the camera's own JPEG,
        undrawn (no decode and re-encode on the robot); ``overlay_drawn`` says which it is.
        """
        frame = control.latest_jpeg()
        if frame is None:
            raise HTTPException(404, "no frame published yet; telemetry frames may be off")
        return _overlay(frame)

    @app.get(
        "/stream.mjpg",
        response_class=StreamingResponse,
        responses={
            200: {"content": {f"multipart/x-mixed-replace; boundary={MJPEG_BOUNDARY}": {}}},
            503: {"model": Problem, "description": "too many viewers"},
        },
        **kw,
    )
    async def stream() -> StreamingResponse:
        """The annotated frames as an MJPEG stream (multipart/x-mixed-replace)."""
        if gate.active >= gate.max_clients or gate.closing:
            raise HTTPException(
                503,
                f"{gate.active} viewers already watch (limit {gate.max_clients}); try later",
                headers={"Retry-After": "5"},
            )
        return StreamingResponse(
            _mjpeg_parts(control, gate, 1.0 / settings.stream_fps),
            media_type=f"multipart/x-mixed-replace; boundary={MJPEG_BOUNDARY}",
            headers={"Cache-Control": "no-store"},
        )


_HTTP_METHODS = frozenset({"GET", "HEAD", "POST", "PUT", "PATCH", "DELETE", "OPTIONS", "TRACE"})


def _allow_routes(app: FastAPI) -> None:
    """Every path answers OPTIONS (204) and every other standard method it lacks (405) with
    an ``Allow`` header naming all the methods it has: Starlette's own 405 names only those
    of the first route of the path (``GET`` on /controller, although PUT exists)."""
    methods: dict[str, set[str]] = {}
    for route in app.routes:
        if isinstance(route, Route) and route.methods:
            methods.setdefault(route.path, set()).update(route.methods)
    for path, found in methods.items():
        answer = _allow_answer(", ".join(sorted(found | {"OPTIONS"})))
        app.add_api_route(
            path, answer, methods=sorted(_HTTP_METHODS - found), include_in_schema=False
        )


def _allow_answer(allow: str) -> Callable[[Request], Awaitable[Response]]:
    async def answer(request: Request) -> Response:
        if request.method == "OPTIONS":
            return Response(status_code=204, headers={"Allow": allow})
        return JSONResponse(
            {"detail": f"{request.method} is not allowed on {request.url.path}; use {allow}"},
            status_code=405,
            headers={"Allow": allow},
        )

    return answer


def _schema_routes(app: FastAPI) -> None:
    """The contract: every record's JSON Schema as checked in (``alice.contract``), read once."""
    docs = documents()
    kw: dict[str, Any] = {"tags": ["read"], "response_class": Response}

    @app.get("/schemas", **kw)
    async def schema_index() -> Response:
        """The records of the contract: schema number, where each is sent, how often."""
        return Response(docs[INDEX], media_type="application/json")

    @app.get("/schemas/{record}", responses={404: {"model": Problem}}, **kw)
    async def schema(record: Annotated[str, PathParam(pattern=RECORD_NAME_PATTERN)]) -> Response:
        """One record's JSON Schema (draft 2020-12), e.g. ``StateRecord`` or ``Status``."""
        raw = docs.get(record) if record != INDEX else None
        if raw is None:
            raise HTTPException(
                404, f"no record {record!r} in the contract; GET /schemas lists them"
            )
        return Response(raw, media_type="application/schema+json")


DOCS_ASSETS = "/docs-assets"


def _docs_routes(app: FastAPI) -> None:
    """Swagger UI at /docs from the ``swagger-ui-bundle`` package: a robot in the field has
    no internet, and FastAPI's default page loads its script and style from a CDN."""
    app.mount(DOCS_ASSETS, StaticFiles(directory=str(swagger_ui_path)), name="docs-assets")

    @app.get("/docs", include_in_schema=False)
    async def docs() -> HTMLResponse:
        return get_swagger_ui_html(
            openapi_url=app.openapi_url or "/openapi.json",
            title=f"{app.title} — docs",
            swagger_js_url=f"{DOCS_ASSETS}/swagger-ui-bundle.js",
            swagger_css_url=f"{DOCS_ASSETS}/swagger-ui.css",
            swagger_favicon_url=f"{DOCS_ASSETS}/favicon-32x32.png",
        )


def create_app(
    control: RobotControl, settings: ApiSettings, token: ApiToken | None = None
) -> FastAPI:
    """The control API over ``control``; ``token`` defaults to :func:`resolve_token`."""
    token = token if token is not None else resolve_token(settings)
    check_bind(settings.host, token)
    app = FastAPI(
        title="alice control API",
        version=__version__,
        description="Steer the ALiCE II tracker: controller, parameters, template, servos.",
        redoc_url=None,
        docs_url=None,  # served below from the installed Swagger UI, not from a CDN
    )
    counts: Counter[tuple[str, str, int]] = Counter()
    failures: Counter[str] = Counter()
    gate = StreamGate(settings.max_stream_clients)
    app.state.api_settings = settings
    app.state.api_token = token
    app.state.stream_gate = gate
    template_limit = settings.max_template_bytes + MULTIPART_OVERHEAD_BYTES

    def limit_for(path: str) -> int:
        return template_limit if path == "/template" else settings.max_json_bytes

    app.add_middleware(BodyLimit, limit_for=limit_for)
    hosts: list[str] | None = None
    if is_loopback(settings.host):
        # A loopback server answers only loopback names: a web page that rebinds its own
        # DNS name to 127.0.0.1 cannot read the robot's status or stream.
        hosts = sorted({*LOOPBACK_NAMES, settings.host.strip().lower()})
        app.add_middleware(TrustedHostMiddleware, allowed_hosts=hosts, www_redirect=False)
    app.add_middleware(RequestCounter, counts=counts)
    snapshots = _snapshots(control, settings.snapshot_max_age_s)
    app.state.hot_snapshots = snapshots
    app.state.request_counts = counts
    app.state.allowed_hosts = hosts
    app.add_exception_handler(RequestValidationError, _token_first(token, failures))
    app.add_exception_handler(ControlRejectedError, _rejected_answer)
    # Routes go straight on the app: FastAPI builds an included router's routes lazily, on
    # the first request that reaches it, which stalled the event loop ~50 ms.
    _read_routes(app, control, snapshots)
    guard = _bearer_guard(token, failures)
    _learning_routes(app, control, guard)
    _target_routes(app, control, settings, guard)
    _motion_routes(app, control, guard)
    book = ConnectionBook(ConnectionLimits.from_settings(settings), token)
    app.state.connection_book = book
    app.state.request_failures = failures
    app.state.template_limit_bytes = template_limit
    _view_routes(app, control, settings, gate=gate, counts=counts, failures=failures, book=book)
    _schema_routes(app)
    _docs_routes(app)
    _allow_routes(app)  # last: it looks at every route above
    _close_multipart_bodies(app, settings)
    return app


def _close_multipart_bodies(app: FastAPI, settings: ApiSettings) -> None:
    """The schema says what the gate enforces: a multipart body has only its named parts
    (``additionalProperties: false``; the gate refuses more than ``max_multipart_parts``)."""
    base = app.openapi

    def openapi() -> dict[str, Any]:
        if app.openapi_schema is None:
            schema = base()
            for name, body in schema.get("components", {}).get("schemas", {}).items():
                if name.startswith("Body_post_"):
                    body["additionalProperties"] = False
                    body["maxProperties"] = min(
                        len(body.get("properties", {})), settings.max_multipart_parts
                    )
        return app.openapi_schema or base()

    app.openapi = openapi  # type: ignore[method-assign]


def _gated(app: FastAPI, settings: ApiSettings) -> RequestGate:
    """gate → hot reads → FastAPI: the order in which a request meets them."""
    hot = HotReads(app, app.state.hot_snapshots, app.state.request_counts, app.state.allowed_hosts)
    limits = GateLimits(
        json_bytes=settings.max_json_bytes,
        template_bytes=app.state.template_limit_bytes,
        multipart_parts=settings.max_multipart_parts,
        template_interval_s=settings.template_upload_interval_s,
    )
    return RequestGate(
        hot,
        token=app.state.api_token,
        limits=limits,
        counts=app.state.request_counts,
        failures=app.state.request_failures,
        routes=frozenset(getattr(route, "path", "") for route in app.routes),
    )


class UvicornApiServer(uvicorn.Server):
    """uvicorn for the daemon: own socket, no signal handlers, optionally its own thread."""

    def __init__(self, app: FastAPI, settings: ApiSettings) -> None:
        config = uvicorn.Config(
            _gated(app, settings),
            host=settings.host,
            port=settings.port,
            lifespan="off",
            # httptools (C parser: 0.29 vs 0.45 ms per /status, bench_status.py) with the
            # deadlines, head limits and connection caps of alice.api.connections
            http=guarded_protocol(app.state.connection_book),
            log_config=None,
            access_log=False,
            ws="none",
            server_header=False,
            limit_concurrency=None,  # the protocol's caps replace uvicorn's socket count
            timeout_keep_alive=settings.keep_alive_s,  # type: ignore[arg-type]
            timeout_graceful_shutdown=math.ceil(settings.graceful_shutdown_s),
        )
        super().__init__(config)
        self.app = app  # the FastAPI application inside the hot-read layer
        self._settings = settings
        self._gate: StreamGate = app.state.stream_gate
        self.bound_port: int | None = None

    @contextlib.contextmanager
    def capture_signals(self) -> Iterator[None]:
        """The daemon owns the signals; uvicorn installs none."""
        yield

    def bind(self) -> socket.socket:
        """Listen on host:port (:func:`bind_api_socket`) and remember the port."""
        sock = bind_api_socket(self._settings, self.config.backlog)
        self.bound_port = int(sock.getsockname()[1])
        return sock

    async def serve(self, sockets: list[socket.socket] | None = None) -> None:
        sockets = sockets if sockets is not None else [self.bind()]
        self.bound_port = int(sockets[0].getsockname()[1])
        self._gate.closing = False
        # Load anyio's asyncio backend now, at start-up: Starlette would import it on the
        # first request, a ~40 ms stall of the event loop in the middle of tracking.
        await anyio.sleep(0)
        log.info("control API on http://%s:%d (docs at /docs)", self.config.host, self.bound_port)
        await super().serve(sockets)

    async def shutdown(self, sockets: list[socket.socket] | None = None) -> None:
        self._gate.closing = True  # end MJPEG streams so connections can close
        await super().shutdown(sockets)

    async def serve_in_thread(self, sockets: list[socket.socket] | None = None) -> None:
        """Serve on a thread of its own (``api``) with its own event loop; return when done.

        The caller's loop only waits: HTTP parsing, the gate, FastAPI, the OpenAPI schema
        (built before the first connection is accepted) and template decoding all run on that
        thread. Cancelling this coroutine asks the server to stop (``should_exit``).
        """
        sockets = sockets if sockets is not None else [self.bind()]
        caller = asyncio.get_running_loop()
        done: asyncio.Future[None] = caller.create_future()

        def finish(error: BaseException | None) -> None:
            if done.done():
                return
            if error is None:
                done.set_result(None)
            else:
                done.set_exception(error)

        def run() -> None:
            name_os_thread("api")
            if self._settings.thread_nice and sys.platform == "linux":  # per thread on Linux
                os.setpriority(
                    os.PRIO_PROCESS, threading.get_native_id(), self._settings.thread_nice
                )
            error: BaseException | None = None
            try:
                with asyncio.Runner(loop_factory=uvloop.new_event_loop) as runner:
                    runner.run(self.serve_with_schema(sockets))
            except BaseException as exc:  # handed to the waiting task, raised there
                error = exc
            with contextlib.suppress(RuntimeError):  # the caller's loop has closed
                caller.call_soon_threadsafe(finish, error)

        thread = threading.Thread(target=run, name="api", daemon=True)
        thread.start()
        try:
            await asyncio.shield(done)
        except asyncio.CancelledError:
            self.should_exit = True
            raise

    async def serve_with_schema(self, sockets: list[socket.socket]) -> None:
        """Build the OpenAPI schema, then serve (on the caller's thread and loop)."""
        self.app.openapi()  # now, here: the first GET /openapi.json is then a copy
        await self.serve(sockets)


def bind_api_socket(settings: ApiSettings, backlog: int = 2048) -> socket.socket:
    """Listen on ``[api]`` host:port, or raise a ConfigError naming both.

    The socket is made with ``IPPROTO_TCP`` explicitly: asyncio only sets TCP_NODELAY on
    accepted sockets whose protocol says TCP, and ``socket.create_server`` leaves it 0,
    which costs every response a 40 ms Nagle/delayed-ACK stall. The daemon binds it itself
    (a port in use fails before READY) and hands it to the API process.
    """
    host, port = settings.host.strip("[]"), settings.port
    try:
        family, kind, proto, _, address = socket.getaddrinfo(
            host,
            port,
            type=socket.SOCK_STREAM,
            proto=socket.IPPROTO_TCP,
            flags=socket.AI_PASSIVE,
        )[0]
        sock = socket.socket(family, kind, proto)
        try:
            sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
            if family == socket.AF_INET6:
                sock.setsockopt(socket.IPPROTO_IPV6, socket.IPV6_V6ONLY, 1)
            sock.bind(address)
            sock.listen(backlog)
        except OSError:
            sock.close()
            raise
    except OSError as exc:
        raise ConfigError(
            f"control API cannot listen on {host}:{port}: {exc.strerror or exc}; choose "
            "another [api] port / host, or stop whatever holds that port"
        ) from None
    sock.setblocking(False)
    return sock


def build_server(app: FastAPI, settings: ApiSettings) -> UvicornApiServer:
    """The server to run as ``tg.create_task(server.serve())``."""
    check_bind(settings.host, app.state.api_token)
    return UvicornApiServer(app, settings)
