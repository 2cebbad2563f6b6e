"""Table I on the rig replica: cells run through the real ``alice run --sim`` daemon.

Each run is one daemon subprocess — the code the robot runs: the rendered ``SimCamera`` at
its frame rate (optionally ``delay_frames`` late), the real locator, the learner, the 20 ms
servo scheduler and the ``VirtualPic`` behind a pty with its servo speed — with one
controller, one Table I column's trajectory and noise, one seed, fresh tables, for the
column's duration in real time.

The metric is Table I's (SPEC §6, ``alice.sim.tracking_error``) on the *true* offset: the
daemon's sim devices write it every 20 ms (``[sim] truth_file``, alice/sim/truth.py: the
trajectory's noise-free position minus the camera's pointing from the virtual PIC's
physical servo positions). Windows are 1 s of the run's time from the target's first
appearance (the first frame).

Beside it each run records the daemon's own telemetry over Zenoh (a client session on the
run's own loopback port): the state stream (perceived offsets → the same metric,
``telemetry_rms_px``, a cross-check; control steps per second; frame-to-servo latency) and
the health stream (servo windows missed during the run). A run whose daemon missed servo
windows, or whose truth sampler fell behind, is *flagged*: it is kept in results.json but
left out of the cell means and the claims check.
"""

from __future__ import annotations

import contextlib
import json
import math
import os
import shutil
import signal
import socket
import subprocess
import sys
import tempfile
import threading
import time
from collections.abc import Callable, Mapping, Sequence
from concurrent.futures import ThreadPoolExecutor
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path
from typing import Any, TypeVar

import numpy as np
import numpy.typing as npt

from alice.errors import AliceError
from alice.experiments.engine import RunRecord
from alice.experiments.table1 import COLUMNS
from alice.learning.params import Algorithm, parse_algorithm
from alice.sim.truth import TRUTH_HEADER

FloatArray = npt.NDArray[np.float64]
T = TypeVar("T")
WINDOW_S = 1.0
READY_TEXT = "alice: running"
START_TIMEOUT_S = 120.0  # a loaded machine: imports and the first render can be slow
STOP_TIMEOUT_S = 30.0
LATE_TRUTH_SHARE = 0.05  # more truth samples skipped than this share flags the run
KNOB_NAMES = ("fps", "delay_frames", "servo_speed")


class RigError(AliceError):
    """A rig run could not be carried out (the daemon did not start, or died)."""


@dataclass(frozen=True)
class Knobs:
    """The rig's timing: camera frame rate, camera latency (frames), servo speed (µs/s)."""

    fps: float = 30.0
    delay_frames: int = 0
    servo_speed: float = 6000.0

    def label(self, base: Knobs | None = None) -> str:
        """``fps=15`` etc. for the knobs that differ from ``base`` ("" when none do)."""
        base = base or Knobs()
        parts = [
            f"{name}={_fmt(getattr(self, name))}"
            for name in KNOB_NAMES
            if getattr(self, name) != getattr(base, name)
        ]
        return ",".join(parts)


def _fmt(value: float) -> str:
    return f"{value:g}"


@dataclass(frozen=True)
class RigSpec:
    """One rig run. ``column`` is the Table I column; ``duration_s`` may shorten it."""

    algorithm: Algorithm
    column: str
    seed: int
    knobs: Knobs = Knobs()
    duration_s: float | None = None
    variant: str = ""  # the knobs' label when they differ from the base

    @property
    def run_s(self) -> float:
        return self.duration_s if self.duration_s is not None else COLUMNS[self.column].duration_s

    @property
    def label(self) -> str:
        """The record's column: the Table I column (``/40s`` when shortened), with the
        variant after ``@``."""
        column = self.column if self.duration_s is None else f"{self.column}/{self.run_s:g}s"
        return f"{column}@{self.variant}" if self.variant else column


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


# ---------------------------------------------------------------------- planning


def plan(
    algorithms: Sequence[Algorithm],
    columns: Sequence[str],
    seeds: Sequence[int],
    *,
    knobs: Sequence[Knobs] = (Knobs(),),
    duration_s: float | None = None,
    base: Knobs | None = None,
) -> list[RigSpec]:
    """Every (knobs, column, seed, algorithm); seeds outermost-but-one so an interrupted
    run still has every algorithm of the seeds it reached."""
    base = base or Knobs()
    return [
        RigSpec(algorithm, column, seed, k, duration_s, k.label(base))
        for k in knobs
        for column in columns
        for seed in seeds
        for algorithm in algorithms
    ]


def one_at_a_time(base: Knobs, variations: Mapping[str, Sequence[float]]) -> list[Knobs]:
    """The base knobs, then each knob's values with the others at base (no duplicates)."""
    out = [base]
    for name, values in variations.items():
        if name not in KNOB_NAMES:
            raise RigError(f"unknown knob {name!r}; knobs: {', '.join(KNOB_NAMES)}")
        for value in values:
            if name == "delay_frames":
                knobs = replace(base, delay_frames=int(value))
            elif name == "fps":
                knobs = replace(base, fps=float(value))
            else:
                knobs = replace(base, servo_speed=float(value))
            if knobs not in out:
                out.append(knobs)
    return out


# ---------------------------------------------------------------------- one run


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def daemon_env(
    spec: RigSpec, run_dir: Path, zenoh_port: int, robot_id: str, base: Mapping[str, str]
) -> dict[str, str]:
    """The environment of one run's daemon: ``ALICE_*`` settings only, nothing inherited."""
    scenario = COLUMNS[spec.column]
    env = {k: v for k, v in base.items() if not k.startswith(("ALICE_", "NOTIFY_", "WATCHDOG_"))}
    env.update(
        {
            "PYTHONUNBUFFERED": "1",
            "ALICE_SIM__TRAJECTORY": scenario.trajectory,
            "ALICE_SIM__SPEED_PX": json.dumps(list(scenario.speed_px)),
            "ALICE_SIM__RADIUS_PX": str(scenario.radius_px),
            "ALICE_SIM__SEED": str(spec.seed),
            "ALICE_SIM__PATH_MINUTES": str(max(1.0, math.ceil(spec.run_s / 60.0) + 1.0)),
            "ALICE_SIM__NOISE_PX": str(scenario.noise_amplitude_px if scenario.noise else 0.0),
            "ALICE_SIM__NOISE_PROBABILITY": str(scenario.noise_probability),
            "ALICE_SIM__TRUTH_FILE": str(run_dir / "truth.csv"),
            "ALICE_SIM__CAMERA__FPS": _fmt(spec.knobs.fps),
            "ALICE_SIM__CAMERA__DELAY_FRAMES": str(spec.knobs.delay_frames),
            "ALICE_SIM__SERVO_SPEED_US_PER_S": _fmt(spec.knobs.servo_speed),
            # the robot calibrated to its servos: the pose estimate follows at their speed
            "ALICE_SERVO__LIMITS__PAN__SPEED_US_PER_S": _fmt(spec.knobs.servo_speed),
            "ALICE_SERVO__LIMITS__TILT__SPEED_US_PER_S": _fmt(spec.knobs.servo_speed),
            "ALICE_LOOP__CONTROLLER": spec.algorithm.canonical,
            "ALICE_LOOP__SEED": str(spec.seed),
            "ALICE_STORE__DIRECTORY": str(run_dir / "store"),
            "ALICE_STORE__LOAD_AT_START": "false",
            "ALICE_API__ENABLED": "false",
            "ALICE_TELEMETRY__ROBOT_ID": robot_id,
            "ALICE_TELEMETRY__FRAME_RATE_HZ": "0",
            "ALICE_TELEMETRY__ZENOH__LISTEN": json.dumps([f"tcp/127.0.0.1:{zenoh_port}"]),
        }
    )
    return env


class TelemetryTap:
    """A Zenoh client on one daemon's loopback port collecting its state/health/episodes."""

    def __init__(self, port: int, robot_id: str) -> None:
        self.port, self.robot_id = port, robot_id
        self.messages: list[tuple[str, bytes]] = []
        self._lock = threading.Lock()
        self._session: Any = None
        self._subscriber: Any = None

    def open(self, timeout_s: float = 20.0) -> None:
        from alice.telemetry.zenoh_config import ZenohMode, ZenohSettings, open_session

        settings = ZenohSettings(
            mode=ZenohMode.CLIENT, connect=[f"tcp/127.0.0.1:{self.port}"], connect_timeout_ms=2000
        )
        deadline_s = time.monotonic() + timeout_s
        while True:
            try:
                self._session = open_session(settings)
                break
            except AliceError:
                if time.monotonic() > deadline_s:
                    raise
                time.sleep(0.2)
        self._subscriber = self._session.declare_subscriber(f"alice/{self.robot_id}/*", self._take)

    def _take(self, sample: Any) -> None:
        key = str(sample.key_expr)
        if key.endswith("/frame"):
            return
        with self._lock:
            self.messages.append((key, sample.payload.to_bytes()))

    def close(self) -> None:
        with contextlib.suppress(Exception):
            if self._subscriber is not None:
                self._subscriber.undeclare()
        with contextlib.suppress(Exception):
            if self._session is not None:
                self._session.close()

    def records(self, kind: str) -> list[dict[str, Any]]:
        with self._lock:
            items = list(self.messages)
        out = []
        for key, payload in items:
            if key.endswith("/" + kind):
                with contextlib.suppress(ValueError):
                    out.append(json.loads(payload))
        return out


def read_truth(path: Path) -> FloatArray:
    """The truth CSV → (n, 7) array (t_s, ex, ey, target x, y, pan, tilt)."""
    if not path.exists():
        raise RigError(f"the daemon wrote no truth file at {path}")
    lines = path.read_text(encoding="utf-8").splitlines()
    if not lines or lines[0] != TRUTH_HEADER:
        raise RigError(f"{path}: not a truth file (header {lines[:1]})")
    rows = [line.split(",") for line in lines[1:] if line.count(",") == 6]
    return np.array(rows, dtype=np.float64).reshape(-1, 7)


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


def _servo_counters(record: Mapping[str, Any]) -> Mapping[str, float]:
    servo = record.get("components", {}).get("servo", {})
    counters: Mapping[str, float] = servo.get("counters", {})
    return counters


def summarise(
    spec: RigSpec,
    truth: FloatArray,
    *,
    states: Sequence[Mapping[str, Any]],
    healths: Sequence[Mapping[str, Any]],
    episodes: Sequence[Mapping[str, Any]],
    wall_s: float = 0.0,
    exit_code: int | None = None,
    truth_late: int = 0,
) -> RigResult:
    """A run's record, cross-check and timing health from what it wrote (pure)."""
    if truth.shape[0] == 0:
        raise RigError("the truth file holds no samples")
    duration_s = spec.run_s
    t0_s = float(truth[0, 0])
    rms, euclid, window_rms = windowed_metric(truth[:, 0], truth[:, 1:3], t0_s, duration_s)
    end_s = t0_s + int(duration_s // WINDOW_S) * WINDOW_S
    in_run = [s for s in states if t0_s <= s["t_s"] < end_s and s.get("offset_x_px") is not None]
    if in_run:
        t = np.array([s["t_s"] for s in in_run])
        off = np.array([[s["offset_x_px"], s["offset_y_px"]] for s in in_run])
        tele_rms = windowed_metric(t, off, t0_s, duration_s)[0]
        span_s = max(float(t[-1] - t[0]), 1e-9)
        steps_per_s = (len(in_run) - 1) / span_s if len(in_run) > 1 else 0.0
        lost = float(np.mean([bool(s.get("target_lost")) for s in in_run]))
    else:
        tele_rms, steps_per_s, lost = math.nan, 0.0, 1.0
    latencies = [
        s["timing"]["frame_to_command_ms"]
        for s in in_run
        if s.get("timing", {}).get("frame_to_command_ms") is not None
    ]
    p50 = float(np.percentile(latencies, 50)) if latencies else None
    p99 = float(np.percentile(latencies, 99)) if latencies else None
    ordered = sorted(healths, key=lambda h: h["t_s"])
    before = [h for h in ordered if h["t_s"] <= t0_s]
    first = before[-1] if before else (ordered[0] if ordered else None)
    last = ordered[-1] if ordered else None
    missed_total = int(_servo_counters(last).get("missed_windows", 0)) if last else -1
    missed_start = int(_servo_counters(first).get("missed_windows", 0)) if first else 0
    cycles = int(_servo_counters(last).get("cycles", 0)) if last else 0
    run_episodes = [e for e in episodes if t0_s <= e["t_s"] < end_s]
    nus = [float(e["nu_bar"]) for e in run_episodes if spec.algorithm.rough_feedback]
    timing = RigTiming(
        missed_windows=missed_total - missed_start if last else -1,
        servo_cycles=cycles,
        missed_windows_total=missed_total,
        steps_per_s=float(steps_per_s),
        frames_per_s_nominal=spec.knobs.fps,
        frame_to_servo_ms_p50=p50,
        frame_to_servo_ms_p99=p99,
        lost_fraction=lost,
        truth_samples=int(truth.shape[0]),
        truth_late=truth_late,
        health_records=len(healths),
        state_records=len(states),
        wall_s=wall_s,
        exit_code=exit_code,
    )
    flags = []
    if last is None:
        flags.append("no health records: missed windows unknown")
    elif timing.missed_windows > 0:
        flags.append(f"{timing.missed_windows} servo windows missed")
    if truth_late > LATE_TRUTH_SHARE * duration_s / 0.020:
        flags.append(f"truth sampler {truth_late} samples late")
    if truth[-1, 0] < end_s - 2 * WINDOW_S:
        flags.append(f"truth ends {end_s - truth[-1, 0]:.1f} s early")
    if exit_code not in (0, None):
        flags.append(f"daemon exit code {exit_code}")
    record = RunRecord(
        algorithm=spec.algorithm.canonical,
        column=spec.label,
        seed=spec.seed,
        variant=spec.variant,
        rms_px=rms,
        rms_euclid_px=euclid,
        episodes=len(run_episodes),
        nu_bar_mean=float(np.mean(nus)) if nus else 0.0,
        n_steps=round(duration_s / 0.020),
        window_rms_px=window_rms,
    )
    return RigResult(spec, record, float(tele_rms), timing, flags)


def _truth_late(truth: FloatArray, period_s: float = 0.020) -> int:
    """Grid samples skipped: gaps between consecutive samples longer than 1.5 periods."""
    if truth.shape[0] < 2:
        return 0
    gaps = np.diff(truth[:, 0])
    return int(np.sum(np.maximum(np.rint(gaps / period_s) - 1, 0)[gaps > 1.5 * period_s]))


def _ready(log: Path) -> bool:
    with contextlib.suppress(OSError):
        return READY_TEXT in log.read_text(encoding="utf-8", errors="replace")
    return False


def _first_truth_s(path: Path) -> float | None:
    with contextlib.suppress(OSError, ValueError, IndexError):
        with path.open(encoding="utf-8") as fh:
            fh.readline()
            line = fh.readline()
        if line.endswith("\n"):
            return float(line.split(",", 1)[0])
    return None


def run_one(
    spec: RigSpec,
    work_dir: Path | None = None,
    *,
    python: str = sys.executable,
    keep: bool = False,
    save_dir: Path | None = None,
) -> RigResult:
    """Run one spec through a fresh daemon subprocess, in real time; its result.

    ``save_dir``: also write the run's truth.csv and its telemetry (telemetry.jsonl) there,
    in ``<column>_<algorithm>_<seed>/``."""
    run_dir = Path(tempfile.mkdtemp(prefix="alice-rig-", dir=work_dir))
    port = free_port()
    robot_id = f"rig-{os.getpid()}-{port}"
    env = daemon_env(spec, run_dir, port, robot_id, os.environ)
    out_log, err_log = run_dir / "daemon.out", run_dir / "daemon.err"
    tap = TelemetryTap(port, robot_id)
    start_s = time.monotonic()
    with out_log.open("wb") as out, err_log.open("wb") as err:
        proc = subprocess.Popen(
            [python, "-m", "alice", "run", "--sim", "--log-level", "WARNING"],
            env=env,
            stdout=out,
            stderr=err,
            stdin=subprocess.DEVNULL,
            start_new_session=True,
            cwd=run_dir,
        )
    try:
        _wait(lambda: _ready(out_log), proc, START_TIMEOUT_S, "the daemon to start", err_log)
        tap.open()
        t0_s = _wait(lambda: _first_truth_s(run_dir / "truth.csv"), proc, 30.0, "truth", err_log)
        end_s = t0_s + spec.run_s + 0.3
        while (now_s := time.monotonic()) < end_s:
            if proc.poll() is not None:
                raise RigError(f"the daemon exited early ({proc.returncode}): {_tail(err_log)}")
            time.sleep(min(1.0, end_s - now_s))
        proc.send_signal(signal.SIGTERM)
        try:
            exit_code: int | None = proc.wait(STOP_TIMEOUT_S)
        except subprocess.TimeoutExpired:
            proc.kill()
            exit_code = proc.wait()
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
        tap.close()
    truth = read_truth(run_dir / "truth.csv")
    result = summarise(
        spec,
        truth,
        states=tap.records("state"),
        healths=tap.records("health"),
        episodes=tap.records("episode"),
        wall_s=time.monotonic() - start_s,
        exit_code=exit_code,
        truth_late=_truth_late(truth),
    )
    if save_dir is not None:
        name = f"{spec.label}_{spec.algorithm.canonical}_{spec.seed}".replace("/", "-")
        target = save_dir / name.replace("@", "_").replace(",", "_")
        target.mkdir(parents=True, exist_ok=True)
        shutil.copy2(run_dir / "truth.csv", target / "truth.csv")
        with (target / "telemetry.jsonl").open("w", encoding="utf-8") as fh:
            for key, payload in tap.messages:
                fh.write(json.dumps({"key": key, "payload": json.loads(payload)}) + "\n")
    if not keep:
        shutil.rmtree(run_dir, ignore_errors=True)
    return result


def _tail(path: Path, n: int = 5) -> str:
    with contextlib.suppress(OSError):
        return " | ".join(path.read_text(errors="replace").strip().splitlines()[-n:])
    return ""


def _wait(
    probe: Callable[[], T | bool | None],
    proc: subprocess.Popen[bytes],
    timeout_s: float,
    what: str,
    err_log: Path,
) -> T:
    deadline_s = time.monotonic() + timeout_s
    while True:
        value = probe()
        if value:
            return value  # type: ignore[return-value]
        if proc.poll() is not None:
            raise RigError(f"the daemon exited ({proc.returncode}) before {what}: {_tail(err_log)}")
        if time.monotonic() > deadline_s:
            raise RigError(f"timed out after {timeout_s:g} s waiting for {what}")
        time.sleep(0.05)


def run_all(
    specs: Sequence[RigSpec],
    jobs: int = 1,
    on_result: Callable[[RigResult], None] | None = None,
    work_dir: Path | None = None,
    save_dir: Path | None = None,
) -> list[RigResult]:
    """Every spec, ``jobs`` daemons side by side; results in spec order (failed runs are
    reported through ``on_result``'s absence and logged, not raised)."""
    results: list[RigResult | None] = [None] * len(specs)
    lock = threading.Lock()

    def one(i: int) -> None:
        try:
            result = run_one(specs[i], work_dir, save_dir=save_dir)
        except RigError as exc:
            print(
                f"rig: {specs[i].algorithm.canonical} {specs[i].label} seed {specs[i].seed}:"
                f" failed: {exc}",
                file=sys.stderr,
                flush=True,
            )
            return
        results[i] = result
        if on_result is not None:
            with lock:
                on_result(result)

    with ThreadPoolExecutor(max_workers=jobs) as pool:
        list(pool.map(one, range(len(specs))))
    return [r for r in results if r is not None]


# ---------------------------------------------------------------------- writing


def _complete_seeds(records: Sequence[RunRecord]) -> list[RunRecord]:
    """Only seeds every algorithm of the record's column has (the claims pair by seed)."""
    algorithms: dict[str, set[str]] = {}
    seeds: dict[tuple[str, int], set[str]] = {}
    for r in records:
        algorithms.setdefault(r.column, set()).add(r.algorithm)
        seeds.setdefault((r.column, r.seed), set()).add(r.algorithm)
    return [r for r in records if seeds[(r.column, r.seed)] == algorithms[r.column]]


def check_claims_run(cells: Mapping[tuple[Algorithm, str], FloatArray]) -> list[Any]:
    """Table I's claims (``alice.experiments.claims``, the same tests) restricted to the cells
    that were run: a claim keeps the comparisons whose two cells exist (e.g. "classical is
    worst under noise" becomes "actor-critic and Q-learning each beat classical" when only
    those three ran); a claim with none left is skipped. The text says when it was cut."""
    from alice.experiments.claims import CLAIMS, Claim, check_claim

    out = []
    for claim in CLAIMS:
        kept = tuple(c for c in claim.comparisons if c.left in cells and c.right in cells)
        if not kept:
            continue
        text = (
            claim.text
            if len(kept) == len(claim.comparisons)
            else (
                f"{claim.text} [{len(kept)} of {len(claim.comparisons)} comparisons: the cells run]"
            )
        )
        result = check_claim(Claim(claim.key, text, kept), cells)
        if result is not None:
            out.append(result)
    return out


def _fmt_px(value: float | None) -> str:
    return "—" if value is None or not math.isfinite(value) else f"{value:.2f}"


def timing_markdown(results: Sequence[RigResult]) -> str:
    """One line per run: its error, the telemetry cross-check and the timing health."""
    lines = [
        "| algorithm | column | seed | rms px (truth) | rms px (telemetry) | steps/s "
        "| frame→servo p50 / p99 ms | missed windows / cycles | truth late | lost | flags |",
        "|---|---|---:|---:|---:|---:|---:|---:|---:|---:|---|",
    ]
    for r in results:
        t = r.timing
        lines.append(
            f"| {r.record.algorithm} | {r.record.column} | {r.record.seed} "
            f"| {_fmt_px(r.record.rms_px)} | {_fmt_px(r.telemetry_rms_px)} "
            f"| {t.steps_per_s:.1f} | {_fmt_px(t.frame_to_servo_ms_p50)} / "
            f"{_fmt_px(t.frame_to_servo_ms_p99)} | {t.missed_windows} / {t.servo_cycles} "
            f"| {t.truth_late} | {t.lost_fraction:.1%} | {'; '.join(r.flags) or 'clean'} |"
        )
    return "\n".join(lines)


def write_rig(
    out_dir: Path,
    results: Sequence[RigResult],
    config: Mapping[str, Any],
    command: str,
    wall_s: float,
) -> Path:
    """results.json (Table I format: runs, cells, claims; plus each run's timing and flags,
    and the cells of the clean runs alone) and report.md."""
    from alice.experiments.report import (
        cell_rows,
        cells_of,
        claim_rows,
        claims_markdown,
        table_markdown,
    )

    out_dir.mkdir(parents=True, exist_ok=True)
    records = [r.record for r in results]
    clean = [r.record for r in results if not r.flagged]
    table1 = [r.record for r in results if not r.spec.variant]

    def claims_of(rows: Sequence[RunRecord]) -> list[Any]:
        complete = _complete_seeds(rows)
        return check_claims_run(cells_of(complete)) if complete else []

    claims_all = claims_of(table1)
    clean_ids = {id(r) for r in clean}
    claims_clean = claims_of([r for r in table1 if id(r) in clean_ids])
    document = {
        "config": dict(config),
        "command": command,
        "wall_s": wall_s,
        "runs": [r.summary() for r in results],
        "cells": cell_rows(records) if records else [],
        "cells_clean": cell_rows(clean) if clean else [],
        "claims": claim_rows(claims_all),
        "claims_clean": claim_rows(claims_clean),
        "flagged_runs": sum(r.flagged for r in results),
    }
    (out_dir / "results.json").write_text(json.dumps(document, indent=1) + "\n", encoding="utf-8")
    n_flagged = document["flagged_runs"]
    parts = [
        "# Table I on the rig replica (alice experiment rig)",
        "",
        f"Command: `{command}`  ",
        f"Wall time: {wall_s / 60:.1f} min for {len(results)} runs "
        f"({n_flagged} flagged: their daemon missed servo windows or the truth sampler fell "
        "behind).  ",
        "Metric: mean of 1 s window RMS of q = (ex² + ey²)/2 on the TRUE offset sampled every "
        "20 ms by the sim devices (alice/sim/truth.py), px. Telemetry column: the same metric on "
        "the daemon's own perceived offsets (its Zenoh state stream).",
        "",
        "## All runs (mean ± sd over seeds; flagged runs included, see the timing table)",
        "",
        table_markdown(records) if records else "(none)",
        "",
        "## Clean runs only",
        "",
        table_markdown(clean) if clean else "(no run was clean)",
        "",
    ]
    if claims_all:
        parts += ["## Claims check (Table I columns, all runs)", "", claims_markdown(claims_all)]
        parts += [""]
    if claims_clean:
        parts += ["## Claims check (clean runs only)", "", claims_markdown(claims_clean), ""]
    parts += ["## Every run's timing health", "", timing_markdown(results), ""]
    path = out_dir / "report.md"
    path.write_text("\n".join(parts) + "\n", encoding="utf-8")
    return path


# ---------------------------------------------------------------------- merging and plots


def load_results(path: Path) -> list[RigResult]:
    """The runs of a rig results.json back as results (the window series is not kept there:
    the records carry an empty one)."""
    document = json.loads(path.read_text(encoding="utf-8"))
    out = []
    for run in document["runs"]:
        knobs = Knobs(**run["knobs"])
        column = run["base_column"]
        duration = None if run["duration_s"] == COLUMNS[column].duration_s else run["duration_s"]
        spec = RigSpec(
            parse_algorithm(run["algorithm"]), column, run["seed"], knobs, duration, run["variant"]
        )
        record = RunRecord(
            algorithm=run["algorithm"],
            column=run["column"],
            seed=run["seed"],
            variant=run["variant"],
            rms_px=run["rms_px"],
            rms_euclid_px=run["rms_euclid_px"],
            episodes=run["episodes"],
            nu_bar_mean=run["nu_bar_mean"],
            n_steps=run["n_steps"],
            window_rms_px=np.zeros(0),
            n_classes_mean=run.get("n_classes_mean", 0.0),
        )
        timing = RigTiming(**run["timing"])
        out.append(RigResult(spec, record, run["telemetry_rms_px"], timing, list(run["flags"])))
    return out


def plot_sweep(results: Sequence[RigResult], path: Path, base: Knobs | None = None) -> Path:
    """One panel per (base column, knob): each algorithm's error against the knob's value
    (the base run included; one point per seed, the line through the means)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    base = base or Knobs()
    columns = list(dict.fromkeys(r.spec.column for r in results))
    algorithms = list(dict.fromkeys(r.record.algorithm for r in results))
    fig, axes = plt.subplots(
        len(columns),
        len(KNOB_NAMES),
        figsize=(4.2 * len(KNOB_NAMES), 3.3 * len(columns)),
        squeeze=False,
    )
    for row, column in enumerate(columns):
        for col, knob in enumerate(KNOB_NAMES):
            ax = axes[row][col]
            for algorithm in algorithms:
                points: dict[float, list[float]] = {}
                for r in results:
                    others = all(
                        getattr(r.spec.knobs, k) == getattr(base, k)
                        for k in KNOB_NAMES
                        if k != knob
                    )
                    if r.spec.column == column and r.record.algorithm == algorithm and others:
                        points.setdefault(float(getattr(r.spec.knobs, knob)), []).append(
                            r.record.rms_px
                        )
                if not points:
                    continue
                xs = sorted(points)
                (line,) = ax.plot(xs, [np.mean(points[x]) for x in xs], marker="o", label=algorithm)
                for x in xs:
                    ax.scatter([x] * len(points[x]), points[x], s=8, color=line.get_color())
            ax.set_xlabel(knob + (" (µs/s)" if knob == "servo_speed" else ""))
            ax.set_ylabel("RMS px (true offset)")
            seconds = next(r.spec.run_s for r in results if r.spec.column == column)
            ax.set_title(f"{column} column, {seconds:g} s runs: {knob}", fontsize=10)
            ax.axvline(float(getattr(base, knob)), color="grey", lw=0.5, ls=":")
            ax.grid(alpha=0.3)
    axes[0][0].legend(fontsize=8)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def main(argv: Sequence[str] | None = None) -> int:
    """``python -m alice.experiments.rig merge OUT IN.json...`` (one results.json and report
    from several rig runs, e.g. seeds run separately) or ``plot OUT.png IN.json`` (the
    sweep's plot)."""
    import argparse

    parser = argparse.ArgumentParser(description=main.__doc__)
    parser.add_argument("action", choices=["merge", "plot"])
    parser.add_argument("out", type=Path)
    parser.add_argument("inputs", type=Path, nargs="+")
    args = parser.parse_args(argv)
    results = [r for p in args.inputs for r in load_results(p)]
    if args.action == "plot":
        print(plot_sweep(results, args.out))
        return 0
    documents = [json.loads(p.read_text(encoding="utf-8")) for p in args.inputs]
    config = {**documents[0]["config"], "merged_from": [str(p) for p in args.inputs]}
    config["seeds"] = sorted({s for d in documents for s in d["config"]["seeds"]})
    command = " ; ".join(d["command"] for d in documents)
    wall_s = sum(d["wall_s"] for d in documents)
    algorithm_order = {a: i for i, a in enumerate(Algorithm)}
    results.sort(key=lambda r: (r.spec.label, r.spec.seed, algorithm_order[r.spec.algorithm]))
    print(write_rig(args.out, results, config, command, wall_s))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
