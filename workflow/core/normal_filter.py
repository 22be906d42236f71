"""Feature-preserving denoising of a triangle mesh: bilateral filtering of the face normals,
then vertex positions moved to fit the filtered normals.

The two steps follow Zheng et al. 2011 ("Bilateral normal filtering for mesh denoising") and
Sun et al. 2007 (the vertex update of their two-step method); this is an own implementation.

1. Each face normal becomes the area-weighted mean of the normals of the faces whose centroids
   lie within ``2 sigma_s`` of its centroid, each weighted by a Gaussian of the centroid distance
   (``sigma_s``, mm) and a Gaussian of the normals' difference (``sigma_r``: the angle, in
   degrees, whose chord ``|n_i - n_j| = 2 sin(angle / 2)`` is the Gaussian's sigma). Faces across
   an edge much sharper than ``sigma_r`` barely count, so a box's edges stay; bumps whose normals
   tilt by less than about ``sigma_r`` are averaged away. Repeated ``normal_iterations`` times,
   each pass on the previous pass's normals (the centroids stay).
2. Each vertex moves towards the planes through its faces' centroids orthogonal to their
   filtered normals, ``x += sum_f n_f (n_f . (c_f - x)) / |faces of x|``, ``vertex_iterations``
   times (the centroids recomputed each time). The topology is untouched: a closed mesh stays
   closed.

Each face and each vertex is computed on its own from the previous pass (numba threads over
faces), in a fixed order of its neighbours, so the result does not depend on the thread count.
"""

from __future__ import annotations

import math

import numpy as np


def _kernels():
    import numba
    from numba import njit, prange

    # the same threading layer order as the fusion's volume (core/fuse.py)
    numba.config.THREADING_LAYER_PRIORITY = ["omp", "workqueue", "tbb"]

    @njit(parallel=True, cache=True)
    def filter_pass(cent, nrm, area, order, starts, lo, cell, dims, radius, inv_s2, inv_r2, out):
        m = cent.shape[0]
        r2 = radius * radius
        for i in prange(m):
            cx, cy, cz = cent[i, 0], cent[i, 1], cent[i, 2]
            ix = int((cx - lo[0]) / cell)
            iy = int((cy - lo[1]) / cell)
            iz = int((cz - lo[2]) / cell)
            sx = 0.0
            sy = 0.0
            sz = 0.0
            for gx in range(max(ix - 1, 0), min(ix + 2, dims[0])):
                for gy in range(max(iy - 1, 0), min(iy + 2, dims[1])):
                    for gz in range(max(iz - 1, 0), min(iz + 2, dims[2])):
                        c = (gx * dims[1] + gy) * dims[2] + gz
                        for t in range(starts[c], starts[c + 1]):
                            j = order[t]
                            dx = cent[j, 0] - cx
                            dy = cent[j, 1] - cy
                            dz = cent[j, 2] - cz
                            d2 = dx * dx + dy * dy + dz * dz
                            if d2 > r2:
                                continue
                            ex = nrm[j, 0] - nrm[i, 0]
                            ey = nrm[j, 1] - nrm[i, 1]
                            ez = nrm[j, 2] - nrm[i, 2]
                            w = area[j] * math.exp(-0.5 * (d2 * inv_s2
                                                           + (ex * ex + ey * ey + ez * ez) * inv_r2))
                            sx += w * nrm[j, 0]
                            sy += w * nrm[j, 1]
                            sz += w * nrm[j, 2]
            norm = math.sqrt(sx * sx + sy * sy + sz * sz)
            if norm > 0.0:
                out[i, 0] = sx / norm
                out[i, 1] = sy / norm
                out[i, 2] = sz / norm
            else:
                out[i, 0] = nrm[i, 0]
                out[i, 1] = nrm[i, 1]
                out[i, 2] = nrm[i, 2]

    @njit(parallel=True, cache=True)
    def vertex_pass(verts, faces, nrm, vf_start, vf_face, out):
        n = verts.shape[0]
        for v in prange(n):
            k = vf_start[v + 1] - vf_start[v]
            dx = 0.0
            dy = 0.0
            dz = 0.0
            for t in range(vf_start[v], vf_start[v + 1]):
                f = vf_face[t]
                a, b, c = faces[f, 0], faces[f, 1], faces[f, 2]
                px = (verts[a, 0] + verts[b, 0] + verts[c, 0]) / 3.0 - verts[v, 0]
                py = (verts[a, 1] + verts[b, 1] + verts[c, 1]) / 3.0 - verts[v, 1]
                pz = (verts[a, 2] + verts[b, 2] + verts[c, 2]) / 3.0 - verts[v, 2]
                s = nrm[f, 0] * px + nrm[f, 1] * py + nrm[f, 2] * pz
                dx += s * nrm[f, 0]
                dy += s * nrm[f, 1]
                dz += s * nrm[f, 2]
            if k > 0:
                out[v, 0] = verts[v, 0] + dx / k
                out[v, 1] = verts[v, 1] + dy / k
                out[v, 2] = verts[v, 2] + dz / k
            else:
                out[v, 0] = verts[v, 0]
                out[v, 1] = verts[v, 1]
                out[v, 2] = verts[v, 2]

    return filter_pass, vertex_pass


_KERNELS = None


def _get_kernels():
    global _KERNELS
    if _KERNELS is None:
        _KERNELS = _kernels()
    return _KERNELS


def face_geometry(vertices: np.ndarray, faces: np.ndarray):
    """(centroids, unit normals, areas) of the triangles (degenerate ones: normal 0, area 0)."""
    p0, p1, p2 = (vertices[faces[:, k]] for k in range(3))
    cross = np.cross(p1 - p0, p2 - p0)
    twice = np.linalg.norm(cross, axis=1)
    normals = np.divide(cross, twice[:, None], out=np.zeros_like(cross),
                        where=twice[:, None] > 0)
    return (p0 + p1 + p2) / 3.0, normals, 0.5 * twice


def _cell_grid(points: np.ndarray, cell: float):
    """Points sorted into cubic cells of side ``cell``: (order, starts, lo, dims)."""
    lo = points.min(axis=0) - 1e-6
    dims = np.floor((points.max(axis=0) - lo) / cell).astype(np.int64) + 1
    idx = np.floor((points - lo) / cell).astype(np.int64)
    lin = (idx[:, 0] * dims[1] + idx[:, 1]) * dims[2] + idx[:, 2]
    order = np.argsort(lin, kind="stable").astype(np.int64)
    starts = np.searchsorted(lin[order], np.arange(int(np.prod(dims)) + 1)).astype(np.int64)
    return order, starts, lo, dims


def _grid_for(cent: np.ndarray, radius: float):
    cell = radius
    span = np.ptp(cent, axis=0) if len(cent) else np.zeros(3)
    while np.prod(np.floor(span / cell) + 1) > 4 * len(cent) + 1000:
        cell *= 2.0                                   # a sparse mesh in a large box
    # with cells wider than the radius the 3 x 3 x 3 cells around a face still hold its ball
    return (*_cell_grid(cent, cell), float(cell))


def patch_normals(centroids: np.ndarray, normals: np.ndarray, areas: np.ndarray,
                  radius_mm: float) -> np.ndarray:
    """Unit area vector of the faces within ``radius_mm`` of each face's centroid."""
    filter_pass, _ = _get_kernels()
    cent = np.ascontiguousarray(centroids, np.float64)
    order, starts, lo, dims, cell = _grid_for(cent, float(radius_mm))
    nrm = np.ascontiguousarray(normals, np.float64)
    out = np.empty_like(nrm)
    filter_pass(cent, nrm, np.ascontiguousarray(areas, np.float64), order, starts, lo, cell,
                dims, float(radius_mm), 0.0, 0.0, out)
    return out


def filter_normals(centroids: np.ndarray, normals: np.ndarray, areas: np.ndarray, *,
                   sigma_s_mm: float, sigma_r_deg: float, iterations: int) -> np.ndarray:
    """Face normals after ``iterations`` bilateral passes (step 1 of the module docstring)."""
    filter_pass, _ = _get_kernels()
    radius = 2.0 * float(sigma_s_mm)
    cent = np.ascontiguousarray(centroids, np.float64)
    order, starts, lo, dims, cell = _grid_for(cent, radius)
    chord = 2.0 * math.sin(math.radians(float(sigma_r_deg)) / 2.0)
    nrm = np.ascontiguousarray(normals, np.float64).copy()
    out = np.empty_like(nrm)
    area = np.ascontiguousarray(areas, np.float64)
    for _ in range(int(iterations)):
        filter_pass(cent, nrm, area, order, starts, lo, float(cell), dims, radius,
                    1.0 / sigma_s_mm ** 2, 1.0 / chord ** 2, out)
        nrm, out = out, nrm
    return nrm


def update_vertices(vertices: np.ndarray, faces: np.ndarray, normals: np.ndarray,
                    iterations: int) -> np.ndarray:
    """Vertices moved to fit the target face normals (step 2 of the module docstring)."""
    _, vertex_pass = _get_kernels()
    faces = np.ascontiguousarray(faces, np.int64)
    flat = faces.ravel()
    vf_face = (np.argsort(flat, kind="stable") // 3).astype(np.int64)
    vf_start = np.searchsorted(np.sort(flat, kind="stable"),
                               np.arange(len(vertices) + 1)).astype(np.int64)
    nrm = np.ascontiguousarray(normals, np.float64)
    v = np.ascontiguousarray(vertices, np.float64).copy()
    out = np.empty_like(v)
    for _ in range(int(iterations)):
        vertex_pass(v, faces, nrm, vf_start, vf_face, out)
        v, out = out, v
    return v


def denoise_mesh(vertices: np.ndarray, faces: np.ndarray, *, sigma_s_mm: float,
                 sigma_r_deg: float, normal_iterations: int,
                 vertex_iterations: int, patch_mm: float = 0.0) -> np.ndarray:
    """Vertices of the mesh after bilateral normal filtering and the vertex update (module
    docstring); ``faces`` unchanged. ``normal_iterations`` 0 returns the vertices as they are."""
    if normal_iterations <= 0 or vertex_iterations <= 0 or not len(faces):
        return np.asarray(vertices, np.float64)
    cent, nrm, area = face_geometry(np.asarray(vertices, np.float64), faces)
    if patch_mm > 0:
        nrm = patch_normals(cent, nrm, area, patch_mm)
    target = filter_normals(cent, nrm, area, sigma_s_mm=sigma_s_mm, sigma_r_deg=sigma_r_deg,
                            iterations=normal_iterations)
    return update_vertices(vertices, faces, target, vertex_iterations)
