"""Benchmark what telemetry costs the control loop (the caller's side of every call).

    .venv/bin/python benchmarks/bench_telemetry.py            # ~30 s
    .venv/bin/python benchmarks/bench_telemetry.py --n 5000 --loop-s 10

Measured in one run, each with no subscriber and with a subscriber in another process:

* ``state``: ``publish_state(StateRecord)`` (validate-free model → JSON → put), against a
  bare ``Publisher.put`` of the same bytes (the baseline);
* ``frame``: ``offer_frame`` of a 640×480 frame that is accepted (the caller's cost: gate +
  hand-off to the worker thread), against the annotate + JPEG q80 encode it avoids doing on
  the loop, and a bare ``put`` of that JPEG (what the worker thread pays);
* ``loop``: a 20 ms absolute-deadline asyncio loop publishing state every tick and offering
  a frame every tick (10 Hz admitted), with the Zenoh sink vs the null sink: lateness.

Prints a Markdown table (for docs/BENCHMARKS.md) and the raw figures as JSON.
"""

from __future__ import annotations

import argparse
import asyncio
import json
import math
import os
import platform
import socket
import statistics
import subprocess
import sys
import time
from collections.abc import Callable
from typing import Any

import numpy as np
import numpy.typing as npt

from alice.clock import ManualClock
from alice.messages import Frame
from alice.sim.scene import background
from alice.telemetry.frames import FrameAnnotations, JpegFrameEncoder
from alice.telemetry.publisher import NullTelemetry, TelemetrySink, ZenohTelemetry
from alice.telemetry.schema import LoopTiming, RecordKind, StateRecord, TargetBox
from alice.telemetry.settings import TelemetrySettings
from alice.telemetry.zenoh_config import ZenohSettings

SUBSCRIBER = """
import json, os, sys, zenoh
c = zenoh.Config()
c.insert_json5("mode", '"peer"')
c.insert_json5("listen/endpoints", "[]")
c.insert_json5("connect/endpoints", json.dumps([sys.argv[1]]))
c.insert_json5("scouting/multicast/enabled", "false")
s = zenoh.open(c)
n = [0, 0]
def take(sample):
    n[0] += 1
    n[1] += len(sample.payload.to_bytes())
sub = s.declare_subscriber("alice/bench/*", take)
print("ready", flush=True)
sys.stdin.read()
print(json.dumps({"samples": n[0], "bytes": n[1]}), flush=True)
s.close()
os._exit(0)
"""


def percentile(values: list[float], q: float) -> float:
    ordered = sorted(values)
    return ordered[max(1, math.ceil(q / 100 * len(ordered))) - 1]


def summary_us(values_s: list[float]) -> dict[str, float]:
    us = [v * 1e6 for v in values_s]
    return {"median_us": statistics.median(us), "p99_us": percentile(us, 99), "n": len(us)}


def timed(call: Callable[[], object], n: int) -> list[float]:
    out = []
    for _ in range(n):
        t0 = time.perf_counter()
        call()
        out.append(time.perf_counter() - t0)
    return out


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def camera_frame() -> npt.NDArray[np.uint8]:
    """A rendered 640×480 sky scene with σ = 3 sensor noise (JPEG sizes like a camera's)."""
    rng = np.random.default_rng(0)
    scene = background(640, 480, seed=0).astype(np.int16)
    noisy = scene + rng.normal(0, 3, scene.shape).round().astype(np.int16)
    return np.clip(noisy, 0, 255).astype(np.uint8)


def state(i: int) -> StateRecord:
    return StateRecord(
        t_s=i * 0.02,
        controller="rf_q_learning",
        episode=3,
        episode_steps=i,
        state=i % 9,
        action=4,
        reward=0.93,
        offset_x_px=2.5,
        offset_y_px=-1.0,
        pan_steps=120,
        tilt_steps=-40,
        alpha_eff=0.0962,
        nu_bar=0.038,
        timing=LoopTiming(cycle_lateness_ms=0.4, locate_ms=0.15, frame_to_command_ms=21.0),
    )


async def calls(tel: ZenohTelemetry, clock: ManualClock, n: int) -> dict[str, Any]:
    frame = camera_frame()
    ann = FrameAnnotations(1, 0.0, TargetBox(x_px=300, y_px=220, width_px=40, height_px=40))
    publisher = tel._publishers[RecordKind.STATE]  # the baseline: a bare put, same bytes
    payload = state(0).to_json_bytes()
    records = [state(i) for i in range(n)]
    it = iter(records)
    out: dict[str, Any] = {
        "state_put_baseline": summary_us(timed(lambda: publisher.put(payload), n)),
        "state_publish": summary_us(timed(lambda: tel.publish_state(next(it)), n)),
    }
    encoder = JpegFrameEncoder(80, 640)
    jpeg = encoder(frame, ann).jpeg
    out["jpeg_bytes"] = len(jpeg)
    n_frames = max(50, n // 10)
    out["frame_encode_baseline"] = summary_us(timed(lambda: encoder(frame, ann), n_frames))
    frame_pub = tel._publishers[RecordKind.FRAME]
    out["frame_put_jpeg"] = summary_us(timed(lambda: frame_pub.put(jpeg), n_frames))
    offer = []
    for _ in range(n_frames):
        clock.advance(0.1)
        t0 = time.perf_counter()
        outcome = tel.offer_frame(Frame(frame, 0, 0.0), ann)
        offer.append(time.perf_counter() - t0)
        assert outcome.name == "ACCEPTED", outcome
        await asyncio.to_thread(tel._worker.wait_idle, 5.0)  # type: ignore[union-attr]
    out["frame_offer"] = summary_us(offer)
    return out


async def loop_lateness(
    sink: TelemetrySink, duration_s: float, call_s: dict[str, list[float]]
) -> list[float]:
    frame = camera_frame()
    loop = asyncio.get_running_loop()
    period_s = 0.02
    start_s = loop.time() + 0.1
    lateness_ms: list[float] = []
    for k in range(int(duration_s / period_s)):
        deadline_s = start_s + k * period_s
        while (remaining_s := deadline_s - loop.time()) > 0:
            await asyncio.sleep(remaining_s)
        lateness_ms.append((loop.time() - deadline_s) * 1e3)
        record = state(k)
        t0 = time.perf_counter()
        sink.publish_state(record)
        t1 = time.perf_counter()
        sink.offer_frame(Frame(frame, k, deadline_s), FrameAnnotations(k, deadline_s))
        call_s["publish_state"].append(t1 - t0)
        call_s["offer_frame"].append(time.perf_counter() - t1)
    return lateness_ms


def start_subscriber(endpoint: str) -> subprocess.Popen[str]:
    proc = subprocess.Popen(
        [sys.executable, "-c", SUBSCRIBER, endpoint],
        stdin=subprocess.PIPE,
        stdout=subprocess.PIPE,
        text=True,
    )
    assert proc.stdout is not None and proc.stdout.readline().strip() == "ready"
    return proc


def stop_subscriber(proc: subprocess.Popen[str]) -> dict[str, int]:
    try:
        out, _ = proc.communicate("", timeout=30)
    finally:
        proc.kill()
    result: dict[str, int] = json.loads(out.strip().splitlines()[-1])
    return result


async def run(n: int, loop_s: float) -> dict[str, Any]:
    results: dict[str, Any] = {}
    for with_sub in (False, True):
        port = free_port()
        endpoint = f"tcp/127.0.0.1:{port}"
        settings = TelemetrySettings(robot_id="bench", zenoh=ZenohSettings(listen=[endpoint]))
        clock = ManualClock()
        async with ZenohTelemetry(settings, clock=clock) as tel:
            proc = start_subscriber(endpoint) if with_sub else None
            if proc is not None:
                while not tel.stats().has_subscribers:
                    await asyncio.sleep(0.01)
            label = "subscriber" if with_sub else "no_subscriber"
            results[label] = await calls(tel, clock, n)
            if proc is not None:
                results[label]["received"] = stop_subscriber(proc)
    port = free_port()
    endpoint = f"tcp/127.0.0.1:{port}"
    settings = TelemetrySettings(robot_id="bench", zenoh=ZenohSettings(listen=[endpoint]))
    pooled: dict[str, list[float]] = {"loop_null": [], "loop_zenoh": []}
    paced: dict[str, list[float]] = {"publish_state": [], "offer_frame": []}
    async with ZenohTelemetry(settings) as tel:
        proc = start_subscriber(endpoint)
        for _ in range(2):  # alternate, so a change in the machine's load hits both alike
            ignored: dict[str, list[float]] = {"publish_state": [], "offer_frame": []}
            pooled["loop_null"] += await loop_lateness(NullTelemetry(), loop_s / 2, ignored)
            pooled["loop_zenoh"] += await loop_lateness(tel, loop_s / 2, paced)
        stats = tel.stats().model_dump()
        stop_subscriber(proc)
    for name, lateness_ms in pooled.items():
        results[name] = {
            "median_ms": statistics.median(lateness_ms),
            "p99_ms": percentile(lateness_ms, 99),
            "max_ms": max(lateness_ms),
            "n": len(lateness_ms),
        }
    results["loop_zenoh"]["stats"] = stats
    results["paced"] = {name: summary_us(values) for name, values in paced.items()}
    return results


ENCODE = "frame_encode_baseline"


def markdown(r: dict[str, Any]) -> str:
    lines = [
        "| call (caller's side) | no subscriber median / p99 µs | subscriber median / p99 µs "
        "| median ÷ its baseline (with subscriber) |",
        "|---|---|---|---|",
    ]
    rows = [
        ("bare `put` of the state JSON (baseline)", "state_put_baseline", "state_put_baseline"),
        ("`publish_state(StateRecord)`", "state_publish", "state_put_baseline"),
        (
            "annotate + JPEG q80 640×480 (baseline)",
            "frame_encode_baseline",
            "frame_encode_baseline",
        ),
        ("bare `put` of that JPEG (worker thread)", "frame_put_jpeg", ENCODE),
        ("`offer_frame` accepted (event loop)", "frame_offer", ENCODE),
    ]
    for name, key, base in rows:
        a, b = r["no_subscriber"][key], r["subscriber"][key]
        ratio = b["median_us"] / r["subscriber"][base]["median_us"]
        lines.append(
            f"| {name} | {a['median_us']:.1f} / {a['p99_us']:.1f} | "
            f"{b['median_us']:.1f} / {b['p99_us']:.1f} | {ratio:.3f} |"
        )
    ln, lz = r["loop_null"], r["loop_zenoh"]
    lines += [
        "",
        "| 20 ms loop, state every tick + frame offered every tick | median ms | p99 ms | max ms "
        "| ticks |",
        "|---|---|---|---|---|",
        f"| null sink (baseline) | {ln['median_ms']:.2f} | {ln['p99_ms']:.2f} | "
        f"{ln['max_ms']:.2f} | {ln['n']} |",
        f"| Zenoh sink, subscriber in another process | {lz['median_ms']:.2f} | "
        f"{lz['p99_ms']:.2f} | {lz['max_ms']:.2f} | {lz['n']} |",
        "",
        "| in that loop (50 Hz, subscriber present) | median µs | p99 µs | calls |",
        "|---|---|---|---|",
    ]
    for name, v in r["paced"].items():
        lines.append(f"| `{name}` | {v['median_us']:.1f} | {v['p99_us']:.1f} | {v['n']} |")
    return "\n".join(lines)


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--n", type=int, default=3000, help="calls per measurement")
    parser.add_argument("--loop-s", type=float, default=8.0, help="seconds per loop run")
    args = parser.parse_args()
    results = asyncio.run(run(args.n, args.loop_s))
    results["machine"] = {
        "python": platform.python_version(),
        "cpus": os.cpu_count(),
        "load_avg": os.getloadavg(),
        "platform": platform.platform(),
    }
    print(markdown(results))
    print(json.dumps(results, indent=1, default=str))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
