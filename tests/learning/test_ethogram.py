"""The batch ethogram: sampling policies, per-run independence, capacity and clearing."""

from __future__ import annotations

import numpy as np
import pytest

from alice.errors import ConfigError
from alice.learning.ethogram import BatchEthogram, Bernoulli, EveryK, FirstN


def run_steps(
    etho: BatchEthogram, n_steps: int, active: np.ndarray | None = None, start: int = 0
) -> None:
    """Feed ``n_steps`` lock-step steps; run b's state/action/reward encode (b, step)."""
    b = np.arange(etho.batch)
    for step in range(start, start + n_steps):
        etho.record(
            step, states=b % 9, actions=(step % 11) + 1, rewards=(b + 1) / 100.0, active_mask=active
        )


def test_every_k_keeps_every_fifth_step_by_default() -> None:
    etho = BatchEthogram(batch=3, capacity=100)
    run_steps(etho, 23)
    # steps 0, 5, 10, 15, 20 -> 5 rows per run
    assert etho.counts.tolist() == [5, 5, 5]
    rows = etho.rows(2)
    assert rows.shape == (5, 4) and rows.dtype == np.float64
    assert rows[:, 0].tolist() == [0, 5, 10, 15, 20]
    assert rows[:, 1].tolist() == [2] * 5
    assert rows[:, 2].tolist() == [1, 6, 11, 5, 10]  # (step % 11) + 1
    assert rows[:, 3].tolist() == pytest.approx([0.03] * 5)


def test_every_k_uses_each_runs_own_episode_step() -> None:
    etho = BatchEthogram(batch=2, capacity=10, policy=EveryK(3))
    for step in range(7):
        # run 1 started its episode 1 step later than run 0
        etho.record(np.array([step, step - 1]), [0, 1], [1, 1], [0.5, 0.5])
    assert etho.rows(0)[:, 0].tolist() == [0, 3, 6]
    assert etho.rows(1)[:, 0].tolist() == [0, 3]  # its steps -1..5


def test_first_n_keeps_the_first_rows_until_cleared() -> None:
    etho = BatchEthogram(batch=2, capacity=50, policy=FirstN(4))
    run_steps(etho, 10)
    assert etho.counts.tolist() == [4, 4]
    assert etho.rows(0)[:, 0].tolist() == [0, 1, 2, 3]
    etho.clear(0)
    run_steps(etho, 3, start=10)
    assert etho.rows(0)[:, 0].tolist() == [10, 11, 12]
    assert etho.rows(1)[:, 0].tolist() == [0, 1, 2, 3]


def test_bernoulli_is_deterministic_under_a_seed_and_samples_about_p() -> None:
    def sampled(seed: int) -> BatchEthogram:
        etho = BatchEthogram(4, 5000, Bernoulli(0.2), rng=np.random.default_rng(seed))
        run_steps(etho, 5000)
        return etho

    a, b, c = sampled(7), sampled(7), sampled(8)
    for i in range(4):
        assert np.array_equal(a.rows(i), b.rows(i))
    assert not np.array_equal(a.rows(0), c.rows(0))
    # 5000 draws at p = 0.2: mean 1000, sd = sqrt(5000 * 0.2 * 0.8) ≈ 28.3; allow 6 sd.
    assert all(abs(n - 1000) < 170 for n in a.counts.tolist())
    # runs draw independently: their sampled steps differ
    assert not np.array_equal(a.rows(0)[:, 0], a.rows(1)[:, 0])


def test_bernoulli_reproduces_the_generators_own_draws() -> None:
    # Independent method: replay the generator by hand, one (B,) uniform draw per step.
    etho = BatchEthogram(2, 100, Bernoulli(0.5), rng=np.random.default_rng(3))
    run_steps(etho, 40)
    replay = np.random.default_rng(3)
    kept: list[list[int]] = [[], []]
    for step in range(40):
        draw = replay.random(2)
        for i in range(2):
            if draw[i] < 0.5:
                kept[i].append(step)
    assert etho.rows(0)[:, 0].tolist() == kept[0]
    assert etho.rows(1)[:, 0].tolist() == kept[1]


def test_inactive_runs_record_nothing_and_others_are_unaffected() -> None:
    etho = BatchEthogram(batch=3, capacity=20, policy=EveryK(1))
    run_steps(etho, 4, active=np.array([True, False, True]))
    assert etho.counts.tolist() == [4, 0, 4]
    solo = BatchEthogram(batch=1, capacity=20, policy=EveryK(1))
    for step in range(4):
        solo.record(step, [2], [(step % 11) + 1], [0.03])
    assert np.array_equal(etho.rows(2), solo.rows(0))


def test_clearing_one_run_leaves_the_others() -> None:
    etho = BatchEthogram(batch=3, capacity=20, policy=EveryK(1))
    run_steps(etho, 3)
    before = etho.rows(1)
    etho.clear(np.array([True, False, True]))
    assert etho.counts.tolist() == [0, 3, 0]
    assert np.array_equal(etho.rows(1), before)
    assert etho.rows(0).shape == (0, 4)


def test_full_table_drops_and_counts_overflow() -> None:
    etho = BatchEthogram(batch=2, capacity=3, policy=EveryK(1))
    run_steps(etho, 5)
    assert etho.counts.tolist() == [3, 3]
    assert etho.overflow.tolist() == [2, 2]
    assert etho.rows(0)[:, 0].tolist() == [0, 1, 2]
    etho.clear(0)
    assert etho.overflow.tolist() == [0, 2]


def test_rows_returns_a_copy() -> None:
    etho = BatchEthogram(batch=1, capacity=5, policy=EveryK(1))
    run_steps(etho, 2)
    rows = etho.rows(0)
    rows[:] = -1
    assert etho.rows(0)[:, 0].tolist() == [0, 1]


def test_capacity_for_each_policy() -> None:
    # T_max = 10000: every 5th -> 2000 rows; first 1000 -> 1000; Bernoulli worst case 10000.
    assert EveryK(5).capacity_for(10_000) == 2000
    assert EveryK(3).capacity_for(10) == 4  # steps 0, 3, 6, 9
    assert FirstN(1000).capacity_for(10_000) == 1000
    assert Bernoulli(0.2).capacity_for(10_000) == 10_000


@pytest.mark.parametrize(
    ("make", "why"),
    [
        (lambda: EveryK(0), r"every-k sampling: k must be >= 1 \(got 0\)"),
        (lambda: Bernoulli(1.5), r"Bernoulli sampling: p must be in \[0, 1\] \(got 1.5\)"),
        (lambda: Bernoulli(-0.1), r"Bernoulli sampling: p must be in \[0, 1\] \(got -0.1\)"),
        (lambda: FirstN(0), r"first-N sampling: n must be >= 1 \(got 0\)"),
        (lambda: BatchEthogram(0, 10), r"ethogram batch must be >= 1 \(got 0\)"),
        (lambda: BatchEthogram(1, 0), r"ethogram capacity must be >= 1 row \(got 0\)"),
    ],
)
def test_bad_settings_are_config_errors(make: object, why: str) -> None:
    with pytest.raises(ConfigError, match=why):
        make()  # type: ignore[operator]
