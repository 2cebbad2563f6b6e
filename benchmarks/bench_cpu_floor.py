"""The daemon's CPU against the floor: a plain loop doing the same OpenCV work at the same rates.

    .venv/bin/python benchmarks/bench_cpu_floor.py [--seconds 60] [--rounds 2]
        [--set ALICE_<SECTION>__<KEY>=VALUE ...]

The floor is a plain Python loop (its own process, paced on absolute 1/30 s deadlines) that
does only what the robot must, on the frames the simulated camera sends (640×480 MJPG,
rendered beforehand and not timed, as a real camera's encoder is not the board's CPU):

* every frame: ``cv2.imdecode(IMREAD_REDUCED_GRAYSCALE_4)`` to 160×120 grey, SSD
  (``matchTemplate`` TM_SQDIFF) of the ÷4 template over it;
* every third frame (10 Hz): a 640×480 JPEG encode at q80, the telemetry frame.

A second floor adds the bare 50 Hz PIC exchange (a 14-byte command written to a pty every
20 ms and the 22-byte reply read back; the device end is an echo thread, not counted). Each
floor reports its own thread's CPU (``time.thread_time``).

The daemon is ``alice run --sim`` (640×480 MJPG at 30 fps, telemetry on with frames at
10 Hz, the API up) measured by ``alice.doctor.probe`` without its simulated devices' threads.
Rounds alternate floor / daemon so both see the same machine; the table gives each round,
the medians and the ratios (the issue's target: ≤ 1.5× the first floor).
"""

from __future__ import annotations

import argparse
import os
import platform
import pty
import select
import statistics
import subprocess
import sys
import threading
import time
import tty

import cv2
import numpy as np

from alice.doctor.probe import ProbeRequest, measure

FPS = 30.0
TELEMETRY_EVERY = 3  # frames: 10 Hz at 30 fps
SERVO_PERIOD_S = 0.020
COMMAND = bytes(14)  # a SET_TARGETS frame's size (firmware_proto/SPEC.md)
REPLY = bytes(22)  # a STATUS frame's size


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


def _echo_pic(master_fd: int, stop: threading.Event) -> None:
    """The device side of the floor's pty: answers every 14-byte command with 22 bytes."""
    while not stop.is_set():
        ready, _, _ = select.select([master_fd], [], [], 0.1)
        if ready and os.read(master_fd, 4096):
            os.write(master_fd, REPLY)


def floor_loop(seconds: float, servo: bool) -> float:
    """Run the floor for ``seconds``; return its own thread's CPU, % of one core.

    With ``servo`` it also runs the bare 50 Hz PIC exchange: one 14-byte command written to
    a pty every 20 ms and the 22-byte STATUS read back (the device side, an echo thread, is
    not counted, as the PIC is not the board's CPU).
    """
    cv2.setNumThreads(1)
    jpegs = [np.frombuffer(j, np.uint8) for j in scene_jpegs(60)]
    colour = cv2.imdecode(jpegs[0], cv2.IMREAD_COLOR)
    grey4 = cv2.imdecode(jpegs[0], cv2.IMREAD_REDUCED_GRAYSCALE_4)
    template = np.ascontiguousarray(grey4[50:60, 76:84])  # the 32×40 lock-on box, ÷4
    master_fd, slave_fd = pty.openpty()
    tty.setraw(slave_fd)
    stop = threading.Event()
    echo = threading.Thread(target=_echo_pic, args=(master_fd, stop), daemon=True)
    echo.start()
    start = time.monotonic()
    cpu0 = time.thread_time()
    n_frames = n_cycles = 0
    while (now := time.monotonic()) < start + seconds:
        next_frame_s = start + n_frames / FPS
        next_cycle_s = start + n_cycles * SERVO_PERIOD_S if servo else float("inf")
        due_s = min(next_frame_s, next_cycle_s)
        if due_s > now:
            time.sleep(due_s - now)
        if next_frame_s <= next_cycle_s:
            grey = cv2.imdecode(jpegs[n_frames % len(jpegs)], cv2.IMREAD_REDUCED_GRAYSCALE_4)
            surface = cv2.matchTemplate(grey, template, cv2.TM_SQDIFF)
            cv2.minMaxLoc(surface)
            if n_frames % TELEMETRY_EVERY == 0:
                cv2.imencode(".jpg", colour, [cv2.IMWRITE_JPEG_QUALITY, 80])
            n_frames += 1
        else:
            os.write(slave_fd, COMMAND)
            ready, _, _ = select.select([slave_fd], [], [], SERVO_PERIOD_S / 2)
            if ready:
                os.read(slave_fd, 4096)
            n_cycles += 1
    used_s = time.thread_time() - cpu0
    stop.set()
    echo.join()
    return 100.0 * used_s / (time.monotonic() - start)


def floor_in_a_process(seconds: float, servo: bool) -> float:
    extra = ["--with-servo"] if servo else []
    done = subprocess.run(
        [sys.executable, __file__, "--floor-only", "--seconds", str(seconds), *extra],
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
    parser.add_argument("--with-servo", action="store_true", help=argparse.SUPPRESS)
    parser.add_argument("--set", action="append", default=[], metavar="ALICE_X__Y=V")
    args = parser.parse_args()
    if args.floor_only:
        print(f"{floor_loop(args.seconds, args.with_servo):.3f}")
        return 0
    env = dict(item.partition("=")[::2] for item in args.set)
    env.setdefault("ALICE_TELEMETRY__ZENOH__LISTEN", '["tcp/127.0.0.1:0"]')
    print(
        f"machine: {platform.machine()}, {os.cpu_count()} cpu, Python {platform.python_version()}"
    )
    print(f"load average before: {os.getloadavg()}; {args.seconds:.0f} s per run")
    floors, servo_floors, daemons = [], [], []
    print(
        "\n| round | floor (vision + telemetry) | floor + 50 Hz PIC exchange "
        "| daemon (no sim devices) | daemon (all threads) | ratio | ratio (with PIC) |"
    )
    print("|---|---|---|---|---|---|---|")
    for r in range(args.rounds):
        floor = floor_in_a_process(args.seconds, servo=False)
        servo_floor = floor_in_a_process(args.seconds, servo=True)
        m = measure(ProbeRequest(sim=True, seconds=args.seconds, env=env))
        floors.append(floor)
        servo_floors.append(servo_floor)
        daemons.append(m.cpu_no_sim_pct)
        print(
            f"| {r + 1} | {floor:.2f} % | {servo_floor:.2f} % | {m.cpu_no_sim_pct:.2f} % | "
            f"{m.cpu_pct:.2f} % | {m.cpu_no_sim_pct / floor:.2f} | "
            f"{m.cpu_no_sim_pct / servo_floor:.2f} |"
        )
    f_med, s_med = statistics.median(floors), statistics.median(servo_floors)
    d_med = statistics.median(daemons)
    print(
        f"| median | {f_med:.2f} % | {s_med:.2f} % | {d_med:.2f} % | | **{d_med / f_med:.2f}** "
        f"| **{d_med / s_med:.2f}** |"
    )
    print(f"load average after: {os.getloadavg()}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
