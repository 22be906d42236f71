"""Disparity to metric 3-D points: back-projection, depth-range cut and outlier removal.

Pure functions over arrays; no paths. The geometry is a
:class:`workflow.core.camera.RectifiedGeometry` (``stereo.yaml``). For a left-view disparity
``d`` at pixel (x = column, y = row) of the rectified left image::

    Z = f B / (d + doffs),   X = (x - cx) Z / f,   Y = (y - cy) Z / f        [mm]

in the *left rectified camera frame* (x right, y down, z forward, origin at the left rectified
optical centre). ``frame="original"`` expresses the points in the original (unrectified) left
camera frame, ``X_orig = R1.T @ X_rect``; both frames share the origin.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

from .depth_trust import TrustOptions
from .options import param

FRAMES = ("rectified", "original")

#: Human-readable frame descriptions, written into file headers and the manifest.
FRAME_TEXT = {
    "rectified": "left rectified camera (x right, y down, z forward; origin left optical centre)",
    "original": "original left camera (x right, y down, z forward; origin left optical centre)",
}

#: Values of the per-point ``source`` attribute (``planefill``'s source.png).
SOURCE_NONE, SOURCE_MATCHED, SOURCE_PLANE, SOURCE_INTERPOLATED = 0, 1, 2, 3


@dataclass(frozen=True)
class TriangulateOptions(TrustOptions):
    """Frame, depth cut and outlier filters of :func:`points_from_disparity` and
    :func:`remove_outliers`, and the depth-uncertainty model and trust bound
    (:class:`workflow.core.depth_trust.TrustOptions`) (YAML ``stages.triangulate``;
    docs/triangulation.md).

    ``statistical_std_ratio`` 3.0 is what the triangulate stage used; the 2.0 that
    :func:`remove_outliers` had as its own default was dead in the pipeline (the benchmark
    tables of docs/triangulation.md were measured with it and pass it explicitly).
    """

    frame: str = param("rectified", "frame of the output points: the left rectified camera, or "
                       "the original left camera (rotated by R1.T; same origin)", choices=FRAMES)
    min_depth_mm: float = param(0.0, "drop points nearer than this depth Z, in mm", min=0.0)
    max_depth_mm: float | None = param(None, "drop points farther than this depth Z, in mm "
                                       "(null: no limit)", min=0.0, nullable=True)
    statistical_neighbors: int = param(20, "neighbours of the statistical outlier filter "
                                       "(0 turns it off)", min=0, max=200)
    statistical_std_ratio: float = param(3.0, "statistical filter: drop points whose mean "
                                         "neighbour distance exceeds the cloud mean by this many "
                                         "standard deviations", min=0.1)
    radius_mm: float = param(0.0, "radius filter sphere radius in mm (0 turns it off)", min=0.0)
    radius_min_points: int = param(4, "radius filter: fewest neighbours within radius_mm",
                                   min=1)

    def check(self):
        if self.max_depth_mm is not None and self.max_depth_mm <= self.min_depth_mm:
            return ("max_depth_mm", f"must be larger than min_depth_mm ({self.min_depth_mm})",
                    "raise max_depth_mm or lower min_depth_mm")
        return None


@dataclass(frozen=True)
class PointCloud:
    """Coloured metric points with per-point provenance.

    Attributes
    ----------
    points_mm : (N, 3) float64
        Coordinates in mm, in ``frame``.
    colors : (N, 3) uint8
        RGB colour from the rectified left image.
    source : (N,) uint8
        1 matched, 2 plane-filled, 3 interpolated (see ``SOURCE_*``).
    confidence : (N,) float32
        Matching confidence in [0, 1] (0 where the disparity was filled, 1 when unknown).
    pixel_rc : (N, 2) int32
        (row, column) of the rectified left pixel each point came from.
    frame : str
        ``"rectified"`` or ``"original"`` (see :data:`FRAME_TEXT`).
    sigma_z_mm, sigma_noise_z_mm : (N,) float32 or None
        Depth uncertainty (1 sigma, mm) and its matching-noise part
        (:mod:`workflow.core.depth_trust`); None where not computed.
    trusted : (N,) uint8 or None
        1 where ``sigma_z_mm`` is within the trust bound (the mesh uses only these).
    trust_cause : (N,) uint8 or None
        Why: an index into :data:`workflow.core.depth_trust.TRUST_CAUSES` (not written to PLY).
    """

    points_mm: np.ndarray
    colors: np.ndarray
    source: np.ndarray
    confidence: np.ndarray
    pixel_rc: np.ndarray
    frame: str = "rectified"
    sigma_z_mm: np.ndarray | None = None
    sigma_noise_z_mm: np.ndarray | None = None
    trusted: np.ndarray | None = None
    trust_cause: np.ndarray | None = None

    def __len__(self) -> int:
        return len(self.points_mm)

    def subset(self, keep: np.ndarray) -> "PointCloud":
        """The points selected by a boolean mask or an index array (all attributes follow)."""
        opt = {k: None if getattr(self, k) is None else getattr(self, k)[keep]
               for k in ("sigma_z_mm", "sigma_noise_z_mm", "trusted", "trust_cause")}
        return replace(self, points_mm=self.points_mm[keep], colors=self.colors[keep],
                       source=self.source[keep], confidence=self.confidence[keep],
                       pixel_rc=self.pixel_rc[keep], **opt)

    def with_depth_sigma(self, disparities, geometry,
                         opts: TrustOptions = TrustOptions(), plane_support=None) -> "PointCloud":
        """The cloud with ``sigma_z_mm``, ``sigma_noise_z_mm`` and ``trusted`` computed from its
        source, confidence and pixel (:func:`workflow.core.depth_trust.depth_sigma`;
        ``plane_support``: planefill's per-pixel support of its planes, or None)."""
        from .depth_trust import depth_sigma

        z = to_rectified(self.points_mm, geometry, self.frame)[:, 2]
        s = depth_sigma(z, self.pixel_rc, self.source, self.confidence, disparities, geometry,
                        opts, plane_support)
        return replace(self, sigma_z_mm=s.sigma_z_mm, sigma_noise_z_mm=s.sigma_noise_z_mm,
                       trusted=s.trusted, trust_cause=s.cause)


def check_disparity(disparity: np.ndarray, geometry) -> None:
    """Raise ValueError unless ``disparity`` is a 2-D map of the rectified image size.

    Parameters
    ----------
    disparity : (H, W) array
    geometry : RectifiedGeometry
    """
    w, h = geometry.image_size
    if disparity.ndim != 2 or disparity.shape != (h, w):
        shape = "x".join(map(str, disparity.shape[::-1]))
        raise ValueError(f"disparity is {shape} (WxH) but the rectification is {w}x{h}")


def organised_points(disparity: np.ndarray, geometry) -> np.ndarray:
    """Back-project every pixel of a disparity map into the left rectified frame.

    Parameters
    ----------
    disparity : (H, W) float array
        Left-view disparity in px; non-finite where unknown.
    geometry : RectifiedGeometry
        ``f_px``, ``cx_px``, ``cy_px``, ``doffs_px``, ``baseline_mm``.

    Returns
    -------
    (H, W, 3) float64
        X, Y, Z in mm; NaN where the disparity is unknown or ``d + doffs <= 0``.

    Examples
    --------
    >>> from workflow.io.rectified import RectifiedGeometry
    >>> g = RectifiedGeometry(1000.0, 1.0, 0.0, 1.0, 100.0, (2, 1))
    >>> organised_points(np.array([[100.0, 50.0]]), g)[0, 1].tolist()
    [0.0, 0.0, 2000.0]
    """
    check_disparity(disparity, geometry)
    h, w = disparity.shape
    rows, cols = np.mgrid[0:h, 0:w]
    return triangulate_rectified(cols, rows, disparity, geometry)


def triangulate_rectified(u, v, disparity, geometry) -> np.ndarray:
    """3D points (mm, left rectified frame) of left pixels ``(u, v)`` with disparities.

    The one back-projection of the package (the formula of the module docstring; depth from
    :meth:`~workflow.core.camera.RectifiedGeometry.depth_mm`). ``u``, ``v`` and ``disparity``
    are arrays of one shape; returns that shape + ``(3,)``, NaN where the disparity is unknown
    or ``d + doffs <= 0``.
    """
    return geometry.backproject(np.asarray(u), np.asarray(v), geometry.depth_mm(disparity))


def point_at_pixel(disparity: np.ndarray, geometry, u: float, v: float, window_px: int
                   ) -> tuple[np.ndarray, int]:
    """Median 3D point (left rectified frame) of the valid disparities in a ``window_px``
    window around left pixel (u, v), and how many there were (NaN point for none)."""
    h, w = disparity.shape
    r = window_px // 2
    x0, x1 = int(round(u)) - r, int(round(u)) + r + 1
    y0, y1 = int(round(v)) - r, int(round(v)) + r + 1
    x0, y0, x1, y1 = max(x0, 0), max(y0, 0), min(x1, w), min(y1, h)
    if x0 >= x1 or y0 >= y1:
        return np.full(3, np.nan), 0
    ys, xs = np.mgrid[y0:y1, x0:x1]
    d = disparity[y0:y1, x0:x1]
    ok = np.isfinite(d)
    if not ok.any():
        return np.full(3, np.nan), 0
    pts = triangulate_rectified(xs[ok], ys[ok], d[ok], geometry)
    return np.median(pts, axis=0), int(ok.sum())


def to_frame(points_rect_mm: np.ndarray, geometry, frame: str) -> np.ndarray:
    """Express (N, 3) left-rectified points in ``frame`` ("rectified" or "original")."""
    if frame not in FRAMES:
        raise ValueError(f"frame must be one of {FRAMES} (got {frame!r})")
    if frame == "rectified":
        return points_rect_mm
    # X_orig = R1.T @ X_rect for column vectors, i.e. rows @ R1.
    return points_rect_mm @ np.asarray(geometry.R1, dtype=np.float64)


def to_rectified(points_mm: np.ndarray, geometry, frame: str) -> np.ndarray:
    """Inverse of :func:`to_frame`: (N, 3) points in ``frame`` -> left rectified frame."""
    if frame == "rectified":
        return points_mm
    return points_mm @ np.asarray(geometry.R1, dtype=np.float64).T


def points_from_disparity(disparity: np.ndarray, geometry, *, left_bgr: np.ndarray | None = None,
                          source: np.ndarray | None = None,
                          confidence: np.ndarray | None = None,
                          min_depth_mm: float | None = TriangulateOptions.min_depth_mm,
                          max_depth_mm: float | None = TriangulateOptions.max_depth_mm,
                          frame: str = TriangulateOptions.frame) -> PointCloud:
    """Triangulate a disparity map into a coloured point cloud.

    Parameters
    ----------
    disparity : (H, W) float array
        Left-view disparity in px (Middlebury convention: left x matches right x - d);
        non-finite where unknown.
    geometry : RectifiedGeometry
        The rectified pair's geometry (``stereo.yaml``); its ``image_size`` must be (W, H).
    left_bgr : (H, W, 3) or (H, W) uint8, optional
        Rectified left image (OpenCV BGR order, as ``read_image`` returns); grey if omitted.
    source : (H, W) uint8, optional
        Per-pixel provenance (``planefill``'s source.png); pixels with 0 are dropped.
        Default: every pixel with a disparity is "matched" (1).
    confidence : (H, W) float, optional
        Matching confidence in [0, 1]; default 1.
    min_depth_mm, max_depth_mm : float, optional
        Keep only points with ``min_depth_mm <= Z <= max_depth_mm`` (Z in the rectified frame).
    frame : {"rectified", "original"}
        Frame of the returned coordinates.

    Returns
    -------
    PointCloud
        One point per valid pixel, in row-major pixel order.

    Raises
    ------
    ValueError
        If an array's size differs from the rectified image size, or ``frame`` is unknown.
    """
    pts = organised_points(disparity, geometry)
    h, w = disparity.shape
    for name, arr in (("left image", left_bgr), ("source", source), ("confidence", confidence)):
        if arr is not None and arr.shape[:2] != (h, w):
            raise ValueError(f"{name} is {arr.shape[1]}x{arr.shape[0]} (WxH) "
                             f"but the disparity is {w}x{h}")
    z = pts[..., 2]
    valid = np.isfinite(z)
    if source is not None:
        valid &= source > 0
    if min_depth_mm is not None:
        valid &= z >= min_depth_mm
    if max_depth_mm is not None:
        valid &= z <= max_depth_mm
    rows, cols = np.nonzero(valid)
    if left_bgr is None:
        colors = np.full((rows.size, 3), 128, np.uint8)
    elif left_bgr.ndim == 2:
        colors = np.repeat(left_bgr[rows, cols, None], 3, axis=1).astype(np.uint8)
    else:
        colors = left_bgr[rows, cols, 2::-1].astype(np.uint8)  # BGR -> RGB
    src = (np.full(rows.size, SOURCE_MATCHED, np.uint8) if source is None
           else source[rows, cols].astype(np.uint8))
    conf = (np.ones(rows.size, np.float32) if confidence is None
            else np.nan_to_num(confidence[rows, cols].astype(np.float32), nan=0.0))
    return PointCloud(points_mm=to_frame(pts[rows, cols], geometry, frame), colors=colors,
                      source=src, confidence=conf,
                      pixel_rc=np.stack([rows, cols], axis=1).astype(np.int32), frame=frame)


def remove_outliers(cloud: PointCloud, *,
                    statistical_neighbors: int = TriangulateOptions.statistical_neighbors,
                    statistical_std_ratio: float = TriangulateOptions.statistical_std_ratio,
                    radius_mm: float = TriangulateOptions.radius_mm,
                    radius_min_points: int = TriangulateOptions.radius_min_points
                    ) -> tuple[PointCloud, dict[str, int]]:
    """Drop isolated points with open3d's statistical and radius filters.

    Parameters
    ----------
    cloud : PointCloud
    statistical_neighbors : int
        Neighbours whose mean distance is compared (0 disables the statistical filter). A point
        is dropped when its mean distance exceeds the cloud's mean by more than
        ``statistical_std_ratio`` standard deviations.
    statistical_std_ratio : float
        Threshold in standard deviations of the mean neighbour distance.
    radius_mm : float
        Radius of the neighbourhood sphere in mm (0 disables the radius filter).
    radius_min_points : int
        A point with fewer neighbours than this within ``radius_mm`` is dropped.

    Returns
    -------
    cloud : PointCloud
        The kept points (attributes follow).
    removed : dict
        ``{"statistical": n, "radius": n}`` points removed by each filter.
    """
    import open3d as o3d

    removed = {"statistical": 0, "radius": 0}
    keep = np.arange(len(cloud))
    pcd = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(cloud.points_mm))
    if statistical_neighbors > 0 and len(keep) > statistical_neighbors:
        pcd, idx = pcd.remove_statistical_outlier(int(statistical_neighbors),
                                                  float(statistical_std_ratio))
        removed["statistical"] = len(keep) - len(idx)
        keep = keep[np.asarray(idx, dtype=np.int64)]
    if radius_mm > 0 and len(keep):
        pcd, idx = pcd.remove_radius_outlier(int(radius_min_points), float(radius_mm))
        removed["radius"] = len(keep) - len(idx)
        keep = keep[np.asarray(idx, dtype=np.int64)]
    return cloud.subset(np.sort(keep)), removed


def cloud_vertex_attributes(cloud: PointCloud) -> dict[str, np.ndarray]:
    """PLY vertex properties of a cloud: red/green/blue, source, confidence, row, col, and
    sigma_z_mm, sigma_noise_z_mm (float), trusted (uchar) where computed."""
    attrs = {"red": cloud.colors[:, 0], "green": cloud.colors[:, 1], "blue": cloud.colors[:, 2],
             "source": cloud.source, "confidence": cloud.confidence.astype(np.float32),
             "row": cloud.pixel_rc[:, 0], "col": cloud.pixel_rc[:, 1]}
    for name, dtype in (("sigma_z_mm", np.float32), ("sigma_noise_z_mm", np.float32),
                        ("trusted", np.uint8)):
        if getattr(cloud, name) is not None:
            attrs[name] = np.asarray(getattr(cloud, name), dtype)
    return attrs


def cloud_from_vertex_attributes(points_mm: np.ndarray, attrs: dict[str, np.ndarray],
                                 frame: str) -> PointCloud:
    """Inverse of :func:`cloud_vertex_attributes` (missing attributes take their defaults)."""
    n = len(points_mm)
    colors = (np.stack([attrs["red"], attrs["green"], attrs["blue"]], axis=1).astype(np.uint8)
              if "red" in attrs else np.full((n, 3), 128, np.uint8))
    rc = (np.stack([attrs["row"], attrs["col"]], axis=1).astype(np.int32)
          if "row" in attrs else np.full((n, 2), -1, np.int32))
    opt = {name: np.asarray(attrs[name], dtype) if name in attrs else None
           for name, dtype in (("sigma_z_mm", np.float32), ("sigma_noise_z_mm", np.float32),
                               ("trusted", np.uint8))}
    return PointCloud(points_mm=np.asarray(points_mm, dtype=np.float64), colors=colors,
                      source=np.asarray(attrs.get("source", np.ones(n)), dtype=np.uint8),
                      confidence=np.asarray(attrs.get("confidence", np.ones(n)), np.float32),
                      pixel_rc=rc, frame=frame, **opt)
