"""Meshing: grid mesh depth-jump rule, clean-up, Poisson/BPA, decimation, file formats, stage."""

from __future__ import annotations

import logging
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest

from workflow.core import mesh as M
from workflow.core import triangulate as T
from workflow.core.errors import InputError
from workflow.io import mesh_io
from workflow.core.camera import RectifiedGeometry
from workflow.io.rectified import write_geometry
from workflow.stages.project import CaptureConfig
from workflow.stages.base import StageContext

F_PX, B_MM = 1000.0, 100.0


def geometry(w=64, h=48):
    return RectifiedGeometry(F_PX, w / 2 - 0.5, h / 2 - 0.5, w / 2 - 0.5, B_MM, (w, h))


def cloud_of_depth(z_mm, g, source=None):
    disp = (g.f_px * g.baseline_mm / np.asarray(z_mm, np.float64) - g.doffs_px)
    rng = np.random.RandomState(0)
    bgr = rng.randint(0, 255, disp.shape + (3,)).astype(np.uint8)
    return T.points_from_disparity(disp.astype(np.float32), g, left_bgr=bgr, source=source)


def test_grid_mesh_of_a_plane_is_complete_and_faces_the_camera():
    g = geometry()
    cloud = cloud_of_depth(np.full((48, 64), 1000.0), g)
    mesh = M.grid_mesh(cloud, g)
    assert len(mesh.faces) == 2 * 47 * 63
    t = mesh.vertices_mm[mesh.faces]
    normals = np.cross(t[:, 1] - t[:, 0], t[:, 2] - t[:, 0])
    assert (np.einsum("ij,ij->i", normals, -t.mean(axis=1)) > 0).all()  # towards the origin
    assert (mesh.face_areas_mm2() > 0).all()


def components(mesh):
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components

    f = mesh.faces
    e = np.concatenate([f[:, [0, 1]], f[:, [1, 2]]])
    n = len(mesh.vertices_mm)
    used = np.unique(f)
    lab = connected_components(coo_matrix((np.ones(len(e)), (e[:, 0], e[:, 1])), (n, n)),
                               directed=False)[1]
    return len(np.unique(lab[used]))


@pytest.mark.parametrize("k", [1.0, 3.0])
def test_depth_jump_threshold_scales_with_the_depth_resolution(k):
    g = geometry()
    z_far = 2000.0
    threshold = k * z_far ** 2 / (F_PX * B_MM) + 1.0  # k * 40 mm + 1 mm floor
    for jump, expect_parts in ((0.97 * threshold, 1), (1.03 * threshold, 2)):
        z = np.full((48, 64), z_far)
        z[:, :32] = z_far - jump  # a step edge between columns 31 and 32
        mesh = M.grid_mesh(cloud_of_depth(z, g), g, jump_k=k, jump_floor_mm=1.0)
        assert components(mesh) == expect_parts, (k, jump)
        if expect_parts == 2:
            zf = mesh.vertices_mm[mesh.faces][..., 2]
            assert (np.ptp(zf, axis=1) < 1e-6).all()  # no face bridges the two sides


def test_steeply_slanted_surface_stays_connected():
    g = geometry()
    rows, cols = np.mgrid[0:48, 0:64]
    # Z grows by tan(80 deg) * (Z / f) per column: an 80-degree slant, 5.7 mm per pixel at 1 m.
    z = 1000.0 * np.exp(np.tan(np.radians(80)) * cols / F_PX)
    mesh = M.grid_mesh(cloud_of_depth(z, g), g)
    assert len(mesh.faces) == 2 * 47 * 63


def test_missing_pixels_leave_holes_and_single_triangles():
    g = geometry(4, 3)
    z = np.full((3, 4), 1000.0)
    z[1, 1] = np.inf  # no disparity there (d = 0 -> inf depth -> no point)
    cloud = cloud_of_depth(z, g)
    assert len(cloud) == 11
    mesh = M.grid_mesh(cloud, g)
    # 6 quads, 4 touch the missing pixel and keep one triangle each (the other 3 corners).
    assert len(mesh.faces) == 2 * 2 + 4
    rc = cloud.pixel_rc[mesh.faces]  # (M, 3, 2)
    assert not ((rc[..., 0] == 1) & (rc[..., 1] == 1)).any()


def test_clean_mesh_removes_each_defect_and_keeps_attributes():
    g = geometry(12, 12)
    base = M.grid_mesh(cloud_of_depth(np.full((12, 12), 1000.0), g), g)
    n = len(base.vertices_mm)
    e0, e1 = base.vertices_mm[base.faces[10][:2]]
    v = np.vstack([base.vertices_mm,
                   [[500, 500, 1000], [501, 500, 1000], [500, 501, 1000],  # island: 1 face
                    (e0 + e1) / 2 - [0, 0, 0.1], [700, 700, 700],  # fin apex; unreferenced
                    [10, 0, 1000], [20, 0, 1000], [30, 0, 1000]]])  # collinear triple
    extra = np.array([[n, n + 1, n + 2],            # small component
                      [0, 0, 1],                    # repeated index
                      [n + 5, n + 6, n + 7],        # zero area
                      base.faces[0][::-1],          # duplicate (reversed order)
                      [base.faces[10][0], base.faces[10][1], n + 3]])  # third face on an edge
    src = np.r_[base.source, [2, 2, 2, 3, 3, 1, 1, 1]].astype(np.uint8)
    colors = np.vstack([base.colors, np.full((8, 3), 7, np.uint8)])
    mesh = M.Mesh(v, np.vstack([base.faces, extra]), colors, src)
    clean, removed = M.clean_mesh(mesh, min_component_faces=2)
    assert removed["degenerate"] == 2 and removed["duplicate"] == 1
    assert removed["non_manifold"] == 1 and removed["small_components"] == 1
    assert removed["vertices"] == 8  # island 3, fin apex, unreferenced, collinear 3
    assert len(clean.faces) == len(base.faces)
    np.testing.assert_array_equal(clean.vertices_mm, base.vertices_mm)
    np.testing.assert_array_equal(clean.colors, base.colors)
    np.testing.assert_array_equal(clean.source, base.source)
    # The fin is the smallest of three faces on its edge, so it is the one dropped.
    np.testing.assert_array_equal(np.sort(clean.faces, axis=1), np.sort(base.faces, axis=1))


def hemisphere_cloud(n_side=60, radius=200.0, z0=1000.0):
    """Points of a sphere cap facing the camera, sampled on a pixel grid (f = 1000 px)."""
    g = RectifiedGeometry(F_PX, n_side / 2, n_side / 2, n_side / 2, B_MM, (n_side, n_side))
    rows, cols = np.mgrid[0:n_side, 0:n_side]
    x, y = (cols - n_side / 2) * 5.0, (rows - n_side / 2) * 5.0  # a 5 mm grid
    inside = x ** 2 + y ** 2 < (0.9 * radius) ** 2
    z = np.where(inside, z0 - np.sqrt(np.clip(radius ** 2 - x ** 2 - y ** 2, 0, None)), np.nan)
    pts = np.stack([x, y, z], -1)[inside]
    src = np.where(x[inside] > 0, 2, 1).astype(np.uint8)
    cloud = T.PointCloud(pts, np.full((len(pts), 3), 200, np.uint8), src,
                         np.ones(len(pts), np.float32),
                         np.stack([rows[inside], cols[inside]], 1).astype(np.int32))
    return cloud, g, np.array([0, 0, z0]), radius


@pytest.mark.parametrize("method", ["poisson", "ball_pivoting"])
def test_open3d_surfaces_lie_on_the_sphere_and_carry_the_source(method):
    cloud, g, centre, radius = hemisphere_cloud()
    build = {"poisson": lambda: M.poisson_mesh(cloud, g, depth=6),
             "ball_pivoting": lambda: M.ball_pivoting_mesh(cloud, g)}[method]
    mesh, _ = M.clean_mesh(build(), min_component_faces=10)
    assert len(mesh.faces) > 0.5 * len(cloud)
    dist = np.abs(np.linalg.norm(mesh.vertices_mm - centre, axis=1) - radius)
    # BPA keeps the input points (exact); Poisson's depth-6 grid cell is ~8 mm here, its
    # iso-surface is within a fraction of a cell of the samples.
    assert np.median(dist) < (1e-6 if method == "ball_pivoting" else 2.0)
    assert set(np.unique(mesh.source)) == {1, 2}
    # the source of a vertex is that of the nearest input point: +x half is plane-filled (2)
    assert (mesh.source[mesh.vertices_mm[:, 0] > 20] == 2).all()


def test_decimation_reaches_the_target_and_keeps_the_shape():
    cloud, g, centre, radius = hemisphere_cloud()
    mesh, _ = M.clean_mesh(M.grid_mesh(cloud, g, jump_k=3.0, jump_floor_mm=5.0))
    small, _ = M.clean_mesh(M.decimate(mesh, 1000), min_component_faces=0)
    assert 900 <= len(small.faces) <= 1000
    dist = np.abs(np.linalg.norm(small.vertices_mm - centre, axis=1) - radius)
    # Quadric decimation moves vertices off the samples by a fraction of the 5 mm spacing.
    assert dist.max() < 5.0
    assert set(np.unique(small.source)) == {1, 2}


def test_ply_round_trip_keeps_custom_vertex_properties(tmp_path):
    rng = np.random.RandomState(0)
    v = rng.rand(50, 3).astype(np.float32) * 1000
    f = rng.randint(0, 50, (30, 3))
    attrs = {"red": rng.randint(0, 255, 50).astype(np.uint8),
             "source": rng.randint(0, 4, 50).astype(np.uint8),
             "confidence": rng.rand(50).astype(np.float32), "row": np.arange(50, dtype=np.int32)}
    path = mesh_io.write_ply(tmp_path / "m.ply", v, f, attrs, ("units: mm", "frame: rectified"))
    v2, f2, a2, comments = mesh_io.read_ply(path)
    np.testing.assert_array_equal(v2, v)
    np.testing.assert_array_equal(f2, f)
    for k in attrs:
        np.testing.assert_array_equal(a2[k], attrs[k])
        assert a2[k].dtype == attrs[k].dtype
    assert comments == ["units: mm", "frame: rectified"]


@pytest.mark.parametrize("ascii_", [False, True])
def test_read_ply_reads_open3d_files(tmp_path, ascii_):
    import open3d as o3d

    o3m = o3d.geometry.TriangleMesh.create_box(10, 20, 30)
    o3m.vertex_colors = o3d.utility.Vector3dVector(np.tile([1.0, 0.5, 0.0], (8, 1)))
    o3d.io.write_triangle_mesh(str(tmp_path / "b.ply"), o3m, write_ascii=ascii_)
    v, f, attrs, _ = mesh_io.read_ply(tmp_path / "b.ply")
    np.testing.assert_array_equal(v, np.asarray(o3m.vertices))  # open3d writes doubles
    np.testing.assert_array_equal(f, np.asarray(o3m.triangles))
    assert attrs["green"].dtype == np.uint8
    np.testing.assert_array_equal(attrs["green"], 128)  # open3d: round(0.5 * 255)


def test_read_ply_bad_file_is_one_line(tmp_path):
    (tmp_path / "x.ply").write_bytes(b"not a ply")
    with pytest.raises(InputError) as exc:
        mesh_io.read_ply(tmp_path / "x.ply")
    assert "\n" not in str(exc.value) and "x.ply" in str(exc.value)


# --- stage and file formats ------------------------------------------------------------------

def demo_capture(tmp_path: Path, cap="cap"):
    """Triangulate a box on a table (rendered depth; two depth jumps) with the real stage."""
    from workflow.io.images import write_image, write_pfm
    from workflow.stages import triangulate as tstage

    g = geometry(160, 120)
    z = np.full((120, 160), 1200.0)
    z[30:80, 40:110] = 1000.0  # box top 200 mm nearer
    src = np.ones(z.shape, np.uint8)
    src[30:80, 40:75] = 2
    disp = (F_PX * B_MM / z - g.doffs_px).astype(np.float32)
    for d in ("rectify", "planefill", "match", "tri", "out"):
        (tmp_path / d / cap).mkdir(parents=True)
    write_geometry(tmp_path / "rectify" / cap / "stereo.yaml", g)
    write_image(tmp_path / "rectify" / cap / "left.png",
                np.random.RandomState(0).randint(0, 255, (120, 160, 3)).astype(np.uint8))
    write_pfm(tmp_path / "planefill" / cap / "disparity.pfm", disp)
    write_image(tmp_path / "planefill" / cap / "source.png", src)
    project = SimpleNamespace(captures=(CaptureConfig(name=cap),))
    inputs = {"planefill": tmp_path / "planefill", "rectify": tmp_path / "rectify"}
    tctx = StageContext(tstage.SPEC, project, tstage.SPEC.params(statistical_neighbors=0),
                        inputs, tmp_path / "tri", logging.getLogger("t"), quiet=True)
    tstage.SPEC.run(tctx)
    return project, g, z


def mesh_stage(tmp_path, project, **params):
    from workflow.stages import mesh as mstage

    out = tmp_path / f"mesh_{len(list(tmp_path.glob('mesh_*')))}"
    out.mkdir()
    ctx = StageContext(mstage.SPEC, project, mstage.MeshParams(**params),
                       {"triangulate": tmp_path / "tri", "rectify": tmp_path / "rectify"}, out,
                       logging.getLogger("t"), quiet=True)
    mstage.SPEC.run(ctx)
    return ctx, out / "cap"


def test_mesh_stage_output_opens_in_open3d_and_pyvista_without_degenerate_faces(tmp_path):
    import open3d as o3d
    import pyvista as pv

    project, g, z = demo_capture(tmp_path)
    ctx, out = mesh_stage(tmp_path, project)
    v, f, attrs, comments = mesh_io.read_ply(out / "mesh.ply")
    assert mesh_io.ply_comment_value(comments, "units") == "mm"
    assert set(np.unique(attrs["source"])) == {1, 2}
    # two pieces (table with a hole, box top): faces = all quads minus those on the jump
    assert components(M.Mesh(v, f, np.zeros((len(v), 3), np.uint8), attrs["source"])) == 2
    o3m = o3d.io.read_triangle_mesh(str(out / "mesh.ply"))
    assert len(o3m.vertices) == len(v) and len(o3m.triangles) == len(f) > 0
    assert o3m.has_vertex_colors()
    tri = np.asarray(o3m.vertices)[np.asarray(o3m.triangles)]
    area = 0.5 * np.linalg.norm(np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]), axis=1)
    assert area.min() > 0.1  # a pixel-sized triangle at 1 m is ~0.5 mm^2; none is degenerate
    assert len(o3m.get_non_manifold_edges(allow_boundary_edges=True)) == 0
    pm = pv.read(out / "mesh.ply")
    assert pm.n_points == len(v) and pm.n_cells == len(f)
    assert (pm.compute_cell_sizes(length=False, volume=False)["Area"] > 0.1).all()
    for ext in ("obj", "stl", "glb"):
        o = o3d.io.read_triangle_mesh(str(out / f"mesh.{ext}"))
        assert len(o.triangles) == len(f), ext
        p = pv.read(out / f"mesh.{ext}")
        p = p.combine() if isinstance(p, pv.MultiBlock) else p
        assert p.n_cells == len(f), ext
    # GLB: metres, y up; the same triangles as mesh.ply
    glb = pv.read(out / "mesh.glb").combine()
    np.testing.assert_allclose(glb.points, mesh_io.camera_to_gltf(v), atol=1e-6)  # float32 m
    assert "_SOURCE" in glb.point_data
    # STL header text states units; OBJ's comment header too
    assert b"units mm" in (out / "mesh.stl").read_bytes()[:80]
    assert (out / "mesh.obj").read_text().startswith("# units: mm\n# frame: rectified\n")
    assert ctx.metrics["units"].startswith("mm") and ctx.metrics["frame"] == "rectified"


def test_mesh_stage_poisson_and_decimation(tmp_path):
    project, g, z = demo_capture(tmp_path)
    ctx, out = mesh_stage(tmp_path, project, method="poisson", poisson_depth=6,
                          formats=("ply",), target_faces=2000)
    v, f, attrs, _ = mesh_io.read_ply(out / "mesh.ply")
    assert 0 < len(f) <= 2000 and not (out / "mesh.obj").exists()
    assert ctx.metrics["captures"]["cap"]["faces"] == len(f)


def test_mesh_stage_needs_the_frame_comment(tmp_path):
    project, g, z = demo_capture(tmp_path)
    ply = tmp_path / "tri" / "cap" / "points.ply"
    v, _, attrs, _ = mesh_io.read_ply(ply)
    mesh_io.write_ply(ply, v, None, attrs, ("units: mm",))
    with pytest.raises(InputError) as exc:
        mesh_stage(tmp_path, project)
    assert "\n" not in str(exc.value) and "frame" in str(exc.value)


def test_grid_mesh_is_the_same_in_the_original_frame():
    import cv2

    R1 = cv2.Rodrigues(np.array([0.05, -0.1, 0.02]))[0]
    g = RectifiedGeometry(F_PX, 31.5, 23.5, 31.5, B_MM, (64, 48), R1)
    z = np.full((48, 64), 1500.0)
    z[:, 20:] = 1200.0
    disp = (F_PX * B_MM / z).astype(np.float32)
    rect = M.grid_mesh(T.points_from_disparity(disp, g), g)
    orig = M.grid_mesh(T.points_from_disparity(disp, g, frame="original"), g)
    # The jump rule works on rectified depth whatever the output frame: identical topology.
    np.testing.assert_array_equal(orig.faces, rect.faces)
    assert components(orig) == 2 and orig.frame == "original"


def test_mesh_stage_rejects_points_from_another_rectification(tmp_path):
    project, g, z = demo_capture(tmp_path)
    small = RectifiedGeometry(F_PX, 40.0, 30.0, 40.0, B_MM, (80, 60))
    write_geometry(tmp_path / "rectify" / "cap" / "stereo.yaml", small)
    with pytest.raises(InputError) as exc:
        mesh_stage(tmp_path, project)
    msg = str(exc.value)
    assert "\n" not in msg and "outside the 80x60 rectified image" in msg and "points.ply" in msg
