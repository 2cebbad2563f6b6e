"""A rig experiment's results.json and report.md: Table I cells and claims over the runs
(all, and the clean ones alone), each run's timing health; and results.json read back."""

from __future__ import annotations

import json
import math
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from alice.experiments.claims import CLAIMS, Claim, ClaimResult, check_claim
from alice.experiments.engine import RunRecord
from alice.experiments.provenance import from_dict
from alice.experiments.report import (
    cell_rows,
    cells_of,
    claim_rows,
    claims_markdown,
    table_markdown,
)
from alice.experiments.rig.contrast import (
    contrast_rows,
    contrasts_markdown,
    mixture_rows,
    mixtures,
    mixtures_markdown,
    paired_contrasts,
)
from alice.experiments.rig.plan import Knobs, RigSpec
from alice.experiments.rig.score import FloatArray, RigResult, RigTiming
from alice.experiments.table1 import COLUMNS
from alice.learning.params import Algorithm, parse_algorithm
from alice.sim.truth import TRUTH_PERIOD_S


def _complete_seeds(records: Sequence[RunRecord]) -> list[RunRecord]:
    """Only seeds every algorithm of the record's column has (the claims pair by seed)."""
    algorithms: dict[str, set[str]] = {}
    seeds: dict[tuple[str, int], set[str]] = {}
    for r in records:
        algorithms.setdefault(r.column, set()).add(r.algorithm)
        seeds.setdefault((r.column, r.seed), set()).add(r.algorithm)
    return [r for r in records if seeds[(r.column, r.seed)] == algorithms[r.column]]


def check_claims_run(cells: Mapping[tuple[Algorithm, str], FloatArray]) -> list[ClaimResult]:
    """Table I's claims (``alice.experiments.claims``, the same tests) restricted to the cells
    that were run: a claim keeps the comparisons whose two cells exist (e.g. "classical is
    worst under noise" becomes "actor-critic and Q-learning each beat classical" when only
    those three ran); a claim with none left is skipped. The text says when it was cut."""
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


def _fmt_ms(value: float | None) -> str:
    return "—" if value is None else f"{value:.1f}"


def timing_markdown(results: Sequence[RigResult]) -> str:
    """One line per run: its error, the telemetry cross-check and the timing health."""
    lines = [
        "| algorithm | column | seed | rms px (truth) | rms px (telemetry) | steps/s "
        "| frame→servo p50 / p99 ms | frame / PIC phase ms | missed windows / cycles "
        "| truth late | lost | flags |",
        "|---|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|---|",
    ]
    for r in results:
        t = r.timing
        lines.append(
            f"| {r.record.algorithm} | {r.record.column} | {r.record.seed} "
            f"| {_fmt_px(r.record.rms_px)} | {_fmt_px(r.telemetry_rms_px)} "
            f"| {t.steps_per_s:.1f} | {_fmt_px(t.frame_to_servo_ms_p50)} / "
            f"{_fmt_px(t.frame_to_servo_ms_p99)} "
            f"| {_fmt_ms(t.frame_phase_ms)} / {_fmt_ms(t.pic_phase_ms)} "
            f"| {t.missed_windows} / {t.servo_cycles} "
            f"| {t.truth_late} | {t.lost_fraction:.1%} | {'; '.join(r.flags) or 'clean'} |"
        )
    return "\n".join(lines)


def _one_per_spec(results: Sequence[RigResult], *, newest: bool) -> list[RigResult]:
    """The first (or newest) result of each (algorithm, column label, seed), in order."""
    kept: dict[tuple[str, str, int], RigResult] = {}
    for r in results:
        key = (r.record.algorithm, r.record.column, r.record.seed)
        if newest or key not in kept:
            kept[key] = r
    return list(kept.values())


def _claims_of(rows: Sequence[RunRecord]) -> list[ClaimResult]:
    complete = _complete_seeds(rows)
    return check_claims_run(cells_of(complete)) if complete else []


def write_rig(
    out_dir: Path,
    results: Sequence[RigResult],
    config: Mapping[str, Any],
    command: str,
    wall_s: float,
    *,
    provenance: Sequence[Mapping[str, Any]] = (),
) -> Path:
    """results.json (Table I format: runs, cells, claims; plus each run's timing and flags,
    and the cells of the clean runs alone) and report.md. ``provenance``: one block per
    invocation that made the runs (``alice.experiments.provenance``; several after a merge)."""
    out_dir.mkdir(parents=True, exist_ok=True)
    # One run per (algorithm, column, seed) in each view: the clean view takes the newest
    # clean attempt, the sensitivity view each spec's first attempt, flagged or not (what
    # the campaign would have had without reruns).
    firsts = _one_per_spec(results, newest=False)
    cleans = _one_per_spec([r for r in results if not r.flagged], newest=True)
    records = [r.record for r in firsts]
    clean = [r.record for r in cleans]
    claims_all = _claims_of([r.record for r in firsts if not r.spec.variant])
    claims_clean = _claims_of([r.record for r in cleans if not r.spec.variant])
    n_flagged = sum(r.flagged for r in results)
    summaries = [r.summary() for r in results]
    clean_summaries = [r.summary() for r in cleans]
    found, modes = paired_contrasts(clean_summaries), mixtures(clean_summaries)
    document = {
        "config": dict(config),
        "command": command,
        "wall_s": wall_s,
        "runs": summaries,
        "cells": cell_rows(records) if records else [],
        "cells_clean": cell_rows(clean) if clean else [],
        "claims": claim_rows(claims_all),
        "claims_clean": claim_rows(claims_clean),
        "flagged_runs": n_flagged,
        "contrasts_clean": contrast_rows(found),
        "mixtures_clean": mixture_rows(modes),
        "provenance": [dict(p) for p in provenance],
    }
    (out_dir / "results.json").write_text(json.dumps(document, indent=1) + "\n", encoding="utf-8")
    parts = _report_head(command, wall_s, len(results), n_flagged)
    parts += [from_dict(dict(p)).header + "  " for p in provenance] + ([""] if provenance else [])
    dirty = " — DIRTY TREE" if any(p.get("dirty") is not False for p in provenance) else ""
    mark = dirty if provenance else " — provenance unknown"
    parts += [f"## Clean runs (the results: mean ± sd over seeds){mark}", ""]
    parts += [table_markdown(clean) if clean else "(no run was clean)", ""]
    if found:
        parts += ["## Paired contrasts (clean runs, paired by seed)", ""]
        parts += [contrasts_markdown(found), ""]
    if modes:
        parts += ["## Q-learning and sarsa as mixtures (clean runs)", ""]
        parts += [mixtures_markdown(modes), ""]
    if claims_clean:
        parts += ["## Claims check (clean runs only)", "", claims_markdown(claims_clean), ""]
    parts += [
        f"## Sensitivity: every run, flagged ones included ({n_flagged} flagged){mark}",
        "",
        table_markdown(records) if records else "(none)",
        "",
    ]
    if claims_all:
        parts += ["### Claims check, every run", "", claims_markdown(claims_all), ""]
    parts += ["## Every run's timing health", "", timing_markdown(results), ""]
    path = out_dir / "report.md"
    path.write_text("\n".join(parts) + "\n", encoding="utf-8")
    return path


def _report_head(command: str, wall_s: float, n_runs: int, n_flagged: int) -> list[str]:
    return [
        "# Table I on the rig replica (alice experiment rig)",
        "",
        f"Command: `{command}`  ",
        f"Wall time: {wall_s / 60:.1f} min for {n_runs} runs "
        f"({n_flagged} flagged: their daemon missed servo windows or the truth sampler fell "
        "behind).  ",
        "Metric: mean of 1 s window RMS of q = (ex² + ey²)/2 on the TRUE offset sampled every "
        f"{TRUTH_PERIOD_S * 1e3:g} ms by the sim devices (alice/sim/truth.py), px. Telemetry "
        "column: the same metric on the daemon's own perceived offsets (its Zenoh state stream).",
        "",
    ]


def load_results(path: Path) -> list[RigResult]:
    """The runs of a rig results.json back as results (the window series is not kept there:
    the records carry an empty one)."""
    document = json.loads(path.read_text(encoding="utf-8"))
    return [_result_of(run) for run in document["runs"]]


def _result_of(run: Mapping[str, Any]) -> RigResult:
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
    return RigResult(spec, record, run["telemetry_rms_px"], timing, list(run["flags"]))
