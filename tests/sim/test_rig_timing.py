"""The latency-matched model: a command acts only after decide, the host cycle, the PIC's
refresh; classical pays for that lag on the circle."""

from __future__ import annotations

import numpy as np
import pytest

from alice.experiments.engine import run_specs
from alice.experiments.table1 import plan_table1
from alice.learning.learner import BatchLearner
from alice.learning.params import Algorithm, LearningParams
from alice.sim.geometric import Worlds
from alice.sim.rig_timing import RigTiming, simulate_rig


class Watch(BatchLearner):
    """Classical tracking that records the pose at capture each frame shows."""

    seen: list[tuple[float, float]]

    def step(self, offset_px, poses_px=None, t_s=None):  # type: ignore[no-untyped-def]
        self.seen.append((round(1e3 * (t_s or 0.0), 2), float(poses_px[0, 0])))
        return super().step(offset_px, poses_px, t_s)


def _poses(timing: RigTiming, params: LearningParams | None = None) -> dict[float, float]:
    """A target that steps 10 px right at 50 ms and stays: the camera pose per frame."""
    targets = np.zeros((1, 21, 2))
    targets[0, 1:, 0] = 10.0
    worlds = Worlds(targets, np.zeros((1, 50, 2)), 50)
    learner = Watch([Algorithm.CLASSICAL], params or LearningParams(), [0])
    learner.seen = []
    simulate_rig(learner, worlds, timing, 1.0)
    return dict(learner.seen)


def test_a_command_acts_after_decide_the_host_cycle_and_the_pic_refresh() -> None:
    # the frame at 66.67 ms sees the step; ready 69.67, sent at 80, applied at the 90 refresh
    quick = _poses(RigTiming(decide_ms=3.0, pic_phase_ms=10.0))
    assert quick[66.67] == 0.0 and quick[100.0] == 10.0
    # ready only at 81.67: the cycle at 100 sends it, the refresh at 110 applies it
    slow = _poses(RigTiming(decide_ms=15.0, pic_phase_ms=10.0))
    assert slow[100.0] == 0.0 and slow[133.33] == 10.0


def test_the_servo_speed_limits_a_large_correction() -> None:
    timing = RigTiming(servo_px_per_refresh=4.0)
    poses = _poses(timing)
    assert poses[100.0] == 4.0  # one refresh (at 90 ms) of 4 px
    assert poses[133.33] == 10.0  # refreshes at 110 and 130: there, capped at the setpoint


def test_waiting_for_the_servos_skips_the_frames_taken_while_they_move() -> None:
    timing = RigTiming(servo_px_per_refresh=4.0)
    eager = _poses(timing)
    patient = _poses(timing, LearningParams(wait_for_servos=True))
    assert 100.0 in eager and 100.0 not in patient  # 4 of 10 px done at 100 ms: wait
    assert patient[133.33] == 10.0  # arrived: act again
    assert set(patient) < set(eager)


def test_waiting_needs_one_run_per_batch() -> None:
    worlds = Worlds(np.zeros((2, 21, 2)), np.zeros((2, 50, 2)), 50)
    learner = BatchLearner([Algorithm.CLASSICAL] * 2, LearningParams(wait_for_servos=True), [0, 1])
    with pytest.raises(ValueError, match="one run per batch"):
        simulate_rig(learner, worlds, RigTiming(), 1.0)


def test_classical_pays_for_the_lag_on_the_circle() -> None:
    ideal = run_specs(plan_table1([0], None, [Algorithm.CLASSICAL], ["5min"], duration_s=10.0))
    rig = run_specs(
        plan_table1([0], None, [Algorithm.CLASSICAL], ["5min"], timing=RigTiming(), duration_s=10.0)
    )
    assert ideal[0].rms_px == pytest.approx(3.8, abs=0.05)
    assert rig[0].rms_px > ideal[0].rms_px + 1.0


def test_bad_timing_is_refused() -> None:
    with pytest.raises(ValueError, match="phases"):
        RigTiming(pic_phase_ms=25.0)


class Blind(BatchLearner):
    """The daemon today: the controller gets the offset and the capture time, no pose."""

    def step(self, offset_px, poses_px=None, t_s=None):  # type: ignore[no-untyped-def]
        return super().step(offset_px, None, t_s)


def _circle_rms(learner_type: type[BatchLearner], algorithm: Algorithm) -> float:
    from alice.experiments.table1 import COLUMNS
    from alice.sim.geometric import build_worlds

    scenario = COLUMNS["5min"]
    worlds = build_worlds([scenario], [0])
    learner = learner_type([algorithm], LearningParams(), [0])
    (outcome,) = simulate_rig(learner, worlds, RigTiming(), 20.0)
    return outcome.rms_px


def test_without_the_pose_predictive_still_anticipates_from_its_own_setpoints() -> None:
    classical = _circle_rms(BatchLearner, Algorithm.CLASSICAL)
    with_pose = _circle_rms(BatchLearner, Algorithm.PREDICTIVE)
    blind = _circle_rms(Blind, Algorithm.PREDICTIVE)
    assert with_pose < 2.5 < classical
    assert blind < classical - 1.0  # SetpointPoses stands in for the pose at capture


def _classical_circle_at(pic_phase_ms: float) -> float:
    from alice.experiments.table1 import COLUMNS
    from alice.sim.geometric import build_worlds

    worlds = build_worlds([COLUMNS["5min"]], [0])
    learner = BatchLearner([Algorithm.CLASSICAL], LearningParams(), [0])
    (outcome,) = simulate_rig(learner, worlds, RigTiming(pic_phase_ms=pic_phase_ms), 20.0)
    return outcome.rms_px


def test_the_truth_grid_is_dense_so_the_score_does_not_alias_with_the_pic_refresh() -> None:
    # On a 20 ms truth grid (samples at 5 ms) moving the PIC's refresh from 5 to 6 ms, past
    # the samples, jumped classical's circle score 3.80 → 5.37 px; the 4 ms grid (five
    # samples a cycle) leaves a fifth of that step (4.49 → 4.80; the model's servo jumps at
    # each refresh, the virtual PIC's slews).
    assert abs(_classical_circle_at(5.0) - _classical_circle_at(6.0)) < 0.5
    with pytest.raises(ValueError, match="divide"):
        RigTiming(truth_period_ms=3.0)
