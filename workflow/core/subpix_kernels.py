"""Census costs of a sparse window for the sub-pixel fit (:func:`workflow.core.sgm.subpixel`).

A square of side ``2 half + 1`` sampled every ``step`` px: the 9 x 9 square sampled every 2nd
pixel holds the 25 samples of a 5 x 5 one (the same work) spread over more of the surface,
and neighbouring census codes, whose windows overlap, agree more than codes 2 px apart do.
"""

from __future__ import annotations

import numpy as np

from .sgm_kernels import _popcount, njit, prange


def sparse_costs(code_l, code_r, disp_int, d_min, half, step, shifts):
    """Mean census Hamming cost (bits) of the sparse square around each pixel, every sample
    compared at the disparity index ``disp_int + shifts[j]`` of the centre: array (len(shifts),
    H, W), inf where ``disp_int`` is -1, the shifted index is below 0 or no sample has a
    partner inside the right image."""
    side = np.arange(-half, half + 1, step, dtype=np.int64)
    offsets = np.stack(np.meshgrid(side, side, indexing="ij"), axis=-1).reshape(-1, 2)
    return _sampled_costs(code_l, code_r, disp_int, np.int64(d_min), offsets,
                          np.asarray(shifts, np.int64))


@njit(cache=True, parallel=True)
def _sampled_costs(code_l, code_r, disp_int, d_min, offsets, shifts):
    h, w = code_l.shape
    out = np.full((shifts.shape[0], h, w), np.inf, np.float32)
    for yu in prange(h):
        y = np.int64(yu)
        for x in range(w):
            if disp_int[y, x] < 0:
                continue
            for j in range(shifts.shape[0]):
                dj = disp_int[y, x] + shifts[j]
                if dj < 0:
                    continue
                total = 0
                n = 0
                for k in range(offsets.shape[0]):
                    yy, xx = y + offsets[k, 0], x + offsets[k, 1]
                    xr = xx - d_min - dj
                    if 0 <= yy < h and 0 <= xx < w and 0 <= xr < w:
                        total += _popcount(code_l[yy, xx] ^ code_r[yy, xr])
                        n += 1
                if n:
                    out[j, y, x] = total / n
    return out
