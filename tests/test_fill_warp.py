"""Edge planes checked against the right view (workflow/core/fill_warp.py), on exact geometry.

The scenes are drawn by hand from a known plane, so the truth is exact: a solid panel whose pixels
``(x, y)`` appear in the right view at ``x - d(x, y)``. The edge disparities carry the errors
measured on the demo's panels (about a pixel, left and right edges off in opposite directions:
bench/demo_diagnosis.py, docs/planefill.md), under which the edge search keeps one side only.
"""

from __future__ import annotations

import numpy as np

from workflow.core.fill_warp import check_edge_planes, robust_edge_plane, warp_overlap
from workflow.core.mondrian import EdgeMatches, _dfs_plane, fit_plane

TRUE = np.array([-0.03, -0.06, 40.0])        # d = c1 x + c2 y + c3 of the panel (px)
X0, X1, Y0, Y1 = 100, 200, 20, 80            # the panel in the left view: x in [X0, X1), rows
RED, GREY = np.array([40, 40, 200]), np.array([120, 120, 120])


def _d(c, x, y):
    return c[0] * x + c[1] * y + c[2]


def _scene(h=100, w=260):
    """Left labels (1 = panel, 0 = background) and the exact right view of the panel."""
    labels = np.zeros((h, w), np.int32)
    labels[Y0:Y1, X0:X1] = 1
    right = np.empty((h, w, 3), np.uint8)
    right[:] = GREY
    for y in range(Y0, Y1):
        # the panel's left view span [X0, X1) lands on [X0 - d(X0), X1 - d(X1)) in the right
        a, b = X0 - _d(TRUE, X0, y), X1 - _d(TRUE, X1, y)
        right[y, int(np.ceil(a - 0.5)):int(np.ceil(b - 0.5))] = RED
    return labels, right


def _lines(rows, xs, errs, la, lb, truth=TRUE):
    """Vertical edges at ``xs`` over row ranges ``rows`` whose disparity is off the truth by
    ``errs`` (px; a number, or the errors at the first and last row, linear between)."""
    n = len(xs)
    y0 = np.array([r[0] for r in rows], np.float64)
    y1 = np.array([r[1] for r in rows], np.float64)
    xs = np.asarray(xs, np.float64)
    e = np.array([(v, v) if np.isscalar(v) else v for v in errs], np.float64)
    # along the line x = b (a = 0): d(y) = p y + q, the truth plus the linear error
    p = truth[1] + (e[:, 1] - e[:, 0]) / np.maximum(y1 - y0, 1)
    q = truth[0] * xs + truth[2] + e[:, 0] - (p - truth[1]) * y0
    return EdgeMatches(np.asarray(la), np.asarray(lb), y0.astype(np.int64),
                       y1.astype(np.int64), np.zeros(n), xs, p, q)


def _panel_pixels(labels):
    ys, xs = np.nonzero(labels == 1)
    return ys, xs.astype(np.float64)


def test_warp_overlap_tells_the_true_plane_from_a_squeezing_one():
    labels, right = _scene()
    ys, xs = _panel_pixels(labels)
    true = warp_overlap(ys, xs, _d(TRUE, xs, ys), right, RED, 45.0)
    # a plane that agrees with the truth at the right edge but slopes 0.7 px/px: the panel
    # squeezed into 30 % of its width in the right view (the demo's red panel before the fix)
    squeeze = TRUE + np.array([0.7, 0.0, -0.7 * X1])
    bad = warp_overlap(ys, xs, _d(squeeze, xs, ys), right, RED, 45.0)
    assert true > 0.95   # pixel rounding of the moved positions only
    assert bad < 0.45    # ~0.3 of the run's width is covered


def test_a_plane_fitted_to_one_side_of_a_panel_is_replaced():
    labels, right = _scene()
    # the demo's red panel (bench/demo_diagnosis.py): edge disparities off by up to 2.3 px,
    # varying along the edges; the search kept the three right-hand edges and fitted their
    # 0-pixel-wide strip, which gave the panel a slope it does not have
    rows = [(20, 49), (50, 79), (20, 39), (40, 64), (65, 79)]
    errs = [(0.2, -0.5), (0.3, 2.2), (-2.3, -0.6), (-1.9, 0.0), (-1.7, 0.1)]
    E = _lines(rows, [X0, X0, X1 - 4, X1 - 2, X1], errs, la=[0, 0, 1, 1, 1], lb=[1, 1, 0, 0, 0])
    one_side = fit_plane(np.concatenate([E.points(i) for i in (2, 3, 4)]), ridge=0.0)
    ys, xs = _panel_pixels(labels)
    err_old = np.abs(_d(one_side, xs, ys) - _d(TRUE, xs, ys))
    assert (err_old > 2).mean() > 0.3      # what the fill used before the check
    planes = np.array([[0.0, 0.0, 0.0], one_side])
    wplanes = np.full((2, 3), np.nan)
    new = check_edge_planes(planes, wplanes, np.array([False, True]), labels,
                            np.array([GREY, RED], np.float64), right, E, colour_tol=45.0)
    err = np.abs(_d(new[1], xs, ys) - _d(TRUE, xs, ys))
    # the plane of all edges: bad-2 on none of the panel (the edges' own errors reach 2.3 px
    # at their ends, the plane through all of them averages them out)
    assert (err > 2).mean() == 0.0
    assert np.array_equal(new[0], planes[0])     # the background (not untextured) untouched


def test_the_plane_of_all_edges_beats_the_longest_occluding_edges():
    rng = np.random.default_rng(4)
    # the panel's own edges: short, within 0.8 px of its plane; and five long edges of objects
    # in front of it (8 px nearer, each owned by the neighbour): the search's 7 longest edges
    # hold five of those, the robust plane sees all
    own_x = rng.uniform(X0, X1, 12)
    own_rows = [(Y0 + 4 * k, Y0 + 4 * k + 7) for k in range(12)]
    front_x = np.linspace(X0 + 5, X1 - 5, 5)
    front_rows = [(Y0, Y0 + 40)] * 5
    E = _lines(own_rows + front_rows, np.r_[own_x, front_x],
               np.r_[rng.uniform(-0.8, 0.8, 12), np.full(5, 8.0)],
               la=[1] * 17, lb=[2] * 17)
    got, rows = robust_edge_plane(E, list(range(17)), 1.0)
    labels, _ = _scene()
    ys, xs = _panel_pixels(labels)
    assert np.abs(_d(got, xs, ys) - _d(TRUE, xs, ys)).max() <= 1.0   # the edges' 0.8 px
    assert rows == sum(r[1] - r[0] + 1 for r in own_rows)   # exactly the panel's own edges
    old = _dfs_plane(list(range(17)), E, tol_px=1.0, lam=0.01)
    assert old is None or np.abs(_d(old[0], xs, ys) - _d(TRUE, xs, ys)).max() > 2.0


def test_a_joined_plane_is_left_to_the_join():
    # two segments sharing one plane (the join made it from all the edges of their union):
    # the check leaves it, even where the plane through one segment's edges covers better
    labels, right = _scene()
    labels[:, (X0 + X1) // 2:X1] = np.where(labels[:, (X0 + X1) // 2:X1] == 1, 2, 0)
    mid = (X0 + X1) // 2
    rows = [(Y0, Y1 - 1)] * 3
    E = _lines(rows, [X0, mid, X1], [0.0, 0.0, 0.0], la=[0, 1, 2], lb=[1, 2, 0])
    shared = TRUE + np.array([0.7, 0.0, -0.7 * X1])      # wrong, but the join's business
    planes = np.array([[0.0, 0.0, 0.0], shared, shared])
    new = check_edge_planes(planes, np.full((3, 3), np.nan), np.array([False, True, True]),
                            labels, np.array([GREY, RED, RED], np.float64), right, E,
                            colour_tol=45.0)
    assert np.array_equal(new, planes)
