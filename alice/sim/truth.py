"""What the rig experiment needs from the simulation: the truth, and the Noise column.

``TruthRecorder`` — a sim-only stream of the *true* target offset. A thread samples, every
20 ms (one servo window) from the target's first appearance, where the target really is
(the trajectory, noise-free) and where the camera really points (the virtual PIC's
physical servo positions), and appends one CSV line per sample::

    t_s,ex_px,ey_px,target_x_px,target_y_px,pan_px,tilt_px

``t_s`` is ``time.monotonic()`` (the same clock in every process on the machine);
``ex_px, ey_px`` the true offset target − camera in processed pixels (x right, y up);
the other four are full-resolution scene pixels. Lines are flushed about once a second and
at ``stop()``. The daemon never reads it: ``alice experiment rig`` does, afterwards.
Beside it, ``<name>.clocks.json`` holds the first frame's and first sample's times and what
``clocks()`` said then and at ``stop()`` (the virtual PIC's next refresh: the rig's PIC
refresh phase).

``NoisyTarget`` — Table I's Noise column (SPEC §6) for the rendered camera: each frame,
with probability p, the target is *drawn* displaced by ``round(A·u)`` processed pixels per
axis, u ~ U[−1, 1], so the real locator perceives the noise as the paper's tracker did;
the truth stays the noise-free trajectory. The first frame (the lock-on) is never noisy.
"""

from __future__ import annotations

import contextlib
import json
import threading
import time
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import TextIO

import numpy as np

PoseFn = Callable[[], tuple[float, float]]
ClocksFn = Callable[[], Mapping[str, float]]
# Every 4 ms: five phases of each 20 ms servo cycle. A 20 ms grid would alias with the
# PIC's refreshes (the camera moves at them, so every sample would fall at one phase of
# the move and a run's score would depend on where that phase fell; alice/sim/rig_timing.py
# has the figures); the dense grid gives the time average.
TRUTH_PERIOD_S = 0.004
TRUTH_HEADER = "t_s,ex_px,ey_px,target_x_px,target_y_px,pan_px,tilt_px"
_FLUSH_EVERY = 50


class NoisyTarget:
    """The target as the camera draws it: ``target()`` plus the Noise column's displacement."""

    def __init__(
        self,
        target: PoseFn,
        amplitude_px: float,
        probability: float,
        full_px_per_px: float,
        seed: int,
    ) -> None:
        self._target = target
        self._amplitude_px = amplitude_px
        self._probability = probability
        self._scale = full_px_per_px
        self._rng = np.random.default_rng([seed, 0x0015E])
        self._calls = 0

    def __call__(self) -> tuple[float, float]:
        x, y = self._target()
        self._calls += 1
        if self._calls == 1 or self._rng.random() >= self._probability:
            return x, y
        dx, dy = np.rint(self._amplitude_px * self._rng.uniform(-1.0, 1.0, 2))
        return x + float(dx) * self._scale, y + float(dy) * self._scale


class TruthRecorder:
    """Samples the true offset every 20 ms on its own thread into a CSV file (see above).

    ``started()`` says whether the target has appeared (its path starts at the first
    frame); samples begin then, on a 20 ms grid from that moment. A sample that comes late
    (a loaded machine) is taken when it can be, with its real time; grid points more than
    a period behind are skipped, and ``late`` counts them.
    """

    def __init__(
        self,
        path: Path,
        target: PoseFn,
        pose: PoseFn,
        started: Callable[[], float | None],
        full_px_per_px: float,
        *,
        period_s: float = TRUTH_PERIOD_S,
        clocks: ClocksFn | None = None,
    ) -> None:
        self.path = path
        self.clocks_path = path.with_name(path.stem + ".clocks.json")
        self._clocks = clocks
        self._clock_facts: dict[str, object] = {}
        self._target, self._pose, self._started = target, pose, started
        self._scale = full_px_per_px
        self._period_s = period_s
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self.samples = 0
        self.late = 0

    def start(self) -> None:
        self.path.parent.mkdir(parents=True, exist_ok=True)
        fh = self.path.open("w", encoding="utf-8")
        fh.write(TRUTH_HEADER + "\n")
        fh.flush()
        self._thread = threading.Thread(target=self._run, args=(fh,), name="sim-truth")
        self._thread.daemon = True
        self._thread.start()

    def stop(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=2.0)
            self._thread = None
        if self._clock_facts:
            self._note_clocks("end")

    def _note_clocks(self, when: str) -> None:
        """Write what ``clocks()`` says now under ``when`` (the file is rewritten whole)."""
        if self._clocks is not None:
            with contextlib.suppress(Exception):  # a sim-only extra: never stop the truth
                self._clock_facts[when] = dict(self._clocks())
        with contextlib.suppress(OSError):
            self.clocks_path.write_text(json.dumps(self._clock_facts), encoding="utf-8")

    def _sample(self, fh: TextIO, t_s: float) -> None:
        tx, ty = self._target()
        px, py = self._pose()
        ex, ey = (tx - px) / self._scale, (ty - py) / self._scale
        fh.write(f"{t_s:.6f},{ex:.4f},{ey:.4f},{tx:.3f},{ty:.3f},{px:.3f},{py:.3f}\n")
        self.samples += 1
        if self.samples % _FLUSH_EVERY == 0:
            fh.flush()

    def _run(self, fh: TextIO) -> None:
        try:
            t0_s = None
            while t0_s is None and not self._stop.is_set():
                t0_s = self._started()
                if t0_s is None:
                    self._stop.wait(0.002)
            k = 0
            while t0_s is not None and not self._stop.is_set():
                due_s = t0_s + k * self._period_s
                now_s = time.monotonic()
                if due_s > now_s:
                    self._stop.wait(due_s - now_s)
                    continue
                behind = int((now_s - due_s) / self._period_s)
                if behind:
                    self.late += behind
                    k += behind
                t_s = time.monotonic()
                self._sample(fh, t_s)
                if "first_frame_s" not in self._clock_facts:
                    self._clock_facts["first_frame_s"] = t0_s  # the target's first appearance
                    self._clock_facts["first_sample_s"] = t_s
                    self._note_clocks("start")
                k += 1
        finally:
            with contextlib.suppress(OSError, ValueError):
                fh.flush()
                fh.close()
