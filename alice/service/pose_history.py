"""Where the camera pointed at a given moment, estimated from the pulses sent to the PIC.

A frame shows the scene from where the camera was when it was *captured*; by the time the
target is located and a move decided, the servos may have moved on (≈ 50 ms from capture
to the servos acting, while frames come every 33 ms). A move is therefore added to the
pose at capture time, not to the newest setpoint — otherwise each frame would re-apply a
correction the previous one already commanded.

The daemon feeds the history with the pan/tilt pulses each servo cycle sends (the PIC
drives them from its next refresh). Hobby servos have no position feedback, and a servo
reaches a new pulse only at its own speed: 100 µs of slew at 6000 µs/s takes 17 ms. So the
history models the servo — from each pulse it moves toward the next at
``speed_steps_per_s`` per axis (:func:`follow`) — and :meth:`at` answers where that puts
the camera at the asked time. With no speed given the servo is taken as instant (the pulse
is the pose). How much this matters was measured on the rig replica (docs/EXPERIMENTS.md):
a base that trails the camera by a refresh makes classical tracking swing at the servo rate.
"""

from __future__ import annotations

import bisect
import math
from collections import deque

Pose = tuple[float, float]


def follow(position: float, target: float, max_travel: float) -> float:
    """Where a servo at ``position`` is after moving toward ``target`` by at most
    ``max_travel`` (≥ 0)."""
    if target > position:
        return min(target, position + max_travel)
    return max(target, position - max_travel)


class PoseHistory:
    """(time, pan, tilt) pulses in servo steps, in time order, and the servo they drive.

    ``at(t)`` is where the camera points at ``t``: the modelled servo position, moving since
    the newest pulse at or before ``t`` toward it at ``speed_steps_per_s``.
    """

    def __init__(self, horizon: int = 64, speed_steps_per_s: Pose | None = None) -> None:
        if speed_steps_per_s is not None and not all(
            v > 0 and math.isfinite(v) for v in speed_steps_per_s
        ):
            raise ValueError(f"servo speeds must be positive, got {speed_steps_per_s}")
        self._speed = speed_steps_per_s
        self._t_s: deque[float] = deque(maxlen=horizon)
        self._reported: deque[Pose] = deque(maxlen=horizon)
        self._servo: deque[Pose] = deque(maxlen=horizon)  # modelled position at each report

    def add(self, t_s: float, pan_steps: float, tilt_steps: float) -> None:
        """Append a report; one older than the newest is ignored (time only moves on)."""
        if self._t_s and t_s < self._t_s[-1]:
            return
        servo = (pan_steps, tilt_steps)
        if self._t_s and self._speed is not None:  # where the servo got to, heading for the last
            servo = self._model(len(self._t_s) - 1, t_s)
        self._t_s.append(t_s)
        self._reported.append((pan_steps, tilt_steps))
        self._servo.append(servo)

    def at(self, t_s: float) -> Pose | None:
        """The camera's pose at ``t_s`` (the oldest modelled one if ``t_s`` predates them
        all); None before the first report."""
        if not self._t_s:
            return None
        i = bisect.bisect_right(self._t_s, t_s) - 1
        if i < 0:
            return self._servo[0]
        return self._model(i, t_s)

    def _model(self, i: int, t_s: float) -> Pose:
        """The servo at ``t_s`` ≥ report ``i``'s time, heading for report ``i``."""
        target = self._reported[i]
        if self._speed is None:
            return target
        start = self._servo[i]
        dt_s = max(0.0, t_s - self._t_s[i])
        return (
            follow(start[0], target[0], self._speed[0] * dt_s),
            follow(start[1], target[1], self._speed[1] * dt_s),
        )

    def clear(self) -> None:
        self._t_s.clear()
        self._reported.clear()
        self._servo.clear()
