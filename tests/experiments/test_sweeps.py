"""The sensitivity studies: their plans, shared worlds, and the files they write."""

from __future__ import annotations

import dataclasses
from pathlib import Path

from alice.experiments.engine import run_specs
from alice.experiments.sweeps import SWEEPS, write_sweep
from alice.experiments.table1 import plan_table1
from alice.learning.params import Algorithm, LearningParams


def test_every_study_of_the_spec_is_there_with_its_variants() -> None:
    labels = {
        name: {s.column for s in sweep.plan([0], LearningParams())}
        for name, sweep in SWEEPS.items()
    }
    assert {"δ=0 5min", "δ=2 5min", "δ=5 5min", "thirds 5min"} <= labels["deadband"]
    assert {"softmax 5min", "ε-greedy 5min"} <= labels["ac_selection"]
    assert {"literal 5min", "objects 5min", "inclusion 5min"} <= labels["nu_variant"]
    assert {"T_min=500 5min", "T_min=1000 5min", "T_min=5000 5min"} <= labels["t_min"]
    assert "diamond (6,6)" in labels["diamond"]
    assert labels["long"] == {"15min", "1h", "2h"}
    long_steps = {s.column: s.scenario.n_steps for s in SWEEPS["long"].plan([0], LearningParams())}
    assert long_steps == {"15min": 45_000, "1h": 180_000, "2h": 360_000}


def test_variants_change_only_their_parameter() -> None:
    specs = SWEEPS["deadband"].plan([3], LearningParams())
    by_label = {s.column: s.params for s in specs}
    assert by_label["δ=5 noise"].deadband_px == 5.0 and by_label["δ=5 noise"].grid == "deadband"
    assert by_label["thirds 5min"].grid == "thirds"
    assert by_label["δ=0 5min"].model_dump(exclude={"deadband_px"}) == LearningParams().model_dump(
        exclude={"deadband_px"}
    )


def test_a_default_variant_reproduces_the_table1_run_exactly() -> None:
    # "softmax 1min" of the ac_selection study is Table I's 1min actor-critic, same seed:
    # same world, same controller stream, same parameters -> the same numbers.
    sweep_spec = next(
        s for s in SWEEPS["ac_selection"].plan([4], LearningParams())
        if s.column == "softmax 1min" and s.algorithm is Algorithm.ACTOR_CRITIC
    )  # fmt: skip
    table_spec = plan_table1([4], algorithms=[Algorithm.ACTOR_CRITIC], columns=["1min"])[0]
    (a,) = run_specs([sweep_spec])
    (b,) = run_specs([table_spec])
    assert (a.rms_px, a.rms_euclid_px) == (b.rms_px, b.rms_euclid_px)


def test_write_sweep_makes_its_report_tables_and_plots(tmp_path: Path) -> None:
    study = SWEEPS["long"]
    specs = [
        dataclasses.replace(s, scenario=dataclasses.replace(s.scenario, duration_s=4.0))
        for s in study.plan([0, 1], LearningParams(t_min=50, t_max=60))
        if s.algorithm in (Algorithm.CLASSICAL, Algorithm.RF_SARSA)
    ]
    records = run_specs(specs)
    path = write_sweep(tmp_path, study, records, wall_s=1.0)
    text = path.read_text()
    assert "| rf_sarsa |" in text and "| classical |" in text and "Mean ν̄" in text
    assert text.index("15min") < text.index("1h") < text.index("2h")  # the studies' order
    for name in ("cells.csv", "runs.csv", "long.png", "error_2h.png"):
        assert (tmp_path / name).stat().st_size > 0
