"""``alice virtual-pic``: run the simulated PIC as its own process behind a pty.

Prints the path to open (a stable symlink to the pty) and stays up until SIGINT or
SIGTERM. SIGUSR1 resets the PIC mid-run; SIGUSR2 unplugs it for ``--unplug-s`` seconds.
"""

from __future__ import annotations

import argparse
import signal
import sys
import threading
from types import FrameType

from alice.errors import ConfigError
from alice.sim.virtual_pic import FaultSwitches, VirtualPic
from alice.sim.virtual_pic_adapter import FTDI_PACKET_BYTES


def _rate(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        msg = f"expected a probability in [0, 1], got {text!r}"
        raise argparse.ArgumentTypeError(msg) from None
    if not 0.0 <= value <= 1.0:
        raise argparse.ArgumentTypeError(f"expected a probability in [0, 1], got {value}")
    return value


def build_parser(prog: str) -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog=prog, description=__doc__.split("\n\n")[0])
    parser.add_argument("--link", help="stable symlink to create (default: a temporary path)")
    parser.add_argument("--drop-rate", type=_rate, default=0.0, help="drop replies (0..1)")
    parser.add_argument("--corrupt-rate", type=_rate, default=0.0, help="flip bits per byte")
    parser.add_argument("--delay-ms", type=float, default=0.0, help="delay every reply")
    parser.add_argument("--servo-speed-us-per-s", type=float, default=6000.0)
    parser.add_argument("--unplug-s", type=float, default=2.0, help="SIGUSR2 unplug duration")
    parser.add_argument(
        "--adapter-latency-ms",
        type=float,
        default=0.0,
        help="USB-serial adapter latency timer: hold the PIC's bytes up to this long "
        "(FTDI default 16; 0 = pass at once)",
    )
    parser.add_argument(
        "--adapter-packet-bytes",
        type=int,
        default=FTDI_PACKET_BYTES,
        help=f"a packet this full goes out at once (FTDI {FTDI_PACKET_BYTES})",
    )
    parser.add_argument("--seed", type=int, default=None)
    return parser


def run(args: argparse.Namespace) -> int:
    if args.delay_ms < 0 or args.servo_speed_us_per_s <= 0 or args.unplug_s < 0:
        raise ConfigError(
            "--delay-ms and --unplug-s must be >= 0 and --servo-speed-us-per-s > 0 "
            f"(got {args.delay_ms}, {args.unplug_s}, {args.servo_speed_us_per_s})"
        )
    if not 0 <= args.adapter_latency_ms <= 255 or args.adapter_packet_bytes < 1:
        raise ConfigError(
            "--adapter-latency-ms must be 0..255 (an FTDI latency timer's range) and "
            f"--adapter-packet-bytes >= 1 (got {args.adapter_latency_ms}, "
            f"{args.adapter_packet_bytes})"
        )
    faults = FaultSwitches(args.drop_rate, args.corrupt_rate, args.delay_ms)
    pic = VirtualPic(
        args.link,
        servo_speed_us_per_s=args.servo_speed_us_per_s,
        faults=faults,
        seed=args.seed,
        adapter_latency_ms=args.adapter_latency_ms,
        adapter_packet_bytes=args.adapter_packet_bytes,
    )
    done = threading.Event()

    def on_signal(signum: int, _frame: FrameType | None) -> None:
        if signum == signal.SIGUSR1:
            pic.reset()
        elif signum == signal.SIGUSR2:
            pic.unplug(args.unplug_s)
        else:
            done.set()

    for signum in (signal.SIGINT, signal.SIGTERM, signal.SIGUSR1, signal.SIGUSR2):
        signal.signal(signum, on_signal)
    path = pic.start()
    try:
        print(path, flush=True)
        print(
            f"virtual PIC on {path} (pty {pic.pty_path}, adapter latency "
            f"{args.adapter_latency_ms:g} ms); SIGUSR1 resets it, SIGUSR2 unplugs "
            f"it for {args.unplug_s:g} s, SIGINT/SIGTERM stops it",
            file=sys.stderr,
            flush=True,
        )
        while not done.wait(0.5):
            pass
    finally:
        pic.stop()
    snap = pic.snapshot()
    print(
        f"virtual PIC stopped: {snap.frames_applied} target frames applied, "
        f"{snap.crc_errors} CRC errors, fault {snap.fault.name}",
        file=sys.stderr,
    )
    return 0
