"""Compiled inner loops of semi-global matching (:mod:`workflow.core.sgm`).

The arithmetic of a path step is done in int16 and wraps (:func:`_add16`, :func:`_sub16`), so
LLVM vectorises the loops over the disparities 16 lanes wide (AVX2); numba's own integer
arithmetic widens to int64, four lanes. Wrapping changes nothing: every path cost and its
operands stay below 32767 (``_BIG`` + P1 <= 30252, ``min + P2 <= 2 x 6063``; :mod:`sgm_options`
bounds P2 to 6000 and P1 to 4 x 63), and the sums over paths are stored in int16 as before
(where they would exceed it they wrapped in the former int64 code's stores just the same).

Two schedules give the same numbers (each output cell is computed by the same operations in
the same order, whatever thread does it):

* bands in parallel (:func:`sweep_bands`): one task per thread, each running its share of the
  bands one after the other with its own buffers;
* one band at a time, its rows split among the threads (:func:`sweep_band_rows`): for a large
  image, where the bands' buffers of downward sums together would exceed the memory budget.
  The horizontal paths of every band row are added to those sums in a row-parallel pass
  between the two sweeps; the vertical and diagonal paths of a row are split into column
  chunks, and the winners are taken per column chunk.
"""

from __future__ import annotations

import numpy as np

from . import numba_startup  # noqa: F401  (numba's start-up: before njit is taken from numba)

# isort: split
from numba import njit, prange, types
from numba.extending import intrinsic

#: Value of a path cost that can never win (int16 storage; see the module docstring).
BIG = 30000
#: Never reached by a sum of eight int16 path costs (the former int64 "no candidate" value).
_NEVER = BIG * 8


@intrinsic
def _popcount(typingctx, x):
    """Number of set bits of a uint64 (LLVM ``ctpop``: one instruction on current CPUs)."""
    sig = types.uint64(types.uint64)

    def codegen(context, builder, signature, args):
        return builder.ctpop(args[0])
    return sig, codegen


@intrinsic
def _add16(typingctx, a, b):
    """``a + b`` in int16, wrapping (numba's ``+`` widens to int64 and stops 16-lane SIMD)."""
    sig = types.int16(types.int16, types.int16)

    def codegen(context, builder, signature, args):
        return builder.add(args[0], args[1])
    return sig, codegen


@intrinsic
def _sub16(typingctx, a, b):
    """``a - b`` in int16, wrapping."""
    sig = types.int16(types.int16, types.int16)

    def codegen(context, builder, signature, args):
        return builder.sub(args[0], args[1])
    return sig, codegen


@njit(cache=True)
def adapted_p2(p1, p2, t_gl, g_a, g_b):
    """P2 across an intensity step ``|g_a - g_b|``: ``max(P1 + 1, P2 T / (T + step))``."""
    if t_gl <= 0:
        return p2
    grad = abs(np.int64(g_a) - np.int64(g_b))
    q = (p2 * t_gl) // (t_gl + grad)
    return max(p1 + 1, q)


@njit(cache=True, inline="always")
def _step(prev, pr, mprev, cost, cx, out, orow, p1, jump):
    """One path step: ``out[orow, 1:D+1] = C + min(...) - mprev`` from ``prev[pr]`` (both
    padded with a ``BIG`` sentinel at 0 and D + 1); returns the new minimum. int16 throughout."""
    nd = cost.shape[1]
    m = np.int16(BIG)
    for d in range(nd):
        v = min(min(prev[pr, d + 1], jump),
                min(_add16(prev[pr, d], p1), _add16(prev[pr, d + 2], p1)))
        val = _sub16(_add16(cost[cx, d], v), mprev)
        out[orow, d + 1] = val
        m = min(m, val)
    return m


@njit(cache=True)
def row_cost(code_l, code_r, y, d_min, bad, cost, x0, x1, xo):
    """Census Hamming cost of row ``y``, columns ``[x0, x1)``, into ``cost[x - xo]`` (int16);
    a partner outside the right image costs all bits (``bad``)."""
    w = code_l.shape[1]
    nd = cost.shape[1]
    for x in range(x0, x1):
        cl = code_l[y, x]
        xd = x - d_min
        lo = min(nd, max(0, xd - w + 1))          # d below lo: partner right of the image
        hi = max(lo, min(nd, xd + 1))             # d from hi: partner left of the image
        xc = x - xo
        for d in range(lo):
            cost[xc, d] = bad
        # unsigned indices: numba adds no negative-index wraparound, so the reversed read of
        # the right codes stays affine and vectorises
        base = np.uint64(xd - lo)
        c0 = np.uint64(lo)
        for t in range(np.uint64(hi - lo)):
            cost[xc, c0 + t] = np.int16(_popcount(cl ^ code_r[y, base - t]))
        for d in range(hi, nd):
            cost[xc, d] = bad


@njit(cache=True)
def path_state(w, nd):
    """Path costs of the previous and current row (3 paths x (W + 2) x (D + 2) int16, padded:
    a path entering from outside the image starts afresh, a disparity outside has ``BIG``)
    and their minima (int16)."""
    lp = np.zeros((3 * (w + 2), nd + 2), np.int16)
    lc = np.zeros((3 * (w + 2), nd + 2), np.int16)
    lp[:, 0] = BIG
    lp[:, nd + 1] = BIG
    lc[:, 0] = BIG
    lc[:, nd + 1] = BIG
    return lp, lc, np.zeros(3 * (w + 2), np.int16), np.zeros(3 * (w + 2), np.int16)


@njit(cache=True)
def p2_table(p1, p2, t_gl):
    """:func:`adapted_p2` for every intensity step 0..255 (int64), computed once."""
    out = np.empty(256, np.int64)
    for g in range(256):
        out[g] = adapted_p2(p1, p2, t_gl, g, 0)
    return out


@njit(cache=True)
def vertical_paths(cost, grey, y, dy, first, p1, p2, p2t, lp, lc, mp, mc, acc, arow, add_acc,
                   x0, x1, xo):
    """The vertical and two diagonal paths of row ``y`` from row ``y - dy`` (from x, x - 1,
    x + 1), columns ``[x0, x1)``: ``lp``/``mp`` hold that row's path costs and minima (path k
    of column x at row ``k (W + 2) + x + 1``), ``lc``/``mc`` get this row's. The three paths'
    sum goes to ``acc[arow + x]`` (plus what it held if ``add_acc``). ``p2t``: :func:`p2_table`.
    The arrays may hold a column window of the image: their column x is the image's
    ``x + xo``."""
    w = cost.shape[0]
    gw = grey.shape[1]
    nd = cost.shape[1]
    p1s = np.int16(p1)
    for x in range(x0, x1):
        xg = x + xo
        g = np.int64(grey[y, xg])
        ja = jb = jc = p2
        if not first:
            ja = p2t[abs(g - np.int64(grey[y - dy, xg]))]
            if xg > 0:
                jb = p2t[abs(g - np.int64(grey[y - dy, xg - 1]))]
            if xg + 1 < gw:
                jc = p2t[abs(g - np.int64(grey[y - dy, xg + 1]))]
        ra = x + 1                      # path k's row of column x; its source: x, x - 1, x + 1
        rb = (w + 2) + x + 1
        rc = 2 * (w + 2) + x + 1
        ma, mb, mcc = mp[ra], mp[rb - 1], mp[rc + 1]
        mc[ra] = _step(lp, ra, ma, cost, x, lc, ra, p1s, np.int16(ma + ja))
        mc[rb] = _step(lp, rb - 1, mb, cost, x, lc, rb, p1s, np.int16(mb + jb))
        mc[rc] = _step(lp, rc + 1, mcc, cost, x, lc, rc, p1s, np.int16(mcc + jc))
        ar = arow + x
        if add_acc:
            for d in range(nd):
                acc[ar, d] = _add16(acc[ar, d], _add16(lc[ra, d + 1],
                                                       _add16(lc[rb, d + 1], lc[rc, d + 1])))
        else:
            for d in range(nd):
                acc[ar, d] = _add16(lc[ra, d + 1], _add16(lc[rb, d + 1], lc[rc, d + 1]))


@njit(cache=True)
def horizontal_paths(cost, grey, y, p1, p2, p2t, acc, arow, hp, hc):
    """Add the left-to-right and right-to-left paths of row ``y`` to ``acc[arow + x]``;
    ``hp``/``hc`` are 2 x (D + 2) int16 scratch rows."""
    w = cost.shape[0]
    nd = cost.shape[1]
    p1s = np.int16(p1)
    for k in range(2):
        hp[:, :] = 0
        hp[:, 0] = BIG
        hp[:, nd + 1] = BIG
        hc[:, 0] = BIG
        hc[:, nd + 1] = BIG
        m = np.int16(0)
        for i in range(w):
            x = i if k == 0 else w - 1 - i
            px = x - 1 if k == 0 else x + 1
            p2e = p2
            if 0 <= px < w:
                p2e = p2t[abs(np.int64(grey[y, x]) - np.int64(grey[y, px]))]
            m = _step(hp, 0, m, cost, x, hc, 0, p1s, np.int16(m + p2e))
            ar = arow + x
            for d in range(nd):
                acc[ar, d] = _add16(acc[ar, d], hc[0, d + 1])
            hp, hc = hc, hp


@njit(cache=True)
def right_winner(s, d_min, best_r, idx_r, x0, x1):
    """Right view's winner: right pixel ``xr = x - d_min - d`` sees ``S(x, d)``; smallest d
    wins ties. Scans the left columns ``[x0, x1)`` in order; ``idx_r`` -1 = no candidate yet."""
    w = s.shape[0]
    nd = s.shape[1]
    for x in range(x0, x1):
        xd = x - d_min
        lo = min(nd, max(0, xd - w + 1))
        hi = max(lo, min(nd, xd + 1))
        base = np.uint64(xd - lo)
        c0 = np.uint64(lo)
        for t in range(np.uint64(hi - lo)):      # unsigned: see row_cost
            j = base - t
            val = s[x, c0 + t]
            b = best_r[j]
            i = idx_r[j]
            take = (val < b) | (i < 0)
            best_r[j] = val if take else b
            idx_r[j] = np.int16(c0 + t) if take else i


@njit(cache=True)
def _min16(row, a, b, m):
    """``min(m, row[a:b])`` of an int16 row (``m`` if empty)."""
    if b > a:
        c0 = np.uint64(a)
        for t in range(np.uint64(b - a)):
            m = min(m, row[c0 + t])
    return m


@njit(cache=True)
def _first_at(row, a, b, v):
    """The first index in ``[a, b)`` where the int16 ``row`` holds ``v`` (``b`` if none):
    a branch-free minimum over the whole range, which vectorises (16 lanes), where a loop that
    stops at the first hit stays scalar (six times slower on 256 disparities)."""
    first = np.int16(b)
    c0 = np.uint64(a)
    for t in range(np.uint64(b - a)):
        first = min(first, np.int16(c0 + t) if row[c0 + t] == v else np.int16(b))
    return np.int64(first)


@njit(cache=True)
def left_winner(s, y, d_min, idx_r, x0, x1, disp_int, disp_sub, peak, curv, lr_diff):
    """Left view's winner of row ``y``, columns ``[x0, x1)``: the winner, the best
    non-adjacent cost, sub-pixel parabola, curvature, left-right difference."""
    w = s.shape[0]
    nd = s.shape[1]
    for x in range(x0, x1):
        lo = max(0, x - d_min - w + 1)
        hi = min(nd - 1, x - d_min)
        if hi < lo:
            continue
        # unsigned indices (see row_cost): the min loops vectorise
        row = s[x]
        c16 = _min16(row, lo, hi + 1, np.int16(32767))
        bi = _first_at(row, lo, hi + 1, c16)
        # best non-adjacent cost: every d but bi - 1 .. bi + 1
        m16 = _min16(row, lo, bi - 1, np.int16(32767))
        m16 = _min16(row, bi + 2, hi + 1, m16)
        c1 = np.int64(c16)
        c2 = np.int64(m16) if (bi - 1 > lo or bi + 2 <= hi) else _NEVER
        disp_int[y, x] = bi
        sub = 0.0
        if lo < bi < hi:
            cm = np.float32(s[x, bi - 1])
            cp = np.float32(s[x, bi + 1])
            den = cm + cp - 2.0 * c1
            if den > 0:
                sub = min(max((cm - cp) / (2.0 * den), -0.5), 0.5)
                curv[y, x] = den / max(cm + cp, 1.0)
        disp_sub[y, x] = np.float32(d_min + bi + sub)
        if c2 < _NEVER:
            peak[y, x] = (c2 - c1) / max(np.float32(c2), 1.0)
        xr = x - d_min - bi
        if idx_r[xr] >= 0:
            lr_diff[y, x] = abs(np.int64(idx_r[xr]) - bi)


@njit(cache=True)
def sweep_band(code_l, code_r, grey, d_min, nd, n_bits, p1, p2, t_gl, y_start, y0, y1, y_end,
               disp_int, disp_sub, peak, curv, lr_diff, down):
    """Rows ``[y0, y1)`` of the output, single-threaded: a top-down sweep from ``y_start``
    keeps the three downward paths of the band's rows in ``down`` (at least ``(y1 - y0) W``
    rows x D int16; every row it reads is written first), then a bottom-up sweep from
    ``y_end - 1`` adds the three upward paths and the two horizontal ones (eight paths)."""
    w = code_l.shape[1]
    cost = np.empty((w, nd), np.int16)
    s = np.empty((w, nd), np.int16)
    hp = np.zeros((1, nd + 2), np.int16)
    hc = np.zeros((1, nd + 2), np.int16)
    best_r = np.empty(w, np.int16)
    idx_r = np.empty(w, np.int16)
    bad = np.int16(n_bits)
    p2t = p2_table(p1, p2, t_gl)
    lp, lc, mp, mc = path_state(w, nd)
    for y in range(y_start, y1):
        row_cost(code_l, code_r, y, d_min, bad, cost, 0, w, 0)
        # rows of the warm-up go to s, which is overwritten later
        if y >= y0:
            vertical_paths(cost, grey, y, 1, y == y_start, p1, p2, p2t, lp, lc, mp, mc,
                           down, (y - y0) * w, False, 0, w, 0)
        else:
            vertical_paths(cost, grey, y, 1, y == y_start, p1, p2, p2t, lp, lc, mp, mc,
                           s, 0, False, 0, w, 0)
        lp, lc = lc, lp
        mp, mc = mc, mp
    lp, lc, mp, mc = path_state(w, nd)
    for y in range(y_end - 1, y0 - 1, -1):
        row_cost(code_l, code_r, y, d_min, bad, cost, 0, w, 0)
        if y < y1:
            s[:, :] = down[(y - y0) * w:(y - y0 + 1) * w]
        vertical_paths(cost, grey, y, -1, y == y_end - 1, p1, p2, p2t, lp, lc, mp, mc,
                       s, 0, y < y1, 0, w, 0)
        lp, lc = lc, lp
        mp, mc = mc, mp
        if y >= y1:
            continue
        horizontal_paths(cost, grey, y, p1, p2, p2t, s, 0, hp, hc)
        best_r[:] = BIG
        idx_r[:] = -1
        right_winner(s, d_min, best_r, idx_r, 0, w)
        left_winner(s, y, d_min, idx_r, 0, w, disp_int, disp_sub, peak, curv, lr_diff)


@njit(cache=True, parallel=True)
def sweep_bands(code_l, code_r, grey, d_min, nd, n_bits, p1, p2, t_gl, edges, warmup,
                disp_int, disp_sub, peak, curv, lr_diff, downs):
    """Every band of ``edges`` (see :func:`sweep_band`), in ``len(downs)`` tasks: task ``k``
    runs the bands ``k, k + len(downs), ...`` one after the other, keeping their downward sums
    in its buffer ``downs[k]``. A fresh 200 MB buffer per band would cost its page faults (the
    kernel zeroes every page on first touch): about a third of a 6 MP band's time."""
    h = code_l.shape[0]
    lanes = downs.shape[0]
    n_bands = edges.shape[0] - 1
    for ku in prange(lanes):
        k = np.int64(ku)
        for b in range(k, n_bands, lanes):
            sweep_band(code_l, code_r, grey, d_min, nd, n_bits, p1, p2, t_gl,
                       max(0, edges[b] - warmup), edges[b], edges[b + 1],
                       min(h, edges[b + 1] + warmup), disp_int, disp_sub, peak, curv, lr_diff,
                       downs[k])


@njit(cache=True)
def _chunk_block(code_l, code_r, grey, d_min, bad, p1, p2, p2t, ys, n, dy, y_first, y0, y1,
                 x0, x1, ghost, glp, gmp, nlp, nmp, down, add):
    """``n`` rows ``ys, ys + dy, ...`` of a sweep's three paths for the columns ``[x0, x1)``
    alone, from the path state ``glp``/``gmp`` of the row before (image layout of
    :func:`path_state`; ignored at the sweep's first row ``y_first``); the state after the
    last row goes to ``nlp``/``nmp`` (these columns only). The sums of the band's rows
    ``[y0, y1)`` are stored in (``add``: added to) ``down``.

    The chunk computes ``ghost`` more columns either side itself (at most ``ghost`` rows):
    a diagonal path carries an error from the window's edge one column per row, so the
    window's own columns stay exact, and no chunk waits for another within the block."""
    w = code_l.shape[1]
    nd = down.shape[1]
    ea = max(0, x0 - ghost)
    eb = min(w, x1 + ghost)
    lw = eb - ea
    lp, lc, mp, mc = path_state(lw, nd)
    if ys != y_first:
        for k in range(3):
            for x in range(ea, eb):
                lp[k * (lw + 2) + x - ea + 1] = glp[k * (w + 2) + x + 1]
                mp[k * (lw + 2) + x - ea + 1] = gmp[k * (w + 2) + x + 1]
    cost = np.empty((lw, nd), np.int16)
    acc = np.empty((lw, nd), np.int16)
    for i in range(n):
        y = ys + i * dy
        row_cost(code_l, code_r, y, d_min, bad, cost, ea, eb, ea)
        vertical_paths(cost, grey, y, dy, y == y_first, p1, p2, p2t, lp, lc, mp, mc, acc, 0,
                       False, 0, lw, ea)
        lp, lc = lc, lp
        mp, mc = mc, mp
        if y0 <= y < y1:
            r = (y - y0) * w
            for x in range(x0, x1):
                if add:
                    for d in range(nd):
                        down[r + x, d] = _add16(down[r + x, d], acc[x - ea, d])
                else:
                    for d in range(nd):
                        down[r + x, d] = acc[x - ea, d]
    for k in range(3):
        for x in range(x0, x1):
            nlp[k * (w + 2) + x + 1] = lp[k * (lw + 2) + x - ea + 1]
            nmp[k * (w + 2) + x + 1] = mp[k * (lw + 2) + x - ea + 1]


@njit(cache=True, parallel=True)
def sweep_band_rows(code_l, code_r, grey, d_min, nd, n_bits, p1, p2, t_gl, y_start, y0, y1,
                    y_end, x_edges, ghost, disp_int, disp_sub, peak, curv, lr_diff, down):
    """:func:`sweep_band` with the band split among the threads: column chunks ``x_edges``
    for blocks of ``ghost`` rows of the vertical and diagonal paths (:func:`_chunk_block`),
    the horizontal paths and the winners row by row in parallel. ``down``: the band's buffer
    of downward sums (at least ``(y1 - y0) W`` rows; the caller's, reused for every band)."""
    w = code_l.shape[1]
    nc = x_edges.shape[0] - 1
    bad = np.int16(n_bits)
    p2t = p2_table(p1, p2, t_gl)
    glp, nlp, gmp, nmp = path_state(w, nd)
    for ys in range(y_start, y1, ghost):
        n = min(ghost, y1 - ys)
        for c in prange(nc):
            _chunk_block(code_l, code_r, grey, d_min, bad, p1, p2, p2t, ys, n, 1, y_start,
                         y0, y1, x_edges[c], x_edges[c + 1], ghost, glp, gmp, nlp, nmp, down,
                         False)
        glp, nlp = nlp, glp
        gmp, nmp = nmp, gmp
    for yi in prange(y1 - y0):
        row = np.empty((w, nd), np.int16)
        hp = np.zeros((1, nd + 2), np.int16)
        hc = np.zeros((1, nd + 2), np.int16)
        row_cost(code_l, code_r, y0 + yi, d_min, bad, row, 0, w, 0)
        horizontal_paths(row, grey, y0 + yi, p1, p2, p2t, down[yi * w:(yi + 1) * w], 0, hp, hc)
    glp, nlp, gmp, nmp = path_state(w, nd)
    # the winners of a block's band rows run alongside the next block (other rows of down)
    wa = wb = 0
    n_blocks = (y_end - y0 + ghost - 1) // ghost
    for i in range(n_blocks + 1):
        ye = y_end - 1 - i * ghost
        n = min(ghost, ye - y0 + 1) if i < n_blocks else 0
        nt = nc if n > 0 else 0
        for t in prange(nt + wb - wa):
            if t < nt:
                _chunk_block(code_l, code_r, grey, d_min, bad, p1, p2, p2t, ye, n, -1,
                             y_end - 1, y0, y1, x_edges[t], x_edges[t + 1], ghost, glp, gmp,
                             nlp, nmp, down, True)
            else:
                _winners(down, wa + t - nt, y0, d_min, disp_int, disp_sub, peak, curv,
                         lr_diff)
        glp, nlp = nlp, glp
        gmp, nmp = nmp, gmp
        if n > 0:
            wa = max(ye - n + 1, y0)            # this block's band rows
            wb = max(wa, min(ye + 1, y1))


@njit(cache=True)
def _winners(down, y, y0, d_min, disp_int, disp_sub, peak, curv, lr_diff):
    """Both views' winners of band row ``y`` from its eight-path sums in ``down``."""
    w = disp_int.shape[1]
    s = down[(y - y0) * w:(y - y0 + 1) * w]
    best_r = np.full(w, BIG, np.int16)
    idx_r = np.full(w, -1, np.int16)
    right_winner(s, d_min, best_r, idx_r, 0, w)
    left_winner(s, y, d_min, idx_r, 0, w, disp_int, disp_sub, peak, curv, lr_diff)


@njit(cache=True)
def _square_cost(code_l, code_r, lo, hi, x0, x1, d):
    """Census cost summed over the rows ``[lo, hi)`` and columns ``[x0, x1)`` at disparity
    ``d`` (every partner inside the right image)."""
    t = 0
    for yy in range(lo, hi):
        for xx in range(x0, x1):
            t += _popcount(code_l[yy, xx] ^ code_r[yy, xx - d])
    return t


@njit(cache=True, parallel=True)
def mean_cost_rows(code_l, code_r, disp_int, d_min, n_disp, half, need, blocks, stride):
    """:func:`workflow.core.sgm.mean_cost` in ``blocks`` row blocks (one parallel task each).

    The cost of a pixel's square summed over the sampled disparities ``d_min + si stride``
    is a box sum of each pixel's cost summed over them (a ring of ``2 half + 1`` rows), less
    the samples next to the winner, each summed over the square directly. Where some sample's
    partner square leaves the right image (pixels within the largest sample of the left border;
    for a negative ``d_min`` also of the right one) the samples inside are an interval, summed
    from per-column running sums over the samples. The sum is an exact integer, so
    ``sum / n / count`` is the mean of the samples' square means to float64 rounding; a float32
    rounding boundary lies further from such a fraction (denominator at most 225 x 32) than
    that, so the float32 result is that of averaging the samples' means one by one."""
    h, w = code_l.shape
    n_s = (n_disp + stride - 1) // stride           # sampled disparities: si * stride
    d_top = d_min + (n_s - 1) * stride              # the largest sampled disparity
    out = np.full((h, w), np.inf, np.float32)
    edges = np.linspace(0, h, blocks + 1).astype(np.int64)
    k = 2 * half + 1
    # whole: every sample's partner square inside; the columns [0, pl) and [pr, w) hold the
    # squares of the others
    whole = np.zeros(w, np.bool_)
    pl, pr = 0, w
    for x in range(w):
        x0, x1 = max(0, x - half), min(w, x + half + 1)
        whole[x] = x0 - d_top >= 0 and x1 - 1 - d_min < w
        if not whole[x]:
            if x0 < w // 2:
                pl = max(pl, x1)
            else:
                pr = min(pr, x0)
    for bu in prange(blocks):
        # row yy at slot yy % k: each pixel's cost summed over the samples (a partner outside
        # adds 0) and, in [0, pl) and [pr, w), its running sums (cum[.., si + 1, x]: samples
        # 0 .. si)
        ring = np.zeros((k, w), np.int32)
        cum = np.zeros((k, n_s + 1, w), np.int32)
        col = np.zeros(w + 1, np.int64)
        vs = np.zeros(w, np.int32)
        done = np.int64(-1)                     # last row whose sums are in the ring
        for yu in range(edges[bu], edges[bu + 1]):
            y = np.int64(yu)
            if not need[y].any():
                continue
            lo, hi = max(0, y - half), min(h, y + half + 1)
            for yy in range(max(lo, done + 1), hi):
                slot = yy % k
                acc = ring[slot]
                acc[:] = 0
                c = cum[slot]
                row_l, row_r = code_l[yy], code_r[yy]
                for si in range(n_s):
                    d = d_min + si * stride
                    a, b = max(0, d), min(w, w + d)     # partners inside: a <= x < b
                    ls, rs, acs = row_l[a:b], row_r[a - d:b - d], acc[a:b]
                    for i in range(b - a):
                        acs[i] += np.int32(_popcount(ls[i] ^ rs[i]))
                    for x in range(pl):
                        c[si + 1, x] = c[si, x] + (np.int32(_popcount(row_l[x] ^ row_r[x - d]))
                                                   if a <= x < b else 0)
                    for x in range(pr, w):
                        c[si + 1, x] = c[si, x] + (np.int32(_popcount(row_l[x] ^ row_r[x - d]))
                                                   if a <= x < b else 0)
            done = max(done, hi - 1)
            vs[:] = 0                           # the square's column sums, run along x
            for yy in range(lo, hi):
                r = ring[yy % k]
                for x in range(w):
                    vs[x] += r[x]
            for x in range(w):
                col[x + 1] = col[x] + vs[x]
            for x in range(w):
                kd = disp_int[y, x]
                if not need[y, x] or kd < 0:
                    continue
                x0, x1 = max(0, x - half), min(w, x + half + 1)
                n = (hi - lo) * (x1 - x0)
                if whole[x]:
                    s0, s1 = 0, n_s - 1
                    total = col[x1] - col[x0]
                else:
                    # the samples whose partner square is inside: x1 - w <= d <= x0
                    s0 = max(0, -((d_min - (x1 - w)) // stride))
                    s1 = min(n_s - 1, (x0 - d_min) // stride)
                    total = 0
                    if s1 >= s0:
                        for yy in range(lo, hi):
                            for xx in range(x0, x1):
                                total += cum[yy % k, s1 + 1, xx] - cum[yy % k, s0, xx]
                count = s1 - s0 + 1
                # less the samples next to the winner: |si stride - kd| < 2
                for si in range(max(s0, (kd + stride - 2) // stride),
                                min(s1, (kd + 1) // stride) + 1):
                    total -= _square_cost(code_l, code_r, lo, hi, x0, x1, d_min + si * stride)
                    count -= 1
                if count > 0:
                    out[y, x] = total / n / count
    return out


@njit(cache=True, inline="always")
def _census_row(grey, pad, y, half_w, half_h, row):
    """Row ``y``'s census codes into ``row`` (zeros): one bit per window neighbour, in order."""
    w = grey.shape[1]
    centre = grey[y]
    for dy in range(2 * half_h + 1):
        for dx in range(2 * half_w + 1):
            if dy == half_h and dx == half_w:
                continue
            src = pad[y + dy, dx:dx + w]
            for x in range(w):
                row[x] = (row[x] << np.uint64(1)) | np.uint64(src[x] < centre[x])


@njit(cache=True, parallel=True)
def _census(grey, pad, half_w, half_h):
    h, w = grey.shape
    out = np.zeros((h, w), np.uint64)
    for yu in prange(h):
        y = np.int64(yu)
        _census_row(grey, pad, y, half_w, half_h, out[y])
    return out


@njit(cache=True, nogil=True)
def census_serial(grey, pad, half_w, half_h):
    """:func:`_census` (which :func:`workflow.core.sgm.census_codes` runs) on the calling
    thread alone, without the GIL: for code that may run in a forked worker, where no
    ``parallel=True`` kernel may (core/fill_border.py)."""
    h, w = grey.shape
    out = np.zeros((h, w), np.uint64)
    for y in range(h):
        _census_row(grey, pad, y, half_w, half_h, out[y])
    return out
