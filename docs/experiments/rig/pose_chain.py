"""A toy model of the chain from a frame to the servo, to see which pose estimate makes
classical tracking swing (docs/EXPERIMENTS.md, "The pose at capture").

    .venv/bin/python docs/experiments/rig/pose_chain.py

One pan axis, 0.5 ms steps, 20 s per run. A target on a sine (amplitude 100 steps, period
5 s); frames at 30 fps, located 3 ms after capture (plus 0–10 ms of random jitter);
classical tracking sets the setpoint to ``base + round(offset)``, where ``base`` is an
estimate of the camera's pose at capture. A host cycle every 20 ms slews its output toward
the setpoint by ≤ 24 steps and sends it; the PIC takes it as its target, moves its output
by ≤ 24 steps at its own refresh (every 20 ms at a phase of 1, 10 or 19 ms after the host's
cycle) and answers each cycle with a STATUS of the output it drives (received 0.5 ms
later); the servo follows the PIC's output at 1440 steps/s (6000 µs/s). The bases:

- ``status``: the newest STATUS at or before capture, read at each host cycle (the daemon
  before this change);
- ``status+servo``: STATUS on receipt, with the servo follower of ``PoseHistory``;
- ``sent+servo``: the pulses the host sent, stamped at its cycle, with the servo follower
  (the daemon now);
- ``true``: the camera's real pose at capture (not available on a robot).

Prints RMS error (steps) and the share of camera moves that reverse direction.
"""

from __future__ import annotations

import math
import random

import numpy as np

from alice.service.pose_history import PoseHistory

SERVO = 1440.0  # steps/s
SLEW = 24.0  # steps per 20 ms refresh
DT = 0.0005


def run(base: str, phase_s: float, jitter_ms: float, seed: int = 0) -> tuple[float, float]:
    rng = random.Random(seed)
    status_history = PoseHistory(speed_steps_per_s=(SERVO, SERVO) if "servo" in base else None)
    sent_history = PoseHistory(speed_steps_per_s=(SERVO, SERVO))
    cam = pic_out = pic_target = host_out = setpoint = 0.0
    next_cycle, next_refresh, next_frame = 0.02, phase_s, 1 / 30
    frames: list[tuple[float, float, float, float]] = []  # (ready, captured, offset, true pose)
    replies: list[tuple[float, float]] = []
    newest: tuple[float, float] | None = None
    errors, poses = [], []
    t = 0.0
    while t < 20.0:
        target = 100.0 * math.sin(2 * math.pi * t / 5.0)
        cam += max(-SERVO * DT, min(SERVO * DT, pic_out - cam))
        if t >= next_frame:
            ready = t + (3.0 + rng.random() * jitter_ms) / 1e3
            frames.append((ready, t, target - cam, cam))
            next_frame += 1 / 30
        if frames and t >= frames[0][0]:
            _, captured, offset, true_pose = frames.pop(0)
            if base == "status+servo" and newest is not None:
                status_history.add(newest[0], newest[1], 0.0)
            history = sent_history if base == "sent+servo" else status_history
            pose = history.at(captured)
            b = true_pose if base == "true" else (pose[0] if pose else setpoint)
            setpoint = b + round(offset)
        if t >= next_refresh:
            pic_out += max(-SLEW, min(SLEW, pic_target - pic_out))
            next_refresh += 0.02
        if t >= next_cycle:
            if base == "status" and newest is not None:
                status_history.add(newest[0], newest[1], 0.0)
            host_out += max(-SLEW, min(SLEW, setpoint - host_out))
            pic_target = host_out
            sent_history.add(t, host_out, 0.0)
            replies.append((t + 0.0005, pic_out))
            next_cycle += 0.02
        while replies and t >= replies[0][0]:
            newest = replies.pop(0)
        if t > 2.0:
            errors.append(target - cam)
            poses.append(cam)
        t += DT
    moves = np.diff(np.array(poses)[::40])  # one sample per 20 ms
    moves = moves[moves != 0]
    reversals = float(np.mean(np.sign(moves[1:]) != np.sign(moves[:-1])))
    return math.sqrt(float(np.mean(np.square(errors)))), reversals


def main() -> None:
    cases = [(p, j) for j in (0.0, 10.0) for p in (0.001, 0.010, 0.019)]
    head = " | ".join(f"phase {p * 1e3:.0f} ms, jitter {j:.0f}" for p, j in cases)
    print(f"| base | {head} |")
    print("|---|" + "---|" * len(cases))
    for base in ("status", "status+servo", "sent+servo", "true"):
        cells = [run(base, p, j) for p, j in cases]
        print(f"| {base} | " + " | ".join(f"{e:.1f} ({r:.0%})" for e, r in cells) + " |")


if __name__ == "__main__":
    main()
