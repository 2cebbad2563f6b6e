"""Schemathesis against the real daemon: ``alice run --sim`` as a process, its FastAPI app
served by its own uvicorn, the OpenAPI schema fetched from it over HTTP.

Every operation of the schema gets schema-driven requests, valid and invalid (Schemathesis'
positive and negative modes), and every answer goes through EVERY Schemathesis check with
its default settings — no 5xx, status code, content type, headers and body as the schema
declares them, schema-valid data accepted, invalid data rejected, auth not ignored, the
Allow header of a 405 — so any disagreement between the schema and the server fails:

* with the bearer token;
* without a token (and with a wrong one): every mutating operation answers 401 and the
  robot's controller and parameters do not change; reads still work.

The template uploads are paced as on the robot (one per ``template_upload_interval_s``), so
the 429 of an upload sent too soon is met, and must be documented, like every other status.

Uploads: JSON Schema cannot say "a PNG of 8–640 px", so the schema says it in words and in
``x-image``, and the test generates uploads from that (Schemathesis' own binary samples —
a 1×1 PNG, a PDF — are what the server must refuse).

Afterwards the daemon must still be running, healthy enough to answer, with no traceback in
its log. The MJPEG stream never ends, so it is left to ``tests/api/test_api.py``.
The run is bounded: a few examples per operation, deterministic generation.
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
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from typing import Any

import cv2
import httpx
import numpy as np
import pytest
import schemathesis
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from schemathesis import Case, GenerationMode
from schemathesis.checks import CHECKS, load_all_checks

from tests.api_answers import api_answers

pytestmark = [pytest.mark.slow, pytest.mark.timeout(300)]

TOKEN = "schemathesis-token-0123456789"
READY = re.compile(r"control API\s+http://127\.0\.0\.1:(\d+)")
STREAM = "/stream.mjpg"
CONFIG = schemathesis.Config.from_dict(
    {"generation": {"max-examples": 6, "deterministic": True, "mode": "all"}}
)
EXAMPLES = settings(
    max_examples=6,
    deadline=None,
    derandomize=True,
    database=None,
    suppress_health_check=list(HealthCheck),
)


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


@dataclass
class RunningDaemon:
    url: str
    proc: subprocess.Popen[str]
    log: list[str] = field(default_factory=list)


def collect(stream: object, into: list[str]) -> None:
    for line in stream:  # type: ignore[attr-defined]
        into.append(line)


@pytest.fixture(scope="module")
def daemon(tmp_path_factory: pytest.TempPathFactory) -> Iterator[RunningDaemon]:
    tmp = tmp_path_factory.mktemp("schemathesis")
    config = tmp / "alice.toml"
    config.write_text(
        f"""
[api]
port = {free_port()}

[telemetry]
robot_id = "schemathesis"

[telemetry.zenoh]
listen = ["tcp/127.0.0.1:{free_port()}"]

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
    running = RunningDaemon("", proc)
    threading.Thread(target=collect, args=(proc.stdout, running.log), daemon=True).start()
    deadline = time.monotonic() + 60
    while not running.url:
        assert proc.poll() is None, "daemon exited early:\n" + "".join(running.log)
        assert time.monotonic() < deadline, "daemon did not start:\n" + "".join(running.log)
        for line in list(running.log):
            if match := READY.search(line):
                api_answers(int(match.group(1)))  # READY does not wait for the API process
                running.url = f"http://127.0.0.1:{match.group(1)}"
        time.sleep(0.05)
    yield running
    proc.send_signal(signal.SIGTERM)
    try:
        assert proc.wait(timeout=30) == 0, "".join(running.log[-40:])
    finally:
        if proc.poll() is None:
            proc.kill()


def images(rule: dict[str, Any], frame_w_px: int, frame_h_px: int, ext: str) -> Any:
    """Encoded images of the sizes ``x-image`` allows: what the schema says an upload is."""
    low = int(rule["min_side_px"])
    high_w, high_h = (
        min(int(rule["max_side_px"]), frame_w_px),
        min(int(rule["max_side_px"]), frame_h_px),
    )

    def encode(size: tuple[int, int], seed: int) -> bytes:
        pixels = np.random.default_rng(seed).integers(0, 256, (size[1], size[0], 3), np.uint8)
        ok, data = cv2.imencode(ext, pixels)
        assert ok
        return bytes(data.tobytes())

    sizes = st.tuples(st.integers(low, high_w), st.integers(low, high_h))
    return st.builds(encode, sizes, st.integers(0, 2**16))


@pytest.fixture(scope="module")
def api_schema(daemon: RunningDaemon) -> schemathesis.BaseSchema:
    schema = schemathesis.openapi.from_url(f"{daemon.url}/openapi.json", config=CONFIG)
    schema.config.update(base_url=daemon.url)
    # JSON Schema cannot say "a PNG of 8–640 px"; the upload's ``x-image`` does, and
    # Schemathesis' own binary samples (a 1×1 PNG, a PDF, random bytes) are what it refuses.
    # Generate what the schema allows, so every check — positive data accepted too — applies.
    with httpx.Client(base_url=daemon.url, timeout=30) as client:
        raw = client.get("/openapi.json").json()
        status = client.get("/status").json()
    body = raw["components"]["schemas"]["Body_post_template_template_post"]
    rule = body["properties"]["file"]["x-image"]
    frame = (status["frame_width_px"], status["frame_height_px"])
    for media_type, ext in zip(rule["media_types"], (".png", ".jpg"), strict=True):
        schemathesis.openapi.media_type(media_type, images(rule, *frame, ext))
    return schema.exclude(path=STREAM)


def operations(
    schema: schemathesis.BaseSchema, mode: GenerationMode = GenerationMode.POSITIVE
) -> list[schemathesis.APIOperation]:
    """The schema's operations; for invalid requests, only those that take any input (an
    operation without parameters or body has no invalid form)."""
    found = [result.ok() for result in schema.get_all_operations()]
    if mode is GenerationMode.NEGATIVE:
        raw = [op.definition.raw for op in found]
        found = [
            op
            for op, r in zip(found, raw, strict=True)
            if "requestBody" in r or r.get("parameters")
        ]
    return found


def for_each_case(
    operation: schemathesis.APIOperation, mode: GenerationMode, check: Callable[[Case], None]
) -> None:
    """Run ``check`` on a bounded, deterministic set of generated requests for one operation.

    (Schemathesis' own pytest plugin reads a pytest-private attribute that pytest 9 no
    longer has, so the cases are drawn from its Hypothesis strategies directly.)
    """

    @EXAMPLES
    @given(case=operation.as_strategy(mode))
    def run(case: Case) -> None:
        check(case)

    run()


def is_mutating(method: str) -> bool:
    return method.upper() not in ("GET", "HEAD", "OPTIONS")


def robot_state(url: str) -> tuple[object, object]:
    with httpx.Client(base_url=url, timeout=30) as client:
        return client.get("/controller").json(), client.get("/params").json()


@pytest.mark.parametrize("mode", [GenerationMode.POSITIVE, GenerationMode.NEGATIVE])
def test_with_the_token_nothing_is_a_server_error(
    api_schema: schemathesis.BaseSchema, mode: GenerationMode
) -> None:
    def check(case: Case) -> None:
        headers = {"Authorization": f"Bearer {TOKEN}"}
        response = case.call(headers=headers, timeout=30)
        case.validate_response(response, headers=headers)
        if is_mutating(case.method) and mode is GenerationMode.POSITIVE:
            # the token was accepted (negative cases may mangle the Authorization header)
            assert response.status_code != 401, response.text

    for operation in operations(api_schema, mode):
        for_each_case(operation, mode, check)


@pytest.mark.parametrize("mode", [GenerationMode.POSITIVE, GenerationMode.NEGATIVE])
def test_without_a_valid_token_nothing_changes(
    api_schema: schemathesis.BaseSchema, daemon: RunningDaemon, mode: GenerationMode
) -> None:
    before = robot_state(daemon.url)

    def check(case: Case) -> None:
        for headers in ({}, {"Authorization": "Bearer not-the-token-0123456789"}):
            response = case.call(headers=headers, timeout=30)
            case.validate_response(response, headers=headers)
            if is_mutating(case.method):
                # refused: no token (401), or a body over the limit / a broken header first
                assert response.status_code in (400, 401, 413), (case.path, response.text)

    for operation in operations(api_schema, mode):
        for_each_case(operation, mode, check)
    assert robot_state(daemon.url) == before


@pytest.mark.parametrize(
    ("method", "path", "content_type", "refused"),
    [
        ("PUT", "/controller", "application/json", {401}),
        ("PATCH", "/params", "application/json", {401}),
        ("POST", "/template/lock", "application/json", {401}),
        # a form the multipart parser cannot split is a 400 before any route code runs
        ("POST", "/template", "multipart/form-data; boundary=x", {400, 401}),
    ],
)
def test_an_unparsable_body_without_the_token_is_refused_as_unauthorised(
    daemon: RunningDaemon, method: str, path: str, content_type: str, refused: set[int]
) -> None:
    # Regression (found by the negative run above): FastAPI decoded a JSON body before the
    # token dependency ran, so an unauthenticated caller got 422 with parser details.
    with httpx.Client(base_url=daemon.url, timeout=30) as client:
        for body in (b"\x00", b"{not json", b"--x\r\nbroken"):
            headers = {"Content-Type": content_type}
            response = client.request(method, path, content=body, headers=headers)
            assert response.status_code in refused, (path, body, response.text)
            headers["Authorization"] = f"Bearer {TOKEN}"
            if path == "/template":
                time.sleep(0.6)  # past the upload pacing (one per 0.5 s), or this is a 429
            authorised = client.request(method, path, content=body, headers=headers)
            assert authorised.status_code in {400, 422}, (path, body, authorised.text)


def test_every_check_runs_with_its_default_settings(api_schema: schemathesis.BaseSchema) -> None:
    load_all_checks()
    names = {check.__name__ for check in CHECKS.get_all()}
    assert {"positive_data_acceptance", "negative_data_rejection"} <= names
    assert {"response_schema_conformance", "status_code_conformance"} <= names
    default = schemathesis.Config().projects.default.checks
    for operation in operations(api_schema):
        config = api_schema.config.checks_config_for(operation=operation, phase=None)
        for name in names:
            assert config.get_by_name(name=name).enabled, (operation.label, name)
        for name in ("positive_data_acceptance", "negative_data_rejection"):
            expected = config.get_by_name(name=name).expected_statuses  # type: ignore[union-attr]
            assert expected == default.get_by_name(name=name).expected_statuses  # type: ignore[union-attr]


def test_the_daemon_survived_the_run(daemon: RunningDaemon) -> None:
    # runs after the schema tests in this module (file order)
    assert daemon.proc.poll() is None, "".join(daemon.log[-40:])
    with httpx.Client(base_url=daemon.url, timeout=30) as client:
        assert client.get("/status").status_code == 200
        assert client.get("/health").status_code in (200, 503)
    log = "".join(daemon.log)
    assert "Traceback" not in log, log[-4000:]


def test_the_schema_covers_every_route_but_the_stream(api_schema: schemathesis.BaseSchema) -> None:
    found = {(op.method.upper(), op.path) for op in operations(api_schema)}
    assert ("PUT", "/controller") in found and ("POST", "/template") in found
    assert all(path != STREAM for _, path in found)
    assert len(found) >= 12, found
