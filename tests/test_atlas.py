"""core.atlas: UV atlas and texture baking of a mesh from posed views.

Truth: two boxes with a known colour pattern painted on them (a function of the 3-D surface
point), photographed by ray casting from known poses; the baked texture is compared texel by
texel with the pattern at the texel's own surface point. The small box stands in front of the
large one for some views, so a bake without the occlusion test paints the large box with the
small box's colours.
"""

from __future__ import annotations

import numpy as np
import pytest

from workflow.core.atlas import TextureOptions, View, bake_texture, texel_size_mm

F_PX, W, H = 300.0, 320, 240
BOXES = [(np.array([0.0, 0.0, 25.0]), np.array([100.0, 60.0, 50.0])),   # (centre, edges) mm
         (np.array([0.0, -60.0, 15.0]), np.array([30.0, 30.0, 30.0]))]
PERIOD_MM = 24.0


def box_mesh():
    """Both boxes as one triangle mesh (outward winding) and the box index of each face."""
    corners = np.array([[i, j, k] for i in (-0.5, 0.5) for j in (-0.5, 0.5) for k in (-0.5, 0.5)])
    quads = [(0, 1, 3, 2), (4, 6, 7, 5), (0, 4, 5, 1), (2, 3, 7, 6), (0, 2, 6, 4), (1, 5, 7, 3)]
    verts, faces, owner = [], [], []
    for b, (c, e) in enumerate(BOXES):
        base = len(verts) * 8
        verts.append(c + corners * e)
        for a, b1, c1, d in quads:
            faces += [[base + a, base + b1, base + c1], [base + a, base + c1, base + d]]
            owner += [b, b]
    v = np.vstack(verts)
    f = np.array(faces)
    n = np.cross(v[f[:, 1]] - v[f[:, 0]], v[f[:, 2]] - v[f[:, 0]])
    out = np.einsum("ij,ij->i", n, v[f].mean(1) - np.array([BOXES[o][0] for o in owner]))
    f[out < 0] = f[out < 0][:, ::-1]                          # outward normals
    return v, f


def subdivide(v, f, times):
    """Each triangle into 4, ``times`` times (the boxes need more than 12 faces each to be a
    fair input for xatlas charts and for the face footprints)."""
    for _ in range(times):
        mids = {}
        def mid(a, b):
            key = (min(a, b), max(a, b))
            if key not in mids:
                mids[key] = len(v) + len(mids)
            return mids[key]
        nf = []
        for a, b, c in f:
            ab, bc, ca = mid(a, b), mid(b, c), mid(c, a)
            nf += [[a, ab, ca], [ab, b, bc], [ca, bc, c], [ab, bc, ca]]
        extra = np.array([(v[a] + v[b]) / 2 for a, b in mids])
        v, f = np.vstack([v, extra]), np.array(nf)
    return v, f


def pattern(p):
    """RGB (0..255) painted at surface points ``p`` (mm): smooth stripes along all three axes,
    red-green on the large box, blue on the small one."""
    s = np.sin(2 * np.pi * p / PERIOD_MM)
    small = np.all(np.abs(p - BOXES[1][0]) <= BOXES[1][1] / 2 + 1e-3, axis=1)
    rgb = np.stack([128 + 100 * s[:, 0], 128 + 100 * s[:, 1], 128 + 100 * s[:, 2]], axis=1)
    rgb[small] = np.stack([40 + 30 * s[small, 2], 40 + 0 * s[small, 0],
                           220 + 30 * s[small, 0]], axis=1)
    return rgb


def world_from_cam(azimuth_deg, distance_mm=380.0, elevation_deg=35.0):
    """Camera -> world pose on an orbit about (0, 0, 20) (tests/test_fuse.py's)."""
    from tests.test_fuse import world_from_cam as orbit
    return orbit(azimuth_deg, distance_mm, elevation_deg)


def photograph(v, f, T):
    """The view ``T`` (camera -> world) of the painted boxes: each pixel centre's ray hits the
    mesh, the pixel takes the pattern at the hit point (grey background)."""
    import open3d as o3d

    scene = o3d.t.geometry.RaycastingScene()
    scene.add_triangles(o3d.core.Tensor(v.astype(np.float32)),
                        o3d.core.Tensor(f.astype(np.uint32)))
    u, r = np.meshgrid(np.arange(W), np.arange(H))
    d = np.stack([(u - (W - 1) / 2) / F_PX, (r - (H - 1) / 2) / F_PX, np.ones((H, W))], -1)
    d = d @ T[:3, :3].T
    rays = np.concatenate([np.broadcast_to(T[:3, 3], d.shape), d], -1).astype(np.float32)
    t = scene.cast_rays(o3d.core.Tensor(rays))["t_hit"].numpy().astype(np.float64)
    img = np.full((H, W, 3), 90.0)
    hit = np.isfinite(t)
    img[hit] = pattern(T[:3, 3] + d[hit] * t[hit][:, None])
    return np.clip(np.rint(img), 0, 255).astype(np.uint8)


@pytest.fixture(scope="module")
def baked():
    v, f = subdivide(*box_mesh(), 2)
    views = []
    for az in (0, 60, 120, 180, 240, 300, 30):
        T = world_from_cam(az, elevation_deg=35.0 if az != 30 else 60.0)
        views.append(View(photograph(v, f, T), F_PX, (W - 1) / 2, (H - 1) / 2, T))
    opts = TextureOptions()
    texel = texel_size_mm(v, f, views, opts)
    return v, f, views, opts, texel, bake_texture(v, f, views, opts, texel)


def texel_points(res):
    """Surface point of every seen texel, from the atlas's own UVs (independent of the bake's
    internals: barycentric interpolation of the texel centre in its UV triangle)."""
    from workflow.core.atlas import texel_surface
    fid, pts = texel_surface(res["vertices"], res["faces"], res["uv"], res["size"])
    return pts


def test_texel_size_is_the_finest_pixel_footprint(baked):
    v, f, views, opts, texel, res = baked
    # the cameras are 380 mm from the target, the boxes' faces 300 to 440 mm from the nearest
    # camera: Z / f = 1.0 .. 1.5 mm per pixel
    assert 0.9 < texel < 1.5
    assert res["texel_mm"] == pytest.approx(texel)
    w, h = res["size"]
    assert max(w, h) <= opts.max_texture_px


def test_baked_texture_matches_the_painted_pattern(baked):
    v, f, views, opts, texel, res = baked
    pts = texel_points(res)
    seen = res["seen"]
    err = np.abs(res["image"][seen].astype(float) - pattern(pts[seen]))
    # the pattern changes by at most 100 * 2 pi / 24 = 26 levels per mm; a texel is ~1.2 mm and
    # each photograph pixel ~1.2 mm, so bilinear resampling twice blurs the stripes by a few
    # levels on average (and the pixels on the boxes' silhouettes mix in the background): the
    # mean absolute error stays below 6 levels of 255; a texel misplaced by one pixel gives
    # about 15, a transposed or mirrored projection 60 and more
    assert err.mean() < 6.0, err.mean()
    # nearly every texel of the faces a camera sees is textured: all but the two bottoms
    # (1/6 of each box's area, unseen from above) and the small box's occluded back
    assert seen.sum() / res["inside"].sum() > 0.7


def test_the_occlusion_test_keeps_the_small_box_off_the_large_one(baked):
    from workflow.core.atlas import bake, texel_surface

    v, f, views, opts, texel, res = baked
    fid, pts = texel_surface(res["vertices"], res["faces"], res["uv"], res["size"])
    seen = res["seen"]
    large = seen & (np.abs(pts[..., 1] - BOXES[0][0][1] + 30) < 1e-3)       # its -y face
    assert large.sum() > 500
    truth = pattern(pts[large])
    good = np.abs(res["image"][large].astype(float) - truth).mean()
    # the same texels baked without the occlusion test: the views from the front paint the
    # small box (blue) on the large box's front face, where it hides it
    blind, _, _ = bake(res["vertices"], res["faces"], pts[large], fid[large], views, opts,
                       occlusion=False)
    bad = np.abs(blind - truth).mean()
    assert good < 6.0 and bad > 2 * good, (good, bad)


def test_charts_are_padded_so_bilinear_lookups_stay_on_the_chart(baked):
    res = baked[-1]
    img, inside = res["image"], res["inside"]
    # one texel outside each chart: dilated colour, not black
    import cv2
    ring = cv2.dilate(inside.astype(np.uint8), np.ones((3, 3), np.uint8)).astype(bool) & ~inside
    assert ring.any() and img[ring].max(axis=1).min() > 0


def test_simplify_keeps_a_box_flat_and_its_corners_sharp():
    """Quadric clustering of a finely triangulated 160 x 110 x 80 mm box to 2 000 faces: the
    budget is kept, every vertex stays on the box's surface and the corners stay where they are
    (the merged vertex is placed where its triangles' planes meet)."""
    import pyvista as pv

    from workflow.core.atlas import simplify

    half = np.array([80.0, 55.0, 40.0])
    box = pv.Box(bounds=(-80, 80, -55, 55, -40, 40), level=60, quads=False).clean()
    v = np.asarray(box.points, np.float64)
    f = np.asarray(box.faces).reshape(-1, 4)[:, 1:]
    assert len(f) > 20000
    v2, f2 = simplify(v, f, 2000)
    assert 1000 <= len(f2) <= 2000
    # distance of each vertex to the box surface (inside: to the nearest face plane)
    q = np.abs(v2) - half
    dist = np.where(np.all(q <= 0, axis=1), -q.max(axis=1),
                    np.linalg.norm(np.maximum(q, 0), axis=1))
    # 1e-3 mm: float round-off of the clustering's quadric solve, far below the texel (0.6 mm)
    assert np.abs(dist).max() < 1e-3
    # the corners: the mesh's extent is the box's
    np.testing.assert_allclose(v2.max(axis=0), half, atol=1e-3)
    np.testing.assert_allclose(v2.min(axis=0), -half, atol=1e-3)
