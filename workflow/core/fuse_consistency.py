"""Depth that the other captures see through: a free-space test between the captures' depth maps.

A TSDF volume averages the captures' signed distances, so one capture's wrong depth on a
surface that three others see right still pulls the surface by a third of its error (the
turntable's box sides: blobs of 1-3 mm in single captures, docs/multiview.md, "A free-space test
between the captures"). Each capture's depth pixel is a 3-D point; projected into another
capture's left rectified view it lands at a pixel of that view's depth map, and three cases
follow (``tol_mm`` the agreement band along the other view's line of sight):

* within ``tol_mm`` of that view's depth at one of the 3 x 3 pixels around: *supported*;
* nearer than every known depth of those 3 x 3 pixels by more than ``tol_mm``: *seen through*,
  the other view looked past that point onto a surface behind it (the point lies in its free
  space), so one of the two is wrong;
* farther than one of them: hidden from that view, which says nothing about it.

A pixel seen through by at least one other view and supported by none is left out of the
volume (it keeps its place in the capture's own files). A pixel only one capture sees, or that
some other capture confirms, stays: the test removes only what is contradicted and never
confirmed, so a surface seen by one capture alone is untouched. The test is the free-space
("visibility") consistency of multi-view depth-map fusion (e.g. Merrell et al. 2007, "Real-time
visibility-based fusion of depth maps", ICCV), applied before the volume instead of voxel by
voxel.
"""

from __future__ import annotations

from concurrent.futures import ThreadPoolExecutor

import numba
import numpy as np

_jit = numba.njit(cache=True, nogil=True)


@_jit
def _test_view(depth_k, f_k, cx_k, cy_k, R, t, depth_j, f_j, cx_j, cy_j, tol, support, through):
    """Count, per pixel of ``depth_k``, the other view's support and see-through (module doc);
    ``R, t`` map view k's rectified frame into view j's."""
    h, w = depth_k.shape
    hj, wj = depth_j.shape
    for r in range(h):
        for c in range(w):
            z = depth_k[r, c]
            if not (z > 0) or not np.isfinite(z):
                continue
            x = (c - cx_k) / f_k * z
            y = (r - cy_k) / f_k * z
            xj = R[0, 0] * x + R[0, 1] * y + R[0, 2] * z + t[0]
            yj = R[1, 0] * x + R[1, 1] * y + R[1, 2] * z + t[1]
            zj = R[2, 0] * x + R[2, 1] * y + R[2, 2] * z + t[2]
            if zj <= 0:
                continue
            u = int(np.rint(f_j * xj / zj + cx_j))
            v = int(np.rint(f_j * yj / zj + cy_j))
            if u < 1 or v < 1 or u >= wj - 1 or v >= hj - 1:
                continue
            known = 0
            nearer = 0
            near = False
            for dv in range(-1, 2):
                for du in range(-1, 2):
                    d = depth_j[v + dv, u + du]
                    if not (d > 0) or not np.isfinite(d):
                        continue
                    known += 1
                    if abs(zj - d) <= tol:
                        near = True
                    elif zj < d - tol:
                        nearer += 1
            if near:
                support[r, c] += 1
            elif known > 0 and nearer == known:
                through[r, c] += 1


def seen_through(depths, intrinsics, poses, tol_mm: float, threads: int = 2):
    """Per capture, the pixels of its depth map that another capture sees through and none
    supports (module doc).

    Parameters
    ----------
    depths : list of (H, W) float32 Z maps (mm; non-finite or 0 = unknown), one per capture.
    intrinsics : list of ``(f_px, cx_px, cy_px)`` of each capture's left rectified camera.
    poses : list of (4, 4) ``common_from_rect`` of each capture.
    tol_mm : agreement band along the other view's line of sight, mm.
    threads : captures tested at a time (each capture's result is its own: the same bytes for
        any number).

    Returns
    -------
    list of (H, W) bool masks, True where the pixel is left out.
    """
    rect_from_common = [np.linalg.inv(np.asarray(T, np.float64)) for T in poses]
    ds = [np.ascontiguousarray(d, np.float32) for d in depths]

    def one(k):
        support = np.zeros(ds[k].shape, np.int32)
        through = np.zeros(ds[k].shape, np.int32)
        f_k, cx_k, cy_k = (float(v) for v in intrinsics[k])
        for j in range(len(ds)):
            if j == k:
                continue
            M = rect_from_common[j] @ np.asarray(poses[k], np.float64)
            f_j, cx_j, cy_j = (float(v) for v in intrinsics[j])
            _test_view(ds[k], f_k, cx_k, cy_k, np.ascontiguousarray(M[:3, :3]),
                       np.ascontiguousarray(M[:3, 3]), ds[j], f_j, cx_j, cy_j, float(tol_mm),
                       support, through)
        return (through > 0) & (support == 0)

    with ThreadPoolExecutor(max(1, threads)) as pool:
        return list(pool.map(one, range(len(ds))))
