"""SerialLink's per-cycle send path without a port: what it refuses to queue, and the
link checks that ride on it."""

from __future__ import annotations

from pathlib import Path

from alice.clock import ManualClock
from alice.servo.serial_link import SerialLink, _device_identity, _Port
from alice.servo.settings import ServoSettings


class CongestedTransport:
    """A transport whose previous bytes have not left yet (the device stopped reading)."""

    def __init__(self, buffered: int) -> None:
        self.buffered = buffered
        self.written: list[bytes] = []

    def get_write_buffer_size(self) -> int:
        return self.buffered

    def is_closing(self) -> bool:
        return False

    def write(self, data: bytes) -> None:
        self.written.append(data)


def _link_with(
    transport: CongestedTransport, device: str = "/dev/null", clock: ManualClock | None = None
) -> SerialLink:
    link = SerialLink(ServoSettings(device=device), clock)
    link._transport = transport  # type: ignore[assignment]
    # as if a session were up: an open port on the device the path points at
    link._port, link._opened_identity = _Port(link), _device_identity(device)
    link._ready = True
    return link


def test_no_session_sends_nothing() -> None:
    link = SerialLink(ServoSettings(device="/dev/null"))
    assert link.send_cycle((1500,) * 5, 1) is False
    assert link.stats.tx_frames == 0


def test_a_congested_port_skips_the_cycle_instead_of_queueing_old_targets() -> None:
    busy = CongestedTransport(buffered=24)
    link = _link_with(busy)
    assert link.send_cycle((1500,) * 5, 1) is False
    assert busy.written == [] and link.stats.cycles_skipped_busy == 1


def test_a_free_port_gets_one_set_targets_and_one_heartbeat() -> None:
    free = CongestedTransport(buffered=0)
    link = _link_with(free)
    assert link.send_cycle((1500, 1600, 1000, 2000, 1500), 7) is True
    assert len(free.written) == 1 and len(free.written[0]) == 16 + 8  # one write, 2 frames
    assert free.written[0][3] == 0x02 and free.written[0][16 + 3] == 0x04  # TYPE bytes
    assert link.stats.tx_frames == 2 and link.stats.tx_bytes == 24


def test_a_lost_transport_is_found_by_the_cycle_which_wakes_the_supervisor() -> None:
    free = CongestedTransport(buffered=0)
    link = _link_with(free)
    assert link._port is not None
    link._port.lost.set()
    link._wake.clear()
    assert link.send_cycle((1500,) * 5, 1) is False
    assert free.written == [] and link._wake.is_set()
    assert link._alarm == "the serial transport was lost"


def test_a_vanished_device_path_is_found_by_the_next_cycle(tmp_path: Path) -> None:
    device = tmp_path / "alice-pic"
    device.write_bytes(b"")
    free = CongestedTransport(buffered=0)
    link = _link_with(free, str(device))
    assert link.send_cycle((1500,) * 5, 1) is True
    device.unlink()
    assert link.send_cycle((1500,) * 5, 2) is False
    assert link._alarm is not None and "vanished" in link._alarm and link._wake.is_set()
    assert len(free.written) == 1


def test_a_missing_status_is_one_reply_timeout_however_many_cycles_follow() -> None:
    clock = ManualClock()
    free = CongestedTransport(buffered=0)
    link = _link_with(free, clock=clock)
    assert link.send_cycle((1500,) * 5, 1) is True  # a heartbeat now waits for its STATUS
    clock.advance(0.15)
    assert link.send_cycle((1500,) * 5, 2) is True  # 150 ms: still within the 200 ms
    assert link._alarm is None and not link._wake.is_set()
    clock.advance(0.1)
    for cycle in range(3, 6):  # 250 ms: lost; the cycles until the supervisor acts send nothing
        assert link.send_cycle((1500,) * 5, cycle) is False
    assert link._alarm == "no STATUS for 200 ms" and link.stats.reply_timeouts == 1
    assert len(free.written) == 2
