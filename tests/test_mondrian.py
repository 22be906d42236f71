"""Mondrian plane fill (seed 004): exact synthetic panels and real Middlebury scenes."""

from __future__ import annotations

import numpy as np
import pytest

from tests.tolerances import MONDRIAN_BAD2_PCT
from workflow.core import mondrian as M
from workflow.core.fill_trust import on_planes
from workflow.synth.mondrian_panels import Panel, mondrian_scene, render_pair
from workflow.core.segment import segment_colour, segment_means

SIZE = (400, 300)


def bad2(d, gt):
    """bad-2 (%) over pixels with truth; a non-finite estimate counts as bad."""
    m = np.isfinite(gt)
    return 100.0 * float(np.mean(~(np.abs(d[m] - gt[m]) <= 2.0)))


@pytest.fixture(scope="module")
def scene():
    # noise 1 grey level: solid colours stay untextured (7x7 std < 2) but are not exactly flat
    return render_pair(mondrian_scene(), SIZE, noise=1.0, seed=3)


@pytest.fixture(scope="module")
def window(scene):
    from workflow.core.stereo_methods import METHODS

    left, right, _, _ = scene
    return METHODS["window"](left, right, 0, 64)


def test_renderer_views_agree(scene):
    """Left and right truth describe the same surfaces: d_R(x - d_L(x)) = d_L(x) where visible."""
    _, _, dl, dr = scene
    h, w = dl.shape
    xs = np.arange(w)[None, :] - dl
    xr = np.rint(xs).astype(int)
    ok = (xr >= 0) & (xr < w)
    rows = np.broadcast_to(np.arange(h)[:, None], (h, w))
    diff = np.abs(dr[rows[ok], xr[ok]] - dl[ok])
    # visible pixels agree to the rounding of x - d (<= 0.5 px times the steepest slope 0.03);
    # occluded ones (about 5 % here: 8..44 px disparity steps at a few vertical edges) do not
    visible = diff < 0.05
    assert visible.mean() > 0.9
    assert 0.01 < 1 - visible.mean() < 0.1


def test_edgels_are_subpixel():
    """A vertical edge at x = 40.8 between two colours is located within 0.1 px."""
    panels = [Panel((0, 0, 5.0), None, (30, 30, 30)),
              Panel((0, 0, 5.0), (40.8, -1, 200, 100), (220, 200, 180))]
    left, _, _, _ = render_pair(panels, (80, 40), supersample=8)
    labels = segment_colour(left)
    ys, xs, la, lb = M.scan_edgels(left, labels, segment_means(left.astype(np.float32), labels))
    assert len(ys) == 40
    # pixel centres are integers; 8x8 supersampling quantises coverage to 1/8 px, hence 0.1 px
    assert np.abs(xs - 40.8).max() < 0.1


def test_lines_and_edge_disparity():
    """A slanted panel's left and right edges are fitted as lines whose matches give its plane."""
    plane = (0.02, 0.03, 10.0)
    panels = [Panel((0, 0, 4.0), None, (200, 200, 200)),
              Panel((0, 0, 4.0), (10, 10, 30, 110), (40, 40, 200)),  # wall decal, textured edge
              Panel(plane, (60, 20, 140, 100), (40, 160, 40))]
    left, right, dl, _ = render_pair(panels, (180, 120))
    labels, planes, edges = M.mondrian_planes(left, right, 0, 30)
    assert len(edges) >= 4
    seg = np.bincount(labels[dl > 5].ravel()).argmax()
    # two vertical edges of 80 rows with sub-pixel ends: the plane follows within 0.02 px/px
    assert np.allclose(planes[seg, :2], plane[:2], atol=0.02)
    h, w = dl.shape
    gx, gy = np.meshgrid(np.arange(w), np.arange(h))
    inside = labels == seg
    est = planes[seg, 0] * gx + planes[seg, 1] * gy + planes[seg, 2]
    assert np.abs(est - dl)[inside].max() < 1.0  # within the plane fit tolerance


def _edges(b, q, rows):
    """Vertical matched edges of segment 0 at x = b with constant disparity q over ``rows``."""
    n = len(b)
    return M.EdgeMatches(la=np.zeros(n, int), lb=np.arange(1, n + 1), y0=np.zeros(n),
                         y1=np.asarray(rows, float) - 1, a=np.zeros(n), b=np.asarray(b, float),
                         p=np.zeros(n), q=np.asarray(q, float))


def test_dfs_gives_occluding_edges_to_the_occluder():
    """Two edges at 20 px (a nearer panel's outline) and two texture edges at 8 px: the segment
    owns the texture edges; no plane through all four exists (not linear in x)."""
    E = _edges([10, 60, 90, 120], [20, 20, 8, 8], [50, 50, 50, 50])
    plane, used, _ = M._dfs_plane([0, 1, 2, 3], E, tol_px=1.0, lam=0.01)
    assert sorted(used) == [2, 3]
    assert abs(M.plane_at(plane, 30.0, 25.0) - 8.0) < 0.1


def test_same_colour_panels_at_two_depths_are_not_joined():
    """Joining by colour must leave every edge explained: two green panels at 10 and 20 px are
    kept apart (a joint plane would leave one panel's outline owned by nobody)."""
    wall = (0.0, 0.0, 4.0)
    panels = [Panel(wall, None, (200, 200, 200)),
              Panel(wall, (5, 5, 15, 115), (40, 40, 200)),
              Panel((0, 0, 10.0), (30, 20, 70, 100), (40, 160, 40)),
              Panel((0, 0, 20.0), (110, 20, 150, 100), (40, 160, 40))]
    left, right, dl, _ = render_pair(panels, (180, 120))
    dense, _ = M.mondrian_disparity(left, right, 0, 30)
    assert np.abs(dense - dl)[30:90, 40:60].max() < 1.0
    assert np.abs(dense - dl)[30:90, 120:140].max() < 1.0


def test_mondrian_alone_on_synthetic(scene):
    """Seed 004 alone: bad-2 <= 3 % over all pixels at 100 % density (issue 6)."""
    left, right, dl, _ = scene
    dense, source = M.mondrian_disparity(left, right, 0, 63)
    assert np.isfinite(dense).all()
    assert bad2(dense, dl) <= MONDRIAN_BAD2_PCT
    # the wall seen through the frame's window is joined to the wall (8..12 px), not to the
    # frame around it (36 px)
    win = (slice(135, 165), slice(325, 365))
    assert np.abs(dense[win] - dl[win]).max() < 1.0


def test_window_alone_fails_fill_succeeds(scene, window):
    """Window matching alone fails on solid colours; merged with the fill it meets <= 3 %."""
    left, right, dl, _ = scene
    assert bad2(window.disparity, dl) > 50.0  # most solid-colour pixels have no valid match
    dense, source = M.fill(left, right, window.disparity, window.confidence, 0, 63)
    assert np.isfinite(dense).all()
    assert set(np.unique(source)) <= {M.MATCHED, M.PLANE, M.INTERPOLATED}
    assert bad2(dense, dl) <= MONDRIAN_BAD2_PCT
    kept = source == M.MATCHED
    assert np.array_equal(dense[kept], window.disparity[kept])  # matches are kept unchanged


def test_fill_keeps_texture_and_fills_holes():
    """A textured slanted plane (two colour segments) with a hole in its matches and fattened
    matches along the colour border: the fill recovers both from the RANSAC plane."""
    rng = np.random.default_rng(1)
    h, w = 120, 160
    gx, gy = np.meshgrid(np.arange(w, dtype=np.float32), np.arange(h, dtype=np.float32))
    truth = (12 + 0.03 * gx + 0.02 * gy).astype(np.float32)
    disp = truth + rng.normal(0, 0.2, truth.shape).astype(np.float32)
    disp[40:80, 20:60] = np.inf   # rejected pixels
    disp[10:30, 77:80] = 40.0     # confident mismatches beside the colour border at x = 80
    img = np.full((h, w, 3), 60, np.uint8)
    img[:, 80:] = 190
    img += rng.integers(0, 30, img.shape, dtype=np.uint8)  # textured (7x7 std ~ 8)
    dense, source = M.fill(img, img, disp, np.ones_like(disp), 0, 63)
    assert np.isfinite(dense).all()
    # RANSAC plane over 0.2 px noise: refilled pixels are within 0.5 px of truth
    assert np.abs(dense - truth)[40:80, 20:60].max() < 0.5
    assert np.abs(dense - truth)[10:30, 77:80].max() < 0.5
    assert (source[40:80, 20:60] == M.PLANE).all()
    kept = source == M.MATCHED
    assert kept.mean() > 0.8 and np.array_equal(dense[kept], disp[kept])


def test_fill_without_matches_or_edges_is_still_dense():
    """A uniform grey pair with no match at all: nothing to fit, yet every pixel gets a value in
    the search range, marked as interpolated."""
    img = np.full((40, 60), 90, np.uint8)
    dense, source = M.fill(img, img, np.full((40, 60), np.inf, np.float32), None, 2, 30)
    assert np.isfinite(dense).all() and (dense >= 2).all() and (dense <= 30).all()
    assert (source == M.INTERPOLATED).all()


def test_background_fill_takes_the_far_side():
    disp = np.array([[5, np.inf, np.inf, 20], [np.inf, 7, np.inf, np.inf]], np.float32)
    out = M.background_fill(disp, np.isfinite(disp))
    assert out.tolist() == [[5, 5, 5, 20], [7, 7, 7, 7]]


@pytest.mark.data
def test_middlebury_venus_fill_beats_window_and_sgbm(shared_data):
    """Venus (piecewise planar, 27 % untextured): fill vs window alone and OpenCV SGBM."""
    from workflow.io.middlebury import find_scenes, load_scene, untextured_mask
    from workflow.core.stereo_methods import METHODS

    s = load_scene(find_scenes(shared_data / "middlebury_2001" / "venus")[0])
    win = METHODS["window"](s.left, s.right, s.min_disp, s.max_disp)
    sgbm = METHODS["opencv-sgbm"](s.left, s.right, s.min_disp, s.max_disp)
    dense, _ = M.fill(s.left, s.right, win.disparity, win.confidence, s.min_disp, s.max_disp - 1)
    flat = untextured_mask(s.left) & s.has_gt
    gt_flat = np.where(flat, s.gt, np.inf)
    # measured: fill 1.1 %, window 6.9 %, SGBM 9.9 %; untextured: fill 0.3 %, window 9.3 %.
    # The bounds (0.8x SGBM, 30 % below window) with room for matcher changes
    assert bad2(dense, s.gt) <= 0.8 * bad2(sgbm.disparity, s.gt)
    assert bad2(dense, gt_flat) <= 0.7 * bad2(win.disparity, gt_flat)


def test_on_planes_is_the_one_line_test():
    """fill_trust.on_planes (all lines at once) answers as the one-line test it replaced did: NaN planes
    never, residuals just inside and just outside the tolerance, ties at it exactly."""
    rng = np.random.default_rng(11)
    n = 400
    y0 = rng.integers(0, 200, n).astype(float)
    E = M.EdgeMatches(np.zeros(n, int), np.ones(n, int), y0, y0 + rng.integers(5, 60, n),
                      rng.normal(0, 0.3, n), rng.uniform(0, 300, n), rng.normal(0, 0.05, n),
                      rng.uniform(0, 40, n))
    # planes through each line's middle point, tilted and shifted so that about half miss
    c = np.stack([rng.normal(0, 0.01, n), E.p, E.q], 1)
    c[:, 2] += rng.choice([0.0, 0.5, 1.0, 1.5], n)
    c[::17] = np.nan

    def one(i):         # the former mondrian._on_plane
        if np.isnan(c[i, 0]):
            return False
        P = E.points(i)
        return bool(np.all(np.abs(M.plane_at(c[i], P[:, 0], P[:, 1]) - P[:, 2]) <= 1.0))

    want = np.array([one(i) for i in range(n)])
    assert 0.2 < want.mean() < 0.8                      # both answers occur
    assert np.array_equal(on_planes(E, np.arange(n), c, 1.0), want)
