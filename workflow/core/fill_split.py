"""Segments whose own matches lie on several planes (docs/planefill.md, "Segments on several
planes").

A colour segment is one plane in seed 004's model, but a segment often holds more than one
surface: a white book cover in front of a white wall, the slats of a grey chair, a curved jug
whose matches are right but lie on no single plane. Its window plane (the RANSAC plane of its
matches) then describes one part, and the fill gives that plane to the segment's unmatched pixels
in the other parts too, where it can be many pixels off. Here the matches that the segment's plane
leaves out are given planes of their own, one after the other (sequential RANSAC with the same
confidence-weighted fit as the first plane), and every unmatched pixel of the segment takes the
plane of the match nearest to it in the image (Euclidean distance, within the segment): the
segment becomes piecewise planar, each piece used only next to the matches that measured it
(``split_reach_px``; farther away the segment's own plane stays) and bounded to their disparity
span like every plane of the trusted fill.

All functions are pure (numpy/SciPy and one compiled count, no files).
"""

from __future__ import annotations

import sys
from dataclasses import dataclass
from itertools import pairwise

import numba
import numpy as np


@dataclass
class Split:
    """One segment's planes: ``planes`` k x 3, their spans ``lo``/``hi`` over their inliers, and
    the seed pixels (``xs``, ``ys``, int) with the index of the plane each one lies on."""

    segment: int
    planes: np.ndarray
    lo: np.ndarray
    hi: np.ndarray
    xs: np.ndarray
    ys: np.ndarray
    plane_of: np.ndarray


def _residuals(planes: np.ndarray, P: np.ndarray) -> np.ndarray:
    """|plane - d| of every point (columns) for every plane (rows)."""
    return np.abs(planes[:, 0, None] * P[:, 0] + planes[:, 1, None] * P[:, 1]
                  + planes[:, 2, None] - P[:, 2])


def split_planes(P: np.ndarray, w: np.ndarray, first: np.ndarray, need: int, rng, *,
                 max_planes: int, min_inliers: float, planar_min: float,
                 tol_px: float) -> np.ndarray | None:
    """The planes of one segment's matches ``P`` (n x (x, y, d)), weights ``w``.

    ``first``: the segment's plane (NaN row: none). Further planes are fitted to the matches no
    plane so far explains (within ``tol_px``) while at least ``need`` of them are left, each
    accepted when its inliers carry ``min_inliers`` of their weight and number at least ``need``;
    at most ``max_planes`` in all. Returns the k x 3 planes when there are at least two and
    together they explain at least ``planar_min`` of the matches (the planar test of a single
    plane, applied to the set), else None (the segment stays as it was).
    """
    from .fill_trust import weighted_plane

    planes = [] if np.isnan(first[0]) else [np.asarray(first, np.float64)]
    left = np.ones(len(P), bool)
    if planes:
        left &= _residuals(planes[0][None], P)[0] >= tol_px
    while len(planes) < max_planes and left.sum() >= max(need, 3):
        c, frac, inl = weighted_plane(P[left], w[left], rng, tol_px=tol_px)
        if np.isnan(c[0]) or frac < min_inliers or inl.sum() < need:
            break
        planes.append(c)
        idx = np.flatnonzero(left)
        left[idx[inl]] = False
    if len(planes) < 2:
        return None
    pl = np.array(planes)
    explained = (_residuals(pl, P) < tol_px).any(0)
    return pl if explained.mean() >= planar_min else None


def seeds_of(planes: np.ndarray, P: np.ndarray, tol_px: float):
    """Each match within ``tol_px`` of a plane, with the index of the plane nearest to it:
    ``(inlier mask, plane index)``; and each plane's span over its own seeds ``(lo, hi)``."""
    r = _residuals(planes, P)
    k = r.argmin(0)
    inl = r[k, np.arange(len(P))] < tol_px
    lo, hi = np.full(len(planes), np.nan), np.full(len(planes), np.nan)
    for j in range(len(planes)):
        m = inl & (k == j)
        if m.any():
            v = planes[j, 0] * P[m, 0] + planes[j, 1] * P[m, 1] + planes[j, 2]
            lo[j], hi[j] = v.min(), v.max()
    return inl, k, lo, hi


def paint(dense, planed, pd, labels, splits: list[Split], min_disp, max_disp, opts):
    """``dense`` with the plane-filled pixels (``planed``) of each split segment that still
    hold the segment's one plane (``pd``, the per-pixel bounded planes) on the plane of the seed
    nearest to them (Euclidean, seeds of the same segment only) where that seed is at most
    ``opts.split_reach_px`` away, clamped to that plane's span plus ``opts.bound_margin_px``
    and into ``[min_disp, max_disp]``."""
    dense = dense.copy()
    # each split segment's pixels, in raster order, from one pass over the labels (no
    # full-image comparison per split segment, whose count grows with the image)
    for sp, (ys, xs) in zip(splits, _pixels_of(labels, [sp.segment for sp in splits])):
        one = np.clip(pd[ys, xs], min_disp, max_disp)
        todo = planed[ys, xs] & (dense[ys, xs] == one)
        ys, xs = ys[todo], xs[todo]
        if not len(ys):
            continue
        y0, x0 = min(ys.min(), sp.ys.min()), min(xs.min(), sp.xs.min())
        shape = (max(ys.max(), sp.ys.max()) - y0 + 1, max(xs.max(), sp.xs.max()) - x0 + 1)
        box = np.ones(shape, bool)
        box[sp.ys - y0, sp.xs - x0] = False         # seeds are the zeros of the transform
        which = np.full(shape, -1, np.int64)
        which[sp.ys - y0, sp.xs - x0] = sp.plane_of
        iy, ix = nearest_zero(box)
        ry, rx = ys - y0, xs - x0
        sy, sx = iy[ry, rx], ix[ry, rx]
        # the Euclidean distance as scipy's distance_transform_edt computes it (float64)
        dist = np.sqrt((sy - ry).astype(np.float64) ** 2 + (sx - rx).astype(np.float64) ** 2)
        near = dist <= opts.split_reach_px
        ys, xs = ys[near], xs[near]
        j = which[sy[near], sx[near]]
        c = sp.planes[j]
        v = c[:, 0] * xs.astype(np.float32) + c[:, 1] * ys.astype(np.float32) + c[:, 2]
        v = np.clip(v, sp.lo[j] - opts.bound_margin_px, sp.hi[j] + opts.bound_margin_px)
        dense[ys, xs] = np.clip(v, min_disp, max_disp).astype(np.float32)
    return dense


def _pixels_of(labels: np.ndarray, segments: list[int]) -> list[tuple[np.ndarray, np.ndarray]]:
    """``(ys, xs)`` (int64, raster order) of the pixels of each label in ``segments``."""
    if not segments:
        return []
    slot = np.full(int(labels.max()) + 1, -1, np.int32)
    slot[segments] = np.arange(len(segments), dtype=np.int32)
    at = slot[labels]
    ys, xs = np.nonzero(at >= 0)
    k = at[ys, xs]
    order = np.argsort(k, kind="stable")          # stable: raster order within each label
    ends = np.searchsorted(k[order], np.arange(len(segments) + 1))
    ys, xs = ys[order].astype(np.int64), xs[order].astype(np.int64)
    return [(ys[a:b], xs[a:b]) for a, b in pairwise(ends)]


#: the compiled module :func:`_feature_transform` loaded, once per process
_LOADED: list = []


def _feature_transform():
    """scipy's compiled Euclidean feature transform (``scipy.ndimage``'s
    ``distance_transform_edt`` calls it), loaded without running ``scipy.ndimage``'s package
    code: that import costs 0.25-0.3 CPU s (its array-API layer clones numpy, importing
    ``numpy.f2py``), a fixed cost of every matching command with a plane fill. None where the
    module is not where this scipy keeps it (the caller then uses ``scipy.ndimage``)."""
    name = "scipy.ndimage._nd_image"
    mod = sys.modules.get(name) or (_LOADED[0] if _LOADED else None)
    if mod is None:
        try:
            import importlib.machinery
            import importlib.util

            import scipy

            finder = importlib.machinery.FileFinder(
                f"{scipy.__path__[0]}/ndimage",     # "/": Windows takes it too
                (importlib.machinery.ExtensionFileLoader, importlib.machinery.EXTENSION_SUFFIXES))
            spec = finder.find_spec(name)
            if spec is None:
                return None
            mod = importlib.util.module_from_spec(spec)
            spec.loader.exec_module(mod)
        except ImportError:
            return None
        # kept here, not in sys.modules (where loading a single-phase extension puts it): a
        # later ``import scipy.ndimage`` then imports it as usual, as the package's attribute
        if sys.modules.get(name) is mod:
            del sys.modules[name]
        _LOADED.append(mod)
    return getattr(mod, "euclidean_feature_transform", None)


def nearest_zero(box: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Row and column (int32 arrays of ``box``'s shape) of the zero of ``box`` nearest to each
    pixel: the indices of ``scipy.ndimage.distance_transform_edt(box, return_indices=True)``,
    from the same compiled transform (so the same choice among equally near zeros)."""
    transform = _feature_transform()
    if transform is None:
        from scipy import ndimage

        return tuple(ndimage.distance_transform_edt(box, return_distances=False,
                                                    return_indices=True))
    ft = np.zeros((2,) + box.shape, np.int32)
    transform(np.where(box, 1, 0).astype(np.int8), None, ft)
    return ft[0], ft[1]


@numba.njit(cache=True, nogil=True)
def plane_counts(pts, bounds, planes, interior, strip_px, tol_px):
    """Per segment ``s``, of its matches ``pts[bounds[s]:bounds[s + 1]]`` (x, y, d) on
    ``interior`` pixels at ``x >= strip_px``: how many its plane ``planes[s]`` explains
    (``|c0 x + c1 y + c2 - d| < tol_px``, evaluated as numpy evaluates :func:`_residuals` and
    ``mondrian._inliers``) and how many it leaves out (``>= tol_px``; a NaN plane counts in
    neither). One pass, no H x W or per-match temporaries (at 6 MP a numpy count took 0.3 GB)."""
    on = np.zeros(len(bounds) - 1, np.int64)
    off = np.zeros(len(bounds) - 1, np.int64)
    for s in range(len(bounds) - 1):
        c0, c1, c2 = planes[s, 0], planes[s, 1], planes[s, 2]
        for i in range(bounds[s], bounds[s + 1]):
            x, y, d = pts[i, 0], pts[i, 1], pts[i, 2]
            if interior[np.int64(y), np.int64(x)] and x >= strip_px:
                r = abs(c0 * x + c1 * y + c2 - d)
                if r < tol_px:
                    on[s] += 1
                elif r >= tol_px:
                    off[s] += 1
    return on, off


def split_segments(pts, bounds, wts, planes, wplanes, need, seed: int, interior,
                   strip_px: float, *, max_planes: int, opts) -> list[Split]:
    """:class:`Split` of every segment whose plane is its window plane and whose matches lie on
    at least two planes (:func:`split_planes`).

    ``pts``/``bounds``: the matches sorted by segment (``mondrian._points_by_segment``), ``wts``
    their confidences, ``need`` the fewest inliers of a plane per segment. Only the matches on
    ``interior`` pixels (textured, away from the segment's border, where a window straddling it
    fattens the nearer surface) and at ``x >= strip_px`` (the search range's top: left of it the
    matcher could only search ``d <= x``, so a true disparity may have been out of its reach and
    a confident match there can be wrong) found or seed a piece. ``opts``: ``FillOptions``
    (``min_inliers``, ``planar_min``, ``plane_tol_px``)."""
    tol = opts.plane_tol_px
    rng = np.random.default_rng(seed)
    out = []
    with np.errstate(invalid="ignore"):
        is_window = np.all(planes == wplanes, axis=1)
    todo = np.flatnonzero(is_window & (np.diff(bounds) >= 2 * need))
    # per segment, the inner matches (below) that its plane leaves out: where they are fewer
    # than max(need, 3), split_planes finds no second plane and draws no random number, so
    # those segments (most of a textured image's) are passed over here, with the same result
    _, left = plane_counts(pts, np.asarray(bounds, np.int64),
                           np.ascontiguousarray(planes, np.float64),
                           np.ascontiguousarray(interior, np.bool_), float(strip_px), float(tol))
    todo = todo[left[todo] >= np.maximum(need[todo].astype(np.int64), 3)] if max_planes > 1 \
        else todo[:0]
    for s in todo:
        P = pts[bounds[s]:bounds[s + 1]]
        inner = interior[P[:, 1].astype(np.int64), P[:, 0].astype(np.int64)] & \
            (P[:, 0] >= strip_px)
        P = P[inner]
        pl = split_planes(P, wts[bounds[s]:bounds[s + 1]][inner], planes[s], int(need[s]), rng,
                          max_planes=max_planes, min_inliers=opts.min_inliers,
                          planar_min=opts.planar_min, tol_px=tol)
        if pl is None:
            continue
        inl, k, lo, hi = seeds_of(pl, P, tol)
        keep = ~np.isnan(lo)
        if keep.sum() < 2:
            continue
        remap = np.cumsum(keep) - 1
        m = inl & keep[k]
        out.append(Split(int(s), pl[keep], lo[keep], hi[keep], P[m, 0].astype(np.int64),
                         P[m, 1].astype(np.int64), remap[k[m]]))
    return out
