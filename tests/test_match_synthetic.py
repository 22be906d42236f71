"""Window matching on synthetic rectified pairs with exact disparity.

A random, band-limited texture is painted on a slanted plane. In the left view the plane's
disparity is exactly ``d = a x + b y + c``; the right view is the texture resampled at
``x = (x' + b y + c) / (1 - a)`` (the left pixel that lands on right pixel ``x'``).
"""

from __future__ import annotations

import tracemalloc

import cv2
import numpy as np
import pytest

from tests.synthetic import slanted_pair, step_pair
from tests.tolerances import (SLANTED_PLANE_MEDIAN_ERROR_PX, SUBPIXEL_MEDIAN_ERROR_PX,
                              TEXTURED_INTERIOR_MATCHED_SHARE)
from workflow.core.matching import MatchOptions, match
from workflow.core.stereo_methods import METHODS


def _interior(disp, margin):
    m = np.zeros(disp.shape, bool)
    m[margin:-margin, margin + 24:-margin] = True  # left columns have no partner at large d
    return m


@pytest.mark.parametrize("method", ["window", "window-scanfill"])
def test_slanted_plane_median_error_below_0p2(method):
    left, right, gt = slanted_pair()
    res = METHODS[method](left, right, 0, 32)
    m = _interior(gt, 8) & np.isfinite(res.disparity)
    err = np.abs(res.disparity[m] - gt[m])
    # the requirement for synthetic slanted planes: median absolute error < 0.2 px
    assert np.median(err) < SLANTED_PLANE_MEDIAN_ERROR_PX
    # and the estimate is dense there (LR check keeps >= 95 % of well-textured interior pixels)
    assert m.sum() >= TEXTURED_INTERIOR_MATCHED_SHARE * _interior(gt, 8).sum()


@pytest.mark.parametrize("cost", ["sad", "ssd", "zncc", "census"])
def test_every_cost_finds_the_plane(cost):
    left, right, gt = slanted_pair(seed=3)
    res = match(left, right, 0, 32, MatchOptions(cost=cost, window_px=7, median_px=0))
    m = _interior(gt, 8) & np.isfinite(res.disparity)
    # sub-pixel parabola on any of the costs: median error well under half a pixel (0.25 px)
    assert np.median(np.abs(res.disparity[m] - gt[m])) < SUBPIXEL_MEDIAN_ERROR_PX


def test_colour_matching_uses_all_channels():
    # three independent textures as B, G, R; the grey image (a weighted sum) keeps less contrast
    gt = None
    chans_l, chans_r = [], []
    for seed in (10, 11, 12):
        left, right, gt = slanted_pair(seed=seed)
        chans_l.append(left[:, :, 0])
        chans_r.append(right[:, :, 0])
    left, right = np.dstack(chans_l), np.dstack(chans_r)
    m = _interior(gt, 8)
    for cost in ("sad", "ssd"):
        res = match(left, right, 0, 32, MatchOptions(cost=cost, colour=True, window_px=5,
                                                     median_px=0))
        ok = np.isfinite(res.disparity[m])
        # same sub-pixel bound as the grey costs (0.25 px), on colour sums
        assert np.median(np.abs(res.disparity[m][ok] - gt[m][ok])) < SUBPIXEL_MEDIAN_ERROR_PX
        assert ok.mean() > TEXTURED_INTERIOR_MATCHED_SHARE


def test_subpixel_refinement_reduces_error():
    left, right, gt = slanted_pair(seed=4)
    m = _interior(gt, 8)
    err = {}
    for sub in (False, True):
        d = match(left, right, 0, 32, MatchOptions(subpixel=sub, median_px=0)).disparity
        err[sub] = np.median(np.abs(d[m] - gt[m]))
    # integer disparities of a slanted plane are off by ~0.25 px on average; the parabola must
    # at least halve that
    assert err[True] < 0.5 * err[False]


def test_adaptive_window_and_pruning_run_on_plane():
    left, right, gt = slanted_pair(seed=5)
    m = _interior(gt, 10)
    adaptive = match(left, right, 0, 32, MatchOptions(cost="sad", aggregation="adaptive",
                                                      median_px=0)).disparity
    pruned = match(left, right, 0, 32, MatchOptions(cost="ssd", prune_delta=30,
                                                    median_px=0)).disparity
    for d in (adaptive, pruned):
        ok = np.isfinite(d[m])
        # within 1 px of the plane on at least 95 % of the interior (noise-free texture)
        assert np.mean(ok & (np.abs(np.where(ok, d[m], 0) - gt[m]) <= 1)) > \
            TEXTURED_INTERIOR_MATCHED_SHARE


def test_pruning_with_zero_threshold_removes_every_candidate():
    left, right, _ = slanted_pair(seed=6)
    d = match(left, right, 0, 16, MatchOptions(cost="sad", prune_delta=0.0, lr_check_px=None,
                                               median_px=0)).disparity
    assert not np.isfinite(d).any()  # |dI| < 0 is never true: nothing may be matched


def test_lr_check_rejects_occluded_band_and_fill_uses_background():
    left, right, gt, hidden = step_pair()
    res = match(left, right, 0, 24, MatchOptions(median_px=0))
    rows = slice(10, -10)
    hid = hidden[rows]
    assert hid.sum() > 0
    # most hidden pixels fail the left-right check (a few at the band's edge may pass: 80 %)
    assert np.mean(~res.matched[rows][hid]) > 0.8
    filled = match(left, right, 0, 24, MatchOptions(median_px=0, fill=True)).disparity[rows]
    # the fill takes the background (lower) disparity: within 1 px of d_back on 90 % of the band
    assert np.mean(np.abs(filled[hid] - 4) <= 1) > 0.9


def test_result_does_not_depend_on_thread_count():
    left, right, _ = slanted_pair(h=160, seed=7)
    a = match(left, right, 0, 32, MatchOptions(), threads=1)
    b = match(left, right, 0, 32, MatchOptions(), threads=3)
    np.testing.assert_array_equal(a.disparity, b.disparity)
    np.testing.assert_array_equal(a.confidence, b.confidence)


def test_memory_does_not_grow_with_disparity_range():
    left, right, _ = slanted_pair(h=200, w=300, seed=8)
    peaks = []
    for n in (16, 128):
        tracemalloc.start()
        match(left, right, 0, n, MatchOptions(), threads=1)
        peaks.append(tracemalloc.get_traced_memory()[1])
        tracemalloc.stop()
    # a cost volume would grow 8x; streaming over disparities keeps the peak within 1.5x
    assert peaks[1] < 1.5 * peaks[0]


def test_confidence_in_unit_range_and_zero_where_unmatched():
    left, right, _, _ = step_pair()
    res = match(left, right, 0, 24, MatchOptions(median_px=0))
    assert res.confidence.dtype == np.float32
    assert res.confidence.min() >= 0 and res.confidence.max() <= 1
    assert np.all(res.confidence[~res.matched] == 0)
    assert res.confidence[res.matched].mean() > 0.1  # textured matches are not all "unsure"


@pytest.mark.parametrize("bad", [dict(cost="nope"), dict(window_px=4), dict(aggregation="x"),
                                 dict(median_px=7), dict(uniqueness=1.5),
                                 dict(cost="census", aggregation="adaptive")])
def test_invalid_options_are_rejected(bad):
    left, right, _ = slanted_pair(h=40, w=60)
    with pytest.raises(ValueError):
        match(left, right, 0, 8, MatchOptions(**bad))


def test_uniqueness_rejects_ambiguous_matches_on_a_periodic_pattern():
    h, w = 60, 120
    stripes = (127 + 100 * np.sin(2 * np.pi * np.arange(w + 32) / 8.0)).astype(np.float32)
    tex = np.broadcast_to(stripes, (h, w + 32))
    left = cv2.cvtColor(tex[:, :w].astype(np.uint8), cv2.COLOR_GRAY2BGR)
    right = cv2.cvtColor(tex[:, 5:5 + w].astype(np.uint8), cv2.COLOR_GRAY2BGR)
    plain = match(left, right, 0, 24, MatchOptions(cost="sad", lr_check_px=None, median_px=0))
    unique = match(left, right, 0, 24, MatchOptions(cost="sad", lr_check_px=None, median_px=0,
                                                    uniqueness=0.1))
    # a period-8 pattern searched over 24 disparities has 3 equal minima wherever all 24
    # candidates exist (x >= 24): uniqueness must reject all of them, the plain WTA keeps them
    assert np.isfinite(plain.disparity[:, 24:]).mean() > 0.9
    assert np.isfinite(unique.disparity[:, 24:]).mean() == 0


def test_census_codes_and_hamming_cost_match_a_direct_computation():
    from workflow.core.costs import Census, census_transform

    rng = np.random.RandomState(13)
    left = rng.randint(0, 256, (9, 11)).astype(np.uint8)
    right = rng.randint(0, 256, (9, 11)).astype(np.uint8)
    pad_l = np.pad(left, 2, mode="edge")
    pad_r = np.pad(right, 2, mode="edge")

    def code(pad, y, x):
        bits = [pad[y + dy, x + dx] < pad[y + 2, x + 2]
                for dy in range(5) for dx in range(5) if (dy, dx) != (2, 2)]
        return sum(int(b) << i for i, b in enumerate(bits))

    planes = census_transform(left, 5)
    packed = sum(p.astype(np.int64) << (8 * k) for k, p in enumerate(planes))
    expect = np.array([[code(pad_l, y, x) for x in range(11)] for y in range(9)])
    np.testing.assert_array_equal(packed, expect)
    cost = Census(left, right, (0, 4)).slice(3)
    for y, x in ((0, 3), (4, 7), (8, 10)):
        assert cost[y, x] == bin(code(pad_l, y, x) ^ code(pad_r, y, x - 3)).count("1")
