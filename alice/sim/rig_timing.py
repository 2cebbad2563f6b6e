"""The latency-matched geometric model (issue 22, mechanism a): Table I's worlds under the
rig's measured timing instead of the ideal 20 ms loop of ``alice.sim.geometric``.

The chain, per run (times in ms from the target's first appearance, positions in processed
px = servo steps):

- the target steps every 50 ms (the worlds' move k acts from 50·k);
- a frame is captured every ``frame_period_ms`` (30 fps); the controller sees the target's
  offset from the camera *at capture* (+ the column's perception noise) and decides at once;
  the move is added to the camera's pose at capture (the daemon's ``PoseHistory``, taken as
  exact) and the setpoint is ready ``decide_ms`` later;
- the host's servo cycle runs every 20 ms (at 0, 20, …): it slews its pulse toward the
  newest ready setpoint by at most ``slew_px`` and sends it;
- the PIC applies a sent pulse at its next refresh, ``pic_phase_ms`` after the cycle; at
  each refresh the servo moves toward the applied pulse by at most ``servo_px_per_refresh``
  (6000 µs/s over 20 ms = 28.8 steps) and holds until the next;
- with ``wait_for_servos`` a frame is only acted on once the servo has reached the last
  setpoint (within half a step); frames in between are skipped;
- the truth is sampled every ``truth_period_ms`` (4 ms: five phases of each 20 ms cycle),
  from ``truth_phase_ms``, as the rig's ``TruthRecorder`` does, and scored with Table I's
  metric over 1 s windows (250 samples). Sampling once per cycle would alias: the camera
  moves at the PIC's refreshes, so a 20 ms grid sees every refresh at the same phase and
  a run's score would depend on where in the cycle the grid fell relative to the PIC
  (classical 3.80 or 5.37 px on the circle, predictive 4.49 or 2.13, for PIC phases
  1–5 ms or 6–19 ms with the samples at 5 ms); the dense grid is the time average.

Defaults are the rig's (docs/EXPERIMENTS.md "The rig replica"): 30 fps, capture → the
sending cycle ≈ 13 ms at the median (= ``decide_ms`` 3 + the wait for the cycle, 10 on
average), the toy model's PIC phases 1/10/19 ms, 100 µs of host slew per cycle = 24 steps.
"""

from __future__ import annotations

import heapq
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from alice.learning.learner import BatchLearner
from alice.learning.rough_sets import compute_nu_bar
from alice.sim.geometric import RunOutcome, Worlds
from alice.sim.tracking_error import ErrorAccumulator

FloatArray = npt.NDArray[np.float64]

TARGET_PERIOD_MS = 50.0
CYCLE_MS = 20.0
WINDOW_MS = 1000.0  # Table I's window
SETTLED_PX = 0.5  # the servo counts as arrived within half a step of its setpoint


@dataclass(frozen=True, slots=True)
class RigTiming:
    """The rig's timing, as measured (see the module docstring)."""

    frame_period_ms: float = 1000.0 / 30.0
    decide_ms: float = 3.0
    pic_phase_ms: float = 10.0
    slew_px: float = 24.0
    servo_px_per_refresh: float = 28.8
    truth_phase_ms: float = 1.0
    truth_period_ms: float = 4.0

    def __post_init__(self) -> None:
        if self.truth_period_ms <= 0 or CYCLE_MS % self.truth_period_ms:
            raise ValueError(f"truth_period_ms must divide {CYCLE_MS} ms: {self}")
        if self.frame_period_ms <= 0 or self.decide_ms < 0 or self.slew_px <= 0:
            raise ValueError(f"rig timing must be positive: {self}")
        if not 0.0 <= self.pic_phase_ms < CYCLE_MS or not 0 <= self.truth_phase_ms < CYCLE_MS:
            raise ValueError(f"phases must lie in [0, {CYCLE_MS}) ms: {self}")


# event kinds, in the order they act when they coincide
_REFRESH, _CYCLE, _READY, _TRUTH, _FRAME = range(5)


def simulate_rig(
    learner: BatchLearner, worlds: Worlds, timing: RigTiming, duration_s: float
) -> list[RunOutcome]:
    """Run the worlds for ``duration_s`` under ``timing``; one outcome per run."""
    batch = learner.batch
    half_view = np.array([learner.params.image_width_px, learner.params.image_height_px]) / 2.0
    end_ms = duration_s * 1e3
    n_samples = int((end_ms - timing.truth_phase_ms) // timing.truth_period_ms) + 1
    error = ErrorAccumulator(batch, n_samples, round(WINDOW_MS / timing.truth_period_ms))
    camera = worlds.targets[:, 0].copy()  # where the servo points (the camera renders it)
    pulse = camera.copy()  # the host's pulse as last sent
    applied = camera.copy()  # the pulse the PIC drives
    sent = camera.copy()
    ready = camera.copy()  # the newest setpoint ready for the host's cycle
    last_move = worlds.targets.shape[1] - 1
    rf = learner.rough_feedback
    nu_bars: list[list[float]] = [[] for _ in range(batch)]
    n_classes: list[list[int]] = [[] for _ in range(batch)]
    events: list[tuple[float, int, int]] = [
        (0.0, _FRAME, 0),
        (0.0, _CYCLE, 0),
        (timing.pic_phase_ms, _REFRESH, 0),
        (timing.truth_phase_ms, _TRUTH, 0),
    ]
    pending: list[tuple[float, FloatArray]] = []  # setpoints waiting for ``decide_ms``
    wait = learner.params.wait_for_servos
    if wait and batch != 1:
        raise ValueError("wait_for_servos skips frames per run: run it one run per batch")
    commanded = camera.copy()  # the newest setpoint the controller made
    frame = 0
    while events:
        t_ms, kind, k = heapq.heappop(events)
        if t_ms > end_ms:
            continue
        target = worlds.targets[:, min(int(t_ms // TARGET_PERIOD_MS), last_move)]
        if kind == _FRAME and wait and np.abs(camera - commanded).max() > SETTLED_PX:
            frame += 1  # the servos are still moving: WaitWhileAreMoving()
            heapq.heappush(events, (frame * timing.frame_period_ms, _FRAME, 0))
        elif kind == _FRAME:
            offset = target - camera + worlds.noise[:, min(frame, worlds.noise.shape[1] - 1)]
            np.clip(offset, -half_view, half_view, out=offset)
            out = learner.step(offset, camera.copy(), t_ms / 1e3)
            setpoint = camera + out.moves
            commanded = setpoint
            pending.append((t_ms + timing.decide_ms, setpoint))
            heapq.heappush(events, (t_ms + timing.decide_ms, _READY, 0))
            _coverage(learner, out.episode_ended, rf, nu_bars, n_classes)
            frame += 1
            heapq.heappush(events, (frame * timing.frame_period_ms, _FRAME, 0))
        elif kind == _READY:
            while pending and pending[0][0] <= t_ms:
                ready = pending.pop(0)[1]
        elif kind == _CYCLE:
            pulse = pulse + np.clip(ready - pulse, -timing.slew_px, timing.slew_px)
            sent = pulse.copy()
            heapq.heappush(events, (t_ms + CYCLE_MS, _CYCLE, 0))
        elif kind == _REFRESH:
            applied = sent
            step = timing.servo_px_per_refresh
            camera = camera + np.clip(applied - camera, -step, step)
            heapq.heappush(events, (t_ms + CYCLE_MS, _REFRESH, 0))
        elif k < n_samples:
            error.add(target - camera)
            heapq.heappush(events, (t_ms + timing.truth_period_ms, _TRUTH, k + 1))
    rms, euclid, windows = error.rms_px(), error.rms_euclid_px(), error.window_rms()
    return [
        RunOutcome(
            rms_px=float(rms[i]),
            rms_euclid_px=float(euclid[i]),
            window_rms_px=windows[i],
            episodes=int(learner.episodes_completed[i]),
            nu_bars=nu_bars[i],
            n_classes=n_classes[i],
        )
        for i in range(batch)
    ]


def _coverage(
    learner: BatchLearner,
    ended: npt.NDArray[np.bool_],
    rf: npt.NDArray[np.bool_],
    nu_bars: list[list[float]],
    n_classes: list[list[int]],
) -> None:
    for i in np.flatnonzero(ended).tolist():
        request = learner.take_coverage_request(i)
        if request is None or not rf[i]:
            continue
        result = compute_nu_bar(request)
        learner.apply_coverage(i, result)
        nu_bars[i].append(result.nu_bar)
        n_classes[i].append(result.n_classes)
