"""Texture coordinates: where each mesh vertex appears in the rectified left image.

A mesh vertex is a point seen by the left camera, so its texture coordinate is its projection
into the rectified left image. For the grid mesh the vertices are the triangulated points, which
were back-projected from pixel centres (:meth:`workflow.core.camera.RectifiedGeometry.backproject`),
so the projection gives back their ``row``/``col`` exactly (to the float32 rounding of
points.ply, about 1e-4 px); for Poisson, ball-pivoting and decimated meshes it is where the
surface point is seen.

Conventions
-----------
Pixel positions ``(x, y)`` = (column, row) with pixel centres at integers (OpenCV), so pixel
``(c, r)`` covers ``[c - 0.5, c + 0.5] x [r - 0.5, r + 0.5]``. A texture coordinate covers the
image edge to edge, ``u`` = 0 at the left edge of column 0 and 1 at the right edge of column
W - 1::

    u = (x + 0.5) / W,    v = 1 - (y + 0.5) / H        (OBJ / OpenGL: v = 0 at the bottom row)

glTF puts ``v`` = 0 at the top row (``(y + 0.5) / H``); :func:`workflow.io.mesh_io.write_glb`
flips it.
"""

from __future__ import annotations

import numpy as np

from .triangulate import to_rectified


def vertex_pixels(vertices_mm: np.ndarray, geometry, frame: str) -> np.ndarray:
    """(N, 2) float64 pixel position ``(x, y)`` of each vertex in the rectified left image.

    Parameters
    ----------
    vertices_mm : (N, 3) float
        Vertices in ``frame`` (mm).
    geometry : RectifiedGeometry
    frame : str
        ``"rectified"`` or ``"original"`` (the points.ply ``frame`` comment).

    Returns
    -------
    (N, 2) float64
        ``x = f X / Z + cx``, ``y = f Y / Z + cy`` in the rectified frame (the inverse of the
        back-projection); NaN for vertices at or behind the camera (Z <= 0).
    """
    p = to_rectified(np.asarray(vertices_mm, np.float64).reshape(-1, 3), geometry, frame)
    z = p[:, 2]
    with np.errstate(divide="ignore", invalid="ignore"):
        x = geometry.f_px * p[:, 0] / z + geometry.cx_px
        y = geometry.f_px * p[:, 1] / z + geometry.cy_px
    xy = np.stack([x, y], axis=1)
    xy[~(z > 0)] = np.nan
    return xy


def pixel_uv(pixels_xy: np.ndarray, image_size: tuple[int, int]) -> np.ndarray:
    """(N, 2) float64 texture coordinates (OBJ convention) of pixel positions.

    Parameters
    ----------
    pixels_xy : (N, 2) float
        ``(x, y)`` with pixel centres at integers (:func:`vertex_pixels`).
    image_size : (W, H)

    Returns
    -------
    (N, 2) float64
        ``u = (x + 0.5) / W``, ``v = 1 - (y + 0.5) / H``, clipped to [0, 1] (a vertex seen
        outside the image, possible for Poisson's extrapolated surface, takes the edge texel);
        NaN positions become (0, 0).
    """
    w, h = image_size
    xy = np.asarray(pixels_xy, np.float64).reshape(-1, 2)
    uv = np.stack([(xy[:, 0] + 0.5) / w, 1.0 - (xy[:, 1] + 0.5) / h], axis=1)
    return np.clip(np.nan_to_num(uv, nan=0.0), 0.0, 1.0)
