"""OnlineLearner: the B = 1 wrapper the service uses at the 20 ms control rate."""

from __future__ import annotations

import pickle

import numpy as np
import pytest

from alice.errors import AliceError, ConfigError
from alice.learning.learner import BatchLearner, TableError
from alice.learning.online import Decision, OnlineLearner
from alice.learning.params import Algorithm, LearningParams
from alice.learning.rough_sets import CoverageRequest, compute_nu_bar


def _offsets(n: int) -> np.ndarray:
    return np.random.default_rng(9).uniform(-20, 20, size=(n, 2))


def test_decisions_match_the_batch_code_with_b_equal_one() -> None:
    params = LearningParams(t_min=30, t_max=60)
    online = OnlineLearner("sarsa", params, seed=5)
    batch = BatchLearner([Algorithm.SARSA], params, [5])
    for ex, ey in _offsets(200):
        d = online.step((ex, ey))
        out = batch.step(np.array([[ex, ey]]))
        assert isinstance(d, Decision)
        assert (d.state, d.action, d.steps) == (out.states[0], out.actions[0], out.steps[0])
        assert d.move == tuple(out.moves[0]) and d.reward == out.rewards[0]
    assert np.array_equal(online.tables()["q"], batch.tables()["q"][0])


def test_move_points_toward_the_target_x_right_y_up() -> None:
    learner = OnlineLearner("q_learning", seed=0)
    d = learner.step((30.0, 40.0))  # target up and to the right: S8
    assert d.state == 8 and d.move[0] == d.move[1] == d.steps >= 1
    d = learner.step((0.5, -1.0))  # inside the dead-band: hold
    assert (
        d.state == 4 and d.move == (0, 0) and d.reward == pytest.approx(1 - np.hypot(0.5, 1) / 100)
    )


def test_episode_end_hands_out_a_picklable_ethogram_and_keeps_the_old_nu_until_set() -> None:
    learner = OnlineLearner("rf_q_learning", LearningParams(t_min=25, t_max=25), seed=1)
    decisions = [learner.step(tuple(o)) for o in _offsets(26)]
    assert decisions[-1].episode_ended and not any(d.episode_ended for d in decisions[:-1])
    assert learner.episode_index == 1 and learner.episode_length == 0
    request = learner.take_ethogram()
    assert isinstance(request, CoverageRequest)
    assert learner.take_ethogram() is None
    job = pickle.loads(pickle.dumps(request))  # what a worker process receives
    result = compute_nu_bar(job)
    learner.step((1.0, 1.0))
    assert learner.nu_bar == 0.0 and learner.alpha_eff == pytest.approx(0.1)
    learner.apply_coverage(result)
    assert learner.nu_bar == pytest.approx(result.nu_bar)
    assert learner.alpha_eff == pytest.approx((1 - result.nu_bar) * 0.1)


def test_an_episode_can_be_ended_on_request() -> None:
    learner = OnlineLearner("rf_actor_critic", seed=4)
    for o in _offsets(51):
        learner.step(tuple(o))
    assert learner.episode_length == 50
    request = learner.end_episode()
    assert request is not None and request.rows.shape == (10, 4)  # every 5th of 50
    assert learner.episode_index == 1 and learner.episode_length == 0
    assert learner.take_ethogram() is None
    assert OnlineLearner("classical").end_episode() is None


def test_tables_round_trip_and_bad_tables_are_refused() -> None:
    a = OnlineLearner("actor_critic", seed=2)
    for o in _offsets(100):
        a.step(tuple(o))
    saved = a.tables()
    assert saved["v"].shape == (9,) and saved["p"].shape == (9, 11)
    b = OnlineLearner("actor_critic", seed=2)
    b.load_tables(saved)
    assert all(np.array_equal(b.tables()[k], saved[k]) for k in saved)
    with pytest.raises(
        TableError, match=r"table 'p' must have shape \(1, 9, 11\), got \(1, 9, 5\)"
    ):
        b.load_tables({"v": saved["v"], "p": saved["p"][:, :5]})
    with pytest.raises(TableError, match="table 'v' is not numeric"):
        b.load_tables({"v": ["x"] * 9, "p": saved["p"]})


def test_bad_offsets_and_names_are_user_errors() -> None:
    with pytest.raises(ConfigError, match="allowed"):
        OnlineLearner("q-learn")
    learner = OnlineLearner("classical")
    with pytest.raises(AliceError, match="finite"):
        learner.step((float("nan"), 0.0))
    with pytest.raises(AliceError, match="two numbers"):
        learner.step((1.0,))  # type: ignore[arg-type]


def test_runtime_parameter_changes() -> None:
    learner = OnlineLearner("rf_sarsa", seed=0)
    learner.set_params({"epsilon": 0.3, "t_min": 100, "t_max": 200})
    assert learner.params.epsilon == 0.3 and learner.params.t_max == 200
    with pytest.raises(ConfigError, match="epsilon"):
        learner.set_params({"epsilon": 3})
    with pytest.raises(ConfigError, match="action set"):
        learner.set_params({"include_zero": True})
