"""The pose-at-capture estimate: reported pulses, and the servo that trails them."""

from __future__ import annotations

import itertools

import pytest
from hypothesis import given
from hypothesis import strategies as st

from alice.service.pose_history import PoseHistory, follow

SPEED = 1000.0  # steps per second on both axes: 20 steps per 20 ms refresh


def test_follow_moves_toward_the_target_by_at_most_the_travel() -> None:
    assert follow(0.0, 10.0, 4.0) == 4.0
    assert follow(0.0, -10.0, 4.0) == -4.0
    assert follow(0.0, 3.0, 4.0) == 3.0  # arrives, does not pass
    assert follow(5.0, 5.0, 4.0) == 5.0


def test_a_servo_reaches_a_new_pulse_at_its_own_speed() -> None:
    poses = PoseHistory(speed_steps_per_s=(SPEED, SPEED / 2))
    poses.add(1.00, 0.0, 0.0)
    poses.add(1.02, 30.0, 30.0)  # the PIC now drives +30 steps on both axes
    assert poses.at(1.02) == pytest.approx((0.0, 0.0))  # the servo has not moved yet
    assert poses.at(1.03) == pytest.approx((10.0, 5.0))  # 10 ms at 1000 / 500 steps/s
    assert poses.at(1.05) == pytest.approx((30.0, 15.0))  # pan arrived; tilt halfway
    poses.add(1.06, 30.0, 30.0)
    # where the servo was when the report came is carried on: tilt still on its way
    assert poses.at(1.06) == pytest.approx((30.0, 20.0))
    assert poses.at(1.08) == pytest.approx((30.0, 30.0))


def test_between_reports_the_servo_heads_for_the_older_one() -> None:
    poses = PoseHistory(speed_steps_per_s=(SPEED, SPEED))
    poses.add(0.0, 0.0, 0.0)
    poses.add(0.1, 50.0, 0.0)  # long before the next report: the servo gets there
    poses.add(0.2, -50.0, 0.0)
    assert poses.at(0.15) == pytest.approx((50.0, 0.0))
    assert poses.at(0.25) == pytest.approx((0.0, 0.0))  # 50 ms back toward −50
    assert poses.at(-1.0) == (0.0, 0.0)  # before every report: the oldest


def test_without_a_speed_the_reported_pulse_is_the_pose() -> None:
    poses = PoseHistory(horizon=3)
    assert poses.at(1.0) is None
    poses.add(1.0, 10.0, -1.0)
    poses.add(1.02, 12.0, -2.0)
    poses.add(1.01, 99.0, 99.0)  # out of order: ignored
    poses.add(1.04, 15.0, -3.0)
    assert poses.at(1.03) == (12.0, -2.0)  # newest at or before
    assert poses.at(1.04) == (15.0, -3.0)
    assert poses.at(0.5) == (10.0, -1.0)  # older than all: the oldest
    poses.add(1.06, 16.0, -4.0)  # horizon 3 drops (1.0, ...)
    assert poses.at(0.5) == (12.0, -2.0)


@pytest.mark.parametrize("speed", [(0.0, 1.0), (1.0, -2.0), (float("inf"), 1.0)])
def test_speeds_must_be_positive_and_finite(speed: tuple[float, float]) -> None:
    with pytest.raises(ValueError, match="positive"):
        PoseHistory(speed_steps_per_s=speed)


reports = st.lists(
    st.tuples(
        st.floats(0.001, 0.05),  # time since the previous report, s
        st.floats(-200.0, 200.0),
        st.floats(-200.0, 200.0),
    ),
    min_size=1,
    max_size=30,
)


@given(reports, st.floats(0.0, 0.1), st.floats(10.0, 5000.0))
def test_the_modelled_servo_never_outruns_its_speed_or_passes_the_pulses(
    steps: list[tuple[float, float, float]], after_s: float, speed: float
) -> None:
    poses = PoseHistory(horizon=64, speed_steps_per_s=(speed, speed))
    t_s = 0.0
    seen: list[tuple[float, float]] = []
    for dt_s, pan, tilt in steps:
        t_s += dt_s
        poses.add(t_s, pan, tilt)
        seen.append((pan, tilt))
    previous = poses.at(0.0)
    assert previous == seen[0]
    grid = [i * 0.002 for i in range(int((t_s + after_s) / 0.002) + 1)]
    for a, b in itertools.pairwise(grid):
        pa, pb = poses.at(a), poses.at(b)
        assert pa is not None and pb is not None
        for axis in (0, 1):
            assert abs(pb[axis] - pa[axis]) <= speed * (b - a) + 1e-9
            lo = min(p[axis] for p in seen)
            hi = max(p[axis] for p in seen)
            assert lo - 1e-9 <= pb[axis] <= hi + 1e-9
