"""The locator seam and the lost-target decision every locator shares."""

from __future__ import annotations

from typing import Protocol

from alice.errors import ConfigError
from alice.messages import Frame, Target


class Locator(Protocol):
    """Finds the target in a frame; ``Target.lost`` says whether it is in view."""

    @property
    def factor(self) -> int:
        """The decimation factor: ``Target`` coordinates are in pixels of that image."""
        ...

    def locate(self, frame: Frame) -> Target: ...

    def reset(self) -> None:
        """Forget the last position and the lost state (e.g. after a new lock-on)."""
        ...


class LostHysteresis:
    """Lost when the score falls below ``lose_below``; found again only at ``regain_above``.

    Between the two thresholds the previous decision stands, so a score hovering near one
    threshold does not flicker. The target starts lost: the first good match finds it.

    Defaults from rendered scenes (docs/BENCHMARKS.md, Vision): with the target in view the
    SSD score stays ≥ 0.5 at every decimation without illumination drift; with the target
    out of view it is ≤ 0.05.
    """

    def __init__(self, lose_below: float = 0.25, regain_above: float = 0.4) -> None:
        if not 0.0 <= lose_below <= regain_above <= 1.0:
            raise ConfigError(
                "lost-target thresholds must satisfy 0 ≤ lose_below ≤ regain_above ≤ 1; "
                f"got lose_below={lose_below}, regain_above={regain_above}"
            )
        self.lose_below = lose_below
        self.regain_above = regain_above
        self.lost = True

    def update(self, score: float) -> bool:
        """Feed one frame's score; return whether the target is now lost."""
        if self.lost and score >= self.regain_above:
            self.lost = False
        elif not self.lost and score < self.lose_below:
            self.lost = True
        return self.lost

    def reset(self) -> None:
        self.lost = True
