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

    Defaults from rendered scenes: with the target in view the SSD score stays ≥ 0.52 at
    every decimation without illumination drift (≥ 0.88 at ×1, ≥ 0.76 at ×2); with only sky
    in view it is ≤ 0.05. With the lattice tower in view but no target, the best match
    scores up to 0.21 at ×1, 0.30 at ×2 and 0.49 at ×4: at ×4 a 40×40 template leaves no
    threshold that separates "lattice" from "target at its worst sampling phase", so a lost
    target next to the tower is not reliably flagged (docs/EXPERIMENTS.md, image-level).
    The defaults keep a weak ×4 target rather than flag the lattice; at ×1 or ×2 use
    ``lose_below=0.5, regain_above=0.6``, which does separate them.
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
