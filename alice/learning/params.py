"""The learner's parameters (SPEC §2–§5) and the algorithm names: the paper's seven and
``predictive`` (not the paper's: a tracker that anticipates, ``alice.learning.predictive``).

Every interpretation the SPEC marks [I] is a field here with the SPEC's default, so the
experiments can report how much each choice matters. Validation errors name the field and
the allowed values (``alice.config.validate`` turns them into ``ConfigError``).
"""

from __future__ import annotations

from collections.abc import Mapping
from enum import IntEnum
from typing import Any, Literal

from pydantic import BaseModel, ConfigDict, Field, model_validator

from alice.config import validate
from alice.errors import ConfigError


class Algorithm(IntEnum):
    """The seven controllers of the paper and ``predictive``; ``name.lower()`` is the
    canonical name."""

    CLASSICAL = 0
    ACTOR_CRITIC = 1
    Q_LEARNING = 2
    SARSA = 3
    RF_ACTOR_CRITIC = 4
    RF_Q_LEARNING = 5
    RF_SARSA = 6
    PREDICTIVE = 7

    @property
    def learns(self) -> bool:
        """True for the tabular learners (tables, episodes, ν̄); classical and predictive
        have none."""
        return self not in (Algorithm.CLASSICAL, Algorithm.PREDICTIVE)

    @property
    def canonical(self) -> str:
        return self.name.lower()

    @property
    def rough_feedback(self) -> bool:
        """True for the RF variants, whose step size is (1 − ν̄)·α."""
        return self in _RF_BASE

    @property
    def base(self) -> Algorithm:
        """The update rule an algorithm uses: RF variants map to their base algorithm."""
        return _RF_BASE.get(self, self)


_RF_BASE = {
    Algorithm.RF_ACTOR_CRITIC: Algorithm.ACTOR_CRITIC,
    Algorithm.RF_Q_LEARNING: Algorithm.Q_LEARNING,
    Algorithm.RF_SARSA: Algorithm.SARSA,
}

ALGORITHM_NAMES: tuple[str, ...] = tuple(a.canonical for a in Algorithm)
PAPER_ALGORITHMS: tuple[Algorithm, ...] = tuple(
    a for a in Algorithm if a is not Algorithm.PREDICTIVE
)
"""The paper's seven: Table I, its claims and the sweeps are about these."""


def parse_algorithm(name: str | Algorithm) -> Algorithm:
    """``"rf_q_learning"`` → ``Algorithm.RF_Q_LEARNING``; anything else is a ``ConfigError``."""
    if isinstance(name, Algorithm):
        return name
    key = str(name).strip().lower().replace("-", "_")
    for algorithm in Algorithm:
        if algorithm.canonical == key:
            return algorithm
    raise ConfigError(
        f"algorithm: unknown algorithm {name!r}; allowed: {', '.join(ALGORITHM_NAMES)}"
    )


class LearningParams(BaseModel):
    """Parameters of one learner; defaults are the paper's values and the SPEC's [I] choices."""

    model_config = ConfigDict(frozen=True, extra="forbid")

    # SPEC §3 [P]: α = β = γ = ε = 0.1
    alpha: float = Field(default=0.1, ge=0.0, le=1.0, description="critic / Q step size α")
    beta: float = Field(default=0.1, ge=0.0, le=10.0, description="actor preference step size β")
    gamma: float = Field(default=0.1, ge=0.0, le=1.0, description="discount factor γ")
    epsilon: float = Field(default=0.1, ge=0.0, le=1.0, description="exploration rate ε")
    # SPEC §2: states and actions
    grid: Literal["deadband", "thirds"] = "deadband"
    deadband_px: float = Field(default=2.0, ge=0.0, le=1000.0, description="half-width δ of S4")
    image_width_px: int = Field(default=160, ge=3, le=10_000)
    image_height_px: int = Field(default=120, ge=3, le=10_000)
    max_move_steps: int = Field(default=11, ge=1, le=100, description="largest action, servo steps")
    include_zero: bool = False
    # SPEC §3 [I]
    ac_selection: Literal["softmax", "epsilon_greedy"] = "softmax"
    rf_scales_beta: bool = False
    # SPEC §4 [I]: ethogram and ν̄
    nu_variant: Literal["literal", "objects", "inclusion", "reference_sum", "reference_mean"] = (
        "literal"
    )
    probes: Literal["state_action_reward", "state_action"] = "state_action_reward"
    reward_bins: int = Field(default=10, ge=1, le=1000)
    threshold: Literal["episode_mean", "previous_mean", "fixed"] = "episode_mean"
    threshold_value: float = Field(default=0.5, ge=0.0, le=1.0)
    ethogram: Literal["every_k", "bernoulli", "first_n"] = "every_k"
    ethogram_k: int = Field(default=5, ge=1, le=1_000_000)
    ethogram_p: float = Field(default=0.2, ge=0.0, le=1.0)
    ethogram_n: int = Field(default=1000, ge=1, le=10_000_000)
    # Q-learning / sarsa table start (issue 22, mechanism c): "zero" is the paper's;
    # "optimistic" starts every Q at 1/(1 − γ), the largest return (actor-critic: unchanged)
    q_init: Literal["zero", "optimistic"] = "zero"
    # predictive (not the paper's; alice.learning.predictive): the target's steps are
    # predicted and the command aims where the target will be while the command acts
    predict_lead_ms: float = Field(
        default=10.0,
        ge=0.0,
        le=1000.0,
        description="from capture to the start of the span a command is aimed at; 10 ms is"
        " the best of 0-45 ms in the latency-matched model averaged over the PIC's refresh"
        " phase (docs/EXPERIMENTS.md)",
    )
    predict_hold_ms: float = Field(
        default=33.0, ge=0.0, le=1000.0, description="how long one command acts (frame period)"
    )
    target_period_ms: float = Field(
        default=50.0, gt=0.0, le=10_000.0, description="period of the target's steps"
    )
    predict_level_gain: float = Field(
        default=0.7, gt=0.0, le=1.0, description="weight of a new sighting in the target level"
    )
    predict_step_gain: float = Field(
        default=0.8, ge=0.0, le=1.0, description="weight of a step's surprise in the step size"
    )
    # issue 22 b, the paper's IsServoMoving()/WaitWhileAreMoving(): act on a frame only once
    # the servos have reached the last commanded setpoint (the loop decides; see
    # alice.sim.rig_timing — in the ideal model every move is done at once)
    wait_for_servos: bool = False
    # SPEC §5: episodes
    t_min: int = Field(default=5000, ge=1, le=100_000_000)
    t_max: int = Field(default=10000, ge=1, le=100_000_000)
    v_mode: Literal["max", "mean"] = "max"

    @model_validator(mode="after")
    def _episode_bounds(self) -> LearningParams:
        if self.t_max < self.t_min:
            raise ValueError(
                f"t_max ({self.t_max}) must be >= t_min ({self.t_min}); raise t_max or lower t_min"
            )
        return self

    @model_validator(mode="after")
    def _optimism_needs_discount(self) -> LearningParams:
        if self.q_init == "optimistic" and self.gamma >= 1.0:
            raise ValueError(
                "q_init = 'optimistic' starts Q at 1/(1 − gamma), which needs gamma < 1;"
                " lower gamma or use q_init = 'zero'"
            )
        return self

    @property
    def n_actions(self) -> int:
        """Width of the action dimension of the tables."""
        return self.max_move_steps + (1 if self.include_zero else 0)

    def updated(self, changes: Mapping[str, Any], source: str = "learning") -> LearningParams:
        """A validated copy with ``changes`` applied (unknown fields are errors)."""
        return load_params({**self.model_dump(), **dict(changes)}, source)


def load_params(data: Mapping[str, Any] | None = None, source: str = "learning") -> LearningParams:
    """Validated ``LearningParams`` from a mapping (e.g. a TOML table) or ``ConfigError``."""
    return validate(LearningParams, data or {}, source)
