"""Fault row: the host loop stalls (SIGSTOP).

Expected: the PIC (its own process) parks the servos on its watchdog; systemd's watchdog
would fire because ``WATCHDOG=1`` pings stop for longer than ``WATCHDOG_USEC``; after
SIGCONT the pings resume, the link clears the fault and control resumes; nothing saved is
lost (SIGTERM afterwards saves tables that load, no fewer steps than before the stall).
"""

from __future__ import annotations

import signal
import time
from pathlib import Path

import pytest

from alice.service.store import LoadStatus, NpzTableStore
from alice.servo.protocol import FaultCode, WatchdogState
from tests.faults.conftest import NotifySocket, PicProcess, ServiceFactory, wait_until
from tests.timing import SCHEDULING_MARGIN_S, bound_s

pytestmark = [pytest.mark.slow, pytest.mark.timeout(150)]

WATCHDOG_USEC = 1_000_000  # systemd would kill after 1 s without WATCHDOG=1
STALL_S = 2.5
PIC_WATCHDOG_MS = 250
# a ping sent just before the stop may reach our reader thread this much later
IN_FLIGHT_S = SCHEDULING_MARGIN_S


def tracking(pic: PicProcess, since_s: float) -> bool:
    """The PIC applied fresh SET_TARGETS after ``since_s`` with no fault latched."""
    recent = [r for r in pic.trace() if r["t_s"] > since_s]
    return (
        len(recent) > 5
        and recent[-1]["fault"] == FaultCode.NONE
        and recent[-1]["watchdog"] == WatchdogState.ARMED
        and recent[-1]["frames_applied"] > recent[0]["frames_applied"]
    )


def test_sigstop_parks_servos_and_stops_watchdog_pings(
    alice_service: ServiceFactory, pic: PicProcess, notify_socket: NotifySocket, tmp_path: Path
) -> None:
    service = alice_service(
        env={"NOTIFY_SOCKET": str(notify_socket.path), "WATCHDOG_USEC": str(WATCHDOG_USEC)},
        overrides={"servo": {"watchdog_ms": PIC_WATCHDOG_MS}},
    )
    wait_until(lambda: tracking(pic, time.monotonic() - 0.5), 20, "the PIC to be driven")
    wait_until(lambda: service.status()["steps_total"] > 20, 20, "control steps")
    steps_before = service.status()["steps_total"]
    wait_until(lambda: len(notify_socket.times_of("WATCHDOG=1")) >= 2, 10, "WATCHDOG=1 pings")

    service.signal(signal.SIGSTOP)
    stopped_at_s = time.monotonic()
    time.sleep(STALL_S)
    resumed_at_s = time.monotonic()
    stalled = [r for r in pic.trace() if stopped_at_s <= r["t_s"] <= resumed_at_s]
    service.signal(signal.SIGCONT)

    # the PIC parked on its own: watchdog tripped, fault latched, targets at park
    park_us = [lim[2] for lim in stalled[-1]["limits"]]
    deadline_s = stopped_at_s + bound_s(PIC_WATCHDOG_MS / 1e3)
    late = [r for r in stalled if r["t_s"] > deadline_s]
    assert late, "no PIC trace samples during the stall"
    for record in late:
        assert record["watchdog"] == WatchdogState.TRIPPED, record
        assert record["fault"] == FaultCode.WATCHDOG, record
        assert record["targets_us"] == park_us, record
        assert record["applied"] == [], "a servo command was applied while the host was stopped"
    assert max(abs(p - q) for p, q in zip(late[-1]["positions_us"], park_us, strict=True)) < 1.0

    # no keep-alive while stopped, for longer than systemd's timeout: it would fire
    pings = notify_socket.times_of("WATCHDOG=1")
    settled_s = stopped_at_s + IN_FLIGHT_S
    before = [t for t in pings if t < settled_s]
    after = [t for t in pings if t > settled_s]
    assert before, "no WATCHDOG=1 before the stall"
    assert not [t for t in after if t < resumed_at_s], "a WATCHDOG=1 ping arrived while stopped"
    wait_until(
        lambda: [t for t in notify_socket.times_of("WATCHDOG=1") if t > resumed_at_s],
        15,
        "WATCHDOG=1 pings to resume after SIGCONT",
    )
    first_after = min(t for t in notify_socket.times_of("WATCHDOG=1") if t > resumed_at_s)
    assert first_after - max(before) > WATCHDOG_USEC / 1e6

    # control resumes: the link clears the latched fault and the PIC is driven again
    wait_until(lambda: tracking(pic, time.monotonic() - 0.5), 20, "the PIC to be driven again")
    wait_until(lambda: service.status()["steps_total"] > steps_before + 20, 20, "control steps")

    tripped_s = min(r["t_s"] for r in stalled if r["watchdog"] == WatchdogState.TRIPPED)
    driven_again_s = min(r["t_s"] for r in pic.trace() if r["t_s"] > resumed_at_s and r["applied"])

    # nothing saved is lost
    steps_at_stop = service.status()["steps_total"]
    assert service.stop() == 0, service.logs()
    result = NpzTableStore(service.config["store"]["directory"]).load("rf_q_learning")
    assert result.status is LoadStatus.LOADED, result.reason
    assert result.tables is not None and result.tables.steps >= steps_at_stop
    print(
        f"PIC parked {(tripped_s - stopped_at_s) * 1e3:.0f} ms after SIGSTOP; no WATCHDOG=1 for "
        f"{first_after - max(before):.2f} s; pings back "
        f"{(first_after - resumed_at_s) * 1e3:.0f} ms "
        f"and commands applied {(driven_again_s - resumed_at_s) * 1e3:.0f} ms after SIGCONT"
    )
