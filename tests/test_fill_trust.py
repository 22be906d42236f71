"""The trusted plane fill: exact synthetic truth for an untextured noisy wall, bounded planes,
and the camera-noise estimate (workflow.core.fill_trust, core.mondrian.fill)."""

from __future__ import annotations


import numpy as np
import pytest

from workflow.core.fill_options import FillOptions
from workflow.core.fill_trust import noise_sigma
from workflow.core.mondrian import MATCHED, fill
from workflow.core.stereo_methods import METHODS
from workflow.synth.primitives import Rect
from workflow.synth.rectified import render_rectified_pair
from workflow.synth.textures import Noise, Solid

# the camera noise for the untextured-wall case (grey levels)
WALL_NOISE_SIGMA = 2.0


@pytest.fixture(scope="module")
def wall_pair():
    """A textured object 1 m away in front of an untextured grey wall (1.6 m, slanted by 14 deg
    about the vertical) with a textured backdrop at 4 m beside it; camera noise sigma = 2.
    Disparities 12.5 (backdrop) to 50 px (object), f = 500 px, B = 100 mm."""
    prims = [Rect.facing([0, 0, 4000], [0, 0, -1], (16000, 12000),
                         Noise((0.1, 0.1, 0.1), (0.9, 0.9, 0.9), 40.0, 4, 3), name="backdrop"),
             Rect.facing([100, 0, 1600], [0.25, 0, -1], (900, 3000), Solid((0.55, 0.55, 0.5)),
                         name="wall"),
             Rect.facing([-60, 60, 1000], [0, 0, -1], (300, 250),
                         Noise((0.1, 0.05, 0.0), (0.95, 0.8, 0.6), 8.0, 4, 7), name="object")]
    return render_rectified_pair(prims, 500.0, 100.0, (400, 300), noise_sigma=WALL_NOISE_SIGMA,
                                 seed=1)


@pytest.mark.slow
def test_untextured_noisy_wall_lies_on_its_plane(wall_pair):
    p = wall_pair
    lo, hi = 0, 64                                    # search range [0, 64)
    win = METHODS["window"](p.left, p.right, lo, hi)
    dense, source = fill(p.left, p.right, win.disparity, win.confidence, lo, hi - 1)
    err = np.abs(dense - p.disparity)
    wall = p.object_id == 1
    assert wall.mean() > 0.4                          # the wall is most of the view
    assert np.isfinite(dense).all()                   # density 100.00 %
    assert dense.min() >= lo and dense.max() < hi     # inside the search range
    # the issue: after the fill the wall lies on its plane, bad-2 <= 2 % of its pixels
    assert 100 * np.mean(err[wall] > 2) <= 2.0
    # and no noise match survives as a kept match: bad-2 of the kept matches <= 1 %
    kept = source == MATCHED
    assert 100 * np.mean(err[kept] > 2) <= 1.0


def test_noise_estimate_follows_the_camera_noise():
    # smooth shading, a third of the view strongly textured, Gaussian noise of known sigma;
    # uint8 rounding adds 1/sqrt(12) = 0.29 grey levels in quadrature (2.02 for sigma 2), and
    # the texture biases the median a little: 15 %
    rng = np.random.default_rng(3)
    y, x = np.mgrid[0:240, 0:320]
    base = 60 + 0.3 * x + 0.2 * y
    base[:, :100] += rng.uniform(-60, 60, (240, 100))
    for sigma in (WALL_NOISE_SIGMA, 5.0):
        img = np.clip(np.rint(base + rng.normal(0, sigma, base.shape)), 0, 255).astype(np.uint8)
        assert noise_sigma(img) == pytest.approx(sigma, rel=0.15)
    flat = np.full((120, 160, 3), 128, np.uint8)
    assert noise_sigma(flat) < 0.1


def _one_segment_ramp(h=120, w=320):
    """One solid-colour image (a single segment) with confident matches only in a patch where
    the disparity is a steep ramp d = 40 + 0.3 (x - 100), 40..58 px: an unbounded plane
    extrapolated over the whole segment runs from 10 to 106 px, out of the search range [0, 64)."""
    img = np.full((h, w, 3), 150, np.uint8)
    disp = np.full((h, w), np.inf, np.float32)
    conf = np.zeros((h, w), np.float32)
    ys, xs = np.mgrid[30:90, 100:161]
    disp[ys, xs] = 40 + 0.3 * (xs - 100)
    conf[ys, xs] = 0.8
    return img, disp, conf


def test_plane_is_not_extrapolated_beyond_its_support():
    img, disp, conf = _one_segment_ramp()
    opts = FillOptions()
    dense, _ = fill(img, img, disp, conf, 0, 63, opts)
    assert np.isfinite(dense).all()
    # the support spans 40..58 px: the plane may go bound_margin_px (2 px) beyond, no further
    assert dense.min() >= 40 - 2 - 1e-3 and dense.max() <= 58 + 2 + 1e-3
    # and it is used there: the patch's own ramp continues up to the bound (a fill that dropped
    # the plane would be flat at 40 or 58 outside the patch)
    assert dense[60, 165] == pytest.approx(40 + 0.3 * 65, abs=0.1)
    # the first version extrapolated the plane and clamped it to the range: it fails this bound
    old, _ = fill(img, img, disp, conf, 0, 63, FillOptions(variant="seed004"))
    assert old.min() < 38 or old.max() > 60


def _edge_spans_by_rows(planes, wplanes, lo, hi, E, tol_px):
    """edge_spans as it was written first: every plane's lines found by comparing rows."""
    from workflow.core.fill_trust import plane_values

    lo, hi = lo.copy(), hi.copy()
    is_window = np.all(planes == wplanes, axis=1)
    lo[~is_window], hi[~is_window] = np.nan, np.nan
    for s in np.flatnonzero(~np.isnan(planes[:, 0]) & ~is_window):
        c = planes[s]
        lines = np.flatnonzero(np.all(planes[E.la] == c, 1) | np.all(planes[E.lb] == c, 1))
        if not len(lines):
            continue
        P = E.ends[lines].reshape(-1, 3)
        on = np.abs(plane_values(c, P[:, 0], P[:, 1]) - P[:, 2]) <= tol_px
        if on.any():
            v = plane_values(c, P[on, 0], P[on, 1])
            lo[s], hi[s] = float(v.min()), float(v.max())
    return lo, hi


def test_edge_spans_group_lines_by_plane_as_the_row_comparison_did():
    # 60 segments on 12 planes (joined segments share one; one plane has a -0.0 slope and its
    # twin +0.0, which compare equal), a few without a plane, 400 random lines between them
    from workflow.core.fill_trust import edge_spans
    from workflow.core.mondrian import EdgeMatches

    rng = np.random.default_rng(5)
    base = rng.normal(0, 0.1, (12, 3))
    base[:, 2] = rng.uniform(10, 60, 12)
    base[3, 0] = -0.0
    planes = base[rng.integers(0, 12, 60)].copy()
    planes[planes[:, 0] == 0, 0] = rng.choice([0.0, -0.0], int((planes[:, 0] == 0).sum()))
    planes[rng.choice(60, 6, replace=False)] = np.nan
    wplanes = planes.copy()
    wplanes[rng.random(60) < 0.7] = np.nan          # most planes come from edges, not windows
    lo, hi = rng.uniform(0, 10, 60), rng.uniform(50, 60, 60)
    n = 400
    y0 = rng.integers(0, 300, n).astype(float)
    la, lb = rng.integers(0, 60, n), rng.integers(0, 60, n)
    a, b = rng.normal(0, 0.3, n), rng.uniform(0, 400, n)
    # the lines' disparity on the plane of their left or their right segment, or off it
    c = np.nan_to_num(np.where((rng.random(n) < 0.5)[:, None], planes[la], planes[lb]))
    xm = a * (y0 + 10) + b
    q = c[:, 0] * xm + c[:, 1] * (y0 + 10) + c[:, 2] + rng.choice([0.0, 0.3, 5.0], n)
    E = EdgeMatches(la, lb, y0, y0 + 20, a, b, np.zeros(n), q)
    got = edge_spans(planes, wplanes, lo, hi, E, 1.0)
    want = _edge_spans_by_rows(planes, wplanes, lo, hi, E, 1.0)
    assert np.any(np.isfinite(got[0]) & np.isnan(wplanes[:, 0]))    # some edge spans found
    for g, w in zip(got, want):
        assert np.array_equal(g, w, equal_nan=True)
