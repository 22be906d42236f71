"""Surfaces as samples and distances: area-uniform samples of a mesh, their outside, smoothed
normals, and signed distances of points to a reference mesh or cloud.

Used to measure a complete (fused) model through samples of its surface, and to compare a
model with a reference (``reference`` objects). open3d and scipy are imported where used.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


def sample_surface(vertices, faces, n: int, *, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """``n`` points uniformly distributed by area over a triangle mesh, with their face normals.

    Triangles are drawn with probability proportional to their area, then a point in each by
    uniform barycentric coordinates (``(1 - sqrt(r1), sqrt(r1) (1 - r2), sqrt(r1) r2)``), so the
    samples do not depend on how finely the mesh is tessellated. Normals follow the winding
    (outward for a closed mesh wound outward). Returns ``(points (n, 3), normals (n, 3))``;
    empty arrays for a mesh without area.
    """
    v = np.asarray(vertices, np.float64)
    f = np.asarray(faces, np.int64)
    if n <= 0 or not len(f):
        return np.zeros((0, 3)), np.zeros((0, 3))
    a, b, c = v[f[:, 0]], v[f[:, 1]], v[f[:, 2]]
    cross = np.cross(b - a, c - a)
    area = np.linalg.norm(cross, axis=1)
    total = area.sum()
    if not total > 0:
        return np.zeros((0, 3)), np.zeros((0, 3))
    rng = np.random.default_rng(seed)
    tri = np.minimum(np.searchsorted(np.cumsum(area), rng.random(n) * total, side="right"),
                     len(f) - 1)
    r1, r2 = np.sqrt(rng.random(n)), rng.random(n)
    pts = ((1 - r1)[:, None] * a[tri] + (r1 * (1 - r2))[:, None] * b[tri]
           + (r1 * r2)[:, None] * c[tri])
    return pts, cross[tri] / area[tri, None]



def smooth_normals(points, normals, *, k: int = 32) -> np.ndarray:
    """Unit normals averaged over each point's ``k`` nearest neighbours (samples of a surface).

    For samples uniform by area, the mean of the face normals over a patch is the patch's
    vector area over its area: the normal of its mean plane, whatever the roughness inside it
    (the staircase of a zero level set cancels). Triangle normals of a fused mesh scatter by
    tens of degrees about the surface (and cluster on the voxel grid's axes); these do not.
    """
    from scipy.spatial import cKDTree

    pts, nrm = np.asarray(points, np.float64), np.asarray(normals, np.float64)
    if len(pts) <= 1:
        return nrm.copy()
    _, nn = cKDTree(pts).query(pts, k=min(k, len(pts)))
    s = nrm[nn].sum(axis=1)
    norm = np.linalg.norm(s, axis=1)
    return s / np.where(norm > 0, norm, 1.0)[:, None]


class OuterSurface:
    """Which surface samples of a closed mesh lie on its outside (seen from somewhere outside).

    A sample is outside when at least one of nine rays from it (along its smoothed normal and 8
    more at ``cone_deg`` around it, starting ``offset_mm`` off the surface) leaves the mesh
    without hitting it. Fused meshes hold rough closed channels below what the cameras saw
    (the turntable floor: half the samples in the box's region lay 3-76 mm below it); their
    rays hit the channel walls. (Turntable box region: samples more than 10 mm below the floor
    50 % -> 0.4 %; 77-95 % of each side face's samples kept, the side facing the sphere the
    fewest; with the normal ray alone 4 % of that face.)
    """

    def __init__(self, vertices, faces, *, cone_deg: float = 45.0, offset_mm: float = 0.75):
        import open3d as o3d

        mesh = o3d.t.geometry.TriangleMesh()
        mesh.vertex.positions = o3d.core.Tensor(np.asarray(vertices, np.float32))
        mesh.triangle.indices = o3d.core.Tensor(np.asarray(faces, np.int32))
        self._scene = o3d.t.geometry.RaycastingScene()
        self._scene.add_triangles(mesh)
        self.cone, self.offset = np.radians(cone_deg), offset_mm

    def mask(self, points, smoothed_normals) -> np.ndarray:
        """Boolean mask of the samples on the outside."""
        import open3d as o3d

        p, n = np.asarray(points, np.float64), np.asarray(smoothed_normals, np.float64)
        helper = np.where(np.abs(n[:, :1]) < 0.9, [[1.0, 0, 0]], [[0, 1.0, 0]])
        t1 = np.cross(n, helper)
        t1 /= np.linalg.norm(t1, axis=1)[:, None]
        t2 = np.cross(n, t1)
        out = np.zeros(len(p), bool)
        dirs = [n] + [np.cos(self.cone) * n + np.sin(self.cone) * (np.cos(k) * t1 + np.sin(k) * t2)
                      for k in np.arange(8) * np.pi / 4]
        for d in dirs:
            rays = np.c_[p + self.offset * d, d].astype(np.float32)
            hit = self._scene.cast_rays(o3d.core.Tensor(rays))["t_hit"].numpy()
            out |= ~np.isfinite(hit)
        return out



@dataclass(frozen=True)
class SignedDistances:
    distances: np.ndarray   # per model point (nan where it is an outlier)
    inliers: np.ndarray     # bool: |d| <= max_distance

    @property
    def used(self) -> np.ndarray:
        return self.distances[self.inliers]

    def stats(self) -> dict[str, float]:
        d = self.used
        if d.size == 0:
            return dict(mean=np.nan, std=np.nan, rms=np.nan, max=np.nan)
        return dict(mean=float(d.mean()), std=float(d.std()), rms=float(np.sqrt(np.mean(d ** 2))),
                    max=float(np.abs(d).max()))


def signed_distances_to_mesh(points, vertices, triangles, max_distance_mm: float
                             ) -> SignedDistances:
    """Signed distance of each point to a triangle mesh (positive on the side the normals face)."""
    import open3d as o3d

    pts = np.asarray(points, dtype=np.float32)
    mesh = o3d.t.geometry.TriangleMesh()
    mesh.vertex.positions = o3d.core.Tensor(np.asarray(vertices, np.float32))
    mesh.triangle.indices = o3d.core.Tensor(np.asarray(triangles, np.int32))
    scene = o3d.t.geometry.RaycastingScene()
    scene.add_triangles(mesh)
    ans = scene.compute_closest_points(o3d.core.Tensor(pts))
    closest = ans["points"].numpy().astype(np.float64)
    normals = ans["primitive_normals"].numpy().astype(np.float64)
    d = np.einsum("ij,ij->i", pts - closest, normals)
    return SignedDistances(d, np.abs(d) <= max_distance_mm)


def signed_distances_to_cloud(points, reference, max_distance_mm: float, *, k: int = 12
                              ) -> SignedDistances:
    """Signed point-to-plane distance to the nearest reference point (normals from k neighbours,
    oriented towards the camera at the origin)."""
    import open3d as o3d
    from scipy.spatial import cKDTree

    ref = np.asarray(reference, dtype=np.float64)
    pc = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(ref))
    pc.estimate_normals(o3d.geometry.KDTreeSearchParamKNN(k))
    pc.orient_normals_towards_camera_location(np.zeros(3))
    normals = np.asarray(pc.normals)
    pts = np.asarray(points, dtype=np.float64)
    _, nn = cKDTree(ref).query(pts)
    d = np.einsum("ij,ij->i", pts - ref[nn], normals[nn])
    return SignedDistances(d, np.abs(d) <= max_distance_mm)

