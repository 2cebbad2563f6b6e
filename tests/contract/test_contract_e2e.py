"""A reader that knows only the published JSON Schemas, against a running ``alice run --sim``.

It uses plain eclipse-zenoh, httpx and jsonschema — nothing from ``alice``: it fetches the
schemas from the robot over Zenoh (a ``get`` on ``alice/<id>/schema/*``), finds from their
``x-alice`` members which key carries which record, and validates every record type the
robot publishes and every JSON body its API answers. The daemon's start-up banner gives the
``alice monitor`` command for its non-default endpoint; that command is run and must work.
"""

from __future__ import annotations

import json
import os
import re
import shlex
import signal
import socket
import statistics
import subprocess
import sys
import threading
import time
from collections import defaultdict
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import httpx
import jsonschema
import pytest
import zenoh

from tests.api_answers import api_answers

pytestmark = [pytest.mark.slow, pytest.mark.timeout(150)]

ROBOT = "contract-e2e"
TOKEN = "contract-token-0123456789abcdef"


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


class Daemon:
    """``python -m alice run --sim --config FILE``, its stdout read on a thread."""

    def __init__(self, config: Path) -> None:
        env = {k: v for k, v in os.environ.items() if not k.startswith("ALICE_")}
        env["ALICE_API_TOKEN"] = TOKEN
        self.proc = subprocess.Popen(
            [sys.executable, "-m", "alice", "run", "--sim", "--config", str(config)],
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            text=True,
            env=env,
        )
        self.lines: list[str] = []
        self.errors: list[str] = []
        self._threads = [
            threading.Thread(target=self._read, args=(self.proc.stdout, self.lines), daemon=True),
            threading.Thread(target=self._read, args=(self.proc.stderr, self.errors), daemon=True),
        ]
        for thread in self._threads:
            thread.start()

    @staticmethod
    def _read(stream: Any, into: list[str]) -> None:
        for line in stream:
            into.append(line)

    def banner_line(self, label: str, timeout_s: float = 60.0) -> str:
        deadline_s = time.monotonic() + timeout_s
        while time.monotonic() < deadline_s:
            for line in list(self.lines):
                if line.strip().startswith(label):
                    return line.strip()[len(label) :].strip()
            if self.proc.poll() is not None:
                raise AssertionError("daemon exited early:\n" + "".join(self.errors[-40:]))
            time.sleep(0.05)
        raise AssertionError(f"no {label!r} line in the banner:\n" + "".join(self.lines))

    def stop(self) -> int:
        self.proc.send_signal(signal.SIGTERM)
        try:
            return self.proc.wait(timeout=30)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            self.proc.wait()
            dump = "".join(self.errors[-60:])
            raise AssertionError("no exit 30 s after SIGTERM:\n" + dump) from None


@pytest.fixture
def daemon(tmp_path: Path) -> Iterator[tuple[Daemon, int, int]]:
    api_port, zenoh_port = free_port(), free_port()
    config = tmp_path / "alice.toml"
    config.write_text(
        f"""
[loop]
controller = "rf_q_learning"

[learning]
t_min = 40
t_max = 80

[api]
port = {api_port}

[telemetry]
robot_id = "{ROBOT}"

[telemetry.zenoh]
listen = ["tcp/127.0.0.1:{zenoh_port}"]

[store]
directory = "{tmp_path / "state"}"
""",
        encoding="utf-8",
    )
    running = Daemon(config)
    try:
        yield running, api_port, zenoh_port
    finally:
        if running.proc.poll() is None:
            running.proc.kill()
            running.proc.wait()


def plain_session(endpoint: str) -> Any:
    """A Zenoh peer made the way a third party would, from docs/OPERATIONS.md."""
    config = zenoh.Config()
    config.insert_json5("mode", '"peer"')
    config.insert_json5("connect/endpoints", json.dumps([endpoint]))
    config.insert_json5("listen/endpoints", "[]")
    config.insert_json5("scouting/multicast/enabled", "false")
    return zenoh.open(config)


def fetch_schemas(session: Any) -> dict[str, dict[str, Any]]:
    """Record name → JSON Schema, as the robot answers ``get alice/<id>/schema/*``."""
    found: dict[str, dict[str, Any]] = {}
    for reply in session.get(f"alice/{ROBOT}/schema/*", timeout=10.0):
        assert reply.ok is not None, reply.err
        name = str(reply.ok.key_expr).rsplit("/", 1)[-1]
        found[name] = json.loads(reply.ok.payload.to_bytes())
    return found


def until(condition: Callable[[], bool], timeout_s: float, what: str) -> None:
    deadline_s = time.monotonic() + timeout_s
    while not condition():
        if time.monotonic() > deadline_s:
            raise AssertionError(f"timed out waiting for {what}")
        time.sleep(0.05)


def test_a_reader_knowing_only_the_published_schemas_validates_every_record(
    daemon: tuple[Daemon, int, int],
) -> None:
    robot, api_port, zenoh_port = daemon
    endpoint = f"tcp/127.0.0.1:{zenoh_port}"
    monitor_command = robot.banner_line("watch it")
    assert f"--connect {endpoint}" in monitor_command  # not the default: the banner says so
    robot.banner_line("control API")
    api_answers(api_port)  # READY does not wait for the API process: a request waits for it

    session = plain_session(endpoint)
    try:
        schemas = fetch_schemas(session)
        index = schemas.pop("index")
        assert set(schemas) == set(index["records"])
        validators = {}
        for name, schema in schemas.items():
            jsonschema.Draft202012Validator.check_schema(schema)
            validators[name] = jsonschema.Draft202012Validator(schema)
        # which key carries which record, from the schemas alone
        on_key: dict[str, tuple[str, str]] = {}
        for name, schema in schemas.items():
            zenoh_part = schema["x-alice"].get("zenoh")
            if zenoh_part is not None:
                key = zenoh_part["key"].replace("{robot_id}", ROBOT)
                on_key[key] = (name, zenoh_part["part"])
        assert len(on_key) == 4  # state, frame, episode, health

        samples: dict[str, list[tuple[float, bytes, bytes | None]]] = defaultdict(list)
        lock = threading.Lock()

        def receive(sample: Any) -> None:
            attachment = sample.attachment.to_bytes() if sample.attachment is not None else None
            with lock:
                samples[str(sample.key_expr)].append(
                    (time.monotonic(), sample.payload.to_bytes(), attachment)
                )

        subscriber = session.declare_subscriber(f"alice/{ROBOT}/*", receive)
        until(
            lambda: (
                all(len(samples[key]) >= 2 for key in on_key if "episode" not in key)
                and len(samples[f"alice/{ROBOT}/episode"]) >= 1
            ),
            60,
            "every record kind on Zenoh",
        )
        subscriber.undeclare()
        with lock:
            received = {key: list(items) for key, items in samples.items()}
        checked = set()
        for key, items in received.items():
            name, part = on_key[key]
            for _, payload, attachment in items:
                raw = payload if part == "payload" else attachment
                assert raw is not None, key
                validators[name].validate(json.loads(raw))
            checked.add(name)
        assert checked == {"StateRecord", "FrameInfo", "EpisodeRecord", "HealthRecord"}
        frames = received[f"alice/{ROBOT}/frame"]
        assert all(payload[:2] == b"\xff\xd8" for _, payload, _ in frames)  # JPEG

        health = json.loads(received[f"alice/{ROBOT}/health"][-1][1])
        described = schemas["HealthRecord"]["properties"]["components"]["description"]
        assert set(health["components"]) == set(described.split("by name: ", 1)[1].split(", "))
        camera = health["components"]["camera"]["counters"]
        assert type(camera["frames"]) is int and type(camera["fps"]) is float
        assert camera["fps"] > 0
        assert type(health["components"]["control"]["counters"]["steps"]) is int

        states = received[f"alice/{ROBOT}/state"]
        span_s = states[-1][0] - states[0][0]
        sizes = [len(payload) for _, payload, _ in frames]
        print(
            f"\nstate: {len(states)} in {span_s:.1f} s ({(len(states) - 1) / span_s:.1f} Hz); "
            f"camera fps {camera['fps']}; frames: mean {statistics.mean(sizes) / 1024:.1f} KiB "
            f"({min(sizes) / 1024:.1f}–{max(sizes) / 1024:.1f})"
        )

        with httpx.Client(base_url=f"http://127.0.0.1:{api_port}", timeout=10.0) as http:
            assert http.get("/schemas").json() == index
            for route, name in (("/status", "Status"), ("/controller", "ControllerState")):
                validators[name].validate(http.get(route).json())
            validators["Params"].validate(http.get("/params").json())
            answer = http.get("/health")
            assert answer.status_code in (200, 503)
            validators["Health"].validate(answer.json())
            refused = http.put("/controller", json={"name": "sarsa"})
            assert refused.status_code == 401
            validators["Problem"].validate(refused.json())
            auth = {"Authorization": f"Bearer {TOKEN}"}
            choice = {"name": "sarsa"}
            validators["ControllerChoice"].validate(choice)
            switched = http.put("/controller", json=choice, headers=auth)
            validators["ControllerState"].validate(switched.json())
            ended = http.post("/episode/end", headers=auth)
            assert ended.status_code == 202
            validators["Ack"].validate(ended.json())
    finally:
        session.close()

    # the banner's command, as printed, finds the robot and shows its state
    argv = shlex.split(monitor_command)
    assert argv[:2] == ["alice", "monitor"]
    env = {k: v for k, v in os.environ.items() if not k.startswith("ALICE_")}
    shown = subprocess.run(
        [sys.executable, "-m", "alice", *argv[1:], "--once", "--wait", "15"],
        capture_output=True,
        text=True,
        timeout=60,
        env=env,
        check=False,
    )
    assert shown.returncode == 0, shown.stdout + shown.stderr
    assert re.search(ROBOT, shown.stdout)
    assert robot.stop() == 0
