"""Benchmark the 20 ms servo cycle against the virtual PIC on a real pty.

    .venv/bin/python benchmarks/bench_servo.py --duration-s 60

For each event loop (the default asyncio loop, uvloop, uvloop on SCHED_FIFO) and each
load (idle, one CPU-heavy neighbour process) it runs ServoScheduler + SerialLink in this
process for ``--duration-s`` (in alternating ``--slice-s`` slices, so every variant sees the same
machine noise) against ``alice virtual-pic`` running as its own process, and reports
lateness median/p99/max, missed windows, bytes and frames per cycle each way, and this
process's CPU time per cycle. Prints a Markdown table (for docs/BENCHMARKS.md) and JSON.
"""

from __future__ import annotations

import argparse
import asyncio
import json
import math
import os
import platform
import statistics
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable, Coroutine
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from alice.clock import MonotonicClock
from alice.servo.protocol import Channel
from alice.servo.scheduler import CycleReport, ServoScheduler
from alice.servo.serial_link import SerialLink
from alice.servo.settings import ServoSettings

BUSY_LOOP = "while True: pass"


def _percentile(values: list[float], q: float) -> float:
    ordered = sorted(values)
    return ordered[max(1, math.ceil(q / 100 * len(ordered))) - 1]


@dataclass
class Sample:
    """What one variant accumulated over its slices."""

    lateness_s: list[float] = field(default_factory=list)
    missed: int = 0
    tx_bytes: int = 0
    rx_bytes: int = 0
    tx_frames: int = 0
    rx_frames: int = 0
    cpu_s: float = 0.0
    reconnects: int = 0

    def summary(self) -> dict[str, Any]:
        cycles = len(self.lateness_s)
        return {
            "cycles": cycles,
            "lateness_p50_ms": statistics.median(self.lateness_s) * 1e3,
            "lateness_p99_ms": _percentile(self.lateness_s, 99) * 1e3,
            "lateness_max_ms": max(self.lateness_s) * 1e3,
            "missed_windows": self.missed,
            "tx_bytes_per_cycle": self.tx_bytes / cycles,
            "rx_bytes_per_cycle": self.rx_bytes / cycles,
            "tx_frames_per_cycle": self.tx_frames / cycles,
            "rx_frames_per_cycle": self.rx_frames / cycles,
            "cpu_us_per_cycle": self.cpu_s / cycles * 1e6,
            "reconnects": self.reconnects,
        }


async def _measure(device: str, duration_s: float, into: Sample) -> None:
    """One slice: connect, warm up 0.5 s, then measure for ``duration_s``."""
    measuring = False

    def observe(report: CycleReport) -> None:
        if measuring:
            into.lateness_s.append(report.lateness_s)
            into.missed += report.missed_windows

    async with SerialLink(ServoSettings(device=device)) as link:
        sched = ServoScheduler(link, link.settings.limits, MonotonicClock(), on_cycle=observe)
        task = asyncio.create_task(sched.run())
        await asyncio.sleep(0.5)  # warm-up, not measured
        measuring = True
        stats = link.stats
        tx0, rx0, txf0, rxf0 = stats.tx_bytes, stats.rx_bytes, stats.tx_frames, stats.rx_frames
        sessions0 = stats.sessions
        cpu0 = time.process_time()
        end = time.monotonic() + duration_s
        k = 0
        while time.monotonic() < end:  # a controller posting setpoints at 50 Hz
            sched.set_target_steps(Channel.PAN, 40 * math.sin(k / 25))
            sched.set_target_steps(Channel.TILT, 30 * math.cos(k / 25))
            k += 1
            await asyncio.sleep(0.02)
        into.cpu_s += time.process_time() - cpu0
        measuring = False
        task.cancel()
        into.tx_bytes += stats.tx_bytes - tx0
        into.rx_bytes += stats.rx_bytes - rx0
        into.tx_frames += stats.tx_frames - txf0
        into.rx_frames += stats.rx_frames - rxf0
        into.reconnects += stats.sessions - sessions0


def _run_loop(variant: str, main: Callable[[], Coroutine[Any, Any, None]]) -> None:
    """``asyncio`` | ``uvloop``, optionally ``+fifo``: this process on SCHED_FIFO priority 10
    for the run (what ``CPUSchedulingPolicy=fifo`` in a systemd unit gives the service)."""
    loop, _, policy = variant.partition("+")
    if policy == "fifo":
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(10))
    try:
        if loop == "uvloop":
            import uvloop

            uvloop.run(main())
        else:
            asyncio.run(main())
    finally:
        if policy == "fifo":
            os.sched_setscheduler(0, os.SCHED_OTHER, os.sched_param(0))


def _start_pic(tmp: str) -> tuple[subprocess.Popen[str], str]:
    path = str(Path(tmp) / "pic")
    proc = subprocess.Popen(
        [sys.executable, "-m", "alice", "virtual-pic", "--link", path],
        stdout=subprocess.PIPE,
        stderr=subprocess.DEVNULL,
        text=True,
    )
    assert proc.stdout is not None
    if proc.stdout.readline().strip() != path:
        proc.kill()
        raise SystemExit("alice virtual-pic did not print its path")
    return proc, path


def _interleaved(path: str, load: str, args: argparse.Namespace) -> list[dict[str, Any]]:
    """Run the variants in alternating slices so they share the machine's noise."""
    variants = args.loops.split(",")
    samples = {variant: Sample() for variant in variants}
    slices = max(1, math.ceil(args.duration_s / args.slice_s))
    for _ in range(slices):
        for variant in variants:
            duration_s = args.duration_s / slices
            _run_loop(variant, lambda v=variant, d=duration_s: _measure(path, d, samples[v]))
    rows = []
    for variant, sample in samples.items():
        row = sample.summary() | {"loop": variant, "load": load}
        print(json.dumps(row), flush=True)
        rows.append(row)
    return rows


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--duration-s", type=float, default=60.0)
    parser.add_argument("--loops", default="asyncio,uvloop,uvloop+fifo")
    parser.add_argument("--loads", default="idle,busy")
    parser.add_argument("--slice-s", type=float, default=10.0, help="variants alternate")
    parser.add_argument("--json", type=Path, default=None, help="also write results here")
    args = parser.parse_args()
    results = []
    with tempfile.TemporaryDirectory(prefix="bench-servo-") as tmp:
        pic, path = _start_pic(tmp)
        try:
            for load in args.loads.split(","):
                neighbour = None
                if load == "busy":
                    neighbour = subprocess.Popen([sys.executable, "-c", BUSY_LOOP])
                try:
                    results += _interleaved(path, load, args)
                finally:
                    if neighbour is not None:
                        neighbour.kill()
                        neighbour.wait()
        finally:
            pic.terminate()
            pic.wait(timeout=10)
    print(
        f"\n{args.duration_s:g} s per row in {args.slice_s:g} s slices; "
        f"{platform.node()} {platform.machine()}, "
        f"{os.cpu_count()} CPUs, Python {platform.python_version()}, "
        f"load average at end {os.getloadavg()[0]:.2f}\n"
    )
    print(
        "| load | loop | cycles | lateness p50 / p99 / max (ms) | missed | bytes/cycle tx / rx "
        "| frames/cycle tx / rx | host CPU µs/cycle |"
    )
    print("|---|---|---|---|---|---|---|---|")
    for r in results:
        print(
            f"| {r['load']} | {r['loop']} | {r['cycles']} | {r['lateness_p50_ms']:.2f} / "
            f"{r['lateness_p99_ms']:.2f} / {r['lateness_max_ms']:.2f} | {r['missed_windows']} | "
            f"{r['tx_bytes_per_cycle']:.1f} / {r['rx_bytes_per_cycle']:.1f} | "
            f"{r['tx_frames_per_cycle']:.2f} / {r['rx_frames_per_cycle']:.2f} | "
            f"{r['cpu_us_per_cycle']:.0f} |"
        )
    if args.json is not None:
        args.json.write_text(json.dumps(results, indent=1) + "\n", encoding="utf-8")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
