"""Soak: the simulated robot under sustained load for a long time; does anything degrade?

    .venv/bin/python benchmarks/soak.py [--seconds 600] [--status-hz 50] [--json FILE]
    make soak     # SOAK_S=600 by default; CI runs 60 s (tests/faults/test_soak_short.py)

Starts ``alice run --sim`` (640×480 at 30 fps, telemetry on with frames at 10 Hz, RF
Q-learning with short episodes — T_min 20, T_max 40 steps, one ν̄ update in the worker
process every second or so), subscribes to every telemetry record over Zenoh, hammers
``GET /status`` at ``--status-hz`` and samples the daemon's RSS every ``--sample-s``.
At the end it stops the daemon with SIGTERM and reports:

* servo cycle lateness median / p99 (state records carry the lateness of the newest cycle;
  the scheduler's own recent p99 and all-time max from the last health record);
* missed windows and cycles (the scheduler's counters);
* frame gaps: the largest gap between consecutive control steps and how many exceed 200 ms;
* RSS over time (daemon alone, and with its worker processes), with a least-squares growth
  slope after the warm-up;
* GC pauses per generation (count and longest, from the health record's ``runtime``);
* errors: HTTP answers other than 200, ERROR lines / tracebacks in the daemon's log, invalid
  telemetry, updates that failed, a non-zero exit.

Exit status: 1 on any error or when RSS grows beyond ``--max-rss-growth-mib`` after the
warm-up (first 30 %, at most 60 s) *and* still grows faster than ``--max-rss-slope-mib-per-h``
over the last half (a leak keeps growing; buffers filling up early do not); 0 otherwise.
Missed windows are reported, not failed on (the machine is usually shared;
``--max-missed-windows N`` makes them fail).
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import signal
import socket
import subprocess
import sys
import tempfile
import threading
import time
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import httpx
import numpy as np

from alice.telemetry.zenoh_config import ZenohSettings, open_session

ROBOT = "soak"
TOKEN = "soak-token-0123456789abcdef"
GAP_LIMIT_MS = 200.0
READY_MARK = "control API"


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def rss_mib(pid: int) -> float:
    try:
        for line in Path(f"/proc/{pid}/status").read_text().splitlines():
            if line.startswith("VmRSS:"):
                return int(line.split()[1]) / 1024.0
    except OSError:
        pass
    return 0.0


def descendants(pid: int) -> list[int]:
    out: list[int] = []
    frontier = [pid]
    while frontier:
        parent = frontier.pop()
        try:
            tasks = list(Path(f"/proc/{parent}/task").iterdir())
        except OSError:
            continue
        for task in tasks:
            try:
                kids = [int(k) for k in (task / "children").read_text().split()]
            except OSError:
                continue
            out += kids
            frontier += kids
    return out


def config_text(state_dir: Path, api_port: int, zenoh_port: int) -> str:
    return f"""
[loop]
controller = "rf_q_learning"
[learning]
t_min = 20
t_max = 40
[api]
port = {api_port}
[telemetry]
robot_id = "{ROBOT}"
frame_rate_hz = 10
[telemetry.zenoh]
listen = ["tcp/127.0.0.1:{zenoh_port}"]
[store]
directory = "{state_dir}"
"""


@dataclass
class Telemetry:
    """What a plain Zenoh subscriber received."""

    lock: threading.Lock = field(default_factory=threading.Lock)
    step_t_s: list[float] = field(default_factory=list)
    lateness_ms: list[float] = field(default_factory=list)
    frames: int = 0
    episodes: int = 0
    health: dict[str, Any] | None = None
    undecodable: int = 0

    def __call__(self, sample: Any) -> None:
        kind = str(sample.key_expr).rsplit("/", 1)[-1]
        with self.lock:
            if kind == "frame":
                self.frames += 1
                return
            try:
                data = json.loads(sample.payload.to_bytes())
            except ValueError:
                self.undecodable += 1
                return
            if kind == "state":
                self.step_t_s.append(float(data["t_s"]))
                late = (data.get("timing") or {}).get("cycle_lateness_ms")
                if late is not None:
                    self.lateness_ms.append(float(late))
            elif kind == "episode":
                self.episodes += 1
            elif kind == "health":
                self.health = data


@dataclass
class StatusLoad:
    """``GET /status`` at a fixed rate from a thread; answers counted by status code."""

    port: int
    rate_hz: float
    counts: dict[str, int] = field(default_factory=dict)
    stop: threading.Event = field(default_factory=threading.Event)

    def run(self) -> None:
        period_s = 1.0 / self.rate_hz
        next_s = time.monotonic()
        with httpx.Client(base_url=f"http://127.0.0.1:{self.port}", timeout=5.0) as http:
            while not self.stop.is_set():
                try:
                    key = str(http.get("/status").status_code)
                except httpx.HTTPError as exc:
                    key = type(exc).__name__
                self.counts[key] = self.counts.get(key, 0) + 1
                next_s = max(next_s + period_s, time.monotonic() - period_s)
                self.stop.wait(max(0.0, next_s - time.monotonic()))


@dataclass
class Daemon:
    proc: subprocess.Popen[bytes]
    port: int
    log_path: Path


@contextmanager
def daemon(tmp: Path, zenoh_port: int) -> Iterator[Daemon]:
    api_port = free_port()
    config = tmp / "alice.toml"
    config.write_text(config_text(tmp / "state", api_port, zenoh_port), encoding="utf-8")
    env = {k: v for k, v in os.environ.items() if not k.startswith(("ALICE_", "NOTIFY_"))}
    env["ALICE_API_TOKEN"] = TOKEN
    out_path, log_path = tmp / "stdout.log", tmp / "stderr.log"
    with out_path.open("wb") as out, log_path.open("wb") as err:
        proc = subprocess.Popen(
            [sys.executable, "-m", "alice", "run", "--sim", "--config", str(config)],
            stdout=out,
            stderr=err,
            stdin=subprocess.DEVNULL,
            env=env,
        )
    try:
        deadline_s = time.monotonic() + 60.0
        while READY_MARK not in out_path.read_text(errors="replace"):
            if proc.poll() is not None or time.monotonic() > deadline_s:
                raise SystemExit(f"soak: alice run did not start:\n{log_path.read_text()[-3000:]}")
            time.sleep(0.1)
        yield Daemon(proc, api_port, log_path)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()


def slope_per_h(samples: list[tuple[float, float]]) -> float:
    """Least-squares slope of (t_s, MiB) in MiB per hour (0 with fewer than 3 samples)."""
    if len(samples) < 3:
        return 0.0
    t, y = np.asarray(samples).T
    return float(np.polyfit(t, y, 1)[0] * 3600.0)


def log_errors(text: str) -> list[str]:
    return [line for line in text.splitlines() if " ERROR " in line or line.startswith("Traceback")]


@dataclass
class Report:
    command: str
    machine: str
    seconds: float
    load_before: tuple[float, float, float]
    load_after: tuple[float, float, float]
    steps: int
    episodes: int
    frames: int
    lateness_ms: dict[str, float]
    missed_windows: float
    cycles: float
    frame_gap_ms: dict[str, float]
    rss_mib: dict[str, float]
    rss_samples: list[tuple[float, float, float]]
    http: dict[str, int]
    errors: list[str]
    exit_code: int | None
    failures: list[str]
    gc: dict[str, float]
    steal_s: dict[str, float] = field(default_factory=dict)
    moments: dict[str, float] = field(default_factory=dict)


def cpu_steal_s() -> dict[str, float]:
    """Time each CPU (and "cpu", all) was stolen by the hypervisor since boot, in seconds:
    a vCPU not running is a late servo cycle that no code of ours can prevent."""
    hz = os.sysconf("SC_CLK_TCK")
    out: dict[str, float] = {}
    with open("/proc/stat") as f:
        for line in f:
            parts = line.split()
            if parts and parts[0].startswith("cpu") and len(parts) > 8:
                out[parts[0]] = int(parts[8]) / hz
    return out


def moments(health: dict[str, Any] | None) -> dict[str, float]:
    """When (the daemon's monotonic clock) the latest cycle was due, the newest missed window
    fell and each generation's longest GC pass began, with each one's distance to the latest
    cycle: is the one slow moment of a run a collection?"""
    components = (health or {}).get("components", {})
    servo = components.get("servo", {}).get("counters", {})
    gc = components.get("runtime", {}).get("counters", {})
    out = {
        "latest_cycle_due_s": float(servo.get("lateness_max_at_s", 0.0)),
        "newest_missed_due_s": float(servo.get("missed_last_at_s", 0.0)),
    }
    for g in (0, 1, 2):
        at_s = float(gc.get(f"gc{g}_max_at_s", 0.0))
        out[f"gc{g}_longest_at_s"] = at_s
        if at_s and out["latest_cycle_due_s"]:
            out[f"gc{g}_longest_minus_latest_cycle_ms"] = (at_s - out["latest_cycle_due_s"]) * 1e3
    return out


def measure(args: argparse.Namespace, tmp: Path) -> Report:
    zenoh_port = free_port()
    load_before = os.getloadavg()
    steal_before = cpu_steal_s()
    tel = Telemetry()
    with daemon(tmp, zenoh_port) as d:
        session = open_session(ZenohSettings(listen=[], connect=[f"tcp/127.0.0.1:{zenoh_port}"]))
        session.declare_subscriber(f"alice/{ROBOT}/**", tel)
        load = StatusLoad(d.port, args.status_hz)
        hammer = threading.Thread(target=load.run, name="status-load", daemon=True)
        hammer.start()
        rss: list[tuple[float, float, float]] = []
        t0 = time.monotonic()
        next_print_s = t0
        while (now := time.monotonic()) - t0 < args.seconds:
            if d.proc.poll() is not None:
                break
            total = rss_mib(d.proc.pid) + sum(rss_mib(p) for p in descendants(d.proc.pid))
            rss.append((now - t0, rss_mib(d.proc.pid), total))
            if now >= next_print_s:
                with tel.lock:
                    steps = len(tel.step_t_s)
                print(
                    f"soak: {now - t0:5.0f} s  steps {steps}  RSS {rss[-1][1]:.1f} MiB"
                    f" (+workers {total:.1f})  load {os.getloadavg()[0]:.2f}",
                    flush=True,
                )
                next_print_s = now + max(30.0, args.seconds / 10)
            time.sleep(args.sample_s)
        elapsed_s = time.monotonic() - t0
        load.stop.set()
        hammer.join(timeout=10)
        time.sleep(1.5)  # one more health record
        with tel.lock:
            health = tel.health
        session.close()
        exit_code: int | None = None
        if d.proc.poll() is None:
            d.proc.send_signal(signal.SIGTERM)
            try:
                exit_code = d.proc.wait(timeout=30)
            except subprocess.TimeoutExpired:
                exit_code = None
        else:
            exit_code = d.proc.returncode
        errors = log_errors(d.log_path.read_text(errors="replace"))
    steal_after = cpu_steal_s()
    report = summarise(
        args,
        elapsed_s=elapsed_s,
        load_before=load_before,
        tel=tel,
        health=health,
        rss=rss,
        http=load.counts,
        errors=errors,
        exit_code=exit_code,
    )
    report.steal_s = {
        cpu: round(steal_after[cpu] - t, 2) for cpu, t in steal_before.items() if cpu in steal_after
    }
    report.moments = moments(health)
    return report


def summarise(
    args: argparse.Namespace,
    *,
    elapsed_s: float,
    load_before: tuple[float, float, float],
    tel: Telemetry,
    health: dict[str, Any] | None,
    rss: list[tuple[float, float, float]],
    http: dict[str, int],
    errors: list[str],
    exit_code: int | None,
) -> Report:
    components = (health or {}).get("components", {})
    servo = components.get("servo", {}).get("counters", {})
    coverage = components.get("coverage", {}).get("counters", {})
    gaps_ms = np.diff(np.asarray(tel.step_t_s)) * 1e3 if len(tel.step_t_s) > 1 else np.zeros(1)
    late = np.asarray(tel.lateness_ms) if tel.lateness_ms else np.zeros(1)
    warm_s = min(60.0, 0.3 * elapsed_s)
    after_warm = [(t, own) for t, own, _ in rss if t >= warm_s]
    after_warm_total = [(t, total) for t, _, total in rss if t >= warm_s]
    own = [r for _, r in after_warm] or [0.0]
    fifth = max(1, len(own) // 5)
    growth = float(np.median(own[-fifth:]) - np.median(own[:fifth]))
    rss_stats = {
        "start": rss[0][1] if rss else 0.0,
        "after_warm_up": own[0],
        "end": rss[-1][1] if rss else 0.0,
        "max": max((r for _, r, _ in rss), default=0.0),
        "growth_after_warm_up": growth,
        "slope_mib_per_h": slope_per_h(after_warm),
        "slope_last_half_mib_per_h": slope_per_h([(t, r) for t, r, _ in rss if t >= elapsed_s / 2]),
        "with_workers_end": rss[-1][2] if rss else 0.0,
        "with_workers_slope_mib_per_h": slope_per_h(after_warm_total),
    }
    problems = list(errors)
    problems += [f"HTTP {k}: {n}" for k, n in http.items() if k != "200"]
    if tel.undecodable:
        problems.append(f"{tel.undecodable} telemetry records were not JSON")
    if coverage.get("failed", 0):
        problems.append(f"{coverage['failed']:.0f} coverage updates failed")
    failures = []
    if problems:
        failures.append(f"{len(problems)} errors")
    if exit_code != 0:
        failures.append(f"exit code {exit_code} after SIGTERM")
    if not tel.step_t_s or not tel.episodes:
        failures.append("no control steps or no episodes seen")
    if (
        growth > args.max_rss_growth_mib
        and rss_stats["slope_last_half_mib_per_h"] > args.max_rss_slope_mib_per_h
    ):
        slope = rss_stats["slope_last_half_mib_per_h"]
        failures.append(f"RSS grew {growth:.1f} MiB, still {slope:.1f} MiB/h in the last half")
    missed = float(servo.get("missed_windows", float("nan")))
    if args.max_missed_windows is not None and not missed <= args.max_missed_windows:
        failures.append(f"{missed:.0f} missed windows > {args.max_missed_windows}")
    return Report(
        command=" ".join([Path(sys.executable).name, *sys.argv]),
        machine=f"{platform.node()} {platform.machine()} {os.cpu_count()} CPUs, Python "
        f"{platform.python_version()}",
        seconds=round(elapsed_s, 1),
        load_before=load_before,
        load_after=os.getloadavg(),
        steps=len(tel.step_t_s),
        episodes=tel.episodes,
        frames=tel.frames,
        lateness_ms={
            "median": float(np.median(late)),
            "p99": float(np.percentile(late, 99)),
            "scheduler_recent_p99": float(servo.get("lateness_p99_ms", float("nan"))),
            "scheduler_max": float(servo.get("lateness_max_ms", float("nan"))),
        },
        missed_windows=missed,
        cycles=float(servo.get("cycles", float("nan"))),
        frame_gap_ms={
            "median": float(np.median(gaps_ms)),
            "p99": float(np.percentile(gaps_ms, 99)),
            "max": float(gaps_ms.max()),
            f"count_over_{GAP_LIMIT_MS:.0f}": float((gaps_ms > GAP_LIMIT_MS).sum()),
        },
        rss_mib=rss_stats,
        rss_samples=[(round(t, 1), round(a, 2), round(b, 2)) for t, a, b in rss],
        http=http,
        errors=problems[:50],
        exit_code=exit_code,
        failures=failures,
        gc=dict(components.get("runtime", {}).get("counters", {})),
    )


def print_report(r: Report) -> None:
    lat, gap, rss = r.lateness_ms, r.frame_gap_ms, r.rss_mib
    print(f"soak: {r.seconds:.0f} s on {r.machine}")
    print(f"  load average before {r.load_before[0]:.2f}, after {r.load_after[0]:.2f}")
    print(
        f"  state records (processed frames) {r.steps}, episodes {r.episodes},"
        f" frames received {r.frames}"
    )
    print(
        f"  servo lateness median {lat['median']:.2f} ms, p99 {lat['p99']:.2f} ms "
        f"(scheduler: recent p99 {lat['scheduler_recent_p99']:.2f}, max "
        f"{lat['scheduler_max']:.1f} ms); missed windows {r.missed_windows:.0f} of "
        f"{r.cycles:.0f} cycles"
    )
    over = next(k for k in gap if k.startswith("count_over"))
    print(
        f"  gaps between processed frames: median {gap['median']:.1f} ms,"
        f" p99 {gap['p99']:.1f} ms, max "
        f"{gap['max']:.0f} ms, {gap[over]:.0f} over {GAP_LIMIT_MS:.0f} ms"
    )
    print(
        f"  RSS {rss['start']:.1f} → {rss['end']:.1f} MiB (max {rss['max']:.1f}); after warm-up "
        f"growth {rss['growth_after_warm_up']:+.1f} MiB, slope {rss['slope_mib_per_h']:+.1f} MiB/h"
        f" (last half {rss['slope_last_half_mib_per_h']:+.1f});"
        f" with workers {rss['with_workers_end']:.1f} MiB "
        f"({rss['with_workers_slope_mib_per_h']:+.1f} MiB/h)"
    )
    if r.gc:
        gc = r.gc
        pauses = ", ".join(
            f"gen {g} {gc.get(f'gc{g}_collections', 0):.0f}x"
            f" max {gc.get(f'gc{g}_max_ms', 0):.2f} ms"
            for g in (0, 1, 2)
        )
        print(f"  GC pauses (event loop stopped): {pauses}")
    m = r.moments
    if m.get("latest_cycle_due_s"):
        near = ", ".join(
            f"gen {g} {m[f'gc{g}_longest_minus_latest_cycle_ms']:+.0f} ms"
            for g in (0, 1, 2)
            if f"gc{g}_longest_minus_latest_cycle_ms" in m
        )
        newest = m.get("newest_missed_due_s", 0.0)
        missed = (
            f"; newest missed window {(newest - m['latest_cycle_due_s']) * 1e3:+.0f} ms from it"
            if newest
            else ""
        )
        print(
            f"  longest GC pass of each generation, from the latest cycle: {near or 'none'}{missed}"
        )
    if r.steal_s:
        stolen = ", ".join(f"{cpu} {t:.2f} s" for cpu, t in sorted(r.steal_s.items()))
        print(f"  CPU time stolen by the hypervisor during the run: {stolen}")
    print(f"  /status answers {r.http}; errors {len(r.errors)}; exit code {r.exit_code}")
    for line in r.errors[:10]:
        print(f"    {line}")
    print("  result: " + ("FAIL: " + "; ".join(r.failures) if r.failures else "ok"))


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="soak", description=__doc__.split("\n")[0])
    parser.add_argument("--seconds", type=float, default=float(os.environ.get("SOAK_S", "600")))
    parser.add_argument("--status-hz", type=float, default=50.0)
    parser.add_argument("--sample-s", type=float, default=1.0, help="RSS sampling period")
    parser.add_argument("--max-rss-growth-mib", type=float, default=4.0)
    parser.add_argument("--max-rss-slope-mib-per-h", type=float, default=30.0)
    parser.add_argument("--max-missed-windows", type=float, default=None)
    parser.add_argument("--json", type=Path, default=None, help="write the full report here")
    args = parser.parse_args(argv)
    if args.seconds <= 0 or args.status_hz <= 0 or args.sample_s <= 0:
        parser.error("--seconds, --status-hz and --sample-s must be positive")
    with tempfile.TemporaryDirectory(prefix="alice-soak-") as tmp:
        report = measure(args, Path(tmp))
    print_report(report)
    if args.json is not None:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps(asdict(report), indent=1), encoding="utf-8")
    return 1 if report.failures else 0


if __name__ == "__main__":
    sys.exit(main())
