"""``alice virtual-pic`` as a separate process: prints its path, serves the protocol,
resets on SIGUSR1, unplugs on SIGUSR2, exits 0 on SIGTERM."""

from __future__ import annotations

import asyncio
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

from alice.clock import MonotonicClock
from alice.servo.protocol import Channel, FaultCode
from alice.servo.scheduler import ServoScheduler
from alice.servo.serial_link import SerialLink
from alice.servo.settings import ServoSettings


async def _until(predicate: object, timeout_s: float) -> bool:
    assert callable(predicate)
    end = time.monotonic() + timeout_s
    while not predicate():
        if time.monotonic() > end:
            return False
        await asyncio.sleep(0.01)
    return True


async def test_virtual_pic_process(tmp_path: Path) -> None:
    link_path = tmp_path / "alice-pic"
    proc = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "alice",
            "virtual-pic",
            "--link",
            str(link_path),
            "--unplug-s",
            "0.3",
            "--adapter-latency-ms",
            "16",  # an FTDI adapter at its default: replies held up to 16 ms
        ],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    try:
        assert proc.stdout is not None
        assert proc.stdout.readline().strip() == str(link_path)
        assert os.path.realpath(link_path).startswith("/dev/pts/")
        async with SerialLink(ServoSettings(device=str(link_path))) as link:
            sched = ServoScheduler(link, link.settings.limits, MonotonicClock())
            task = asyncio.create_task(sched.run())
            sched.set_target_us(Channel.PAN, 1700)
            assert await _until(
                lambda: (s := link.status()) is not None and s.value.pulse_us[Channel.PAN] == 1700,
                3.0,
            )
            os.kill(proc.pid, signal.SIGUSR1)  # reset: the link restarts its session
            assert await _until(lambda: link.session == 2, 3.0)
            os.kill(proc.pid, signal.SIGUSR2)  # unplug for 0.3 s: the link reconnects
            assert await _until(lambda: link.session == 3, 4.0)
            status = link.status()
            assert status is not None and status.value.fault == FaultCode.NONE
            task.cancel()
        proc.send_signal(signal.SIGTERM)
        assert proc.wait(timeout=10) == 0
        assert not link_path.exists()  # the symlink is removed on exit
        assert proc.stderr is not None
        stderr = proc.stderr.read()
        assert "adapter latency 16 ms" in stderr and "target frames applied" in stderr
    finally:
        proc.kill()
        proc.wait(timeout=5)


def test_bad_rate_is_refused() -> None:
    result = subprocess.run(
        [sys.executable, "-m", "alice", "virtual-pic", "--corrupt-rate", "1.5"],
        capture_output=True,
        text=True,
        timeout=30,
        check=False,
    )
    assert result.returncode == 2
    assert "expected a probability in [0, 1], got 1.5" in result.stderr


def test_an_adapter_latency_outside_the_ftdi_range_is_refused() -> None:
    result = subprocess.run(
        [sys.executable, "-m", "alice", "virtual-pic", "--adapter-latency-ms", "300"],
        capture_output=True,
        text=True,
        timeout=30,
        check=False,
    )
    assert result.returncode == 2
    assert "--adapter-latency-ms must be 0..255" in result.stderr and "300" in result.stderr


def test_link_in_a_missing_directory_is_a_clear_error(tmp_path: Path) -> None:
    link = tmp_path / "no-such-dir" / "pic"
    result = subprocess.run(
        [sys.executable, "-m", "alice", "virtual-pic", "--link", str(link)],
        capture_output=True,
        text=True,
        timeout=30,
        check=False,
    )
    assert result.returncode == 2
    assert f"cannot create its link {str(link)!r}" in result.stderr
    assert "Traceback" not in result.stderr
