"""The onboard service under load: issue 5's performance list, measured from outside.

    .venv/bin/python benchmarks/bench_service.py [--seconds 60] [--status-hz 100]
        [--set ALICE_<SECTION>__<KEY>=VALUE ...]

Starts ``alice run --sim`` (640×480 at 30 fps, telemetry on with frames at 10 Hz, episodes
of 60–120 steps ≈ every 2–4 s, RF Q-learning so every episode end runs a ν̄ update in the
worker), subscribes to its Zenoh telemetry, hammers ``GET /status`` at ``--status-hz``, and
samples the daemon's CPU and RSS from /proc. Reports:

* frame-to-servo-command latency (capture → the servo cycle that sends it) median / p99,
  from the state records;
* servo cycle lateness p50 / p99 / max and missed windows (the scheduler's own counters,
  from the last health record);
* the largest gap between processed frames that overlaps a coverage update, against the
  largest gap otherwise (update = episode end → its episode record);
* CPU (% of one core: the daemon process alone, and with its worker processes) and RSS.
"""

from __future__ import annotations

import argparse
import asyncio
import itertools
import json
import os
import platform
import signal
import socket
import statistics
import sys
import tempfile
import threading
import time
from pathlib import Path
from typing import Any

import httpx
import numpy as np

from alice.telemetry.zenoh_config import ZenohSettings, open_session

ROBOT = "bench"
TOKEN = "bench-token-0123456789abcdef"
CLK_TCK = os.sysconf("SC_CLK_TCK")


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def cpu_s(pid: int) -> float:
    """User + system CPU seconds of ``pid``."""
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / CLK_TCK


SIMULATED_DEVICES = ("virtual-pic", "sim-camera")  # kernel thread names (alice/threads.py)


def thread_cpu_s(pid: int) -> dict[str, float]:
    """CPU seconds of ``pid``'s threads, summed by kernel thread name."""
    out: dict[str, float] = {}
    for task in Path(f"/proc/{pid}/task").iterdir():
        try:
            stat = (task / "stat").read_text()
        except OSError:  # the thread ended meanwhile
            continue
        name = stat[stat.index("(") + 1 : stat.rindex(")")]
        fields = stat.rsplit(")", 1)[1].split()
        out[name] = out.get(name, 0.0) + (int(fields[11]) + int(fields[12])) / CLK_TCK
    return out


def rss_mib(pid: int) -> float:
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        if line.startswith("VmRSS:"):
            return int(line.split()[1]) / 1024
    return 0.0


def children(pid: int) -> list[int]:
    """All descendants of ``pid`` (the fork server and the coverage worker)."""
    out: list[int] = []
    frontier = [pid]
    while frontier:
        parent = frontier.pop()
        for task in Path(f"/proc/{parent}/task").iterdir():
            kids = (task / "children").read_text().split()
            out += [int(k) for k in kids]
            frontier += [int(k) for k in kids]
    return out


def write_config(tmp: Path, api_port: int, zenoh_port: int) -> Path:
    config = tmp / "alice.toml"
    config.write_text(
        f"""
[loop]
controller = "rf_q_learning"
[learning]
t_min = 60
t_max = 120
[api]
port = {api_port}
[telemetry]
robot_id = "{ROBOT}"
frame_rate_hz = 10
[telemetry.zenoh]
listen = ["tcp/127.0.0.1:{zenoh_port}"]
[store]
directory = "{tmp / "state"}"
""",
        encoding="utf-8",
    )
    return config


class Records:
    def __init__(self) -> None:
        self.lock = threading.Lock()
        self.items: list[tuple[str, dict[str, Any]]] = []

    def __call__(self, sample: Any) -> None:
        kind = str(sample.key_expr).rsplit("/", 1)[-1]
        if kind in ("state", "episode", "health"):
            data = json.loads(sample.payload.to_bytes())
            with self.lock:
                self.items.append((kind, data))

    def of(self, kind: str) -> list[dict[str, Any]]:
        with self.lock:
            return [d for k, d in self.items if k == kind]


async def hammer(port: int, rate_hz: float, stop: asyncio.Event, counts: dict[str, int]) -> None:
    period_s = 1.0 / rate_hz
    async with httpx.AsyncClient(base_url=f"http://127.0.0.1:{port}", timeout=2.0) as http:
        next_s = time.monotonic()
        while not stop.is_set():
            try:
                answer = await http.get("/status")
                counts[str(answer.status_code)] = counts.get(str(answer.status_code), 0) + 1
            except httpx.HTTPError:
                counts["error"] = counts.get("error", 0) + 1
            next_s += period_s
            await asyncio.sleep(max(0.0, next_s - time.monotonic()))


def q(values: list[float], p: float) -> float:
    return float(np.percentile(np.asarray(values), p)) if values else float("nan")


def frame_gaps(
    states: list[dict[str, Any]], episodes: list[dict[str, Any]]
) -> tuple[float, float, int]:
    """(largest gap overlapping an update, largest gap otherwise, updates seen), in ms."""
    times = [s["t_s"] for s in states]
    ends: dict[int, float] = {}
    for s in states:  # the first state of episode k+1 marks episode k's end
        ends.setdefault(s["episode"], s["t_s"])
    windows = []
    for e in episodes:
        start = ends.get(e["episode"] + 1)
        if start is not None and e["t_s"] >= start:
            windows.append((start, e["t_s"]))
    during, other = [0.0], [0.0]
    for a, b in itertools.pairwise(times):
        gap = (b - a) * 1e3
        overlaps = any(a < w1 and b > w0 for w0, w1 in windows)
        (during if overlaps else other).append(gap)
    return max(during), max(other), len(windows)


async def main(seconds: float, status_hz: float, overrides: list[str]) -> None:
    tmp = Path(tempfile.mkdtemp(prefix="alice-bench-"))
    api_port, zenoh_port = free_port(), free_port()
    config = write_config(tmp, api_port, zenoh_port)
    env = {k: v for k, v in os.environ.items() if not k.startswith("ALICE_")}
    env["ALICE_API_TOKEN"] = TOKEN
    for item in overrides:  # e.g. ALICE_LOOP__GC_FREEZE=false, for an A/B in one session
        key, _, value = item.partition("=")
        env[key] = value
    proc = await asyncio.create_subprocess_exec(
        sys.executable,
        "-m",
        "alice",
        "run",
        "--sim",
        "--config",
        str(config),
        "--log-level",
        "WARNING",
        stdout=asyncio.subprocess.PIPE,
        env=env,
    )
    assert proc.stdout is not None
    while b"control API" not in await proc.stdout.readline():
        pass
    records = Records()
    session = open_session(ZenohSettings(listen=[], connect=[f"tcp/127.0.0.1:{zenoh_port}"]))
    session.declare_subscriber(f"alice/{ROBOT}/**", records)
    await asyncio.sleep(3.0)  # warm-up: the first episodes, JIT-free but caches warm
    with records.lock:
        records.items.clear()
    pids = [proc.pid, *children(proc.pid)]
    cpu0 = {p: cpu_s(p) for p in pids}
    threads0 = thread_cpu_s(proc.pid)
    rss_start = rss_mib(proc.pid)
    stop, counts = asyncio.Event(), {}
    client = asyncio.create_task(
        hammer(api_port, status_hz, stop, counts) if status_hz > 0 else stop.wait()
    )
    t0 = time.monotonic()
    rss_samples = []
    for _ in range(10):  # RSS at every tenth of the run: warm-up growth vs a leak
        await asyncio.sleep(seconds / 10)
        rss_samples.append(rss_mib(proc.pid))
    wall_s = time.monotonic() - t0
    cpu1 = {p: cpu_s(p) for p in pids}
    threads1 = thread_cpu_s(proc.pid)
    rss_end = rss_mib(proc.pid)
    stop.set()
    await client
    session.close()
    proc.send_signal(signal.SIGTERM)
    code = await proc.wait()

    states, episodes = records.of("state"), records.of("episode")
    health = records.of("health")[-1]
    servo = health["components"]["servo"]["counters"]
    f2c = [
        s["timing"]["frame_to_command_ms"] for s in states if s["timing"].get("frame_to_command_ms")
    ]
    during, other, n_updates = frame_gaps(states, episodes)
    daemon_pct = 100 * (cpu1[proc.pid] - cpu0[proc.pid]) / wall_s
    all_pct = 100 * sum(cpu1[p] - cpu0[p] for p in pids) / wall_s
    per_thread = {
        name: 100 * (t - threads0.get(name, 0.0)) / wall_s for name, t in threads1.items()
    }
    sim_pct = sum(per_thread.get(name, 0.0) for name in SIMULATED_DEVICES)
    runtime = health["components"].get("runtime", {}).get("counters", {})
    print(
        f"machine: {platform.machine()}, {os.cpu_count()} cpu, Python {platform.python_version()}"
    )
    print(f"load average {os.getloadavg()}; ran {wall_s:.0f} s; daemon exit code {code}")
    print(f"status requests: {counts or 'none'} ({sum(counts.values()) / wall_s:.0f}/s)")
    print(f"state records {len(states)} ({len(states) / wall_s:.1f}/s), episodes {len(episodes)}")
    print("\n| measure | value | target |")
    print("|---|---|---|")
    print(f"| frame → servo command, median | {statistics.median(f2c):.1f} ms | |")
    print(f"| frame → servo command, p99 | {q(f2c, 99):.1f} ms | ≤ 53 ms (window + frame) |")
    print(
        f"| servo lateness p50 / p99 / max | {servo['lateness_p50_ms']:.2f} / "
        f"{servo['lateness_p99_ms']:.2f} / {servo['lateness_max_ms']:.2f} ms "
        f"(max at cycle {servo.get('lateness_max_cycle', 0):.0f}) | p99 ≤ 3 ms |"
    )
    print(
        f"| missed servo windows (whole run) | {servo['missed_windows']:.0f} of "
        f"{servo['cycles']:.0f} cycles | 0 |"
    )
    print(
        f"| largest frame gap during a ν̄ update ({n_updates} updates) | {during:.1f} ms | "
        f"no more than otherwise |"
    )
    print(f"| largest frame gap otherwise | {other:.1f} ms | |")
    print(f"| CPU, daemon process (incl. simulated devices) | {daemon_pct:.1f} % of a core | |")
    print(
        f"| CPU, daemon without the simulated devices | {daemon_pct - sim_pct:.1f} % of a core "
        "| ≤ 15 % |"
    )
    print(f"| CPU, daemon + fork server + worker | {all_pct:.1f} % of a core | |")
    if runtime:
        pauses = [
            f"{runtime.get(f'gc{g}_max_ms', 0):.2f} ms ({runtime.get(f'gc{g}_collections', 0):.0f})"
            for g in (0, 1, 2)
        ]
        print(f"| GC pause max, gen 0 / 1 / 2 (collections) | {' / '.join(pauses)} | |")
    print(
        f"| RSS at start / after {wall_s:.0f} s | {rss_start:.0f} / {rss_end:.0f} MiB | no growth |"
    )
    samples = " ".join(f"{r:.0f}" for r in rss_samples)
    print(f"| RSS every {wall_s / 10:.0f} s | {samples} MiB | |")
    print("\nCPU by thread (% of a core; simulated devices: " + ", ".join(SIMULATED_DEVICES) + ")")
    for name, pct in sorted(per_thread.items(), key=lambda kv: -kv[1]):
        if pct >= 0.05:
            print(f"  {name:16s} {pct:5.1f}")


if __name__ == "__main__":
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seconds", type=float, default=60.0)
    parser.add_argument("--status-hz", type=float, default=100.0)
    parser.add_argument(
        "--set",
        action="append",
        default=[],
        metavar="ALICE_SECTION__KEY=VALUE",
        help="a settings override for the daemon (repeatable)",
    )
    opts = parser.parse_args()
    bad = [item for item in opts.set if not item.startswith("ALICE_") or "=" not in item]
    if bad:
        parser.error(f"--set takes ALICE_<SECTION>__<KEY>=VALUE, got {bad}")
    asyncio.run(main(opts.seconds, opts.status_hz, opts.set))
