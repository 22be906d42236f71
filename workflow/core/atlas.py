"""Texture atlas of a fused mesh, baked from the captures that see each texel best.

Steps (docs/texture.md):

1. :func:`simplify` the mesh to at most ``max_faces`` triangles (VTK quadric clustering: flat
   faces stay flat, edges sharp; the texture carries the detail the triangles no longer do).
2. :func:`texel_size_mm`: the texture samples the surface about as finely as the captures do,
   the area-weighted median over faces of the finest pixel footprint ``Z / f`` (mm per pixel)
   among the views that face it, raised where the atlas would exceed ``max_texture_px``.
3. :func:`box_atlas` (default; linear time) or :func:`uv_atlas` (xatlas) cuts the mesh into
   charts, flattens and packs them with ``padding_px`` texels between charts (vertices on chart
   seams are duplicated). Faces no view sees, away from seen ones, get one texel each.
4. :func:`texel_surface`: the 3-D point and face of every texel centre inside a chart (the UV
   triangles ray-cast in the texture plane).
5. :func:`bake`: for each texel, every view that sees it (in the image, facing it, and not
   occluded: a ray from the point to the camera centre hits no other part of the mesh) gets a
   weight proportional to the image pixels it spends per mm^2 of surface, ``cos(theta) (f/Z)^2``;
   the ``blend_views`` best are blended, each with ``(w / w_best)^sharpness``, which varies
   continuously over the surface, so chart seams and the switch from one view to the next show
   no step. Colours are sampled bilinearly from the images. Chart texels no view saw take the
   fallback colour (the fused mesh's vertex colour nearby), or that of a seen texel within 2
   texels, else :data:`UNSEEN_RGB`.
6. :func:`dilate`: texels outside the charts take the colour of their nearest chart texels, for
   ``padding_px`` rings, so bilinear and mip-mapped lookups near a chart edge do not mix in the
   background.

Conventions: a view is a rectified (undistorted) left image with its pinhole ``f, cx, cy``
(pixel centres at integers) and its pose ``common_from_rect`` (4x4, rectified camera -> the
mesh's frame, mm; the register/fuse stages' convention). Texture coordinates follow
:mod:`workflow.core.texture`: ``u = (x + 0.5) / W``, ``v = 1 - (y + 0.5) / H`` with texel
``(x, y)`` = (column, row) of the image, row 0 at the top.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .options import param


#: colour of the surface no capture saw (a light neutral grey)
UNSEEN_RGB = (170.0, 170.0, 170.0)


@dataclass(frozen=True)
class TextureOptions:
    """How the fused mesh is texture-mapped (``stages.texture``)."""

    max_faces: int = param(60000, "triangles of the textured mesh: the fused mesh is decimated "
                           "to at most this many (quadric clustering; the texture carries the detail); "
                           "xatlas' time grows faster than linearly with it", min=100,
                           max=5_000_000)
    charts: str = param("box", "how the mesh is cut into charts: 'box' (faces grouped by the "
                        "nearest of six principal directions, flattened along it; linear time) "
                        "or 'xatlas' (xatlas' charts, less stretch and fewer seams, but its "
                        "chart growth did not finish in 400 s on the 60 000-face turntable "
                        "mesh)", choices=("box", "xatlas"))
    texel_mm: float | None = param(None, "size of a texel on the surface, mm (null: the captures' "
                                   "pixel footprint, the area-weighted median over faces of the "
                                   "finest Z / f among the views facing it)", min=0.01, max=100.0,
                                   nullable=True)
    max_texture_px: int = param(4096, "largest texture side, pixels: a coarser texel is used "
                                "where the atlas would be larger", min=64, max=16384)
    padding_px: int = param(4, "texels between charts, and rings of colour dilated outside each "
                            "chart (bilinear and mip-map lookups stay on the chart's colours)",
                            min=0, max=64)
    blend_views: int = param(3, "the best views blended per texel", min=1, max=16)
    sharpness: float = param(4.0, "exponent of the relative view weight (w / w_best) in the "
                             "blend: higher keeps closer to the single best view (sharper, "
                             "seams more visible)", min=0.0, max=64.0)
    min_cos: float = param(0.15, "views seeing the surface more obliquely than this cosine of "
                           "the angle between the surface normal and the viewing ray are not "
                           "used", min=0.0, max=1.0)
    occlusion_offset_mm: float = param(0.5, "the occlusion ray starts this far off the surface, "
                                       "along its normal, so that it does not hit the face it "
                                       "starts on, mm", min=0.0, max=50.0)


@dataclass(frozen=True)
class View:
    """One capture as a texture source: an RGB image (H, W, 3) uint8 and its pinhole pose."""

    image: np.ndarray
    f_px: float
    cx_px: float
    cy_px: float
    common_from_rect: np.ndarray

    @property
    def centre(self) -> np.ndarray:
        return np.asarray(self.common_from_rect, np.float64)[:3, 3]

    def to_camera(self, points: np.ndarray) -> np.ndarray:
        T = np.asarray(self.common_from_rect, np.float64)
        return (points - T[:3, 3]) @ T[:3, :3]

    def project(self, points: np.ndarray):
        """``(points in the camera frame, x, y, in_image)``: pixel ``x = f X / Z + cx``,
        ``y = f Y / Z + cy``; in_image where Z > 0 and the pixel is inside the image."""
        p = self.to_camera(points)
        h, w = self.image.shape[:2]
        with np.errstate(divide="ignore", invalid="ignore"):
            x = self.f_px * p[:, 0] / p[:, 2] + self.cx_px
            y = self.f_px * p[:, 1] / p[:, 2] + self.cy_px
        return p, x, y, (p[:, 2] > 0) & (x >= 0) & (x <= w - 1) & (y >= 0) & (y <= h - 1)


def face_normals(vertices: np.ndarray, faces: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(unit normals (M, 3), areas (M,)) of the triangles (right-handed winding)."""
    tri = vertices[faces]
    n = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    norm = np.linalg.norm(n, axis=1)
    return n / np.maximum(norm, 1e-300)[:, None], norm / 2


def simplify(vertices, faces, max_faces: int):
    """The mesh simplified to at most ``max_faces`` triangles by quadric clustering (VTK's
    vtkQuadricClustering, Lindstrom 2000): the vertices in each cell of a cubic grid merge into
    one, placed where it minimises the summed squared distances to the planes of their
    triangles, so flat faces stay flat and the box's edges and corners stay sharp (the point
    lies on the planes' intersection). Linear in the triangles: 1-2 s for the 3.7 M faces of the
    fused turntable, where VTK's edge-collapse decimation took 68 s on a quarter as many (and
    8 GB in open3d's). The cell side starts at ``sqrt(3 A / max_faces)`` (A: the surface area;
    a closed surface makes about 3 triangles per cell squared it crosses) and is widened or
    narrowed, at most 6 times, from the count it gave; the finest that fits is kept. Unchanged
    when the mesh is small enough."""
    v = np.asarray(vertices, np.float64)
    f = np.asarray(faces, np.int64)
    if len(f) <= max_faces:
        return v, f
    import pyvista as pv
    import vtk

    mesh = pv.PolyData(v, np.c_[np.full(len(f), 3), f].ravel())
    _, area = face_normals(v, f)
    lo, hi = v.min(axis=0), v.max(axis=0)
    side = float(np.sqrt(3.0 * area.sum() / max_faces))
    best = None
    for _ in range(6):
        q = vtk.vtkQuadricClustering()
        q.SetInputData(mesh)
        q.SetAutoAdjustNumberOfDivisions(False)
        n = np.maximum(np.ceil((hi - lo) / side), 1).astype(int) + 1
        q.SetNumberOfDivisions(*(int(k) for k in n))
        q.Update()
        out = pv.wrap(q.GetOutput())
        tri = np.asarray(out.faces).reshape(-1, 4)[:, 1:].astype(np.int64)
        if len(tri) <= max_faces and (best is None or len(tri) > len(best[1])):
            best = (np.asarray(out.points, np.float64), tri)
        if max_faces * 0.9 <= len(tri) <= max_faces:
            break
        side *= float(np.sqrt(len(tri) / (0.95 * max_faces)))
    if best is None:
        raise RuntimeError("quadric clustering did not reach the face budget")
    pts, tri = best
    used = np.unique(tri)
    index = np.zeros(len(pts), np.int64)
    index[used] = np.arange(len(used))
    return pts[used], index[tri]


def texel_size_mm(vertices, faces, views, options: TextureOptions) -> float:
    """The finest pixel footprint ``Z / f`` (mm) among the views facing each face (in front of
    the camera, inside its image, normal within ``min_cos`` of the ray), as an area-weighted
    median over the faces some view faces. Occlusion is not tested (a lower bound of the
    footprint is what is wanted: the texture should not be coarser than the photographs)."""
    n, area = face_normals(vertices, faces)
    c = vertices[faces].mean(axis=1)
    best = np.full(len(faces), np.inf)
    for view in views:
        p, _, _, ok = view.project(c)
        ray = view.centre - c
        ok &= np.einsum("ij,ij->i", n, ray) / np.linalg.norm(ray, axis=1) >= max(
            options.min_cos, 1e-3)
        best[ok] = np.minimum(best[ok], p[ok, 2] / view.f_px)
    seen = np.isfinite(best)
    if not seen.any():
        return float("nan")
    order = np.argsort(best[seen])
    cum = np.cumsum(area[seen][order])
    return float(best[seen][order][np.searchsorted(cum, cum[-1] / 2)])


def uv_atlas(vertices, faces, texel_mm: float, max_px: int, padding_px: int):
    """xatlas charts and packing at ``1 / texel_mm`` texels per mm.

    Returns ``(vertex_index (K,), faces (M, 3) into the K atlas vertices, uv (K, 2) OBJ
    convention, (width, height), texel_mm used)``; ``vertex_index`` maps each atlas vertex to
    its vertex of the input mesh (seam vertices appear more than once). Where the packed atlas
    would be larger than ``max_px`` a side, the texel is scaled up so that it fits.
    """
    import xatlas

    _, area = face_normals(vertices, faces)
    # charts fill about 60-75 % of a packed atlas (xatlas' utilisation on the turntable and on
    # spheres): start from 55 % so that the first try fits in most cases
    need = np.sqrt(area.sum() / 0.55) / texel_mm + 2 * padding_px
    if need > max_px:
        texel_mm *= need / max_px
    for _ in range(8):
        atlas = xatlas.Atlas()
        atlas.add_mesh(np.asarray(vertices, np.float32), np.asarray(faces, np.uint32))
        pack = xatlas.PackOptions()
        pack.texels_per_unit = 1.0 / texel_mm
        pack.padding = int(padding_px)
        pack.bilinear = True
        pack.resolution = 0             # one atlas, as large as the charts need
        atlas.generate(xatlas.ChartOptions(), pack)
        side = max(atlas.width, atlas.height)
        if atlas.atlas_count == 1 and side <= max_px:
            break
        texel_mm *= max(1.05, side / max_px)     # too large: coarser texels
    vmap, idx, uv = atlas[0]
    w, h = int(atlas.width), int(atlas.height)
    # xatlas gives uv in [0, 1] of the atlas with v growing with the row; OBJ's v grows upwards
    uv = np.asarray(uv, np.float64)
    uv = np.stack([uv[:, 0], 1.0 - uv[:, 1]], axis=1)
    return (np.asarray(vmap, np.int64), np.asarray(idx, np.int64), uv, (w, h),
            float(texel_mm))


def _face_adjacency(faces: np.ndarray):
    """(a, b) index pairs of faces sharing an edge (each pair once per shared edge)."""
    m = len(faces)
    e = np.sort(np.concatenate([faces[:, [0, 1]], faces[:, [1, 2]], faces[:, [2, 0]]]), axis=1)
    owner = np.tile(np.arange(m), 3)
    key = e[:, 0].astype(np.int64) * (int(faces.max()) + 1) + e[:, 1]
    order = np.argsort(key, kind="stable")
    key, owner = key[order], owner[order]
    same = np.nonzero(key[1:] == key[:-1])[0]
    return owner[same], owner[same + 1]


def box_charts(vertices, faces, smooth_passes: int = 3):
    """Charts by box projection: each face goes to the one of six directions (plus and minus
    the principal axes of the area-weighted face normals) nearest to its normal; a label that
    most of a face's edge neighbours disagree with is changed to theirs (``smooth_passes``
    times, which removes the single-face islands of a rough surface); a chart is a connected
    set of faces with one label, flattened by projecting it along its direction (a stretch of
    at most 1 / cos 54.7 deg = 1.73 where the normal is farthest from the direction).

    Returns ``(chart (M,) int64, axis (M,) int64 in 0..5, basis (3, 3): rows are the
    directions x, y, z)``.
    """
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components

    n, area = face_normals(vertices, faces)
    _, vecs = np.linalg.eigh((n * area[:, None]).T @ n)
    basis = vecs.T                                      # rows: the principal directions
    d = n @ basis.T                                     # (M, 3) cosines with the axes
    label = np.where(d[np.arange(len(d)), np.abs(d).argmax(1)] >= 0, 0, 3) + np.abs(d).argmax(1)
    a, b = _face_adjacency(np.asarray(faces))
    m = len(faces)
    for _ in range(smooth_passes):
        votes = np.zeros((m, 6))
        np.add.at(votes, (a, label[b]), 1.0)
        np.add.at(votes, (b, label[a]), 1.0)
        best = votes.argmax(1)
        # change only where the neighbours' label is also acceptable for the face's normal
        sign = np.where(best < 3, 1.0, -1.0)
        ok = (votes[np.arange(m), best] > votes[np.arange(m), label]) & (
            sign * d[np.arange(m), best % 3] > 0.2)
        label = np.where(ok, best, label)
    def components(label):
        keep = label[a] == label[b]
        graph = coo_matrix((np.ones(keep.sum()), (a[keep], b[keep])), shape=(m, m))
        return connected_components(graph, directed=False)[1]

    chart = components(label)
    for _ in range(smooth_passes):
        # charts of fewer than 20 faces join a neighbouring label within 78 deg of the normal
        # (each small chart costs its padding on all sides in the atlas; a stretch up to 5)
        small = np.bincount(chart)[chart] < 20
        if not small.any():
            break
        votes = np.zeros((m, 6))
        np.add.at(votes, (a, label[b]), (~small[b]).astype(float))
        np.add.at(votes, (b, label[a]), (~small[a]).astype(float))
        best = votes.argmax(1)
        sign = np.where(best < 3, 1.0, -1.0)
        ok = small & (votes[np.arange(m), best] > 0) & (sign * d[np.arange(m), best % 3] > 0.2)
        label = np.where(ok, best, label)
        chart = components(label)
    return chart.astype(np.int64), label.astype(np.int64), basis


def box_atlas(vertices, faces, texel_mm: float, max_px: int, padding_px: int):
    """UV atlas from :func:`box_charts`, charts packed in rows (tallest first) with
    ``padding_px`` texels around each: the same return as :func:`uv_atlas`. Linear in the
    triangle count, for meshes where xatlas' chart growth is too slow."""
    faces = np.asarray(faces, np.int64)
    chart, label, basis = box_charts(vertices, faces)
    # one atlas vertex per (chart, mesh vertex)
    pair = chart[:, None] * (len(vertices) + 1) + faces
    uniq, inv = np.unique(pair.ravel(), return_inverse=True)
    vmap = (uniq % (len(vertices) + 1)).astype(np.int64)
    vchart = uniq // (len(vertices) + 1)
    afaces = inv.reshape(-1, 3)
    fchart_label = np.zeros(chart.max() + 1, np.int64)
    fchart_label[chart] = label
    lab = fchart_label[vchart]
    ax = lab % 3
    # the two in-plane axes of each direction (right-handed seen from outside: not needed for
    # correctness, the texture is sampled per texel)
    e1 = basis[(ax + 1) % 3]
    e2 = basis[(ax + 2) % 3]
    p = vertices[vmap]
    local = np.stack([(p * e1).sum(1), (p * e2).sum(1)], axis=1)     # mm
    n_ch = int(vchart.max()) + 1
    lo = np.full((n_ch, 2), np.inf)
    hi = np.full((n_ch, 2), -np.inf)
    np.minimum.at(lo, vchart, local)
    np.maximum.at(hi, vchart, local)
    for _ in range(12):
        ext = np.ceil((hi - lo) / texel_mm).astype(np.int64) + 1 + 2 * padding_px  # texels
        width = int(max(ext[:, 0].max(), np.sqrt((ext[:, 0] * ext[:, 1]).sum() / 0.8)))
        order = np.lexsort((-ext[:, 0], -ext[:, 1]))
        origin = np.zeros((n_ch, 2), np.int64)
        x = y = row_h = 0
        for c in order:
            if x + ext[c, 0] > width:
                x, y, row_h = 0, y + row_h, 0
            origin[c] = (x, y)
            x += ext[c, 0]
            row_h = max(row_h, ext[c, 1])
        height = y + row_h
        if max(width, height) <= max_px:
            break
        texel_mm *= max(1.05, np.sqrt(max(width, height) / max_px))
    xy = origin[vchart] + padding_px + (local - lo[vchart]) / texel_mm   # texel coordinates
    uv = np.stack([(xy[:, 0] + 0.5) / width, 1.0 - (xy[:, 1] + 0.5) / height], axis=1)
    return vmap, afaces, uv, (int(width), int(height)), float(texel_mm)


def texel_surface(vertices, faces, uv, size):
    """Which face and surface point each texel centre lies on.

    Returns ``(face (H, W) int64, -1 outside every chart; points (H, W, 3) float64, NaN outside)``.
    The UV triangles are ray-cast from above the texture plane (open3d's RaycastingScene), so
    every texel centre inside a chart gets exactly one face and its barycentric coordinates.
    """
    import open3d as o3d

    w, h = size
    xy = np.stack([uv[:, 0] * w - 0.5, (1.0 - uv[:, 1]) * h - 0.5], axis=1)   # texel coords
    flat = np.c_[xy, np.zeros(len(xy))].astype(np.float32)
    scene = o3d.t.geometry.RaycastingScene()
    scene.add_triangles(o3d.core.Tensor(flat), o3d.core.Tensor(np.asarray(faces, np.uint32)))
    xs, ys = np.meshgrid(np.arange(w, dtype=np.float32), np.arange(h, dtype=np.float32))
    rays = np.zeros((h, w, 6), np.float32)
    rays[..., 0], rays[..., 1], rays[..., 2], rays[..., 5] = xs, ys, 1.0, -1.0
    hit = scene.cast_rays(o3d.core.Tensor(rays))
    fid = hit["primitive_ids"].numpy().astype(np.int64)
    ok = hit["t_hit"].numpy() < np.inf
    fid[~ok] = -1
    del rays, hit["t_hit"]
    bc = hit["primitive_uvs"].numpy()[ok].astype(np.float64)     # weights of corners 1 and 2
    tri = np.asarray(vertices, np.float64)[np.asarray(faces)[fid[ok]]]   # texels inside only
    pts = np.full((h, w, 3), np.nan)
    pts[ok] = (tri[:, 0] * (1 - bc[:, :1] - bc[:, 1:]) + tri[:, 1] * bc[:, :1]
               + tri[:, 2] * bc[:, 1:])
    return fid, pts


def _bilinear(image: np.ndarray, x: np.ndarray, y: np.ndarray) -> np.ndarray:
    h, w = image.shape[:2]
    x0 = np.clip(np.floor(x).astype(np.int64), 0, w - 2)
    y0 = np.clip(np.floor(y).astype(np.int64), 0, h - 2)
    fx, fy = (x - x0)[:, None], (y - y0)[:, None]
    im = image.astype(np.float32)
    return ((im[y0, x0] * (1 - fx) + im[y0, x0 + 1] * fx) * (1 - fy)
            + (im[y0 + 1, x0] * (1 - fx) + im[y0 + 1, x0 + 1] * fx) * fy)


def bake(vertices, faces, points, face_of_point, views, options: TextureOptions,
         occlusion: bool = True):
    """Colour of each surface point from the views that see it best.

    Parameters
    ----------
    vertices, faces : the mesh (mm; it also occludes).
    points : (K, 3) surface points, face_of_point : (K,) their faces.
    views : list of :class:`View`.
    occlusion : test that nothing of the mesh is between a point and a camera (false only to
        show what the test does).

    Returns
    -------
    colours : (K, 3) float32 RGB (0..255; NaN where no view sees the point)
    views_used : (K,) uint8, how many views were blended
    best_view : (K,) int16, index of the view with the largest weight (-1: none)
    """
    import open3d as o3d

    scene = o3d.t.geometry.RaycastingScene()
    scene.add_triangles(o3d.core.Tensor(np.asarray(vertices, np.float32)),
                        o3d.core.Tensor(np.asarray(faces, np.uint32)))
    normals, _ = face_normals(np.asarray(vertices, np.float64), np.asarray(faces))
    nrm = normals[face_of_point]
    k, m = len(points), len(views)
    weight = np.zeros((m, k), np.float32)
    colour = np.zeros((m, k, 3), np.float32)
    for j, view in enumerate(views):
        p, x, y, ok = view.project(points)
        ray = view.centre - points
        signed = np.einsum("ij,ij->i", nrm, ray) / np.linalg.norm(ray, axis=1)
        # either side of a face: a triangle flipped by the meshing of a rough surface is seen
        # from its back; the back of a closed surface is hidden by its front (occlusion test)
        cos = np.abs(signed)
        side = np.where(signed >= 0, 1.0, -1.0)[:, None] * nrm
        idx = np.nonzero(ok & (cos >= max(options.min_cos, 1e-6)))[0]
        if not len(idx):
            continue
        start = points[idx] + options.occlusion_offset_mm * side[idx]
        to_cam = ray[idx] - options.occlusion_offset_mm * side[idx]
        length = np.linalg.norm(to_cam, axis=1)
        rays = np.c_[start, to_cam / length[:, None]].astype(np.float32)
        # a hit before the camera centre: another part of the mesh is in the way
        blocked = scene.cast_rays(o3d.core.Tensor(rays))["t_hit"].numpy() < length
        idx = idx[~blocked] if occlusion else idx
        # image pixels per mm^2 of surface: foreshortening cos(theta) times (f / Z)^2
        weight[j, idx] = cos[idx] * (view.f_px / p[idx, 2]) ** 2
        colour[j, idx] = _bilinear(view.image, x[idx], y[idx])
    order = np.argsort(-weight, axis=0, kind="stable")[:options.blend_views]   # best first
    wsel = np.take_along_axis(weight, order, axis=0)
    rel = np.where(wsel > 0, (wsel / np.maximum(wsel[:1], 1e-30)) ** options.sharpness, 0.0)
    csel = colour[order, np.arange(k)[None, :]]                                # (b, K, 3)
    total = rel.sum(axis=0)
    with np.errstate(invalid="ignore", divide="ignore"):
        out = (csel * rel[..., None]).sum(axis=0) / total[:, None]
    out[total <= 0] = np.nan
    best = np.where(wsel[0] > 0, order[0], -1).astype(np.int16)
    return out.astype(np.float32), (wsel > 0).sum(axis=0).astype(np.uint8), best


def dilate(image: np.ndarray, mask: np.ndarray, rings: int) -> tuple[np.ndarray, np.ndarray]:
    """``image`` with ``rings`` rings of texels outside ``mask`` filled with the mean of their
    filled 8-neighbours (one ring per pass); returns the image and the grown mask."""
    import cv2

    img = np.where(mask[..., None], image, 0).astype(np.float32)
    m = mask.astype(np.float32)
    kernel = np.ones((3, 3), np.float32)
    for _ in range(int(rings)):
        s = cv2.filter2D(img, -1, kernel, borderType=cv2.BORDER_CONSTANT)
        c = cv2.filter2D(m, -1, kernel, borderType=cv2.BORDER_CONSTANT)
        grow = (m == 0) & (c > 0)
        if not grow.any():
            break
        img[grow] = s[grow] / c[grow][:, None]
        m[grow] = 1.0
    return img, m > 0


def bake_texture(vertices, faces, views, options: TextureOptions, texel_mm: float,
                 occlusion: bool = True, fallback=None):
    """The textured mesh: ``dict(vertices, faces, uv, source_vertex, image (H, W, 3) uint8,
    seen (H, W) bool: texels a view saw, inside: texels on a chart, views_used (H, W) uint8,
    best_view (H, W) int16, texel_mm, size, unseen_faces)`` of the (already simplified) mesh.

    ``fallback`` = (points (P, 3) mm, rgb (P, 3) uint8), optional: chart texels no view sees
    take the colour of the nearest of these points within 5 mm (the fused mesh's vertex colours,
    averaged from the captures' points), else :data:`UNSEEN_RGB`.

    Faces no view sees at their centre (such as what closes a fused model underneath it), and
    that do not touch one that is seen, get no chart: one texel each in a strip below the
    charts, of the fallback colour (else grey)."""
    vertices = np.asarray(vertices, np.float64)
    faces = np.asarray(faces, np.int64)
    centre = vertices[faces].mean(axis=1)
    col, _, _ = bake(vertices, faces, centre, np.arange(len(faces)), views, options, occlusion)
    seen_face = np.isfinite(col[:, 0])
    # and the ring of faces around them: steep or occluded faces among seen ones (bumps of a
    # rough surface) get texels, coloured from the fallback colours
    a, b = _face_adjacency(faces)
    grow = seen_face.copy()
    grow[a[seen_face[b]]] = True
    grow[b[seen_face[a]]] = True
    seen_face = grow
    if not seen_face.any():
        seen_face[:] = True
    sub = faces[seen_face]
    make = uv_atlas if options.charts == "xatlas" else box_atlas
    vmap, afaces, uv, (w, h0), texel = make(vertices, sub, texel_mm, options.max_texture_px,
                                            options.padding_px)
    hidden = faces[~seen_face]
    # the strip under the charts: one texel per unseen face (rows of w), padded
    pad = options.padding_px
    strip = 2 * pad + max(1, -(-len(hidden) // w))
    h = h0 + strip
    uv = np.stack([uv[:, 0], 1.0 - (1.0 - uv[:, 1]) * h0 / h], axis=1)
    fid, pts = texel_surface(vertices[vmap], afaces, uv, (w, h))
    inside = fid >= 0
    colours, used, best = bake(vertices, sub, pts[inside], fid[inside], views, options,
                               occlusion)
    img = np.zeros((h, w, 3), np.float32)
    seen = np.zeros((h, w), bool)
    ok = np.isfinite(colours[:, 0])
    rr, cc = np.nonzero(inside)
    img[rr[ok], cc[ok]] = colours[ok]
    seen[rr[ok], cc[ok]] = True
    todo = inside & ~seen
    if fallback is not None and todo.any():
        from scipy.spatial import cKDTree

        dist, near = cKDTree(np.asarray(fallback[0], np.float64)).query(pts[todo],
                                                                         distance_upper_bound=5.0)
        got = np.isfinite(dist)
        tr, tc = np.nonzero(todo)
        img[tr[got], tc[got]] = np.asarray(fallback[1], np.float32)[near[got]]
        seen_or_fb = seen.copy()
        seen_or_fb[tr[got], tc[got]] = True
    else:
        seen_or_fb = seen
    filled, _ = _fill_unseen(img, seen_or_fb, inside, options.padding_px)
    filled[h0:] = UNSEEN_RGB
    k = np.arange(len(hidden))
    hrow, hcol = h0 + pad + k // w, k % w
    if fallback is not None and len(hidden):
        from scipy.spatial import cKDTree

        dist, near = cKDTree(np.asarray(fallback[0], np.float64)).query(
            vertices[hidden].mean(axis=1), distance_upper_bound=5.0)
        got = np.isfinite(dist)
        filled[hrow[got], hcol[got]] = np.asarray(fallback[1], np.float32)[near[got]]
    views_used = np.zeros((h, w), np.uint8)
    views_used[rr, cc] = used
    best_view = np.full((h, w), -1, np.int16)
    best_view[rr, cc] = best
    # the unseen faces: their own three vertices each, all at their texel's centre
    all_v = np.concatenate([vmap, hidden.ravel()])
    all_f = np.vstack([afaces, len(vmap) + np.arange(3 * len(hidden)).reshape(-1, 3)])
    huv = np.stack([(hcol + 0.5) / w, 1.0 - (hrow + 0.5) / h], axis=1)
    all_uv = np.vstack([uv, np.repeat(huv, 3, axis=0)])
    return dict(vertices=vertices[all_v], faces=all_f, uv=all_uv, source_vertex=all_v,
                image=np.clip(np.rint(filled), 0, 255).astype(np.uint8), seen=seen,
                inside=inside, views_used=views_used, best_view=best_view, texel_mm=texel,
                size=(w, h), unseen_faces=int((~seen_face).sum()))


def _fill_unseen(img, seen, inside, padding_px, reach_px=2):
    """Chart texels no view saw: within ``reach_px`` texels of a seen one, its colour (small
    gaps at occlusion edges and between views); farther, neutral grey (surface no camera saw,
    such as the part of a closed model underneath it). Then ``padding_px`` rings outside the
    charts."""
    import cv2

    out, have = img.copy(), seen.copy()
    todo = inside & ~have
    if todo.any() and have.any():
        # the nearest seen texel, by a distance transform on the texture plane
        dist, labels = cv2.distanceTransformWithLabels((~have).astype(np.uint8), cv2.DIST_L2, 5,
                                                       labelType=cv2.DIST_LABEL_PIXEL)
        rr, cc = np.nonzero(have)
        lut = np.zeros((labels.max() + 1, 3), np.float32)
        lut[labels[rr, cc]] = out[rr, cc]
        near = todo & (dist <= reach_px)
        out[near] = lut[labels[near]]
        have |= near
    out[inside & ~have] = UNSEEN_RGB
    have |= inside
    return dilate(out, have, padding_px)
