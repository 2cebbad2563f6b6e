"""The claims check on made-up per-seed numbers whose verdicts are known."""

from __future__ import annotations

import numpy as np

from alice.experiments.claims import CLAIMS, Comparison, check_claim, check_claims, compare
from alice.learning.params import Algorithm

A = Algorithm
SEEDS = 10


def _cells(base: dict[tuple[Algorithm, str], float], spread: float = 0.05) -> dict:  # type: ignore[type-arg]
    rng = np.random.default_rng(0)
    noise = rng.normal(0, spread, SEEDS)  # shared per seed: paired designs see it cancel
    return {cell: value + noise + rng.normal(0, spread / 5, SEEDS) for cell, value in base.items()}


def _claim(key: str):  # type: ignore[no-untyped-def]
    return next(c for c in CLAIMS if c.key == key)


def test_a_clear_paired_difference_holds_and_a_reversed_one_does_not() -> None:
    holds = _cells({(A.RF_Q_LEARNING, "5min"): 3.0, (A.Q_LEARNING, "5min"): 3.5})
    result = check_claim(_claim("5min-rfq-below-q"), holds)
    assert result is not None and result.verdict == "holds"
    assert result.weakest.paired and result.weakest.diff_px > 0.4
    assert result.weakest.p_value < 1e-6
    reversed_ = _cells({(A.RF_Q_LEARNING, "5min"): 3.5, (A.Q_LEARNING, "5min"): 3.0})
    result = check_claim(_claim("5min-rfq-below-q"), reversed_)
    assert result is not None and result.verdict == "does not hold"


def test_a_difference_lost_in_the_spread_is_inconclusive() -> None:
    rng = np.random.default_rng(5)
    cells = {
        (A.RF_SARSA, "5min"): 3.0 + rng.normal(0, 1.0, SEEDS),
        (A.SARSA, "5min"): 3.0 + rng.normal(0, 1.0, SEEDS),
    }
    sarsa = cells[(A.SARSA, "5min")]
    cells[(A.SARSA, "5min")] = sarsa - sarsa.mean() + cells[(A.RF_SARSA, "5min")].mean() + 0.2
    result = check_claim(_claim("5min-rfsarsa-below-sarsa"), cells)
    assert result is not None and result.verdict == "inconclusive"


def test_a_compound_claim_needs_every_comparison() -> None:
    values = {(a, "noise"): 3.5 for a in Algorithm}
    values[(A.CLASSICAL, "noise")] = 4.0
    assert check_claim(_claim("noise-classical-worst"), _cells(values)).verdict == "holds"  # type: ignore[union-attr]
    values[(A.SARSA, "noise")] = 4.2  # one learner worse than classical breaks it
    result = check_claim(_claim("noise-classical-worst"), _cells(values))
    assert result is not None and result.verdict == "does not hold"
    assert result.weakest.comparison.left == (A.SARSA, "noise")


def test_the_band_of_a_sized_claim_is_checked() -> None:
    cells = _cells({(A.RF_ACTOR_CRITIC, "1min"): 3.0, (A.ACTOR_CRITIC, "1min"): 4.0})
    result = check_claim(_claim("1min-rfac-below-ac"), cells)  # 1 px gap, claim says 0.1–0.2
    assert result is not None and result.verdict == "does not hold"
    cells = _cells({(A.RF_ACTOR_CRITIC, "1min"): 3.0, (A.ACTOR_CRITIC, "1min"): 3.15})
    assert check_claim(_claim("1min-rfac-below-ac"), cells).verdict == "holds"  # type: ignore[union-attr]


def test_a_tiny_exact_gap_is_not_material() -> None:
    # deterministic runs (no spread) 0.002 px apart: "significant", but not a difference
    cells = {(A.CLASSICAL, "1min"): np.full(5, 3.800), (A.CLASSICAL, "5min"): np.full(5, 3.802)}
    result = check_claim(_claim("5min-classical-worse-than-1min"), cells)
    assert result is not None and result.verdict == "does not hold"
    assert result.weakest.p_value == 0.0


def test_cross_column_comparisons_are_unpaired_and_zero_spread_is_handled() -> None:
    cells = {(A.CLASSICAL, "1min"): np.full(5, 3.8), (A.CLASSICAL, "5min"): np.full(5, 3.8)}
    result = compare(Comparison((A.CLASSICAL, "1min"), (A.CLASSICAL, "5min")), cells)
    assert not result.paired and result.p_value == 1.0 and result.diff_px == 0.0


def test_claims_whose_cells_were_not_run_are_skipped() -> None:
    cells = _cells({(A.RF_Q_LEARNING, "5min"): 3.0, (A.Q_LEARNING, "5min"): 3.5})
    keys = [r.claim.key for r in check_claims(cells)]
    assert keys == ["5min-rfq-below-q"]


def test_every_spec_claim_is_listed() -> None:
    assert len(CLAIMS) == 17 + 5  # SPEC §6's claims, and five rankings among learners only
    assert len({c.key for c in CLAIMS}) == len(CLAIMS)
