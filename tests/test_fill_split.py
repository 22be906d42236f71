"""Segments whose own matches lie on several planes (core/fill_split.py; docs/planefill.md,
"Segments on several planes").

A textured wall (10 px + 0.01 px per column) with a half cylinder in front of it (20 px at its
silhouette, 32 px on its axis) carries the same texture, so colour segmentation cannot tell the two
apart: the cylinder and the wall around it share segments. The matches are the exact disparity
plus 0.1 px noise on every other 4-column band (a matcher with partial but correct matches), the
right view the left one warped by the exact disparity. Before, each such segment took the RANSAC
plane of its matches, the wall's (most of its matches lie on it), and gave it to the cylinder's
unmatched bands: 63 % of the cylinder off by more than 2 px. Now the matches the wall's plane
leaves out get planes of their own and each unmatched pixel takes the plane of the nearest match
on one of them.
"""

from __future__ import annotations

import cv2
import numpy as np

import workflow.core.mondrian as M
from workflow.core.fill_options import FillOptions

H, W = 160, 320


def _wall_and_cylinder():
    rng = np.random.default_rng(1)
    y, x = np.mgrid[0:H, 0:W].astype(np.float64)
    truth = 10.0 + 0.01 * x
    cyl = (np.abs(x - 170.0) < 50.0) & (y > 30) & (y < 130)
    truth = np.where(cyl, 20.0 + 12.0 * np.sqrt(np.clip(1 - ((x - 170.0) / 50.0) ** 2, 0, 1)),
                     truth)
    tex = cv2.GaussianBlur(rng.normal(0, 1, (H, W)), (0, 0), 1.0)
    left = np.clip(128 + 20 * tex / tex.std(), 0, 255).astype(np.uint8)
    # the right view: every left pixel moved to x - d, the nearest surface winning (z-buffer)
    right, best = left.copy(), np.full((H, W), -np.inf)
    xr = np.rint(x - truth).astype(int)
    for r, c in zip(*np.nonzero((xr >= 0) & (xr < W))):
        if truth[r, c] > best[r, xr[r, c]]:
            best[r, xr[r, c]] = truth[r, c]
            right[r, xr[r, c]] = left[r, c]
    disp = np.where(x % 8 < 4, truth + rng.normal(0, 0.1, truth.shape), np.inf)
    bgr = lambda g: np.dstack([g] * 3)
    return bgr(left), bgr(right), truth, disp.astype(np.float32), cyl


def test_cylinder_in_front_of_a_wall_of_the_same_texture():
    left, right, truth, disp, cyl = _wall_and_cylinder()
    one = M.fill(left, right, disp, np.ones_like(disp), 0, 63, FillOptions(split_planes=1))[0]
    dense, source = M.fill(left, right, disp, np.ones_like(disp), 0, 63, FillOptions())
    assert np.isfinite(dense).all() and dense.min() >= 0 and dense.max() <= 63
    kept = source == M.MATCHED
    assert np.array_equal(dense[kept], disp[kept])
    bad_one = 100 * (np.abs(one - truth) > 2)[cyl].mean()
    bad = 100 * (np.abs(dense - truth) > 2)[cyl].mean()
    # one plane per segment: 60.4 % of the cylinder bad (the wall's plane in its unmatched
    # bands); measured 3.4 % with the pieces (4 planes per segment found before the matches left
    # are too few; 2 / 3 pieces: 24.5 / 10.6 %): pixels next to the silhouette, where the nearest
    # piece is the wall's, and where one facet meets the next
    assert bad_one >= 40.0
    assert bad <= 8.0
    # the wall away from the cylinder is unchanged: its matches lie on one plane
    away = np.zeros_like(cyl)
    away[:, :80] = True
    assert np.array_equal(dense[away], one[away])


def test_planar_segments_are_not_split():
    """Matches on one plane (with 0.1 px noise) give exactly the one-plane fill."""
    left, right, truth, disp, _ = _wall_and_cylinder()
    flat = (10.0 + 0.01 * np.arange(W, dtype=np.float64))[None].repeat(H, 0)
    disp = np.where(np.isfinite(disp), flat + (disp - truth), np.inf).astype(np.float32)
    one = M.fill(left, right, disp, np.ones_like(disp), 0, 63, FillOptions(split_planes=1))[0]
    dense = M.fill(left, right, disp, np.ones_like(disp), 0, 63, FillOptions())[0]
    assert np.array_equal(dense, one)
