"""The seam between the servo scheduler and whatever carries its frames to the PIC."""

from __future__ import annotations

from typing import Protocol

from alice.latest import Stamped
from alice.servo.protocol import Pulses, Status


class ServoLink(Protocol):
    """What the scheduler needs from a link: send one cycle, read the newest status."""

    @property
    def session(self) -> int:
        """Increments each time a session with the PIC is (re)established; 0 = none yet."""
        ...

    def send_cycle(self, pulse_us: Pulses, host_cycle: int) -> bool:
        """Queue one SET_TARGETS + HEARTBEAT without waiting; False if there is no session."""
        ...

    def status(self) -> Stamped[Status] | None:
        """The newest STATUS and when it arrived (None before the first)."""
        ...
