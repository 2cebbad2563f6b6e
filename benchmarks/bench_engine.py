"""Benchmark of the experiment engine (learning core + geometric loop).

Measures, on this machine, in one run:
  1. steps/s per controller with the Table I batch (2 variants × 4 columns × 20 seeds = 160
     runs in lock-step), against a baseline of runs of that batch one at a time (B = 1): by
     default seed 0 of each variant × column (8 of the 160, 4 of classical's 80: every
     algorithm and scenario of the batch, each alone); --baseline-runs all runs all of them;
  2. the service's view: one OnlineLearner.step (B = 1), median and p99 latency;
  3. the whole Table I (7 × 5 × 20 runs, ≈ 8.8 M steps) through the engine with --jobs 2,
     and the full `alice experiment table1 --seeds 20 --jobs 2` command (wall, peak memory).

Usage:  .venv/bin/python benchmarks/bench_engine.py [--repeats 3] [--steps 3000] [--skip-cli]
                                                    [--baseline-runs sample|all]
Medians over --repeats; CPU time is reported beside wall time because the machine is shared.
"""

from __future__ import annotations

import argparse
import os
import platform
import resource
import statistics
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable

import numpy as np

from alice.experiments.engine import run_specs, total_steps
from alice.experiments.table1 import COLUMNS, plan_table1
from alice.learning.learner import BatchLearner
from alice.learning.online import OnlineLearner
from alice.learning.params import Algorithm, LearningParams
from alice.sim.geometric import Scenario, Worlds, build_worlds, simulate

FAMILIES = (Algorithm.CLASSICAL, Algorithm.ACTOR_CRITIC, Algorithm.Q_LEARNING, Algorithm.SARSA)
FIVE_MIN_COLUMNS = ("5min", "speed", "random", "noise")
SEEDS = 20


def _timed(fn: Callable[[], object]) -> tuple[float, float]:
    wall, cpu = time.perf_counter(), time.process_time()
    fn()
    return time.perf_counter() - wall, time.process_time() - cpu


def _batch(family: Algorithm, steps: int, seeds: int) -> tuple[BatchLearner, Worlds]:
    """The Table I batch of ``family``: runs ordered variant, column, seed (seed fastest)."""
    variants = [family] if family is Algorithm.CLASSICAL else [family, Algorithm(family + 3)]
    algorithms, scenarios, seed_list = [], [], []
    for variant in variants:
        for column in FIVE_MIN_COLUMNS:
            base = COLUMNS[column]
            scenario = Scenario(base.trajectory, base.speed_px, base.noise, duration_s=steps * 0.02)
            for seed in range(seeds):
                algorithms.append(variant)
                scenarios.append(scenario)
                seed_list.append(seed)
    worlds = build_worlds(scenarios, seed_list)
    return BatchLearner(algorithms, LearningParams(), seed_list), worlds


def one_at_a_time(family: Algorithm, steps: int, baseline_runs: str) -> tuple[int, float]:
    """(runs, CPU steps/s) of runs of the batch of ``family``, each simulated alone (B = 1)
    on its own world and seed: seed 0 of each variant × column, or every run (``all``)."""
    batch, worlds = _batch(family, steps, SEEDS)
    picked = range(batch.batch) if baseline_runs == "all" else range(0, batch.batch, SEEDS)
    cpu_s = 0.0
    for i in picked:
        alone = BatchLearner([batch.algorithms[i]], LearningParams(), [i % SEEDS])
        world = Worlds(worlds.targets[i : i + 1], worlds.noise[i : i + 1], worlds.n_steps)
        cpu_s += _timed(lambda: simulate(alone, world))[1]  # noqa: B023
    return len(picked), len(picked) * steps / cpu_s


def per_controller(steps: int, repeats: int, baseline_runs: str) -> None:
    print(f"\n## 1. steps/s per controller ({steps} steps per run, median of {repeats})")
    print(
        "| controller | runs in lock-step | batched M steps/s (wall / cpu)"
        " | B=1 one at a time k steps/s (cpu) [runs] | ratio |"
    )
    print("|---|---:|---:|---:|---:|")
    for family in FAMILIES:
        batched, single = [], []
        n_runs = n_alone = 0
        for _ in range(repeats):
            learner, worlds = _batch(family, steps, SEEDS)
            n_runs = learner.batch
            wall, cpu = _timed(lambda: simulate(learner, worlds))  # noqa: B023
            batched.append((n_runs * steps / wall, n_runs * steps / cpu))
            n_alone, rate = one_at_a_time(family, steps, baseline_runs)
            single.append(rate)
        wall_rate = statistics.median(b[0] for b in batched)
        cpu_rate = statistics.median(b[1] for b in batched)
        one_rate = statistics.median(single)
        print(
            f"| {family.canonical} (+RF) | {n_runs} | {wall_rate / 1e6:.2f} / {cpu_rate / 1e6:.2f}"
            f" | {one_rate / 1e3:.1f} [{n_alone}] | {cpu_rate / one_rate:.0f}× |"
        )


def online_latency() -> None:
    print("\n## 2. OnlineLearner.step (B = 1, the service's 20 ms tick)")
    print("| algorithm | median µs | p99 µs |")
    print("|---|---:|---:|")
    rng = np.random.default_rng(0)
    offsets = rng.uniform(-20, 20, size=(5000, 2))
    for name in ("classical", "actor_critic", "q_learning", "rf_sarsa"):
        learner = OnlineLearner(name, seed=0)
        times = []
        for ex, ey in offsets:
            t = time.perf_counter()
            learner.step((float(ex), float(ey)))
            times.append(time.perf_counter() - t)
        us = np.array(times[100:]) * 1e6
        print(f"| {name} | {np.median(us):.0f} | {np.percentile(us, 99):.0f} |")


def whole_table(repeats: int) -> None:
    specs = plan_table1(list(range(20)))
    steps = total_steps(specs)
    print(f"\n## 3. whole Table I: {len(specs)} runs, {steps:,} steps (median of {repeats})")
    print("| what | jobs | wall s | CPU s (all processes) | M steps/s | M steps/s per CPU s |")
    print("|---|---:|---:|---:|---:|---:|")
    walls, cpus = [], []
    for _ in range(repeats):
        before = _cpu_with_children()
        walls.append(_timed(lambda: run_specs(specs, jobs=2))[0])
        cpus.append(_cpu_with_children() - before)
    wall, cpu = statistics.median(walls), statistics.median(cpus)
    print(
        f"| engine (run_specs) | 2 | {wall:.1f} | {cpu:.1f} | {steps / wall / 1e6:.2f}"
        f" | {steps / cpu / 1e6:.2f} |"
    )


def _cpu_with_children() -> float:
    me = resource.getrusage(resource.RUSAGE_SELF)
    kids = resource.getrusage(resource.RUSAGE_CHILDREN)
    return me.ru_utime + me.ru_stime + kids.ru_utime + kids.ru_stime


def whole_command() -> None:
    with tempfile.TemporaryDirectory() as out:
        cmd = [sys.executable, "-m", "alice", "experiment", "table1"]
        cmd += ["--seeds", "20", "--jobs", "2", "--out", out, "--quiet"]
        before = _cpu_with_children()
        t = time.perf_counter()
        subprocess.run(cmd, check=True, capture_output=True)
        wall = time.perf_counter() - t
        cpu = _cpu_with_children() - before
    peak_mb = resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss / 1024
    print(
        "| `alice experiment table1 --seeds 20 --jobs 2` (runs, claims, files, plots)"
        f" | 2 | {wall:.1f} | {cpu:.1f} | — | — |"
    )
    print(f"\npeak resident memory of one process of that command: {peak_mb:.0f} MB")


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--steps", type=int, default=3000)
    parser.add_argument("--skip-cli", action="store_true")
    parser.add_argument(
        "--baseline-runs",
        choices=["sample", "all"],
        default="sample",
        help="B = 1 baseline: seed 0 of each variant × column (8 runs), or every run",
    )
    args = parser.parse_args()
    load = os.getloadavg()
    print(f"# bench_engine — {platform.processor() or platform.machine()}, {os.cpu_count()} CPUs,"
          f" Python {platform.python_version()}, numpy {np.__version__}")  # fmt: skip
    print(f"load average at start: {load[0]:.2f} {load[1]:.2f} {load[2]:.2f}")
    per_controller(args.steps, args.repeats, args.baseline_runs)
    online_latency()
    whole_table(args.repeats)
    if not args.skip_cli:
        whole_command()
    print(f"\nload average at end: {' '.join(f'{v:.2f}' for v in os.getloadavg())}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
