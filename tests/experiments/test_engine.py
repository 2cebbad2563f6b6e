"""The engine: batching, --jobs and repeated runs give the same numbers."""

from __future__ import annotations

from alice.experiments.engine import plan_batches, run_specs
from alice.experiments.table1 import COLUMNS, RunSpec, plan_table1
from alice.learning.params import Algorithm, LearningParams
from alice.sim.geometric import Scenario

SHORT = {
    name: Scenario(s.trajectory, s.speed_px, s.noise, duration_s=4.0) for name, s in COLUMNS.items()
}


def _specs(seeds: list[int]) -> list[RunSpec]:
    return [
        RunSpec(spec.algorithm, spec.column, spec.seed, SHORT[spec.column], spec.params)
        for spec in plan_table1(seeds, LearningParams(t_min=40, t_max=80))
    ]


def _numbers(records: list) -> list[tuple]:  # type: ignore[type-arg]
    return [
        (r.algorithm, r.column, r.seed, r.rms_px, r.rms_euclid_px, r.episodes, r.nu_bar_mean)
        for r in records
    ]


def test_jobs_and_batch_composition_do_not_change_any_number() -> None:
    specs = _specs([0, 1, 2])
    one = run_specs(specs, jobs=1)
    two = run_specs(specs, jobs=2)
    assert _numbers(one) == _numbers(two)
    # a run on its own gives the same as inside the full table
    alone = run_specs([specs[40]], jobs=1)
    assert _numbers(alone) == [_numbers(one)[40]]
    assert len(one) == 7 * 5 * 3


def test_rf_episodes_produce_nu_bar_and_the_literal_form_is_small() -> None:
    records = run_specs(_specs([0]), jobs=1)
    rf = [r for r in records if r.algorithm.startswith("rf_")]
    assert all(r.episodes >= 2 for r in rf)
    assert all(0.0 < r.nu_bar_mean < 0.5 for r in rf)
    assert all(r.nu_bar_mean == 0.0 for r in records if not r.algorithm.startswith("rf_"))


def test_batches_group_by_update_rule_and_split_for_jobs() -> None:
    specs = plan_table1(list(range(20)))
    batches = plan_batches(specs, jobs=1)
    for batch in batches:
        assert len({specs[i].algorithm.base for i in batch}) == 1
        assert len({specs[i].scenario.n_steps for i in batch}) == 1
    assert sorted(i for b in batches for i in b) == list(range(len(specs)))
    assert len(plan_batches(specs, jobs=2)) >= len(batches)
    # an algorithm and its RF variant share a batch (and so their random streams' use)
    assert any(
        {specs[i].algorithm for i in b} == {Algorithm.SARSA, Algorithm.RF_SARSA} for b in batches
    )
