"""Batched action selection: ties broken at random, ε-greedy, softmax sampling."""

from __future__ import annotations

import numpy as np
import pytest

from alice.learning.selection import (
    epsilon_greedy,
    greedy,
    kth_true,
    softmax_probabilities,
    softmax_sample,
)


def test_kth_true_finds_the_kth_set_entry_per_column() -> None:
    mask = np.array([[1, 0], [0, 1], [1, 1], [1, 0]], dtype=bool)  # columns are runs
    assert kth_true(mask, np.array([2, 1])).tolist() == [3, 2]


def test_greedy_picks_the_unique_max_and_spreads_ties_evenly() -> None:
    values = np.array([[0.1, 0.0], [0.9, 0.5], [0.3, 0.5], [0.9, 0.5]])  # (A=4, B=2)
    u = np.array([0.0, 0.0])
    assert greedy(values, u).tolist() == [1, 1]
    # column 0 ties at rows 1 and 3: u in [0, .5) → 1, [.5, 1) → 3; column 1 ties 1, 2, 3
    assert greedy(values, np.array([0.6, 0.99])).tolist() == [3, 3]
    counts = np.zeros(4)
    for u0 in np.linspace(0, 0.999, 300):
        counts[greedy(values, np.array([0.0, u0]))[1]] += 1
    assert counts.tolist() == [0, 100, 100, 100]


def test_epsilon_greedy_explores_only_below_epsilon() -> None:
    values = np.zeros((11, 3))
    values[7] = 1.0
    chosen = epsilon_greedy(values, 0.1, np.array([0.05, 0.5, 0.09]), np.array([0.0, 0.0, 0.95]))
    assert chosen.tolist() == [0, 7, 10]


def test_softmax_sampling_matches_its_probabilities() -> None:
    prefs = np.array([[0.0], [1.0], [2.0]])
    pi = softmax_probabilities(prefs)[:, 0]
    e = np.exp([0.0, 1.0, 2.0])
    assert pi.tolist() == pytest.approx((e / e.sum()).tolist())
    grid = (np.arange(10_000) + 0.5) / 10_000
    picks = [int(softmax_sample(prefs, np.array([u]))[0]) for u in grid[::7]]
    freq = np.bincount(picks, minlength=3) / len(picks)
    assert freq.tolist() == pytest.approx(pi.tolist(), abs=0.002)


def test_uniform_preferences_give_a_uniform_policy() -> None:
    prefs = np.zeros((11, 1))
    assert softmax_probabilities(prefs)[:, 0].tolist() == pytest.approx([1 / 11] * 11)
