"""SSD surfaces against a brute-force numpy SSD; the parabola refinement against exact vertices."""

from __future__ import annotations

import numpy as np
import pytest

from alice.vision.ssd import (
    SsdMatcher,
    SsdMethod,
    parabola_offset,
    refined_minimum,
    resolve_method,
    ssd_surface,
)


def brute_ssd(image: np.ndarray, template: np.ndarray) -> np.ndarray:
    th, tw = template.shape
    h, w = image.shape
    img = image.astype(np.float64)
    t = template.astype(np.float64)
    out = np.empty((h - th + 1, w - tw + 1))
    for v in range(out.shape[0]):
        for u in range(out.shape[1]):
            out[v, u] = ((img[v : v + th, u : u + tw] - t) ** 2).sum()
    return out


@pytest.mark.parametrize("method", [SsdMethod.SQDIFF, SsdMethod.CCORR_BOX, SsdMethod.FILTER2D_BOX])
@pytest.mark.parametrize(("tw", "th"), [(10, 10), (7, 12), (24, 20)])
def test_every_method_matches_brute_force(method: SsdMethod, tw: int, th: int) -> None:
    rng = np.random.default_rng(tw * 100 + th)
    image = rng.integers(0, 256, (50, 70), dtype=np.uint8)
    template = rng.integers(0, 256, (th, tw), dtype=np.uint8)
    expected = brute_ssd(image, template)
    got = ssd_surface(image, template, method)
    assert got.shape == expected.shape
    # float32 sums of up to ~3e7: allow a relative error of 1e-5 of the largest value
    assert np.abs(got - expected).max() <= 1e-5 * expected.max() + 1.0


def test_exact_copy_is_found_with_zero_ssd() -> None:
    rng = np.random.default_rng(7)
    image = rng.integers(0, 256, (60, 80), dtype=np.uint8)
    template = image[21:31, 33:43].copy()
    for method in SsdMethod:
        surface = ssd_surface(image, template, method)
        v, u = np.unravel_index(int(np.argmin(surface)), surface.shape)
        assert (u, v) == (33, 21)
        assert surface[v, u] <= 1.0


def test_auto_picks_filter2d_only_for_small_templates() -> None:
    assert resolve_method(SsdMethod.AUTO, 10, 10) == SsdMethod.FILTER2D_BOX
    assert resolve_method(SsdMethod.AUTO, 12, 12) == SsdMethod.CCORR_BOX
    assert resolve_method(SsdMethod.SQDIFF, 10, 10) == SsdMethod.SQDIFF


def test_parabola_vertex_is_exact_for_a_parabola() -> None:
    f = lambda x: 3.0 * (x - 0.3) ** 2 + 5.0  # noqa: E731
    assert parabola_offset(f(-1), f(0), f(1)) == pytest.approx(0.3)
    assert parabola_offset(f(1), f(0), f(-1)) == pytest.approx(-0.3)


def test_parabola_offset_is_clamped_and_flat_is_zero() -> None:
    assert parabola_offset(5.0, 5.0, 5.0) == 0.0
    assert parabola_offset(0.0, 1.0, 10.0) == -0.5  # vertex at −0.625: beyond the cell


def test_refined_minimum_of_a_sampled_bowl() -> None:
    vs, us = np.mgrid[0:20, 0:30].astype(np.float32)
    bowl = (2.0 * (us - 12.25) ** 2 + (vs - 7.6) ** 2).astype(np.float32)
    m = refined_minimum(bowl)
    assert m.u_px == pytest.approx(12.25, abs=1e-4)
    assert m.v_px == pytest.approx(7.6, abs=1e-4)


def test_minimum_on_the_edge_is_not_extrapolated() -> None:
    vs, us = np.mgrid[0:10, 0:10].astype(np.float32)
    bowl = ((us + 0.3) ** 2 + (vs - 4.0) ** 2).astype(np.float32)
    m = refined_minimum(bowl)
    assert m.u_px == 0.0
    assert m.v_px == pytest.approx(4.0, abs=1e-4)


def brute_zssd(image: np.ndarray, template: np.ndarray) -> np.ndarray:
    th, tw = template.shape
    t = template.astype(np.float64) - template.mean()
    out = np.empty((image.shape[0] - th + 1, image.shape[1] - tw + 1))
    for v in range(out.shape[0]):
        for u in range(out.shape[1]):
            patch = image[v : v + th, u : u + tw].astype(np.float64)
            out[v, u] = ((patch - patch.mean() - t) ** 2).sum()
    return out


@pytest.mark.parametrize("method", [SsdMethod.SQDIFF, SsdMethod.CCORR_BOX, SsdMethod.FILTER2D_BOX])
def test_zero_mean_ssd_matches_brute_force_and_ignores_brightness(method: SsdMethod) -> None:
    rng = np.random.default_rng(5)
    image = rng.integers(0, 200, (40, 52), dtype=np.uint8)
    template = image[9:19, 20:30].copy()
    brighter = (image.astype(np.int64) + 40).astype(np.uint8)  # ≤ 239: no clipping
    got = SsdMatcher(template, method, zero_mean=True).surface(brighter)
    expected = brute_zssd(brighter, template)
    assert np.abs(got - expected).max() <= 1e-5 * expected.max() + 2.0
    assert got[9, 20] <= 2.0  # plain SSD there would be 100 · 40² = 160 000
    assert SsdMatcher(template, method).surface(brighter)[9, 20] == pytest.approx(160_000, rel=1e-3)
