"""Triangulation: exact geometry on synthetic planes, Middlebury 2014 GT, stage I/O and errors."""

from __future__ import annotations

import logging
import re
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest

from tests.synthetic import plane_disparity, rotation, sgbm, textured_plane_pair, tilted_plane
from workflow.core import triangulate as T
from workflow.core.errors import InputError
from workflow.io.images import write_image, write_pfm
from workflow.io.mesh_io import ply_comment_value, read_ply
from workflow.core.camera import RectifiedGeometry
from workflow.io.rectified import write_geometry
from workflow.stages.project import CaptureConfig
from workflow.stages.base import StageContext

F_PX, B_MM = 1000.0, 100.0
W, H = 320, 240


def test_points_from_exact_disparity_lie_on_the_plane_at_1m():
    g = RectifiedGeometry(F_PX, W / 2 - 0.3, H / 2 + 0.2, W / 2 + 4.7, B_MM, (W, H))
    n, dist = tilted_plane()
    disp = plane_disparity(g, n, dist).astype(np.float32)  # stored as float32, like PFM
    cloud = T.points_from_disparity(disp, g)
    assert len(cloud) == W * H
    rms = np.sqrt(np.mean((cloud.points_mm @ n - dist) ** 2))
    # The bound; float32 rounding of d (~1e-7 relative) alone gives ~1e-4 mm at 1 m.
    assert rms < 0.1
    # Depth really is ~1 m: the plane passes through Z = 1000 mm on the optical axis.
    assert 700 < np.median(cloud.points_mm[:, 2]) < 1300


def test_back_projection_formula_and_pixel_order():
    g = RectifiedGeometry(800.0, 10.5, 7.25, 12.5, 60.0, (21, 15))
    rng = np.random.RandomState(1)
    disp = rng.uniform(5, 40, (15, 21)).astype(np.float32)
    disp[3, 4] = np.inf
    disp[5, 6] = -g.doffs_px - 1  # d + doffs <= 0: behind the camera, no point
    pts = T.organised_points(disp, g)
    r, c = 8, 13
    z = 800.0 * 60.0 / (float(disp[r, c]) + 2.0)
    # Independent evaluation of the same formula in float64: agreement to rounding.
    np.testing.assert_allclose(pts[r, c], [(c - 10.5) * z / 800, (r - 7.25) * z / 800, z],
                               rtol=1e-12)
    assert np.isnan(pts[3, 4]).all() and np.isnan(pts[5, 6]).all()
    cloud = T.points_from_disparity(disp, g)
    assert len(cloud) == disp.size - 2
    np.testing.assert_array_equal(cloud.points_mm, pts[cloud.pixel_rc[:, 0], cloud.pixel_rc[:, 1]])


def test_backproject_inverts_the_pinhole_projection():
    g = RectifiedGeometry(812.5, 300.25, 211.75, 309.0, 75.0, (640, 480))
    rng = np.random.RandomState(4)
    P = rng.uniform([-500, -400, 300], [500, 400, 3000], (50, 3))
    u = g.f_px * P[:, 0] / P[:, 2] + g.cx_px          # projection: the truth for the inverse
    v = g.f_px * P[:, 1] / P[:, 2] + g.cy_px
    # float64 round trip through a division and a multiplication: a few ulps of 3 m
    np.testing.assert_allclose(g.backproject(u, v, P[:, 2]), P, rtol=1e-12, atol=1e-9)
    # scalars and unit depth broadcast: the ray through the pixel, Z = 1
    ray = g.backproject(u[0], v[0], 1.0)
    assert ray.shape == (3,) and ray[2] == 1.0
    np.testing.assert_allclose(ray * P[0, 2], P[0], rtol=1e-12)


def test_read_points_round_trip_and_a_file_without_frame(tmp_path):
    from workflow.io.mesh_io import write_ply
    from workflow.io.points_io import read_points
    from workflow.io.points_io import ply_comments

    g = RectifiedGeometry(F_PX, W / 2, H / 2, W / 2, B_MM, (W, H))
    disp = np.full((H, W), 90.0, np.float32)
    disp[:, :7] = np.inf
    cloud = T.points_from_disparity(disp, g, frame="original")
    write_ply(tmp_path / "points.ply", cloud.points_mm.astype(np.float32), None,
              T.cloud_vertex_attributes(cloud), ply_comments("original", "cap"))
    back = read_points(tmp_path / "points.ply")
    assert back.frame == "original" and len(back) == len(cloud) == (W - 7) * H
    np.testing.assert_array_equal(back.pixel_rc, cloud.pixel_rc)
    # stored as float32: 1e-7 relative of ~1.1 m
    np.testing.assert_allclose(back.points_mm, cloud.points_mm, atol=1e-3)
    write_ply(tmp_path / "bare.ply", cloud.points_mm.astype(np.float32), None, {},
              ("units: mm",))
    with pytest.raises(InputError, match="no 'frame: rectified|original' header") as exc:
        read_points(tmp_path / "bare.ply")
    assert "\n" not in str(exc.value) and "bare.ply" in str(exc.value)


def test_original_frame_is_the_rectified_frame_rotated_by_R1():
    R1 = rotation([0.2, 1, 0.1], 7)
    g = RectifiedGeometry(F_PX, W / 2, H / 2, W / 2, B_MM, (W, H), R1)
    n, dist = tilted_plane()
    disp = plane_disparity(g, n, dist).astype(np.float32)
    rect = T.points_from_disparity(disp, g)
    orig = T.points_from_disparity(disp, g, frame="original")
    # X_orig = R1.T X_rect (column vectors), to float64 rounding.
    np.testing.assert_allclose(orig.points_mm, (R1.T @ rect.points_mm.T).T, atol=1e-9)
    np.testing.assert_allclose(T.to_rectified(orig.points_mm, g, "original"), rect.points_mm,
                               atol=1e-9)
    # The plane expressed in the original frame has the normal R1.T n.
    np.testing.assert_allclose(orig.points_mm @ (R1.T @ n), dist, atol=1e-3)
    with pytest.raises(ValueError, match="frame"):
        T.points_from_disparity(disp, g, frame="world")


def test_colours_sources_confidence_and_depth_cut():
    g = RectifiedGeometry(F_PX, 2.0, 1.5, 2.0, B_MM, (4, 3))
    z = np.array([[500, 800, 1000, 1200], [900, 1000, 1100, 1500], [1000, 1000, 1000, 1000.0]])
    disp = (F_PX * B_MM / z).astype(np.float32)
    source = np.array([[1, 2, 3, 1], [0, 1, 1, 1], [1, 1, 2, 1]], np.uint8)
    conf = np.linspace(0, 1, 12, dtype=np.float32).reshape(3, 4)
    bgr = np.zeros((3, 4, 3), np.uint8)
    bgr[..., 0], bgr[..., 1], bgr[..., 2] = 10, 20, 30  # B, G, R
    cloud = T.points_from_disparity(disp, g, left_bgr=bgr, source=source, confidence=conf,
                                    min_depth_mm=800, max_depth_mm=1200)
    keep = (source > 0) & (z >= 800 - 1e-6) & (z <= 1200 + 1e-6)
    assert len(cloud) == keep.sum() == 9
    rr, cc = cloud.pixel_rc.T
    np.testing.assert_array_equal(cloud.source, source[rr, cc])
    np.testing.assert_array_equal(cloud.confidence, conf[rr, cc])
    np.testing.assert_array_equal(cloud.colors, np.tile([30, 20, 10], (9, 1)))  # RGB
    with pytest.raises(ValueError, match="source is 2x3"):
        T.points_from_disparity(disp, g, source=source[:, :2])


def test_disparity_size_must_match_the_rectification():
    g = RectifiedGeometry(F_PX, 2.0, 1.5, 2.0, B_MM, (4, 3))
    with pytest.raises(ValueError, match=r"disparity is 5x3 \(WxH\) but the rectification is 4x3"):
        T.points_from_disparity(np.ones((3, 5), np.float32), g)


def test_outlier_filters_remove_isolated_points_only():
    g = RectifiedGeometry(F_PX, W / 2, H / 2, W / 2, B_MM, (W, H))
    n, dist = tilted_plane()
    disp = plane_disparity(g, n, dist).astype(np.float32)
    rng = np.random.RandomState(0)
    # 40 wild disparities: points 30-300 mm off the plane, isolated in space.
    rr, cc = rng.randint(10, H - 10, 40), rng.randint(10, W - 10, 40)
    disp[rr, cc] *= rng.choice([-1, 1], 40) * rng.uniform(0.03, 0.3, 40) + 1
    cloud = T.points_from_disparity(disp, g)
    off = np.abs(cloud.points_mm @ n - dist) > 10
    assert off.sum() == 40
    kept, removed = T.remove_outliers(cloud, statistical_neighbors=20, statistical_std_ratio=3.0)
    assert np.abs(kept.points_mm @ n - dist).max() < 10  # every wild point went
    # Border points have farther neighbours; the std-ratio 3 rule must keep them (< 0.5 % lost).
    assert removed["statistical"] - 40 < 0.005 * len(cloud)
    kept_r, removed_r = T.remove_outliers(cloud, statistical_neighbors=0, radius_mm=8.0,
                                          radius_min_points=4)
    assert removed_r["statistical"] == 0
    # Pixel spacing is ~1 mm at 1 m, so a plane point has dozens of neighbours within 8 mm.
    assert removed_r["radius"] == 40
    assert np.abs(kept_r.points_mm @ n - dist).max() < 10


def read_calib(path: Path) -> dict:
    """Independent Middlebury calib.txt parser (whitespace around '=' varies)."""
    out = {}
    for key, val in re.findall(r"^\s*(\w+)\s*=\s*(.+?)\s*$", path.read_text(), re.M):
        nums = [float(v) for v in re.findall(r"[-+]?[0-9.]+(?:[eE][-+]?\d+)?", val)]
        out[key] = np.array(nums).reshape(3, 3) if val.lstrip().startswith("[") else nums[0]
    return out


@pytest.mark.data
def test_middlebury_gt_reproduces_z_equals_fB_over_d_plus_doffs(shared_data):
    from workflow.io.images import read_pfm

    from workflow.io.middlebury_calib import read_middlebury_calib

    scenes = sorted((shared_data / "middlebury_2014_quarter").glob("*/calib.txt"))
    assert len(scenes) >= 7
    for calib_path in scenes:
        calib = read_calib(calib_path)  # independent parse for the expected values
        g = read_middlebury_calib(calib_path).geometry()  # what the rectify stage writes
        gt = read_pfm(calib_path.parent / "disp0GT.pfm")
        cloud = T.points_from_disparity(gt, g)
        assert len(cloud) == np.isfinite(gt).sum(), calib_path.parent.name
        r, c = cloud.pixel_rc.T
        d = gt[r, c].astype(np.float64)
        f, b, doffs = calib["cam0"][0, 0], calib["baseline"], calib["doffs"]
        z = b * f / (d + doffs)
        # Same formula in float64; only the order of operations (cx + doffs - cx) may differ,
        # so agreement to a few ulps: rtol 1e-12.
        np.testing.assert_allclose(cloud.points_mm[:, 2], z, rtol=1e-12, err_msg=str(calib_path))
        np.testing.assert_allclose(cloud.points_mm[:, 0], (c - calib["cam0"][0, 2]) * z / f,
                                   rtol=1e-12, atol=1e-9)
        np.testing.assert_allclose(cloud.points_mm[:, 1], (r - calib["cam0"][1, 2]) * z / f,
                                   rtol=1e-12, atol=1e-9)


def test_sgbm_plane_at_1m_rms():
    g = RectifiedGeometry(500.0, 160.0, 120.0, 160.0, B_MM, (W, H))
    n, dist = tilted_plane()
    left, right = textured_plane_pair(g, n, dist)
    disp = sgbm(left, right, 32, 32)
    # SGBM leaves the left min_disp + num_disp = 64 columns empty by design; the rest is dense.
    assert np.isfinite(disp[:, 64:]).mean() > 0.95
    # std ratio 2.0: the threshold this bound was measured with (the stage's default is 3.0)
    cloud, removed = T.remove_outliers(T.points_from_disparity(disp, g), statistical_std_ratio=2.0)
    # SGBM's garbage in the last image columns (~60 points, 30-600 mm off) goes to the filter.
    assert 0 < removed["statistical"] < 0.002 * len(cloud)
    err = cloud.points_mm @ n - dist
    # One disparity step is Z^2/(f B) = 20 mm here; SGBM's sub-pixel estimate on a clean
    # texture is good to ~0.15 px, i.e. ~3 mm RMS (2.8 measured); 4 mm fails a real regression.
    assert np.sqrt(np.mean(err ** 2)) < 4.0


# --- stage ---------------------------------------------------------------------------------

def stage_context(tmp_path: Path, disp_stage: str = "match", cap: str = "cap", **params):
    from workflow.stages import triangulate as stage

    inputs = {"rectify": tmp_path / "rectify", disp_stage: tmp_path / disp_stage}
    if disp_stage == "planefill":
        inputs["match"] = tmp_path / "match"
    for p in inputs.values():
        (p / cap).mkdir(parents=True, exist_ok=True)
    (tmp_path / "out").mkdir(exist_ok=True)
    project = SimpleNamespace(captures=(CaptureConfig(name=cap),))
    return StageContext(spec=stage.SPEC, project=project,
                        params=stage.SPEC.params(**params), inputs=inputs,
                        out=tmp_path / "out", log=logging.getLogger("test"), quiet=True)


def write_capture(tmp_path: Path, g: RectifiedGeometry, disp, cap="cap", planefill=False):
    rng = np.random.RandomState(3)
    h, w = disp.shape
    write_geometry(tmp_path / "rectify" / cap / "stereo.yaml", g)
    write_image(tmp_path / "rectify" / cap / "left.png",
                rng.randint(0, 255, (g.image_size[1], g.image_size[0], 3)).astype(np.uint8))
    dstage = "planefill" if planefill else "match"
    write_pfm(tmp_path / dstage / cap / "disparity.pfm", disp)
    write_pfm(tmp_path / "match" / cap / "confidence.pfm", np.full((h, w), 0.75, np.float32))
    if planefill:
        src = np.ones((h, w), np.uint8)
        src[:, : w // 4] = 2
        write_image(tmp_path / "planefill" / cap / "source.png", src)


def test_stage_writes_a_binary_ply_with_units_frame_source_and_confidence(tmp_path):
    import open3d as o3d

    g = RectifiedGeometry(F_PX, W / 2, H / 2, W / 2, B_MM, (W, H))
    n, dist = tilted_plane()
    disp = plane_disparity(g, n, dist).astype(np.float32)
    # No outlier filter: on a perfect plane it would only trim ~1 % border points.
    ctx = stage_context(tmp_path, "planefill", statistical_neighbors=0)
    write_capture(tmp_path, g, disp, planefill=True)
    ctx.spec.run(ctx)
    ply = tmp_path / "out" / "cap" / "points.ply"
    assert ply.read_bytes().startswith(b"ply\nformat binary_little_endian 1.0\n")
    v, faces, attrs, comments = read_ply(ply)
    assert faces is None and ply_comment_value(comments, "units") == "mm"
    assert ply_comment_value(comments, "frame") == "rectified"
    assert set(np.unique(attrs["source"])) == {1, 2}
    np.testing.assert_array_equal(attrs["confidence"], 0.75)
    # float32 storage: 1e-4 mm at 1 m; the plane itself is exact.
    assert np.abs(v @ n - dist).max() < 0.01
    assert len(o3d.io.read_point_cloud(str(ply)).points) == len(v) == W * H
    assert ctx.metrics["units"] == "mm" and ctx.metrics["captures"]["cap"]["points"] == W * H


def test_stage_rejects_a_disparity_of_the_wrong_size_in_one_line(tmp_path):
    g = RectifiedGeometry(F_PX, W / 2, H / 2, W / 2, B_MM, (W, H))
    ctx = stage_context(tmp_path)
    write_capture(tmp_path, g, np.ones((H // 2, W // 2), np.float32) * 50)
    with pytest.raises(InputError) as exc:
        ctx.spec.run(ctx)
    msg = str(exc.value)
    assert "\n" not in msg and "disparity.pfm" in msg
    assert f"disparity is {W // 2}x{H // 2} but the rectification is {W}x{H}" in msg
    assert "--from match" in msg


def test_stage_reports_a_missing_stereo_yaml_in_one_line(tmp_path):
    g = RectifiedGeometry(F_PX, W / 2, H / 2, W / 2, B_MM, (W, H))
    ctx = stage_context(tmp_path)
    write_capture(tmp_path, g, np.ones((H, W), np.float32) * 50)
    (tmp_path / "rectify" / "cap" / "stereo.yaml").unlink()
    with pytest.raises(InputError) as exc:
        ctx.spec.run(ctx)
    msg = str(exc.value)
    assert "\n" not in msg and "stereo.yaml" in msg and "rectif" in msg


def test_params_reject_an_empty_depth_range():
    from workflow.core.errors import ConfigError
    from workflow.core.options import params_from_mapping
    from workflow.core.triangulate import TriangulateOptions

    with pytest.raises(ConfigError, match="max_depth_mm: must be larger than min_depth_mm"):
        params_from_mapping(TriangulateOptions, {"min_depth_mm": 900, "max_depth_mm": 500},
                            key="stages.triangulate")
    with pytest.raises(ConfigError, match="did you mean 'frame'"):
        params_from_mapping(TriangulateOptions, {"frmae": "original"}, key="stages.triangulate")


def test_stage_takes_a_source_map_from_match_and_requires_one_from_planefill(tmp_path):
    g = RectifiedGeometry(F_PX, W / 2, H / 2, W / 2, B_MM, (W, H))
    disp = np.full((H, W), 80.0, np.float32)
    ctx = stage_context(tmp_path, statistical_neighbors=0)
    write_capture(tmp_path, g, disp)
    src = np.ones((H, W), np.uint8)
    src[:, :10] = 3  # the matcher's own scanline fill
    write_image(tmp_path / "match" / "cap" / "source.png", src)
    ctx.spec.run(ctx)
    _, _, attrs, _ = read_ply(tmp_path / "out" / "cap" / "points.ply")
    assert (attrs["source"] == 3).sum() == 10 * H and (attrs["source"] == 1).sum() == (W - 10) * H

    pf = tmp_path / "pf"
    ctx = stage_context(pf, "planefill")
    write_capture(pf, g, disp, planefill=True)
    (pf / "planefill" / "cap" / "source.png").unlink()
    with pytest.raises(InputError, match="planefill wrote no source.png") as exc:
        ctx.spec.run(ctx)
    assert "\n" not in str(exc.value)


def test_stage_with_fill_support_names_the_missing_plane_support_and_its_key(tmp_path):
    g = RectifiedGeometry(F_PX, W / 2, H / 2, W / 2, B_MM, (W, H))
    disp = np.full((H, W), 80.0, np.float32)
    ctx = stage_context(tmp_path, "planefill", fill_support=True)
    write_capture(tmp_path, g, disp, planefill=True)   # planefill wrote no plane_support.pfm
    with pytest.raises(InputError) as exc:
        ctx.spec.run(ctx)
    msg = str(exc.value)
    assert "\n" not in msg and "plane_support.pfm" in msg
    assert "stages.planefill.plane_support: true" in msg
    # without fill_support the file is not needed
    ok = tmp_path / "ok"
    ctx = stage_context(ok, "planefill", statistical_neighbors=0)
    write_capture(ok, g, disp, planefill=True)
    ctx.spec.run(ctx)
    assert (ok / "out" / "cap" / "points.ply").is_file()
