"""Census costs of a sparse window for the sub-pixel fit (:func:`workflow.core.sgm.subpixel`).

A square of side ``2 half + 1`` sampled every ``step`` px: the 9 x 9 square sampled every 2nd
pixel holds the 25 samples of a 5 x 5 one (the same work) spread over more of the surface,
and neighbouring census codes, whose windows overlap, agree more than codes 2 px apart do.
:func:`sparse_costs` takes the costs at fixed shifts of the SGM winner; :func:`centred_costs`
around the bottom of the cost basin that holds it (``subpixel_centre_px``);
:func:`sparse_offsets` is the default fit itself: the costs at shifts -1, 0, 1 and the offset
in one pass.
"""

from __future__ import annotations

import numpy as np

from .sgm_kernels import _popcount, njit, prange


@njit(cache=True, parallel=True)
def sparse_costs(code_l, code_r, disp_int, d_min, half, step, shifts):
    """Mean census Hamming cost (bits) of the sparse square around each pixel, every sample
    compared at the disparity index ``disp_int + shifts[j]`` of the centre: array (len(shifts),
    H, W), inf where ``disp_int`` is -1, the shifted index is below 0 or no sample has a
    partner inside the right image."""
    h, w = code_l.shape
    out = np.full((shifts.shape[0], h, w), np.inf, np.float32)
    for yu in prange(h):
        y = np.int64(yu)
        for x in range(w):
            if disp_int[y, x] < 0:
                continue
            for j in range(shifts.shape[0]):
                out[j, y, x] = _mean_cost(code_l, code_r, y, x, d_min, disp_int[y, x] + shifts[j],
                                          half, step)
    return out


@njit(cache=True, inline="always")
def _column_sum(code_l, code_r, y, xx, d, half, step):
    """Hamming sum and count of the samples ``(y + i step, xx)``, ``|i step| <= half``, inside
    the left image, for column ``xx`` at disparity ``d`` (0, 0 where ``xx`` or its partner is
    outside): one column of :func:`_sampled_sum`."""
    h, w = code_l.shape
    if xx < max(0, d) or xx >= min(w, w + d):
        return 0, 0
    total = 0
    n = 0
    for yy in range(y - half, y + half + 1, step):
        if 0 <= yy < h:
            total += _popcount(code_l[yy, xx] ^ code_r[yy, xx - d])
            n += 1
    return total, n


@njit(cache=True, inline="always")
def _sampled_sum(code_l, code_r, y, x, d, half, step):
    """Hamming sum and count of the samples ``(y + i step, x + k step)``, ``|i step|, |k step|
    <= half``, inside the left image whose partner ``x - d`` is inside the right one: the
    :func:`_column_sum` of each sampled column (integers, so their order does not matter)."""
    total = 0
    n = 0
    for xx in range(x - half, x + half + 1, step):
        t, c = _column_sum(code_l, code_r, y, xx, d, half, step)
        total += t
        n += c
    return total, n


@njit(cache=True, parallel=True)
def centred_costs(code_l, code_r, disp_int, d_min, n_disp, half, step, reach):
    """The sparse square's mean census costs (bits) at a centre index and its two neighbours,
    the centre found by walking down the square's cost from the SGM winner ``disp_int``: a step
    of 1 to the lower neighbour while it costs strictly less than the centre and the other
    neighbour (a tie stays), at most ``reach`` steps, the centre kept inside ``0 .. n_disp - 1``.
    Returns ``(costs, shift)``: costs (3, H, W) at centre - 1, centre, centre + 1 (inf where
    ``disp_int`` is -1, an index is below 0 or no sample has a partner) and shift (H, W) int8,
    the centre minus the winner."""
    h, w = code_l.shape
    out = np.full((3, h, w), np.inf, np.float32)
    shift = np.zeros((h, w), np.int8)
    for yu in prange(h):
        y = np.int64(yu)
        for x in range(w):
            d0 = disp_int[y, x]
            if d0 < 0:
                continue
            c = d0
            cm = _mean_cost(code_l, code_r, y, x, d_min, c - 1, half, step)
            c0 = _mean_cost(code_l, code_r, y, x, d_min, c, half, step)
            cp = _mean_cost(code_l, code_r, y, x, d_min, c + 1, half, step)
            for _ in range(reach):
                if cm < c0 and cm < cp:             # inf below index 0: never taken
                    c -= 1
                    cp, c0 = c0, cm
                    cm = _mean_cost(code_l, code_r, y, x, d_min, c - 1, half, step)
                elif cp < c0 and cp < cm and c + 1 < n_disp:
                    c += 1
                    cm, c0 = c0, cp
                    cp = _mean_cost(code_l, code_r, y, x, d_min, c + 1, half, step)
                else:
                    break
            out[0, y, x], out[1, y, x], out[2, y, x] = cm, c0, cp
            shift[y, x] = c - d0
    return out, shift


@njit(cache=True, inline="always")
def _mean_cost(code_l, code_r, y, x, d_min, dj, half, step):
    """Mean Hamming cost of the sparse square at disparity index ``dj``; inf below index 0 or
    where no sample has a partner."""
    if dj < 0:
        return np.inf
    total, n = _sampled_sum(code_l, code_r, y, x, d_min + dj, half, step)
    return total / n if n else np.inf


@njit(cache=True, parallel=True)
def sparse_offsets(code_l, code_r, disp_int, d_min, half, step, bits, equiangular):
    """:func:`workflow.core.sgm.subpixel` with a sparse square (``step`` > 1) in one pass:
    the winner (``d_min + disp_int``, inf where ``disp_int`` is -1) plus the offset of the
    parabola (``equiangular`` False) or equiangular fit through :func:`sparse_costs` at
    shifts -1, 0, 1, each a fraction of the float32 ``bits``, where the three are finite,
    bend upwards and ``disp_int`` > 0. The float32 operations of the numpy code
    (:mod:`workflow.core.subpix`) one by one, so the same bytes, without its (3, H, W)
    arrays or a serial pass over them (0.2 s of the calling thread at 6 MP).

    A pixel whose winner is that of the pixel ``step`` to its left reuses that pixel's sums:
    its square is the same columns but one dropped and one added (integer sums and counts, so
    the same means exactly); 10 Hamming distances per disparity instead of 25 on a surface
    with a constant winner."""
    h, w = code_l.shape
    out = np.full((h, w), np.inf, np.float32)
    two = np.float32(2)
    lo_clip, hi_clip = np.float32(-0.5), np.float32(0.5)
    for yu in prange(h):
        y = np.int64(yu)
        # per chain of columns x, x + step, ...: the winner, column and sums last computed
        last_di = np.full(step, -1, np.int64)
        last_x = np.full(step, -1, np.int64)
        sums = np.zeros((step, 3), np.int64)
        counts = np.zeros((step, 3), np.int64)
        for x in range(w):
            di = np.int64(disp_int[y, x])
            if di < 0:
                continue
            whole = np.float32(d_min) + np.float32(di)
            out[y, x] = whole
            if di == 0:
                continue
            p = x % step
            slide = last_di[p] == di and last_x[p] == x - step
            for j in range(3):
                d = d_min + di - 1 + j
                if slide:
                    t_out, n_out = _column_sum(code_l, code_r, y, x - step - half, d, half, step)
                    t_in, n_in = _column_sum(code_l, code_r, y, x + half, d, half, step)
                    sums[p, j] += t_in - t_out
                    counts[p, j] += n_in - n_out
                else:
                    sums[p, j], counts[p, j] = _sampled_sum(code_l, code_r, y, x, d, half, step)
            last_di[p], last_x[p] = di, x
            cm = np.float32(sums[p, 0] / counts[p, 0] if counts[p, 0] else np.inf) / bits
            c0 = np.float32(sums[p, 1] / counts[p, 1] if counts[p, 1] else np.inf) / bits
            cp = np.float32(sums[p, 2] / counts[p, 2] if counts[p, 2] else np.inf) / bits
            if not (np.isfinite(cm) and np.isfinite(cp) and np.isfinite(c0)
                    and cm + cp - two * c0 > 0):
                continue
            if equiangular:
                den = two * (max(cm, cp) - c0)
            else:
                den = two * (cm + cp - two * c0)
            off = (cm - cp) / den
            if off < lo_clip:        # np.clip's order: a NaN stays NaN
                off = lo_clip
            elif off > hi_clip:
                off = hi_clip
            out[y, x] = whole + off
    return out
