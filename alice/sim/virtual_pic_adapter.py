"""The USB-serial adapter between the PIC's UART and the host, as it really behaves.

An FTDI chip (FT232R and kin) does not pass bytes it receives from the PIC to the host one
by one: it collects them and sends a USB packet when its **latency timer** expires (16 ms
by default; Linux: ``/sys/bus/usb-serial/devices/ttyUSBn/latency_timer``) or when the
packet is full (62 data bytes: 64 minus the 2 modem-status bytes). The timer runs all the
time — an idle chip sends a status-only packet every period — and restarts whenever a
packet goes out, so a byte waits anywhere from 0 to the latency, and replies close together
arrive together. CH340 and CP210x buffer in their own way (other packet sizes and
timeouts, not modelled separately here; choose ``packet_bytes`` and ``latency_ms`` to
approximate one). The host → PIC direction is not delayed: the host's USB writes go out at
once.

``AdapterLatency`` is sans-IO: bytes and the time in, the packets due out.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

FTDI_DEFAULT_LATENCY_MS = 16.0
FTDI_PACKET_BYTES = 62


@dataclass(slots=True)
class AdapterStats:
    """What the adapter did (for tests and benchmarks)."""

    packets: int = 0
    full_packets: int = 0  # sent because they filled up
    bytes_out: int = 0
    max_hold_s: float = 0.0  # longest time a byte waited in the adapter


class AdapterLatency:
    """Holds the PIC's bytes like an FTDI adapter; ``latency_ms`` 0 passes them at once."""

    def __init__(
        self,
        latency_ms: float = FTDI_DEFAULT_LATENCY_MS,
        packet_bytes: int = FTDI_PACKET_BYTES,
        now_s: float = 0.0,
    ) -> None:
        if latency_ms < 0 or latency_ms > 255 or packet_bytes < 1:
            raise ValueError(
                "the adapter's latency timer must be 0..255 ms (FTDI's range) and its packet "
                f"at least 1 byte; got {latency_ms} ms and {packet_bytes} bytes"
            )
        self.latency_s = latency_ms / 1e3
        self.packet_bytes = packet_bytes
        self._buffer = bytearray()
        self._oldest_s: float | None = None
        self._timer_origin_s = now_s  # the timer restarts here; it expires every latency_s
        self.stats = AdapterStats()

    def next_due_s(self) -> float | None:
        """When the held bytes go out (the next expiry of the timer), None when empty."""
        if not self._buffer:
            return None
        return self._timer_origin_s + self.latency_s

    def _expire(self, now_s: float) -> None:
        """Move the timer to its last expiry at or before ``now_s`` (an empty chip's
        status-only packets restart it every period too)."""
        if self.latency_s == 0:
            self._timer_origin_s = now_s
            return
        periods = math.floor((now_s - self._timer_origin_s) / self.latency_s)
        if periods > 0:
            self._timer_origin_s += periods * self.latency_s

    def _packet(self, now_s: float, size: int, full: bool) -> bytes:
        packet = bytes(self._buffer[:size])
        del self._buffer[:size]
        if self._oldest_s is not None:
            self.stats.max_hold_s = max(self.stats.max_hold_s, now_s - self._oldest_s)
        self._oldest_s = now_s if self._buffer else None
        self.stats.packets += 1
        self.stats.full_packets += full
        self.stats.bytes_out += len(packet)
        self._timer_origin_s = now_s
        return packet

    def push(self, data: bytes, now_s: float) -> list[bytes]:
        """Bytes from the PIC's UART at ``now_s``; returns packets that go out at once."""
        out = self.poll(now_s)
        if not self._buffer:
            self._expire(now_s)
            self._oldest_s = now_s
        self._buffer += data
        while len(self._buffer) >= self.packet_bytes:
            out.append(self._packet(now_s, self.packet_bytes, full=True))
        if self.latency_s == 0 and self._buffer:
            out.append(self._packet(now_s, len(self._buffer), full=False))
        return out

    def poll(self, now_s: float) -> list[bytes]:
        """The packet the timer sends by ``now_s``, if it has expired with bytes held."""
        due_s = self.next_due_s()
        if due_s is None or now_s < due_s:
            return []
        self._expire(due_s)
        return [self._packet(due_s, len(self._buffer), full=False)]
