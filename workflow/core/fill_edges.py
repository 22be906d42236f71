"""Depth edges moved to the colour edges: the matches a window carried across a depth step.

A matching window that straddles a depth step sees mostly the textured, nearer surface, so the
pixels of the farther surface within about half a window of the step (and the occluded band beside
it) take the nearer disparity: the foreground is fattened, and the left-right check passes there
(both views fatten alike). Those pixels keep the colour of the surface they belong to. Along each
row, :func:`unfatten` finds the steps of the kept matches (neighbouring kept values, at most
``gap`` pixels apart, that differ by more than ``jump_px``) and walks from the step into the nearer
side while the pixels carry the nearer disparity: each pixel whose colour is ``ratio`` times closer to the
farther side's (the nearest in colour of the kept pixels just beyond the step) than to the nearer
side's (the nearest of the kept pixels of the nearer disparity just beyond the ``reach_px``
walk) is dropped from the kept matches; the walk stops at the first pixel of the nearer side's colour (the colour edge) and
after ``reach_px`` pixels. The fill then gives the dropped pixels their segment's plane or the
background along the row (docs/planefill.md, "Fattened edges").

All functions are pure (numpy, numba; no files).
"""

from __future__ import annotations

import numba
import numpy as np

_jit = numba.njit(cache=True, nogil=True)


@_jit
def _nearest_colour(img, kept, disp, y, x0, step, n, d_ref, tol, xk):
    """The smallest colour distance (L1 over the channels) from pixel ``(y, xk)`` to the kept
    pixels of row ``y`` among ``n`` from ``x0`` in direction ``step`` whose disparity is within
    ``tol`` of ``d_ref``; inf where none (the smallest, not the mean: on a textured surface
    some of them share a pixel's colour)."""
    w = img.shape[1]
    best = np.inf
    x = x0
    for _ in range(n):
        if x < 0 or x >= w:
            break
        if kept[y, x] and abs(disp[y, x] - d_ref) <= tol:
            s = 0.0
            for c in range(img.shape[2]):
                s += abs(img[y, xk, c] - img[y, x, c])
            best = min(best, s)
        x += step
    return best


@_jit
def _unfatten(img, kept, disp, jump_px, reach_px, gap, ratio, n_ref):
    h, w = kept.shape
    drop = np.zeros((h, w), np.bool_)
    for y in range(h):
        prev = -1
        for x in range(w):
            if not kept[y, x]:
                continue
            if prev >= 0 and x - prev - 1 <= gap and abs(disp[y, x] - disp[y, prev]) > jump_px:
                if disp[y, x] > disp[y, prev]:     # nearer side to the right of the step
                    near, far, step = x, prev, 1
                else:
                    near, far, step = prev, x, -1
                d_near, d_far = disp[y, near], disp[y, far]
                k = near
                for _ in range(reach_px):
                    if k < 0 or k >= w or not kept[y, k] or abs(disp[y, k] - d_near) > 1.0:
                        break
                    db = _nearest_colour(img, kept, disp, y, far, -step, n_ref, d_far, 1.0, k)
                    dfg = _nearest_colour(img, kept, disp, y, near + step * reach_px, step,
                                          n_ref, d_near, 1.0, k)
                    if not (np.isfinite(dfg) and ratio * db < dfg):
                        break
                    drop[y, k] = True
                    k += step
            prev = x
    return drop


def unfatten(img: np.ndarray, kept: np.ndarray, disparity: np.ndarray, *, reach_px: int,
             jump_px: float = 2.0, gap: int = 2, ratio: float = 1.5,
             n_ref: int = 4) -> np.ndarray:
    """Mask of the kept matches of the farther surface's colour that carry the nearer
    disparity beside a depth step (module doc). ``img``: the left view (BGR or grey);
    ``kept``: the kept matches; ``ratio``: how much closer to the farther side's colour than to
    the nearer side's a pixel must be (1.5: clearly the farther side's)."""
    im = np.ascontiguousarray(img if img.ndim == 3 else img[..., None], np.float32)
    d = np.ascontiguousarray(np.where(kept, disparity, 0), np.float32)
    return _unfatten(im, np.ascontiguousarray(kept), d, float(jump_px), int(reach_px),
                     int(gap), float(ratio), int(n_ref))
