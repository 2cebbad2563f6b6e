"""Fault row: the PIC resets mid-run.

The virtual PIC reboots: default limits (pan/tilt ±500 µs around 1500, slew 10 µs) and
watchdog (250 ms), fault RESET latched, an unsolicited FAULT report. Expected: the host
notices (the latched fault), restarts the session with the handshake, re-sends its own
limits and watchdog, clears the fault and resumes control from where the servos are;
nothing saved is lost.
"""

from __future__ import annotations

import time
from typing import Any

import pytest

from alice.service.store import LoadStatus, NpzTableStore
from alice.servo.limits import ChannelLimits
from alice.servo.protocol import FaultCode
from tests.faults.conftest import (
    PicProcess,
    ServiceFactory,
    applied_frames,
    slew_violations,
    wait_until,
)

pytestmark = [pytest.mark.slow, pytest.mark.timeout(150)]

HOST_WATCHDOG_MS = 400  # not the PIC's default 250, so a re-sent value is visible
CONFIGURED = [
    [lim.min_pulse_us, lim.max_pulse_us, lim.park_pulse_us, lim.max_slew_us]
    for lim in ChannelLimits().in_order()
]


def configured_and_driven(record: dict[str, Any]) -> bool:
    return (
        record["limits"] == CONFIGURED
        and record["watchdog_ms"] == HOST_WATCHDOG_MS
        and record["fault"] == FaultCode.NONE
    )


def test_pic_reset_mid_run_is_detected_and_limits_resent(
    alice_service: ServiceFactory, pic: PicProcess
) -> None:
    service = alice_service(overrides={"servo": {"watchdog_ms": HOST_WATCHDOG_MS}})
    wait_until(
        lambda: [r for r in pic.trace()[-20:] if r["applied"] and configured_and_driven(r)],
        20,
        "the PIC to be configured and driven",
    )
    wait_until(lambda: service.status()["steps_total"] > 20, 20, "control steps")
    resets_before = pic.latest()["resets"]
    assert CONFIGURED != [[1000, 2000, 1500, 10]] * 5, "the test needs non-default limits"

    reset_at_s = time.monotonic()
    pic.command("reset")
    wait_until(
        lambda: [
            r
            for r in pic.trace()
            if r["t_s"] > reset_at_s and r["resets"] == resets_before + 1 and r["applied"]
        ],
        10,
        "commands applied after the reset",
    )
    # detected: the daemon logs the latched fault and restarts the session
    wait_until(lambda: "restarting the session" in service.logs(10**9), 5, "the log line")

    # control resumes
    steps = service.status()["steps_total"]
    wait_until(lambda: service.status()["steps_total"] > steps + 20, 20, "control steps")
    assert service.health()["components"]["link"]["ok"]
    records = pic.trace()

    # nothing was applied under the PIC's default limits: every sample after the reset with
    # commands applied shows the host's settings back. (The first sample with the new reset
    # count is left out: the frames it lists may have been applied just before the reset.)
    after_reset = [r for r in records if r["resets"] > resets_before]
    driven_after = [r for r in after_reset[1:] if r["applied"]]
    # 20 control steps later the PIC has applied commands for a while: the check has
    # samples to look at (≥ 5 of the trace's 10 ms samples)
    assert len(driven_after) >= 5, f"only {len(driven_after)} samples with commands applied"
    for record in driven_after:
        assert configured_and_driven(record), record
    resume_s = driven_after[0]["t_s"] - reset_at_s

    # no jump across the reset (the PIC keeps the positions; the host resyncs to them)
    max_slew_us = [lim[3] for lim in CONFIGURED]
    around = [r for r in records if r["t_s"] > reset_at_s - 1.0]
    assert not slew_violations(applied_frames(around), max_slew_us)

    # nothing saved is lost
    steps_at_stop = service.status()["steps_total"]
    assert service.stop() == 0, service.logs()
    result = NpzTableStore(service.config["store"]["directory"]).load("rf_q_learning")
    assert result.status is LoadStatus.LOADED, result.reason
    assert result.tables is not None and result.tables.steps >= steps_at_stop
    print(f"commands applied again {resume_s * 1e3:.0f} ms after the reset")
