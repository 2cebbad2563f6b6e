"""The health record the daemon publishes about once a second, built from the stages' counters.

``Robot.health()`` (what ``GET /health`` answers) says which component is ok; this adds each
component's counters — counts as integers, measurements as floats with the unit in the name —
and the two components only telemetry shows (``control``, ``runtime``). The camera's ``fps``
is measured here, over the time since the previous record.
"""

from __future__ import annotations

from dataclasses import asdict

from alice.service.heap_trim import HeapTrim
from alice.service.metrics import percentile
from alice.service.records import health_record
from alice.service.robot import Robot
from alice.telemetry.schema import ComponentStatus, HealthRecord

Counters = dict[str, int | float]


class HealthReport:
    """Makes one :class:`HealthRecord` per call; keeps what the camera's fps needs."""

    def __init__(self, robot: Robot) -> None:
        self._robot = robot
        parts = robot.parts
        self._last_frames = parts.camera.health().frames
        self._last_t_s = parts.clock.now_s()
        self._heap = HeapTrim()  # freed frame pages back to the kernel every 10 s (issue 24)

    def record(self) -> HealthRecord:
        p = self._robot.parts
        self._heap.maybe()
        now_s = p.clock.now_s()
        counters = {
            "camera": self._camera(now_s),
            "servo": dict(p.scheduler.stats.snapshot()),
            "link": {k: v for k, v in asdict(p.link.stats).items() if _is_number(v)},
            "coverage": {s.name.lower(): n for s, n in p.updater.counts.items()},
            "store": {
                "saves_failed": p.loop.saves_failed,
                **{
                    f"{name}_saved_age_s": round(now_s - t_s, 3)
                    for name, t_s in sorted(p.loop.saved_at_s.items())
                },
            },
        }
        extra = {"control": self._control(), "runtime": self._runtime()}
        uptime_s = self._robot.status().uptime_s
        return health_record(now_s, self._robot.health(), uptime_s, counters, extra)

    def _camera(self, now_s: float) -> Counters:
        cam = self._robot.parts.camera.health()
        elapsed_s = now_s - self._last_t_s
        fps = (cam.frames - self._last_frames) / elapsed_s if elapsed_s > 0 else 0.0
        self._last_frames, self._last_t_s = cam.frames, now_s
        return {
            "frames": cam.frames,
            "reopens": cam.reopen_count,
            "bad_frames": cam.bad_frames,
            "fps": round(max(fps, 0.0), 2),
        }

    def _control(self) -> ComponentStatus:
        p = self._robot.parts
        state = p.loop
        f2c = percentile(state.frame_to_command_ms, 99)
        counters: Counters = {"steps": p.bank.steps_total, "episodes": state.episodes_finished}
        if f2c is not None:
            counters["frame_to_command_p99_ms"] = f2c
        return ComponentStatus(
            ok=not state.paused,
            detail="parked" if state.paused else p.bank.active,
            counters=counters,
        )

    def _runtime(self) -> ComponentStatus:
        return ComponentStatus(
            ok=True,
            detail=f"{self._robot.parts.gc.frozen_objects} objects frozen after start-up",
            counters=self._robot.parts.gc.counters() | self._heap.counters(),
        )


def _is_number(value: object) -> bool:
    return isinstance(value, int | float) and not isinstance(value, bool)
