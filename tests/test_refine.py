"""Sub-pixel refinement (workflow.core.refine) on synthetic pairs with exact truth."""

from __future__ import annotations

import numpy as np
import pytest

from tests.synthetic import step_pair
from workflow.core.refine import (
    DIVERGED,
    FLAT,
    NO_SUPPORT,
    REFINED,
    predict_unrefined,
    refine_disparity,
    refine_matches,
)
from workflow.core.refine_options import RefineOptions
from workflow.core.stereo_methods import METHODS


def _texture(x, y, seed=1, n=60):
    """A band-limited texture defined everywhere (a sum of plane waves below 0.22 cycles / px),
    so that a view at any sub-pixel position is exact, not an interpolation."""
    rng = np.random.default_rng(seed)
    out = np.zeros_like(x)
    for _ in range(n):
        f, th, ph = rng.uniform(0.02, 0.22), rng.uniform(0, np.pi), rng.uniform(0, 2 * np.pi)
        out += np.cos(2 * np.pi * f * (np.cos(th) * x + np.sin(th) * y) + ph)
    return 128 + 100 * out / np.abs(out).max()


def slanted_plane(h=120, w=200, d0=12.3, gx=0.06, gy=0.04, noise=1.0, seed=0):
    """Left and right uint8 views of the plane ``d = d0 + gx x + gy y`` and its exact disparity.

    The left pixel (x, y) shows texture point (x, y); the right pixel x' shows the point whose
    left column x satisfies x' = x - d(x, y), i.e. x = (x' + d0 + gy y) / (1 - gx). Camera noise
    ``noise`` grey levels, then rounding to uint8."""
    y, x = np.mgrid[0:h, 0:w].astype(np.float64)
    left = _texture(x, y)
    right = _texture((x + d0 + gy * y) / (1 - gx), y)
    rng = np.random.default_rng(seed)

    def camera(img):
        return np.clip(np.rint(img + rng.normal(0, noise, img.shape)), 0, 255).astype(np.uint8)
    return camera(left), camera(right), (d0 + gx * x + gy * y).astype(np.float32)


@pytest.fixture(scope="module")
def plane():
    return slanted_plane()


def _rms(d, truth, mask):
    ok = mask & np.isfinite(d)
    return float(np.sqrt(np.mean((d[ok] - truth[ok]) ** 2))), ok


@pytest.mark.parametrize("method", ["census-box", "sgm-census"])
def test_refined_slanted_plane_beats_the_parabola(plane, method):
    left, right, truth = plane
    mask = np.zeros(truth.shape, bool)
    mask[6:-6, 30:-6] = True          # columns below 30 may have no partner (d up to 26)
    # sgm-census with its former sub-pixel fit, the parabola on the 5 x 5 square (its default,
    # the equiangular fit on a sparse 9 x 9 square, gives 0.041 px here: tests/test_subpix.py)
    extra = ({"subpixel_fit": "parabola", "subpixel_window_px": 5, "subpixel_step_px": 1}
             if method == "sgm-census" else {})
    base = METHODS[method](left, right, 0, 32, refine="parabola", **extra).disparity
    lk = METHODS[method](left, right, 0, 32, refine="lk", **extra).disparity
    rms_p, ok = _rms(base, truth, mask)
    rms_lk, ok_lk = _rms(lk, truth, mask)
    assert np.array_equal(ok, ok_lk)  # refinement never adds or removes a match
    assert ok.sum() > 0.9 * mask.sum()
    # measured: parabola 0.072-0.076 px (pixel locking, a fronto-parallel window on a slant),
    # lk 0.019 px (the noise floor of a 9 x 9 window at sigma 1 grey level); a factor 2.5 and
    # 0.035 px leave room for other textures and noise draws, and fail if the slant or the
    # interpolation were wrong (fronto-parallel lk: about 0.05 px)
    assert rms_lk < rms_p / 2.5, (rms_p, rms_lk)
    assert rms_lk < 0.035
    assert abs(float(np.mean((lk - truth)[ok]))) < 0.01   # no bias


def test_bounded_and_only_where_matched(plane):
    left, right, truth = plane
    d = np.round(truth).astype(np.float32)       # whole pixels, as without any sub-pixel step
    d[:, :40] = np.inf
    d[50:60, 100:110] = truth[50:60, 100:110] + 3.0    # a wrong match: > max_shift away
    opts = RefineOptions()
    out, status = refine_disparity(left, right, d, opts)
    assert np.all(np.isinf(out[:, :40]))
    f = np.isfinite(d)
    moved = np.abs(out[f] - d[f])
    assert moved.max() <= opts.max_shift_px + 1e-6
    # from whole pixels the refinement finds the sub-pixel truth (error 0.5 px -> ~0.02 px)
    inner = np.zeros(truth.shape, bool)
    inner[6:-6, 46:-6] = True
    inner[40:70, 90:120] = False
    rms, _ = _rms(out, truth, inner)
    assert rms < 0.035
    assert (status[inner] == REFINED).mean() > 0.98


def _holed(truth):
    """Whole-pixel matches of the plane with a 60 x 70 px hole and single matches 8 px apart
    amid it, wrong by 1.5 px (within max_shift_px): ``(d, hole, lone)``."""
    d = np.round(truth).astype(np.float32)
    d[:, :40] = np.inf
    hole = np.zeros(truth.shape, bool)
    hole[30:90, 80:150] = True
    d[hole] = np.inf
    lone = np.zeros(truth.shape, bool)
    lone[34:86:8, 84:146:8] = True
    d[lone] = truth[lone] + 1.5
    return d, hole, lone


def test_strict_drops_lone_matches_and_keeps_the_rest(plane):
    left, right, truth = plane
    d, hole, lone = _holed(truth)
    lk = refine_matches("lk", left, right, d)
    strict = refine_matches("lk-strict", left, right, d)
    assert np.array_equal(refine_matches("parabola", left, right, d), d)
    # lk has no window support for them; within 8 px (predict_px // 2) of the hole's rim it
    # replaces them by the plane of the refined matches around (test_unrefined_...), deeper in
    # it keeps the wrong values; lk-strict drops them all
    deep = lone & ~_near_rim(hole, 8)
    assert deep.sum() >= 10 and np.allclose(lk[deep], d[deep])
    assert np.all(np.isinf(strict[lone]))
    # on the supported part of the plane it drops (almost) nothing and changes no value:
    # away from the hole's and the image's borders every window is fully supported
    inner = np.zeros(truth.shape, bool)
    inner[6:-6, 46:-6] = True
    inner[22:98, 72:158] = False
    assert np.isfinite(strict[inner]).mean() > 0.995
    kept = np.isfinite(strict)
    assert np.array_equal(strict[kept], lk[kept])


def _near_rim(hole, r):
    """Pixels of ``hole`` whose (2 r + 1) square reaches outside it."""
    import cv2

    inner = cv2.erode(hole.astype(np.uint8), np.ones((2 * r + 1, 2 * r + 1), np.uint8),
                      borderType=cv2.BORDER_CONSTANT, borderValue=1)
    return hole & ~inner.astype(bool)


def test_unrefined_matches_take_their_neighbours_plane(plane):
    """A match lk cannot refine (NO_SUPPORT: alone amid a hole; DIVERGED: wrong by more than
    max_shift_px) gets the value the plane of the refined matches around it predicts: no wrong
    value kept, no hole made (issue 16: on the turntable those matches were 6.7-8 mm RMS off
    and carried 40-82 % of the box sides' squared error)."""
    left, right, truth = plane
    d, hole, lone = _holed(truth)                # lone: NO_SUPPORT, wrong by 1.5 px
    far = np.zeros(truth.shape, bool)
    far[10:20:3, 60:70:3] = True
    d[far] = truth[far] + 2.8                    # DIVERGED: beyond max_shift_px (2 px)
    refined, status = refine_disparity(left, right, d)
    assert np.all(status[lone] == NO_SUPPORT) and np.all(status[far] == DIVERGED)
    out, done = predict_unrefined(refined, status)
    # their 17 x 17 square reaches 2 rows or columns of refined matches (one alone does not
    # fix the plane's slant across it) or none
    rim, deep = lone & _near_rim(hole, 7), lone & ~_near_rim(hole, 8)
    assert rim.sum() >= 10 and deep.sum() >= 10
    assert np.all(done[rim | far]) and not done[deep].any()
    # measured: 0.002-0.03 px off (the plane of 0.02 px refined matches, extrapolated up to
    # 8 px beyond them); 0.06 px is a tenth of the pixel-locked input's error, and a fit that
    # took the wrong value itself in (1.5 or 2.8 px) or a wrong slant fails it
    assert np.abs(out[rim | far] - truth[rim | far]).max() < 0.06
    assert np.array_equal(out[~done], refined[~done])        # nothing else changes
    assert np.array_equal(np.isfinite(out), np.isfinite(d))  # no hole, no new match
    lk = refine_matches("lk", left, right, d)
    assert np.array_equal(lk, out)


def test_untextured_pixels_keep_their_disparity():
    left = np.full((80, 120), 128, np.uint8)
    right = left.copy()
    d = np.full(left.shape, 10.4, np.float32)
    out, status = refine_disparity(left, right, d)
    assert np.array_equal(out, d)
    # flat at every window size (up to 33 x 33: inside the image around the centre)
    assert np.all(status[30:50, 45:75] == FLAT)


def test_depth_edge_is_not_smeared():
    # a fronto-parallel strip before a background: windows across the edge leave the other
    # surface out (its matches are off the pixel's plane), so the edge does not get worse
    left, right, truth, hidden = step_pair()
    base = METHODS["census-box"](left, right, 0, 24).disparity
    lk = METHODS["census-box"](left, right, 0, 24, refine="lk").disparity
    mask = np.zeros(truth.shape, bool)
    mask[5:-5, 30:-5] = True
    mask &= ~hidden
    ok = mask & np.isfinite(base)
    bad_p = np.mean(np.abs(base - truth)[ok] > 0.5)
    bad_lk = np.mean(np.abs(lk - truth)[ok] > 0.5)
    # measured 0.33 % (parabola) and 0.43 % (lk) of the 10 325 pixels off by > 0.5 px: lk
    # pulls about ten pixels beside the edge (a fattened neighbour's plane); 0.002 (about 20
    # pixels) allows that, an edge smeared by a 3 px band over its 90 rows (2.6 %) fails
    assert bad_lk <= bad_p + 0.002, (bad_p, bad_lk)


def test_every_matcher_family_takes_refine_from_the_match_stage():
    from workflow.core.stereo_methods import option_problem

    for method in ("window", "sgm-census", "census-box", "window-planefill"):
        assert option_problem(method, {"refine": "lk"}) is None
        assert option_problem(method, {"refine": "lk-strict"}) is None
    with pytest.raises(ValueError, match="refine"):
        METHODS["census-box"](np.zeros((8, 40), np.uint8), np.zeros((8, 40), np.uint8), 0, 8,
                              refine="cubic")


def test_strict_matcher_drops_matches_with_their_confidence(plane):
    left, right, truth = plane
    lk = METHODS["census-box"](left, right, 0, 32, refine="lk")
    strict = METHODS["census-box"](left, right, 0, 32, refine="lk-strict")
    m_lk, m_strict = lk.source == 1, strict.source == 1
    dropped = m_lk & ~m_strict
    assert not (m_strict & ~m_lk).any()       # it only removes
    assert np.all(np.isinf(strict.disparity[dropped])) and np.all(strict.confidence[dropped] == 0)
    # on this clean plane the refinement confirms every match away from the image borders
    # (measured: none of 16 k inside the margin; 237 of 22 k in all, in the columns whose
    # partner leaves the right image); a strict test that dropped good matches fails here
    inner = np.zeros(truth.shape, bool)
    inner[6:-6, 46:-6] = True
    assert dropped[inner].mean() < 0.002
