"""Mondrian plane fill (seed 004): planes from matched segment edges, merged with window matching.

Pipeline (``docs/planefill.md`` has the details and measured numbers):

1. :func:`workflow.core.segment.segment_colour` segments both rectified views.
2. :func:`scan_edgels` marks, on every scanline, where the segment label changes, with a
   sub-pixel position from the blended colours; :func:`fit_lines` chains the edgels and fits
   them into straight line segments (recursive polyline split).
3. :func:`match_lines` matches left lines to right lines that separate the same two colours
   with overlapping rows and a disparity in range; each match gives a disparity that is linear
   along the line, hence the disparities of its endpoints.
4. :func:`edge_planes` chooses, per segment, which of its bounding edges it owns by a
   depth-first search over include/exclude assignments: an excluded edge belongs to the
   neighbour, so the segment's plane must lie behind it there (otherwise a contradiction); the
   energy is the fit residual plus a cost per unit length of excluded edge.
5. Same-coloured segments (one plane seen through a gap) are joined when one plane for both
   leaves every edge explained by one of its sides; adjacent coplanar segments are joined and
   their plane refitted from all their edges.
6. :func:`fill` merges with window matching: confident window disparities are kept, reliable
   window matches inside a segment give a RANSAC plane, and the remaining pixels get the plane
   of their segment (edge plane where there is no texture) or, failing that, the background
   side of a scanline interpolation.
"""

from __future__ import annotations

from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from functools import cached_property

import cv2
import numpy as np

from .fill_options import FillOptions
from .fill_trust import fit_planes as _fit_planes
from .fill_trust import on_planes as _on_planes
from .matching import drop_speckles
from .segment import segment_colour, segment_means

NONE, MATCHED, PLANE, INTERPOLATED = 0, 1, 2, 3


# ----------------------------------------------------------------------------- edgels and lines

def scan_edgels(img: np.ndarray, labels: np.ndarray, means: np.ndarray):
    """Scanline edgels where the segment label changes between x and x+1.

    Returns ``(y, x, left_label, right_label)``: x is the sub-pixel edge position (pixel centres
    at integers), from the share of the right-hand colour in the four pixels around the change.
    """
    h, w = labels.shape
    ys, xs = np.nonzero(labels[:, :-1] != labels[:, 1:])
    la, lb = labels[ys, xs], labels[ys, xs + 1]
    ca, cb = means[la], means[lb]
    diff = cb - ca
    norm2 = np.maximum((diff * diff).sum(1), 1e-6)
    pos = xs - 1.5
    for k in range(-1, 3):
        # the colours at the edgels only, as float32 (no float32 copy of the image: memory)
        p = img[ys, np.clip(xs + k, 0, w - 1)].astype(np.float32)
        a = np.clip(((p - ca) * diff).sum(1) / norm2, 0.0, 1.0)
        pos = pos + (1.0 - a)
    weak = norm2 < 100.0  # colours closer than 10 grey levels: no reliable sub-pixel cue
    x = np.where(weak, xs + 0.5, np.clip(pos, xs - 0.5, xs + 1.5))
    return ys, x.astype(np.float64), la, lb


@dataclass
class Lines:
    """Straight edge segments ``x = a*y + b`` for rows ``y0..y1`` between labels la | lb."""

    la: np.ndarray
    lb: np.ndarray
    y0: np.ndarray
    y1: np.ndarray
    a: np.ndarray
    b: np.ndarray

    def x_at(self, idx, y):
        return self.a[idx] * y + self.b[idx]


def fit_lines(ys, xs, la, lb, shape, *, tol_px: float = 0.75, min_rows: int = 5) -> Lines:
    """Chain edgels (8-connected, same label pair) and split each chain into straight lines."""
    h, w = shape
    mask = np.zeros((h, w), np.uint8)
    xi = np.floor(xs + 0.5).astype(int).clip(0, w - 1)
    mask[ys, xi] = 1
    _, cc = cv2.connectedComponents(mask, connectivity=8)
    nl = int(max(la.max(initial=0), lb.max(initial=0))) + 1
    key = (cc[ys, xi].astype(np.int64) * nl + la) * nl + lb
    _, chain = np.unique(key, return_inverse=True)
    # one edgel per (chain, row): average x
    cr, inv = np.unique(chain.ravel().astype(np.int64) * h + ys, return_inverse=True)
    inv = inv.ravel()
    cnt = np.bincount(inv)
    xm = np.bincount(inv, xs) / cnt
    c_of, y_of = cr // h, cr % h
    la_of = np.zeros(len(cr), int)
    lb_of = np.zeros(len(cr), int)
    la_of[inv], lb_of[inv] = la, lb
    starts = np.r_[0, np.flatnonzero(np.diff(c_of)) + 1, len(c_of)]
    from .fill_kernels import fit_chains

    arr = fit_chains(np.ascontiguousarray(y_of, np.int64), np.ascontiguousarray(xm, np.float64),
                     la_of, lb_of, np.ascontiguousarray(starts, np.int64), float(tol_px),
                     int(min_rows))
    if not len(arr):
        z = np.zeros(0)
        return Lines(z.astype(int), z.astype(int), z, z, z, z)
    return Lines(arr[:, 0].astype(int), arr[:, 1].astype(int), arr[:, 2], arr[:, 3], arr[:, 4],
                 arr[:, 5])


@dataclass
class EdgeMatches(Lines):
    """Matched left lines: left-image geometry and disparity ``d = p*y + q`` over rows y0..y1."""

    p: np.ndarray
    q: np.ndarray

    def __len__(self):
        return len(self.la)

    def points(self, idx):
        """(x, y, d) at both endpoints and the middle of line ``idx`` (3 x 3 array)."""
        return self.ends[idx]

    @cached_property
    def ends(self):
        """:meth:`points` of every line (lines x 3 x 3), computed once."""
        y = np.stack([self.y0, 0.5 * (self.y0 + self.y1), self.y1], 1)
        return np.stack([self.a[:, None] * y + self.b[:, None], y,
                         self.p[:, None] * y + self.q[:, None]], 2)

    def length(self, idx):
        return self.y1[idx] - self.y0[idx] + 1


def match_lines(L: Lines, meansL, R: Lines, meansR, min_disp: float, max_disp: float, *,
                colour_tol: float = 30.0, min_rows: int = 5) -> EdgeMatches:
    """Match left to right lines separating the same colours at a disparity in range.

    A candidate pair needs both side colours within ``colour_tol`` (Euclidean BGR), rows
    overlapping by ``min_rows`` and half the shorter line, and a disparity in
    ``[min_disp, max_disp]`` at both ends of the overlap. Cost = colour distance / tol + (1 -
    row IoU); only mutual best pairs are kept.
    """
    if len(L.la) == 0 or len(R.la) == 0:
        z = np.zeros(0)
        return EdgeMatches(z.astype(int), z.astype(int), z, z, z, z, z, z)
    from .fill_kernels import best_line_pairs

    mL, mR = np.asarray(meansL, np.float32), np.asarray(meansR, np.float32)
    bi, bj, found = best_line_pairs(mL[L.la], mL[L.lb], L.y0, L.y1, L.a, L.b, mR[R.la], mR[R.lb],
                                    R.y0, R.y1, R.a, R.b, float(min_disp), float(max_disp),
                                    float(colour_tol), int(min_rows))
    i = np.flatnonzero(found & (bj[bi] == np.arange(len(bi))))
    j = bi[i]
    y0, y1 = np.maximum(L.y0[i], R.y0[j]), np.minimum(L.y1[i], R.y1[j])
    p = L.a[i] - R.a[j]
    q = L.b[i] - R.b[j]
    return EdgeMatches(L.la[i], L.lb[i], y0, y1, L.a[i], L.b[i], p, q)


# ----------------------------------------------------------------------------- planes

def fit_plane(pts: np.ndarray, ridge: float = 1e-3) -> np.ndarray:
    """Least-squares plane ``d = c1 x + c2 y + c3`` through (x, y, d) points, with a small
    ridge on the slopes (:func:`workflow.core.fill_trust.fit_planes`, one set)."""
    return _fit_planes(np.asarray(pts)[None], ridge)[0]


def plane_at(c, x, y):
    return c[0] * x + c[1] * y + c[2]


def _dfs_plane(lines: list[int], E: EdgeMatches, *, tol_px: float, lam: float,
               max_lines: int = 7):
    """Depth-first search over which of ``lines`` a segment owns.

    Returns ``(plane, used, energy)`` of the best non-contradicting assignment, or None.
    An assignment is rejected when the plane fit to the used lines misses one of them by more
    than ``tol_px`` or lies more than ``tol_px`` in front of an excluded line (an excluded line is
    an occluding edge of a neighbour, so the neighbour must be nearer). Energy: mean squared
    residual (px^2) + ``lam`` per row of excluded edge.
    """
    from .fill_kernels import dfs_plane

    lines = sorted(lines, key=lambda i: -E.length(i))[:max_lines]
    if not lines:
        return None
    pts = E.ends[lines]
    lens = np.array([E.length(i) for i in lines], np.float64)
    found, c, used, energy = dfs_plane(pts, lens, float(tol_px), float(lam))
    if not found:
        return None
    return c, [line for u, line in enumerate(lines) if (used >> u) & 1], float(energy)


def _all_explained(E: EdgeMatches, lines, planes: np.ndarray, tol_px: float) -> bool:
    """Whether each of ``lines`` lies on the plane of the segment on its left or its right."""
    L = np.asarray(sorted(lines), np.int64)
    return bool(np.all(_on_planes(E, L, planes[E.la[L]], tol_px)
                       | _on_planes(E, L, planes[E.lb[L]], tol_px)))


def edge_planes(n_seg: int, means: np.ndarray, E: EdgeMatches, *, known: np.ndarray | None = None,
                tol_px: float = 1.0, lam: float = 0.01, colour_tol: float = 30.0,
                max_candidates: int = 4):
    """Planes for segments from their matched edges: per-segment DFS, then joins.

    Parameters
    ----------
    n_seg : number of left segments.
    means : their mean colours.
    E : matched edges.
    known : n_seg x 3 planes already known (from window matches; NaN rows = unknown). Those
        segments are not searched, but their planes take part in the consistency checks.
    tol_px : largest residual of an owned edge and largest "in front" violation, px.
    lam : energy per row of an excluded edge.
    colour_tol : colour distance under which segments count as the same colour.
    max_candidates : same-coloured segments tried per join.

    Returns
    -------
    planes : n_seg x 3 (NaN where none).
    group : n_seg int; joined segments share a group id (the smallest member's label).
    """
    incident = [[] for _ in range(n_seg)]
    for i in range(len(E)):
        incident[E.la[i]].append(i)
        incident[E.lb[i]].append(i)
    planes = np.full((n_seg, 3), np.nan) if known is None else known.astype(float).copy()
    fixed = ~np.isnan(planes[:, 0])
    search = [s for s in range(n_seg) if incident[s] and not fixed[s]]
    for s in search:
        r = _dfs_plane(incident[s], E, tol_px=tol_px, lam=lam)
        if r is not None:
            planes[s] = r[0]
    group = np.arange(n_seg)
    # join same-coloured segments (one plane seen through a gap) when a plane for the union
    # leaves every edge of the union explained by one of its sides
    with_plane = np.flatnonzero(~np.isnan(planes[:, 0]))
    for s in search:
        dist = np.linalg.norm(means[with_plane] - means[s], axis=1)
        cands = with_plane[(dist < colour_tol) & (group[with_plane] != group[s])]
        cands = cands[np.argsort(np.linalg.norm(means[cands] - means[s], axis=1))][:max_candidates]
        for t in cands:
            members = np.flatnonzero((group == group[s]) | (group == group[t]))
            lines = sorted({i for u in members for i in incident[u]})
            r = _dfs_plane(lines, E, tol_px=tol_px, lam=lam, max_lines=10)
            if r is None:
                continue
            trial = planes.copy()
            trial[members[~fixed[members]]] = r[0]
            if _all_explained(E, lines, trial, tol_px):
                planes = trial
                group[members] = min(group[s], group[t])
                break
    # join coplanar neighbours (an edge on the planes of both its sides) and refit each joined
    # group from all the edges on its plane
    on_a, on_b = (_on_planes(E, np.arange(len(E)), planes[x], tol_px) for x in (E.la, E.lb))
    for i in np.flatnonzero(on_a & on_b):   # the planes do not change in this loop
        a, b = E.la[i], E.lb[i]
        if group[a] != group[b]:
            group[group == group[b]] = group[a]
    size = np.bincount(group, minlength=n_seg)
    for g in np.flatnonzero(size >= 2):   # np.unique's order; groups of one: nothing to refit
        members = np.flatnonzero(group == g)
        free = members[~fixed[members]]
        if len(free) == 0:
            continue
        cand = np.asarray(sorted({i for u in members for i in incident[u]}), np.int64)
        a, b = E.la[cand], E.lb[cand]
        lines = cand[(group[a] == g) & _on_planes(E, cand, planes[a], tol_px)
                     | (group[b] == g) & _on_planes(E, cand, planes[b], tol_px)]
        if len(lines) >= 2:
            c = fit_plane(np.concatenate([E.points(i) for i in lines]))
            trial = np.where(np.isin(np.arange(n_seg), free)[:, None], c, planes)
            if _all_explained(E, lines, trial, tol_px):
                planes[free] = c
    return planes, group


# ----------------------------------------------------------------------------- window planes

def ransac_plane(pts: np.ndarray, rng: np.random.Generator, *, iters: int = 64,
                 tol_px: float = 1.0):
    """Robust plane through (x, y, d) points: RANSAC on triples, then a refit on the inliers.

    Returns ``(plane, inlier_fraction)``.
    """
    n = len(pts)
    tri = rng.integers(0, n, size=(iters, 3))
    p0, p1, p2 = pts[tri[:, 0]], pts[tri[:, 1]], pts[tri[:, 2]]
    nrm = np.cross(p1 - p0, p2 - p0)
    good = np.abs(nrm[:, 2]) > 1e-6
    if not good.any():
        c = fit_plane(pts)
        return c, float(np.mean(np.abs(plane_at(c, pts[:, 0], pts[:, 1]) - pts[:, 2]) < tol_px))
    nrm, p0 = nrm[good], p0[good]
    c1 = -nrm[:, 0] / nrm[:, 2]
    c2 = -nrm[:, 1] / nrm[:, 2]
    c3 = p0[:, 2] - c1 * p0[:, 0] - c2 * p0[:, 1]
    sub = pts if n <= 1500 else pts[rng.choice(n, 1500, replace=False)]
    res = np.abs(c1[:, None] * sub[:, 0] + c2[:, None] * sub[:, 1] + c3[:, None] - sub[:, 2])
    k = int((res < tol_px).sum(1).argmax())
    c = np.array([c1[k], c2[k], c3[k]])
    for _ in range(2):
        inl = np.abs(plane_at(c, pts[:, 0], pts[:, 1]) - pts[:, 2]) < tol_px
        if inl.sum() < 3:
            break
        c = fit_plane(pts[inl], ridge=1e-6)
    inl = np.abs(plane_at(c, pts[:, 0], pts[:, 1]) - pts[:, 2]) < tol_px
    return c, float(inl.mean())


def local_std(img: np.ndarray, window_px: int = 7) -> np.ndarray:
    """Standard deviation of grey levels in a square window (the "untextured" test)."""
    g = (cv2.cvtColor(img, cv2.COLOR_BGR2GRAY) if img.ndim == 3 else img).astype(np.float32)
    m = cv2.blur(g, (window_px, window_px))
    m2 = cv2.blur(g * g, (window_px, window_px))
    return np.sqrt(np.maximum(m2 - m * m, 0.0))


def segment_interior(labels: np.ndarray, margin_px: int) -> np.ndarray:
    """Pixels farther than ``margin_px`` (chessboard distance) from another segment."""
    same = np.ones(labels.shape, np.uint8)
    same[:, 1:] &= labels[:, 1:] == labels[:, :-1]
    same[:, :-1] &= labels[:, :-1] == labels[:, 1:]
    same[1:, :] &= labels[1:, :] == labels[:-1, :]
    same[:-1, :] &= labels[:-1, :] == labels[1:, :]
    if margin_px > 1:
        same = cv2.erode(same, np.ones((2 * margin_px - 1,) * 2, np.uint8))
    return same.astype(bool)


def coherent(disp: np.ndarray, valid: np.ndarray, window_px: int = 5,
             std_px: float = 1.0, min_share: float = 0.4) -> np.ndarray:
    """Valid pixels whose valid neighbours (``window_px`` square) agree: at least ``min_share``
    of the window valid, with a disparity standard deviation below ``std_px``. Matches on
    untextured noise are valid here and there with random values; matches on a surface are not.
    """
    v = valid.astype(np.float32)
    d = np.where(valid, disp, 0).astype(np.float32)
    k = (window_px, window_px)
    cnt = cv2.blur(v, k)
    m1 = cv2.blur(d, k) / np.maximum(cnt, 1e-6)
    m2 = cv2.blur(d * d, k) / np.maximum(cnt, 1e-6)
    return valid & (cnt >= min_share) & (m2 - m1 * m1 < std_px ** 2)


def _points_by_segment(mask, labels, disparity, n):
    """(x, y, d) of the pixels in ``mask`` sorted by segment, and each segment's slice bounds."""
    from .fill_kernels import points_by_label

    return points_by_label(np.ascontiguousarray(mask), np.ascontiguousarray(labels),
                           np.ascontiguousarray(disparity), int(n))


def _edge_matches(left_view, right_view, e_min, e_max, colour_tol):
    (_, mL, Ll), (_, mR, Rl) = left_view.result(), right_view.result()
    return match_lines(Ll, mL, Rl, mR, e_min, e_max, colour_tol=colour_tol)


def _inliers(c, P, tol_px):
    return int((np.abs(plane_at(c, P[:, 0], P[:, 1]) - P[:, 2]) < tol_px).sum())


def background_fill(disp: np.ndarray, valid: np.ndarray) -> np.ndarray:
    """Fill invalid pixels row by row with the smaller (background-side) of the nearest valid
    disparities to the left and right; rows without any valid pixel take the column fill."""
    from .fill_kernels import row_background

    out = row_background(np.ascontiguousarray(disp, np.float32), np.ascontiguousarray(valid))
    if not np.isfinite(out).all():
        finite = np.isfinite(out)
        fill = np.nanmin(np.where(finite, out, np.nan)) if finite.any() else 0.0
        out = np.where(finite, out, fill)
    return out.astype(np.float32)


# ----------------------------------------------------------------------------- the fill

def edge_search_range(disparity: np.ndarray, width: int,
                      opts: FillOptions = FillOptions()) -> tuple[float, float] | None:
    """Disparity search range of the edge matching from window disparities: their 0.5 and 99.5
    percentiles widened by ``opts.range_margin_px`` (the minimum no lower than ``1 - width``);
    None when no disparity is finite."""
    finite = disparity[np.isfinite(disparity)]
    if not finite.size:
        return None
    lo, hi = np.percentile(finite, [0.5, 99.5])
    d_min = max(float(np.floor(lo)) - opts.range_margin_px, -width + 1)
    d_max = float(np.ceil(hi)) + opts.range_margin_px
    return d_min, d_max


def view_lines(img, opts: FillOptions = FillOptions(), labels=None):
    """Segments (``labels``, or segmented here), their mean colours and the fitted edge lines of
    one view: ``(labels, means, lines)``. The views are independent, so :func:`fill` runs the
    right one in a thread of its own (OpenCV and the compiled kernels release the GIL)."""
    lab = labels if labels is not None else \
        segment_colour(img, k=opts.segment_scale, min_size=opts.segment_min_px)
    means = segment_means(img, lab)     # uint8 sums exactly as its float32 copy (memory)
    return lab, means, fit_lines(*scan_edgels(img, lab, means), lab.shape)


def start_views(left: np.ndarray, right: np.ndarray, opts: FillOptions = FillOptions()):
    """Start, in two threads, what :func:`fill` needs of the views alone: the right view's
    :func:`view_lines` and the left view's segments (they do not depend on the disparity).
    Called before the matcher, they run beside it (``fill(..., views=start_views(...))``;
    :mod:`workflow.core.stereo_methods`); the threads call no parallel kernel, so they never
    meet the matcher's in numba's thread pool. Returns ``(pool, right view, left labels)``."""
    left, right = _bgr(left), _bgr(right)
    pool = ThreadPoolExecutor(2)
    right_view = pool.submit(view_lines, right, opts)
    left_labels = pool.submit(segment_colour, left, k=opts.segment_scale,
                              min_size=opts.segment_min_px)
    return pool, right_view, left_labels


def mondrian_planes(left, right, min_disp, max_disp, opts: FillOptions = FillOptions(), *,
                    labels=None, known=None, views=None, edges=None):
    """Seed 004 alone: segments, matched edges and the edge planes of the left view.

    ``views``: the :func:`view_lines` of the left and the right view when already computed
    (``labels`` is then ignored); ``edges``: their :func:`match_lines` if found already.
    Returns ``(labels, planes, edges)``; ``planes`` is n_seg x 3 with NaN rows where no plane.
    """
    (lf, mL, Ll), (_, mR, Rl) = views if views is not None else \
        (view_lines(left, opts, labels), view_lines(right, opts))
    E = match_lines(Ll, mL, Rl, mR, min_disp, max_disp, colour_tol=opts.colour_tol) \
        if edges is None else edges
    planes, _ = edge_planes(len(mL), mL, E, known=known, tol_px=opts.plane_tol_px,
                            lam=opts.edge_lambda, colour_tol=opts.colour_tol)
    return lf, planes, E


def range_top(d_max: float) -> float:
    """The largest value :func:`fill` may output for the half-open search range ``[., d_max)``:
    ``d_max - 1/1024``, below ``d_max`` and exact in float32, so that sub-pixel matches just
    below ``d_max`` stay as they are (``d_max - 1`` would clamp them)."""
    return float(d_max) - 2.0 ** -10


def fill(left: np.ndarray, right: np.ndarray, disparity: np.ndarray,
         confidence: np.ndarray | None, min_disp: float, max_disp: float,
         opts: FillOptions = FillOptions(), seed: int = 0, *,
         edge_range: tuple[float, float] | None = None, views=None, info: dict | None = None):
    """Merge window matching with plane fill into a 100 % dense disparity.

    Parameters
    ----------
    left, right : rectified BGR (or grey) uint8 views.
    disparity : matcher disparity of the left view (float32, inf = none).
    confidence : [0, 1] per pixel, or None (every finite disparity counts as reliable).
    min_disp, max_disp : disparity search range, px, both ends included: every output value
        lies in ``[min_disp, max_disp]``.
    opts : :class:`FillOptions`; ``opts.variant`` picks ``trusted`` (default) or ``seed004``.
    seed : RANSAC seed.
    edge_range : disparity range of the edge matching (default ``(min_disp, max_disp)``); it
        is intersected with the search range.
    views : :func:`start_views` of the same views and ``opts``, started earlier (None: here).
    info : a dict that the trusted variant fills with what its planes rest on (``labels``,
        ``planes``, ``window_planes``, spans ``lo``/``hi``; core/fill_sigma.py reads them).

    Returns
    -------
    dense : float32 disparity, finite everywhere, within ``[min_disp, max_disp]``.
    source : uint8, 1 matched, 2 plane-filled, 3 interpolated.
    """
    from . import fill_trust as ft

    trusted = opts.variant == "trusted"
    left, right = _bgr(left), _bgr(right)
    if trusted and opts.speckle_px:
        disparity, confidence = drop_speckles(disparity, confidence, min_disp, opts.speckle_px)
    # the edge lines of both views (segmentation, edgels, line fits; view_lines) are found in two
    # threads while this one fits the window planes
    pool, right_view, left_labels = start_views(left, right, opts) if views is None else views
    e_min, e_max = (min_disp, max_disp) if edge_range is None else \
        (max(min_disp, edge_range[0]), min(max_disp, edge_range[1]))
    # the left view's lines as soon as its segments are found, and once both views are done
    # their edge matches: in the views' pool, beside this thread's steps up to the window fits
    left_view = pool.submit(lambda: view_lines(left, opts, left_labels.result()))
    matched = pool.submit(_edge_matches, left_view, right_view, e_min, e_max, opts.colour_tol)
    pool.shutdown(wait=False)          # no more tasks; the four run to their end
    conf = np.ones_like(disparity) if confidence is None else confidence
    # trusted: texture is what varies more than the camera noise does (a 7x7 std of pure noise
    # is about sigma, so noise_factor sigma keeps noise from counting as texture)
    t_min = max(opts.texture_min, opts.noise_factor * ft.noise_sigma(left)) if trusted else \
        opts.texture_min
    textured = local_std(left) >= t_min
    reliable = np.isfinite(disparity) & (conf >= opts.confidence_min)
    if trusted:
        with np.errstate(invalid="ignore"):
            reliable &= (disparity >= min_disp) & (disparity <= max_disp)
    filled = np.isfinite(disparity) & (conf <= 0)  # values the matcher filled in itself
    if filled.any() and opts.fill_margin_px > 0:
        side = 2 * opts.fill_margin_px + 1
        reliable &= ~cv2.dilate(filled.astype(np.uint8), np.ones((side, side), np.uint8)) \
            .astype(bool)
    # on untextured pixels only matches that agree with their neighbours are kept
    reliable &= textured | coherent(disparity, reliable)
    if trusted and opts.unfatten_px > 0:   # fattened depth edges: workflow/core/fill_edges.py
        from .fill_edges import unfatten
        reliable &= ~unfatten(left, reliable, disparity, reach_px=opts.unfatten_px,
                              ratio=opts.unfatten_ratio)
    labels = left_labels.result()
    n = int(labels.max()) + 1
    area = np.bincount(labels.ravel(), minlength=n)
    tex_share = np.bincount(labels.ravel(), textured.ravel(), minlength=n) / np.maximum(area, 1)
    pts, bounds = _points_by_segment(reliable, labels, disparity, n)
    wts = conf[pts[:, 1].astype(int), pts[:, 0].astype(int)].astype(np.float64)
    rng = np.random.default_rng(seed)
    wplanes = np.full((n, 3), np.nan)
    lo, hi = np.full(n, np.nan), np.full(n, np.nan)   # span of each plane over its support
    supported = np.zeros(n, bool)
    share = opts.coverage_min if trusted else 0.05
    draws = {}
    for s in range(n):
        P = pts[bounds[s]:bounds[s + 1]]
        if len(P) < max(opts.min_support, share * area[s]):
            continue
        supported[s] = True
        if trusted:
            # the random draws here, in segment order; the fits in two threads (below)
            draws[s] = ft.plane_draws(P, rng)
        else:
            c, frac = ransac_plane(P, rng, tol_px=opts.plane_tol_px)
            if frac >= opts.min_inliers:
                wplanes[s] = c
    for s, c, frac, span in ft.window_fits(pts, wts, bounds, draws, opts.plane_tol_px):
        # sparse support (below the 5 % of seed 004) must agree on one plane far more
        sparse = bounds[s + 1] - bounds[s] < 0.05 * area[s]
        if frac >= (opts.sparse_inliers if sparse else opts.min_inliers) and span is not None:
            wplanes[s] = c
            lo[s], hi[s] = span
    # textured segments keep their window plane; untextured ones are searched from their edges
    known = np.where((tex_share >= opts.textured_share)[:, None], wplanes, np.nan)
    # the edge planes (mostly Python) in a thread, while this one finds the matches that check
    # them (OpenCV and a compiled kernel, without the GIL; in this thread, whose freed memory
    # they reuse: in the other, they raised the 6 MP peak by 60-100 MB)
    with ThreadPoolExecutor(1) as side:
        edge_job = side.submit(mondrian_planes, left, right, e_min, e_max, opts, known=known,
                               views=(left_view.result(), right_view.result()),
                               edges=matched.result())
        # An edge plane must explain the segment's window matches on texture away from its
        # border (where windows straddle two surfaces and fatten the nearer one) as well as
        # their RANSAC plane does, where there are enough of them; otherwise the RANSAC plane
        # (or none) is used.
        interior = segment_interior(labels, opts.border_px)    # (also for the splits, _compose)
        clean = reliable & interior & coherent(disparity, reliable)
        cpts, cb = _points_by_segment(clean, labels, disparity, n)
        _, planes, E = edge_job.result()
    checked = (np.diff(cb) >= np.maximum(opts.min_support, 0.05 * area)) & np.isnan(known[:, 0])
    checked = np.flatnonzero(checked)
    for s in checked:
        P = cpts[cb[s]:cb[s + 1]]
        need = opts.min_inliers * len(P)
        if not np.isnan(wplanes[s, 0]):
            need = max(need, 0.9 * _inliers(wplanes[s], P, opts.plane_tol_px))
        if np.isnan(planes[s, 0]) or _inliers(planes[s], P, opts.plane_tol_px) < need:
            planes[s] = wplanes[s]
    # segments whose window matches mostly miss their plane are curved: interpolate them instead;
    # trusted: also untextured ones, whose edge plane then contradicts their own matches
    if opts.planar_min > 0:
        from .fill_split import plane_counts
        tested = (tex_share >= opts.textured_share) | trusted
        # every segment's matches on its plane, counted in one pass (each iteration below
        # changes only its own segment's plane, after reading its count)
        on, _ = plane_counts(pts, np.asarray(bounds, np.int64), np.ascontiguousarray(planes),
                             np.ones(labels.shape, bool), -np.inf, float(opts.plane_tol_px))
        for s in np.flatnonzero(~np.isnan(planes[:, 0]) & tested):
            P = pts[bounds[s]:bounds[s + 1]]
            if len(P) >= max(opts.min_support, 0.05 * area[s]) and \
                    on[s] < opts.planar_min * len(P):
                # trusted: an edge plane its matches contradict gives way to their own plane
                own = wplanes[s]
                keep = trusted and not np.isnan(own[0]) and \
                    _inliers(own, P, opts.plane_tol_px) >= opts.planar_min * len(P)
                planes[s] = own if keep else np.nan
    if trusted:   # edge planes must map their segment onto its colour: core/fill_warp.py
        from .fill_warp import check_edge_planes
        planes = check_edge_planes(planes, wplanes, tex_share < opts.textured_share, labels,
                                   left_view.result()[1], right, E, colour_tol=opts.colour_tol,
                                   tol_px=opts.plane_tol_px)
    splits = []
    if trusted and opts.split_planes > 1:   # matches on several planes: core/fill_split.py
        from .fill_split import split_segments
        splits = split_segments(pts, bounds, wts, planes, wplanes, np.maximum(
            opts.min_support, opts.coverage_min * area), seed, textured & interior, max_disp,
            max_planes=opts.split_planes, opts=opts)
    pts = cpts = wts = P = None    # the point lists (3 float64 per match): memory at 6 MP
    # matches off the plane on untextured pixels of a segment planed from its edges are refilled
    edge_planed = np.isnan(known[:, 0]) & ~np.isnan(planes[:, 0])
    doubtful = ~textured & edge_planed[labels]
    if trusted and opts.override_interior:
        doubtful = np.ones_like(doubtful)
    if not trusted:
        return _compose(disparity, reliable, labels, planes, min_disp, max_disp, opts, doubtful,
                        interior=interior)
    lo, hi = ft.edge_spans(planes, wplanes, lo, hi, E, opts.plane_tol_px)
    planes[np.isnan(lo)] = np.nan      # a plane nothing supports (no inlier, no owned edge)
    # What nothing supports (no plane, or beyond a plane's bounds: segments without matches or
    # edges, curved ones, occlusions) is filled along its row from the background side of the
    # nearest trusted values (_compose). Measured against giving such segments the plane of their
    # neighbour furthest back: that was 0.1-1.2 points of bad-2 worse on Art, ArtL and Midd1.
    pd = ft.bounded_planes(planes, labels, lo, hi, opts.bound_margin_px)
    if info is not None:
        info.update(labels=labels, planes=planes, window_planes=wplanes, lo=lo, hi=hi)
    dense, source = _compose(disparity, reliable, labels, planes, min_disp, max_disp, opts,
                             doubtful, pd=pd, interior=interior)
    if opts.behind_gain >= 0:   # walls only occluding edges bound: workflow/core/fill_behind.py
        from .fill_behind import behind_walls
        dense, _ = behind_walls(dense, source, left, right, labels, planes, tex_share, E,
                                min_disp=min_disp, max_disp=max_disp, opts=opts)
    if splits:   # their plane-filled pixels take the plane of the nearest piece
        from .fill_split import paint
        dense = paint(dense, source == PLANE, pd, labels, splits, min_disp, max_disp, opts)
    del pd
    if opts.border_fill != "none":   # no-partner zone and occlusions: workflow/core/fill_border.py
        from .fill_border import fill_unmatchable

        dense, changed = fill_unmatchable(dense, source == MATCHED, min_disp, max_disp,
                                          occlusion=opts.border_fill == "occlusion",
                                          planed=source == PLANE, labels=labels,
                                          left=left, right=right)
        source[changed] = INTERPOLATED
    return dense, source


def _bgr(img: np.ndarray) -> np.ndarray:
    return cv2.cvtColor(img, cv2.COLOR_GRAY2BGR) if img.ndim == 2 else img


def _compose(disparity, reliable, labels, planes, min_disp, max_disp, opts, doubtful=None,
             pd=None, interior=None):
    """Kept matches, then segment planes, then interpolation: the dense map and its sources.

    ``pd``: the per-pixel plane disparity (bounded planes of the trusted variant), clamped into
    the range; without it the planes are evaluated unbounded and used where in range +- 1.
    ``interior``: :func:`segment_interior` of ``labels`` at ``opts.border_px``, if known."""
    h, w = labels.shape
    if pd is None:
        gx, gy = np.meshgrid(np.arange(w, dtype=np.float32), np.arange(h, dtype=np.float32))
        pl = planes[labels]
        pd = (pl[..., 0] * gx + pl[..., 1] * gy + pl[..., 2]).astype(np.float32)
        in_range = np.isfinite(pd) & (pd >= min_disp - 1) & (pd <= max_disp + 1)
    else:
        pd = np.clip(pd, min_disp, max_disp)
        in_range = np.isfinite(pd)
    # A window match far off its segment's plane is a mismatch near a segment border (the
    # window straddled it and took the other surface's disparity: fattening) or where the caller
    # says so (``doubtful``); elsewhere it is kept (the surface may be curved).
    with np.errstate(invalid="ignore"):
        off = in_range & (np.abs(disparity - pd) > opts.override_px)
    near_border = ~(segment_interior(labels, opts.border_px) if interior is None else interior)
    off &= near_border if doubtful is None else (near_border | doubtful)
    reliable = reliable & ~off
    out = np.where(reliable, disparity, np.where(in_range, pd, np.inf)).astype(np.float32)
    source = np.where(reliable, MATCHED, np.where(in_range, PLANE, INTERPOLATED)).astype(np.uint8)
    holes = ~np.isfinite(out)
    out = background_fill(out, ~holes)
    if opts.variant == "trusted" and opts.fill_rows_px > 1 and holes.any():
        # the row-wise fill decides each row alone, which draws streaks where neighbouring rows
        # meet different backgrounds: a vertical median over the filled map evens them out
        from .fill_kernels import column_median_at

        out = column_median_at(out, holes, opts.fill_rows_px)
    return np.clip(out, min_disp, max_disp).astype(np.float32), source


def mondrian_disparity(left: np.ndarray, right: np.ndarray, min_disp: float, max_disp: float,
                       opts: FillOptions = FillOptions()):
    """Seed 004 alone (no window matching): every segment with an edge plane is filled by it,
    the rest interpolated. Returns ``(dense disparity, source)`` like :func:`fill`."""
    labels, planes, _ = mondrian_planes(_bgr(left), _bgr(right), min_disp, max_disp, opts)
    none = np.full(labels.shape, np.inf, np.float32)
    return _compose(none, np.zeros(labels.shape, bool), labels, planes, min_disp, max_disp, opts)
