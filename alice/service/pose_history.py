"""Where the camera pointed at a given moment: a short history of reported servo positions.

A frame shows the scene from where the camera was when it was *captured*; by the time the
target is located and a move decided, the servos may have moved on (≈ 50 ms from capture
to the servos acting, while frames come every 33 ms). A move is therefore added to the
pose at capture time, not to the newest setpoint — otherwise each frame would re-apply a
correction the previous one already commanded.
"""

from __future__ import annotations

import bisect
from collections import deque


class PoseHistory:
    """(time, pan, tilt) samples in time order; ``at(t)`` is the newest sample at or before t."""

    def __init__(self, horizon: int = 64) -> None:
        self._t_s: deque[float] = deque(maxlen=horizon)
        self._pose: deque[tuple[float, float]] = deque(maxlen=horizon)

    def add(self, t_s: float, pan_steps: float, tilt_steps: float) -> None:
        """Append a sample; one older than the newest is ignored (time only moves on)."""
        if self._t_s and t_s < self._t_s[-1]:
            return
        self._t_s.append(t_s)
        self._pose.append((pan_steps, tilt_steps))

    def at(self, t_s: float) -> tuple[float, float] | None:
        """The pose at ``t_s`` (the oldest one if ``t_s`` predates them all); None if empty."""
        if not self._t_s:
            return None
        i = bisect.bisect_right(self._t_s, t_s) - 1
        return self._pose[max(i, 0)]

    def clear(self) -> None:
        self._t_s.clear()
        self._pose.clear()
