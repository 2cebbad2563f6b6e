"""The USB-serial adapter model: an FTDI latency timer and 62-byte packets, on a manual clock."""

from __future__ import annotations

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from alice.sim.virtual_pic_adapter import AdapterLatency

STATUS_BYTES = 27


def test_bytes_wait_for_the_timer_then_go_out_together() -> None:
    adapter = AdapterLatency(16.0, 62, now_s=0.0)
    assert adapter.push(b"a" * STATUS_BYTES, 0.003) == []
    assert adapter.push(b"b" * 8, 0.010) == []  # a second reply in the same period
    assert adapter.next_due_s() == pytest.approx(0.016)
    assert adapter.poll(0.0159) == []
    assert adapter.poll(0.016) == [b"a" * STATUS_BYTES + b"b" * 8]
    assert adapter.next_due_s() is None
    assert adapter.stats.packets == 1 and adapter.stats.max_hold_s == pytest.approx(0.013)


def test_a_full_packet_goes_out_at_once_and_restarts_the_timer() -> None:
    adapter = AdapterLatency(16.0, 62, now_s=0.0)
    assert adapter.push(b"x" * 54, 0.002) == []
    out = adapter.push(b"y" * STATUS_BYTES, 0.005)
    assert [len(p) for p in out] == [62]
    assert adapter.stats.full_packets == 1
    assert adapter.next_due_s() == pytest.approx(0.005 + 0.016)  # 19 bytes left, new period
    assert [len(p) for p in adapter.poll(0.021)] == [19]


def test_the_timer_runs_while_idle() -> None:
    adapter = AdapterLatency(16.0, 62, now_s=0.0)
    adapter.push(b"z", 0.100)  # 6 periods of status-only packets have passed
    assert adapter.next_due_s() == pytest.approx(0.112)


def test_zero_latency_passes_bytes_at_once() -> None:
    adapter = AdapterLatency(0.0, 62, now_s=0.0)
    assert adapter.push(b"abc", 0.001) == [b"abc"]
    assert adapter.next_due_s() is None


def test_a_latency_outside_the_ftdi_range_is_refused() -> None:
    with pytest.raises(ValueError, match=r"0\.\.255 ms"):
        AdapterLatency(300.0)


@settings(max_examples=100, deadline=None)
@given(
    st.floats(1.0, 32.0),
    st.lists(st.tuples(st.floats(0.0, 0.05), st.integers(1, 80)), min_size=1, max_size=30),
)
def test_every_byte_arrives_in_order_within_the_latency(
    latency_ms: float, arrivals: list[tuple[float, int]]
) -> None:
    adapter = AdapterLatency(latency_ms, 62, now_s=0.0)
    sent, received, now_s = b"", b"", 0.0
    for k, (dt_s, size) in enumerate(arrivals):
        now_s += dt_s
        received += b"".join(adapter.poll(now_s))
        data = bytes([k % 251]) * size
        sent += data
        received += b"".join(adapter.push(data, now_s))
    received += b"".join(adapter.poll(now_s + latency_ms / 1e3))
    assert received == sent
    assert adapter.stats.max_hold_s <= latency_ms / 1e3 + 1e-9
