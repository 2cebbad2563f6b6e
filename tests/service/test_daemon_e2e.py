"""End to end: ``alice run --sim`` as a real process, watched over Zenoh, steered over HTTP.

One daemon run covers the stream (state, frames, episodes, health with their schemas), a
controller switch seen on the stream, bounded tracking, SIGTERM → exit 0 with the tables
saved; a second run loads them.
"""

from __future__ import annotations

import asyncio
import json
import math
import os
import re
import signal
import socket
import sys
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import cv2
import httpx
import numpy as np
import pytest
import zenoh

from alice.service.store import LoadStatus, NpzTableStore
from alice.telemetry.schema import (
    EpisodeRecord,
    FrameInfo,
    HealthRecord,
    StateRecord,
    check_schema,
)
from alice.telemetry.zenoh_config import ZenohSettings, open_session
from tests.api_answers import api_answers

pytestmark = [pytest.mark.slow, pytest.mark.timeout(150)]

ROBOT = "e2e"
TOKEN = "e2e-token-0123456789abcdef"
READY_RE = re.compile(r"control API\s+http://127\.0\.0\.1:(\d+)")


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


@dataclass
class Stream:
    """Samples a plain Zenoh subscriber received: (arrival time, kind, payload, attachment)."""

    items: list[tuple[float, str, bytes, bytes | None]] = field(default_factory=list)
    lock: threading.Lock = field(default_factory=threading.Lock)

    def __call__(self, sample: zenoh.Sample) -> None:
        kind = str(sample.key_expr).rsplit("/", 1)[-1]
        attachment = sample.attachment.to_bytes() if sample.attachment is not None else None
        with self.lock:
            self.items.append((time.monotonic(), kind, sample.payload.to_bytes(), attachment))

    def of(self, kind: str) -> list[tuple[float, bytes, bytes | None]]:
        with self.lock:
            return [(t, p, a) for t, k, p, a in self.items if k == kind]


def write_config(tmp: Path, api_port: int, zenoh_port: int) -> Path:
    config = tmp / "alice.toml"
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
frame_rate_hz = 5

[telemetry.zenoh]
listen = ["tcp/127.0.0.1:{zenoh_port}"]

[store]
directory = "{tmp / "state"}"
""",
        encoding="utf-8",
    )
    return config


class Daemon:
    """``python -m alice run --sim --config FILE`` with its output collected."""

    def __init__(self, config: Path) -> None:
        self.config = config
        self.proc: asyncio.subprocess.Process | None = None
        self.stdout: list[str] = []
        self.stderr: list[str] = []
        self._readers: list[asyncio.Task[None]] = []

    async def start(self) -> int:
        env = {k: v for k, v in os.environ.items() if not k.startswith("ALICE_")}
        env["ALICE_API_TOKEN"] = TOKEN
        self.proc = await asyncio.create_subprocess_exec(
            sys.executable,
            "-m",
            "alice",
            "run",
            "--sim",
            "--config",
            str(self.config),
            stdout=asyncio.subprocess.PIPE,
            stderr=asyncio.subprocess.PIPE,
            env=env,
        )
        assert self.proc.stdout is not None and self.proc.stderr is not None
        self._readers = [
            asyncio.create_task(self._read(self.proc.stdout, self.stdout)),
            asyncio.create_task(self._read(self.proc.stderr, self.stderr)),
        ]
        port = None
        async with asyncio.timeout(40):
            while port is None:
                for line in self.stdout:
                    if match := READY_RE.search(line):
                        port = int(match.group(1))
                if self.proc.returncode is not None:
                    raise AssertionError("daemon exited early:\n" + "".join(self.stderr))
                await asyncio.sleep(0.05)
        # READY does not wait for the API process: a request waits for it
        await asyncio.to_thread(api_answers, port)
        return port

    @staticmethod
    async def _read(stream: asyncio.StreamReader, into: list[str]) -> None:
        while line := await stream.readline():
            into.append(line.decode(errors="replace"))

    async def stop(self) -> int:
        assert self.proc is not None
        self.proc.send_signal(signal.SIGTERM)
        try:
            async with asyncio.timeout(30):
                code = await self.proc.wait()
        except TimeoutError:
            self.proc.send_signal(signal.SIGUSR1)  # the daemon dumps every thread's stack
            await asyncio.sleep(1.0)
            self.proc.kill()
            await self.proc.wait()
            await self._drain()
            dump = "".join(self.stderr[-80:])
            raise AssertionError(f"no exit 30 s after SIGTERM:\n{dump}") from None
        await self._drain()
        return code

    async def _drain(self) -> None:
        """Read the rest of the output; a leftover child holding the pipes must not hang us."""
        _, pending = await asyncio.wait(self._readers, timeout=5)
        for task in pending:
            task.cancel()

    def kill(self) -> None:
        if self.proc is not None and self.proc.returncode is None:
            self.proc.kill()


def last_line(daemon: Daemon) -> str:
    lines = [line.strip() for line in daemon.stdout if line.strip()]
    assert lines, "no output on stdout"
    return lines[-1]


async def until(condition: Any, timeout_s: float, what: str) -> None:
    deadline_s = time.monotonic() + timeout_s
    while not condition():
        if time.monotonic() > deadline_s:
            raise AssertionError(f"timed out waiting for {what}")
        await asyncio.sleep(0.02)


def subscribe(zenoh_port: int, stream: Stream) -> Any:
    session = open_session(ZenohSettings(listen=[], connect=[f"tcp/127.0.0.1:{zenoh_port}"]))
    session.declare_subscriber(f"alice/{ROBOT}/**", stream)
    return session


def states(stream: Stream) -> list[StateRecord]:
    return [StateRecord.model_validate_json(p) for _, p, _ in stream.of("state")]


AUTH = {"Authorization": f"Bearer {TOKEN}"}


async def survive_a_killed_coverage_worker(http: httpx.AsyncClient, stream: Stream) -> None:
    """SIGKILL the ν̄ worker: the daemon replaces it and the next episodes get their ν̄."""
    detail = (await http.get("/health")).json()["components"]["coverage"]["detail"]
    match = re.match(r"worker (\d+), (\d+) restarts", detail)
    assert match, detail
    os.kill(int(match.group(1)), signal.SIGKILL)
    episodes_before = len(stream.of("episode"))
    await until(lambda: len(stream.of("episode")) >= episodes_before + 2, 15, "two more episodes")
    await until(lambda: "1 restarts" in _coverage_detail(stream), 5, "the worker restart in health")
    later = [EpisodeRecord.model_validate_json(p) for _, p, _ in stream.of("episode")]
    assert "ν̄ kept" not in later[-1].reason  # the newest update was computed, not skipped


def _coverage_detail(stream: Stream) -> str:
    newest = stream.of("health")[-1][1]
    return str(HealthRecord.model_validate_json(newest).components["coverage"].detail)


async def steer_the_running_robot(http: httpx.AsyncClient, stream: Stream) -> None:
    """The daemon's RobotControl behind the real API: each intent has its effect."""
    episodes_before = len(stream.of("episode"))
    assert (await http.post("/episode/end", headers=AUTH)).status_code == 202
    await until(
        lambda: any(
            EpisodeRecord.model_validate_json(p).reason.startswith("operator")
            for _, p, _ in stream.of("episode")[episodes_before:]
        ),
        5,
        "the operator-ended episode",
    )
    patched = await http.patch("/params", json={"alpha": 0.2, "epsilon": 0.05}, headers=AUTH)
    assert patched.status_code == 200 and patched.json()["alpha"] == 0.2
    assert (await http.get("/params")).json()["epsilon"] == 0.05
    bad = await http.patch("/params", json={"alpha": "0.2"}, headers=AUTH)
    assert bad.status_code == 422 and "alpha" in bad.text
    assert (await http.post("/servos/park", headers=AUTH)).status_code == 202
    assert (await http.get("/status")).json()["servos_parked"] is True
    assert (await http.post("/servos/centre", headers=AUTH)).status_code == 202
    assert (await http.get("/status")).json()["servos_parked"] is False
    await survive_a_killed_coverage_worker(http, stream)
    metrics = (await http.get("/metrics")).text
    assert "alice_steps_total" in metrics and "alice_servo_missed_windows_total" in metrics
    health = await http.get("/health")
    assert health.status_code == 200 and health.json()["components"]["link"]["ok"]


async def test_alice_run_end_to_end(tmp_path: Path) -> None:
    api_port, zenoh_port = free_port(), free_port()
    config = write_config(tmp_path, api_port, zenoh_port)
    daemon = Daemon(config)
    stream = Stream()
    session = None
    try:
        port = await daemon.start()
        assert port == api_port
        session = subscribe(zenoh_port, stream)
        # Every record kind arrives with its documented schema.
        await until(lambda: len(stream.of("state")) > 30, 20, "state records")
        await until(lambda: stream.of("frame"), 20, "a frame")
        await until(lambda: stream.of("health"), 20, "a health record")
        await until(lambda: stream.of("episode"), 30, "an episode record")
        for kind in ("state", "episode", "health"):
            for _, payload, _ in stream.of(kind):
                assert check_schema(json.loads(payload)) == 1
        first_states = states(stream)
        assert {s.controller for s in first_states} == {"rf_q_learning"}
        episode = EpisodeRecord.model_validate_json(stream.of("episode")[0][1])
        assert episode.controller == "rf_q_learning"
        assert 40 <= episode.length_steps <= 80  # T_min ≤ length ≤ T_max
        assert 0.0 <= episode.nu_bar <= 1.0
        health = HealthRecord.model_validate_json(stream.of("health")[-1][1])
        assert {"camera", "link", "servo", "coverage"} <= set(health.components)
        assert health.components["link"].ok and health.components["camera"].ok
        _, jpeg, attachment = stream.of("frame")[0]
        assert attachment is not None
        info = FrameInfo.model_validate_json(attachment)
        image = cv2.imdecode(np.frombuffer(jpeg, np.uint8), cv2.IMREAD_COLOR)
        assert image is not None and image.shape[:2] == (info.height_px, info.width_px)

        # An untrained learner chasing a target that moves 8.5 px per 50 ms keeps it in view
        # (the processed view is ±80 × ±60 px) most of the time.
        found = [s for s in first_states if not s.target_lost]
        assert len(found) >= 0.5 * len(first_states)

        # A controller switch over HTTP shows on the state stream from the next step on.
        async with httpx.AsyncClient(base_url=f"http://127.0.0.1:{port}") as http:
            refused = await http.put("/controller", json={"name": "sarsa"})
            assert refused.status_code == 401
            answer = await http.put(
                "/controller",
                json={"name": "sarsa"},
                headers={"Authorization": f"Bearer {TOKEN}"},
            )
            switched_at = time.monotonic()
            assert answer.status_code == 200
            await until(
                lambda: any(
                    t >= switched_at and StateRecord.model_validate_json(p).controller == "sarsa"
                    for t, p, _ in stream.of("state")
                ),
                5,
                "a sarsa state record",
            )
            after = [
                (t, StateRecord.model_validate_json(p).controller)
                for t, p, _ in stream.of("state")
                if t >= switched_at
            ]
            first = next(i for i, (_, name) in enumerate(after) if name == "sarsa")
            # The switch acts at the next controller step: at most the step in progress and
            # one record in flight come before it, and no record after it is the old one.
            assert first <= 2, after[: first + 1]
            assert {name for _, name in after[first:]} == {"sarsa"}
            print(f"switch visible {1e3 * (after[first][0] - switched_at):.0f} ms after the answer")
            status = (await http.get("/status")).json()
            assert status["controller"] == "sarsa"
            await steer_the_running_robot(http, stream)
            await asyncio.sleep(1.0)  # let sarsa take some steps
            # Tracking stays bounded: the classical tracker keeps the target near the centre.
            put = await http.put("/controller", json={"name": "classical"}, headers=AUTH)
            assert put.status_code == 200
            since = time.monotonic()
            await asyncio.sleep(2.5)  # the first second: the centring hold and catching up
            classical = [
                StateRecord.model_validate_json(p)
                for t, p, _ in stream.of("state")
                if t > since + 1.0
            ]
            assert classical and {s.controller for s in classical} == {"classical"}
            seen = [s for s in classical if not s.target_lost]
            assert len(seen) >= 0.8 * len(classical)
            errors = [math.hypot(s.offset_x_px or 0.0, s.offset_y_px or 0.0) for s in seen]
            assert float(np.median(errors)) < 30.0  # lag × speed: ≈ 60 ms × 170 px/s ≈ 10 px
            # Lock on to whatever is at the centre now (last: it may not be the insulator).
            locked = await http.post("/template/lock", headers=AUTH)
            assert locked.status_code == 202 and locked.json()["w_px"] == 32
    finally:
        if session is not None:
            session.close()
        try:
            code = await daemon.stop() if daemon.proc and daemon.proc.returncode is None else None
        finally:
            daemon.kill()
    assert code == 0, "".join(daemon.stderr[-30:])
    # The last line says what the shutdown did: parked, and each controller that ran saved.
    assert last_line(daemon) == (
        "alice: stopped: servos parked; tables saved: rf_q_learning, sarsa, classical"
    )

    # The tables of both controllers that ran were saved, and they hold learning.
    store = NpzTableStore(tmp_path / "state")
    saved = {}
    for name in ("rf_q_learning", "sarsa"):
        result = store.load(name)
        assert result.status is LoadStatus.LOADED, result.reason
        assert result.tables is not None
        saved[name] = result.tables
        assert result.tables.steps > 0
        assert any(np.abs(np.asarray(t)).sum() > 0 for t in result.tables.tables.values())

    # A restart loads them: the saved step count carries on from where it stopped.
    again = Daemon(config)
    try:
        await again.start()
        await asyncio.sleep(1.0)
    finally:
        try:
            code = await again.stop()
        finally:
            again.kill()
    assert code == 0
    saved_again = last_line(again).removeprefix("alice: stopped: servos parked; tables saved: ")
    assert sorted(saved_again.split(", ")) == ["classical", "rf_q_learning", "sarsa"]
    log = "".join(again.stderr)
    assert "loaded rf_q_learning tables" in log and "loaded sarsa tables" in log
    after = store.load("rf_q_learning")
    assert after.tables is not None and after.tables.steps >= saved["rf_q_learning"].steps
    assert after.tables.episodes >= saved["rf_q_learning"].episodes
