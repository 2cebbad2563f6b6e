"""``alice monitor`` as a real process against a real publisher, and its error messages."""

from __future__ import annotations

import asyncio
import contextlib
import json
import re
import socket
import sys
from collections.abc import AsyncIterator
from pathlib import Path

import cv2
import numpy as np
import pytest
import zenoh

from alice.cli import main
from alice.messages import Frame
from alice.monitor.record import Recorder, read_recording
from alice.telemetry.frames import FrameAnnotations
from alice.telemetry.publisher import ZenohTelemetry
from alice.telemetry.schema import (
    ComponentStatus,
    EpisodeRecord,
    FrameInfo,
    HealthRecord,
    RecordKind,
    StateRecord,
    TargetBox,
)
from alice.telemetry.settings import TelemetrySettings
from alice.telemetry.zenoh_config import ZenohSettings

PROCESS_TIMEOUT_S = 60.0


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


async def monitor(*args: str) -> tuple[int, str, str]:
    proc = await asyncio.create_subprocess_exec(
        sys.executable,
        "-m",
        "alice",
        "monitor",
        *args,
        stdout=asyncio.subprocess.PIPE,
        stderr=asyncio.subprocess.PIPE,
    )
    out, err = await asyncio.wait_for(proc.communicate(), PROCESS_TIMEOUT_S)
    assert proc.returncode is not None
    return proc.returncode, out.decode(), err.decode()


class FakeRobotLoop:
    """Publishes like the daemon would: state every 20 ms, frames offered at ~25 fps,
    health every 0.25 s, an episode every 0.5 s. Keeps what it published."""

    def __init__(self, tel: ZenohTelemetry) -> None:
        self.tel = tel
        self.states: dict[float, StateRecord] = {}
        self.episodes: list[EpisodeRecord] = []

    async def run(self) -> None:
        image = np.full((480, 640, 3), 100, np.uint8)
        box = TargetBox(x_px=300, y_px=220, width_px=40, height_px=40)
        for step in range(100_000):
            t_s = step * 0.02
            rec = StateRecord(
                t_s=t_s,
                controller="rf_q_learning",
                episode=step // 25,
                episode_steps=step % 25,
                state=step % 9,
                action=2,
                reward=0.9,
                offset_x_px=3.0,
                offset_y_px=-4.0,
                alpha_eff=0.095,
                nu_bar=0.05,
            )
            self.states[t_s] = rec
            self.tel.publish_state(rec)
            if step % 2 == 0:
                self.tel.offer_frame(
                    Frame(image, step, t_s), FrameAnnotations(step, t_s, box, label="rf_q")
                )
            if step % 12 == 0:
                camera = ComponentStatus(ok=True, counters={"fps": 25.0})
                self.tel.publish_health(
                    HealthRecord(t_s=t_s, ok=True, uptime_s=t_s, components={"camera": camera})
                )
            if step % 25 == 24:
                ep = EpisodeRecord(
                    t_s=t_s,
                    controller="rf_q_learning",
                    episode=step // 25,
                    length_steps=25,
                    mean_reward=0.9,
                    nu_bar=0.05,
                    alpha_eff=0.095,
                    rms_error_px=5.0,
                    reason="t_max",
                )
                self.episodes.append(ep)
                self.tel.publish_episode(ep)
            await asyncio.sleep(0.02)


@contextlib.asynccontextmanager
async def robot(port: int) -> AsyncIterator[FakeRobotLoop]:
    settings = TelemetrySettings(
        robot_id="r1", zenoh=ZenohSettings(listen=[f"tcp/127.0.0.1:{port}"]), jpeg_width_px=320
    )
    async with ZenohTelemetry(settings) as tel:
        loop = FakeRobotLoop(tel)
        task = asyncio.create_task(loop.run())
        try:
            yield loop
        finally:
            task.cancel()
            with contextlib.suppress(asyncio.CancelledError):
                await task


async def test_monitor_records_saves_frames_and_shows_the_robot(tmp_path: Path) -> None:
    port = free_port()
    record, frames = tmp_path / "run.jsonl", tmp_path / "frames"
    async with robot(port) as fake:
        rc, out, err = await monitor(
            "--connect", f"tcp/127.0.0.1:{port}", "--duration", "2", "--record", str(record),
            "--save-frames", str(frames),
        )  # fmt: skip
    assert rc == 0, err
    assert "robot r1 via tcp/127.0.0.1:" in out and "rf_q_learning" in out
    assert re.search(r"RMS \|e\| last 50\s+5\.00 px", out)  # |(3, −4)| = 5 on every step

    messages = list(read_recording(record))
    assert messages[0].kind is RecordKind.ALIVE and messages[0].alive is True
    assert all(m.error is None for m in messages)
    states = [m.record for m in messages if isinstance(m.record, StateRecord)]
    assert len(states) >= 20
    assert all(s == fake.states[s.t_s] for s in states)  # every recorded one as published
    times = [s.t_s for s in states]
    assert times == sorted(set(times))  # in order, no duplicates
    episodes = [m.record for m in messages if isinstance(m.record, EpisodeRecord)]
    assert episodes and all(e in fake.episodes for e in episodes)
    assert any(m.kind is RecordKind.HEALTH for m in messages)

    infos = [m for m in messages if isinstance(m.record, FrameInfo)]
    saved = sorted(frames.glob("frame_*.jpg"))
    assert infos and len(saved) == len(infos)
    for m in infos:
        assert isinstance(m.record, FrameInfo)
        path = frames / f"frame_{m.record.seq:08d}.jpg"
        assert path.read_bytes() == m.payload
        image = cv2.imdecode(np.frombuffer(m.payload, np.uint8), cv2.IMREAD_COLOR)
        assert image.shape == (240, 320, 3)  # scaled to jpeg_width_px
        assert m.record.target == TargetBox(x_px=150, y_px=110, width_px=20, height_px=20)


async def test_once_prints_one_dashboard_and_exits(tmp_path: Path) -> None:
    port = free_port()
    async with robot(port):
        rc, out, err = await monitor("--connect", f"tcp/127.0.0.1:{port}", "--once")
    assert rc == 0, err
    assert out.count("Tracking error") == 1 and "Health ok" in out


async def test_no_robot_gives_a_clear_message_and_nonzero_exit() -> None:
    port = free_port()
    rc, _, err = await monitor("--connect", f"tcp/127.0.0.1:{port}", "--wait", "0.5")
    assert rc == 2
    assert "no robot answered on alice/*/alive within 0.5 s" in err
    assert f"nothing answered at tcp/127.0.0.1:{port}" in err
    assert "Traceback" not in err


async def test_zenoh_without_a_robot_is_told_apart() -> None:
    port = free_port()
    config = zenoh.Config()
    config.insert_json5("listen/endpoints", json.dumps([f"tcp/127.0.0.1:{port}"]))
    config.insert_json5("scouting/multicast/enabled", "false")
    bystander = zenoh.open(config)  # a Zenoh peer with no robot token
    try:
        rc, _, err = await monitor(
            "--connect", f"tcp/127.0.0.1:{port}", "--wait", "0.5", "--robot", "r7"
        )
    finally:
        bystander.close()
    assert rc == 2
    assert "no robot answered on alice/r7/alive" in err and "connected to 1 Zenoh node(s)" in err


async def test_a_wrong_robot_id_is_told_the_ids_alive_and_the_command_for_one() -> None:
    port = free_port()
    async with robot(port):
        rc, _, err = await monitor(
            "--connect", f"tcp/127.0.0.1:{port}", "--wait", "0.5", "--robot", "r7"
        )
        assert rc == 2
        command = f"alice monitor --robot r1 --connect tcp/127.0.0.1:{port}"
        assert "alive there: r1" in err and f"`{command}`" in err
        rc, out, err = await monitor(*command.split()[2:], "--once")
    assert rc == 0, err
    assert "Tracking error" in out


def test_replay_renders_a_recording(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    from alice.monitor.dashboard import decode_sample

    path = tmp_path / "r.jsonl"
    with Recorder(path) as rec:
        for i, (ex, ey) in enumerate([(6.0, 8.0)] * 10):
            state = StateRecord(t_s=i, controller="sarsa", offset_x_px=ex, offset_y_px=ey)
            rec.write(decode_sample("alice/r5/state", state.to_json_bytes(), None, 10.0 + i))
    assert main(["monitor", "--replay", str(path), "--speed", "0"]) == 0
    out = capsys.readouterr().out
    assert "robot r5 via replay of" in out and "sarsa" in out
    assert re.search(r"RMS \|e\| last 50\s+10\.00 px", out)  # ten samples of |(6, 8)| = 10


@pytest.mark.parametrize(
    ("args", "fragment"),
    [
        (["--robot", "a/b"], "not a robot id"),
        (["--wait", "0"], "--wait must be a positive number"),
        (["--connect", "127.0.0.1:7447"], "is not <protocol>/<address>"),
        (["--connect", "tls/10.0.0.2:7447"], "needs tls_root_ca_path"),
        (["--connect", "tls/10.0.0.2:7447", "--tls-root-ca", "/nonexistent/ca.pem"], "ca.pem"),
        (["--replay", "/nonexistent/run.jsonl"], "does not exist"),
    ],
)
def test_bad_options_are_explained(
    args: list[str], fragment: str, capsys: pytest.CaptureFixture[str]
) -> None:
    assert main(["monitor", *args]) == 2
    err = capsys.readouterr().err
    assert err.startswith("alice monitor: error:") and fragment in err


async def test_a_robot_that_stops_is_shown_gone(tmp_path: Path) -> None:
    port = free_port()
    record = tmp_path / "gone.jsonl"
    async with robot(port):
        proc = await asyncio.create_subprocess_exec(
            sys.executable, "-m", "alice", "monitor", "--connect", f"tcp/127.0.0.1:{port}",
            "--duration", "2.5", "--record", str(record),
            stdout=asyncio.subprocess.PIPE, stderr=asyncio.subprocess.PIPE,
        )  # fmt: skip
        deadline_s = asyncio.get_running_loop().time() + PROCESS_TIMEOUT_S
        while not (record.exists() and "/state" in record.read_text()):
            assert asyncio.get_running_loop().time() < deadline_s, "monitor never got state"
            await asyncio.sleep(0.05)
    out, err = await asyncio.wait_for(proc.communicate(), PROCESS_TIMEOUT_S)
    assert proc.returncode == 0, err.decode()
    alive = [m.alive for m in read_recording(record) if m.kind is RecordKind.ALIVE]
    assert alive == [True, False]  # the token appeared, then went with the robot's session
    assert "GONE" in out.decode()
