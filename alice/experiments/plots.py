"""Experiment plots (matplotlib, Agg backend: no display needed).

``error_over_time`` draws, per column, each algorithm's 1 s window RMS averaged over seeds
against time, in the manner of the paper's Figs 10–14; ``table_bars`` draws the Table I grid
as grouped bars with ± sd error bars and the paper's stated numbers as markers.
"""

from __future__ import annotations

from collections import defaultdict
from collections.abc import Sequence
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np

from alice.experiments.engine import RunRecord
from alice.experiments.report import algorithms_in, cells_of, columns_in
from alice.experiments.table1 import PAPER_RMS_PX
from alice.sim.geometric import CONTROL_PERIOD_S, WINDOW_STEPS

SMOOTH_WINDOWS = 10  # moving average over 10 s for readability


def error_over_time(
    records: Sequence[RunRecord], out_dir: Path, smooth: int = SMOOTH_WINDOWS
) -> list[Path]:
    """One PNG per column: mean over seeds of the window RMS against time."""
    series: dict[tuple[str, str], list[np.ndarray]] = defaultdict(list)
    for r in records:
        series[(r.column, r.algorithm)].append(r.window_rms_px)
    window_s = WINDOW_STEPS * CONTROL_PERIOD_S
    paths = []
    for column in columns_in(records):
        fig, ax = plt.subplots(figsize=(8, 4.5))
        for algorithm in algorithms_in(records):
            runs = series.get((column, algorithm.canonical))
            if not runs:
                continue
            mean = np.mean(np.stack(runs), axis=0)
            k = max(1, min(smooth, mean.size))
            smoothed = np.convolve(mean, np.ones(k) / k, mode="valid")
            t_s = (np.arange(smoothed.size) + k) * window_s
            rf = algorithm.rough_feedback
            ax.plot(
                t_s,
                smoothed,
                label=algorithm.canonical,
                color=f"C{int(algorithm.base)}",  # an RF variant: its base's colour, dashed
                linestyle="--" if rf else "-",
                linewidth=1.6 if rf else 1.1,
            )
        ax.set_xlabel("time (s)")
        ax.set_ylabel(f"RMS error, px ({smooth} s moving mean of 1 s windows)")
        ax.set_title(f"Tracking error over time — {column} (mean over seeds)")
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8, ncol=2)
        path = out_dir / f"error_{column}.png"
        fig.tight_layout()
        fig.savefig(path, dpi=110)
        plt.close(fig)
        paths.append(path)
    return paths


def table_bars(
    records: Sequence[RunRecord], path: Path, title: str = "Table I in simulation"
) -> Path:
    """Grouped bars: columns on the x axis, one bar per algorithm, ± sd; paper values as ◆."""
    cells = cells_of(records)
    columns = columns_in(records)
    algorithms = algorithms_in(records)
    width = 0.8 / max(len(algorithms), 1)
    fig, ax = plt.subplots(figsize=(10, 4.8))
    x = np.arange(len(columns))
    for k, algorithm in enumerate(algorithms):
        means, sds = [], []
        for column in columns:
            values = cells.get((algorithm, column), np.array([np.nan]))
            means.append(float(np.mean(values)))
            sds.append(float(np.std(values, ddof=1)) if values.size > 1 else 0.0)
        offset = x - 0.4 + width * (k + 0.5)
        ax.bar(offset, means, width, yerr=sds, capsize=2, label=algorithm.canonical)
        for j, column in enumerate(columns):
            paper = PAPER_RMS_PX.get((algorithm, column))
            if paper is not None:
                ax.plot(offset[j], paper, marker="D", color="black", markersize=4)
    ax.plot([], [], marker="D", color="black", linestyle="", label="paper (text)")
    ax.set_xticks(x, columns)
    ax.set_ylabel("RMS error, px (mean ± sd over seeds)")
    ax.set_title(title)
    ax.grid(axis="y", alpha=0.3)
    ax.legend(fontsize=8, ncol=4)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path
