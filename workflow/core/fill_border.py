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
isolated surviving match is not evidence of a surface). An anchor's plane is its segment's plane
where its matched value lies on it (within ``tol_px``), else the fronto-parallel plane through its
value.

Which pixels are replaced (none of them a kept match):

* border zone: left of the row's first anchor ``x_a`` that sees a partner, the pixels where the
  anchor's plane extended leftwards has no partner (``x < d_ext(x)``) or the current value claims
  none (``x < d(x)``);
* occlusions (``occlusion=True``): pixels whose value hides a kept match to their left from the
  right camera (their right-view position lies left of that match's by a pixel or more: a value
  too near, e.g. the foreground's plane run into the band it occludes), and pixels hidden by a kept
  match to their right (classic occlusion).

All functions are pure (numpy/scipy, no files).
"""

from __future__ import annotations

import warnings

import numpy as np


def _runs(mask: np.ndarray, run_px: int) -> np.ndarray:
    """Pixels of ``mask`` lying in a horizontal run of at least ``run_px`` set pixels."""
    if run_px <= 1:
        return mask.copy()
    h, w = mask.shape
    m = mask.astype(np.int32)
    # run length ending at x (left to right) and starting at x (right to left)
    fwd = np.zeros((h, w), np.int32)
    bwd = np.zeros((h, w), np.int32)
    acc = np.zeros(h, np.int32)
    for x in range(w):
        acc = (acc + 1) * m[:, x]
        fwd[:, x] = acc
    acc = np.zeros(h, np.int32)
    for x in range(w - 1, -1, -1):
        acc = (acc + 1) * m[:, x]
        bwd[:, x] = acc
    return mask & (fwd + bwd - 1 >= run_px)


def _local_planes(d: np.ndarray, anchors: np.ndarray, ys: np.ndarray, xs: np.ndarray,
                  side: int, reach_px: int, rows_px: int, tol_px: float) -> np.ndarray:
    """Planes (N x 3) fitted to the anchor pixels of a window beside each of the anchors
    ``(ys, xs)``: columns ``x .. x + side * (reach_px - 1)`` (``side`` +1: the window lies right
    of the anchor, -1: left of it), ``rows_px`` rows centred on ``y``; least squares, then again
    on the points within ``tol_px`` of the first fit. Where fewer than a third of the window's
    pixels are anchors the plane is the fronto-parallel one through the anchor's value.

    One-sided, so that a window beside a band of unmatched pixels never reaches across it."""
    h, w = d.shape
    n = len(ys)
    out = np.zeros((n, 3))
    out[:, 2] = d[ys, xs]
    if n == 0:
        return out
    half = rows_px // 2
    oy, ox = np.mgrid[-half:half + 1, 0:reach_px]
    oy, ox = oy.ravel(), side * ox.ravel()
    yy, xx = ys[:, None] + oy[None], xs[:, None] + ox[None]
    inside = (yy >= 0) & (yy < h) & (xx >= 0) & (xx < w)
    yy, xx = yy.clip(0, h - 1), xx.clip(0, w - 1)
    m = (inside & anchors[yy, xx]).astype(np.float64)
    px, py = (xx - xs[:, None]).astype(np.float64), (yy - ys[:, None]).astype(np.float64)
    pd = d[yy, xx].astype(np.float64)
    for _ in range(2):
        c = _wls(px, py, pd, m)
        res = np.abs(c[:, :1] * px + c[:, 1:2] * py + c[:, 2:] - pd)
        m = m * (res <= tol_px)
    c = _wls(px, py, pd, m)
    good = (m.sum(1) >= oy.size / 3) & np.all(np.isfinite(c), 1)
    # back from coordinates relative to the anchor to image coordinates
    c[:, 2] -= c[:, 0] * xs + c[:, 1] * ys
    out[good] = c[good]
    return out


def _wls(px, py, pd, m):
    """Row-wise weighted least-squares plane ``d = c0 px + c1 py + c2`` (N x 3, NaN where
    singular): a small ridge keeps a single row of points fronto-parallel across the rows."""
    sw = np.maximum(m.sum(1), 1e-9)
    mx, my, md = ((m * v).sum(1) / sw for v in (px, py, pd))
    qx, qy, qd = px - mx[:, None], py - my[:, None], pd - md[:, None]
    a = (m * qx * qx).sum(1) + 1e-3 * sw
    b = (m * qx * qy).sum(1)
    e = (m * qy * qy).sum(1) + 1e-3 * sw
    u, v = (m * qx * qd).sum(1), (m * qy * qd).sum(1)
    det = a * e - b * b
    with np.errstate(invalid="ignore", divide="ignore"):
        c0, c1 = (e * u - b * v) / det, (a * v - b * u) / det
    return np.stack([c0, c1, md - c0 * mx - c1 * my], 1)


def anchor_planes(dense: np.ndarray, anchors: np.ndarray, *, reach_px: int = 15,
                  rows_px: int = 7, tol_px: float = 1.0) -> np.ndarray:
    """H x W x 3 plane ``d = c0 x + c1 y + c2`` at the ends of the anchor runs (NaN elsewhere):
    at a run's left end the plane of the anchors right of it, at its right end the plane of
    those left of it (:func:`_local_planes`); these are the nearest anchors of any pixel that is
    not one."""
    h, w = dense.shape
    c = np.full((h, w, 3), np.nan, np.float32)
    pad = np.zeros((h, 1), bool)
    starts = anchors & ~np.concatenate([pad, anchors[:, :-1]], 1)
    ends = anchors & ~np.concatenate([anchors[:, 1:], pad], 1)
    for mask, side in ((starts, 1), (ends, -1)):
        ys, xs = np.nonzero(mask)
        c[ys, xs] = _local_planes(dense, anchors, ys, xs, side, reach_px, rows_px, tol_px)
    return c


def _whole_runs(mask: np.ndarray, hit: np.ndarray) -> np.ndarray:
    """The horizontal runs of ``mask`` that contain a pixel of ``hit``."""
    h, w = mask.shape
    starts = mask & ~np.concatenate([np.zeros((h, 1), bool), mask[:, :-1]], 1)
    rid = np.cumsum(starts.ravel()).reshape(h, w)
    bad = np.zeros(int(rid.max()) + 1, bool)
    bad[rid[hit & mask]] = True
    return mask & bad[rid]


def _next_min(r: np.ndarray) -> np.ndarray:
    """Per row, the minimum of ``r`` over the columns strictly right of each pixel."""
    h = r.shape[0]
    return np.concatenate([np.minimum.accumulate(r[:, ::-1], axis=1)[:, ::-1][:, 1:],
                           np.full((h, 1), np.inf)], 1)


def _nearest(anchors: np.ndarray):
    """Column of the nearest anchor at or left of / at or right of every pixel (-1 / w: none)."""
    h, w = anchors.shape
    cols = np.arange(w)[None]
    left = np.maximum.accumulate(np.where(anchors, cols, -1), axis=1)
    right = np.minimum.accumulate(np.where(anchors, cols, w)[:, ::-1], axis=1)[:, ::-1]
    return left, right


def _eval(c: np.ndarray, cols: np.ndarray, rows_px: int = 1) -> np.ndarray:
    """Planes ``c`` of the anchors at ``cols`` (per row) evaluated at every pixel, as the median
    over the anchors of the ``rows_px`` rows centred on the pixel's (one anchor's plane may be
    a small segment's wrong one; inf where no row has an anchor: column -1 or w)."""
    h, w = cols.shape
    gx = np.arange(w, dtype=np.float32)[None]
    gy = np.arange(h, dtype=np.float32)[:, None]
    half = max(rows_px, 1) // 2
    vals = []
    for o in range(-half, half + 1):
        rows = np.clip(np.arange(h) + o, 0, h - 1)[:, None]
        cl = cols[rows[:, 0]]
        ok = (cl >= 0) & (cl < w)
        cc = c[rows, cl.clip(0, w - 1)]
        v = cc[..., 0] * gx + cc[..., 1] * gy + cc[..., 2]
        vals.append(np.where(ok, v, np.nan).astype(np.float32))
    with np.errstate(invalid="ignore"), warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)     # all-NaN columns: no anchor
        med = np.nanmedian(np.stack(vals), axis=0)
    return np.where(np.isfinite(med), med, np.inf)


def fill_unmatchable(dense: np.ndarray, kept: np.ndarray, min_disp: float, max_disp: float, *,
                     occlusion: bool = True, tol_px: float = 1.0, run_px: int = 5,
                     cross_px: float = 1.0, rows_px: int = 7, reach_px: int = 31,
                     edge_px: float = 5.0):
    """Give the border zone and occluded pixels the plane of the background next to them.

    Parameters
    ----------
    dense : H x W float32 disparity, finite (the fill's map before this step).
    kept : H x W bool, the kept matches (never changed).
    min_disp, max_disp : every output value lies in ``[min_disp, max_disp]``.
    occlusion : also replace occluded pixels (else only the left border zone).
    tol_px : the anchor planes' inlier band (px).
    run_px : kept matches count as anchors in horizontal runs of at least this many pixels.
    cross_px : a right-view position behind another by at least this much counts as hidden (px).
    rows_px : the background value is the median of the anchor planes of this many rows.
    reach_px : width of the window of anchors an anchor plane is fitted to (px).
    edge_px : matches whose partner lies closer than this to the right image's left edge are
        no anchors: a matcher clamps ``d <= x``, so a pixel without a partner gets ``d`` near
        ``x``, and its window is cut by the image border (px).

    Returns
    -------
    out : float32 disparity, finite, in ``[min_disp, max_disp]``.
    changed : bool mask of the replaced pixels.
    """
    h, w = dense.shape
    d = dense.astype(np.float64)
    x = np.arange(w, dtype=np.float64)[None]
    # a kept match that a run of kept matches to its right hides from the right camera (its
    # right-view position lies behind theirs) is false: an occluded pixel has no partner
    # (a run is one surface: when part of it is hidden the whole run goes)
    runs = _runs(kept, run_px)
    hidden = kept & (x - d >= _next_min(np.where(runs, x - d, np.inf)) + cross_px)
    kept = kept & ~_whole_runs(kept, hidden)
    anchors = _runs(kept & (x - d >= edge_px), run_px)
    c = anchor_planes(d, anchors, reach_px=reach_px, rows_px=rows_px, tol_px=tol_px)
    ends = ~np.isnan(c[..., 0])        # the ends of the anchor runs: nearest anchors
    left, right = _nearest(ends)
    d_left, d_right = _eval(c, left, rows_px), _eval(c, right, rows_px)
    changed = np.zeros((h, w), bool)
    # left border zone: left of the first anchor that sees a partner
    starts = anchors & ~np.concatenate([np.zeros((h, 1), bool), anchors[:, :-1]], 1)
    sees = starts
    first = np.where(sees.any(1), sees.argmax(1), -1)
    has = first >= 0
    ext = _eval(c, np.where(has, first, w)[:, None].repeat(w, 1), rows_px)
    before = has[:, None] & (x < first[:, None])
    zone = before & ((x < ext) | (x < d))
    changed |= zone
    value = np.where(zone, ext, d)
    if occlusion:
        r = x - value
        # hides a kept match to its left: a kept pixel left of x lands right of x's position
        rk = np.where(kept, r, -np.inf)
        prev_max = np.concatenate([np.full((h, 1), -np.inf),
                                   np.maximum.accumulate(rk, axis=1)[:, :-1]], 1)
        # hidden by a kept match to its right
        next_min = _next_min(np.where(kept, r, np.inf))
        occ = ~kept & ~zone & ((prev_max >= r + cross_px) | (r >= next_min + cross_px))
        bg = np.minimum(d_left, d_right)
        occ &= np.isfinite(bg)
        value = np.where(occ, bg, value)
        changed |= occ
    out = np.clip(value, min_disp, max_disp).astype(np.float32)
    return out, changed
