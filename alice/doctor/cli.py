"""``alice doctor [--config FILE] [--sim] [--seconds 30]``: can this board run the robot?

Lists the cameras and serial adapters, checks that the configured camera and PIC exist,
runs the configured pipeline for ``--seconds`` and prints a verdict. Exit status 0 when it
fits, 1 when it does not, 2 when the check itself could not run (bad config, no start).
"""

from __future__ import annotations

import argparse
import json
from dataclasses import asdict
from pathlib import Path

from alice.doctor.inventory import list_cameras, list_serial_adapters
from alice.doctor.probe import ProbeError, ProbeRequest, measure
from alice.doctor.verdict import Limits, judge
from alice.errors import AliceError


def build_parser(prog: str) -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog=prog, description=__doc__.splitlines()[0])
    parser.add_argument("--config", type=Path, metavar="FILE", help="the service's TOML settings")
    parser.add_argument("--sim", action="store_true", help="measure the simulation instead")
    parser.add_argument("--seconds", type=float, default=30.0, help="measurement length (30)")
    defaults = Limits()
    limits = parser.add_argument_group("limits of a fit (defaults: a battery board)")
    limits.add_argument(
        "--max-cpu",
        type=float,
        default=defaults.max_cpu_pct,
        metavar="PCT",
        help="CPU of the daemon, %% of one core (%(default)s)",
    )
    limits.add_argument(
        "--max-missed",
        type=int,
        default=defaults.max_missed_windows,
        metavar="N",
        help="missed servo windows (%(default)s)",
    )
    limits.add_argument(
        "--max-lateness-ms",
        type=float,
        default=defaults.max_lateness_p99_ms,
        metavar="MS",
        help="servo lateness p99 (%(default)s ms)",
    )
    limits.add_argument(
        "--max-watchdog-gap-s",
        type=float,
        default=defaults.max_watchdog_gap_s,
        metavar="S",
        help="longest watchdog silence (%(default)s s)",
    )
    limits.add_argument(
        "--min-fps",
        type=float,
        default=defaults.min_frame_rate_hz,
        metavar="HZ",
        help="frames located per second (%(default)s)",
    )
    parser.add_argument("--json", action="store_true", help="print the measurement as JSON")
    return parser


def _configured_devices(config: Path | None, sim: bool) -> list[str]:
    """Lines naming the configured camera and PIC and whether they exist."""
    from alice.service.settings import load_settings

    settings = load_settings(str(config) if config else None, sim=sim)
    lines = []
    if settings.devices.camera == "sim":
        lines.append("camera: simulated (SimCamera)")
    else:
        lines.append(f"camera: {settings.devices.camera}")
    if settings.devices.pic == "sim":
        lines.append("PIC: simulated (virtual PIC on a pty)")
    else:
        device = Path(settings.servo.device)
        state = "present" if device.exists() else "MISSING — check the cable and udev rule"
        lines.append(f"PIC: {device} ({state})")
    return lines


def run(args: argparse.Namespace) -> int:
    print("cameras:")
    cameras = list_cameras()
    for cam in cameras:
        links = ", ".join(str(p) for p in cam.by_id) or "no by-id link"
        print(f"  {cam.device} {cam.name!r} ({links})")
        for mode in cam.formats:
            print(f"    {mode}")
    if not cameras:
        print("  none found (no /sys/class/video4linux entries)")
    print("serial adapters:")
    adapters = list_serial_adapters()
    for ad in adapters:
        timer = "?" if ad.latency_timer_ms is None else f"{ad.latency_timer_ms} ms"
        print(f"  {ad.device} driver {ad.driver}, latency timer {timer}")
        for warning in ad.warnings:
            print(f"    warning: {warning}")
    if not adapters:
        print("  none found (no ttyUSB*/ttyACM*)")
    try:
        for line in _configured_devices(args.config, args.sim):
            print(line)
        print(f"measuring the configured pipeline for {args.seconds:.0f} s ...", flush=True)
        m = measure(ProbeRequest(config=args.config, sim=args.sim, seconds=args.seconds))
    except (ProbeError, AliceError) as exc:
        print(f"alice doctor: cannot measure: {exc}")
        return 2
    verdict = judge(
        m,
        Limits(
            max_missed_windows=args.max_missed,
            max_watchdog_gap_s=args.max_watchdog_gap_s,
            max_lateness_p99_ms=args.max_lateness_ms,
            max_cpu_pct=args.max_cpu,
            min_frame_rate_hz=args.min_fps,
        ),
    )
    if args.json:
        print(json.dumps({**asdict(m), "stderr_tail": None, "fits": verdict.fits}, indent=2))
    print(
        f"CPU {m.cpu_no_sim_pct:.1f} % of a core (with simulated devices {m.cpu_pct:.1f} %), "
        f"{m.missed_windows} missed of {m.cycles} servo windows, lateness p99 "
        f"{m.lateness_p99_ms:.2f} ms, {m.frame_rate_hz:.1f} frames/s located, longest watchdog "
        f"silence {m.watchdog_max_gap_s:.2f} s, RSS {m.rss_start_mib:.0f} → {m.rss_end_mib:.0f} MiB"
    )
    print(verdict.summary)
    for tip in verdict.advice:
        print(f"  → {tip}")
    return 0 if verdict.fits else 1
