"""BatchLearner: RF ≡ base while ν̄ = 0, rough feedback, episodes, determinism, tables."""

from __future__ import annotations

import numpy as np
import pytest

from alice.learning.episodes import episode_ends
from alice.learning.learner import BatchLearner, TableError
from alice.learning.params import Algorithm, LearningParams
from alice.learning.rough_sets import CoverageVariant, compute_nu_bar

A = Algorithm


def _offsets(n: int, batch: int, seed: int = 0) -> np.ndarray:
    """A fixed sequence of perceived offsets (n, B, 2), the same for every run."""
    rng = np.random.default_rng(seed)
    one = rng.uniform(-15, 15, size=(n, 1, 2))
    return np.repeat(one, batch, axis=1)


def _drive(learner: BatchLearner, offsets: np.ndarray) -> list[np.ndarray]:
    return [learner.step(o).actions.copy() for o in offsets]


@pytest.mark.parametrize("base", [A.ACTOR_CRITIC, A.Q_LEARNING, A.SARSA])
def test_rf_variant_is_its_base_while_nu_bar_is_zero(base: Algorithm) -> None:
    rf = Algorithm(base + 3)
    learner = BatchLearner([base, rf], LearningParams(t_min=50, t_max=80), [7, 7])
    actions = _drive(learner, _offsets(600, 2))
    assert learner.episodes_completed.tolist() == [learner.episodes_completed[0]] * 2
    assert learner.episodes_completed[0] >= 7  # episodes ended, but ν̄ was never set
    assert all(a[0] == a[1] for a in actions)
    for name, table in learner.tables().items():
        assert np.array_equal(table[0], table[1]), name


def test_rough_feedback_scales_only_the_rf_runs_step_size() -> None:
    learner = BatchLearner([A.Q_LEARNING, A.RF_Q_LEARNING], LearningParams(), [1, 1])
    learner.set_nu_bar(0, 0.5)
    learner.set_nu_bar(1, 0.5)
    assert learner.alpha_eff.tolist() == pytest.approx([0.1, 0.05])
    with pytest.raises(ValueError, match=r"\[0, 1\]"):
        learner.set_nu_bar(1, 1.5)


def test_rf_actor_critic_scales_beta_only_when_asked() -> None:
    plain = BatchLearner([A.RF_ACTOR_CRITIC], LearningParams(), [1])
    plain.set_nu_bar(0, 0.4)
    assert (plain.alpha_eff[0], plain.beta_eff[0]) == pytest.approx((0.06, 0.1))
    both = BatchLearner([A.RF_ACTOR_CRITIC], LearningParams(rf_scales_beta=True), [1])
    both.set_nu_bar(0, 0.4)
    assert (both.alpha_eff[0], both.beta_eff[0]) == pytest.approx((0.06, 0.06))


def test_rf_runs_diverge_from_base_once_nu_bar_is_applied() -> None:
    learner = BatchLearner([A.Q_LEARNING, A.RF_Q_LEARNING], LearningParams(), [3, 3])
    offsets = _offsets(400, 2)
    _drive(learner, offsets[:10])
    learner.set_nu_bar(1, 0.9)
    _drive(learner, offsets[10:])
    q = learner.tables()["q"]
    assert not np.array_equal(q[0], q[1])


def test_episode_rule_by_hand() -> None:
    length = np.array([4999, 5000, 5000, 10000, 3])
    v_s = np.array([1.0, 1.0, 1.0, 0.0, 1.0])
    v_s2 = np.array([0.0, 0.5, 1.5, 1.0, 0.0])
    assert episode_ends(length, v_s, v_s2, 5000, 10000).tolist() == [
        False,
        True,
        False,
        True,
        False,
    ]


def test_episodes_end_at_t_max_and_hand_out_every_fifth_transition() -> None:
    # With T_min = T_max = 20 every episode is exactly 20 transitions long.
    learner = BatchLearner([A.RF_SARSA], LearningParams(t_min=20, t_max=20), [0])
    ends = [bool(learner.step(o).episode_ended[0]) for o in _offsets(61, 1)]
    assert [i for i, e in enumerate(ends) if e] == [20, 40, 60]
    request = learner.take_coverage_request(0)
    assert request is not None
    assert request.rows[:, 0].tolist() == [45.0, 50.0, 55.0, 60.0]  # t = the run's step count
    assert set(np.unique(request.rows[:, 2])) <= set(range(12))  # servo steps 0..11
    assert learner.take_coverage_request(0) is None  # handed out once
    assert learner.episode_length[0] == 0


def test_bernoulli_and_first_n_ethograms_are_per_run_and_batch_independent() -> None:
    params = LearningParams(t_min=400, t_max=400, ethogram="bernoulli", ethogram_p=0.2)
    offsets = _offsets(401, 3, seed=2)
    alone = BatchLearner([A.RF_Q_LEARNING], params, [9])
    crowd = BatchLearner([A.RF_Q_LEARNING] * 3, params, [1, 9, 2])
    for o in offsets:
        alone.step(o[:1])
        crowd.step(o)
    mine = alone.take_coverage_request(0)
    same = crowd.take_coverage_request(1)
    other = crowd.take_coverage_request(0)
    assert mine is not None and same is not None and other is not None
    assert np.array_equal(mine.rows, same.rows)  # its own stream, whoever shares the batch
    assert not np.array_equal(mine.rows, other.rows)
    assert 0.14 < mine.rows.shape[0] / 400 < 0.26  # ≈ p of the 400 transitions
    first = BatchLearner(
        [A.RF_SARSA], LearningParams(t_min=50, t_max=50, ethogram="first_n", ethogram_n=7), [0]
    )
    for o in _offsets(51, 1):
        first.step(o)
    request = first.take_coverage_request(0)
    assert request is not None and request.rows[:, 0].tolist() == [1, 2, 3, 4, 5, 6, 7]


def test_coverage_request_follows_the_parameters() -> None:
    params = LearningParams(t_min=10, t_max=10, nu_variant="inclusion", probes="state_action")
    learner = BatchLearner([A.RF_Q_LEARNING], params, [0])
    for o in _offsets(11, 1):
        learner.step(o)
    request = learner.take_coverage_request(0)
    assert request is not None and request.variant is CoverageVariant.INCLUSION
    assert len(request.probes) == 2
    result = compute_nu_bar(request)
    learner.set_nu_bar(0, result.nu_bar, result.mean_reward)
    assert learner.alpha_eff[0] == pytest.approx((1 - result.nu_bar) * 0.1)


def test_a_run_does_not_depend_on_its_batch_mates() -> None:
    offsets = _offsets(300, 3, seed=4)
    alone = BatchLearner([A.ACTOR_CRITIC], LearningParams(), [11])
    crowd = BatchLearner(
        [A.ACTOR_CRITIC, A.RF_ACTOR_CRITIC, A.ACTOR_CRITIC], LearningParams(), [5, 11, 11]
    )
    a_alone = _drive(alone, offsets[:, :1])
    a_crowd = _drive(crowd, offsets)
    assert [int(a[0]) for a in a_alone] == [int(a[1]) for a in a_crowd]
    assert np.array_equal(alone.tables()["p"][0], crowd.tables()["p"][1])


def test_same_seed_same_run_other_seed_other_run() -> None:
    offsets = _offsets(300, 1)
    runs = [BatchLearner([A.SARSA], LearningParams(), [s]) for s in (1, 1, 2)]
    actions = [np.concatenate(_drive(r, offsets)) for r in runs]
    assert np.array_equal(actions[0], actions[1])
    assert not np.array_equal(actions[0], actions[2])


def test_classical_moves_by_the_rounded_offset_and_never_learns() -> None:
    learner = BatchLearner([A.CLASSICAL], LearningParams(), [0])
    out = learner.step(np.array([[12.4, -30.6]]))
    assert out.moves.tolist() == [[12, -31]] and out.actions.tolist() == [-1]
    assert learner.tables() == {}


def test_load_tables_checks_names_shapes_and_values() -> None:
    learner = BatchLearner([A.Q_LEARNING], LearningParams(), [0])
    good = {"q": np.full((1, 9, 11), 0.25)}
    learner.load_tables(good)
    assert np.array_equal(learner.tables()["q"], good["q"])
    with pytest.raises(TableError, match=r"shape \(1, 9, 11\)"):
        learner.load_tables({"q": np.zeros((1, 9, 12))})
    with pytest.raises(TableError, match="NaN"):
        learner.load_tables({"q": np.full((1, 9, 11), np.nan)})
    with pytest.raises(TableError, match="named"):
        learner.load_tables({"v": np.zeros((1, 9))})


def test_parameters_change_at_run_time_but_not_the_action_set() -> None:
    learner = BatchLearner([A.RF_Q_LEARNING], LearningParams(), [0])
    learner.set_nu_bar(0, 0.5)
    learner.set_params(LearningParams(alpha=0.2))
    assert learner.alpha_eff[0] == pytest.approx(0.1)  # ν̄ kept, α changed
    from alice.errors import ConfigError

    with pytest.raises(ConfigError, match="action set"):
        learner.set_params(LearningParams(max_move_steps=5))
