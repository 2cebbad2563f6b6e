"""The rig's fixed questions, asked of the clean runs only (issue 22):

* the **primary contrast**: actor-critic − classical per column, paired by seed, with a
  bootstrap 95 % CI of the mean difference and a two-sided Wilcoxon signed-rank p
  (``alice.experiments.paired``, the same test as Table I's); and ``predictive`` −
  classical the same way;
* the **mixtures** of Q-learning and sarsa: their runs are bimodal (the first-tried action
  stays greedy in some cells), so a mean ± sd describes neither mode. Each algorithm's runs
  in a column are split into two modes at the gap that minimises the within-mode sum of
  squares (1-D two-means, exact); reported: each mode's count and mean, and the share of
  runs *near classical* — within ``NEAR_PX`` of classical's clean mean in that column.

Pure functions of run summaries (the dicts of ``results.json``'s ``runs``)."""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import asdict, dataclass
from typing import Any

import numpy as np

from alice.experiments.paired import Contrast, contrasts

PRIMARY = ("classical", "actor_critic")  # (base, other): fixed before the runs
ALSO = (("classical", "predictive"),)
MIXTURE_ALGORITHMS = ("q_learning", "sarsa")
NEAR_PX = 1.0


def _clean(runs: Sequence[Mapping[str, Any]]) -> list[dict[str, Any]]:
    return [dict(r) for r in runs if not r.get("flagged") and math.isfinite(r["rms_px"])]


def paired_contrasts(
    runs: Sequence[Mapping[str, Any]], pairs: Sequence[tuple[str, str]] = (PRIMARY, *ALSO)
) -> list[tuple[str, str, Contrast]]:
    """(base, other, contrast) for each pair and column that has both, clean runs only."""
    clean = _clean(runs)
    return [(base, other, c) for base, other in pairs for c in contrasts(clean, base, other)]


@dataclass(frozen=True)
class Mixture:
    """An algorithm's clean runs in one column as two modes."""

    algorithm: str
    column: str
    n: int
    low_n: int
    low_mean: float
    high_n: int
    high_mean: float
    near_classical: float | None  # share of runs within NEAR_PX of classical's mean
    classical_mean: float | None


def two_modes(values: Sequence[float]) -> tuple[list[float], list[float]]:
    """``values`` split into (low, high) at the gap minimising the within-mode sum of
    squares; one mode (high empty) when there are fewer than two distinct values."""
    xs = sorted(values)
    best: tuple[float, int] | None = None
    for k in range(1, len(xs)):
        if xs[k] == xs[k - 1]:
            continue
        low, high = np.array(xs[:k]), np.array(xs[k:])
        sse = float(((low - low.mean()) ** 2).sum() + ((high - high.mean()) ** 2).sum())
        if best is None or sse < best[0]:
            best = (sse, k)
    if best is None:
        return xs, []
    return xs[: best[1]], xs[best[1] :]


def mixtures(
    runs: Sequence[Mapping[str, Any]], algorithms: Sequence[str] = MIXTURE_ALGORITHMS
) -> list[Mixture]:
    """Each of ``algorithms``' clean runs per column as a two-mode mixture."""
    clean = _clean(runs)
    by: dict[tuple[str, str], list[float]] = {}
    for r in clean:
        by.setdefault((r["algorithm"], r["column"]), []).append(float(r["rms_px"]))
    out = []
    for (algorithm, column), values in by.items():
        if algorithm not in algorithms:
            continue
        low, high = two_modes(values)
        classical = by.get(("classical", column))
        ref = float(np.mean(classical)) if classical else None
        near = None if ref is None else sum(abs(v - ref) <= NEAR_PX for v in values) / len(values)
        out.append(
            Mixture(
                algorithm,
                column,
                len(values),
                len(low),
                float(np.mean(low)),
                len(high),
                float(np.mean(high)) if high else math.nan,
                near,
                ref,
            )
        )
    return out


def contrast_rows(found: Sequence[tuple[str, str, Contrast]]) -> list[dict[str, Any]]:
    return [{"base": b, "other": o, **asdict(c)} for b, o, c in found]


def mixture_rows(found: Sequence[Mixture]) -> list[dict[str, Any]]:
    return [asdict(m) for m in found]


def contrasts_markdown(found: Sequence[tuple[str, str, Contrast]]) -> str:
    lines = [
        "| other − base | column | n seeds | base mean (median) | other mean (median) "
        "| difference, mean (95 % CI) | Wilcoxon p |",
        "|---|---|---:|---:|---:|---:|---:|",
    ]
    for base, other, c in found:
        lo, hi = c.ci95
        p = "—" if math.isnan(c.wilcoxon_p) else f"{c.wilcoxon_p:.2g}"
        lines.append(
            f"| {other} − {base} | {c.column} | {c.n} | {c.base_mean:.2f} ({c.base_median:.2f})"
            f" | {c.other_mean:.2f} ({c.other_median:.2f}) | {c.diff_mean:+.2f} "
            f"({lo:+.2f}, {hi:+.2f}) | {p} |"
        )
    return "\n".join(lines)


def mixtures_markdown(found: Sequence[Mixture]) -> str:
    lines = [
        f"| algorithm | column | n | low mode: n, mean | high mode: n, mean "
        f"| near classical (±{NEAR_PX:g} px of its mean) |",
        "|---|---|---:|---:|---:|---:|",
    ]
    for m in found:
        high = f"{m.high_n}, {m.high_mean:.2f}" if m.high_n else "—"
        near = (
            "—"
            if m.near_classical is None
            else f"{m.near_classical:.0%} (classical {m.classical_mean:.2f})"
        )
        lines.append(
            f"| {m.algorithm} | {m.column} | {m.n} | {m.low_n}, {m.low_mean:.2f} | {high} "
            f"| {near} |"
        )
    return "\n".join(lines)
