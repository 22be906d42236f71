"""Per-pixel weights of a depth map's votes in the fused volume (:func:`view_weights`).

A stereo depth's error along the line of sight grows as ``Z^2 / (f B)`` times the disparity
error, and the disparity error of a window matcher grows with the slant of the surface in the
window (the window assumes a fronto-parallel surface; at grazing views it spans a large range of
depths). :func:`view_weights` gives each pixel the inverse of its expected squared error from
both: ``(f B / Z^2)^2 * cos(theta)^incidence_power``, ``theta`` the angle between the viewing
ray and the surface normal estimated from the depth map itself (docs/multiview.md, "Vote
weights"). Pure functions on arrays (numpy, OpenCV box filters).
"""

from __future__ import annotations

import numpy as np

#: the smallest cosine of the incidence angle a pixel keeps (84 deg): a weight floor, so a
#: surface seen only at grazing angles is still fused
MIN_COS = 0.1


def _smooth(values: np.ndarray, valid: np.ndarray, radius: int) -> np.ndarray:
    """Normalized box filter of ``values`` over ``valid`` pixels (side ``2 radius + 1``, float32);
    NaN where the window holds no valid pixel."""
    import cv2

    size = (2 * int(radius) + 1,) * 2
    v = np.where(valid, values, 0.0).astype(np.float32)
    n = cv2.boxFilter(valid.astype(np.float32), -1, size, borderType=cv2.BORDER_CONSTANT)
    s = cv2.boxFilter(v, -1, size, borderType=cv2.BORDER_CONSTANT)
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.where(n > 0.5 / size[0] ** 2, s / n, np.float32(np.nan))


def incidence_cosine(depth_mm: np.ndarray, f_px: float, cx_px: float, cy_px: float, *,
                     radius_px: int = 3) -> np.ndarray:
    """|cos| of the angle between each pixel's viewing ray and the surface normal of the depth
    map (float32, NaN where the depth is unknown).

    The depth is smoothed over a ``2 radius_px + 1`` window of its known pixels (a normalized
    box filter: single-pixel noise does not tilt the normal), then differentiated: the surface
    point is ``X = Z (u', v', 1)`` with ``u' = (c - cx) / f``, ``v' = (r - cy) / f``, its
    tangents ``dX/dc = Z_c (u', v', 1) + (a, 0, 0)`` and ``dX/dr = Z_r (u', v', 1) + (0, a, 0)``
    with ``a = Z / f``; their cross product is ``a (-Z_c, -Z_r, Z_c u' + Z_r v' + a)``, whose dot
    product with the ray ``(u', v', 1)`` is ``a^2``.
    """
    z = np.asarray(depth_mm, np.float32)
    valid = np.isfinite(z) & (z > 0)
    zs = _smooth(z, valid, radius_px)
    zr, zc = np.gradient(zs)
    h, w = z.shape
    u = ((np.arange(w) - cx_px) / f_px).astype(np.float32)[None, :]
    v = ((np.arange(h) - cy_px) / f_px).astype(np.float32)[:, None]
    a = zs / f_px
    with np.errstate(invalid="ignore", divide="ignore"):
        n = np.sqrt(zc * zc + zr * zr + (zc * u + zr * v + a) ** 2)
        cos = a / (n * np.sqrt(u * u + v * v + np.float32(1.0)))
    return np.where(valid, cos, np.nan).astype(np.float32)


def view_weights(depth_mm: np.ndarray, f_px: float, cx_px: float, cy_px: float,
                 baseline_mm: float, *, incidence_power: float = 1.0,
                 depth_error: bool = True, radius_px: int = 3) -> np.ndarray:
    """(H, W) float32 weight of each pixel's vote: ``(f B / Z^2)^2`` (``depth_error``; the
    inverse squared depth error per pixel of disparity error, 1/mm^2) times
    ``max(cos theta, MIN_COS) ^ incidence_power`` (:func:`incidence_cosine`); 0 where the
    depth is unknown. ``depth_error`` False and ``incidence_power`` 0: all ones."""
    z = np.asarray(depth_mm, np.float32)
    valid = np.isfinite(z) & (z > 0)
    w = np.ones(z.shape, np.float32)
    if depth_error:
        with np.errstate(invalid="ignore", divide="ignore"):
            w = np.where(valid, np.float32(f_px * baseline_mm) ** 2 / z ** 4, np.float32(0))
    if incidence_power:
        cos = incidence_cosine(z, f_px, cx_px, cy_px, radius_px=radius_px)
        cos = np.where(np.isfinite(cos), np.maximum(cos, np.float32(MIN_COS)),
                       np.float32(MIN_COS))
        w = w * (cos if incidence_power == 1 else cos ** np.float32(incidence_power))
    return np.where(valid, w, np.float32(0)).astype(np.float32)

