"""The automatic search range (workflow.core.search_range) against exact and measured truth.

Truth: synthetic rectified pairs whose disparity is known at every pixel (tests/synthetic.py),
and the Middlebury 2014 ground truth (``disp0GT.pfm``, ``ndisp`` of ``calib.txt``).
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from tests.synthetic import (
    plane_disparity,
    slanted_pair,
    step_pair,
    textured_plane_pair,
    tilted_plane,
)
from workflow.core.camera import RectifiedGeometry
from workflow.core.search_range import feature_matches, range_from_disparities, search_range

# The documented margin (docs/matching.md, "Automatic search range"): the range reaches twice as
# far and 1.25 times as near, in depth, as the matched disparities, plus 4 px at each end. Written
# out here, not imported, so that a change of the defaults has to change the docs and this test.
FAR, NEAR, MARGIN_PX = 2.0, 1.25, 4.0


def _widest_allowed(true_d: np.ndarray, doffs: float) -> tuple[float, float]:
    """The widest range the documented margin allows around the true disparities (the
    percentiles of the matches lie inside the true range; +-1 px for the rounding to integers
    and the exclusive end)."""
    lo, hi = float(np.min(true_d)), float(np.max(true_d))
    return ((lo + doffs) / FAR - doffs - MARGIN_PX - 1, (hi + doffs) * NEAR - doffs + MARGIN_PX + 2)


def _inside(d: np.ndarray, r) -> float:
    return float(np.mean((d >= r.d_min) & (d < r.d_max)))


@pytest.mark.parametrize("a,b,c", [(0.05, 0.03, 8.0), (-0.04, 0.02, 30.0), (0.0, 0.0, 12.0)])
def test_slanted_plane_range_holds_the_truth(a, b, c):
    left, right, disp = slanted_pair(h=240, w=320, a=a, b=b, c=c)
    r = search_range(left, right)
    assert r.found and r.matches >= 100
    # the brief's bar: at least 99 % of the true disparities inside
    assert _inside(disp, r) >= 0.99
    lo, hi = _widest_allowed(disp, 0.0)
    assert r.d_min >= max(lo, 0) and r.d_max <= hi, (r, lo, hi)


def test_step_scene_covers_both_depths():
    # a strip at d = 30 before a background at d = 6: two separate disparities
    left, right, disp, hidden = step_pair(h=240, w=320, d_back=6, d_front=30, x0=120, x1=220)
    r = search_range(left, right)
    assert _inside(disp[~hidden], r) == 1.0         # both layers, every visible pixel
    lo, hi = _widest_allowed(disp, 0.0)
    assert r.d_min >= max(lo, 0) and r.d_max <= hi


@pytest.mark.parametrize("cx_right", [320.0, 290.0, 350.0])
def test_tilted_plane_with_a_principal_point_offset(cx_right):
    # doffs = cx_right - cx: the depth margin works on d + doffs (proportional to 1 / Z), and the
    # range never starts below -doffs (a point at infinity)
    g = RectifiedGeometry(f_px=600.0, cx_px=320.0, cy_px=240.0, cx_right_px=cx_right,
                          baseline_mm=100.0, image_size=(640, 480))
    n, dist = tilted_plane(1200.0)
    left, right = textured_plane_pair(g, n, dist)
    disp = plane_disparity(g, n, dist)
    r = search_range(left, right, floor_px=-g.doffs_px)
    assert _inside(disp, r) >= 0.99
    lo, hi = _widest_allowed(disp, g.doffs_px)
    assert r.d_min >= max(lo, math.ceil(-g.doffs_px)) and r.d_max <= hi, (r, lo, hi)


def test_matches_obey_the_epipolar_constraint():
    left, right, disp = slanted_pair(h=240, w=320)
    m = feature_matches(left, right)
    assert np.all(np.abs(m[:, 3]) <= 1.5)       # the stated band, px
    truth = disp[np.rint(m[:, 1]).astype(int), np.rint(m[:, 0]).astype(int)]
    # blurred random texture, exact warp: nearly every match is right; 1 px covers the
    # keypoints' localisation on coarse octaves
    assert np.mean(np.abs(m[:, 2] - truth) <= 1.0) > 0.95


@pytest.mark.parametrize("rows", [3, -2])
def test_rows_offset_by_a_few_pixels_keep_their_matches(rows):
    left, right, disp = slanted_pair(h=240, w=320)
    off = np.roll(right, rows, axis=0)            # the right view's content moved down by rows
    m0, m = feature_matches(left, right), feature_matches(left, off)
    # the band follows the rows' offset: about as many matches as on the aligned pair (without
    # it none pass a 1.5 px band at 3 px; the roll changes the features of a few rows at the
    # top and bottom, 2620 of 2685 kept at 3 rows, so 90 %), their row differences about the
    # offset (SIFT keypoints localise to about 0.07 px, docs/calibration.md; the median of
    # thousands within 0.2 px)
    assert len(m) >= 0.9 * len(m0), (len(m), len(m0))
    assert abs(np.median(m[:, 3]) - rows) < 0.2
    r0, r = search_range(left, right), search_range(left, off)
    # the range holds the truth, and moves by at most a pixel at either end from the aligned
    # pair's (the roll brings other rows in at the top or bottom, a few other features)
    assert r.d_min <= disp.min() and r.d_max > disp.max()
    assert abs(r.d_min - r0.d_min) <= 1 and abs(r.d_max - r0.d_max) <= 1


def test_aligned_pair_keeps_the_band_about_zero():
    left, right, disp = slanted_pair(h=240, w=320)
    m = feature_matches(left, np.roll(right, 0, axis=0))
    # a pair offset by less than half a pixel is not re-centred: the band is |dy| <= 1.5
    assert np.all(np.abs(m[:, 3]) <= 1.5) and abs(np.median(m[:, 3])) < 0.5


@pytest.mark.parametrize("kind", ["flat", "faint noise"])
def test_no_texture_gives_a_reason_not_a_range(kind):
    rng = np.random.default_rng(0)
    grey = np.full((240, 320), 128.0)
    if kind == "faint noise":                      # one grey level of sensor noise, no texture
        grey = grey + rng.normal(0, 1.0, grey.shape)
    left = np.clip(grey, 0, 255).astype(np.uint8)
    r = search_range(left, np.roll(left, 5, axis=1))
    assert not r.found and r.d_max is None
    assert "feature matches" in r.reason and "needs 30" in r.reason


def test_percentiles_ignore_a_few_wrong_matches():
    # 200 matches on 20..40 px and 3 wrong ones far away: the 1st/99th percentiles stay put
    d = np.r_[np.linspace(20, 40, 200), [-50.0, 300.0, 310.0]]
    r = range_from_disparities(d, 640)
    assert r.d_min >= 20 / FAR - MARGIN_PX - 1 and r.d_max <= 40 * NEAR + MARGIN_PX + 2


def test_range_is_clipped_to_the_image():
    r = range_from_disparities(np.linspace(300, 630, 100), 640)
    assert r.d_max == 640 and r.d_max - r.d_min <= 640
    r = range_from_disparities(np.linspace(-600, -590, 100), 640, floor_px=-640)
    assert r.d_min >= 1 - 640


@pytest.mark.data
@pytest.mark.slow
def test_middlebury_2014_ground_truth_inside(shared_data):
    from workflow.io.middlebury import find_scenes, load_scene

    scenes = find_scenes(shared_data / "middlebury_2014_quarter")
    assert len(scenes) == 7
    for files in scenes:
        s = load_scene(files)
        r = search_range(s.left, s.right, floor_px=-s.calib.doffs_px)
        gt = s.gt[np.isfinite(s.gt)]
        # the brief's bar: >= 99 % of the ground truth inside (measured: 100 % on all seven)
        assert _inside(gt, r) >= 0.99, (files.name, r)
        # narrower than twice Middlebury's conservative bound ndisp (measured 1.34-1.71 x; the
        # quarter-width search of before is 2.5-2.9 x)
        assert r.d_max - r.d_min <= 2 * s.calib.ndisp, (files.name, r)
