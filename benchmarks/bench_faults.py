"""The speeds the fault tests no longer assert: the control loop's pace while a fault runs.

    .venv/bin/python benchmarks/bench_faults.py [--window-s 10] [--skip-service]

The fault rows (tests/faults/) assert behaviour — control goes on, the PIC's watchdog
stays armed, a stuck subscriber does not hold the publisher — and leave the speeds here,
because on a shared machine a speed is the machine's as much as the code's:

1. publisher with a stuck subscriber: 300 ``publish_state`` + ``offer_frame`` (640×480)
   while the only subscriber sits in its first callback (the telemetry test's old
   "< 3 s" bound);
2. the real service (``alice run`` with a simulated camera, the virtual PIC in its own
   process on a pty, telemetry on — the fault suite's harness, tests/faults/conftest.py):
   control steps/s, servo cycles/s and missed windows over ``--window-s`` with no fault
   (baseline), with a Zenoh subscriber taking 200 ms per sample, while the coverage
   worker is SIGKILLed once a second, and with 1 % of the serial bytes corrupted — the
   fault rows' old "0.4–0.8 of a baseline" and "≥ 0.8 of the windows" bounds.

Prints a Markdown table (for docs/BENCHMARKS.md) and the raw figures as JSON.
"""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import json
import os
import platform
import signal
import subprocess
import sys
import tempfile
import textwrap
import threading
import time
from pathlib import Path
from typing import Any

import numpy as np

from alice.messages import Frame
from alice.telemetry.frames import FrameAnnotations
from alice.telemetry.publisher import ZenohTelemetry
from alice.telemetry.schema import StateRecord
from alice.telemetry.settings import TelemetrySettings
from alice.telemetry.zenoh_config import ZenohSettings, open_session

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))  # the fault suite's harness
from tests.faults.conftest import (  # noqa: E402
    AliceService,
    PicProcess,
    base_config,
    free_port,
    merged,
    wait_until,
)

ROBOT = "bench"
SLOW_SUBSCRIBER = textwrap.dedent(
    """
    import sys, time, zenoh
    cfg = zenoh.Config()
    cfg.insert_json5("mode", '"peer"')
    cfg.insert_json5("connect/endpoints", '["tcp/127.0.0.1:%s"]' % sys.argv[1])
    cfg.insert_json5("listen/endpoints", "[]")
    cfg.insert_json5("scouting/multicast/enabled", "false")
    with zenoh.open(cfg) as s:
        s.declare_subscriber("alice/%s/**" % sys.argv[2], lambda sample: time.sleep(0.2))
        print("ready", flush=True)
        sys.stdin.read()
    """
)


# -- 1. the publisher with a stuck subscriber ------------------------------------------------
async def stuck_subscriber_publish(n: int = 300) -> dict[str, float]:
    port = free_port()
    settings = TelemetrySettings(
        robot_id="r1", zenoh=ZenohSettings(listen=[f"tcp/127.0.0.1:{port}"])
    )
    release = threading.Event()
    seen: list[int] = []

    def stuck(sample: Any) -> None:
        seen.append(1)
        release.wait(30.0)

    async with ZenohTelemetry(settings) as tel:
        viewer = open_session(ZenohSettings(listen=[], connect=[f"tcp/127.0.0.1:{port}"]))
        try:
            viewer.declare_subscriber("alice/r1/*", stuck)
            while not tel.stats().has_subscribers:
                await asyncio.sleep(0.01)
            tel.publish_state(StateRecord(t_s=0.0, controller="sarsa"))
            while not seen:
                await asyncio.sleep(0.01)
            big = np.random.default_rng(0).integers(0, 255, (480, 640, 3), dtype=np.uint8)
            t0 = time.perf_counter()
            for i in range(1, n + 1):
                tel.publish_state(StateRecord(t_s=float(i), controller="sarsa"))
                tel.offer_frame(Frame(big, i, float(i)), FrameAnnotations(i, float(i)))
            elapsed_s = time.perf_counter() - t0
        finally:
            release.set()
            viewer.close()
    return {"records": n, "elapsed_s": elapsed_s, "per_record_us": elapsed_s / n * 1e6}


# -- 2. the service's pace under faults ------------------------------------------------------
def pace(service: AliceService, seconds: float) -> dict[str, float]:
    before, t0 = service.metrics(), time.monotonic()
    time.sleep(seconds)
    after, t1 = service.metrics(), time.monotonic()
    dt = t1 - t0

    def delta(name: str) -> float:
        return after[name] - before[name]

    return {
        "seconds": dt,
        "steps_per_s": delta("alice_steps_total") / dt,
        "cycles_per_s": delta("alice_servo_cycles_total") / dt,
        "missed_windows": delta("alice_servo_missed_windows_total"),
        "load_1min": os.getloadavg()[0],
    }


def worker_pid(service: AliceService) -> int | None:
    detail = service.health()["components"]["coverage"]["detail"]  # "worker <pid>, ..."
    word = detail.split(",")[0].split()[-1]
    return int(word) if word.isdigit() else None


def killing_workers(service: AliceService, seconds: float) -> dict[str, float]:
    """``pace`` while the coverage worker is SIGKILLed about once a second."""
    stop = threading.Event()

    def killer() -> None:
        while not stop.wait(1.0):
            pid = worker_pid(service)
            if pid is not None:
                with contextlib.suppress(ProcessLookupError):
                    os.kill(pid, signal.SIGKILL)

    thread = threading.Thread(target=killer, daemon=True)
    thread.start()
    try:
        return pace(service, seconds)
    finally:
        stop.set()
        thread.join()


def service_phases(window_s: float) -> dict[str, dict[str, float]]:
    with tempfile.TemporaryDirectory(prefix="bench-faults-") as tmp:
        directory = Path(tmp)
        port = free_port()
        pic = PicProcess(directory / "pic")
        config = merged(
            base_config(pic.link, directory / "state"),
            {
                "telemetry": {
                    "enabled": True,
                    "robot_id": ROBOT,
                    "frame_rate_hz": 10,
                    "zenoh": {"listen": [f"tcp/127.0.0.1:{port}"]},
                },
                "learning": {"t_min": 15, "t_max": 30},
            },
        )
        service = AliceService(config, directory / "alice", {})
        results: dict[str, dict[str, float]] = {}
        try:
            service.start()
            wait_until(lambda: service.status()["steps_total"] > 50, 60, "control steps")
            results["baseline"] = pace(service, window_s)

            script = directory / "slow.py"
            script.write_text(SLOW_SUBSCRIBER, encoding="utf-8")
            slow = subprocess.Popen(
                [sys.executable, str(script), str(port), ROBOT],
                stdin=subprocess.PIPE,
                stdout=subprocess.PIPE,
                text=True,
            )
            assert slow.stdout is not None and slow.stdout.readline().strip() == "ready"
            try:
                results["slow Zenoh subscriber (200 ms per sample)"] = pace(service, window_s)
            finally:
                slow.kill()
                slow.wait()

            results["coverage worker SIGKILLed every 1 s"] = killing_workers(service, window_s)

            pic.command("corrupt 0.01")
            try:
                results["1 % of serial bytes corrupted"] = pace(service, window_s)
            finally:
                pic.command("corrupt 0")
            results["baseline again"] = pace(service, window_s)
        finally:
            service.kill()
            pic.stop()
        return results


def markdown(stuck: dict[str, float], phases: dict[str, dict[str, float]]) -> str:
    lines = [
        f"publisher, stuck subscriber: {stuck['records']:.0f} publish_state + offer_frame in "
        f"{stuck['elapsed_s'] * 1e3:.0f} ms ({stuck['per_record_us']:.0f} µs each)",
    ]
    if phases:
        base = phases["baseline"]
        lines += [
            "",
            "| condition | steps/s | ÷ baseline | servo cycles/s | ÷ baseline | missed windows"
            " | load (1 min) |",
            "|---|---:|---:|---:|---:|---:|---:|",
        ]
        for name, p in phases.items():
            lines.append(
                f"| {name} | {p['steps_per_s']:.1f} | {p['steps_per_s'] / base['steps_per_s']:.2f}"
                f" | {p['cycles_per_s']:.1f} | {p['cycles_per_s'] / base['cycles_per_s']:.2f}"
                f" | {p['missed_windows']:.0f} in {p['seconds']:.0f} s | {p['load_1min']:.1f} |"
            )
    return "\n".join(lines)


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--window-s", type=float, default=10.0, help="length of each phase")
    parser.add_argument("--skip-service", action="store_true", help="only section 1")
    args = parser.parse_args()
    print(
        f"# bench_faults — {platform.machine()}, {os.cpu_count()} CPUs, Python "
        f"{platform.python_version()}, load {os.getloadavg()[0]:.2f} at start"
    )
    stuck = asyncio.run(stuck_subscriber_publish())
    phases = {} if args.skip_service else service_phases(args.window_s)
    print(markdown(stuck, phases))
    print(json.dumps({"stuck_subscriber": stuck, "service": phases}, indent=2))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
