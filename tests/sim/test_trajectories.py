"""Target trajectories and perception noise of SPEC §6."""

from __future__ import annotations

import math

import numpy as np
import pytest

from alice.sim.trajectories import (
    circle_path,
    diamond_path,
    perception_noise,
    random_walk_draws,
    random_walks,
)


def test_circle_keeps_its_radius_steps_one_chord_and_turns_clockwise() -> None:
    path = circle_path(200, (6.0, 6.0), 50.0)
    assert path[0].tolist() == pytest.approx([50.0, 0.0])
    assert np.hypot(path[:, 0], path[:, 1]) == pytest.approx(np.full(201, 50.0))
    speed = math.hypot(6, 6)
    chord = 2 * 50 * math.sin(speed / 100)  # angle step |v|/R
    steps = np.diff(path, axis=0)
    assert np.hypot(steps[:, 0], steps[:, 1]) == pytest.approx(np.full(200, chord))
    cross = path[:-1, 0] * path[1:, 1] - path[:-1, 1] * path[1:, 0]
    assert (cross < 0).all()  # clockwise
    assert path[1, 1] < 0  # from (R, 0) it goes down first


def test_diamond_stays_on_its_edges_and_moves_diagonally() -> None:
    path = diamond_path(100, (6.0, 6.0), 50.0)
    assert (np.abs(path).sum(axis=1)).tolist() == pytest.approx([50.0] * 101)
    steps = np.diff(path, axis=0)
    lengths = np.hypot(steps[:, 0], steps[:, 1])
    # away from the corners each move is exactly (±6, ±6)
    diagonal = np.isclose(np.abs(steps), 6.0).all(axis=1)
    assert diagonal.mean() > 0.85
    assert (lengths <= math.hypot(6, 6) + 1e-9).all()
    assert steps[0].tolist() == pytest.approx([-6.0, -6.0])  # clockwise from (R, 0)


def test_random_walk_reflects_at_the_range_edge_by_hand() -> None:
    n = 12
    redraw = np.zeros((1, n, 2), dtype=bool)
    redraw[0, 0] = True
    signs = np.ones((1, n, 2), dtype=np.int64)
    path = random_walks(redraw, signs, (6.0, 6.0), 50.0)
    xs = path[0, :, 0].tolist()
    # 0, 6, ..., 48; the next move would reach 54 > 50, so it is reflected to 42, then 36 ...
    assert xs == [0, 6, 12, 18, 24, 30, 36, 42, 48, 42, 36, 30, 24]
    assert path[0, :, 1].tolist() == xs


def test_random_walks_stay_in_range_and_move_by_the_speed() -> None:
    rng = np.random.default_rng(3)
    draws = [random_walk_draws(3000, 0.2, rng) for _ in range(4)]
    redraw = np.stack([d[0] for d in draws])
    signs = np.stack([d[1] for d in draws])
    path = random_walks(redraw, signs, (6.0, 6.0), 50.0)
    assert np.abs(path).max() <= 50.0
    assert np.allclose(np.abs(np.diff(path, axis=1)), 6.0)
    assert redraw[:, 1:].mean() == pytest.approx(0.2, abs=0.01)
    assert redraw[:, 0].all()


def test_perception_noise_values_and_rate() -> None:
    noise = perception_noise(100_000, 5.0, 0.5, np.random.default_rng(0))
    assert noise.dtype.kind == "i"
    assert noise.min() == -5 and noise.max() == 5
    noisy_steps = (noise != 0).any(axis=1).mean()
    # p = 0.5 that a step is noisy; a noisy step is still (0, 0) when both |u| < 0.1
    assert noisy_steps == pytest.approx(0.5 * (1 - 0.1**2), abs=0.005)
    # round(5u): the end values ±5 are half as likely as the inner ones
    values = noise[(noise != 0).any(axis=1)].ravel()
    counts = np.array([(values == k).sum() for k in range(-5, 6)])
    assert counts[0] / counts[1] == pytest.approx(0.5, abs=0.05)
