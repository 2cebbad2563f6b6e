"""The virtual PIC as its own process, observable from a test.

``python tests/faults/pic_process.py --link PATH --trace FILE`` runs ``alice.sim.VirtualPic``
behind a real pty exactly as ``alice virtual-pic`` does, so it keeps running (and its
watchdog keeps counting) while the host is stopped or killed. On top of the CLI it

- appends one JSON line to ``--trace`` every ``--sample-ms`` with a snapshot of the PIC
  (positions, targets, fault, watchdog, counters, limits, whether the pty is plugged) and
  every SET_TARGETS it applied since the previous line, and
- reads commands on stdin, one per line, and answers ``ok <command>`` on stdout:
  ``corrupt RATE`` · ``drop RATE`` · ``delay MS`` · ``reset`` · ``unplug SECONDS`` · ``quit``.

It prints the link path on stdout once the pty is open. Used by ``tests/faults/conftest.py``.
"""

from __future__ import annotations

import argparse
import json
import sys
import threading
import time
from typing import IO

from alice.sim.virtual_pic import VirtualPic


def _command(pic: VirtualPic, line: str) -> str:
    """Apply one stdin command; returns the answer line."""
    words = line.split()
    if not words:
        return "error empty command"
    name, args = words[0], words[1:]
    try:
        if name == "corrupt":
            pic.faults.corrupt_byte_rate = float(args[0])
        elif name == "drop":
            pic.faults.drop_reply_rate = float(args[0])
        elif name == "delay":
            pic.faults.delay_reply_ms = float(args[0])
        elif name == "reset":
            pic.reset()
        elif name == "unplug":
            pic.unplug(float(args[0]))
        else:
            return f"error unknown command {name!r}"
    except (IndexError, ValueError):
        return f"error bad arguments in {line!r}"
    return f"ok {line}"


def _sample(pic: VirtualPic, applied_before: int) -> tuple[dict[str, object], int]:
    snap = pic.snapshot()
    new = snap.frames_applied - applied_before
    applied = pic.applied_targets()[-new:] if new > 0 else []
    record: dict[str, object] = {
        "t_s": time.monotonic(),
        "plugged": pic.pty_path is not None,
        "positions_us": list(snap.positions_us),
        "targets_us": list(snap.targets_us),
        "fault": int(snap.fault),
        "watchdog": int(snap.watchdog),
        "watchdog_ms": snap.watchdog_ms,
        "crc_errors": snap.crc_errors,
        "resyncs": snap.resyncs,
        "seq_gaps": snap.seq_gaps,
        "frames_applied": snap.frames_applied,
        "resets": snap.resets,
        "limits": [list(lim) for lim in snap.limits],
        "applied": [list(p) for p in applied],
    }
    return record, snap.frames_applied


def _trace(pic: VirtualPic, out: IO[str], period_s: float, done: threading.Event) -> None:
    applied = 0
    next_s = time.monotonic()
    while not done.is_set():
        record, applied = _sample(pic, applied)
        out.write(json.dumps(record) + "\n")
        out.flush()
        next_s += period_s
        done.wait(max(0.0, next_s - time.monotonic()))


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--link", required=True, help="stable symlink the host opens")
    parser.add_argument("--trace", required=True, help="JSON lines file to append to")
    parser.add_argument("--sample-ms", type=float, default=10.0)
    parser.add_argument("--servo-speed-us-per-s", type=float, default=6000.0)
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()
    pic = VirtualPic(args.link, servo_speed_us_per_s=args.servo_speed_us_per_s, seed=args.seed)
    done = threading.Event()
    with open(args.trace, "a", encoding="utf-8") as trace_file:
        path = pic.start()
        tracer = threading.Thread(
            target=_trace, args=(pic, trace_file, args.sample_ms / 1e3, done), daemon=True
        )
        tracer.start()
        print(path, flush=True)
        try:
            for line in sys.stdin:
                if line.strip() == "quit":
                    break
                print(_command(pic, line.strip()), flush=True)
        finally:
            done.set()
            tracer.join(timeout=2.0)
            pic.stop()
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
