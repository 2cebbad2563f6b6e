"""SerialLink's per-cycle send path without a port: what it refuses to queue."""

from __future__ import annotations

from alice.servo.serial_link import SerialLink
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


def _link_with(transport: CongestedTransport) -> SerialLink:
    link = SerialLink(ServoSettings(device="/dev/null"))
    link._transport = transport  # type: ignore[assignment]
    link._ready = True  # as if a session were up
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
