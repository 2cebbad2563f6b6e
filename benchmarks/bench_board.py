"""The daemon on a small board's CPU budget: a cgroup v1 CPU quota, measured from outside.

    .venv/bin/python benchmarks/bench_board.py [--seconds 60] [--quota-pct 25]
        [--period-ms 20] [--set ALICE_<SECTION>__<KEY>=VALUE ...]

Runs ``alice run --sim`` twice with ``alice.doctor.probe`` (systemd-style notify socket and
watchdog, ``GET /metrics`` before and after, CPU from /proc): first unconfined (the baseline
of the same run), then confined to ``--quota-pct`` of one core with a CFS period of
``--period-ms`` (default 5 ms of every 20 ms: a quarter of a core, and a period short enough
that throttling alone cannot hold the daemon off for a whole 20 ms window).

Every thread of the daemon goes into the cgroup, and so do its worker processes, except the
simulated devices' own threads (``virtual-pic``, ``sim-camera``: on the robot they are a PIC
and a camera, not the board's CPU). Threads and processes started later inherit the cgroup.

Needs root and a writable cgroup v1 cpu controller (``/sys/fs/cgroup/cpu``); without them it
says so and exits 2. It reports the cgroup's own throttling counters, so a run in which the
quota never bit is visible as one.
"""

from __future__ import annotations

import argparse
import os
import platform
import sys
import time
from pathlib import Path

from alice.doctor.probe import SIMULATED_DEVICE_THREADS, Measurement, ProbeRequest, measure

CPU_CGROUP = Path("/sys/fs/cgroup/cpu")


class CpuQuota:
    """A cgroup v1 cpu group with ``quota_us`` of every ``period_us``."""

    def __init__(self, period_us: int, quota_us: int) -> None:
        self.path = CPU_CGROUP / f"alice-board-{os.getpid()}"
        self.path.mkdir()
        (self.path / "cpu.cfs_period_us").write_text(str(period_us))
        (self.path / "cpu.cfs_quota_us").write_text(str(quota_us))
        self.moved: list[str] = []

    def confine(self, pid: int) -> None:
        """Move ``pid``'s threads (but the simulated devices') and its children in."""
        for tid, name in _tasks(pid):
            if name in SIMULATED_DEVICE_THREADS:
                continue
            (self.path / "tasks").write_text(str(tid))
            self.moved.append(name)
        for child in _children(pid):
            for tid, name in _tasks(child):
                (self.path / "tasks").write_text(str(tid))
                self.moved.append(f"{name} (pid {child})")

    def stat(self) -> dict[str, int]:
        out = {}
        for line in (self.path / "cpu.stat").read_text().splitlines():
            key, value = line.split()
            out[key] = int(value)
        return out

    def remove(self) -> None:
        for _ in range(50):  # the daemon's tasks leave as it exits
            try:
                self.path.rmdir()
                return
            except OSError:
                time.sleep(0.1)


def _tasks(pid: int) -> list[tuple[int, str]]:
    out = []
    for task in Path(f"/proc/{pid}/task").iterdir():
        try:
            out.append((int(task.name), (task / "comm").read_text().strip()))
        except OSError:
            continue
    return out


def _children(pid: int) -> list[int]:
    found = []
    for task in Path(f"/proc/{pid}/task").iterdir():
        try:
            found += [int(c) for c in (task / "children").read_text().split()]
        except OSError:
            continue
    return found + [g for c in found for g in _children(c)]


def check_cgroup() -> str | None:
    """Why a quota cannot be set here, or None."""
    if os.geteuid() != 0:
        return "not root: a cgroup CPU quota needs root"
    if not (CPU_CGROUP / "cpu.cfs_quota_us").exists():
        return f"no cgroup v1 cpu controller at {CPU_CGROUP}"
    if not os.access(CPU_CGROUP, os.W_OK):
        return f"{CPU_CGROUP} is not writable"
    return None


def row(label: str, m: Measurement) -> str:
    return (
        f"| {label} | {m.wall_s:.0f} | {m.cpu_no_sim_pct:.1f} % | "
        f"{m.missed_windows} of {m.cycles} | "
        f"{m.lateness_p99_ms:.2f} ms | {m.frame_rate_hz:.1f} | "
        f"{m.frames_dropped / m.wall_s if m.wall_s > 0 else 0.0:.2f} | "
        f"{m.frame_to_command_p99_ms:.1f} ms | {m.watchdog_max_gap_s:.2f} s | "
        f"{m.rss_start_mib:.0f} → {m.rss_end_mib:.0f} MiB | {m.exit_code} |"
    )


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seconds", type=float, default=60.0)
    parser.add_argument("--quota-pct", type=float, default=25.0, help="%% of one core")
    parser.add_argument("--period-ms", type=float, default=20.0)
    parser.add_argument("--no-baseline", action="store_true", help="skip the unconfined run")
    parser.add_argument(
        "--baseline-seconds", type=float, default=None, help="length of the unconfined run"
    )
    parser.add_argument("--set", action="append", default=[], metavar="ALICE_X__Y=V")
    args = parser.parse_args()
    why = check_cgroup()
    if why is not None:
        print(f"bench_board: cannot confine the daemon: {why}", file=sys.stderr)
        return 2
    env = dict(item.partition("=")[::2] for item in args.set)
    env.setdefault("ALICE_TELEMETRY__ZENOH__LISTEN", '["tcp/127.0.0.1:0"]')
    period_us = round(args.period_ms * 1000)
    quota_us = round(period_us * args.quota_pct / 100)
    print(
        f"machine: {platform.machine()}, {os.cpu_count()} cpu, Python {platform.python_version()}"
    )
    print(f"load average before: {os.getloadavg()}")
    runs: list[tuple[str, Measurement]] = []
    if not args.no_baseline:
        base_s = args.baseline_seconds or args.seconds
        runs.append(("unconfined", measure(ProbeRequest(sim=True, seconds=base_s, env=env))))
    quota = CpuQuota(period_us, quota_us)
    try:
        confined = measure(
            ProbeRequest(sim=True, seconds=args.seconds, env=env, confine=quota.confine)
        )
        stat = quota.stat()
    finally:
        quota.remove()
    label = f"{args.quota_pct:g} % of a core ({quota_us} of {period_us} µs)"
    runs.append((label, confined))
    print(f"load average after: {os.getloadavg()}; confined run {args.seconds:.0f} s")
    print(
        "\n| run | s | CPU (no sim devices) | missed windows | lateness p99 | frames/s located "
        "| frames/s dropped | frame → command p99 | longest watchdog silence | RSS | exit |"
    )
    print("|---|---|---|---|---|---|---|---|---|---|---|")
    for name, m in runs:
        print(row(name, m))
    print(
        f"\ncgroup: {stat.get('nr_periods', 0)} periods, throttled in {stat.get('nr_throttled', 0)}"
        f" ({stat.get('throttled_time', 0) / 1e9:.2f} s throttled); "
        f"{len(quota.moved)} tasks confined: {', '.join(sorted(set(quota.moved)))}"
    )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
