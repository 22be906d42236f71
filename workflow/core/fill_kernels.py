"""Fast pieces of the plane fill (:mod:`workflow.core.mondrian`, :mod:`workflow.core.fill_trust`)
that give exactly what the plain numpy / scipy code they replace gave (docs/planefill.md, "Speed").

All functions are pure (numpy, no files).
"""

from __future__ import annotations

import numba
import numpy as np


def column_median_at(img: np.ndarray, mask: np.ndarray, size: int) -> np.ndarray:
    """``img`` with the pixels in ``mask`` replaced by the median of ``size`` rows around them
    in their column, edge rows repeated: the values of
    ``np.where(mask, scipy.ndimage.median_filter(img, size=(size, 1), mode="nearest"), img)``
    (the window is rows ``y - size // 2 .. y + size - 1 - size // 2`` and the median the
    element of rank ``size // 2``, as scipy takes them), computed at the masked pixels only.
    ``img`` must be finite (scipy's order of NaN is not reproduced)."""
    h = img.shape[0]
    ys, xs = np.nonzero(mask)
    out = img.copy()
    if not len(ys):
        return out
    off = np.arange(size) - size // 2
    step = 1 << 18             # pixels per block: the windows' memory stays small at 6 MP
    for i in range(0, len(ys), step):
        by, bx = ys[i:i + step], xs[i:i + step]
        rows = np.clip(by[:, None] + off[None], 0, h - 1)
        vals = img[rows, bx[:, None]]
        out[by, bx] = np.partition(vals, size // 2, axis=1)[:, size // 2]
    return out


# ----------------------------------------------------------------------------- compiled kernels
#
# numba (compiled on first use, cached next to the module). Byte-identical results need the
# float operations in numpy's order: a contiguous ``sum`` is numpy's pairwise summation
# (:func:`_psum`), a ``sum(0)`` over the rows of an n x 3 array adds the rows one after the
# other, and ``np.linalg.solve`` on 2 x 2 is LAPACK's LU with partial pivoting that scales by
# the reciprocal of the pivot (:func:`_solve2`). tests/test_fill_kernels.py checks each against
# the numpy expression it stands for. ``c if c > x else x`` is Python's ``max(x, c)`` of the code
# replaced (the first argument wins a tie or a NaN), spelled out so that the kernels do the same.

_jit = numba.njit(cache=True, nogil=True)


@_jit
def _psum_block(a, lo, n):
    """numpy's pairwise sum of ``a[lo:lo + n]`` for ``n <= 128``: in order below 8, else 8
    accumulators over the multiple of 8, combined pairwise, then the rest in order."""
    if n < 8:
        r = 0.0
        for i in range(lo, lo + n):
            r += a[i]
        return r
    r0, r1, r2, r3 = a[lo], a[lo + 1], a[lo + 2], a[lo + 3]
    r4, r5, r6, r7 = a[lo + 4], a[lo + 5], a[lo + 6], a[lo + 7]
    i = 8
    m = n - n % 8
    while i < m:
        j = lo + i
        r0 += a[j]
        r1 += a[j + 1]
        r2 += a[j + 2]
        r3 += a[j + 3]
        r4 += a[j + 4]
        r5 += a[j + 5]
        r6 += a[j + 6]
        r7 += a[j + 7]
        i += 8
    r = ((r0 + r1) + (r2 + r3)) + ((r4 + r5) + (r6 + r7))
    while i < n:
        r += a[lo + i]
        i += 1
    return r


@_jit
def _psum(a, lo, n):
    """numpy's pairwise sum of ``a[lo:lo + n]``: above 128 values the sum of the two halves
    (the first a multiple of 8 long), walked with an explicit stack (a recursive numba
    function does not load from numba's cache)."""
    if n <= 128:
        return _psum_block(a, lo, n)
    los = np.empty(64, np.int64)
    ns = np.empty(64, np.int64)
    state = np.zeros(64, np.int64)
    vals = np.empty(64)
    sp, vp = 1, 0
    los[0], ns[0] = lo, n
    while sp:
        t = sp - 1
        m = ns[t]
        if m <= 128:
            vals[vp] = _psum_block(a, los[t], m)
            vp += 1
            sp -= 1
            continue
        n2 = m // 2
        n2 -= n2 % 8
        if state[t] == 0:
            state[t] = 1
            los[sp], ns[sp], state[sp] = los[t], n2, 0
            sp += 1
        elif state[t] == 1:
            state[t] = 2
            los[sp], ns[sp], state[sp] = los[t] + n2, m - n2, 0
            sp += 1
        else:
            vals[vp - 2] = vals[vp - 2] + vals[vp - 1]
            vp -= 1
            sp -= 1
    return vals[0]


@_jit
def _solve2(a, b, c, d, u, v):
    """``np.linalg.solve([[a, b], [c, d]], [u, v])``: ``(ok, x1, x2)``, ok False where LAPACK
    finds an exactly zero pivot (numpy raises LinAlgError)."""
    if abs(c) > abs(a):
        a, b, c, d = c, d, a, b
        u, v = v, u
    if a == 0.0:
        return False, 0.0, 0.0
    el = c * (1.0 / a)
    d2 = d - el * b
    if d2 == 0.0:
        return False, 0.0, 0.0
    x2 = (v - el * u) / d2
    return True, (u - b * x2) / a, x2


@_jit
def _wls_plane(P, w, buf, out):
    """:func:`workflow.core.fill_trust._wls_plane` into ``out`` (3,); False when degenerate.
    ``buf``: scratch of len(P)."""
    n = P.shape[0]
    sw = _psum(w, 0, n)
    if sw <= 0:
        return False
    m0 = m1 = m2 = 0.0
    for i in range(n):
        m0 += P[i, 0] * w[i]
        m1 += P[i, 1] * w[i]
        m2 += P[i, 2] * w[i]
    m0, m1, m2 = m0 / sw, m1 / sw, m2 / sw
    s = np.empty(5)
    for k in range(5):
        for i in range(n):
            q0, q1, q2 = P[i, 0] - m0, P[i, 1] - m1, P[i, 2] - m2
            if k == 0:
                buf[i] = w[i] * (q0 * q0)
            elif k == 1:
                buf[i] = w[i] * q0 * q1
            elif k == 2:
                buf[i] = w[i] * (q1 * q1)
            elif k == 3:
                buf[i] = w[i] * q0 * q2
            else:
                buf[i] = w[i] * q1 * q2
        s[k] = _psum(buf, 0, n)
    a00, a01, a11 = s[0], s[1], s[2]
    tr = 0.0 + a00 + a11
    t = 1e-9 if 1e-9 > tr else tr  # noqa: FURB136
    reg = 1e-6 * t
    ok, c1, c2 = _solve2(a00 + reg, a01 + 0.0, a01 + 0.0, a11 + reg, s[3], s[4])
    if not ok:
        return False
    out[0], out[1], out[2] = c1, c2, m2 - c1 * m0 - c2 * m1
    return True


@_jit
def ransac_candidates(P, tri):
    """Planes through the triples ``tri`` of points ``P`` whose normal is not vertical (as
    :func:`workflow.core.fill_trust.weighted_plane` computes them): k x 3."""
    out = np.empty((tri.shape[0], 3))
    k = 0
    for t in range(tri.shape[0]):
        i0, i1, i2 = tri[t, 0], tri[t, 1], tri[t, 2]
        a0, a1, a2 = P[i1, 0] - P[i0, 0], P[i1, 1] - P[i0, 1], P[i1, 2] - P[i0, 2]
        b0, b1, b2 = P[i2, 0] - P[i0, 0], P[i2, 1] - P[i0, 1], P[i2, 2] - P[i0, 2]
        n0 = a1 * b2 - a2 * b1
        n1 = a2 * b0 - a0 * b2
        n2 = a0 * b1 - a1 * b0
        if abs(n2) > 1e-6:
            c1 = -n0 / n2
            c2 = -n1 / n2
            out[k, 0] = c1
            out[k, 1] = c2
            out[k, 2] = P[i0, 2] - c1 * P[i0, 0] - c2 * P[i0, 1]
            k += 1
    return out[:k]


@_jit
def weighted_plane_fit(P, w, cand, sub, tol_px, irls):
    """The scoring and reweighting of :func:`workflow.core.fill_trust.weighted_plane` after its
    random draws: the best of the candidate planes ``cand`` on the points ``sub`` (or the WLS
    plane when there is no candidate), then ``irls`` Tukey rounds. Returns ``(ok, plane,
    share, inliers)``."""
    n = P.shape[0]
    c = np.empty(3)
    buf = np.empty(max(n, sub.shape[0]))
    if cand.shape[0]:
        best_k, best = 0, -np.inf
        m = sub.shape[0]
        sx, sy, sd, sw = np.empty(m), np.empty(m), np.empty(m), np.empty(m)
        for j in range(m):
            sx[j], sy[j], sd[j], sw[j] = P[sub[j], 0], P[sub[j], 1], P[sub[j], 2], w[sub[j]]
        for k in range(cand.shape[0]):
            c1, c2, c3 = cand[k, 0], cand[k, 1], cand[k, 2]
            for j in range(m):
                r = abs(c1 * sx[j] + c2 * sy[j] + c3 - sd[j])
                buf[j] = sw[j] * (1.0 if r < tol_px else 0.0)     # (res < tol) * w
            sc = _psum(buf, 0, m)
            if sc > best:
                best, best_k = sc, k
        c[:] = cand[best_k]
    elif not _wls_plane(P, w, buf, c):
        return False, c, 0.0, np.zeros(n, np.bool_)
    wt = np.empty(n)
    c_new = np.empty(3)
    for _ in range(irls):
        two = 2.0 * tol_px
        for i in range(n):
            r = abs(c[0] * P[i, 0] + c[1] * P[i, 1] + c[2] - P[i, 2]) / two
            if r < 1:
                t = 1 - r * r
                wt[i] = w[i] * (t * t)
            else:
                wt[i] = w[i] * 0.0
        if not _wls_plane(P, wt, buf, c_new):
            break
        c[:] = c_new
    inl = np.empty(n, np.bool_)
    k = 0
    for i in range(n):
        inl[i] = abs(c[0] * P[i, 0] + c[1] * P[i, 1] + c[2] - P[i, 2]) < tol_px
        if inl[i]:
            buf[k] = w[i]
            k += 1
    s_in = _psum(buf, 0, k)
    s_all = _psum(w, 0, n)
    return True, c, s_in / (1e-12 if 1e-12 > s_all else s_all), inl  # noqa: FURB136


@_jit
def fit_chains(y_of, xm, la_of, lb_of, starts, tol_px, min_rows):
    """The line splitting of :func:`workflow.core.mondrian.fit_lines`: each chain
    ``starts[c]:starts[c + 1]`` of (row ``y_of``, mean x ``xm``) edgels is split at row gaps
    and at its largest residual until every piece is straight, in the same order (a LIFO of
    pieces). Returns ``lines x 6``: la, lb, first row, last row, a, b of ``x = a y + b``."""
    out = np.empty((len(y_of) // max(min_rows, 1) + 1, 6))
    n_out = 0
    st_i = np.empty(len(y_of) + 2, np.int64)
    st_j = np.empty(len(y_of) + 2, np.int64)
    buf = np.empty(len(y_of))
    for c in range(len(starts) - 1):
        s, e = starts[c], starts[c + 1]
        if e - s < min_rows:
            continue
        sp = 1
        st_i[0], st_j[0] = s, e
        while sp:
            sp -= 1
            i, j = st_i[sp], st_j[sp]
            n = j - i
            if n < min_rows:
                continue
            g = -1
            for k in range(i, j - 1):
                if float(y_of[k + 1]) - float(y_of[k]) != 1.0:
                    g = k + 1
                    break
            if g >= 0:                       # a gap in rows: split there
                st_i[sp], st_j[sp] = i, g
                st_i[sp + 1], st_j[sp + 1] = g, j
                sp += 2
                continue
            for k in range(n):
                buf[k] = float(y_of[i + k])
            ym = _psum(buf, 0, n) / n
            xmean = _psum(xm, i, n) / n
            for k in range(n):
                buf[k] = (float(y_of[i + k]) - ym) * (xm[i + k] - xmean)
            num = _psum(buf, 0, n)
            for k in range(n):
                yc = float(y_of[i + k]) - ym
                buf[k] = yc * yc
            den = _psum(buf, 0, n)
            a = num / (1e-9 if 1e-9 > den else den)  # noqa: FURB136
            b = xmean - a * ym
            kmax, rmax = 0, -1.0
            for k in range(n):
                r = abs(a * float(y_of[i + k]) + b - xm[i + k])
                if r > rmax or k == 0:
                    kmax, rmax = k, r
            if rmax > tol_px and n >= 2 * min_rows:
                k = min(max(kmax, min_rows), n - min_rows)
                st_i[sp], st_j[sp] = i, i + k
                st_i[sp + 1], st_j[sp + 1] = i + k, j
                sp += 2
            elif rmax <= 2 * tol_px:
                out[n_out, 0], out[n_out, 1] = la_of[i], lb_of[i]
                out[n_out, 2], out[n_out, 3] = float(y_of[i]), float(y_of[j - 1])
                out[n_out, 4], out[n_out, 5] = a, b
                n_out += 1
    return out[:n_out]


@_jit
def _fit_plane_pts(P, n, ridge, out):
    """:func:`workflow.core.mondrian.fit_plane` of the first ``n`` rows of ``P`` into ``out``."""
    m0 = m1 = m2 = 0.0
    for i in range(n):
        m0 += P[i, 0]
        m1 += P[i, 1]
        m2 += P[i, 2]
    m0, m1, m2 = m0 / n, m1 / n, m2 / n
    buf = np.empty(n)
    s = np.empty(5)
    for k in range(5):
        for i in range(n):
            q0, q1, q2 = P[i, 0] - m0, P[i, 1] - m1, P[i, 2] - m2
            if k == 0:
                buf[i] = q0 * q0
            elif k == 1:
                buf[i] = q0 * q1
            elif k == 2:
                buf[i] = q1 * q1
            elif k == 3:
                buf[i] = q0 * q2
            else:
                buf[i] = q1 * q2
        s[k] = _psum(buf, 0, n)
    reg = ridge * 100.0 * n
    a, b, e = s[0] + reg, s[1], s[2] + reg
    u, v = s[3], s[4]
    det = a * e - b * b
    c1, c2 = (e * u - b * v) / det, (a * v - b * u) / det
    out[0], out[1], out[2] = c1, c2, m2 - c1 * m0 - c2 * m1


@_jit
def dfs_plane(pts, lens, tol_px, lam):
    """The search of :func:`workflow.core.mondrian._dfs_plane` over lines ``pts`` (L x 3 x 3:
    (x, y, d) at both ends and the middle, longest first) of lengths ``lens``: include-first
    depth-first search with the same pruning, on an explicit stack. Returns ``(found, plane,
    used mask, energy)``."""
    L = pts.shape[0]
    st_k = np.empty(2 * L + 2, np.int64)
    st_used = np.empty(2 * L + 2, np.int64)
    st_ex = np.empty(2 * L + 2)
    st_c = np.empty((2 * L + 2, 3))
    P = np.empty((3 * L, 3))
    res = np.empty(3 * L)
    c_new = np.empty(3)
    best_e, best_c, best_used, found = np.inf, np.zeros(3), 0, False
    sp = 1
    st_k[0], st_used[0], st_ex[0] = 0, 0, 0.0
    st_c[0, :] = np.nan
    while sp:
        sp -= 1
        k, used, ex = st_k[sp], st_used[sp], st_ex[sp]
        c0, c1, c2 = st_c[sp, 0], st_c[sp, 1], st_c[sp, 2]
        if lam * ex >= best_e:
            continue
        if k == L:
            if used == 0:
                continue
            bad = False
            for e in range(L):
                if not (used >> e) & 1:
                    for r in range(3):
                        if c0 * pts[e, r, 0] + c1 * pts[e, r, 1] + c2 > pts[e, r, 2] + tol_px:
                            bad = True
                    if bad:
                        break
            if bad:
                continue
            n = 0
            for u in range(L):
                if (used >> u) & 1:
                    for r in range(3):
                        v = abs(c0 * pts[u, r, 0] + c1 * pts[u, r, 1] + c2 - pts[u, r, 2])
                        res[n] = v * v
                        n += 1
            energy = _psum(res, 0, n) / n + lam * ex
            if energy < best_e:
                best_e, best_used, found = energy, used, True
                best_c[0], best_c[1], best_c[2] = c0, c1, c2
            continue
        n = 0
        for u in range(k + 1):
            if u == k or (used >> u) & 1:
                for r in range(3):
                    P[n, 0], P[n, 1], P[n, 2] = pts[u, r, 0], pts[u, r, 1], pts[u, r, 2]
                    n += 1
        _fit_plane_pts(P, n, 1e-3, c_new)
        rmax = -np.inf
        for i in range(n):
            v = abs(c_new[0] * P[i, 0] + c_new[1] * P[i, 1] + c_new[2] - P[i, 2])
            if v > rmax or np.isnan(v):
                rmax = v
        # the exclude branch first onto the stack, so that the include branch runs first
        st_k[sp], st_used[sp], st_ex[sp] = k + 1, used, ex + lens[k]
        st_c[sp, 0], st_c[sp, 1], st_c[sp, 2] = c0, c1, c2
        sp += 1
        if rmax <= tol_px:
            st_k[sp], st_used[sp], st_ex[sp] = k + 1, used | (1 << k), ex
            st_c[sp, 0], st_c[sp, 1], st_c[sp, 2] = c_new[0], c_new[1], c_new[2]
            sp += 1
    return found, best_c, best_used, best_e


@_jit
def _colour_dist(ma, mb):
    """``np.linalg.norm(ma - mb)`` of two float32 BGR triples, in float32 as numpy does."""
    d0, d1, d2 = ma[0] - mb[0], ma[1] - mb[1], ma[2] - mb[2]
    return np.sqrt(np.float32(0.0) + d0 * d0 + d1 * d1 + d2 * d2)


@_jit
def _pair_cost(i, j, mLa, mLb, Ly0, Ly1, La, Lb, mRa, mRb, Ry0, Ry1, Ra, Rb, min_disp, max_disp,
               tol32, den32, one32, min_rows):
    """The cost of left line ``i`` against right line ``j`` in :func:`best_line_pairs` (inf
    where the pair is no candidate)."""
    lenL = Ly1[i] - Ly0[i] + 1
    ca = _colour_dist(mLa[i], mRa[j])
    cb = _colour_dist(mLb[i], mRb[j])
    oy0 = max(Ly0[i], Ry0[j])
    oy1 = min(Ly1[i], Ry1[j])
    ov = oy1 - oy0 + 1
    lenR = Ry1[j] - Ry0[j] + 1
    union = max(Ly1[i], Ry1[j]) - min(Ly0[i], Ry0[j]) + 1
    d0 = (La[i] * oy0 + Lb[i]) - (Ra[j] * oy0 + Rb[j])
    d1 = (La[i] * oy1 + Lb[i]) - (Ra[j] * oy1 + Rb[j])
    ok = (ca < tol32 and cb < tol32 and ov >= min_rows and ov >= 0.5 * min(lenL, lenR)
          and min(d0, d1) >= min_disp - 1 and max(d0, d1) <= max_disp + 1)
    if ok:
        return np.float64((ca + cb) / den32 + one32) - ov / union
    return np.inf


#: rows per block of the row index of :func:`best_line_pairs`
_PAIR_BLOCK_ROWS = 32


@_jit
def best_line_pairs(mLa, mLb, Ly0, Ly1, La, Lb, mRa, mRb, Ry0, Ry1, Ra, Rb, min_disp, max_disp,
                    colour_tol, min_rows):
    """The candidate test and cost of :func:`workflow.core.mondrian.match_lines` for every left x
    right pair, without the nL x nR matrices: each left line's best right line and each right
    line's best left line (first index among equal costs, as ``argmin``), and whether the left
    line's best cost is finite. ``mLa`` .. : the float32 mean colours of the lines' sides.

    A candidate pair overlaps in rows by at least half the shorter line (half a row), so each
    left line is tried only against the right lines in the blocks of :data:`_PAIR_BLOCK_ROWS`
    rows that its rows, one more on each side, touch, in index order: the same costs in the same order as
    trying every pair (a 6 MP map has tens of thousands of lines on each side)."""
    nL, nR = len(Ly0), len(Ry0)
    bi = np.zeros(nL, np.int64)
    row_best = np.full(nL, np.inf)
    bj = np.zeros(nR, np.int64)
    col_best = np.full(nR, np.inf)
    tol32 = np.float32(colour_tol)
    den32 = np.float32(2 * colour_tol)
    one32 = np.float32(1.0)
    if nL == 0 or nR == 0:
        return bi, bj, np.isfinite(row_best)
    indexed = True
    top = 0.0
    for i in range(nL):
        indexed = indexed and Ly0[i] >= 0 and Ly1[i] >= Ly0[i]
        top = max(top, Ly1[i])
    for j in range(nR):
        indexed = indexed and Ry0[j] >= 0 and Ry1[j] >= Ry0[j]
        top = max(top, Ry1[j])
    indexed = indexed and top < 2.0 ** 40      # else (rows not as lines have them) every pair
    # right lines by row block (CSR, each block's lines in index order)
    blk = _PAIR_BLOCK_ROWS
    nb = int(top) // blk + 1 if indexed else 0
    start = np.zeros(nb + 1, np.int64)
    for j in range(nR if indexed else 0):
        for b in range(int(Ry0[j]) // blk, int(Ry1[j]) // blk + 1):
            start[b + 1] += 1
    for b in range(nb):
        start[b + 1] += start[b]
    fill = start[:-1].copy()
    members = np.empty(start[nb], np.int64)
    for j in range(nR if indexed else 0):
        for b in range(int(Ry0[j]) // blk, int(Ry1[j]) // blk + 1):
            members[fill[b]] = j
            fill[b] += 1
    seen = np.full(nR, -1, np.int64)
    every = np.arange(nR)
    cand = np.empty(nR, np.int64)
    for i in range(nL):
        js = every
        if indexed:
            k = 0
            # a candidate's rows reach within a row of the left line's (overlap >= 0.5 row)
            b0 = int(max(0.0, np.floor(Ly0[i] - 1))) // blk
            for b in range(b0, min(nb - 1, int(np.floor(Ly1[i] + 1)) // blk) + 1):
                for t in range(start[b], start[b + 1]):
                    j = members[t]
                    if seen[j] != i:
                        seen[j] = i
                        cand[k] = j
                        k += 1
            js = np.sort(cand[:k])
        for j in js:
            cost = _pair_cost(i, j, mLa, mLb, Ly0, Ly1, La, Lb, mRa, mRb, Ry0, Ry1, Ra, Rb,
                              min_disp, max_disp, tol32, den32, one32, min_rows)
            if cost < row_best[i]:
                row_best[i], bi[i] = cost, j
            if cost < col_best[j]:
                col_best[j], bj[j] = cost, i
    return bi, bj, np.isfinite(row_best)


@_jit
def label_sums(lab, flat, n):
    """Per-label pixel counts and float64 channel sums, added in pixel order (what
    ``np.bincount(lab, flat[:, c])`` adds): ``(counts n, sums n x channels)``."""
    cnt = np.zeros(n, np.int64)
    sums = np.zeros((n, flat.shape[1]))
    for i in range(len(lab)):
        k = lab[i]
        cnt[k] += 1
        for c in range(flat.shape[1]):
            sums[k, c] += np.float64(flat[i, c])
    return cnt, sums


@_jit
def points_by_label(mask, labels, disparity, n):
    """``(x, y, d)`` (float64) of the pixels in ``mask``, grouped by label in raster order within
    each label, and each label's start (n + 1 bounds): the ``np.nonzero`` order stably sorted
    by label, without the sort."""
    h, w = mask.shape
    start = np.zeros(n + 1, np.int64)
    for y in range(h):
        for x in range(w):
            if mask[y, x]:
                start[labels[y, x] + 1] += 1
    for k in range(n):
        start[k + 1] += start[k]
    pos = start[:-1].copy()
    pts = np.empty((start[n], 3))
    for y in range(h):
        for x in range(w):
            if mask[y, x]:
                k = labels[y, x]
                i = pos[k]
                pts[i, 0], pts[i, 1], pts[i, 2] = float(x), float(y), np.float64(disparity[y, x])
                pos[k] = i + 1
    return pts, start


@_jit
def plane_image(planes, labels, lo, hi, margin_px):
    """:func:`workflow.core.fill_trust.bounded_planes`: each pixel's segment plane in float64,
    clipped to ``[lo - margin, hi + margin]`` of the segment (NaN where any of them is NaN, as
    ``np.clip`` gives it), as float32."""
    h, w = labels.shape
    out = np.empty((h, w), np.float32)
    for y in range(h):
        fy = np.float64(np.float32(y))
        for x in range(w):
            k = labels[y, x]
            v = planes[k, 0] * np.float64(np.float32(x)) + planes[k, 1] * fy + planes[k, 2]
            a, b = lo[k] - margin_px, hi[k] + margin_px
            if np.isnan(v) or np.isnan(a) or np.isnan(b):
                out[y, x] = np.nan
            else:
                out[y, x] = np.float32(min(max(v, a), b))
    return out


_NB8 = np.array([[-1, 0], [1, 0], [0, -1], [0, 1], [-1, -1], [-1, 1], [1, -1], [1, 1]])


@_jit
def absorb_thin(labels, pad, imgf, n, nb8):
    """One pass of the thin-segment absorption of :func:`workflow.core.segment.segment_colour`,
    in place: every pixel of a thin segment (fewer than max(3, 10 % of its area) pixels whose
    four neighbours share its label) takes the label of the neighbour (``nb8`` order, labels
    read from ``pad``) whose segment's float32 mean colour is nearest to its colour, among the
    neighbours in segments that are not thin. ``imgf``: the colours, float32 or uint8 (read as
    float32: the same numbers). Returns the number of pixels in thin segments (0: nothing to
    do)."""
    h, w = labels.shape
    nc = imgf.shape[2]
    n_int = np.zeros(n, np.int64)
    cnt = np.zeros(n, np.int64)
    sums = np.zeros((n, nc))
    for y in range(h):
        for x in range(w):
            lab = labels[y, x]
            cnt[lab] += 1
            for c in range(nc):
                sums[lab, c] += np.float64(imgf[y, x, c])
            if pad[y, x + 1] == lab and pad[y + 2, x + 1] == lab and pad[y + 1, x] == lab \
                    and pad[y + 1, x + 2] == lab:
                n_int[lab] += 1
    thin = np.empty(n, np.bool_)
    for k in range(n):
        t = 0.1 * cnt[k]
        thin[k] = n_int[k] < (t if t > 3.0 else 3.0)  # noqa: FURB136
    mean = np.empty((n, nc), np.float32)
    for k in range(n):
        for c in range(nc):
            mean[k, c] = np.float32(sums[k, c] / max(cnt[k], 1))
    n_thin = 0
    for y in range(h):
        for x in range(w):
            if not thin[labels[y, x]]:
                continue
            n_thin += 1
            best, best_lab = np.float32(np.inf), -1
            for q in range(8):
                nb = pad[y + 1 + nb8[q, 0], x + 1 + nb8[q, 1]]
                if thin[nb]:
                    continue
                s = np.float32(0.0)
                for c in range(nc):
                    d = np.float32(imgf[y, x, c]) - mean[nb, c]
                    s += d * d
                s = np.sqrt(s)
                if s < best:
                    best, best_lab = s, nb
            if best_lab >= 0 and np.isfinite(best):
                labels[y, x] = best_lab
    return n_thin


@_jit
def window_fits_batch(pts, wts, starts, ends, cand, cand_at, sub, sub_at, tol_px, irls):
    """:func:`weighted_plane_fit` of many segments in one call (serial, without the GIL; the
    fill runs in forked workers, where no ``parallel=True`` kernel may run: fill_border.py's
    ``_serial_census``): segment ``k`` has the points ``pts[starts[k]:ends[k]]`` (weights
    ``wts``), the candidate planes ``cand[cand_at[k]:cand_at[k + 1]]`` and the scoring points
    ``sub[sub_at[k]:sub_at[k + 1]]`` (indices into its points). Returns ``(ok, planes, share,
    n_inliers, lo, hi)`` per segment: what :func:`workflow.core.fill_trust.window_fits` makes of
    each fit, its plane's span ``lo .. hi`` over the inliers (``c0 x + c1 y + c2``, as numpy
    evaluates it) where at least 3 are inliers. Each segment is fitted on its own, so the
    split among threads changes nothing."""
    m = starts.shape[0]
    ok = np.zeros(m, np.bool_)
    planes = np.full((m, 3), np.nan)
    share = np.zeros(m)
    n_in = np.zeros(m, np.int64)
    lo = np.full(m, np.nan)
    hi = np.full(m, np.nan)
    for k in range(m):
        P = pts[starts[k]:ends[k]]
        good, c, frac, inl = weighted_plane_fit(P, wts[starts[k]:ends[k]],
                                                cand[cand_at[k]:cand_at[k + 1]],
                                                sub[sub_at[k]:sub_at[k + 1]], tol_px, irls)
        if not good:
            continue
        ok[k] = True
        planes[k, 0], planes[k, 1], planes[k, 2] = c[0], c[1], c[2]
        share[k] = frac
        first = True
        for i in range(P.shape[0]):
            if inl[i]:
                n_in[k] += 1
                v = c[0] * P[i, 0] + c[1] * P[i, 1] + c[2]
                if first or v < lo[k]:
                    lo[k] = v
                if first or v > hi[k]:
                    hi[k] = v
                first = False
    return ok, planes, share, n_in, lo, hi


@_jit
def row_background(disp, valid):
    """:func:`workflow.core.mondrian.background_fill`'s rows (finite ``disp`` where ``valid``):
    each other pixel the smaller of the nearest valid values left and right of it (inf: none)."""
    h, w = disp.shape
    out = np.empty((h, w), np.float32)
    for y in range(h):
        last = np.float32(np.inf)
        for x in range(w):
            if valid[y, x]:
                last = disp[y, x]
            out[y, x] = last
        nxt = np.float32(np.inf)
        for x in range(w - 1, -1, -1):
            if valid[y, x]:
                nxt = disp[y, x]
            elif nxt < out[y, x]:
                out[y, x] = nxt
    return out
