"""``python -m alice.experiments.rig``: merge several rig results.json into one, or plot a
sweep."""

from __future__ import annotations

import argparse
import json
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from alice.experiments.rig.plot import plot_sweep
from alice.experiments.rig.report import load_results, write_rig
from alice.experiments.rig.score import RigResult
from alice.learning.params import Algorithm


def merge(out: Path, inputs: Sequence[Path]) -> Path:
    """One results.json and report.md from several rig runs (e.g. seeds run separately):
    the runs in (column, seed, algorithm) order, the configs' seeds joined."""
    results = [r for p in inputs for r in load_results(p)]
    documents: list[dict[str, Any]] = [json.loads(p.read_text(encoding="utf-8")) for p in inputs]
    config = {**documents[0]["config"], "merged_from": [str(p) for p in inputs]}
    config["seeds"] = sorted({s for d in documents for s in d["config"]["seeds"]})
    command = " ; ".join(d["command"] for d in documents)
    wall_s = sum(d["wall_s"] for d in documents)
    results.sort(key=_run_order)
    provenance = [p for d in documents for p in d.get("provenance", [])]
    return write_rig(out, results, config, command, wall_s, provenance=provenance)


def _run_order(result: RigResult) -> tuple[str, int, int]:
    algorithms = list(Algorithm)
    return result.spec.label, result.spec.seed, algorithms.index(result.spec.algorithm)


def main(argv: Sequence[str] | None = None) -> int:
    """``python -m alice.experiments.rig merge OUT IN.json...`` (one results.json and report
    from several rig runs, e.g. seeds run separately) or ``plot OUT.png IN.json`` (the
    sweep's plot)."""
    parser = argparse.ArgumentParser(
        prog="python -m alice.experiments.rig", description=main.__doc__
    )
    parser.add_argument("action", choices=["merge", "plot"])
    parser.add_argument("out", type=Path)
    parser.add_argument("inputs", type=Path, nargs="+")
    args = parser.parse_args(argv)
    if args.action == "plot":
        print(plot_sweep([r for p in args.inputs for r in load_results(p)], args.out))
    else:
        print(merge(args.out, args.inputs))
    return 0
