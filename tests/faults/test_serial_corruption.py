"""Fault row: 1 % of the serial bytes are corrupted for 30 s.

The virtual PIC flips one random bit in 1 % of the bytes in both directions (host → PIC
and PIC → host). Expected: the bad frames are counted (by the PIC's decoder, reported in
its STATUS, and by the host's); no corrupted command is ever applied (every applied
SET_TARGETS is one the host could have sent: within its limits, within its slew limit of
the previous one, the unused channels unchanged); the 20 ms loop keeps its cycle (the frames
lost are the ones hit, and the PIC's watchdog — 250 ms + ``tests.timing.SCHEDULING_MARGIN_S``
here — never trips; the cycle rate is ``benchmarks/bench_faults.py``'s figure); control
goes on; nothing saved is lost.

``ALICE_FAULT_CORRUPT_S`` sets the duration (default 30 s, the row's figure; CI uses it).
"""

from __future__ import annotations

import os
import time

import pytest

from alice.service.store import LoadStatus, NpzTableStore
from alice.servo.protocol import Channel, FaultCode, WatchdogState
from alice.servo.settings import ServoSettings
from tests.faults.conftest import (
    PicProcess,
    ServiceFactory,
    applied_frames,
    slew_violations,
    wait_until,
)
from tests.timing import bound_s

CORRUPT_S = float(os.environ.get("ALICE_FAULT_CORRUPT_S", "30"))
PERIOD_S = 0.020
BASELINE_S = 10.0
# The PIC's watchdog stands for "no valid frame for this long": the default 250 ms plus the
# scheduling margin, so a host or PIC process held off the CPU on a loaded machine is not
# taken for a corruption stall (37 frames in a row would have to be hit; at 1 % of the bytes
# about one frame in six is)
WATCHDOG_MS = round(bound_s(ServoSettings().watchdog_ms / 1e3) * 1e3)
pytestmark = [pytest.mark.slow, pytest.mark.timeout(150 + 2 * CORRUPT_S)]


def test_one_percent_byte_corruption(alice_service: ServiceFactory, pic: PicProcess) -> None:
    service = alice_service(overrides={"servo": {"watchdog_ms": WATCHDOG_MS}})
    wait_until(
        lambda: [r for r in pic.trace()[-20:] if r["applied"] and r["fault"] == 0],
        20,
        "the PIC to be driven",
    )
    wait_until(lambda: service.status()["steps_total"] > 20, 20, "control steps")
    # the same loop without corruption first: the machine's own missed windows, for the doc
    baseline = service.metrics()
    baseline_s = time.monotonic()
    time.sleep(BASELINE_S)
    before = pic.latest()
    metrics_before = service.metrics()
    baseline_missed = (
        metrics_before["alice_servo_missed_windows_total"]
        - baseline["alice_servo_missed_windows_total"]
    )
    baseline_windows = (time.monotonic() - baseline_s) / PERIOD_S
    steps_before = service.status()["steps_total"]

    started_s = time.monotonic()
    pic.command("corrupt 0.01")
    deadline_s = started_s + CORRUPT_S
    while time.monotonic() < deadline_s:  # the service stays up and answers throughout
        time.sleep(min(2.0, max(0.0, deadline_s - time.monotonic())))
        assert service.proc is not None and service.proc.poll() is None, service.logs()
    pic.command("corrupt 0")
    ended_s = time.monotonic()
    metrics_after = service.metrics()
    window = [r for r in pic.trace() if before["t_s"] < r["t_s"] < ended_s]
    after = window[-1]
    window_corrupt = [r for r in window if r["t_s"] > started_s]

    # bad frames were counted, and the loss is real: fewer frames applied than sent
    crc_errors = after["crc_errors"] - before["crc_errors"]
    cycles = metrics_after["alice_servo_cycles_total"] - metrics_before["alice_servo_cycles_total"]
    applied = after["frames_applied"] - before["frames_applied"]
    assert crc_errors >= CORRUPT_S, f"only {crc_errors} CRC errors counted by the PIC"
    assert applied < 0.97 * cycles, f"{applied} of {cycles} frames applied: no loss?"
    # …and only the loss of the frames hit: at 1 % of the bytes about 85 % arrive intact
    # (a count ratio, not a speed: a host that stalled or dropped good frames after bad bytes
    # would apply far fewer)
    assert applied > 0.7 * cycles, f"{applied} of {cycles} frames applied: more lost than hit"
    host_bad = metrics_after.get("alice_link_rx_crc_errors_total", 0.0) - metrics_before.get(
        "alice_link_rx_crc_errors_total", 0.0
    )
    assert host_bad >= CORRUPT_S / 2, f"only {host_bad} bad frames counted by the host"

    # no wrong servo command was applied
    limits = after["limits"]
    frames = applied_frames(window)
    assert len(frames) == applied, "the trace missed applied frames"
    for t_s, pulses in frames:
        for channel, (pulse, (lo, hi, park, _)) in enumerate(zip(pulses, limits, strict=True)):
            assert lo <= pulse <= hi, f"channel {channel} got {pulse} µs at {t_s:.3f}"
            if channel >= Channel.GRIP_LEFT:  # nobody moves the grips or the drive here
                assert pulse == park, f"channel {channel} got {pulse} µs at {t_s:.3f}"
    assert not slew_violations(frames, [lim[3] for lim in limits])

    # the loop kept its cycle
    expected_cycles = (ended_s - started_s) / PERIOD_S
    missed = (
        metrics_after["alice_servo_missed_windows_total"]
        - metrics_before["alice_servo_missed_windows_total"]
    )
    # (cycles and missed windows against the windows of the wall-clock time are a speed on a
    # shared machine: printed below, measured by benchmarks/bench_faults.py. The behaviour:
    # the PIC never went its watchdog time, WATCHDOG_MS, without a valid frame from the host)
    assert cycles > 0
    assert all(r["watchdog"] == WatchdogState.ARMED for r in window_corrupt), "watchdog tripped"
    assert all(r["fault"] == FaultCode.NONE for r in window_corrupt), "a fault was latched"

    # control goes on (and went on during the corruption)
    steps_mid = service.status()["steps_total"]
    assert steps_mid > steps_before + 20  # control went on during the corruption
    wait_until(lambda: service.status()["steps_total"] > steps_mid + 20, 20, "control steps")
    assert service.health()["components"]["link"]["ok"]

    # nothing saved is lost
    steps_at_stop = service.status()["steps_total"]
    assert service.stop() == 0, service.logs()
    result = NpzTableStore(service.config["store"]["directory"]).load("rf_q_learning")
    assert result.status is LoadStatus.LOADED, result.reason
    assert result.tables is not None and result.tables.steps >= steps_at_stop
    print(
        f"{CORRUPT_S:g} s: {crc_errors} CRC errors at the PIC, {host_bad:.0f} at the host, "
        f"{applied} of {cycles:.0f} frames applied, {missed:.0f} of {expected_cycles:.0f} "
        f"windows missed (without corruption just before: {baseline_missed:.0f} of "
        f"{baseline_windows:.0f})"
    )
