"""Regenerate docs/img/tracked-frame.png: a SimCamera frame with the located target drawn on.

Run:  .venv/bin/python docs/img/make_tracked_frame.py
"""

from __future__ import annotations

from pathlib import Path

import cv2

from alice.clock import ManualClock
from alice.messages import Frame
from alice.sim.sim_camera import SimCamera, SimCameraSettings
from alice.vision.overlay import draw_target
from alice.vision.template import Region, lock_on
from alice.vision.template_locator import TemplateLocator

OUT = Path(__file__).with_name("tracked-frame.png")


def main() -> None:
    settings = SimCameraSettings(noise_sigma=3.0, drift_gain=0.1, drift_period_s=60.0)
    cam = SimCamera(lambda: (0.0, 0.0), lambda: (0.0, 0.0), settings, ManualClock())
    template = lock_on(cam.render((0.0, 0.0), (0.0, 0.0), 0.0), Region(300, 220, 40, 40))
    pose, target = (-130.0, 150.0), (-71.3, 178.6)  # tower and wire in view, target off-centre
    frame = Frame(cam.render(pose, target, 9.0), 1, 9.0)
    found = TemplateLocator(template, 4).locate(frame)
    cv2.imwrite(str(OUT), draw_target(frame.image, found, 4, (40, 40)))
    x, y = cam.image_position(pose, target)
    print(f"wrote {OUT}: target drawn at ({x:.1f}, {y:.1f}) px, score {found.score:.2f}")


if __name__ == "__main__":
    main()
