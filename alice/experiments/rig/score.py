"""Scoring one rig run (pure): Table I's metric on the sim's truth, the same metric on the
daemon's perceived offsets, its timing health, and the flags that keep a run out of the
means."""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt

from alice.experiments.engine import RunRecord
from alice.experiments.rig.plan import RigError, RigSpec
from alice.sim.truth import TRUTH_HEADER, TRUTH_PERIOD_S
from alice.telemetry.schema import EpisodeRecord, HealthRecord, StateRecord

FloatArray = npt.NDArray[np.float64]
WINDOW_S = 1.0
CYCLE_S = 0.020  # the daemon's servo cycle (and the PIC's refresh period)
LATE_TRUTH_SHARE = 0.05  # more truth samples skipped than this share flags the run


@dataclass
class RigTiming:
    """How well the daemon kept time in one run (from its own telemetry and the truth)."""

    missed_windows: int  # servo windows missed during the run (health stream)
    servo_cycles: int
    missed_windows_total: int  # since the daemon started (start-up included)
    steps_per_s: float  # control steps (one per located frame) per second
    frames_per_s_nominal: float
    frame_to_servo_ms_p50: float | None
    frame_to_servo_ms_p99: float | None
    lost_fraction: float
    truth_samples: int
    truth_late: int  # 20 ms truth samples skipped because the sampler ran late
    health_records: int
    state_records: int
    wall_s: float
    exit_code: int | None
    # The run's clock phases, ms into the daemon's 20 ms servo cycle (None when unknown):
    # the first frame (the frames' grid; later frames follow at 1/fps), and the virtual
    # PIC's refresh at the start and at the end of the run (a PIC reset moves it).
    frame_phase_ms: float | None = None
    pic_phase_ms: float | None = None
    pic_phase_end_ms: float | None = None


@dataclass(frozen=True)
class Phases:
    """Where the frames and the PIC's refreshes fall in the servo cycle (ms, [0, 20))."""

    frame_ms: float | None = None
    pic_ms: float | None = None
    pic_end_ms: float | None = None


def phase_ms(t_s: float, origin_s: float, period_s: float = CYCLE_S) -> float:
    """``t_s`` as ms into the cycle of period ``period_s`` whose cycles start at ``origin_s``."""
    return ((t_s - origin_s) % period_s) * 1e3


def run_phases(clocks: Mapping[str, Any], healths: Sequence[HealthRecord]) -> Phases:
    """The run's phases from the truth's clock sidecar and the servo grid in the health
    stream (``grid_origin_s``); each None when its input is missing."""
    grid = [
        float(h.components["servo"].counters["grid_origin_s"])
        for h in healths
        if "servo" in h.components and h.components["servo"].counters.get("grid_origin_s")
    ]
    if not grid:
        return Phases()
    origin_s = grid[-1]

    def at(value: Any) -> float | None:
        return phase_ms(float(value), origin_s) if isinstance(value, int | float) else None

    return Phases(
        frame_ms=at(clocks.get("first_frame_s")),
        pic_ms=at(clocks.get("start", {}).get("pic_next_refresh_s")),
        pic_end_ms=at(clocks.get("end", {}).get("pic_next_refresh_s")),
    )


@dataclass
class RigResult:
    """A rig run: the Table I record (true-offset metric) and its timing health."""

    spec: RigSpec
    record: RunRecord
    telemetry_rms_px: float  # the same metric on the daemon's perceived offsets
    timing: RigTiming
    flags: list[str] = field(default_factory=list)

    @property
    def flagged(self) -> bool:
        return bool(self.flags)

    def summary(self) -> dict[str, Any]:
        return {
            **self.record.summary(),
            "base_column": self.spec.column,
            "knobs": asdict(self.spec.knobs),
            "duration_s": self.spec.run_s,
            "telemetry_rms_px": self.telemetry_rms_px,
            "flagged": self.flagged,
            "flags": self.flags,
            "timing": asdict(self.timing),
        }


def read_truth(path: Path) -> FloatArray:
    """The truth CSV → (n, 7) array (t_s, ex, ey, target x, y, pan, tilt)."""
    if not path.exists():
        raise RigError(f"the daemon wrote no truth file at {path}")
    lines = path.read_text(encoding="utf-8").splitlines()
    if not lines or lines[0] != TRUTH_HEADER:
        raise RigError(f"{path}: not a truth file (header {lines[:1]})")
    rows = [line.split(",") for line in lines[1:] if line.count(",") == 6]
    return np.array(rows, dtype=np.float64).reshape(-1, 7)


def late_truth_samples(truth: FloatArray, period_s: float = TRUTH_PERIOD_S) -> int:
    """Grid samples skipped: gaps between consecutive samples longer than 1.5 periods."""
    if truth.shape[0] < 2:
        return 0
    gaps = np.diff(truth[:, 0])
    return int(np.sum(np.maximum(np.rint(gaps / period_s) - 1, 0)[gaps > 1.5 * period_s]))


def windowed_metric(
    t_s: FloatArray, offsets_px: FloatArray, t0_s: float, duration_s: float
) -> tuple[float, float, FloatArray]:
    """Table I's metric on samples at times ``t_s``: per 1 s window of [t0, t0 + duration)
    RMS of q = (ex² + ey²)/2, then their mean; and the Euclidean RMS. Empty windows are
    left out (NaN in the series)."""
    n_windows = int(duration_s // WINDOW_S)
    rel = t_s - t0_s
    inside = (rel >= 0) & (rel < n_windows * WINDOW_S)
    index = np.floor(rel[inside] / WINDOW_S).astype(np.int64)
    q = 0.5 * (offsets_px[inside] ** 2).sum(axis=1)
    sums = np.bincount(index, weights=q, minlength=n_windows)
    counts = np.bincount(index, minlength=n_windows)
    with np.errstate(invalid="ignore", divide="ignore"):
        window_rms = np.sqrt(sums / counts)
    filled = counts > 0
    if not filled.any():
        return math.nan, math.nan, window_rms
    euclid = float(np.sqrt(2.0 * q.mean()))
    return float(window_rms[filled].mean()), euclid, window_rms


@dataclass(frozen=True)
class _Run:
    """The scored span on the robot's clock: whole windows from the first truth sample."""

    t0_s: float
    duration_s: float

    @property
    def end_s(self) -> float:
        return self.t0_s + int(self.duration_s // WINDOW_S) * WINDOW_S

    def holds(self, t_s: float) -> bool:
        return self.t0_s <= t_s < self.end_s


@dataclass(frozen=True)
class _Perceived:
    """What the daemon's state stream says of the run."""

    rms_px: float
    steps_per_s: float
    lost_fraction: float
    latency_p50_ms: float | None
    latency_p99_ms: float | None


@dataclass(frozen=True)
class _ServoWindows:
    """What the daemon's health stream says of its servo windows (-1: no health record)."""

    missed_in_run: int
    missed_total: int
    cycles: int


def _latency_ms(in_run: Sequence[StateRecord]) -> tuple[float | None, float | None]:
    """Frame-to-servo latency, p50 and p99 (None when no step reported one)."""
    latencies = [
        s.timing.frame_to_command_ms for s in in_run if s.timing.frame_to_command_ms is not None
    ]
    if not latencies:
        return None, None
    return float(np.percentile(latencies, 50)), float(np.percentile(latencies, 99))


def _perceived(states: Sequence[StateRecord], run: _Run) -> _Perceived:
    in_run = [
        s
        for s in states
        if run.holds(s.t_s) and s.offset_x_px is not None and s.offset_y_px is not None
    ]
    p50, p99 = _latency_ms(in_run)
    if not in_run:
        return _Perceived(math.nan, 0.0, 1.0, p50, p99)
    t = np.array([s.t_s for s in in_run])
    off = np.array([[s.offset_x_px, s.offset_y_px] for s in in_run])
    rms = windowed_metric(t, off, run.t0_s, run.duration_s)[0]
    span_s = max(float(t[-1] - t[0]), 1e-9)
    steps_per_s = (len(in_run) - 1) / span_s if len(in_run) > 1 else 0.0
    lost = float(np.mean([s.target_lost for s in in_run]))
    return _Perceived(float(rms), float(steps_per_s), lost, p50, p99)


def _servo_counter(record: HealthRecord, name: str) -> int:
    servo = record.components.get("servo")
    return int(servo.counters.get(name, 0)) if servo is not None else 0


def _servo_windows(healths: Sequence[HealthRecord], t0_s: float) -> _ServoWindows:
    """Missed windows during the run: the newest count minus the count of the last record
    at or before the run's start (the first record when none is)."""
    if not healths:
        return _ServoWindows(-1, -1, 0)
    ordered = sorted(healths, key=lambda h: h.t_s)
    before = [h for h in ordered if h.t_s <= t0_s]
    first, last = (before[-1] if before else ordered[0]), ordered[-1]
    total = _servo_counter(last, "missed_windows")
    start = _servo_counter(first, "missed_windows")
    return _ServoWindows(total - start, total, _servo_counter(last, "cycles"))


def _flags(timing: RigTiming, truth: FloatArray, run: _Run) -> list[str]:
    flags = []
    if timing.health_records == 0:
        flags.append("no health records: missed windows unknown")
    elif timing.missed_windows > 0:
        flags.append(f"{timing.missed_windows} servo windows missed")
    if timing.truth_late > LATE_TRUTH_SHARE * run.duration_s / TRUTH_PERIOD_S:
        flags.append(f"truth sampler {timing.truth_late} samples late")
    if truth[-1, 0] < run.end_s - 2 * WINDOW_S:
        flags.append(f"truth ends {run.end_s - truth[-1, 0]:.1f} s early")
    if timing.exit_code not in (0, None):
        flags.append(f"daemon exit code {timing.exit_code}")
    return flags


def _record(
    spec: RigSpec, truth: FloatArray, run: _Run, episodes: Sequence[EpisodeRecord]
) -> RunRecord:
    """The Table I record of the run, on the true offset."""
    rms, euclid, window_rms = windowed_metric(truth[:, 0], truth[:, 1:3], run.t0_s, run.duration_s)
    run_episodes = [e for e in episodes if run.holds(e.t_s)]
    nus = [float(e.nu_bar) for e in run_episodes if spec.algorithm.rough_feedback]
    return RunRecord(
        algorithm=spec.algorithm.canonical,
        column=spec.label,
        seed=spec.seed,
        variant=spec.variant,
        rms_px=rms,
        rms_euclid_px=euclid,
        episodes=len(run_episodes),
        nu_bar_mean=float(np.mean(nus)) if nus else 0.0,
        n_steps=round(run.duration_s / CYCLE_S),  # the 20 ms loop's steps, as Table I's
        window_rms_px=window_rms,
    )


def summarise(
    spec: RigSpec,
    truth: FloatArray,
    *,
    states: Sequence[StateRecord],
    healths: Sequence[HealthRecord],
    episodes: Sequence[EpisodeRecord],
    wall_s: float = 0.0,
    exit_code: int | None = None,
    truth_late: int = 0,
    clocks: Mapping[str, Any] | None = None,
) -> RigResult:
    """A run's record, cross-check and timing health from what it wrote (pure)."""
    if truth.shape[0] == 0:
        raise RigError("the truth file holds no samples")
    run = _Run(float(truth[0, 0]), spec.run_s)
    perceived = _perceived(states, run)
    windows = _servo_windows(healths, run.t0_s)
    phases = run_phases(clocks or {}, healths)
    timing = RigTiming(
        missed_windows=windows.missed_in_run,
        servo_cycles=windows.cycles,
        missed_windows_total=windows.missed_total,
        steps_per_s=perceived.steps_per_s,
        frames_per_s_nominal=spec.knobs.fps,
        frame_to_servo_ms_p50=perceived.latency_p50_ms,
        frame_to_servo_ms_p99=perceived.latency_p99_ms,
        lost_fraction=perceived.lost_fraction,
        truth_samples=int(truth.shape[0]),
        truth_late=truth_late,
        health_records=len(healths),
        state_records=len(states),
        wall_s=wall_s,
        exit_code=exit_code,
        frame_phase_ms=phases.frame_ms,
        pic_phase_ms=phases.pic_ms,
        pic_phase_end_ms=phases.pic_end_ms,
    )
    record = _record(spec, truth, run, episodes)
    return RigResult(spec, record, perceived.rms_px, timing, _flags(timing, truth, run))
