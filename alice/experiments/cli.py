"""``alice experiment table1 | sweep``: the paper's Table I and the sensitivity runs.

``table1`` runs 7 algorithms × 5 columns × N seeds, prints the table beside the paper's
numbers and the claims check, and writes results.json / results.csv / report.md / PNG plots
into ``--out``. ``sweep NAME`` runs one sensitivity study (see ``alice.experiments.sweeps``).
Parameters come from the defaults, an optional TOML file (``--config``, table
``[learning]``) and ``--set field=value`` overrides, all validated.
"""

from __future__ import annotations

import argparse
import dataclasses
import importlib
import json
import os
import shlex
import sys
import time
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

from rich.console import Console
from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn
from rich.table import Table

from alice.config import read_toml
from alice.errors import ConfigError
from alice.experiments import sweeps
from alice.experiments.claims import check_claims
from alice.experiments.engine import RunRecord, run_specs, total_steps
from alice.experiments.plots import error_over_time, table_bars
from alice.experiments.provenance import Provenance, Recorder
from alice.experiments.report import (
    algorithms_in,
    cells_of,
    columns_in,
    mean_sd,
    write_report,
    write_results,
)
from alice.experiments.table1 import (
    COLUMN_NAMES,
    COLUMNS,
    PAPER_NOTES,
    PAPER_RMS_PX,
    RunSpec,
    plan_table1,
)
from alice.learning.params import ALGORITHM_NAMES, LearningParams, load_params, parse_algorithm
from alice.sim.rig_timing import RigTiming

PERCEPTIONS = ("geometric", "image")
IMAGE_MODULE = "alice.experiments.image_perception"


def _positive_int(text: str) -> int:
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a whole number >= 1, got {text!r}") from None
    if value < 1:
        raise argparse.ArgumentTypeError(f"expected a whole number >= 1, got {value}")
    return value


def _common(parser: argparse.ArgumentParser, default_seeds: int, default_out: str) -> None:
    parser.add_argument("--seeds", type=_positive_int, default=default_seeds, help="seeds per cell")
    parser.add_argument("--first-seed", type=int, default=0, help="seeds run first..first+N-1")
    parser.add_argument(
        "--jobs",
        type=_positive_int,
        default=min(2, os.cpu_count() or 1),
        help="worker processes (default: up to 2); results do not depend on it",
    )
    parser.add_argument("--out", type=Path, default=Path(default_out), help="output directory")
    parser.add_argument("--config", type=Path, help="TOML file with a [learning] table")
    parser.add_argument(
        "--set",
        dest="overrides",
        action="append",
        default=[],
        metavar="FIELD=VALUE",
        help="override one learning parameter, e.g. --set alpha=0.2 (repeatable)",
    )
    parser.add_argument("--quiet", action="store_true", help="no progress bar")


def build_parser(prog: str) -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog=prog, description=__doc__.splitlines()[0])
    sub = parser.add_subparsers(
        dest="experiment", required=True, metavar="{table1,rig,bound,sweep}"
    )
    t1 = sub.add_parser("table1", help="reproduce Table I (7 algorithms × 5 columns)")
    _common(t1, 5, "out/table1")
    t1.add_argument("--perception", choices=PERCEPTIONS, default="geometric")
    t1.add_argument(
        "--timing",
        choices=("ideal", "rig"),
        default="ideal",
        help="rig: the latency-matched model (30 fps, capture → command, PIC refresh, slew)",
    )
    t1.add_argument("--duration", type=float, help="seconds per run instead of the column's")
    t1.add_argument(
        "--pic-phase-ms", type=float, default=10.0, help="--timing rig: PIC refresh phase"
    )
    t1.add_argument("--algorithms", help=f"comma-separated subset of: {', '.join(ALGORITHM_NAMES)}")
    t1.add_argument("--columns", help=f"comma-separated subset of: {', '.join(COLUMN_NAMES)}")
    rig = sub.add_parser(
        "rig", help="Table I cells through the real `alice run --sim` daemon, in real time"
    )
    rig.add_argument("--seeds", type=_positive_int, default=1, help="seeds per cell")
    rig.add_argument("--first-seed", type=int, default=0, help="seeds run first..first+N-1")
    rig.add_argument(
        "--jobs",
        type=_positive_int,
        default=1,
        help="daemons side by side (each checked for missed servo windows)",
    )
    rig.add_argument("--algorithms", default="classical,actor_critic,q_learning")
    rig.add_argument("--columns", default="1min,5min,noise")
    rig.add_argument("--duration", type=float, help="seconds per run instead of the column's")
    rig.add_argument("--fps", type=float, default=30.0, help="base camera frame rate")
    rig.add_argument("--delay-frames", type=int, default=0, help="base camera latency, frames")
    rig.add_argument("--servo-speed", type=float, default=6000.0, help="base servo µs/s")
    rig.add_argument(
        "--knob",
        action="append",
        default=[],
        metavar="NAME=V1,V2",
        help="sweep one knob (fps, delay_frames, servo_speed) around the base, one at a time"
        " (repeatable)",
    )
    rig.add_argument("--out", type=Path, default=Path("out/rig"), help="output directory")
    rig.add_argument(
        "--save-runs", type=Path, help="also keep each run's truth.csv and telemetry here"
    )
    rig.add_argument(
        "--rerun-flagged",
        type=int,
        default=0,
        metavar="N",
        help="run a flagged run again, up to N times, until one is clean (all are reported)",
    )
    bd = sub.add_parser(
        "bound", help="the fixed-policy bound: the best nine-cell policy per column"
    )
    _common(bd, 20, "out/bound")
    bd.add_argument("--columns", help=f"comma-separated subset of: {', '.join(COLUMN_NAMES)}")
    bd.add_argument(
        "--search-seconds", type=float, default=60.0, help="horizon of the search's runs"
    )
    bd.add_argument(
        "--search-seeds", type=_positive_int, default=3, help="seeds the search averages"
    )
    sw = sub.add_parser("sweep", help="a sensitivity study or the long runs")
    sw.add_argument("name", choices=[*sweeps.SWEEPS, "all"], help="which study")
    _common(sw, 5, "out/sweeps")
    return parser


# ---------------------------------------------------------------------- parameters


def _parse_value(text: str) -> Any:
    lowered = text.strip().lower()
    if lowered in {"true", "false"}:
        return lowered == "true"
    for kind in (int, float):
        try:
            return kind(text)
        except ValueError:
            continue
    return text


def learning_params(config: Path | None, overrides: Sequence[str]) -> LearningParams:
    """Defaults ← ``[learning]`` of the TOML file ← ``--set`` overrides, validated."""
    data: dict[str, Any] = {}
    source = "--set"
    if config is not None:
        document = read_toml(config)
        table = document.get("learning", {})
        if not isinstance(table, dict):
            raise ConfigError(f"{config}: [learning] must be a table, got {type(table).__name__}")
        data.update(table)
        source = f"{config} [learning] / --set"
    for item in overrides:
        field, sep, value = item.partition("=")
        if not sep or not field.strip():
            raise ConfigError(f"--set expects FIELD=VALUE (e.g. alpha=0.2), got {item!r}")
        data[field.strip()] = _parse_value(value)
    return load_params(data, source)


def _subset(text: str | None, allowed: Sequence[str], what: str) -> list[str]:
    if not text:
        return list(allowed)
    chosen = [t.strip() for t in text.split(",") if t.strip()]
    for name in chosen:
        if name not in allowed:
            raise ConfigError(
                f"--{what}: unknown {what[:-1]} {name!r}; allowed: {', '.join(allowed)}"
            )
    return chosen


# ---------------------------------------------------------------------- running


def run_with_progress(
    specs: Sequence[RunSpec],
    jobs: int,
    quiet: bool,
    runner: Callable[..., list[RunRecord]] = run_specs,
    label: str = "runs",
) -> tuple[list[RunRecord], float]:
    """Run specs under a rich progress bar (controller steps); returns records and wall s."""
    start = time.perf_counter()
    if quiet:
        return runner(specs, jobs=jobs), time.perf_counter() - start
    columns = (
        TextColumn("[bold]{task.description}"),
        BarColumn(),
        MofNCompleteColumn(),
        TextColumn("steps"),
        TimeElapsedColumn(),
    )
    # No refresh thread (auto_refresh off): the engine forks worker processes, and a fork
    # should not copy a thread that may hold the console's lock. Each report redraws.
    with Progress(*columns, console=Console(stderr=True), auto_refresh=False) as bar:
        task = bar.add_task(f"{label} ({len(specs)} runs)", total=total_steps(specs))

        def advance(steps: int) -> None:
            bar.advance(task, steps)
            bar.refresh()

        records = runner(specs, jobs=jobs, progress=advance)
        bar.update(task, completed=total_steps(specs))
    return records, time.perf_counter() - start


def _image_runner() -> Callable[..., list[RunRecord]]:
    module = importlib.import_module(IMAGE_MODULE)
    runner: Callable[..., list[RunRecord]] = module.run_specs
    return runner


def print_table(records: Sequence[RunRecord], console: Console, title: str) -> None:
    """Each cell: the simulation's mean ± sd, and under it the paper's number when it states
    one (· when it gives only a ranking, see report.md)."""
    table = Table(title=title, caption="sim: mean ± sd px; dim: the paper's text")
    table.add_column("algorithm", style="bold", no_wrap=True)
    for column in columns_in(records):
        table.add_column(column, justify="right", no_wrap=True)
    cells = cells_of(records)
    for algorithm in algorithms_in(records):
        row = [algorithm.canonical]
        for column in columns_in(records):
            values = cells.get((algorithm, column))
            sim = mean_sd(values).replace(" ", "") if values is not None else "—"
            paper = PAPER_RMS_PX.get((algorithm, column))
            note = (
                f"{paper:.2f}"
                if paper is not None
                else ("·" if (algorithm, column) in PAPER_NOTES else "")
            )
            row.append(f"{sim}\n[dim]{note}[/]" if note else sim)
        table.add_row(*row)
    console.print(table)


def _config(args: argparse.Namespace, params: LearningParams, seeds: list[int]) -> dict[str, Any]:
    rig = getattr(args, "timing", "ideal") == "rig"
    return {
        "experiment": args.experiment,
        "seeds": seeds,
        "perception": getattr(args, "perception", "geometric"),
        "model_timing": (
            dataclasses.asdict(RigTiming(pic_phase_ms=args.pic_phase_ms)) if rig else "ideal"
        ),
        "duration_s": getattr(args, "duration", None),
        "params": params.model_dump(),
        "columns": {
            name: {
                "trajectory": s.trajectory,
                "speed_px": list(s.speed_px),
                "noise": s.noise,
                "duration_s": s.duration_s,
                "n_steps": s.n_steps,
            }
            for name, s in COLUMNS.items()
        },
        "timing": {"tick_s": 0.010, "target_period_s": 0.050, "control_period_s": 0.020},
    }


def run_table1(args: argparse.Namespace) -> int:
    params = learning_params(args.config, args.overrides)
    algorithms = [
        parse_algorithm(a) for a in _subset(args.algorithms, ALGORITHM_NAMES, "algorithms")
    ]
    columns = _subset(args.columns, COLUMN_NAMES, "columns")
    runner = _image_runner() if args.perception == "image" else run_specs
    seeds = list(range(args.first_seed, args.first_seed + args.seeds))
    timing = None
    if args.timing == "rig":
        if args.perception == "image":
            raise ConfigError("--timing rig is a geometric model; use --perception geometric")
        try:
            timing = RigTiming(pic_phase_ms=args.pic_phase_ms)
        except ValueError as exc:
            raise ConfigError(f"--pic-phase-ms: {exc}") from None
    if args.duration is not None and args.duration <= 0:
        raise ConfigError(f"--duration must be positive, got {args.duration}")
    specs = plan_table1(seeds, params, algorithms, columns, timing=timing, duration_s=args.duration)
    console = Console()
    with Recorder() as recorder:
        records, wall_s = run_with_progress(specs, args.jobs, args.quiet, runner, "table1")
    provenance = recorder.result()
    claims = check_claims(cells_of(records))
    out: Path = args.out
    write_results(out, _config(args, params, seeds), records, claims, provenance)
    table_bars(records, out / "table1.png")
    error_over_time(records, out)
    command = "alice experiment " + " ".join(shlex.quote(a) for a in sys.argv[2:])
    write_report(
        out,
        title="Table I reproduction",
        command=command,
        records=records,
        claims=claims,
        provenance=provenance,
    )
    title = f"Table I — {len(seeds)} seeds, RMS px (mean ± sd)"
    print_table(records, console, title + dirty_mark(provenance))
    console.print(provenance.header, markup=False)
    _print_claims(console, claims)
    steps = total_steps(specs)
    console.print(
        f"{len(specs)} runs, {steps:,} controller steps in {wall_s:.1f} s"
        f" ({steps / wall_s / 1e6:.2f} M steps/s, --jobs {args.jobs}); wrote {out}/"
    )
    return 0


def dirty_mark(provenance: Provenance) -> str:
    """What a table's title says about the tree it was made on."""
    return " — DIRTY TREE" if provenance.dirty else ""


def _print_claims(console: Console, claims: Sequence[Any]) -> None:
    table = Table(title="Claims of the paper, checked in simulation")
    for name in ("claim", "verdict", "gap px", "p"):
        table.add_column(name, justify="right" if name in {"gap px", "p"} else "left")
    colours = {"holds": "green", "does not hold": "red", "inconclusive": "yellow"}
    for c in claims:
        colour = colours[c.verdict]
        table.add_row(
            c.claim.text,
            f"[{colour}]{c.verdict}[/]",
            f"{c.weakest.diff_px:+.2f}",
            f"{c.weakest.p_value:.2g}",
        )
    console.print(table)


def run_rig(args: argparse.Namespace) -> int:
    from alice.experiments.rig.plan import Knobs, RigError, one_at_a_time, plan
    from alice.experiments.rig.report import write_rig
    from alice.experiments.rig.run import run_all
    from alice.experiments.rig.score import WINDOW_S, RigResult
    from alice.sim.truth import TRUTH_PERIOD_S

    algorithms = [
        parse_algorithm(a) for a in _subset(args.algorithms, ALGORITHM_NAMES, "algorithms")
    ]
    columns = _subset(args.columns, COLUMN_NAMES, "columns")
    seeds = list(range(args.first_seed, args.first_seed + args.seeds))
    base = Knobs(args.fps, args.delay_frames, args.servo_speed)
    variations: dict[str, list[float]] = {}
    for item in args.knob:
        name, sep, values = item.partition("=")
        try:
            variations[name.strip()] = [float(v) for v in values.split(",") if v.strip()]
        except ValueError:
            raise ConfigError(f"--knob expects NAME=V1,V2 (numbers), got {item!r}") from None
        if not sep or not variations[name.strip()]:
            raise ConfigError(f"--knob expects NAME=V1,V2, got {item!r}")
    try:
        knobs = one_at_a_time(base, variations)
    except RigError as exc:
        raise ConfigError(str(exc)) from None
    specs = plan(algorithms, columns, seeds, knobs=knobs, duration_s=args.duration, base=base)
    command = "alice experiment " + " ".join(shlex.quote(a) for a in sys.argv[2:])
    config = {
        "experiment": "rig",
        "seeds": seeds,
        "base_knobs": {
            "fps": base.fps,
            "delay_frames": base.delay_frames,
            "servo_speed": base.servo_speed,
        },
        "knobs": [k.label(base) or "base" for k in knobs],
        "duration_s": args.duration,
        "jobs": args.jobs,
        "timing": {"truth_period_s": TRUTH_PERIOD_S, "window_s": WINDOW_S},
    }
    console = Console()
    start_s = time.perf_counter()
    done: list[RigResult] = []
    recorder = Recorder(command=["alice", "experiment", *sys.argv[2:]])

    def _prov() -> dict[str, Any]:
        return recorder.result().as_dict()

    def on_result(result: RigResult) -> None:
        done.append(result)
        order = {id(s): i for i, s in enumerate(specs)}
        done.sort(key=lambda r: order.get(id(r.spec), 0))  # stable: reruns after their first
        write_rig(
            args.out, done, config, command, time.perf_counter() - start_s, provenance=[_prov()]
        )
        flag = f" [red]FLAGGED: {'; '.join(result.flags)}[/]" if result.flagged else ""
        console.print(
            f"[{len(done)}/{len(specs)}] {result.record.algorithm} {result.record.column} "
            f"seed {result.record.seed}: {result.record.rms_px:.2f} px (telemetry "
            f"{result.telemetry_rms_px:.2f}), {result.timing.steps_per_s:.1f} steps/s, "
            f"{result.timing.missed_windows} missed windows{flag}"
        )

    total_s = sum(s.run_s for s in specs)
    console.print(
        f"rig: {len(specs)} runs, {total_s / 60:.1f} min of real time at --jobs {args.jobs}"
    )
    with recorder:
        results = run_all(
            specs,
            jobs=args.jobs,
            on_result=on_result,
            save_dir=args.save_runs,
            rerun_flagged=args.rerun_flagged,
        )
    wall_s = time.perf_counter() - start_s
    if results:
        path = write_rig(args.out, results, config, command, wall_s, provenance=[_prov()])
        title = "rig, clean runs — RMS px (mean ± sd)" + dirty_mark(recorder.result())
        print_table([r.record for r in results if not r.flagged], console, title)
        console.print(
            f"{len(results)} runs of {len(specs)} specs in {wall_s / 60:.1f} min; wrote {path}"
        )
    ran = {id(r.spec) for r in results}
    clean = {id(r.spec) for r in results if not r.flagged}
    # Success: every spec ran, and clean too when reruns were asked for.
    return (
        0 if len(ran) == len(specs) and (args.rerun_flagged == 0 or len(clean) == len(specs)) else 1
    )


def run_bound(args: argparse.Namespace) -> int:
    """``alice experiment bound``: search, score, write results.json and report.md."""
    from alice.experiments import policy_bound

    if args.search_seconds <= 0:
        raise ConfigError(f"--search-seconds must be positive, got {args.search_seconds}")
    params = learning_params(args.config, args.overrides)
    columns = _subset(args.columns, COLUMN_NAMES, "columns")
    seeds = list(range(args.first_seed, args.first_seed + args.seeds))
    search_seeds = list(range(args.first_seed, args.first_seed + args.search_seeds))
    console = Console()
    with Recorder() as recorder:
        bounds = [
            policy_bound.bound_column(
                c,
                COLUMNS[c],
                seeds=seeds,
                search_seeds=search_seeds,
                search_s=args.search_seconds,
                params=params,
            )
            for c in columns
        ]
    provenance = recorder.result()
    out: Path = args.out
    out.mkdir(parents=True, exist_ok=True)
    document = {
        "provenance": provenance.as_dict(),
        "config": {
            "experiment": "bound",
            "seeds": seeds,
            "search_seeds": search_seeds,
            "search_seconds": args.search_seconds,
            "params": params.model_dump(),
        },
        "columns": [b.row() for b in bounds],
    }
    (out / "results.json").write_text(json.dumps(document, indent=1) + "\n", encoding="utf-8")
    command = "alice experiment " + " ".join(shlex.quote(a) for a in sys.argv[2:])
    text = policy_bound.bound_markdown(bounds, provenance.header, command)
    (out / "report.md").write_text(text, encoding="utf-8")
    console.print(text, markup=False)
    return 0


def run(args: argparse.Namespace) -> int:
    if args.experiment == "table1":
        return run_table1(args)
    if args.experiment == "bound":
        return run_bound(args)
    if args.experiment == "rig":
        return run_rig(args)
    params = learning_params(args.config, args.overrides)
    seeds = list(range(args.first_seed, args.first_seed + args.seeds))
    names = list(sweeps.SWEEPS) if args.name == "all" else [args.name]
    console = Console()
    for name in names:
        study = sweeps.SWEEPS[name]
        specs = study.plan(seeds, params)
        with Recorder() as recorder:
            records, wall_s = run_with_progress(specs, args.jobs, args.quiet, label=name)
        provenance = recorder.result()
        path = sweeps.write_sweep(args.out / name, study, records, wall_s, provenance)
        print_table(records, console, f"{study.title} — {len(seeds)} seeds{dirty_mark(provenance)}")
        console.print(provenance.header, markup=False)
        console.print(f"{name}: {len(specs)} runs in {wall_s:.1f} s; wrote {path}")
    return 0
