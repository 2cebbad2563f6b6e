"""Running rig specs: each one a fresh ``alice run --sim`` daemon subprocess in real time,
tapped over Zenoh, stopped with SIGTERM, then scored."""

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
import traceback
from collections.abc import Callable, Mapping, Sequence
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path
from typing import Any, TypeVar

from alice.experiments.rig.plan import RigError, RigSpec, fmt_number
from alice.experiments.rig.score import RigResult, late_truth_samples, read_truth, summarise
from alice.experiments.rig.tap import TelemetryTap
from alice.experiments.table1 import COLUMNS
from alice.telemetry.schema import EpisodeRecord, HealthRecord, StateRecord

T = TypeVar("T")
READY_TEXT = "alice: running"
START_TIMEOUT_S = 120.0  # a loaded machine: imports and the first render can be slow
STOP_TIMEOUT_S = 30.0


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
            "ALICE_SIM__CAMERA__FPS": fmt_number(spec.knobs.fps),
            "ALICE_SIM__CAMERA__DELAY_FRAMES": str(spec.knobs.delay_frames),
            "ALICE_SIM__SERVO_SPEED_US_PER_S": fmt_number(spec.knobs.servo_speed),
            # the robot calibrated to its servos: the pose estimate follows at their speed
            "ALICE_SERVO__LIMITS__PAN__SPEED_US_PER_S": fmt_number(spec.knobs.servo_speed),
            "ALICE_SERVO__LIMITS__TILT__SPEED_US_PER_S": fmt_number(spec.knobs.servo_speed),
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
    tap = TelemetryTap(port, robot_id)
    start_s = time.monotonic()
    exit_code = _run_daemon(spec, run_dir, env, python, tap)
    truth = read_truth(run_dir / "truth.csv")
    result = summarise(
        spec,
        truth,
        states=tap.records(StateRecord),
        healths=tap.records(HealthRecord),
        episodes=tap.records(EpisodeRecord),
        wall_s=time.monotonic() - start_s,
        exit_code=exit_code,
        truth_late=late_truth_samples(truth),
        clocks=_read_clocks(run_dir / "truth.clocks.json"),
    )
    if save_dir is not None:
        _save_run(spec, run_dir, tap, save_dir)
    if not keep:
        shutil.rmtree(run_dir, ignore_errors=True)
    return result


def _run_daemon(
    spec: RigSpec, run_dir: Path, env: Mapping[str, str], python: str, tap: TelemetryTap
) -> int | None:
    """Start the daemon, tap it, let it run the spec's time from its first truth sample,
    stop it; its exit code."""
    out_log, err_log = run_dir / "daemon.out", run_dir / "daemon.err"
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
        return _stop(proc)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
        tap.close()


def _stop(proc: subprocess.Popen[bytes]) -> int | None:
    proc.send_signal(signal.SIGTERM)
    try:
        return proc.wait(STOP_TIMEOUT_S)
    except subprocess.TimeoutExpired:
        proc.kill()
        return proc.wait()


def _save_run(spec: RigSpec, run_dir: Path, tap: TelemetryTap, save_dir: Path) -> None:
    name = f"{spec.label}_{spec.algorithm.canonical}_{spec.seed}".replace("/", "-")
    target = save_dir / name.replace("@", "_").replace(",", "_")
    target.mkdir(parents=True, exist_ok=True)
    shutil.copy2(run_dir / "truth.csv", target / "truth.csv")
    with contextlib.suppress(OSError):
        shutil.copy2(run_dir / "truth.clocks.json", target / "truth.clocks.json")
    with (target / "telemetry.jsonl").open("w", encoding="utf-8") as fh:
        for key, payload in tap.messages:
            fh.write(json.dumps({"key": key, "payload": json.loads(payload)}) + "\n")


def _read_clocks(path: Path) -> dict[str, Any]:
    """The truth's clock sidecar (alice/sim/truth.py); {} when absent or unreadable."""
    with contextlib.suppress(OSError, ValueError):
        facts = json.loads(path.read_text(encoding="utf-8"))
        if isinstance(facts, dict):
            return facts
    return {}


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
    *,
    rerun_flagged: int = 0,
) -> list[RigResult]:
    """Every spec, ``jobs`` daemons side by side; results in spec order (failed runs are
    reported through ``on_result``'s absence and logged, not raised). A flagged run is run
    again, up to ``rerun_flagged`` more times, until one is clean: every attempt is in the
    results (the flagged ones for the sensitivity table), the reruns saved under
    ``save_dir/rerun<N>``."""
    results: list[list[RigResult]] = [[] for _ in specs]
    lock = threading.Lock()

    def attempt(i: int, n: int) -> RigResult | None:
        where = save_dir if save_dir is None or n == 0 else save_dir / f"rerun{n}"
        try:
            return run_one(specs[i], work_dir, save_dir=where)
        except RigError as exc:
            print(
                f"rig: {specs[i].algorithm.canonical} {specs[i].label} seed {specs[i].seed}:"
                f" failed: {exc}",
                file=sys.stderr,
                flush=True,
            )
            return None

    def one(i: int) -> None:
        for n in range(1 + max(0, rerun_flagged)):
            result = attempt(i, n)
            if result is None:
                return
            results[i].append(result)
            if on_result is not None:
                with lock:
                    try:
                        on_result(result)
                    except Exception as exc:  # a report's fault must not stop the campaign
                        print(f"rig: reporting a result failed: {exc!r}", file=sys.stderr)
                        traceback.print_exc()
            if not result.flagged:
                return

    with ThreadPoolExecutor(max_workers=jobs) as pool:
        list(pool.map(one, range(len(specs))))
    return [r for attempts in results for r in attempts]
