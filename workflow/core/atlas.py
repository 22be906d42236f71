"""Texture atlas of a fused mesh, baked from the captures that see each texel best.

Steps (docs/texture.md):

1. :func:`simplify` the mesh to at most ``max_faces`` triangles (quadric error decimation: flat
   faces keep few large triangles; the texture carries the detail the triangles no longer do).
2. :func:`texel_size_mm`: the texture samples the surface about as finely as the captures do,
   the area-weighted median over faces of the finest pixel footprint ``Z / f`` (mm per pixel)
   among the views that face it, raised where the atlas would exceed ``max_texture_px``.
3. :func:`uv_atlas`: xatlas cuts the mesh into charts, flattens and packs them with
   ``padding_px`` texels between charts (vertices on chart seams are duplicated).
4. :func:`texel_surface`: the 3-D point and face of every texel centre inside a chart (the UV
   triangles ray-cast in the texture plane).
5. :func:`bake`: for each texel, every view that sees it (in the image, facing it, and not
   occluded: a ray from the point to the camera centre hits no other part of the mesh) gets a
   weight proportional to the image pixels it spends per mm^2 of surface, ``cos(theta) (f/Z)^2``;
   the ``blend_views`` best are blended, each with ``(w / w_best)^sharpness``, which varies
   continuously over the surface, so chart seams and the switch from one view to the next show
   no step. Colours are sampled bilinearly from the images. Chart texels no view saw take the
   colour of a seen texel within 8 texels, else :data:`UNSEEN_RGB`.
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
                           "to at most this many (quadric error; the texture carries the detail); "
                           "xatlas' time grows faster than linearly with it", min=100,
                           max=5_000_000)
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


def face_normals(vertices: np.ndarray, faces: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(unit normals (M, 3), areas (M,)) of the triangles (right-handed winding)."""
    tri = vertices[faces]
    n = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    norm = np.linalg.norm(n, axis=1)
    return n / np.maximum(norm, 1e-300)[:, None], norm / 2


def simplify(vertices: np.ndarray, faces: np.ndarray, max_faces: int):
    """The mesh decimated to at most ``max_faces`` triangles (open3d quadric decimation, which
    collapses the edges whose removal moves the surface least first); unchanged when smaller."""
    if len(faces) <= max_faces:
        return np.asarray(vertices, np.float64), np.asarray(faces, np.int64)
    import open3d as o3d

    mesh = o3d.geometry.TriangleMesh(o3d.utility.Vector3dVector(np.asarray(vertices, np.float64)),
                                     o3d.utility.Vector3iVector(np.asarray(faces, np.int32)))
    out = mesh.simplify_quadric_decimation(int(max_faces)).remove_unreferenced_vertices()
    out = out.remove_degenerate_triangles().remove_unreferenced_vertices()
    return np.asarray(out.vertices, np.float64), np.asarray(out.triangles, np.int64)


def texel_size_mm(vertices, faces, views, options: TextureOptions) -> float:
    """The finest pixel footprint ``Z / f`` (mm) among the views facing each face (in front of
    the camera, inside its image, normal within ``min_cos`` of the ray), as an area-weighted
    median over the faces some view faces. Occlusion is not tested (a lower bound of the
    footprint is what is wanted: the texture should not be coarser than the photographs)."""
    n, area = face_normals(vertices, faces)
    c = vertices[faces].mean(axis=1)
    best = np.full(len(faces), np.inf)
    for view in views:
        p = view.to_camera(c)
        h, w = view.image.shape[:2]
        with np.errstate(divide="ignore", invalid="ignore"):
            x = view.f_px * p[:, 0] / p[:, 2] + view.cx_px
            y = view.f_px * p[:, 1] / p[:, 2] + view.cy_px
        ray = view.centre - c
        cos = np.einsum("ij,ij->i", n, ray) / np.linalg.norm(ray, axis=1)
        ok = (p[:, 2] > 0) & (x >= 0) & (x <= w - 1) & (y >= 0) & (y <= h - 1) & (
            cos >= max(options.min_cos, 1e-3))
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
    bc = hit["primitive_uvs"].numpy().astype(np.float64)          # weights of corners 1 and 2
    tri = np.asarray(vertices, np.float64)[np.asarray(faces)[np.maximum(fid, 0)]]
    pts = (tri[..., 0, :] * (1 - bc[..., :1] - bc[..., 1:]) + tri[..., 1, :] * bc[..., :1]
           + tri[..., 2, :] * bc[..., 1:])
    pts[~ok] = np.nan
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
    start = points + options.occlusion_offset_mm * nrm
    for j, view in enumerate(views):
        p = view.to_camera(points)
        h, w = view.image.shape[:2]
        with np.errstate(divide="ignore", invalid="ignore"):
            x = view.f_px * p[:, 0] / p[:, 2] + view.cx_px
            y = view.f_px * p[:, 1] / p[:, 2] + view.cy_px
            ray = view.centre - points
            dist = np.linalg.norm(ray, axis=1)
            cos = np.einsum("ij,ij->i", nrm, ray) / dist
        ok = (p[:, 2] > 0) & (x >= 0) & (x <= w - 1) & (y >= 0) & (y <= h - 1) & (
            cos >= max(options.min_cos, 1e-6))
        idx = np.nonzero(ok)[0]
        if not len(idx):
            continue
        to_cam = ray[idx] - options.occlusion_offset_mm * nrm[idx]
        length = np.linalg.norm(to_cam, axis=1)
        rays = np.c_[start[idx], to_cam / length[:, None]].astype(np.float32)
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
                 occlusion: bool = True):
    """The textured mesh: ``dict(vertices, faces, uv, source_vertex, image (H, W, 3) uint8,
    filled (H, W) bool: texels a view saw, views_used (H, W) uint8, best_view (H, W) int16,
    texel_mm, size)`` of the (already simplified) mesh ``vertices``/``faces``."""
    vmap, afaces, uv, size, texel = uv_atlas(vertices, faces, texel_mm, options.max_texture_px,
                                             options.padding_px)
    fid, pts = texel_surface(vertices[vmap], afaces, uv, size)
    inside = fid >= 0
    colours, used, best = bake(vertices, faces, pts[inside], fid[inside], views, options,
                               occlusion)
    w, h = size
    img = np.zeros((h, w, 3), np.float32)
    seen = np.zeros((h, w), bool)
    ok = np.isfinite(colours[:, 0])
    rr, cc = np.nonzero(inside)
    img[rr[ok], cc[ok]] = colours[ok]
    seen[rr[ok], cc[ok]] = True
    # texels inside a chart that no view sees take the colour of the nearest seen texels
    filled, grown = _fill_unseen(img, seen, inside, options.padding_px)
    views_used = np.zeros((h, w), np.uint8)
    views_used[rr, cc] = used
    best_view = np.full((h, w), -1, np.int16)
    best_view[rr, cc] = best
    return dict(vertices=vertices[vmap], faces=afaces, uv=uv, source_vertex=vmap,
                image=np.clip(np.rint(filled), 0, 255).astype(np.uint8), seen=seen,
                inside=inside, views_used=views_used, best_view=best_view, texel_mm=texel,
                size=size)


def _fill_unseen(img, seen, inside, padding_px, reach_px=8):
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
