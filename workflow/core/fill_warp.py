"""Edge planes of untextured segments checked against the right view (plane fill, trusted variant).

An untextured segment's plane comes from its matched edges alone (``mondrian.edge_planes``): the
depth-first search picks which edges the segment owns, and an edge it leaves out costs little.
Edge disparities are measured to about a pixel, so on a slanted panel whose left and right edges
disagree by more than the 1 px tolerance, the search may keep only the edges on one side and
fit their narrow strip; that plane's slope across the segment is then unmeasured, and it can
squeeze the whole panel into a fraction of its width (docs/planefill.md, "Planes that map a
segment onto its colour").

A plane of a segment predicts where the segment lies in the right view: pixel ``(x, y)`` at
``x - d(x, y)``. For a segment of one colour this is testable without texture: its pixels, moved
by the plane, must cover the runs of that colour they land on in the right view (the rows'
intersection over union, :func:`warp_overlap`). When the least-squares plane through *all* the
segment's matched edges (the segment owns every edge: it is in front of its neighbours) covers
those runs clearly better than the search's plane, it replaces it.

Pure numpy (no files).
"""

from __future__ import annotations

import numpy as np

from .fill_trust import fit_planes as _planes


def _colour_runs(right: np.ndarray, colour: np.ndarray, tol: float, rows: slice):
    """Run ids (0 = not that colour) of the right view's pixels within ``tol`` of ``colour``
    on ``rows``; ids are unique over the crop."""
    crop = right[rows].astype(np.float32)
    diff = crop - np.asarray(colour, np.float32).reshape(1, 1, -1)
    same = np.einsum("ijk,ijk->ij", diff, diff) < tol * tol
    start = same.copy()
    start[:, 1:] &= ~same[:, :-1]
    return np.where(same, np.cumsum(start.ravel()).reshape(same.shape), 0)


def warp_overlap(ys: np.ndarray, xs: np.ndarray, d: np.ndarray, right: np.ndarray,
                 colour: np.ndarray, tol: float) -> float:
    """How well the pixels ``(xs, ys)`` of one segment, moved to ``xs - d`` in the right view,
    cover the runs of the segment's ``colour`` (within ``tol``, BGR distance) that they land on:
    |moved & runs| / |moved | runs| over the rows (1: the runs exactly; 0: nothing)."""
    w = right.shape[1]
    xr = np.rint(xs - d)
    ok = np.isfinite(xr) & (xr >= 0) & (xr < w)
    if not ok.any():
        return 0.0
    yy, xr = ys[ok], xr[ok].astype(np.int64)
    y0, y1 = int(yy.min()), int(yy.max()) + 1
    runs = _colour_runs(right, colour, tol, slice(y0, y1))
    moved = np.zeros(runs.shape, bool)
    moved[yy - y0, xr] = True
    touched = np.unique(runs[moved])
    hit = np.isin(runs, touched[touched > 0])
    union = int((moved | hit).sum())
    return float((moved & hit).sum()) / union if union else 0.0


def owned_plane(E, lines) -> np.ndarray | None:
    """Least-squares plane through every point of ``lines`` (edges a segment would own all of);
    None with fewer than two lines."""
    if len(lines) < 2:
        return None
    return _planes(E.ends[np.asarray(lines, np.int64)].reshape(1, -1, 3).astype(np.float64))[0]


def _support(c: np.ndarray, P: np.ndarray, rows: np.ndarray, tol: float):
    """For planes ``c`` (k x 3) and lines ``P`` (n x 3 x 3): rows of the lines on each plane
    (all three points within ``tol``), and whether the plane lies more than ``tol`` in front
    of a line it does not own (a contradiction: a line left to the neighbour is the
    neighbour's occluding edge, so this surface lies behind it)."""
    v = c[:, None, None, 0] * P[None, :, :, 0] + c[:, None, None, 1] * P[None, :, :, 1] + \
        c[:, None, None, 2]
    r = v - P[None, :, :, 2]
    on = np.all(np.abs(r) <= tol, axis=2)
    front = np.any(r > tol, axis=2) & ~on
    return (on * rows[None, :]).sum(1), front.any(1)


def robust_edge_plane(E, lines, tol: float, max_lines: int = 30):
    """The plane that the most rows of ``lines`` lie on (within ``tol`` at their ends and
    middle) without lying in front of any line it does not own: every pair among the
    ``max_lines`` longest lines is a hypothesis, scored on all ``lines``, and the best is refit
    on its lines. Returns ``(plane, rows on it)`` or None."""
    lines = np.asarray(sorted(lines, key=lambda i: -E.length(i)), np.int64)
    if len(lines) < 2:
        return None
    P = E.ends[lines].astype(np.float64)
    rows = np.array([E.length(i) for i in lines], np.float64)
    k = min(len(lines), max_lines)
    ii, jj = np.triu_indices(k, 1)
    c = _planes(P[np.stack([ii, jj], 1)].reshape(len(ii), -1, 3))
    score, bad = _support(c, P, rows, tol)
    score = np.where(bad, -1.0, score)
    b = int(np.argmax(score))
    if score[b] <= 0:
        return None
    on = np.all(np.abs(c[b, 0] * P[..., 0] + c[b, 1] * P[..., 1] + c[b, 2] - P[..., 2]) <= tol,
                axis=1)
    ref = _planes(P[on].reshape(1, -1, 3))[0]
    s2, bad2 = _support(ref[None], P, rows, tol)
    if bad2[0] or s2[0] < score[b]:
        return c[b], float(score[b])
    return ref, float(s2[0])


def check_edge_planes(planes: np.ndarray, wplanes: np.ndarray, untextured: np.ndarray,
                      labels: np.ndarray, means: np.ndarray, right: np.ndarray, E, *,
                      colour_tol: float, tol_px: float = 1.0, gain: float = 0.1,
                      slack: float = 0.02, min_px: int = 200) -> np.ndarray:
    """``planes`` with the edge planes of untextured segments replaced where the plane through
    all their matched edges maps them onto their colour in the right view better by ``gain``
    (:func:`warp_overlap`; segments of at least ``min_px`` pixels, planes that are not their
    window plane). Returns a new array."""
    planes = planes.copy()
    if not len(E):
        return planes
    n = len(planes)
    todo = untextured & ~np.isnan(planes[:, 0]) & ~np.all(planes == wplanes, axis=1)
    # a plane that segments share was joined over all their edges (one surface seen through a
    # gap, a panel split by a bar in front): the join checked it against every edge of the
    # union, and one part's colour runs in the right view run on into the others'
    _, first, count = np.unique(planes, axis=0, return_inverse=True, return_counts=True)
    todo &= count[first.ravel()] == 1
    area = np.bincount(labels.ravel(), minlength=n)
    todo &= area[:n] >= min_px
    if not todo.any():
        return planes
    incident = [[] for _ in range(n)]
    for i in range(len(E)):
        incident[E.la[i]].append(i)
        incident[E.lb[i]].append(i)
    order = np.argsort(labels.ravel(), kind="stable")
    bounds = np.concatenate([[0], np.cumsum(area)])
    w = labels.shape[1]
    for s in np.flatnonzero(todo):
        idx = order[bounds[s]:bounds[s + 1]]
        ys, xs = idx // w, (idx % w).astype(np.float64)

        def overlap(c, ys=ys, xs=xs, colour=means[s]):
            return warp_overlap(ys, xs, c[0] * xs + c[1] * ys + c[2], right, colour, colour_tol)

        cur = overlap(planes[s])
        picks = []
        # the search saw only its longest edges: the plane most of all edges lie on, when it
        # explains more edge rows and covers the right view no worse
        rob = robust_edge_plane(E, incident[s], tol_px)
        if rob is not None:
            P = E.ends[np.asarray(incident[s], np.int64)].astype(np.float64)
            rows = np.array([E.length(i) for i in incident[s]], np.float64)
            had = _support(planes[s][None], P, rows, tol_px)[0][0]
            if rob[1] > had and (o := overlap(rob[0])) >= cur - slack:
                picks.append((o, rob[0]))
        # the segment in front of every neighbour: the plane through all its edges, when it
        # covers the right view clearly better than the search's plane
        own = owned_plane(E, incident[s])
        if own is not None and (o := overlap(own)) >= cur + gain:
            picks.append((o, own))
        if picks:
            planes[s] = max(picks, key=lambda t: t[0])[1]
    return planes
