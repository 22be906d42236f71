"""Fattened depth edges (workflow.core.fill_edges): kept matches that a matching window carried
from a nearer surface across a depth step onto the farther one's pixels are not trusted, against
exact synthetic truth."""

from __future__ import annotations

from dataclasses import replace

import cv2
import numpy as np

from workflow.core.fill_edges import unfatten
from workflow.core.fill_options import FillOptions
from workflow.core.mondrian import MATCHED, fill

H, W = 80, 160
FG_D = 30.0                       # exact disparity of the box in front
FG = (70, 110)                    # the box's columns in the left view
FAT_L, FAT_R = 3, 5               # the fattening: the box's value carried onto the wall (px)
OCC = (50, FG[0] - FAT_L)         # the rest of the band the box hides from the right camera


def wall_d(x):
    """The wall's exact disparity (px): a plane slanted about the vertical."""
    return 8.0 + 0.03 * np.asarray(x, np.float64)


STRIPE = (FG[1], FG[1] + 8)       # a green stripe on the wall, just right of the box


def _texture(rng, lo, hi, shape):
    """Smooth random colour texture between the BGR colours ``lo`` and ``hi``."""
    t = cv2.GaussianBlur(rng.random(shape + (3,)).astype(np.float32), (0, 0), 1.0)
    t = (t - t.min()) / (t.max() - t.min())
    return np.asarray(lo, np.float32) + t * (np.asarray(hi, np.float32) - np.asarray(lo))


def _pair():
    """A blue-grey textured wall (8 px + 0.03 px per column) with a green stripe 8 px wide
    just right of a red textured box (30 px, columns 70-109) in front of it: both views
    rendered from the surfaces' own textures (the right view sees the wall point u at
    ``u - d(u)``, linearly interpolated, and the box at ``x - 30``), the exact left disparity,
    and the matches a window matcher with a left-right check gives: the truth, with the band
    the box hides from the right camera (columns 50-69: wall points u with u - d(u) >= 40)
    unmatched except its last 3 px, and the box's value carried 3 px to its left and 5 px to
    its right (over most of the stripe), as a window straddling the step would. The stripe is a
    colour segment of its own whose matches are then mostly the box's: its plane is the box's,
    so the fill's override of matches off their segment's plane cannot see the fattening there
    (Middlebury: narrow background strips between objects, the insides of ArtL's rings)."""
    rng = np.random.default_rng(3)
    wall = _texture(rng, (140, 100, 60), (210, 150, 100), (H, W + 20))   # indexed by left u
    box = _texture(rng, (20, 40, 150), (70, 90, 230), (H, FG[1] - FG[0]))
    wall[:, STRIPE[0]:STRIPE[1]] = _texture(rng, (60, 150, 40), (110, 210, 90),
                                            (H, STRIPE[1] - STRIPE[0]))
    u = np.arange(W + 20, dtype=np.float64)
    left = wall[:, :W].copy()
    left[:, FG[0]:FG[1]] = box
    src_u = np.interp(np.arange(W, dtype=np.float64), u - wall_d(u), u)  # right x -> wall u
    u0 = np.clip(np.floor(src_u).astype(int), 0, W + 18)
    t = (src_u - u0)[None, :, None]
    right = (1 - t) * wall[:, u0] + t * wall[:, u0 + 1]
    right[:, FG[0] - int(FG_D):FG[1] - int(FG_D)] = box
    truth = np.broadcast_to(wall_d(np.arange(W))[None], (H, W)).astype(np.float32).copy()
    truth[:, FG[0]:FG[1]] = FG_D
    matched = truth.copy()
    matched[:, FG[0] - FAT_L:FG[0]] = FG_D
    matched[:, FG[1]:FG[1] + FAT_R] = FG_D
    matched[:, OCC[0]:OCC[1]] = np.inf
    return (np.clip(left, 0, 255).astype(np.uint8), np.clip(right, 0, 255).astype(np.uint8),
            truth, matched)


def test_fattened_band_is_found_and_only_it():
    left, _, truth, matched = _pair()
    kept = np.isfinite(matched)
    drop = unfatten(left, kept, matched, reach_px=6)
    fat = np.abs(matched - truth) > 0                   # inf - truth > 0 too: exclude those
    fat &= kept
    right_band = fat & (np.arange(W)[None] >= FG[1])
    # every fattened pixel right of the box has the stripe's colour and lies at most 5 px
    # from the step: all are found (the reach is 6); a box or wall pixel is never dropped
    assert drop[right_band].all()
    assert not drop[~fat].any()
    # the 3 px left of the box border the unmatched band, 17 px wide: no step between kept
    # neighbours there, so they stay (a limit, docs/planefill.md "Fattened edges")
    assert not drop[fat & ~right_band].any()
    # nothing to find without a step: the wall's disparity alone (no box) is left alone
    wall_only = np.broadcast_to(wall_d(np.arange(W))[None], (H, W)).astype(np.float32)
    assert not unfatten(left, np.ones((H, W), bool), wall_only, reach_px=6).any()
    # the walk starts at the step and stops after reach_px: with 3 px the two fattened
    # columns nearest the box stay (and the nearer side's colour is then sampled 3 px in, on
    # the band itself, so fewer go at all), and still no other pixel
    d3 = unfatten(left, kept, matched, reach_px=3)
    assert not d3[:, FG[1]:FG[1] + 2].any() and d3.sum() < drop.sum() and not d3[~fat].any()


def test_fill_puts_the_band_back_on_the_wall():
    left, right, truth, matched = _pair()
    conf = np.ones_like(matched)
    fat = np.abs(matched - truth) > 0
    res = {}
    for px in (0, 6):
        dense, src = fill(left, right, matched, conf, 0, 47, replace(FillOptions(),
                                                                       unfatten_px=px))
        assert np.isfinite(dense).all() and dense.min() >= 0 and dense.max() <= 47
        res[px] = (np.abs(dense - truth), src)
    err0, src0 = res[0]
    err6, src6 = res[6]
    band = fat & (np.arange(W)[None] >= FG[1])
    # before: the stripe's band keeps the box's 30 px (22 px off) as kept matches
    assert np.mean(err0[band] > 2) > 0.95 and np.all(src0[band] == MATCHED)
    # after: the stripe's plane comes from its 3 remaining columns of matches (the wall's
    # plane, exact) or the band takes the background side of its row (the wall's nearest match,
    # 5 px x 0.03 px/px off): bad-2 <= 2 % (a stray row where the vertical median meets the box)
    assert np.mean(err6[band] > 2) <= 0.02 and not np.any(src6[band] == MATCHED)
    # and nothing else changes for the worse (the occluded band left of the box is the border
    # step's, the same before and after)
    assert np.mean(err6[~band] > 2) <= np.mean(err0[~band] > 2) + 1e-9
