"""Fault row: the camera freezes (same frame), stalls, or disappears.

Expected: detected within 200 ms (asserted as the configured staleness — 100 ms, or three
frames at 30 fps — plus ``tests.timing.SCHEDULING_MARGIN_S`` for a loaded machine; the
measured figures are in docs/RELIABILITY.md); the servos hold while there are no fresh
frames; the camera is reopened; /health shows it; nothing saved is lost.

The simulated camera runs behind the production ``OpenCvCamera`` supervision
(``[sim] camera_fault_file``, ``alice/sim/sim_capture.py``): the test writes ``freeze``,
``stall`` or ``vanish`` into the control file of the running service and watches the real
API and the virtual PIC's own trace (a separate process).
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import pytest

from alice.service.store import LoadStatus, NpzTableStore
from alice.sim.sim_camera import SimCameraSettings
from tests.faults.conftest import AliceService, PicProcess, ServiceFactory, wait_until
from tests.timing import bound_s

pytestmark = [pytest.mark.slow, pytest.mark.timeout(180)]

STALE_AFTER_MS = 100.0
FROZEN_AFTER_FRAMES = 3  # 100 ms at 30 fps
CAMERA_FPS = SimCameraSettings().fps  # 30
BACKOFF_MAX_S = 0.2
# a stall or a vanish is seen once the last frame is stale, a freeze once three frames in a
# row are the same: the later of the two configured times, plus the machine's margin
DETECT_BOUND_S = bound_s(max(STALE_AFTER_MS / 1e3, FROZEN_AFTER_FRAMES / CAMERA_FPS))
# once the device is back, the next reopen comes within the longest backoff, and the camera is
# ok again with its first fresh frame
REOPEN_BOUND_S = bound_s(BACKOFF_MAX_S + 1 / CAMERA_FPS)
VANISH_S = 1.5


@dataclass
class CameraView:
    t_s: float
    ok: bool
    detail: str
    http_status: int

    @property
    def reopens(self) -> int:
        # detail: "<state>, <n> reopens"
        return int(self.detail.rsplit(",", 1)[1].split()[0])


def camera(service: AliceService) -> CameraView:
    response = service.get("/health")
    assert response.status_code in (200, 503), response.text
    cam = response.json()["components"]["camera"]
    return CameraView(time.monotonic(), bool(cam["ok"]), str(cam["detail"]), response.status_code)


def watch_until_detected(
    service: AliceService, reopens_before: int, since_s: float, timeout_s: float
) -> tuple[float, list[CameraView]]:
    """Poll /health until the camera is not ok or has been reopened; (delay, views)."""
    views: list[CameraView] = []
    deadline_s = since_s + timeout_s
    while time.monotonic() < deadline_s:
        view = camera(service)
        views.append(view)
        if not view.ok or view.reopens > reopens_before:
            return view.t_s - since_s, views
    raise AssertionError(f"camera fault not detected within {timeout_s:g} s: {views[-3:]}")


def back_to_ok(service: AliceService, reopens_before: int) -> CameraView:
    def fresh() -> CameraView | None:
        view = camera(service)
        return view if view.ok and view.reopens > reopens_before else None

    return wait_until(fresh, 15, "the camera to be reopened and deliver frames")


def inject(fault_file: Path, word: str) -> float:
    tmp = fault_file.with_suffix(".tmp")
    tmp.write_text(word + "\n", encoding="utf-8")
    tmp.replace(fault_file)  # atomic: the service never reads half a word
    return time.monotonic()


def located(service: AliceService) -> float:
    return service.metrics()["alice_frames_located_total"]


def targets_between(pic: PicProcess, t0_s: float, t1_s: float) -> list[list[float]]:
    return [r["targets_us"] for r in pic.trace() if t0_s <= r["t_s"] <= t1_s]


def spread_us(samples: list[list[float]]) -> float:
    return max(max(col) - min(col) for col in zip(*samples, strict=True))


def config(fault_file: Path) -> dict[str, Any]:
    return {
        "sim": {"camera_fault_file": str(fault_file), "camera": {"noise_sigma": 2.0}},
        "devices": {
            "opencv": {
                "stale_after_ms": STALE_AFTER_MS,
                "frozen_after_frames": FROZEN_AFTER_FRAMES,
                "backoff_initial_s": 0.05,
                "backoff_max_s": BACKOFF_MAX_S,
            }
        },
        "learning": {"t_min": 20, "t_max": 40},
    }


def test_camera_freeze_stall_vanish_detected_held_reopened(
    alice_service: ServiceFactory, pic: PicProcess, tmp_path: Path
) -> None:
    fault_file = tmp_path / "camera-fault"
    inject(fault_file, "none")
    service = alice_service(overrides=config(fault_file))
    wait_until(lambda: service.status()["steps_total"] > 30, 30, "control steps")
    assert camera(service).ok
    delays: dict[str, float] = {}

    # freeze and stall: the open capture misbehaves; the supervisor's reopen cures it
    for word in ("freeze", "stall"):
        before = camera(service).reopens
        at_s = inject(fault_file, word)
        delays[word], _ = watch_until_detected(service, before, at_s, 5.0)
        back = back_to_ok(service, before)
        assert back.reopens >= before + 1
        frames = located(service)
        wait_until(lambda f=frames: located(service) > f + 10, 10, f"fresh frames after {word}")

    # vanish: reads and opens fail until the device comes back
    before = camera(service).reopens
    at_s = inject(fault_file, "vanish")
    delays["vanish"], _ = watch_until_detected(service, before, at_s, 5.0)
    time.sleep(0.3)  # the last frame's target ages out
    steps_before = service.status()["steps_total"]
    time.sleep(VANISH_S)
    during = camera(service)
    assert not during.ok and during.detail.startswith(("vanished", "stale"))
    assert during.http_status == 503  # the camera is vital: /health says so
    steps_during = service.status()["steps_total"]
    held = targets_between(pic, at_s + 0.4, time.monotonic())
    cleared_s = inject(fault_file, "none")
    assert len(held) > 20, "too few PIC trace samples while the camera was gone"
    # no fresh frames → no steps, and the scheduler holds each channel where it is
    assert steps_during - steps_before <= 2
    assert spread_us(held) <= 1.0, f"servo targets moved while the camera was gone: {held[::10]}"

    back = back_to_ok(service, before)
    reopened_s = back.t_s - cleared_s
    print(f"camera vanish: ok again {reopened_s * 1e3:.0f} ms after the device came back")
    assert reopened_s <= REOPEN_BOUND_S, f"ok again {reopened_s:.3f} s after the device came back"
    wait_until(
        lambda: service.status()["steps_total"] > steps_during + 30, 15, "control after replug"
    )

    for word, delay_s in delays.items():
        print(f"camera {word}: detected after {delay_s * 1e3:.0f} ms (via /health polling)")
        assert delay_s < DETECT_BOUND_S, f"{word} detected after {delay_s:.3f} s"

    # nothing saved is lost: the tables of the run load, no fewer steps than seen
    steps_at_stop = service.status()["steps_total"]
    assert service.stop() == 0, service.logs()
    result = NpzTableStore(service.config["store"]["directory"]).load("rf_q_learning")
    assert result.status is LoadStatus.LOADED, result.reason
    assert result.tables is not None and result.tables.steps >= steps_at_stop
