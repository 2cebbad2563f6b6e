"""The robot's Prometheus metrics (``GET /metrics``), read from the stages' counters."""

from __future__ import annotations

from collections.abc import Sequence
from typing import TYPE_CHECKING

import numpy as np

from alice.control import Metric, MetricKind
from alice.servo.scheduler import LATENESS_BUCKETS_MS

if TYPE_CHECKING:
    from alice.service.robot import RobotParts


def percentile(values: Sequence[float], q: float) -> float | None:
    """Nearest-rank percentile (q in [0, 100]) or None for no values."""
    if not values:
        return None
    return float(np.percentile(np.asarray(values), q, method="inverted_cdf"))


def robot_metrics(p: RobotParts) -> list[Metric]:
    """Every sample the daemon reports (``p``: the robot's parts); the API adds ``alice_api_*``."""
    sched = p.scheduler.stats
    counter, gauge = MetricKind.COUNTER, MetricKind.GAUGE
    out = [
        Metric("alice_steps_total", "controller steps since start", counter, p.bank.steps_total),
        Metric("alice_episodes_total", "episodes finished", counter, p.loop.episodes_finished),
        Metric("alice_frames_located_total", "frames located", counter, p.loop.frames_located),
        Metric(
            "alice_frames_dropped_total",
            "camera frames never located (a newer frame replaced them before the camera handed"
            " them on or the locate thread took them)",
            counter,
            p.loop.frames_dropped_capture + p.loop.frames_dropped_locate,
        ),
        Metric("alice_servo_cycles_total", "servo cycles run", counter, sched.cycles),
        Metric(
            "alice_servo_missed_windows_total",
            "servo windows missed",
            counter,
            sched.missed_windows,
        ),
        Metric(
            "alice_servo_lateness_p99_ms",
            "servo cycle lateness p99 (recent)",
            gauge,
            sched.lateness_percentile_s(99) * 1e3,
        ),
        Metric(
            "alice_servo_lateness_max_ms",
            "latest servo cycle since start",
            gauge,
            sched.max_lateness_s * 1e3,
        ),
        Metric(
            "alice_link_rx_crc_errors_total",
            "frames from the PIC rejected by their CRC",
            counter,
            p.link.stats.rx_crc_errors,
        ),
        Metric(
            "alice_link_rx_malformed_total",
            "frames from the PIC with a good CRC but a bad payload",
            counter,
            p.link.stats.rx_malformed,
        ),
        Metric(
            "alice_store_save_failures_total",
            "table saves that failed (disk full, read-only, permissions)",
            counter,
            p.loop.saves_failed,
        ),
        Metric("alice_nu_bar", "average rough coverage in use", gauge, p.bank.learner.nu_bar),
        Metric("alice_alpha_eff", "effective step size", gauge, p.bank.learner.alpha_eff),
        Metric(
            "alice_coverage_worker_restarts_total",
            "coverage worker replacements",
            counter,
            p.pool.restarts,
        ),
    ]
    for bound_ms, n in zip(LATENESS_BUCKETS_MS, sched.lateness_le, strict=True):
        out.append(
            Metric(
                "alice_servo_lateness_bucket_total",
                "servo cycles whose lateness was at most le_ms (cumulative histogram)",
                counter,
                n,
                {"le_ms": f"{bound_ms:g}"},
            )
        )
    for status, n in p.updater.counts.items():
        out.append(
            Metric(
                "alice_coverage_updates_total",
                "coverage updates by outcome",
                counter,
                n,
                {"outcome": status.name.lower()},
            )
        )
    for generation, n in p.gc.collections.items():
        labels = {"generation": str(generation)}
        out.append(Metric("alice_gc_collections_total", "GC collections", counter, n, labels))
        out.append(
            Metric(
                "alice_gc_pause_max_ms",
                "longest GC pause (stops the event loop)",
                gauge,
                p.gc.max_ms[generation],
                labels,
            )
        )
    latency = percentile(p.loop.frame_to_command_ms, 99)
    if latency is not None:
        out.append(
            Metric("alice_frame_to_command_p99_ms", "capture to servo command p99", gauge, latency)
        )
    return out
