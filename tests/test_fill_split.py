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


def test_nearest_zero_is_scipys_feature_transform_without_importing_ndimage():
    """paint's nearest seed comes from scipy's compiled transform loaded on its own (the
    package import is a fixed start-up cost of the command): the indices must be those of
    ``distance_transform_edt`` exactly, ties between equally near seeds included (a grid of
    sparse zeros has many), and the command's import of the fill must not load scipy.ndimage."""
    import os
    import subprocess
    import sys
    from pathlib import Path

    from scipy import ndimage

    from workflow.core.fill_split import _pixels_of, nearest_zero

    rng = np.random.default_rng(3)
    for shape, frac in (((37, 53), 0.02), ((64, 9), 0.2), ((1, 40), 0.1), ((50, 50), 0.001)):
        box = rng.random(shape) >= frac
        box.flat[rng.integers(box.size)] = False            # at least one seed
        iy, ix = nearest_zero(box)
        ref = ndimage.distance_transform_edt(box, return_distances=False, return_indices=True)
        np.testing.assert_array_equal(iy, ref[0])
        np.testing.assert_array_equal(ix, ref[1])
    labels = rng.integers(0, 7, (30, 41))
    for seg, (ys, xs) in zip([5, 0, 3], _pixels_of(labels, [5, 0, 3]), strict=True):
        ry, rx = np.nonzero(labels == seg)
        np.testing.assert_array_equal(ys, ry)
        np.testing.assert_array_equal(xs, rx)
    # and a later import of scipy.ndimage is the usual one (its compiled module an attribute)
    code = ("import sys, numpy as np; from workflow.core.fill_split import nearest_zero; "
            "nearest_zero(np.ones((3, 3), bool) ^ np.eye(3, dtype=bool)); "
            "print('scipy.ndimage' in sys.modules); import scipy.ndimage as nd; "
            "print(hasattr(nd, '_nd_image'))")
    env = {**os.environ, "PYTHONPATH": str(Path(__file__).resolve().parents[1])}
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         check=True, env=env).stdout.split()
    assert out == ["False", "True"]
