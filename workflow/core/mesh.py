"""Triangle meshes from triangulated points: grid mesh, Poisson, ball pivoting; clean-up.

Pure functions over arrays (open3d imported inside the functions that need it).

Grid mesh (default)
-------------------
Every 2x2 block of neighbouring pixels whose points survived triangulation becomes two
triangles (one when a corner is missing), split along the diagonal with the smaller depth
difference. An edge between neighbours is *continuous* when its depth difference is below::

    threshold(Z) = jump_k * Z**2 / (f * B) + jump_floor_mm

``Z**2 / (f B)`` is the depth change of one disparity step at depth Z (dZ/dd of
Z = f B / (d + doffs)), i.e. the depth resolution at that range, with Z the larger depth of the
two ends. A triangle is kept only when all three edges are continuous, so the mesh breaks at
depth jumps larger than ``jump_k`` disparity steps (plus the floor, which keeps close-range
slanted surfaces connected). Faces are wound so that their normals point towards the camera.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

from .options import param
from .triangulate import PointCloud, to_rectified

#: Surface methods of :class:`MeshOptions`: :func:`grid_mesh`, :func:`poisson_mesh`,
#: :func:`ball_pivoting_mesh`.
METHODS = ("grid", "poisson", "ball_pivoting")


@dataclass(frozen=True)
class MeshOptions:
    """Surface method, its settings and the clean-up (YAML ``stages.mesh``; docs/mesh.md)."""

    method: str = param("grid", "surface method: grid (neighbouring pixels), poisson or "
                        "ball_pivoting (open3d)", choices=METHODS)
    jump_k: float = param(3.0, "grid: largest continuous depth step between neighbours, in "
                          "disparity steps (Z^2 / (f B) mm each)", min=0.0)
    jump_floor_mm: float = param(1.0, "grid: added to the depth-step threshold, in mm", min=0.0)
    poisson_depth: int = param(9, "poisson: octree depth", min=4, max=12)
    poisson_density_quantile: float = param(0.05, "poisson: drop vertices below this density "
                                            "quantile (extrapolated surface)", min=0.0, max=0.5)
    min_component_faces: int = param(50, "remove connected pieces with fewer faces", min=0)
    target_faces: int = param(0, "decimate to about this many faces (0: keep all)", min=0)


@dataclass(frozen=True)
class Mesh:
    """A triangle mesh with per-vertex colour and provenance.

    Attributes
    ----------
    vertices_mm : (N, 3) float64
        Vertex coordinates in mm, in ``frame``.
    faces : (M, 3) int64
        Vertex indices, counter-clockwise seen from the camera (normals towards it).
    colors : (N, 3) uint8
        RGB vertex colours.
    source : (N,) uint8
        1 matched, 2 plane-filled, 3 interpolated (see :mod:`workflow.core.triangulate`).
    frame : str
        ``"rectified"`` or ``"original"``.
    """

    vertices_mm: np.ndarray
    faces: np.ndarray
    colors: np.ndarray
    source: np.ndarray
    frame: str = "rectified"

    def face_areas_mm2(self) -> np.ndarray:
        """(M,) triangle areas in mm^2."""
        t = self.vertices_mm[self.faces]
        return 0.5 * np.linalg.norm(np.cross(t[:, 1] - t[:, 0], t[:, 2] - t[:, 0]), axis=1)


def depth_step_mm(z_mm: np.ndarray, f_px: float, baseline_mm: float) -> np.ndarray:
    """Depth change of one disparity step at depth ``z_mm``: ``Z**2 / (f B)`` in mm."""
    return np.asarray(z_mm, np.float64) ** 2 / (f_px * baseline_mm)


def grid_faces(depth_mm: np.ndarray, index: np.ndarray, f_px: float, baseline_mm: float, *,
               jump_k: float = MeshOptions.jump_k,
               jump_floor_mm: float = MeshOptions.jump_floor_mm) -> np.ndarray:
    """Triangles over an organised depth grid, broken at depth jumps.

    Parameters
    ----------
    depth_mm : (H, W) float
        Depth Z (rectified frame) per pixel; NaN where there is no point.
    index : (H, W) int
        Vertex index of each pixel's point (ignored where ``depth_mm`` is NaN).
    f_px, baseline_mm : float
        Rectified focal length and baseline (set the depth resolution).
    jump_k : float
        Largest continuous depth step, in disparity steps at that depth.
    jump_floor_mm : float
        Added to the threshold, in mm.

    Returns
    -------
    (M, 3) int64
        Vertex indices, counter-clockwise seen from the camera.
    """
    z = np.asarray(depth_mm, np.float64)
    a, b, c, d = z[:-1, :-1], z[:-1, 1:], z[1:, :-1], z[1:, 1:]  # TL, TR, BL, BR
    ia, ib, ic, id_ = index[:-1, :-1], index[:-1, 1:], index[1:, :-1], index[1:, 1:]

    def ok(p, q):  # continuous edge; False where either end is missing (NaN compares False)
        with np.errstate(invalid="ignore"):
            return np.abs(p - q) <= jump_k * depth_step_mm(np.fmax(p, q), f_px, baseline_mm) \
                + jump_floor_mm

    ab, ac, bd, cd, ad, bc = ok(a, b), ok(a, c), ok(b, d), ok(c, d), ok(a, d), ok(b, c)
    with np.errstate(invalid="ignore"):
        # Split along a-d unless b-c is the better diagonal (continuous where a-d is not, or a
        # depth difference smaller by more than 1 nm, so that rounding noise cannot flip ties);
        # a missing corner thus picks the diagonal that avoids it.
        use_bc = bc & (~ad | (np.abs(b - c) < np.abs(a - d) - 1e-6))
    tris = [
        (~use_bc & ac & cd & ad, (ia, ic, id_)),   # a-d diagonal: (a, c, d), (a, d, b)
        (~use_bc & ad & bd & ab, (ia, id_, ib)),
        (use_bc & ac & bc & ab, (ia, ic, ib)),     # b-c diagonal: (a, c, b), (b, c, d)
        (use_bc & bc & cd & bd, (ib, ic, id_)),
    ]
    faces = [np.stack([v[m] for v in verts], axis=1) for m, verts in tris]
    return np.concatenate(faces).astype(np.int64)


def grid_mesh(cloud: PointCloud, geometry, *, jump_k: float = MeshOptions.jump_k,
              jump_floor_mm: float = MeshOptions.jump_floor_mm) -> Mesh:
    """Grid mesh connecting the points of neighbouring pixels where depth is continuous.

    Parameters
    ----------
    cloud : PointCloud
        From :func:`workflow.core.triangulate.points_from_disparity` (needs ``pixel_rc``);
        points removed by depth cut or outlier removal simply leave holes.
    geometry : RectifiedGeometry
    jump_k, jump_floor_mm : float
        Depth-jump threshold, see :func:`grid_faces` and the module notes.

    Returns
    -------
    Mesh
        Vertices are the cloud's points in its order and frame (unreferenced ones included;
        :func:`clean_mesh` drops them).
    """
    w, h = geometry.image_size
    rc = cloud.pixel_rc
    if len(rc) and (rc.min() < 0 or rc[:, 0].max() >= h or rc[:, 1].max() >= w):
        raise ValueError(f"cloud pixel indices fall outside the {w}x{h} rectified image")
    depth = np.full((h, w), np.nan)
    index = np.zeros((h, w), np.int64)
    depth[rc[:, 0], rc[:, 1]] = to_rectified(cloud.points_mm, geometry, cloud.frame)[:, 2]
    index[rc[:, 0], rc[:, 1]] = np.arange(len(rc))
    faces = grid_faces(depth, index, geometry.f_px, geometry.baseline_mm, jump_k=jump_k,
                       jump_floor_mm=jump_floor_mm)
    return Mesh(cloud.points_mm, faces, cloud.colors, cloud.source, cloud.frame)


def _o3d_cloud(cloud: PointCloud, normal_neighbors: int):
    import open3d as o3d

    pcd = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(cloud.points_mm))
    pcd.colors = o3d.utility.Vector3dVector(cloud.colors / 255.0)
    pcd.estimate_normals(o3d.geometry.KDTreeSearchParamKNN(int(normal_neighbors)))
    # Only surfaces that face the camera are seen; the optical centre is the origin of both
    # frames, so orient every normal towards it.
    pcd.orient_normals_towards_camera_location(np.zeros(3))
    return pcd


def _transfer_nearest(cloud: PointCloud, vertices_mm: np.ndarray) -> np.ndarray:
    """Index of the nearest cloud point of each vertex (attributes for new vertices)."""
    from scipy.spatial import cKDTree

    return cKDTree(cloud.points_mm).query(vertices_mm)[1]


def _mesh_from_o3d(o3d_mesh, cloud: PointCloud) -> Mesh:
    verts = np.asarray(o3d_mesh.vertices, np.float64)
    near = _transfer_nearest(cloud, verts)
    colors = (np.clip(np.asarray(o3d_mesh.vertex_colors) * 255.0 + 0.5, 0, 255).astype(np.uint8)
              if o3d_mesh.has_vertex_colors() else cloud.colors[near])
    return Mesh(verts, np.asarray(o3d_mesh.triangles, np.int64), colors, cloud.source[near],
                cloud.frame)


def poisson_mesh(cloud: PointCloud, geometry, *, depth: int = MeshOptions.poisson_depth,
                 density_quantile: float = MeshOptions.poisson_density_quantile,
                 normal_neighbors: int = 30) -> Mesh:
    """Screened Poisson surface (open3d) of a cloud, trimmed where the support is thin.

    Parameters
    ----------
    cloud : PointCloud
    geometry : RectifiedGeometry (unused; same signature as :func:`grid_mesh`)
    depth : int
        Octree depth (the finest cell is about the cloud's extent / 2**depth).
    density_quantile : float
        Vertices whose Poisson density is below this quantile are removed (Poisson closes and
        extrapolates the surface; low density means far from any point).
    normal_neighbors : int
        Neighbours for normal estimation.

    Notes
    -----
    Colours are interpolated by open3d; ``source`` is that of the nearest input point.
    Single-threaded for reproducible output.
    """
    import open3d as o3d

    pcd = _o3d_cloud(cloud, normal_neighbors)
    o3m, dens = o3d.geometry.TriangleMesh.create_from_point_cloud_poisson(
        pcd, depth=int(depth), n_threads=1)
    dens = np.asarray(dens)
    if density_quantile > 0 and dens.size:
        o3m.remove_vertices_by_mask(dens < np.quantile(dens, density_quantile))
    return _mesh_from_o3d(o3m, cloud)


def ball_pivoting_mesh(cloud: PointCloud, geometry, *, radius_factors=(1.0, 2.0, 4.0),
                       normal_neighbors: int = 30) -> Mesh:
    """Ball-pivoting surface (open3d) with radii scaled to the point spacing.

    Parameters
    ----------
    cloud : PointCloud
    geometry : RectifiedGeometry (unused; same signature as :func:`grid_mesh`)
    radius_factors : sequence of float
        Ball radii as multiples of the median nearest-neighbour distance of the cloud.
    normal_neighbors : int
        Neighbours for normal estimation.
    """
    import open3d as o3d

    pcd = _o3d_cloud(cloud, normal_neighbors)
    spacing = float(np.median(np.asarray(pcd.compute_nearest_neighbor_distance())))
    radii = o3d.utility.DoubleVector([spacing * f for f in radius_factors])
    o3m = o3d.geometry.TriangleMesh.create_from_point_cloud_ball_pivoting(pcd, radii)
    return _mesh_from_o3d(o3m, cloud)


def _drop_vertices(mesh: Mesh, faces: np.ndarray) -> Mesh:
    """Mesh with ``faces``, keeping only referenced vertices (attributes follow)."""
    used = np.zeros(len(mesh.vertices_mm), bool)
    used[faces.ravel()] = True
    new_index = np.cumsum(used) - 1
    return replace(mesh, vertices_mm=mesh.vertices_mm[used], colors=mesh.colors[used],
                   source=mesh.source[used], faces=new_index[faces].reshape(-1, 3))


def _edge_ids(faces: np.ndarray) -> np.ndarray:
    """(3M,) id of each face's undirected edges (face 0 edges 0..2, face 1 ...), 0..E-1."""
    e = np.sort(faces[:, [0, 1, 1, 2, 2, 0]].reshape(-1, 2), axis=1)
    key = e[:, 0] * (int(faces.max(initial=0)) + 1) + e[:, 1]
    return np.unique(key, return_inverse=True)[1].ravel()


def _first_of_unique_rows(rows: np.ndarray) -> np.ndarray:
    """Sorted indices of the first occurrence of each distinct row of an (M, 3) int array."""
    order = np.lexsort(rows.T[::-1])  # stable: equal rows stay in index order
    s = rows[order]
    new = np.r_[True, np.any(s[1:] != s[:-1], axis=1)] if len(s) else np.zeros(0, bool)
    return np.sort(order[new])


def _non_manifold_faces(faces: np.ndarray, area: np.ndarray) -> np.ndarray:
    """Boolean mask of the faces beyond the two largest on each edge used by > 2 faces."""
    bad = np.zeros(len(faces), bool)
    if not len(faces):
        return bad
    edge_id = _edge_ids(faces)
    count = np.bincount(edge_id)
    over = count[edge_id] > 2  # (3M,) face-edges on an over-used edge
    if not over.any():
        return bad
    face_of = np.repeat(np.arange(len(faces)), 3)[over]
    eid = edge_id[over]
    order = np.lexsort((-area[face_of], eid))  # per edge, largest face first
    sid = eid[order]
    start = np.r_[0, np.flatnonzero(np.diff(sid)) + 1]
    rank = np.arange(len(sid)) - np.repeat(start, np.diff(np.r_[start, len(sid)]))
    bad[face_of[order][rank >= 2]] = True
    return bad


def clean_mesh(mesh: Mesh, *, min_component_faces: int = MeshOptions.min_component_faces,
               min_area_mm2: float = 1e-9) -> tuple[Mesh, dict[str, int]]:
    """Remove degenerate, duplicate and non-manifold faces, small pieces and unused vertices.

    Parameters
    ----------
    mesh : Mesh
    min_component_faces : int
        Connected pieces (faces linked through shared vertices) with fewer faces are removed
        (0 keeps all).
    min_area_mm2 : float
        Faces with a smaller area (including repeated vertex indices) are degenerate.

    Returns
    -------
    mesh : Mesh
        Every edge is shared by at most two faces; every vertex is referenced.
    removed : dict
        Faces removed per reason (``degenerate``, ``duplicate``, ``non_manifold``,
        ``small_components``) and ``vertices`` dropped.

    Notes
    -----
    At an edge used by more than two faces, the two largest faces are kept.
    """
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components

    removed = {}
    f = np.asarray(mesh.faces, np.int64).reshape(-1, 3)
    area = mesh.face_areas_mm2() if len(f) else np.zeros(0)
    keep = (area > min_area_mm2) & (f[:, 0] != f[:, 1]) & (f[:, 1] != f[:, 2]) \
        & (f[:, 0] != f[:, 2])
    removed["degenerate"] = int((~keep).sum())
    f, area = f[keep], area[keep]
    first = _first_of_unique_rows(np.sort(f, axis=1))
    removed["duplicate"] = len(f) - len(first)
    f, area = f[first], area[first]
    bad = _non_manifold_faces(f, area)
    removed["non_manifold"] = int(bad.sum())
    f = f[~bad]
    small = np.zeros(len(f), bool)
    if min_component_faces > 0 and len(f):
        n = len(mesh.vertices_mm)
        e = np.concatenate([f[:, :2], f[:, 1:]])  # two edges per face link its 3 vertices
        g = coo_matrix((np.ones(len(e), np.int8), (e[:, 0], e[:, 1])), shape=(n, n))
        label = connected_components(g, directed=False)[1][f[:, 0]]
        small = np.bincount(label)[label] < min_component_faces
    removed["small_components"] = int(small.sum())
    f = f[~small]
    out = _drop_vertices(replace(mesh, faces=f), f)
    removed["vertices"] = len(mesh.vertices_mm) - len(out.vertices_mm)
    return out, removed


def decimate(mesh: Mesh, target_faces: int) -> Mesh:
    """Quadric-error decimation (open3d) to at most about ``target_faces`` faces.

    Colours are averaged by open3d; ``source`` is that of the nearest original vertex.
    The result is cleaned of degenerate and non-manifold faces again by the caller.
    """
    import open3d as o3d

    if len(mesh.faces) <= target_faces:
        return mesh
    o3m = o3d.geometry.TriangleMesh(o3d.utility.Vector3dVector(mesh.vertices_mm),
                                    o3d.utility.Vector3iVector(mesh.faces.astype(np.int32)))
    o3m.vertex_colors = o3d.utility.Vector3dVector(mesh.colors / 255.0)
    o3m = o3m.simplify_quadric_decimation(int(target_faces))
    cloud = PointCloud(mesh.vertices_mm, mesh.colors, mesh.source,
                       np.ones(len(mesh.source), np.float32),
                       np.zeros((len(mesh.source), 2), np.int32), mesh.frame)
    return _mesh_from_o3d(o3m, cloud)


def mesh_vertex_attributes(mesh: Mesh) -> dict[str, np.ndarray]:
    """PLY vertex properties of a mesh: red/green/blue (uint8) and source (uint8)."""
    return {"red": mesh.colors[:, 0], "green": mesh.colors[:, 1], "blue": mesh.colors[:, 2],
            "source": mesh.source.astype(np.uint8)}
