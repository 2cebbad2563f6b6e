"""``VirtualPic``: the simulated PIC behind a real pseudo-terminal.

It runs ``PicModel`` in its own thread (``select`` on the pty master until the next refresh,
watchdog deadline, delayed reply or adapter packet is due), so the host opens the pty like a
real serial port — by the stable symlink path this class keeps pointing at the current pty.
Between the PIC and the pty sits the USB-serial adapter (``AdapterLatency``: an FTDI chip's
latency timer and 62-byte packets; off by default). Fault injection: drop, corrupt or delay
replies, corrupt received bytes, reset the PIC mid-run, and unplug (close the pty, remove
the symlink, and after a while open a new pty behind the same symlink so the host can
reconnect). Every public method is thread-safe.
"""

from __future__ import annotations

import contextlib
import os
import queue
import random
import select
import shutil
import tempfile
import threading
import time
import tty
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import cast

from pydantic import BaseModel, ConfigDict, Field

from alice.errors import DeviceError
from alice.servo.protocol import Pulses
from alice.sim.virtual_pic_adapter import FTDI_PACKET_BYTES, AdapterLatency, AdapterStats
from alice.sim.virtual_pic_model import PicModel, PicSnapshot
from alice.threads import name_os_thread

MAX_SLEEP_S = 0.050


class VirtualPicSettings(BaseModel):
    """How the simulated PIC, its servos and its USB-serial adapter behave."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    servo_speed_us_per_s: float = Field(default=6000.0, gt=0.0, description="physical servo")
    adapter_latency_ms: float = Field(
        default=0.0,
        ge=0.0,
        le=255.0,
        description="USB-serial adapter latency timer (FTDI default 16; 0 = bytes pass at once)",
    )
    adapter_packet_bytes: int = Field(
        default=FTDI_PACKET_BYTES, ge=1, le=4096, description="a full packet goes out at once"
    )


@dataclass(slots=True)
class FaultSwitches:
    """Fault injection, changeable at any time from any thread."""

    drop_reply_rate: float = 0.0  # probability a reply frame is not sent
    corrupt_byte_rate: float = 0.0  # probability each byte (either direction) gets a bit flip
    delay_reply_ms: float = 0.0  # every reply goes out this late


@dataclass(slots=True)
class _Pty:
    master: int
    slave: int
    slave_path: str


class VirtualPic:
    """The PIC simulator. ``start()`` returns the path to open; ``stop()`` ends it."""

    def __init__(
        self,
        link_path: str | Path | None = None,
        *,
        servo_speed_us_per_s: float = 6000.0,
        faults: FaultSwitches | None = None,
        seed: int | None = None,
        adapter_latency_ms: float = 0.0,
        adapter_packet_bytes: int = FTDI_PACKET_BYTES,
    ) -> None:
        self._tmpdir: str | None = None
        if link_path is None:
            self._tmpdir = tempfile.mkdtemp(prefix="alice-pic-")
            link_path = Path(self._tmpdir) / "pic"
        self.path = str(link_path)
        self.faults = faults or FaultSwitches()
        self._rng = random.Random(seed)
        self._lock = threading.Lock()
        self._model = PicModel(time.monotonic(), servo_speed_us_per_s)
        self._adapter_config = (adapter_latency_ms, adapter_packet_bytes)
        self._adapter = AdapterLatency(adapter_latency_ms, adapter_packet_bytes, time.monotonic())
        self._commands: queue.SimpleQueue[Callable[[], None]] = queue.SimpleQueue()
        self._wake_r, self._wake_w = os.pipe()
        self._pty: _Pty | None = None
        self._replug_at_s: float | None = None
        self._delayed: list[tuple[float, bytes]] = []
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self.tx_dropped = 0

    @classmethod
    def from_settings(
        cls,
        settings: VirtualPicSettings,
        link_path: str | Path | None = None,
        *,
        seed: int | None = None,
    ) -> VirtualPic:
        return cls(
            link_path,
            servo_speed_us_per_s=settings.servo_speed_us_per_s,
            seed=seed,
            adapter_latency_ms=settings.adapter_latency_ms,
            adapter_packet_bytes=settings.adapter_packet_bytes,
        )

    # --- lifecycle ------------------------------------------------------------------
    def start(self) -> str:
        """Open the pty, point ``path`` at it and start the PIC thread; returns ``path``."""
        try:
            self._plug()
        except OSError as exc:
            raise DeviceError(
                f"the virtual PIC cannot create its link {self.path!r}: {exc.strerror}; "
                "choose a path in an existing, writable directory (--link)"
            ) from None
        self._thread = threading.Thread(target=self._loop, name="virtual-pic", daemon=True)
        self._thread.start()
        return self.path

    def stop(self) -> None:
        self._stop.set()
        self._wake()
        if self._thread is not None:
            self._thread.join(timeout=5.0)
            self._thread = None
        self._unplug_now()
        for fd in (self._wake_r, self._wake_w):
            with contextlib.suppress(OSError):
                os.close(fd)
        if self._tmpdir is not None:
            shutil.rmtree(self._tmpdir, ignore_errors=True)

    def __enter__(self) -> VirtualPic:
        self.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self.stop()

    # --- what the simulation reads -------------------------------------------------------
    def positions_us(self) -> tuple[float, ...]:
        """Physical servo positions (pulse µs) in channel order: pan, tilt, grips, drive —
        where the simulated servos are (they follow the PIC's output pulses at the servo's
        speed), not what STATUS reports (the pulses the PIC drives)."""
        with self._lock:
            return tuple(self._model.servo_positions_us)

    def adapter_stats(self) -> AdapterStats:
        """What the USB-serial adapter model did (a copy)."""
        stats = self._adapter.stats
        return AdapterStats(stats.packets, stats.full_packets, stats.bytes_out, stats.max_hold_s)

    def snapshot(self) -> PicSnapshot:
        with self._lock:
            return self._model.snapshot()

    def applied_targets(self) -> list[Pulses]:
        """Every SET_TARGETS the PIC applied (the newest 10 000)."""
        with self._lock:
            return cast(list[Pulses], self._model.applied_targets.rows())

    @property
    def pty_path(self) -> str | None:
        """The current pty slave (changes on every replug), None while unplugged."""
        current = self._pty
        return None if current is None else current.slave_path

    # --- fault injection -------------------------------------------------------------------
    def reset(self) -> None:
        """Reboot the PIC now (limits and watchdog to defaults, fault RESET latched)."""
        self._command(self._do_reset)

    def unplug(self, down_s: float) -> None:
        """Close the pty and remove the symlink; after ``down_s`` plug in a new pty."""
        self._command(lambda: self._do_unplug(down_s))

    def _command(self, action: Callable[[], None]) -> None:
        if self._thread is None:
            raise DeviceError("the virtual PIC is not running; call start() first")
        self._commands.put(action)
        self._wake()

    def _wake(self) -> None:
        with contextlib.suppress(OSError):
            os.write(self._wake_w, b"!")

    def _do_reset(self) -> None:
        with self._lock:
            frames = self._model.reset(time.monotonic())
        self._send(frames, time.monotonic())

    def _do_unplug(self, down_s: float) -> None:
        self._unplug_now()
        self._replug_at_s = time.monotonic() + down_s

    # --- the pty ---------------------------------------------------------------------------
    def _plug(self) -> None:
        master, slave = os.openpty()
        tty.setraw(slave)
        os.set_blocking(master, False)
        self._pty = _Pty(master, slave, os.ttyname(slave))
        tmp = f"{self.path}.tmp"
        with contextlib.suppress(FileNotFoundError):
            os.unlink(tmp)
        os.symlink(self._pty.slave_path, tmp)
        os.replace(tmp, self.path)

    def _unplug_now(self) -> None:
        current, self._pty = self._pty, None
        with contextlib.suppress(FileNotFoundError):
            os.unlink(self.path)
        if current is not None:
            for fd in (current.master, current.slave):
                with contextlib.suppress(OSError):
                    os.close(fd)
        self._delayed.clear()
        latency_ms, packet_bytes = self._adapter_config  # unplugged: the adapter's bytes are lost
        self._adapter = AdapterLatency(latency_ms, packet_bytes, time.monotonic())

    # --- the PIC thread -------------------------------------------------------------------
    def _corrupt(self, data: bytes) -> bytes:
        rate = self.faults.corrupt_byte_rate
        if rate <= 0:
            return data
        out = bytearray(data)
        for i in range(len(out)):
            if self._rng.random() < rate:
                out[i] ^= 1 << self._rng.randrange(8)
        return bytes(out)

    def _send(self, frames: list[bytes], now_s: float) -> None:
        delay_s = self.faults.delay_reply_ms / 1e3
        for frame in frames:
            if self._rng.random() < self.faults.drop_reply_rate:
                continue
            if delay_s > 0:
                self._delayed.append((now_s + delay_s, frame))
            else:
                self._write(frame, now_s)

    def _write(self, frame: bytes, now_s: float) -> None:
        """The frame leaves the PIC's UART; the adapter passes it on when it is due."""
        if self._pty is None:
            return
        for packet in self._adapter.push(self._corrupt(frame), now_s):
            self._write_packet(packet)

    def _write_packet(self, packet: bytes) -> None:
        current = self._pty
        if current is None:
            return
        try:
            os.write(current.master, packet)
        except (BlockingIOError, OSError):
            self.tx_dropped += 1

    def _read(self, current: _Pty) -> bytes:
        try:
            return os.read(current.master, 4096)
        except (BlockingIOError, OSError):
            return b""

    def _poll(self, now_s: float) -> None:
        while not self._commands.empty():
            self._commands.get()()
        if self._replug_at_s is not None and now_s >= self._replug_at_s:
            self._replug_at_s = None
            try:
                self._plug()
            except OSError:  # e.g. the directory is gone for a moment: try again soon
                self._unplug_now()
                self._replug_at_s = now_s + 0.5
        due = [frame for at_s, frame in self._delayed if at_s <= now_s]
        self._delayed = [(at_s, frame) for at_s, frame in self._delayed if at_s > now_s]
        for frame in due:
            self._write(frame, now_s)
        for packet in self._adapter.poll(now_s):
            self._write_packet(packet)

    def _timeout_s(self) -> float:
        """Sleep until the next thing due: a refresh, the watchdog, a delayed reply, a replug."""
        with self._lock:
            due_s = self._model.next_event_s()
        due_s = min([due_s] + [at_s for at_s, _ in self._delayed])
        adapter_due_s = self._adapter.next_due_s()
        if adapter_due_s is not None:
            due_s = min(due_s, adapter_due_s)
        if self._replug_at_s is not None:
            due_s = min(due_s, self._replug_at_s)
        return min(max(due_s - time.monotonic(), 0.0), MAX_SLEEP_S)

    def _loop(self) -> None:
        name_os_thread("virtual-pic")
        while not self._stop.is_set():
            current = self._pty
            fds = [self._wake_r] if current is None else [self._wake_r, current.master]
            readable, _, _ = select.select(fds, [], [], self._timeout_s())
            now_s = time.monotonic()
            if self._wake_r in readable:
                os.read(self._wake_r, 4096)
            with self._lock:  # the clock first: a frame that arrives late cannot save a trip
                out = self._model.advance(now_s)
            if current is not None and current.master in readable:
                data = self._corrupt(self._read(current))
                with self._lock:
                    out += self._model.receive(data, now_s)
            self._send(out, now_s)
            self._poll(now_s)
