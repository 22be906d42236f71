"""Per-pixel disparity uncertainty of the plane fill (docs/triangulation.md, "Plane-filled pixels").

A plane-filled pixel (source 2) is as good as the support of its plane *near it*. The trusted
fill (:func:`workflow.core.mondrian.fill`, ``info=``) says which plane each pixel got and over
which disparity span that plane is supported; from that and the kept matches this module reads,
per pixel:

* ``dist_px``: the distance to the nearest kept match of the same segment that lies on the
  segment's plane (within ``tol_px``): how far the plane is carried from a measurement;
* ``excess_px``: how far the unbounded plane runs beyond the disparity span of its support
  (then the fill clamps it: an extrapolation);
* ``resid_px``: the RMS residual of the segment's on-plane matches (how well they fit);
* ``n_on``: their number;
* ``moved``: the fill's value is not the plane's (a later step of the fill replaced it).

:func:`plane_sigma_map` turns them into a 1-sigma disparity uncertainty (px, the 95 % / 1.96
convention of :mod:`workflow.core.depth_trust`). Pure numpy/scipy, no files.
"""

from __future__ import annotations

import numba
import numpy as np

PLANE = 2   # source code of plane-filled pixels (core.mondrian.PLANE)
MATCHED = 1
_DIAG = float(np.sqrt(2.0))


@numba.njit(cache=True, nogil=True)
def _chamfer(dist, labels, diag):
    h, w = dist.shape
    for _ in range(2):            # forward and backward sweeps, twice (non-convex segments)
        for y in range(h):
            for x in range(w):
                lab, d = labels[y, x], dist[y, x]
                for dy, dx, c in ((-1, -1, diag), (-1, 0, 1.0), (-1, 1, diag), (0, -1, 1.0)):
                    yy, xx = y + dy, x + dx
                    if 0 <= yy and 0 <= xx < w and labels[yy, xx] == lab and \
                            dist[yy, xx] + c < d:
                        d = dist[yy, xx] + c
                dist[y, x] = d
        for y in range(h - 1, -1, -1):
            for x in range(w - 1, -1, -1):
                lab, d = labels[y, x], dist[y, x]
                for dy, dx, c in ((1, 1, diag), (1, 0, 1.0), (1, -1, diag), (0, 1, 1.0)):
                    yy, xx = y + dy, x + dx
                    if yy < h and 0 <= xx < w and labels[yy, xx] == lab and \
                            dist[yy, xx] + c < d:
                        d = dist[yy, xx] + c
                dist[y, x] = d
    return dist


def segment_distance(mask: np.ndarray, labels: np.ndarray) -> np.ndarray:
    """(H, W) float32 distance (px, chamfer 1 / sqrt 2) from each pixel to the nearest pixel of
    ``mask`` reached without leaving the pixel's segment (``labels``); inf where its segment has
    none. At least the Euclidean distance; paths that wind through a segment more than twice
    are overestimated (a cautious error for an uncertainty)."""
    dist = np.where(mask, 0.0, np.inf).astype(np.float64)
    return _chamfer(dist, np.ascontiguousarray(labels), _DIAG).astype(np.float32)


def support_features(dense: np.ndarray, source: np.ndarray, info: dict,
                     tol_px: float = 1.0) -> dict:
    """The per-pixel support of the fill's planes (module notes); arrays of the image's shape.

    ``info``: the dict :func:`workflow.core.mondrian.fill` filled (``labels``, ``planes``,
    ``lo``, ``hi``). Pixels without a plane get ``dist_px = inf``, ``excess_px = inf``.
    """
    labels = np.asarray(info["labels"])
    planes = np.asarray(info["planes"], np.float64)
    lo, hi = np.asarray(info["lo"], np.float64), np.asarray(info["hi"], np.float64)
    h, w = labels.shape
    n = len(planes)
    yy, xx = np.mgrid[0:h, 0:w].astype(np.float64)
    pl = planes[labels]
    with np.errstate(invalid="ignore"):
        u = pl[..., 0] * xx + pl[..., 1] * yy + pl[..., 2]          # the unbounded plane
        has = np.isfinite(u) & np.isfinite(lo[labels]) & np.isfinite(hi[labels])
        excess = np.where(has, np.maximum(np.maximum(lo[labels] - u, u - hi[labels]), 0.0),
                          np.inf)
        resid = np.where(source == MATCHED, dense - u, np.nan)
        on = has & (source == MATCHED) & (np.abs(resid) <= tol_px)
    lab_on = labels[on]
    n_on = np.bincount(lab_on, minlength=n)
    ss = np.bincount(lab_on, resid[on] ** 2, minlength=n)
    rms = np.sqrt(ss / np.maximum(n_on, 1))
    dist = segment_distance(on, labels)
    with np.errstate(invalid="ignore"):
        moved = has & (np.abs(dense - np.clip(u, lo[labels], hi[labels])) > tol_px + 1e-3) & \
            (excess <= 0)
    return {"dist_px": dist.astype(np.float32), "excess_px": excess.astype(np.float32),
            "resid_px": np.where(has, rms[labels], np.nan).astype(np.float32),
            "n_on": np.where(has, n_on[labels], 0).astype(np.int32), "moved": moved,
            "window": np.all(planes == np.asarray(info["window_planes"]), axis=1)[labels]}


def plane_support(dense: np.ndarray, source: np.ndarray, info: dict,
                  tol_px: float = 1.0) -> np.ndarray:
    """(H, W, 3) float32 per pixel: distance (px) to the nearest on-plane match of its segment,
    the RMS residual (px) of those matches, and their number; the distance is inf unless the
    pixel is plane-filled (source 2) inside its plane's support span with the plane's own value
    (``info`` empty, e.g. the ``seed004`` variant: inf everywhere)."""
    h, w = source.shape
    out = np.zeros((h, w, 3), np.float32)
    out[..., 0] = np.inf
    if not info:
        return out
    f = support_features(dense, source, info, tol_px)
    ok = (source == PLANE) & (f["excess_px"] <= 0) & ~f["moved"] & np.isfinite(f["dist_px"])
    out[..., 0] = np.where(ok, f["dist_px"], np.inf)
    out[..., 1] = np.nan_to_num(f["resid_px"], nan=0.0)
    out[..., 2] = f["n_on"]
    return out
