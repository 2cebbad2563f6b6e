"""The daemon's CPU against the floor: a plain loop doing the same OpenCV work at the same rates.

    .venv/bin/python benchmarks/bench_cpu_floor.py [--seconds 60] [--rounds 2]
        [--set ALICE_<SECTION>__<KEY>=VALUE ...]

The floor is a plain Python loop (its own process, paced on absolute 1/30 s deadlines) that
does only what the robot must, on the frames the simulated camera sends (640×480 MJPG,
rendered beforehand and not timed, as a real camera's encoder is not the board's CPU):

* every frame: ``cv2.imdecode(IMREAD_REDUCED_GRAYSCALE_4)`` to 160×120 grey, SSD
  (``matchTemplate`` TM_SQDIFF) of the ÷4 template over it;
* every third frame (10 Hz): a 640×480 JPEG encode at q80, the telemetry frame.

The daemon is ``alice run --sim`` (640×480 MJPG at 30 fps, telemetry on with frames at
10 Hz, the API up) measured by ``alice.doctor.probe`` without its simulated devices' threads.
Rounds alternate floor / daemon so both see the same machine; the table gives each round,
the medians and their ratio (the issue's target: ≤ 1.5×).
"""

from __future__ import annotations

import argparse
import os
import platform
import resource
import statistics
import subprocess
import sys
import time

import cv2
import numpy as np

from alice.doctor.probe import ProbeRequest, measure

FPS = 30.0
TELEMETRY_EVERY = 3  # frames: 10 Hz at 30 fps


def scene_jpegs(n: int) -> list[bytes]:
    """``n`` 640×480 MJPG frames of the simulated scene (the target moving on a circle)."""
    from alice.sim.sim_camera import SimCamera

    camera = SimCamera(lambda: (0.0, 0.0), lambda: (0.0, 0.0))
    frames = []
    for i in range(n):
        angle = i * 0.12
        bgr = camera.render((0.0, 0.0), (50 * np.cos(angle), 50 * np.sin(angle)), i / FPS)
        ok, buf = cv2.imencode(".jpg", bgr, [cv2.IMWRITE_JPEG_QUALITY, 80])
        assert ok
        frames.append(buf.tobytes())
    return frames


def floor_loop(seconds: float) -> float:
    """Run the floor for ``seconds``; return its CPU, % of one core."""
    cv2.setNumThreads(1)
    jpegs = [np.frombuffer(j, np.uint8) for j in scene_jpegs(60)]
    colour = cv2.imdecode(jpegs[0], cv2.IMREAD_COLOR)
    grey4 = cv2.imdecode(jpegs[0], cv2.IMREAD_REDUCED_GRAYSCALE_4)
    template = np.ascontiguousarray(grey4[50:60, 76:84])  # the 32×40 lock-on box, ÷4
    period_s = 1.0 / FPS
    start = time.monotonic()
    cpu0 = resource.getrusage(resource.RUSAGE_SELF)
    n = 0
    while (now := time.monotonic()) < start + seconds:
        grey = cv2.imdecode(jpegs[n % len(jpegs)], cv2.IMREAD_REDUCED_GRAYSCALE_4)
        surface = cv2.matchTemplate(grey, template, cv2.TM_SQDIFF)
        cv2.minMaxLoc(surface)
        if n % TELEMETRY_EVERY == 0:
            cv2.imencode(".jpg", colour, [cv2.IMWRITE_JPEG_QUALITY, 80])
        n += 1
        time.sleep(max(0.0, start + n * period_s - now - (time.monotonic() - now)))
    cpu1 = resource.getrusage(resource.RUSAGE_SELF)
    used = (cpu1.ru_utime - cpu0.ru_utime) + (cpu1.ru_stime - cpu0.ru_stime)
    return 100.0 * used / (time.monotonic() - start)


def floor_in_a_process(seconds: float) -> float:
    done = subprocess.run(
        [sys.executable, __file__, "--floor-only", "--seconds", str(seconds)],
        capture_output=True,
        text=True,
        check=True,
    )
    return float(done.stdout.strip().splitlines()[-1])


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seconds", type=float, default=60.0)
    parser.add_argument("--rounds", type=int, default=2)
    parser.add_argument("--floor-only", action="store_true", help=argparse.SUPPRESS)
    parser.add_argument("--set", action="append", default=[], metavar="ALICE_X__Y=V")
    args = parser.parse_args()
    if args.floor_only:
        print(f"{floor_loop(args.seconds):.3f}")
        return 0
    env = dict(item.partition("=")[::2] for item in args.set)
    env.setdefault("ALICE_TELEMETRY__ZENOH__LISTEN", '["tcp/127.0.0.1:0"]')
    print(
        f"machine: {platform.machine()}, {os.cpu_count()} cpu, Python {platform.python_version()}"
    )
    print(f"load average before: {os.getloadavg()}; {args.seconds:.0f} s per run")
    floors, daemons = [], []
    print("\n| round | floor loop | daemon (no sim devices) | daemon (all threads) | ratio |")
    print("|---|---|---|---|---|")
    for r in range(args.rounds):
        floor = floor_in_a_process(args.seconds)
        m = measure(ProbeRequest(sim=True, seconds=args.seconds, env=env))
        floors.append(floor)
        daemons.append(m.cpu_no_sim_pct)
        print(
            f"| {r + 1} | {floor:.2f} % | {m.cpu_no_sim_pct:.2f} % | {m.cpu_pct:.2f} % | "
            f"{m.cpu_no_sim_pct / floor:.2f} |"
        )
    f_med, d_med = statistics.median(floors), statistics.median(daemons)
    print(f"| median | {f_med:.2f} % | {d_med:.2f} % | | **{d_med / f_med:.2f}** |")
    print(f"load average after: {os.getloadavg()}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
