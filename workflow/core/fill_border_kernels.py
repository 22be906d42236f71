"""Compiled inner loop of the border and occlusion fill (:mod:`workflow.core.fill_border`).

:func:`local_planes` fits the one-sided anchor window of every run end in one compiled pass:
the numpy code it replaced built ``N x (rows x reach)`` float64 arrays of every window (about
15 of them, 200 MB per block of 8192 anchors) and took most of the border fill's time. It gives
the same bytes: each sum over a window is numpy's pairwise summation (:func:`fill_kernels._psum`)
of the same products in the same order, and the float operations are numpy's, one by one
(tests/test_fill_border.py checks it against the numpy code, kept there as the reference).

Pure (numpy, no files).
"""

from __future__ import annotations

import numba
import numpy as np

from .fill_kernels import _psum, _psum_block
from .sgm_kernels import _popcount

# error_model numpy: a zero determinant gives inf / NaN as numpy's division does (the caller
# then keeps the fronto-parallel plane), not ZeroDivisionError
_jit = numba.njit(cache=True, nogil=True, error_model="numpy")


@_jit
def _sum(a, k):
    """numpy's pairwise sum of ``a[:k]`` (:func:`fill_kernels._psum`), without its stack
    where the two halves of a window are at most 128 long (the default 7 x 31 window)."""
    if k <= 128:
        return _psum_block(a, 0, k)
    k2 = k // 2
    k2 -= k2 % 8
    if k - k2 <= 128:
        return _psum_block(a, 0, k2) + _psum_block(a, k2, k - k2)
    return _psum(a, 0, k)


@_jit
def _count(a, k):
    """Sum of ``a[:k]`` where every term is a whole number (weights 0 / 1, their products
    with pixel offsets): exact in any order, so the same as numpy's pairwise sum."""
    s = 0.0
    for i in range(k):
        s += a[i]
    return s


@_jit
def _moment(m, p, p_mean, q, q_mean, tmp, k):
    """numpy's ``(m * (p - p_mean) * (q - q_mean)).sum()`` over the first ``k`` values."""
    for i in range(k):
        tmp[i] = m[i] * (p[i] - p_mean) * (q[i] - q_mean)
    return _sum(tmp, k)


@_jit
def _wls(px, py, pd, m, tmp, k):
    """Weighted least-squares plane ``d = c0 px + c1 py + c2`` of the first ``k`` window pixels
    with weights ``m`` (0 / 1), with a ridge of 1e-3 per unit weight on the slopes; the
    expressions and their order are numpy's in the replaced row-wise code. ``tmp``: scratch."""
    sw = _count(m, k)
    if not sw > 1e-9:         # np.maximum(sum, 1e-9): NaN never occurs (weights are 0 / 1)
        sw = 1e-9
    for i in range(k):
        tmp[i] = m[i] * px[i]
    mx = _count(tmp, k) / sw
    for i in range(k):
        tmp[i] = m[i] * py[i]
    my = _count(tmp, k) / sw
    for i in range(k):
        tmp[i] = m[i] * pd[i]
    md = _sum(tmp, k) / sw
    a = _moment(m, px, mx, px, mx, tmp, k) + 1e-3 * sw
    b = _moment(m, px, mx, py, my, tmp, k)
    e = _moment(m, py, my, py, my, tmp, k) + 1e-3 * sw
    u = _moment(m, px, mx, pd, md, tmp, k)
    v = _moment(m, py, my, pd, md, tmp, k)
    det = a * e - b * b
    c0 = (e * u - b * v) / det
    c1 = (a * v - b * u) / det
    return c0, c1, md - c0 * mx - c1 * my


@_jit
def local_planes(d, anchors, ys, xs, side, reach_px, rows_px, tol_px, row0):
    """:func:`workflow.core.fill_border._local_planes` (see there): N x 3 planes in image
    coordinates (``d`` is the rows from ``row0`` on of the image), the fronto-parallel plane
    through the anchor's value where fewer than a third of the window's pixels are anchors or
    the fit is not finite."""
    h, w = d.shape
    n = ys.shape[0]
    out = np.zeros((n, 3))
    half = rows_px // 2
    k = (2 * half + 1) * reach_px
    px, py, pd = np.empty(k), np.empty(k), np.empty(k)
    m, tmp = np.empty(k), np.empty(k)
    for i in range(n):
        y0, x0 = ys[i], xs[i]
        out[i, 2] = d[y0, x0]
        j = 0
        for oy in range(-half, half + 1):
            for ox in range(reach_px):
                yy, xx = y0 + oy, x0 + side * ox
                inside = yy >= 0 and yy < h and xx >= 0 and xx < w
                yy = min(max(yy, 0), h - 1)
                xx = min(max(xx, 0), w - 1)
                m[j] = 1.0 if inside and anchors[yy, xx] else 0.0
                px[j] = np.float64(xx - x0)
                py[j] = np.float64(yy - y0)
                pd[j] = d[yy, xx]
                j += 1
        for _ in range(2):
            c0, c1, c2 = _wls(px, py, pd, m, tmp, k)
            for j in range(k):
                res = abs(c0 * px[j] + c1 * py[j] + c2 - pd[j])
                m[j] = m[j] * (1.0 if res <= tol_px else 0.0)
        c0, c1, c2 = _wls(px, py, pd, m, tmp, k)
        if _count(m, k) >= k / 3 and np.isfinite(c0) and np.isfinite(c1) and \
                np.isfinite(c2):
            # back from coordinates relative to the anchor to image coordinates
            out[i, 0] = c0
            out[i, 1] = c1
            out[i, 2] = c2 - (c0 * np.float64(x0) + c1 * np.float64(y0 + row0))
    return out


@_jit
def census_cost_at(code_l, code_r, ys, xs, ds, half):
    """Mean census Hamming cost (bits) of the ``2 half + 1`` square around each pixel
    ``(ys[i], xs[i])``, every pixel of the square compared at the centre's integer disparity
    ``ds[i]`` (the ownership test of :func:`workflow.core.fill_border._contests`; as
    ``sgm.match_cost``, pixels of the square outside the image or whose partner lies outside the
    right image are skipped; inf where none is left). Image rows, so the same for any band;
    serial (the border fill's bands run in threads)."""
    h, w = code_l.shape
    n = ys.shape[0]
    out = np.full(n, np.inf)
    for i in range(n):
        total = 0
        cnt = 0
        for yy in range(max(0, ys[i] - half), min(h, ys[i] + half + 1)):
            for xx in range(max(0, xs[i] - half), min(w, xs[i] + half + 1)):
                xr = xx - ds[i]
                if xr >= 0 and xr < w:
                    total += _popcount(code_l[yy, xx] ^ code_r[yy, xr])
                    cnt += 1
        if cnt:
            out[i] = total / cnt
    return out


@_jit
def long_runs(mask, run_px):
    """:func:`workflow.core.fill_border._runs` row by row: the pixels of ``mask`` in a
    horizontal run of at least ``run_px`` set pixels."""
    h, w = mask.shape
    out = np.zeros((h, w), np.bool_)
    for y in range(h):
        x = 0
        while x < w:
            if not mask[y, x]:
                x += 1
                continue
            x0 = x
            while x < w and mask[y, x]:
                x += 1
            if x - x0 >= run_px:
                out[y, x0:x] = True
    return out


@_jit
def next_min(r):
    """:func:`workflow.core.fill_border._next_min`: per row, the minimum of ``r`` over the
    columns strictly right of each pixel (inf at the last; NaN spreads leftwards as numpy's
    ``minimum.accumulate`` spreads it)."""
    h, w = r.shape
    out = np.empty((h, w), np.float64)
    for y in range(h):
        m = np.inf
        for x in range(w - 1, -1, -1):
            out[y, x] = m
            v = r[y, x]
            if v < m or v != v:          # numpy's minimum keeps a NaN
                m = v
    return out
