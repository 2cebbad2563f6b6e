"""The rig's fixed questions on clean runs: the paired contrasts and the two-mode mixtures."""

from __future__ import annotations

import math

import numpy as np
import pytest

from alice.experiments.rig import contrast


def _run(algorithm: str, column: str, seed: int, rms: float, flagged: bool = False) -> dict:
    return {
        "algorithm": algorithm,
        "column": column,
        "seed": seed,
        "rms_px": rms,
        "flagged": flagged,
    }


def test_the_primary_contrast_pairs_clean_runs_by_seed_and_leaves_flagged_ones_out() -> None:
    rng = np.random.default_rng(3)
    classical = 6.0 + rng.normal(0, 0.5, 8)
    runs = [_run("classical", "5min", s, float(classical[s])) for s in range(8)]
    # actor-critic is classical + 1 px (± 0.1) per seed; seed 7's run was flagged and far off
    runs += [
        _run("actor_critic", "5min", s, float(classical[s] + 1 + rng.normal(0, 0.1)))
        for s in range(7)
    ]
    runs.append(_run("actor_critic", "5min", 7, 40.0, flagged=True))
    [(base, other, c)] = contrast.paired_contrasts(runs, [contrast.PRIMARY])
    assert (base, other) == ("classical", "actor_critic")
    assert c.n == 7  # the flagged seed is not paired
    assert c.diff_mean == pytest.approx(1.0, abs=0.15)
    assert c.ci95[0] < 1.0 < c.ci95[1] and c.ci95[0] > 0.5
    assert c.wilcoxon_p < 0.05  # 7 of 7 positive: the smallest two-sided p is 1/64


def test_two_modes_split_at_the_gap_that_minimises_the_spread() -> None:
    low, high = contrast.two_modes([6.1, 14.0, 5.9, 13.5, 6.0, 14.4])
    assert low == [5.9, 6.0, 6.1] and high == [13.5, 14.0, 14.4]
    assert contrast.two_modes([5.0, 5.0]) == ([5.0, 5.0], [])


def test_mixtures_report_each_mode_and_the_share_near_classical() -> None:
    runs = [_run("classical", "noise", s, 6.0 + 0.1 * s) for s in range(4)]  # mean 6.15
    q = [6.5, 13.0, 6.9, 14.0, 8.0]
    runs += [_run("q_learning", "noise", s, v) for s, v in enumerate(q)]
    runs.append(_run("q_learning", "noise", 9, 6.2, flagged=True))  # not counted
    [m] = contrast.mixtures(runs)
    assert (m.algorithm, m.column, m.n) == ("q_learning", "noise", 5)
    assert (m.low_n, m.high_n) == (3, 2)
    assert m.low_mean == pytest.approx((6.5 + 6.9 + 8.0) / 3)
    assert m.high_mean == pytest.approx(13.5)
    assert m.near_classical == pytest.approx(2 / 5)  # 6.5 and 6.9 are within 1 px of 6.15
    text = contrast.mixtures_markdown([m])
    assert "3, 7.13" in text and "40%" in text


def test_a_mixture_without_classical_runs_says_so() -> None:
    [m] = contrast.mixtures([_run("sarsa", "1min", 0, 7.0)])
    assert m.near_classical is None and m.high_n == 0 and math.isnan(m.high_mean)
    assert "| — |" in contrast.mixtures_markdown([m])
