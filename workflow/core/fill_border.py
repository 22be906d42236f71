"""Disparity where no match can exist: the left border zone and occlusions (plane fill, last step).

A left pixel ``x`` with disparity ``d`` is seen by the right camera at ``x - d``. Two kinds of
pixels have no partner there, so no matcher can measure them and whatever the fill put there was
guessed:

* **the left border zone**: ``x - d < 0``, the point lies left of the right image;
* **occlusions**: a nearer surface to the right of the pixel covers ``x - d`` in the right view
  (the band left of a foreground object's left edge).

Both belong to the surface *behind*: at the left border the background continues leftwards out of
the right camera's view, and an occluded band is background that the foreground hides from the
right camera. So (the classic occlusion filling of seed 004's scanline fallback, with planes
instead of constants) each such pixel takes the plane of the nearest trusted pixel on its row, the
lower (farther) of the one to its left and the one to its right, evaluated at the pixel as a plane;
at the left border only the right one exists. That is the only place where a plane is used beyond
the segment that supports it, and only along the epipolar line into pixels that nothing measured.

The trusted pixels (anchors) are kept matches in runs of at least ``run_px`` along the row (an
isolated surviving match is not evidence of a surface) whose partner lies ``edge_px`` inside the
right image. Kept runs that a nearer run (or, in the strip ``x < max_disp``, a plane-filled
pixel) to their right hides from the right camera are dropped first: an occluded pixel has no
true match. With the views, so are kept runs in the strip that took the right view's columns
from the surface beside them (:func:`_contests`: whichever matches those columns better owns
them; decided per patch of runs across rows, :func:`_owned`), and their segments keep no own
plane in the zone. An anchor's plane is fitted to the anchors of a one-sided window ``reach_px`` wide
beside it (:func:`_local_planes`), followed at most ``follow_px`` along the row, and read as the
median over the anchors of ``rows_px`` rows.

Which pixels are replaced:

* border zone: left of the row's first anchor (and of ``max_disp``), the pixels that have no
  partner under their own value or under the first anchor's plane extended leftwards; a
  segment's plane stays there where its segment has anchors and nothing to its right hides it;
* occlusions (``occlusion=True``): pixels that are no kept match and whose value hides a kept
  match to their left from the right camera (their right-view position lies left of that
  match's by a pixel or more: a value too near, e.g. the foreground's plane run into the band
  it occludes), and pixels without a segment plane hidden by a kept match to their right
  (classic occlusion);
* then a vertical median over the replaced pixels evens out the rows' separate decisions.

All functions are pure (numpy, no files).
"""

from __future__ import annotations

from concurrent.futures import ThreadPoolExecutor
from itertools import pairwise

import numpy as np


def _run_ids(mask: np.ndarray) -> np.ndarray:
    """A number per horizontal run of ``mask`` (1, 2, ... in reading order; meaningless outside
    the mask)."""
    h = mask.shape[0]
    starts = mask & ~np.concatenate([np.zeros((h, 1), bool), mask[:, :-1]], 1)
    return np.cumsum(starts.ravel()).reshape(mask.shape)


def _runs(mask: np.ndarray, run_px: int) -> np.ndarray:
    """Pixels of ``mask`` lying in a horizontal run of at least ``run_px`` set pixels
    (compiled, without the GIL: :func:`workflow.core.fill_border_kernels.long_runs`)."""
    from .fill_border_kernels import long_runs

    return long_runs(np.ascontiguousarray(mask, np.bool_), int(run_px))


def _local_planes(d: np.ndarray, anchors: np.ndarray, ys: np.ndarray, xs: np.ndarray,
                  side: int, reach_px: int, rows_px: int, tol_px: float,
                  row0: int = 0) -> np.ndarray:
    """Planes (N x 3) fitted to the anchor pixels of a window beside each of the anchors
    ``(ys, xs)``: columns ``x .. x + side * (reach_px - 1)`` (``side`` +1: the window lies right
    of the anchor, -1: left of it), ``rows_px`` rows centred on ``y`` (clamped to the image,
    pixels outside it weigh 0); least squares with a ridge of 1e-3 per point on the slopes (a
    single row of points stays fronto-parallel across the rows), then twice again on the points
    within ``tol_px`` of the last fit. Where fewer than a third of the window's pixels are
    anchors, or the fit is not finite, the plane is the fronto-parallel one through the
    anchor's value.

    One-sided, so that a window beside a band of unmatched pixels never reaches across it.
    ``d`` may be the rows from ``row0`` on of the image: the planes are in its coordinates.
    Compiled (:func:`workflow.core.fill_border_kernels.local_planes`)."""
    from .fill_border_kernels import local_planes

    return local_planes(np.ascontiguousarray(d, np.float64), np.ascontiguousarray(anchors),
                        np.ascontiguousarray(ys, np.int64), np.ascontiguousarray(xs, np.int64),
                        int(side), int(reach_px), int(rows_px), float(tol_px), int(row0))


class AnchorPlanes:
    """Planes ``d = c0 x + c1 y + c2`` at the ends of the anchor runs, computed when first asked
    for: at a run's left end the plane of the anchors right of it, at its right end that of the
    anchors left of it (:func:`_local_planes`); these ends are the nearest anchors of any pixel
    that is not one."""

    def __init__(self, dense, anchors, *, reach_px: int, rows_px: int, tol_px: float,
                 row0: int = 0):
        h, w = dense.shape
        pad = np.zeros((h, 1), bool)
        self.starts = anchors & ~np.concatenate([pad, anchors[:, :-1]], 1)
        self.ends = anchors & ~np.concatenate([anchors[:, 1:], pad], 1)
        self.c = np.full((h, w, 3), np.nan, np.float32)
        self.args = (dense, anchors, reach_px, rows_px, tol_px)
        self.row0 = row0           # first image row of ``dense``: planes in image coordinates

    def at(self, ys: np.ndarray, xs: np.ndarray) -> np.ndarray:
        """The planes (N x 3) at the run ends ``(ys, xs)``."""
        dense, anchors, reach_px, rows_px, tol_px = self.args
        todo = np.isnan(self.c[ys, xs, 0])
        if todo.any():
            w = dense.shape[1]
            key = np.unique(ys[todo].astype(np.int64) * w + xs[todo])
            ty, tx = key // w, key % w
            step = 8192                # anchors per block: keeps the windows' memory small
            for side, mask in ((1, self.starts[ty, tx]), (-1, ~self.starts[ty, tx])):
                sy, sx = ty[mask], tx[mask]
                for i in range(0, len(sy), step):
                    self.c[sy[i:i + step], sx[i:i + step]] = _local_planes(
                        dense, anchors, sy[i:i + step], sx[i:i + step], side, reach_px,
                        rows_px, tol_px, self.row0)
        return self.c[ys, xs]


def _whole_runs(mask: np.ndarray, hit: np.ndarray) -> np.ndarray:
    """The horizontal runs of ``mask`` that contain a pixel of ``hit``."""
    rid = _run_ids(mask)
    bad = np.zeros(int(rid.max()) + 1, bool)
    bad[rid[hit & mask]] = True
    return mask & bad[rid]


def _next_min(r: np.ndarray) -> np.ndarray:
    """Per row, the minimum of ``r`` over the columns strictly right of each pixel (compiled,
    without the GIL: :func:`workflow.core.fill_border_kernels.next_min`)."""
    from .fill_border_kernels import next_min

    return next_min(np.ascontiguousarray(r, np.float64))


def _nearest(anchors: np.ndarray):
    """Column of the nearest anchor at or left of / at or right of every pixel (-1 / w: none)."""
    w = anchors.shape[1]
    cols = np.arange(w)[None]
    left = np.maximum.accumulate(np.where(anchors, cols, -1), axis=1)
    right = np.minimum.accumulate(np.where(anchors, cols, w)[:, ::-1], axis=1)[:, ::-1]
    return left, right


def _eval(c: AnchorPlanes, cols: np.ndarray, ys: np.ndarray, xs: np.ndarray,
          rows_px: int = 1, reach_px: int = 0) -> np.ndarray:
    """At the pixels ``(ys, xs)``, the planes ``c`` of their anchors (column ``cols[y, x]`` of
    the row) evaluated there, as the median over the anchors of the ``rows_px`` rows centred on
    the pixel's (one anchor's plane may be wrong); inf where no row has an anchor (-1 or w).

    With ``reach_px`` a plane is followed at most that far from its anchor along the row
    (about twice the width of the window it was fitted to) and held constant beyond: its slope
    is only known to the precision of that window, and further out the error would grow with
    the distance."""
    h, w = cols.shape
    half = max(rows_px, 1) // 2
    vals = np.full((2 * half + 1, len(ys)), np.nan, np.float32)
    for k, o in enumerate(range(-half, half + 1)):
        yo = np.clip(ys + o, 0, h - 1)
        cl = cols[yo, xs]
        ok = (cl >= 0) & (cl < w)
        cc = c.at(yo[ok], cl[ok])
        xe = xs[ok] if reach_px <= 0 else np.clip(xs[ok], cl[ok] - reach_px, cl[ok] + reach_px)
        vals[k, ok] = cc[:, 0] * xe + cc[:, 1] * (ys[ok] + c.row0) + cc[:, 2]
    vals.sort(axis=0)                                  # NaN (no anchor) last
    n = np.isfinite(vals).sum(0)
    med = np.take_along_axis(vals, np.maximum(n - 1, 0)[None] // 2, 0)[0]
    return np.where(n > 0, med, np.inf)


#: Bands of :func:`fill_unmatchable` filled at the same time (threads); each holds about a
#: band's temporaries (a megapixel band: about 100 MB).
BAND_THREADS = 2


def fill_unmatchable(dense: np.ndarray, kept: np.ndarray, min_disp: float, max_disp: float, *,
                     occlusion: bool = True, tol_px: float = 1.0, run_px: int = 5,
                     cross_px: float = 1.0, rows_px: int = 7, reach_px: int = 15,
                     follow_px: int = 31,
                     edge_px: float = 5.0, planed: np.ndarray | None = None,
                     smooth_rows_px: int = 15, labels: np.ndarray | None = None,
                     band_rows: int | None = None, left: np.ndarray | None = None,
                     right: np.ndarray | None = None):
    """Give the border zone and occluded pixels the plane of the background next to them.

    Parameters
    ----------
    dense : H x W float32 disparity, finite (the fill's map before this step).
    kept : H x W bool, the kept matches (changed only where they are dropped as hidden).
    min_disp, max_disp : every output value lies in ``[min_disp, max_disp]``.
    occlusion : also replace occluded pixels (else only the left border zone).
    tol_px : the anchor planes' inlier band (px).
    run_px : kept matches count as anchors in horizontal runs of at least this many pixels.
    cross_px : a right-view position behind another by at least this much counts as hidden (px).
    rows_px : the background value is the median of the anchor planes of this many rows.
    reach_px : width of the window of anchors an anchor plane is fitted to (px). Narrow, so
        that the window holds the surface right beside the gap it is continued into and
        seldom reaches over the next depth edge: 15 against 31 (the earlier value), 11 and 21
        were chosen by cross-validation on both folds (docs/planefill.md).
    follow_px : an anchor plane is followed at most this far along the row from its anchor and
        held constant beyond (px): about twice the window's width, since the slope is only
        known to that window's precision (cross-validated with ``reach_px``).
    edge_px : matches whose partner lies closer than this to the right image's left edge are
        no anchors: a matcher clamps ``d <= x``, so a pixel without a partner gets ``d`` near
        ``x``, and its window is cut by the image border (px).
    smooth_rows_px : the replaced pixels are evened out by a vertical median over this many
        rows (1 = off).
    labels : H x W int, the fill's segments (optional; a segment plane in the border zone
        stays only where its segment has anchors).
    planed : H x W bool, pixels filled with their segment's plane (optional; they may reveal a
        false match in the border strip, below).
    band_rows : rows filled at a time (None: about a megapixel per band). Every step looks at
        most ``2 (rows_px // 2) + smooth_rows_px // 2`` rows up and down, so each band is
        filled with that many rows more on either side and only its own rows are kept: the
        result is the same bytes for any band height, and the memory is that of one band (with
        the views, the ownership test runs first over the whole image, its contests band by
        band with ``rows_px // 2 + 2`` rows more, its patches on the image's H x W masks).
    left, right : the rectified views (optional): with them, kept runs in the border strip
        whose right-view columns the surface beside them matches better are dropped, decided
        per patch of runs across rows (:func:`_owned`).

    Returns
    -------
    out : float32 disparity, finite, in ``[min_disp, max_disp]``.
    changed : bool mask of the replaced pixels.
    """
    h, w = dense.shape
    band = max(1, int(band_rows) if band_rows is not None else 2**20 // max(w, 1))
    steps = {"occlusion": occlusion, "tol_px": tol_px, "run_px": run_px, "cross_px": cross_px,
             "rows_px": rows_px, "reach_px": reach_px, "follow_px": follow_px,
             "edge_px": edge_px,
             "smooth_rows_px": smooth_rows_px}
    codes = None if left is None or right is None else census_strip(left, right, max_disp)
    halo = 2 * (max(rows_px, 1) // 2) + max(smooth_rows_px, 1) // 2
    edges = list(pairwise([*range(0, h, band), h]))
    stolen = tainted = None
    if codes is not None:
        # the ownership test on the whole image first (its contests need rows_px // 2 rows of
        # planes and the cost window around each band), decided per patch of runs across rows
        stolen, doubted = _owned(dense, kept, max_disp, planed, codes, edges,
                        max(rows_px, 1) // 2 + COST_HALF, run_px, cross_px, edge_px, tol_px,
                        _plane_args(steps))
        if labels is not None:
            tainted = _tainted(labels, stolen | doubted, run_px)
        del doubted
    if band >= h:
        return _fill_band(dense, kept, min_disp, max_disp, planed, labels, None,
                          stolen=stolen, tainted=tainted, **steps)
    # the bands are independent and write their own rows: BAND_THREADS at a time (numpy and
    # the compiled kernels release the GIL), so the memory is that of as many bands
    threads = max(1, min(BAND_THREADS, len(edges)))

    def each_band(fn):
        if threads == 1:
            for edge in edges:
                fn(edge)
        else:
            with ThreadPoolExecutor(threads) as pool:
                list(pool.map(fn, edges))

    anchored = None
    if labels is not None:
        # which segments have anchors anywhere (row by row: the bands' own rows suffice)
        anchors = np.zeros((h, w), bool)

        def band_anchors(edge):
            y0, y1 = edge
            got = _kept_anchors(dense[y0:y1], kept[y0:y1], max_disp,
                                None if planed is None else planed[y0:y1], run_px, cross_px,
                                edge_px, None if stolen is None else stolen[y0:y1])
            anchors[y0:y1] = got[1]

        each_band(band_anchors)
        anchored = _anchored(labels, anchors)
        del anchors
    out = np.empty((h, w), np.float32)
    changed = np.empty((h, w), bool)

    def one_band(edge):
        y0, y1 = edge
        a, b = max(0, y0 - halo), min(h, y1 + halo)
        o, c = _fill_band(dense[a:b], kept[a:b], min_disp, max_disp,
                          None if planed is None else planed[a:b],
                          None if labels is None else labels[a:b], anchored, row0=a,
                          stolen=None if stolen is None else stolen[a:b], tainted=tainted,
                          **steps)
        out[y0:y1], changed[y0:y1] = o[y0 - a:y1 - a], c[y0 - a:y1 - a]

    each_band(one_band)
    return out, changed


def _kept_anchors(dense, kept, max_disp, planed, run_px, cross_px, edge_px, stolen=None):
    """``(kept, anchors, d, r)`` of :func:`fill_unmatchable`: the kept matches without the runs
    that a run (or a planed pixel in the border strip) to their right hides from the right
    camera and without ``stolen`` (:func:`_owned`, optional), their anchors, the disparity and
    the right-view positions ``x - d`` (float64). Row by row."""
    w = dense.shape[1]
    d = dense.astype(np.float64)
    x = np.arange(w, dtype=np.float64)[None]
    r = x - d                                         # right-view positions
    # a kept match that a run of kept matches to its right hides from the right camera (its
    # right-view position lies behind theirs) is false: an occluded pixel has no partner
    # (a run is one surface: when part of it is hidden the whole run goes)
    runs = _runs(kept, run_px)
    hidden = kept & (r >= _next_min(np.where(runs, r, np.inf)) + cross_px)
    if planed is not None:
        # where the partner may lie left of the right image (x < max_disp), a matcher that
        # searches d <= x only finds a wrong farther match and takes the right view's columns
        # from the true surface, which then fails its left-right check: those unmatched pixels
        # carry their segment's plane, and it hides the wrong match
        hidden |= kept & (x < max_disp) & \
            (r >= _next_min(np.where(runs | planed, r, np.inf)) + cross_px)
    kept = kept & ~_whole_runs(kept, hidden)
    del runs, hidden                                  # (H x W temporaries: memory at 6 MP)
    if stolen is not None:
        # false runs in the strip that took the right view's columns from the surface beside
        # them (the right view decides whose they are): dropped whole
        kept = kept & ~stolen
    anchors = _runs(kept & (r >= edge_px), run_px)
    return kept, anchors, d, r


def _owned(dense, kept, max_disp, planed, codes, edges, halo, run_px, cross_px, edge_px,
           tol_px, planes):
    """The kept runs of the border strip that the ownership test drops (H x W bool).

    Each candidate run's contest (:func:`_contests`) is held row by row, band by band (with
    ``halo`` rows more on either side, so the result does not depend on the bands). The
    decision is not: a false match is a 2-D patch, and deciding each row alone drops some of
    its rows and keeps their neighbours, which draws horizontal streaks. The candidate runs
    are joined into patches across rows (:func:`_patches`: vertically adjacent pixels within
    ``tol_px`` of each other, one surface), each patch's contests are summed (the mean census
    cost of all its run pixels against that of all its gap pixels), and every candidate run of
    a patch that lost goes. Returns ``(stolen, doubted)``: ``doubted`` are the runs that lost
    their own row's contest (whatever their patch decided), which still count against their
    segment's plane (:func:`_tainted`)."""
    h, w = dense.shape
    cand = np.zeros((h, w), bool)
    found = []

    def band(edge):
        y0, y1 = edge
        a, b = max(0, y0 - halo), min(h, y1 + halo)
        k, anchors, d, r = _kept_anchors(dense[a:b], kept[a:b], max_disp,
                                         None if planed is None else planed[a:b], run_px,
                                         cross_px, edge_px)
        c, tests = _contests(d, k, anchors, r, max_disp, codes, a, run_px=run_px, **planes)
        cand[y0:y1] = c[y0 - a:y1 - a]
        return [t for t in tests if y0 <= t[0] < y1]

    # on images of several bands, each band's halves in BAND_THREADS threads (numpy and the
    # kernels release the GIL; halves, so that the memory stays that of one band), their tests
    # joined in row order: the same list as one band after the other, since the halo makes
    # each row's contest the same. One band (a small image) stays in this thread: on arrays
    # that small the threads mostly wait for each other's GIL
    if len(edges) > 1:
        halves = [p for y0, y1 in edges for p in ((y0, (y0 + y1) // 2), ((y0 + y1) // 2, y1))
                  if p[0] < p[1]]
        with ThreadPoolExecutor(BAND_THREADS) as pool:
            for tests in pool.map(band, halves):
                found += tests
    else:
        found = band(edges[0])
    if not found:
        return np.zeros((h, w), bool), np.zeros((h, w), bool)
    rid = _run_ids(cand)
    patch = _patches(cand, dense, rid, tol_px)
    sums = np.zeros((int(patch.max()) + 1, 4))
    alone = np.zeros(len(patch), bool)
    for y, x, own, n_own, gap, n_gap in found:
        sums[patch[rid[y, x]]] += (own, n_own, gap, n_gap)
        alone[rid[y, x]] = gap * n_own < own * n_gap
    lost = (sums[:, 1] > 0) & (sums[:, 3] > 0) & \
        (sums[:, 2] * sums[:, 1] < sums[:, 0] * sums[:, 3])     # gap mean < run mean
    return cand & lost[patch[rid]], cand & alone[rid]


def _patches(cand, dense, rid, tol_px):
    """Per run id of ``cand`` (``rid`` = :func:`_run_ids`), the number of its patch: runs are
    joined where a pixel of one lies right above a pixel of the other and their disparities
    differ by at most ``tol_px`` (union-find by repeated minimum labels)."""
    n = int(rid.max()) + 1
    link = cand[:-1] & cand[1:] & (np.abs(dense[:-1].astype(np.float64) - dense[1:]) <= tol_px)
    u, v = rid[:-1][link], rid[1:][link]
    lab = np.arange(n)
    while True:
        m = np.minimum(lab[u], lab[v])
        new = lab.copy()
        np.minimum.at(new, u, m)
        np.minimum.at(new, v, m)
        new = new[new]
        if np.array_equal(new, lab):
            return lab
        lab = new


def _anchored(labels: np.ndarray, anchors: np.ndarray) -> np.ndarray:
    """Per segment label, whether it holds an anchor."""
    return np.bincount(labels[anchors], minlength=int(labels.max()) + 1) > 0


def _tainted(labels: np.ndarray, stolen: np.ndarray, run_px: int) -> np.ndarray:
    """Per segment label, whether a run's worth (``run_px``) of its kept matches were shown
    false by the right view (:func:`_owned`): its plane was fitted to them too."""
    return np.bincount(labels[stolen], minlength=int(labels.max()) + 1) >= run_px


#: Census window of the ownership test (:func:`_contests`): the matcher's 9 x 7 census
#: (SgmOptions), compared over a 5 x 5 square (its ``cost5``), so that both hypotheses are
#: judged by the evidence the matcher itself had.
CENSUS_HALF_W, CENSUS_HALF_H, COST_HALF = 4, 3, 2


def census_strip(left: np.ndarray, right: np.ndarray, max_disp: float):
    """Census codes (:func:`workflow.core.sgm.census_codes`) of both views' columns that the
    ownership test can read: a contested pixel lies left of ``2 max_disp`` (its right-view
    position is that of a match in the strip ``x < max_disp``, its disparity below
    ``max_disp``), its 5 x 5 window and census window a few columns further."""
    from .costs import to_grey

    w = left.shape[1]
    cols = min(w, 2 * int(np.ceil(max_disp)) + 2 * (COST_HALF + CENSUS_HALF_W) + 2)
    more = min(w, cols + CENSUS_HALF_W)         # the census of the last columns sees real pixels
    # the two views in two threads (the compiled census releases the GIL)
    with ThreadPoolExecutor(1) as pool:
        second = pool.submit(_serial_census, np.ascontiguousarray(to_grey(right)[:, :more]),
                             CENSUS_HALF_W, CENSUS_HALF_H)
        first = _serial_census(np.ascontiguousarray(to_grey(left)[:, :more]), CENSUS_HALF_W,
                               CENSUS_HALF_H)
        return first[:, :cols], second.result()[:, :cols]


def _serial_census(grey: np.ndarray, half_w: int, half_h: int) -> np.ndarray:
    """The bits of :func:`workflow.core.sgm.census_codes` (same order, replicated borders) on
    the calling thread (:func:`workflow.core.sgm_kernels.census_serial`). The fill runs in
    forked worker processes (io/workers.py), and numba's OpenMP threading layer aborts a forked
    child that starts a parallel region after the parent used one (the match stage does), so no
    ``parallel=True`` kernel may run here."""
    import cv2

    from .sgm_kernels import census_serial

    pad = cv2.copyMakeBorder(grey, half_h, half_h, half_w, half_w, cv2.BORDER_REPLICATE)
    return census_serial(np.ascontiguousarray(grey), pad, half_w, half_h)


def _contests(d, kept, anchors, r, max_disp, codes, row0, *, run_px, rows_px, reach_px,
              follow_px, tol_px):
    """``(candidates, contests)``: the kept runs starting in the border strip (left of
    ``max_disp``, an H x W mask of their pixels) and, for those the right view can judge,
    ``(image row, run start, run's summed cost, its pixels, gap's summed cost, its pixels)``:
    whether their right-view columns belong to the surface right of them.

    Left of ``x = max_disp`` a pixel whose true partner lies left of the right image can only
    be matched wrongly (the matcher searches ``d <= x``); such a false run takes right-view
    columns that belong to the true surface, which then fails its left-right check and leaves
    a gap between the false run and the next anchor run. Geometry alone cannot tell this from
    a farther surface beside the occluded band of a nearer one (the gap is then that band).
    The right view can: under the next anchor run's plane continued leftwards over the gap
    (as :func:`_fill_band` would continue it), the gap pixels that land on the run's right-view
    columns compete with the run for them, and a right-view pixel shows one surface. The run
    is false where those gap pixels match there better than the run's own pixels (mean census
    cost over a 5 x 5 square, ``codes`` = :func:`census_strip`); with at least ``run_px``
    of them (a contest between runs, not single pixels). :func:`_owned` decides per patch.
    ``d`` may be rows from ``row0`` on.
    """
    from .fill_border_kernels import census_cost_at

    h, w = d.shape
    code_l, code_r = codes
    cols = code_l.shape[1]
    pad = np.zeros((h, 1), bool)
    kruns = _runs(kept, run_px)
    kstart = kruns & ~np.concatenate([pad, kruns[:, :-1]], 1)
    astart = anchors & ~np.concatenate([pad, anchors[:, :-1]], 1)
    cand_y, cand_x = np.nonzero(kstart[:, :min(w, int(np.ceil(max_disp)))])
    if len(cand_y) == 0:
        return np.zeros((h, w), bool), []
    rid = _run_ids(kruns)
    # every kept run starting in the strip is a candidate (a short one has no contest of its
    # own but may belong to a patch that lost one)
    kid = _run_ids(kept)
    kst = kept & ~np.concatenate([pad, kept[:, :-1]], 1)
    kst[:, int(np.ceil(max_disp)):] = False
    first = np.zeros(int(kid.max()) + 2, bool)
    first[kid[kst]] = True
    candidates = kept & first[kid]
    end = np.zeros(int(rid.max()) + 2, np.int64)
    np.maximum.at(end, rid[kruns], np.nonzero(kruns)[1])
    # the next anchor run's start right of each candidate's end
    wcols = np.arange(w)[None]
    nxt = np.minimum.accumulate(np.where(astart, wcols, w)[:, ::-1], axis=1)[:, ::-1]
    c = AnchorPlanes(d, anchors, reach_px=reach_px, rows_px=rows_px, tol_px=tol_px, row0=row0)
    tests = []
    for y, a in zip(cand_y.tolist(), cand_x.tolist()):
        b = int(end[rid[y, a]])
        s2 = int(nxt[y, b + 1]) if b + 1 < w else w
        if s2 >= w or b >= cols:
            continue
        gy = np.full(1, y)
        # the next run's plane, continued leftwards as the border step continues it
        cc = c.at(gy, np.full(1, s2))[0]
        gx = np.arange(b + 1, s2)
        xe = np.maximum(gx, s2 - follow_px)
        d2 = cc[0] * xe + cc[1] * (y + row0) + cc[2]
        r2 = gx - d2
        r1 = r[y, a:b + 1]
        hit = (r2 >= r1.min() - 0.5) & (r2 <= r1.max() + 0.5) & (r2 >= 0) & (gx < cols - 2)
        if hit.sum() < run_px or not np.isfinite(d2[hit]).all():
            continue
        xs1 = np.arange(a, min(b + 1, cols))
        tests.append((y, a, b, xs1, np.rint(d[y, xs1]), gx[hit], np.rint(d2[hit])))
    found = []
    for y, a, b, xs1, d1, gx, d2 in tests:
        cost = [census_cost_at(code_l, code_r, np.full(len(xx), y + row0, np.int64),
                               xx.astype(np.int64), dd.astype(np.int64), COST_HALF)
                for xx, dd in ((xs1, d1), (gx, d2))]
        found.append((y + row0, a, float(cost[0].sum()), len(cost[0]), float(cost[1].sum()),
                      len(cost[1])))
    return candidates, found


def _plane_args(steps: dict) -> dict:
    """The anchor-plane keywords of :func:`_contests` from :func:`fill_unmatchable`'s."""
    return {k: steps[k] for k in ("rows_px", "reach_px", "follow_px", "tol_px")}


def _fill_band(dense, kept, min_disp, max_disp, planed, labels, anchored, *, occlusion, tol_px,
               run_px, cross_px, rows_px, reach_px, follow_px, edge_px, smooth_rows_px,
               row0=0, stolen=None, tainted=None):
    """:func:`fill_unmatchable` on the rows ``dense`` from image row ``row0`` on (planes in
    image coordinates, so that a band gives the whole image's bytes; ``anchored``: per label,
    whether the segment has anchors in the whole image, None: from these rows; ``stolen``:
    these rows of :func:`_owned`'s drops, ``tainted``: per label, whether runs of it were
    shown false, :func:`_tainted`; None: none)."""
    h, w = dense.shape
    x = np.arange(w, dtype=np.float64)[None]
    kept, anchors, d, r = _kept_anchors(dense, kept, max_disp, planed, run_px, cross_px,
                                        edge_px, stolen)
    c = AnchorPlanes(d, anchors, reach_px=reach_px, rows_px=rows_px, tol_px=tol_px, row0=row0)
    changed = np.zeros((h, w), bool)
    value = d.copy()
    # left border zone: left of the row's first anchor (and of max_disp, beyond which every
    # partner lies inside the right image); there the background plane ext continues leftwards
    planed = np.zeros((h, w), bool) if planed is None else planed
    first = np.where(c.starts.any(1), c.starts.argmax(1), -1)
    ys, xs = np.nonzero((x < first[:, None]) & (x < max_disp) & ~kept)
    ext = _eval(c, np.broadcast_to(first[:, None], (h, w)), ys, xs, rows_px, follow_px)
    # a segment's plane (its support lies elsewhere on the segment) stays where it is farther
    # than ext: the zone belongs to the surface behind; it goes where a plane-filled or kept
    # pixel to its right hides it from the right camera (it cannot be that far)
    blocked = planed & (r >= _next_min(np.where(anchors | planed, r, np.inf)) + cross_px)
    zone = (xs < ext) | (xs < d[ys, xs])              # no partner under either value
    ys, xs, ext = ys[zone], xs[zone], ext[zone]
    keep_own = planed[ys, xs] & ~blocked[ys, xs]
    if labels is not None:
        # ... and only where its segment has anchors: a segment inside the strip has no support
        # that could be matched, its plane came from false matches or edges
        if anchored is None:
            anchored = _anchored(labels, anchors)
        keep_own &= anchored[labels[ys, xs]]
        if tainted is not None:
            # ... nor where the right view showed some of its matches false: its plane was
            # fitted to them (cross-validated against keeping it, docs/planefill.md)
            keep_own &= ~tainted[labels[ys, xs]]
    new = np.where(keep_own, d[ys, xs], ext)
    ok = np.isfinite(new) & (new != d[ys, xs])
    ys, xs = ys[ok], xs[ok]
    value[ys, xs] = new[ok]
    changed[ys, xs] = True
    del blocked, r
    if occlusion:
        r = x - value
        # hides a kept match to its left: a kept pixel left of x lands right of x's position
        rk = np.where(kept, r, -np.inf)
        prev_max = np.concatenate([np.full((h, 1), -np.inf),
                                   np.maximum.accumulate(rk, axis=1)[:, :-1]], 1)
        # hidden by a kept match to its right
        next_min = _next_min(np.where(kept, r, np.inf))
        # a segment's plane stays where it is only hidden (an occluded background plane is
        # consistent); where it hides a kept match it cannot be right
        occ = ~kept & ~changed & ((prev_max >= r + cross_px) |
                                  (~planed & (r >= next_min + cross_px)))
        ys, xs = np.nonzero(occ)
        del r, rk, prev_max, next_min, occ
        left, right = _nearest(c.starts | c.ends)
        bg = np.minimum(_eval(c, left, ys, xs, rows_px, follow_px),
                        _eval(c, right, ys, xs, rows_px, follow_px))
        del left, right
        ok = np.isfinite(bg)
        value[ys[ok], xs[ok]] = bg[ok]
        changed[ys[ok], xs[ok]] = True
    if smooth_rows_px > 1 and changed.any():
        # each row decides alone, which draws streaks where neighbouring rows meet different
        # anchors: a vertical median over the replaced pixels evens them out (as in mondrian)
        # (fill_kernels.column_median_at: scipy's median_filter at the changed pixels only,
        # without importing scipy, a fixed start-up cost of every matching command)
        from .fill_kernels import column_median_at

        value = column_median_at(value, changed, smooth_rows_px)
    out = np.clip(value, min_disp, max_disp).astype(np.float32)
    return out, changed
