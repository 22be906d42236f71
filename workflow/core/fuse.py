"""Fuse registered stereo captures into one closed, coloured mesh.

Three steps, each a function over arrays:

1. :func:`refine_poses` -- ICP (open3d, point to plane) of each capture's dense points against
   the union of the others, starting from the registration; a correction larger than
   ``max_correction_mm`` or with too few overlapping points is refused (the registration pose
   stays).
2. :func:`tsdf_volume` -- a truncated signed distance grid integrates every capture's depth map
   (Z in its left rectified frame) with the refined pose; averaging all views removes much of
   the per-capture matching noise. Space that no view saw in front of a surface counts as solid,
   so the surface closes behind what was seen (and at the border of the region).
3. :func:`zero_surface` -- the zero level set (VTK flying edges) is a closed triangle mesh;
   :func:`vertex_colors` colours it from the nearest dense points.

Units are mm throughout; poses are 4x4 ``common_from_rect`` matrices (see
:mod:`workflow.core.register`).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class DepthView:
    """One capture's depth map in its left rectified camera.

    Attributes
    ----------
    depth_mm : (H, W) float32, Z in mm, non-finite or 0 where unknown.
    f_px, cx_px, cy_px : pinhole intrinsics (OpenCV pixel centres).
    common_from_rect : (4, 4) float64 pose of the camera in the common frame.
    """

    depth_mm: np.ndarray
    f_px: float
    cx_px: float
    cy_px: float
    common_from_rect: np.ndarray


@dataclass(frozen=True)
class IcpResult:
    """Outcome of the pose refinement of one capture."""

    accepted: bool
    correction_mm: float       # translation of the correction at the capture's points' centroid
    correction_deg: float      # rotation angle of the correction
    fitness: float             # share of the capture's points with a partner within max_distance
    rmse_mm: float             # RMS point-to-plane residual of those pairs


def transform(points: np.ndarray, T: np.ndarray) -> np.ndarray:
    """Apply a 4x4 rigid transform to (N, 3) points."""
    return points @ T[:3, :3].T + T[:3, 3]


def _pcd(points: np.ndarray, voxel_mm: float):
    import open3d as o3d

    pcd = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(np.asarray(points, np.float64)))
    pcd = pcd.voxel_down_sample(voxel_mm)
    pcd.estimate_normals(o3d.geometry.KDTreeSearchParamHybrid(radius=4 * voxel_mm, max_nn=30))
    return pcd


def refine_poses(clouds: list[np.ndarray], poses: list[np.ndarray], *, voxel_mm: float = 3.0,
                 max_distance_mm: float = 6.0, max_correction_mm: float = 20.0,
                 min_fitness: float = 0.2, rounds: int = 2,
                 fixed: int = 0) -> tuple[list[np.ndarray], list[IcpResult]]:
    """Refine capture poses by point-to-plane ICP of each cloud against all the others.

    Parameters
    ----------
    clouds : per capture, (N_k, 3) float64 points in its own (left rectified) frame, mm.
    poses : per capture, (4, 4) ``common_from_rect`` from the registration.
    voxel_mm : the clouds are thinned to one point per voxel of this size for ICP.
    max_distance_mm : largest distance of a point pair ICP uses.
    max_correction_mm : a correction that moves the capture's points (at their centroid) further
        than this is refused: the registration is then kept.
    min_fitness : a result where fewer than this share of the points have a partner is refused.
    rounds : passes over all captures (each pass aligns to the latest poses of the others).
    fixed : index of the capture that stays put (it anchors the common frame).

    Returns
    -------
    poses : refined (4, 4) poses.
    results : per capture, an :class:`IcpResult` of the last pass (the fixed one: identity).
    """
    import open3d as o3d

    est = o3d.pipelines.registration.TransformationEstimationPointToPlane()
    crit = o3d.pipelines.registration.ICPConvergenceCriteria(max_iteration=30)
    local = [_pcd(c, voxel_mm) for c in clouds]       # thinned, normals in the capture frame
    poses = [np.array(p, dtype=np.float64) for p in poses]
    results = [IcpResult(True, 0.0, 0.0, 1.0, 0.0) for _ in clouds]
    for _ in range(rounds if len(clouds) > 1 else 0):
        for k in range(len(clouds)):
            if k == fixed:
                continue
            target = o3d.geometry.PointCloud()
            for j in range(len(clouds)):
                if j != k:
                    target += o3d.geometry.PointCloud(local[j]).transform(poses[j])
            source = o3d.geometry.PointCloud(local[k]).transform(poses[k])
            reg = o3d.pipelines.registration.registration_icp(
                source, target, max_distance_mm, np.eye(4), est, crit)
            delta = np.asarray(reg.transformation)
            centroid = np.asarray(source.points).mean(axis=0)
            moved = float(np.linalg.norm(transform(centroid[None], delta)[0] - centroid))
            angle = float(np.degrees(np.arccos(np.clip((np.trace(delta[:3, :3]) - 1) / 2, -1, 1))))
            ok = reg.fitness >= min_fitness and moved <= max_correction_mm
            results[k] = IcpResult(bool(ok), moved, angle, float(reg.fitness),
                                   float(reg.inlier_rmse))
            if ok:
                poses[k] = delta @ poses[k]
    return poses, results


def tsdf_volume(views: list[DepthView], lo_mm: np.ndarray, hi_mm: np.ndarray, *,
                voxel_mm: float = 1.0, trunc_mm: float = 4.0) -> tuple[np.ndarray, np.ndarray]:
    """Fuse depth maps into a truncated signed distance grid; space seen only behind surfaces
    is solid.

    Each view votes, for every voxel in front of its surface or within ``trunc_mm`` behind it,
    the signed distance along its line of sight ``clip(D(u, v) - z, -trunc, trunc) / trunc``
    (positive in front of the surface); the votes are averaged. A voxel without votes is solid
    (-1) when some view sees it hidden behind a surface, else empty (+1): the zero level set
    closes behind what was seen (the underside of a floor, the inside of an object). The grid's
    outer layer is empty, so the surface also closes at the border of the region.

    Parameters
    ----------
    views : depth maps, intrinsics and poses.
    lo_mm, hi_mm : (3,) corners of the axis-aligned region in the common frame, mm.
    voxel_mm : voxel side, mm.
    trunc_mm : truncation distance, mm (a few voxels, more than the depth noise).

    Returns
    -------
    sdf : (nz, ny, nx) float32, values in [-1, 1] at voxel centres ``lo + (i, j, k) * voxel``.
    origin : (3,) float64, the centre of voxel (0, 0, 0).
    """
    lo = np.asarray(lo_mm, dtype=np.float64)
    n = np.maximum(np.ceil((np.asarray(hi_mm, np.float64) - lo) / voxel_mm).astype(int) + 1, 3)
    nx, ny, nz = (int(c) for c in n)
    total = np.zeros((nz, ny, nx), np.float32)
    weight = np.zeros((nz, ny, nx), np.uint16)
    hidden = np.zeros((nz, ny, nx), bool)
    ii = np.arange(nx, dtype=np.float32)[None, :]
    jj = np.arange(ny, dtype=np.float32)[:, None]
    for v in views:
        rect_from_common = np.linalg.inv(v.common_from_rect)
        R = rect_from_common[:3, :3]
        step = (R * voxel_mm).astype(np.float32)          # columns: one voxel along x, y, z
        base = (R @ lo + rect_from_common[:3, 3]).astype(np.float32)
        h, w = v.depth_mm.shape
        depth = np.where(np.isfinite(v.depth_mm) & (v.depth_mm > 0), v.depth_mm,
                         np.nan).astype(np.float32)
        for k in range(nz):
            # camera coordinates of the slab's voxel centres, (ny, nx) each
            x, y, z = (base[c] + step[c, 2] * k + step[c, 1] * jj + step[c, 0] * ii
                       for c in range(3))
            with np.errstate(divide="ignore", invalid="ignore"):
                u = np.rint(v.f_px * x / z + v.cx_px)
                r = np.rint(v.f_px * y / z + v.cy_px)
            ok = (z > 0) & (u >= 0) & (u < w) & (r >= 0) & (r < h)
            d = np.full(z.shape, np.nan, np.float32)
            d[ok] = depth[r[ok].astype(np.intp), u[ok].astype(np.intp)] - z[ok]
            seen = d >= -trunc_mm                                  # False where NaN
            total[k][seen] += np.minimum(d[seen], trunc_mm) / trunc_mm
            weight[k][seen] += 1
            hidden[k] |= d < -trunc_mm
    with np.errstate(invalid="ignore", divide="ignore"):
        sdf = np.where(weight > 0, total / np.maximum(weight, 1),
                       np.where(hidden, -1.0, 1.0)).astype(np.float32)
    sdf[[0, -1], :, :] = 1.0
    sdf[:, [0, -1], :] = 1.0
    sdf[:, :, [0, -1]] = 1.0
    return sdf, lo


def zero_surface(sdf: np.ndarray, origin: np.ndarray,
                 voxel_mm: float) -> tuple[np.ndarray, np.ndarray]:
    """Triangle mesh of the zero level set of a grid (VTK flying edges), outward normals.

    Parameters
    ----------
    sdf : (nz, ny, nx) float32 values at ``origin + (i, j, k) * voxel_mm`` (x = last axis).
    origin : (3,) position of voxel (0, 0, 0), mm.
    voxel_mm : voxel side, mm.

    Returns
    -------
    vertices : (V, 3) float64 mm, faces : (F, 3) int64.
    """
    import pyvista as pv

    nz, ny, nx = sdf.shape
    grid = pv.ImageData(dimensions=(nx, ny, nz), spacing=(voxel_mm,) * 3,
                        origin=tuple(float(c) for c in origin))
    grid.point_data["sdf"] = np.ascontiguousarray(sdf).ravel()
    surf = grid.contour([0.0], scalars="sdf", method="flying_edges").triangulate().clean()
    vertices = np.asarray(surf.points, dtype=np.float64)
    faces = np.asarray(surf.faces).reshape(-1, 4)[:, 1:].astype(np.int64)
    if len(faces):
        # outward winding (normals towards positive sdf) gives a positive enclosed volume
        a, b, c = (vertices[faces[:, i]] for i in range(3))
        if np.einsum("ij,ij->i", a, np.cross(b, c)).sum() < 0:
            faces = faces[:, ::-1]
    return vertices, faces


def nearest_points(vertices: np.ndarray, points: np.ndarray, k: int = 4) -> np.ndarray:
    """(V, k) indices of the ``k`` points nearest to each vertex (k is capped at len(points))."""
    from scipy.spatial import cKDTree

    k = max(1, min(k, len(points)))
    _, idx = cKDTree(points).query(vertices, k=k)
    return np.asarray(idx).reshape(len(vertices), k)


def vertex_colors(colors: np.ndarray, neighbours: np.ndarray) -> np.ndarray:
    """(V, 3) uint8: the mean of the colours of each vertex's neighbours (``nearest_points``)."""
    return np.rint(colors[neighbours].astype(np.float64).mean(axis=1)).astype(np.uint8)


def is_watertight(faces: np.ndarray) -> bool:
    """True when every edge of the triangle mesh is shared by exactly two faces."""
    if len(faces) == 0:
        return False
    e = np.sort(np.concatenate([faces[:, [0, 1]], faces[:, [1, 2]], faces[:, [2, 0]]]), axis=1)
    _, counts = np.unique(e, axis=0, return_counts=True)
    return bool(np.all(counts == 2))


def nearest_axes_point(poses: list[np.ndarray]) -> np.ndarray:
    """The point closest (least squares) to all cameras' optical axes: a turntable's centre.

    Parameters
    ----------
    poses : (4, 4) ``common_from_rect`` of at least two cameras with non-parallel axes.
    """
    A = np.zeros((3, 3))
    b = np.zeros(3)
    for T in poses:
        d = T[:3, 2] / np.linalg.norm(T[:3, 2])
        P = np.eye(3) - np.outer(d, d)
        A += P
        b += P @ T[:3, 3]
    return np.linalg.solve(A, b)
