"""Fault row: the serial device vanishes for 2 s and returns.

The virtual PIC closes its pty and removes the stable symlink (as a USB adapter pulled out
does), then plugs a new pty in behind the same symlink. Expected: the PIC parks the servos
on its own watchdog while the host is gone; the link reconnects within 1 s of the device's
return (the longest configured reconnect backoff, 800 ms, plus the handshake; asserted as
that backoff plus ``tests.timing.SCHEDULING_MARGIN_S``); the first command after it starts
from where the servos are (no jump), every later one respects the slew limit; control
resumes; nothing saved is lost.
"""

from __future__ import annotations

import time
from typing import Any

import pytest

from alice.service.store import LoadStatus, NpzTableStore
from alice.servo.protocol import FaultCode, WatchdogState
from alice.servo.settings import ServoSettings
from tests.faults.conftest import (
    PicProcess,
    ServiceFactory,
    applied_frames,
    slew_violations,
    wait_until,
)
from tests.timing import bound_s

pytestmark = [pytest.mark.slow, pytest.mark.timeout(150)]

UNPLUG_S = 2.0
PIC_WATCHDOG_MS = 250
# from the device's return to a command applied: the next attempt comes within the longest
# configured backoff (the row's 1 s is that 800 ms plus the handshake on an idle machine)
RECONNECT_BOUND_S = bound_s(ServoSettings().reconnect_max_ms / 1e3)


def driven_since(pic: PicProcess, since_s: float) -> list[dict[str, Any]]:
    """Trace samples after ``since_s`` if the PIC has been applied commands, else []."""
    recent = [r for r in pic.trace() if r["t_s"] > since_s]
    ok = (
        len(recent) > 5
        and recent[-1]["fault"] == FaultCode.NONE
        and recent[-1]["watchdog"] == WatchdogState.ARMED
        and any(r["applied"] for r in recent)
    )
    return recent if ok else []


def away_from_park(pic: PicProcess) -> bool:
    """The newest applied command is more than twice the slew limit from park."""
    frames = applied_frames(pic.trace()[-10:])
    if not frames:
        return False
    limits = pic.latest()["limits"]
    pulses = frames[-1][1]
    return any(abs(p - lim[2]) > 2 * lim[3] for p, lim in zip(pulses, limits, strict=True))


def test_device_vanishes_for_2_s_and_returns(
    alice_service: ServiceFactory, pic: PicProcess
) -> None:
    service = alice_service(overrides={"servo": {"watchdog_ms": PIC_WATCHDOG_MS}})
    wait_until(lambda: driven_since(pic, time.monotonic() - 0.5), 20, "the PIC to be driven")
    wait_until(lambda: service.status()["steps_total"] > 20, 20, "control steps")

    # unplug while the camera is turned well away from park, so a jump would show
    wait_until(lambda: away_from_park(pic), 20, "the servos to be away from park")
    unplugged_at_s = time.monotonic()
    pic.command(f"unplug {UNPLUG_S:g}")
    back = wait_until(
        lambda: [r for r in pic.trace() if r["t_s"] > unplugged_at_s + 0.5 and r["plugged"]],
        UNPLUG_S + 10,
        "the device to come back",
    )
    returned_at_s = back[0]["t_s"]
    driven = wait_until(
        lambda: driven_since(pic, returned_at_s), 10, "the link to reconnect and drive the PIC"
    )
    records = pic.trace()
    down = [r for r in records if unplugged_at_s < r["t_s"] < returned_at_s]

    # the device really went away, for about the time asked
    assert down and not down[-1]["plugged"]
    assert returned_at_s - unplugged_at_s >= UNPLUG_S - 0.1

    # parked by the PIC watchdog while the host could not reach it
    park_us = [lim[2] for lim in down[-1]["limits"]]
    parked = [r for r in down if r["t_s"] > unplugged_at_s + bound_s(PIC_WATCHDOG_MS / 1e3)]
    assert parked, "no trace samples while unplugged"
    for record in parked:
        assert record["watchdog"] == WatchdogState.TRIPPED, record
        assert record["targets_us"] == park_us, record
        assert record["applied"] == []
    assert max(abs(p - q) for p, q in zip(down[-1]["positions_us"], park_us, strict=True)) < 1.0

    # reconnected within the bound: the first command applied after the return
    first = next(r for r in driven if r["applied"])
    reconnect_s = first["t_s"] - returned_at_s
    assert reconnect_s <= RECONNECT_BOUND_S, f"reconnected {reconnect_s:.3f} s after the return"

    # no jump: the first command starts from the parked servos, the rest respect the slew
    max_slew_us = [lim[3] for lim in first["limits"]]
    position_us = down[-1]["positions_us"]
    for channel, (pulse, pos, limit) in enumerate(
        zip(first["applied"][0], position_us, max_slew_us, strict=True)
    ):
        assert abs(pulse - pos) <= limit + 1, f"channel {channel} jumped {pos:.0f} → {pulse} µs"
    after = applied_frames([r for r in records if r["t_s"] >= first["t_s"]])
    assert not slew_violations(after, max_slew_us)

    # control resumes and the API shows the link up
    steps = service.status()["steps_total"]
    wait_until(lambda: service.status()["steps_total"] > steps + 20, 20, "control steps")
    link = service.health()["components"]["link"]
    assert link["ok"], link

    # nothing saved is lost
    steps_at_stop = service.status()["steps_total"]
    assert service.stop() == 0, service.logs()
    result = NpzTableStore(service.config["store"]["directory"]).load("rf_q_learning")
    assert result.status is LoadStatus.LOADED, result.reason
    assert result.tables is not None and result.tables.steps >= steps_at_stop
    print(f"reconnect {reconnect_s * 1e3:.0f} ms after the device returned")
