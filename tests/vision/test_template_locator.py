"""TemplateLocator on real rendered frames: known offsets, decimation agreement, lost/recover."""

from __future__ import annotations

import math

import cv2
import numpy as np
import pytest

from alice.errors import ConfigError
from alice.messages import Frame
from alice.sim.sim_camera import SimCamera
from alice.vision.locator import LostHysteresis
from alice.vision.preprocess import preprocess, to_full_px, to_processed_px
from alice.vision.template import Template
from alice.vision.template_locator import TemplateLocator, trim_to_factor

AWAY = (5000.0, 5000.0)  # a target position outside every view


def trajectory(n: int = 24) -> list[tuple[tuple[float, float], tuple[float, float]]]:
    """(pose, target) pairs: the target on an ellipse with sub-pixel offsets, the camera
    panning and tilting a little, so image positions are not whole pixels."""
    out = []
    for i in range(n):
        a = 2.0 * math.pi * i / n
        target = (150.0 * math.cos(a) + 0.37 * i, 100.0 * math.sin(a) - 0.21 * i)
        pose = (20.0 * math.sin(a) + 0.5, 7.25 - 0.1 * i)
        out.append((pose, target))
    return out


def expected_processed(cam: SimCamera, pose, target, k: int) -> tuple[float, float]:  # type: ignore[no-untyped-def]
    x, y = cam.image_position(pose, target)
    return to_processed_px(x, k), to_processed_px(y, k)


@pytest.mark.parametrize("k", [1, 2, 4, 8])
def test_found_at_the_known_offset_across_a_trajectory(
    sim_camera: SimCamera, template: Template, k: int
) -> None:
    locator = TemplateLocator(template, k)
    errors = []
    for seq, (pose, target) in enumerate(trajectory()):
        frame = Frame(sim_camera.render(pose, target, 0.0), seq, 0.0)
        found = locator.locate(frame)
        ex, ey = expected_processed(sim_camera, pose, target, k)
        errors.append((found.x_px - ex, found.y_px - ey))
        assert not found.lost
        assert (found.width_px, found.height_px) == (640 // k, 480 // k)
    assert np.abs(np.asarray(errors)).max() <= 0.5


def test_refinement_beats_the_whole_pixel_minimum(
    sim_camera: SimCamera, template: Template
) -> None:
    """Independent baseline: argmin of cv2.matchTemplate(TM_SQDIFF), no refinement."""
    k = 2
    locator = TemplateLocator(template, k)
    t = preprocess(np.ascontiguousarray(trim_to_factor(template, k)), k)
    refined, whole = [], []
    for pose, target in trajectory():
        image = sim_camera.render(pose, target, 0.0)
        ex, ey = expected_processed(sim_camera, pose, target, k)
        found = locator.locate(Frame(image, 0, 0.0))
        _, _, (u, v), _ = cv2.minMaxLoc(-cv2.matchTemplate(preprocess(image, k), t, cv2.TM_SQDIFF))
        refined.append(math.hypot(found.x_px - ex, found.y_px - ey))
        whole.append(math.hypot(u + (t.shape[1] - 1) / 2 - ex, v + (t.shape[0] - 1) / 2 - ey))
    assert np.mean(refined) < 0.6 * np.mean(whole)


def test_decimation_factors_agree_in_full_resolution(
    sim_camera: SimCamera, template: Template
) -> None:
    locators = {k: TemplateLocator(template, k) for k in (1, 2, 4, 8)}
    for pose, target in trajectory(12):
        frame = Frame(sim_camera.render(pose, target, 0.0), 0, 0.0)
        full = {}
        for k, loc in locators.items():
            t = loc.locate(frame)
            full[k] = (to_full_px(t.x_px, k), to_full_px(t.y_px, k))
        for k in (2, 4, 8):
            assert math.dist(full[k], full[1]) <= 0.5 * k


@pytest.mark.parametrize("radius", [None, 6])
def test_lost_when_the_target_leaves_and_found_when_it_returns(
    sim_camera: SimCamera, template: Template, radius: int | None
) -> None:
    locator = TemplateLocator(template, 4, search_radius_px=radius)
    inside = [(0.0, 0.0), (8.0, -4.0), (16.0, -8.0)]
    away = [(900.0, 0.0), (0.0, 700.0), (-900.0, -700.0)]  # out of the 640×480 view
    states = []
    for target in inside + away + inside[::-1]:
        frame = Frame(sim_camera.render((0.0, 0.0), target, 0.0), 0, 0.0)
        found = locator.locate(frame)
        states.append(found.lost)
    assert states == [False] * 3 + [True] * 3 + [False] * 3
    # after recovering, the position is right again
    assert found.x_px == pytest.approx(to_processed_px(319.5, 4), abs=0.5)


def test_search_window_agrees_with_the_full_search(
    sim_camera: SimCamera, template: Template
) -> None:
    windowed = TemplateLocator(template, 4, search_radius_px=5)
    full = TemplateLocator(template, 4)
    for i in range(10):
        target = (3.0 * i + 0.4, -2.0 * i)
        frame = Frame(sim_camera.render((0.0, 0.0), target, 0.0), i, 0.0)
        a, b = windowed.locate(frame), full.locate(frame)
        assert (a.x_px, a.y_px) == pytest.approx((b.x_px, b.y_px), abs=1e-3)


def test_score_is_one_for_the_template_frame_and_carries_frame_identity(
    sim_camera: SimCamera, template: Template
) -> None:
    locator = TemplateLocator(template, 1)
    found = locator.locate(Frame(sim_camera.render((0.0, 0.0), (0.0, 0.0), 0.0), 42, 1.25))
    assert found.score == pytest.approx(1.0, abs=1e-4)
    assert (found.frame_seq, found.t_s) == (42, 1.25)
    assert found.offset_px == pytest.approx((0.0, 0.0), abs=0.01)


def test_template_larger_than_the_frame_is_a_clear_error(template: Template) -> None:
    big = Template(np.zeros((600, 800), np.uint8))
    with pytest.raises(
        ConfigError, match=r"template 800×600 px is larger than the 640×480 px frame"
    ):
        TemplateLocator(big, 4).locate(Frame(np.zeros((480, 640, 3), np.uint8), 0, 0.0))


def test_template_smaller_than_a_block_is_rejected() -> None:
    with pytest.raises(ConfigError, match=r"smaller than one 8×8 block"):
        TemplateLocator(Template(np.zeros((5, 40), np.uint8)), 8)


def test_thresholds_come_from_the_hysteresis(sim_camera: SimCamera, template: Template) -> None:
    strict = TemplateLocator(template, 4, hysteresis=LostHysteresis(0.999, 0.9999))
    found = strict.locate(Frame(sim_camera.render((0.0, 0.0), (2.0, 0.0), 0.0), 0, 0.0))
    assert found.lost and found.score < 0.9999


def test_noise_and_blur_keep_the_error_within_half_a_pixel(
    camera_factory,
    template: Template,  # type: ignore[no-untyped-def]
) -> None:
    cam = camera_factory(noise_sigma=4.0, blur_sigma_px=0.7, seed=5)
    locator = TemplateLocator(template, 4)
    for seq, (pose, target) in enumerate(trajectory()):
        found = locator.locate(Frame(cam.render(pose, target, 0.0), seq, 0.0))
        ex, ey = expected_processed(cam, pose, target, 4)
        assert not found.lost
        assert abs(found.x_px - ex) <= 0.5 and abs(found.y_px - ey) <= 0.5


def test_zero_mean_ssd_keeps_the_score_under_illumination_drift(
    camera_factory,
    template: Template,  # type: ignore[no-untyped-def]
) -> None:
    cam = camera_factory(drift_gain=0.15, drift_period_s=4.0)
    plain = TemplateLocator(template, 2)
    zero_mean = TemplateLocator(template, 2, zero_mean=True)
    target = (30.25, -12.5)
    frame = Frame(cam.render((0.0, 0.0), target, 1.0), 0, 1.0)  # gain 1.15 at t = T/4
    a, b = plain.locate(frame), zero_mean.locate(frame)
    ex, ey = expected_processed(cam, (0.0, 0.0), target, 2)
    assert b.score > a.score + 0.2
    assert abs(b.x_px - ex) <= 0.5 and abs(b.y_px - ey) <= 0.5


def test_at_x2_a_threshold_separates_the_tower_alone_from_the_target(
    sim_camera: SimCamera, template: Template
) -> None:
    # measured: tower only ≤ 0.30, target in view ≥ 0.76 at ×2 (see LostHysteresis)
    locator = TemplateLocator(template, 2, hysteresis=LostHysteresis(0.5, 0.6), search_radius_px=8)
    tower_views = [(-200.0, 0.0), (-250.0, 100.0), (-300.0, 200.0)]  # lattice in view
    assert not locator.locate(Frame(sim_camera.render((0.0, 0.0), (0.0, 0.0), 0.0), 0, 0.0)).lost
    for pose in tower_views:
        found = locator.locate(Frame(sim_camera.render(pose, AWAY, 0.0), 0, 0.0))
        assert found.lost and found.score < 0.5
    back = locator.locate(Frame(sim_camera.render((-250.0, 100.0), (-240.0, 90.0), 0.0), 0, 0.0))
    assert not back.lost
