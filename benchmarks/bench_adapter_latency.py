"""Benchmark the PIC link behind a USB-serial adapter's latency timer (issue 11 item 5).

    .venv/bin/python benchmarks/bench_adapter_latency.py --duration-s 60

For each adapter latency (default 0, 1 and 16 ms: none, the robot's udev setting, FTDI's
default) it runs ServoScheduler + SerialLink in this process against ``alice virtual-pic
--adapter-latency-ms L`` as its own process on a real pty, in alternating ``--slice-s``
slices (a fresh virtual PIC and session per slice, so every variant sees the same machine
noise), with a 50 Hz producer posting new pan/tilt setpoints. It reports missed windows,
session restarts (sessions beyond the first of each slice), reconnect attempts, reply
timeouts, and the reply latency — from the cycle that sent a HEARTBEAT to the arrival of
its STATUS at the host (the link's own receive timestamp, sampled every 2 ms, so a STATUS
that arrives together with the next one is not always seen) — as median/p90/max, with the
median's ratio to the 0 ms baseline of the same run. Prints a Markdown table and JSON.
"""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import json
import math
import os
import platform
import statistics
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from alice.clock import MonotonicClock
from alice.servo.protocol import Channel
from alice.servo.scheduler import CycleReport, ServoScheduler
from alice.servo.serial_link import SerialLink
from alice.servo.settings import ServoSettings

WARM_UP_S = 0.5


def _percentile(values: list[float], q: float) -> float:
    ordered = sorted(values)
    return ordered[max(1, math.ceil(q / 100 * len(ordered))) - 1] if ordered else math.nan


@dataclass
class Sample:
    """What one latency accumulated over its slices."""

    reply_s: list[float] = field(default_factory=list)
    cycles: int = 0
    missed: int = 0
    unsent: int = 0
    session_restarts: int = 0
    reconnect_attempts: int = 0
    reply_timeouts: int = 0

    def summary(self) -> dict[str, Any]:
        return {
            "cycles": self.cycles,
            "missed_windows": self.missed,
            "cycles_unsent": self.unsent,
            "session_restarts": self.session_restarts,
            "reconnect_attempts": self.reconnect_attempts,
            "reply_timeouts": self.reply_timeouts,
            "replies_seen": len(self.reply_s),
            "reply_p50_ms": statistics.median(self.reply_s) * 1e3 if self.reply_s else math.nan,
            "reply_p90_ms": _percentile(self.reply_s, 90) * 1e3,
            "reply_max_ms": max(self.reply_s, default=math.nan) * 1e3,
        }


async def _slice(latency_ms: float, slice_s: float, sample: Sample, tmp: Path) -> None:
    link_path = tmp / f"pic-{latency_ms:g}"
    pic = subprocess.Popen(
        [sys.executable, "-m", "alice", "virtual-pic", "--link", str(link_path),
         "--adapter-latency-ms", f"{latency_ms:g}"],
        stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True,
    )  # fmt: skip
    try:
        assert pic.stdout is not None and pic.stdout.readline().strip() == str(link_path)
        clock = MonotonicClock()
        async with SerialLink(ServoSettings(device=str(link_path)), clock) as link:
            sent_at: dict[int, float] = {}
            measuring = False

            def on_cycle(report: CycleReport) -> None:
                if report.sent:
                    sent_at[report.cycle & 0xFFFF] = clock.now_s()
                if measuring:
                    sample.cycles += 1
                    sample.missed += report.missed_windows
                    sample.unsent += not report.sent

            sched = ServoScheduler(link, link.settings.limits, clock, on_cycle=on_cycle)
            task = asyncio.create_task(sched.run())
            start_s, last_seq = clock.now_s(), -1
            timeouts0 = link.stats.reply_timeouts
            try:
                while (now_s := clock.now_s()) < start_s + WARM_UP_S + slice_s:
                    measuring = now_s >= start_s + WARM_UP_S
                    phase = 2 * math.pi * now_s / 2.0
                    sched.set_target_us(Channel.PAN, 1500 + 400 * math.sin(phase))
                    sched.set_target_us(Channel.TILT, 1500 + 300 * math.cos(phase))
                    status = link.status()
                    if measuring and status is not None and status.seq != last_seq:
                        last_seq = status.seq
                        sent_s = sent_at.get(status.value.host_cycle)
                        if sent_s is not None:
                            sample.reply_s.append(status.t_s - sent_s)
                    await asyncio.sleep(0.002)
            finally:
                task.cancel()
                with contextlib.suppress(asyncio.CancelledError):
                    await task
            sample.session_restarts += link.session - 1
            sample.reconnect_attempts += link.stats.reconnect_attempts
            sample.reply_timeouts += link.stats.reply_timeouts - timeouts0
    finally:
        pic.terminate()
        pic.wait(timeout=10)


async def _run(latencies: list[float], duration_s: float, slice_s: float) -> dict[float, Sample]:
    samples = {latency: Sample() for latency in latencies}
    rounds = max(1, round(duration_s / slice_s))
    with tempfile.TemporaryDirectory(prefix="bench-adapter-") as tmp:
        for k in range(rounds):
            for latency in latencies:
                await _slice(latency, slice_s, samples[latency], Path(tmp))
            print(f"round {k + 1}/{rounds} done", file=sys.stderr, flush=True)
    return samples


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--duration-s", type=float, default=60.0, help="per latency")
    parser.add_argument("--slice-s", type=float, default=10.0)
    parser.add_argument("--latencies-ms", type=float, nargs="+", default=[0.0, 1.0, 16.0])
    args = parser.parse_args()
    if 0.0 not in args.latencies_ms:
        parser.error("--latencies-ms must include 0 (the baseline the ratios refer to)")
    started = time.strftime("%Y-%m-%d %H:%M %Z")
    samples = asyncio.run(_run(args.latencies_ms, args.duration_s, args.slice_s))
    summary = {f"{lat:g}": s.summary() for lat, s in samples.items()}
    base_ms = summary["0"]["reply_p50_ms"]
    print(f"\n{started}, {platform.node()}, {os.cpu_count()} CPUs, load {os.getloadavg()[0]:.1f}")
    print(
        "| adapter latency | cycles | missed windows | session restarts | reconnects | reply "
        "timeouts | reply p50 / p90 / max | p50 vs 0 ms |"
    )
    print("|---|---|---|---|---|---|---|---|")
    for lat, s in summary.items():
        print(f"| {lat} ms | {s['cycles']} | {s['missed_windows']} | {s['session_restarts']} | "
              f"{s['reconnect_attempts']} | {s['reply_timeouts']} | {s['reply_p50_ms']:.2f} / "
              f"{s['reply_p90_ms']:.2f} / {s['reply_max_ms']:.2f} ms | "
              f"{s['reply_p50_ms'] / base_ms:.1f}× |")  # fmt: skip
    print(json.dumps({"started": started, "args": vars(args), "results": summary}, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
