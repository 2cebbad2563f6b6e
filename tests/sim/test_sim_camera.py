"""SimCamera: geometry and sign conventions, sub-pixel placement, noise, drift, blur, async."""

from __future__ import annotations

import asyncio

import numpy as np
import pytest

from alice.clock import ManualClock
from alice.sim.scene import insulator
from alice.sim.sim_camera import SimCamera, SimCameraSettings
from alice.vision.camera import CameraState

AWAY = (5000.0, 5000.0)  # far outside any view


def camera(**settings: object) -> SimCamera:
    return SimCamera(
        lambda: (0.0, 0.0), lambda: (0.0, 0.0), SimCameraSettings(**settings), ManualClock()
    )


def target_centroid(
    cam: SimCamera, pose: tuple[float, float], target: tuple[float, float]
) -> np.ndarray:
    """Centroid (x, y) of where the frame differs from the same view without the target."""
    with_t = cam.render(pose, target, 0.0).astype(np.float64)
    without = cam.render(pose, AWAY, 0.0).astype(np.float64)
    weight = np.abs(with_t - without).sum(axis=2)
    ys, xs = np.mgrid[0 : weight.shape[0], 0 : weight.shape[1]]
    return np.array([(weight * xs).sum(), (weight * ys).sum()]) / weight.sum()


def test_target_appears_right_and_up_for_positive_offsets() -> None:
    cam = camera()
    centre = target_centroid(cam, (0.0, 0.0), (0.0, 0.0))
    right_up = target_centroid(cam, (0.0, 0.0), (50.0, 30.0))
    assert right_up[0] - centre[0] == pytest.approx(50.0, abs=0.3)
    assert right_up[1] - centre[1] == pytest.approx(-30.0, abs=0.3)  # rows grow downwards


def test_panning_right_moves_the_target_left_by_the_same_amount() -> None:
    cam = camera()
    a = target_centroid(cam, (0.0, 0.0), (20.0, 0.0))
    b = target_centroid(cam, (12.0, -7.0), (20.0, 0.0))
    assert b - a == pytest.approx([-12.0, -7.0], abs=0.3)


def test_sub_pixel_target_positions_shift_the_image_by_that_fraction() -> None:
    cam = camera()
    a = target_centroid(cam, (0.0, 0.0), (10.0, 10.0))
    b = target_centroid(cam, (0.0, 0.0), (10.25, 9.5))
    assert b - a == pytest.approx([0.25, 0.5], abs=0.05)


def test_image_position_formula() -> None:
    cam = camera()
    assert cam.image_position((0.0, 0.0), (0.0, 0.0)) == (319.5, 239.5)
    assert cam.image_position((10.0, 5.0), (30.0, -5.0)) == (339.5, 249.5)


def test_sprite_is_drawn_within_its_alpha() -> None:
    sprite = insulator()
    w, h = sprite.size_px
    assert sprite.colour.shape == (h, w, 3)
    assert sprite.alpha.min() >= 0.0 and sprite.alpha.max() <= 1.0
    # premultiplied colour is zero wherever the sprite is transparent
    assert np.all(sprite.colour[sprite.alpha == 0.0] == 0.0)


def test_noise_has_the_requested_spread() -> None:
    cam = camera(noise_sigma=5.0, seed=3)
    a = cam.render((0.0, 0.0), (0.0, 0.0), 0.0).astype(np.float64)
    b = cam.render((0.0, 0.0), (0.0, 0.0), 0.0).astype(np.float64)
    # difference of two independent N(0, σ²) fields has σ·√2; sky pixels are far from 0/255
    spread = (a - b)[100:400, 200:600].std()
    assert spread == pytest.approx(5.0 * np.sqrt(2.0), rel=0.15)


def test_illumination_drift_scales_brightness_by_the_gain() -> None:
    cam = camera(drift_gain=0.1, drift_period_s=8.0)
    clean = camera()
    base = clean.render((0.0, 0.0), (0.0, 0.0), 0.0).astype(np.float64)
    peak = cam.render((0.0, 0.0), (0.0, 0.0), 2.0).astype(np.float64)  # sin = 1 at t = T/4
    trough = cam.render((0.0, 0.0), (0.0, 0.0), 6.0).astype(np.float64)
    ok = base < 200  # away from saturation
    assert (peak[ok] / np.maximum(base[ok], 1)).mean() == pytest.approx(1.1, abs=0.01)
    assert (trough[ok] / np.maximum(base[ok], 1)).mean() == pytest.approx(0.9, abs=0.01)


def test_blur_removes_edge_energy() -> None:
    sharp = camera().render((0.0, 0.0), (0.0, 0.0), 0.0).astype(np.float64)
    soft = camera(blur_sigma_px=2.0).render((0.0, 0.0), (0.0, 0.0), 0.0).astype(np.float64)
    assert (np.diff(soft, axis=1) ** 2).sum() < 0.5 * (np.diff(sharp, axis=1) ** 2).sum()


def test_looking_past_the_scene_edge_still_gives_a_full_frame() -> None:
    cam = camera(scene_margin_px=64)
    image = cam.render((3000.0, -2000.0), (3000.0, -2000.0), 0.0)
    assert image.shape == (480, 640, 3)
    assert image.dtype == np.uint8


def test_read_uses_the_pose_and_target_callables_and_counts_frames() -> None:
    clock = ManualClock(10.0)
    pose = [0.0, 0.0]
    bgr = SimCameraSettings(pixel_format="BGR")  # frames exactly as rendered
    cam = SimCamera(lambda: (pose[0], pose[1]), lambda: (40.0, 0.0), bgr, clock)
    first = cam.read()
    pose[0] = 40.0
    clock.advance(0.5)
    second = cam.read()
    assert (first.seq, second.seq) == (1, 2)
    assert (first.t_s, second.t_s) == (10.0, 10.5)
    assert np.array_equal(second.image, cam.render((40.0, 0.0), (40.0, 0.0), 10.5))
    assert cam.health().state == CameraState.OK


async def test_wait_frame_paces_at_the_frame_rate() -> None:
    from alice.clock import MonotonicClock

    cam = SimCamera(
        lambda: (0.0, 0.0), lambda: (0.0, 0.0), SimCameraSettings(fps=200.0), MonotonicClock()
    )
    async with cam:
        a = await cam.wait_frame(0)
        b = await cam.wait_frame(a.seq)
        again = await cam.wait_frame(a.seq)  # b is newer than a and still fresh
    assert b.seq == a.seq + 1
    assert b.t_s - a.t_s >= 1.0 / 200.0
    assert again is b
    assert cam.health().state == CameraState.CLOSED


async def test_a_tapped_camera_renders_on_its_own_thread_and_still_serves_waiters() -> None:
    import threading

    from alice.clock import MonotonicClock
    from alice.errors import DeviceError
    from alice.messages import Frame
    from alice.vision.camera import TappableCamera

    cam = SimCamera(
        lambda: (0.0, 0.0), lambda: (0.0, 0.0), SimCameraSettings(fps=100.0), MonotonicClock()
    )
    assert isinstance(cam, TappableCamera)
    tapped: list[tuple[int, str]] = []
    enough = threading.Event()

    def tap(frame: Frame) -> None:
        tapped.append((frame.seq, threading.current_thread().name))
        if len(tapped) >= 5:
            enough.set()

    async with cam:
        cam.tap(tap)
        waited = await cam.wait_frame(0, timeout_ms=5000)
        later = await cam.wait_frame(waited.seq, timeout_ms=5000)
        assert await asyncio.to_thread(enough.wait, 10)
        cam.tap(None)
    seqs = [seq for seq, _ in tapped]
    assert seqs == list(range(1, len(seqs) + 1))  # every frame, in order, none rendered twice
    assert {name for _, name in tapped} == {"sim-camera"}
    assert later.seq > waited.seq and later.seq <= cam.health().frames
    count = cam.health().frames
    await asyncio.sleep(0.1)
    assert cam.health().frames == count  # closed: the thread stopped rendering
    with pytest.raises(DeviceError, match="no frame after"):
        await cam.wait_frame(count, timeout_ms=50)
