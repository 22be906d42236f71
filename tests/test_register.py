"""register: pycolmap SfM of rectified stereo captures into one metric frame.

Truth: a box and a sphere on a textured floor rendered by workflow.synth through ideal rectified
pairs from known poses around the objects (small images, so the test stays fast).
"""

from __future__ import annotations

import json

import numpy as np
import pytest

from workflow.core.camera import RectifiedGeometry
from workflow.core.register import colmap_pinhole_params, similarity_fit
from workflow.io.images import write_image

F_PX, B_MM, SIZE = 320.0, 60.0, (320, 240)


def turntable_world(unrelated: bool = False):
    """World scene (mm, z up, floor z = 0); ``unrelated``: a floor of another texture only."""
    from workflow.synth import Box, Cardboard, Light, Noise, Rect, Scene, Speckle3D, Sphere

    light = Light((-0.4, -0.7, 1.0), ambient=0.4, diffuse=0.7, shadows=False)
    if unrelated:
        return Scene([Rect([0, 0, 0.0], [1, 0, 0], [0, 1, 0], (3000, 3000),
                           Noise((0.1, 0.3, 0.1), (0.6, 0.9, 0.5), 6.0, seed=9))], light)

    c, s = np.cos(np.radians(20)), np.sin(np.radians(20))
    yaw = np.array([[c, -s, 0], [s, c, 0], [0, 0, 1.0]])
    return Scene([Rect([0, 0, 0.0], [1, 0, 0], [0, 1, 0], (3000, 3000),
                       Noise((0.3, 0.25, 0.2), (0.85, 0.75, 0.6), 8.0, seed=3)),
                  Box([-60, -10, 40.0], (120, 90, 80), [Cardboard(seed=k) for k in range(6)],
                      yaw, "box"),
                  Sphere([80, 30, 40.0], 40.0, Speckle3D(seed=4), "sphere")], light)


def left_from_world(azimuth_deg: float, distance_mm: float = 480.0, elevation_deg: float = 35.0,
                    target=(0.0, 0.0, 40.0)) -> np.ndarray:
    """4x4 pose ``x_left = T @ x_world`` of a camera on an orbit, looking at ``target``."""
    az, el = np.radians(azimuth_deg), np.radians(elevation_deg)
    target = np.asarray(target)
    pos = target + distance_mm * np.array([np.cos(el) * np.sin(az), -np.cos(el) * np.cos(az),
                                           np.sin(el)])
    z = (target - pos) / np.linalg.norm(target - pos)
    x = np.cross(z, [0, 0, 1.0])
    x /= np.linalg.norm(x)
    R = np.stack([x, np.cross(z, x), z])
    T = np.eye(4)
    T[:3, :3], T[:3, 3] = R, -R @ pos
    return T


def render_captures(folder, azimuths, unrelated=()):
    """Render rectified pairs as the rectify stage writes them (left/right.png, stereo.yaml) and
    the synth truth (objects.json: world_from_left); return ({name: left_from_world}, pairs)."""
    from workflow.io.atomic import atomic_write_json
    from workflow.io.rectified import write_geometry
    from workflow.synth import render_rectified_pair

    geom = RectifiedGeometry(F_PX, (SIZE[0] - 1) / 2, (SIZE[1] - 1) / 2, (SIZE[0] - 1) / 2,
                             B_MM, SIZE)
    poses, pairs = {}, {}
    for k, az in enumerate(azimuths):
        name = f"u{k}" if k in unrelated else f"c{k}"
        T = left_from_world(az, elevation_deg=60.0 if k in unrelated else 35.0)
        scene = turntable_world(unrelated=k in unrelated).transformed(T[:3, :3], T[:3, 3])
        pair = render_rectified_pair(scene, F_PX, B_MM, SIZE, supersample=1, noise_sigma=1.0,
                                     seed=k)
        d = folder / "rectify" / name
        write_image(d / "left.png", pair.left)
        write_image(d / "right.png", pair.right)
        write_geometry(d / "stereo.yaml", geom)
        atomic_write_json(folder / "synth" / name / "truth" / "objects.json",
                          {"world_from_left": np.linalg.inv(T).tolist()})
        poses[name], pairs[name] = T, pair
    return poses, pairs


def stage_context(stage, folder, names, inputs, **params):
    """A StageContext as the runner makes it: empty ctx.out, inputs = upstream folders."""
    import logging
    from types import SimpleNamespace

    from workflow.stages.base import StageContext
    from workflow.stages.project import CaptureConfig

    project = SimpleNamespace(path=folder / "project.yaml",
                              captures=tuple(CaptureConfig(n) for n in names))
    out = folder / stage.SPEC.name
    out.mkdir()
    return StageContext(stage.SPEC, project, stage.SPEC.params(**params), inputs, out,
                        logging.getLogger("test"), quiet=True)


@pytest.fixture(scope="module")
def registered(tmp_path_factory):
    """The register stage on five captures around the objects and one of a floor elsewhere."""
    from workflow.stages import register

    tmp = tmp_path_factory.mktemp("register")
    poses, pairs = render_captures(tmp, [0, 60, 120, 180, 240, 300], unrelated=(5,))
    ctx = stage_context(register, tmp, list(poses), {"rectify": tmp / "rectify",
                                                     "synth": tmp / "synth"},
                        max_features=2000)
    register.SPEC.run(ctx)
    result = json.loads((ctx.out / "registration.json").read_text())
    return result, ctx, poses, pairs, tmp


def test_colmap_principal_point_moves_half_a_pixel():
    # COLMAP's documented example: an 800x600 image has its centre at (400, 300); OpenCV
    # puts that same point at (399.5, 299.5).
    assert colmap_pinhole_params(500.0, 399.5, 299.5) == [500.0, 500.0, 400.0, 300.0]


def test_feature_mask_blanks_the_black_border_and_a_margin_beyond_it():
    from workflow.core.register import feature_mask

    img = np.full((60, 80, 3), 90, np.uint8)
    img[:, :10] = 0                                   # rectification's black border
    img[50:] = 0
    mask = feature_mask(img, border_px=6)
    # a pixel keeps features only when every pixel within 6 (Chebyshev distance) is image
    cols = np.flatnonzero(mask[20] == 255)
    rows = np.flatnonzero(mask[:, 40] == 255)
    assert (cols.min(), cols.max()) == (16, 79) and (rows.min(), rows.max()) == (0, 43)
    assert set(np.unique(mask)) == {0, 255}


class _Model:
    """The three numbers best_model reads of a pycolmap.Reconstruction."""

    def __init__(self, frames, points, error):
        self.frames, self.points, self.error = frames, points, error

    def num_reg_frames(self):
        return self.frames

    def num_points3D(self):
        return self.points

    def compute_mean_reprojection_error(self):
        return self.error


def test_best_model_registers_most_then_explains_best():
    from workflow.io.colmap_workspace import best_model

    assert best_model([]) is None
    few = _Model(4, 900, 0.10)          # lowest error, but a frame short: never kept
    worse = _Model(5, 800, 0.19)
    best = _Model(5, 760, 0.14)
    assert best_model([few, worse, best]) is best
    # equal error (to 1e-6 px): the model with more points
    twin = _Model(5, 770, 0.14 + 1e-8)
    assert best_model([best, twin]) is twin


def test_similarity_fit_recovers_a_known_transform():
    rng = np.random.RandomState(3)
    src = rng.uniform(-100, 100, (20, 3))
    q, _ = np.linalg.qr(rng.normal(size=(3, 3)))
    R = q * np.sign(np.linalg.det(q))
    dst = 1.37 * src @ R.T + [5.0, -2.0, 40.0]
    s, R_est, t = similarity_fit(src, dst)
    # exact data: only floating-point error remains
    np.testing.assert_allclose([s], [1.37], rtol=1e-12)
    np.testing.assert_allclose(R_est, R, atol=1e-12)
    np.testing.assert_allclose(t, [5.0, -2.0, 40.0], atol=1e-9)


@pytest.mark.slow
def test_unrelated_capture_fails_in_one_warning_and_the_rest_register(registered):
    result, ctx, _, _, _ = registered
    assert result["failed"] == ["u5"]
    assert result["reference"] == "c0"
    assert [c["registered"] for c in result["captures"].values()] == [True] * 5 + [False]
    # one warning line, naming the capture that failed
    assert len(ctx.warnings) == 1 and "u5" in ctx.warnings[0] and "c1" not in ctx.warnings[0]
    assert (ctx.out / "sparse.ply").is_file() and not (ctx.out / "_colmap").exists()


@pytest.mark.slow
def test_registration_is_metric_and_matches_the_true_poses(registered):
    result, _, poses, _, _ = registered
    ok = {n: c for n, c in result["captures"].items() if c["registered"]}
    # common frame = left camera of c0: the true pose of capture k there is c0 <- world <- k
    true = {n: poses["c0"] @ np.linalg.inv(poses[n]) for n in ok}
    est_c = np.array([np.array(c["common_from_rect"])[:3, 3] for c in ok.values()])
    true_c = np.array([true[n][:3, 3] for n in ok])
    s, R, t = similarity_fit(est_c, true_c)
    # 320x240 images, f = 320 px, B = 60 mm at ~0.5 m: disparities ~40 px, so 0.1 px of
    # feature noise is 0.25 % in depth per point; thousands of points average it to below 0.3 %
    assert abs(s - 1) < 3e-3, s
    # the stage's own truth check finds the same: metric scale to the same 0.3 %
    assert abs(result["truth"]["scale"] - 1) < 3e-3, result["truth"]
    # after the similarity, camera centres within 2 mm RMS (0.4 % of the 480 mm orbit radius).
    # One run of the mapper lands in one of several minima on this small orbit: seeds 0-3 gave
    # 3.0, 2.5, 0.4 and 9.9 mm (each fully converged); the default 4 starts keep the model with
    # the lowest reprojection error, measured 0.36 mm here and 0.4-1.2 mm at SIFT thresholds
    # 0.003-0.0067 (docs/multiview.md "Several starts of the mapper"), so 2 mm fails a single
    # start at seed 0 and leaves the kept model's spread room
    res = true_c - (s * est_c @ R.T + t)
    assert np.sqrt((res ** 2).sum(axis=1).mean()) < 2.0
    for c in ok.values():
        # the rig is fixed in the mapper, so the model baseline is the calibration's exactly
        np.testing.assert_allclose(c["baseline_model_mm"], B_MM, rtol=1e-9)
        # the right view re-posed alone (PnP on points other captures see): 2 % of 60 mm, since
        # one view's pose from ~100 points at 0.5 m is uncertain by about 1 mm along x
        assert c["baseline_check_mm"] is not None
        np.testing.assert_allclose(c["baseline_check_mm"], B_MM, rtol=0.02)
        # synthetic pinhole images: SIFT localises to a fraction of a pixel
        assert c["reprojection_error_px"] < 0.5


@pytest.mark.slow
def test_sift_peak_threshold_reaches_colmap(registered, tmp_path):
    """`peak_threshold` is COLMAP's SIFT detection threshold: a higher one detects fewer, so
    the same captures give fewer triangulated points (the option would otherwise do nothing)."""
    from workflow.stages import register

    result, _, poses, _, tmp = registered
    ctx = stage_context(register, tmp_path, list(poses), {"rectify": tmp / "rectify",
                                                          "synth": tmp / "synth"},
                        max_features=2000, peak_threshold=0.02)
    register.SPEC.run(ctx)
    high = json.loads((ctx.out / "registration.json").read_text())
    # 0.02 is three times COLMAP's default: far fewer features pass it, so no tolerance is
    # needed beyond "fewer"
    assert 0 < high["num_points3D"] < result["num_points3D"], (high["num_points3D"],
                                                                result["num_points3D"])


@pytest.mark.slow
def test_fuse_stage_makes_one_closed_mesh_without_the_failed_capture(registered):
    from workflow.core.fit.sphere import fit_sphere
    from workflow.core.fuse import is_closed
    from workflow.core.triangulate import cloud_vertex_attributes, points_from_disparity
    from workflow.io.images import write_pfm
    from workflow.io.mesh_io import read_ply, write_ply
    from workflow.io.points_io import ply_comments
    from workflow.io.rectified import read_geometry
    from workflow.stages import fuse

    result, _, poses, pairs, tmp = registered
    for name, pair in pairs.items():            # exact disparities stand in for match/triangulate
        geom = read_geometry(tmp / "rectify" / name / "stereo.yaml")
        write_pfm(tmp / "match" / name / "disparity.pfm", pair.disparity)
        cloud = points_from_disparity(pair.disparity, geom, left_bgr=pair.left)
        write_ply(tmp / "triangulate" / name / "points.ply", cloud.points_mm.astype(np.float32),
                  None, cloud_vertex_attributes(cloud), ply_comments("rectified", name))
    ctx = stage_context(fuse, tmp, list(pairs), {
        "register": tmp / "register", "triangulate": tmp / "triangulate",
        "match": tmp / "match", "rectify": tmp / "rectify"},
        voxel_mm=1.5, trunc_mm=4.5, roi_radius_mm=160.0, icp_voxel_mm=3.0, icp_rounds=2)
    fuse.SPEC.run(ctx)
    info = json.loads((ctx.out / "fuse.json").read_text())
    assert info["fused"] == ["c0", "c1", "c2", "c3", "c4"] and info["left_out"] == ["u5"]
    v, f, attrs, comments = read_ply(ctx.out / "mesh.ply")
    assert is_closed(f) and info["closed"]
    assert {"red", "green", "blue", "source"} <= set(attrs) and "capture: c0" in comments
    # the sphere (r = 40 mm at (80, 30, 40) in the world) in the common frame (c0's left camera)
    centre = (poses["c0"] @ [80.0, 30.0, 40.0, 1.0])[:3]
    near = v[np.linalg.norm(v - centre, axis=1) < 50]
    fit = fit_sphere(near, 1.0, radius_range=(30, 50))
    # 1.5 mm voxels and a registration good to ~1 mm at 0.5 m on 320x240 images: the diameter
    # within 1 % (0.8 mm), the centre within 2 mm
    np.testing.assert_allclose(2 * fit.radius, 80.0, rtol=0.01)
    np.testing.assert_allclose(fit.centre, centre, atol=2.0)


@pytest.mark.slow
def test_register_holds_an_orbit_to_one_turntable(registered):
    # the same five orbit captures (and the unrelated one) with motion: turntable. The model's
    # angles step by 60 deg within 0.5 deg, its axis is the world's z within 1 deg, and the
    # camera centres lie no further from the truth than COLMAP's free poses put them (after
    # the one similarity; measured: 0.36 mm free, 0.24 mm turntable at 0.5 m on these
    # 320 x 240 images); the unrelated capture stays out
    from workflow.stages import register

    free, _, poses, _, tmp = registered
    run = tmp / "turntable_register"
    run.mkdir()
    ctx = stage_context(register, run, list(poses), {"rectify": tmp / "rectify",
                                                     "synth": tmp / "synth"},
                        max_features=2000, motion="turntable")
    register.SPEC.run(ctx)
    held = json.loads((ctx.out / "registration.json").read_text())
    assert held["failed"] == ["u5"] and held["turntable"]["captures"] == ["c0", "c1", "c2",
                                                                         "c3", "c4"]
    steps = (np.diff(held["turntable"]["model"]["angles_deg"]) + 180.0) % 360.0 - 180.0
    np.testing.assert_allclose(np.abs(steps), 60.0, atol=0.5)
    up = poses["c0"][:3, :3] @ [0.0, 0.0, 1.0]    # the world's z in c0's frame
    axis = held["turntable"]["model"]["axis"]
    assert np.degrees(np.arccos(abs(float(np.dot(axis, up))))) < 1.0
    assert (held["truth"]["centre_rms_after_similarity_mm"]
            <= free["truth"]["centre_rms_after_similarity_mm"]), (held["truth"], free["truth"])
    assert held["turntable"]["rms_px"] < 1.0       # the adjustment's end: sub-pixel


@pytest.mark.slow
def test_fuse_stage_holds_an_orbit_to_one_turntable(registered):
    # the five captures lie on an orbit at 0, 60, ... 240 deg about the world's vertical: with
    # icp_motion turntable, fuse.json records one axis and the angles between them. The
    # registration is good to ~1 mm at 0.5 m on these 320x240 images (the fuse test above), so
    # the angles come within 0.5 deg of the 60 deg steps and the axis within 1 deg of the
    # world's z (measured: below 0.1 deg both). A registration with one capture 40 mm off its
    # circle is not a turntable: a one-line warning names it and the free ICP runs
    from workflow.core.triangulate import cloud_vertex_attributes, points_from_disparity
    from workflow.io.images import write_pfm
    from workflow.io.mesh_io import write_ply
    from workflow.io.points_io import ply_comments
    from workflow.io.rectified import read_geometry
    from workflow.stages import fuse

    _, _, poses, pairs, tmp = registered
    for name, pair in pairs.items():
        geom = read_geometry(tmp / "rectify" / name / "stereo.yaml")
        write_pfm(tmp / "match" / name / "disparity.pfm", pair.disparity)
        cloud = points_from_disparity(pair.disparity, geom, left_bgr=pair.left)
        write_ply(tmp / "triangulate" / name / "points.ply", cloud.points_mm.astype(np.float32),
                  None, cloud_vertex_attributes(cloud), ply_comments("rectified", name))
    def fused(folder, registration):
        folder.mkdir()
        ctx = stage_context(fuse, folder, list(pairs), {
            "register": registration, "triangulate": tmp / "triangulate",
            "match": tmp / "match", "rectify": tmp / "rectify"},
            voxel_mm=1.5, trunc_mm=4.5, roi_radius_mm=160.0, icp_voxel_mm=3.0, icp_rounds=10,
            icp_tolerance_mm=0.001, icp_motion="turntable")
        fuse.SPEC.run(ctx)
        return ctx

    ctx = fused(tmp / "turntable", tmp / "register")
    model = json.loads((ctx.out / "fuse.json").read_text())["turntable"]
    assert not ctx.warnings
    steps = (np.diff(model["angles_deg"]) + 180.0) % 360.0 - 180.0   # angles in (-180, 180]
    np.testing.assert_allclose(np.abs(steps), 60.0, atol=0.5)
    up = poses["c0"][:3, :3] @ [0.0, 0.0, 1.0]    # the world's z in c0's frame
    assert np.degrees(np.arccos(abs(float(np.dot(model["axis"], up))))) < 1.0

    reg = json.loads((tmp / "register" / "registration.json").read_text())
    reg["captures"]["c2"]["common_from_rect"][2][3] += 40.0
    (tmp / "off").mkdir()
    (tmp / "off" / "registration.json").write_text(json.dumps(reg))
    ctx = fused(tmp / "off_circle", tmp / "off")
    assert "turntable" not in json.loads((ctx.out / "fuse.json").read_text())
    # (the free ICP then refuses c2's 40 mm correction too: a second warning)
    assert ctx.warnings[0].startswith("icp_motion: turntable not used (c2 lies"), ctx.warnings


def test_unrelated_captures_opt_out_of_register_and_fuse(tmp_path):
    """stages.register.multiview: false -> two captures of unrelated scenes, no common model."""
    from workflow.pipeline.config import load_project
    from workflow.pipeline.runner import load_specs, resolve_order

    for name in ("a.png", "b.png"):
        (tmp_path / name).write_bytes(b"x")
    base = ("schema_version: 1\nname: t\ncaptures:\n  - {name: one, left: a.png, right: b.png}\n"
            "  - {name: two, left: b.png, right: a.png}\ncalibration: {calib_txt: c.txt}\n")
    (tmp_path / "c.txt").write_text("cam0=[100 0 50; 0 100 40; 0 0 1]\ncam1=[100 0 50; 0 100 40; "
                                    "0 0 1]\ndoffs=0\nbaseline=100\nwidth=100\nheight=80\n")
    names = {}
    for multiview in (True, False):
        p = tmp_path / f"p{multiview}.yaml"
        p.write_text(base + f"stages: {{register: {{multiview: {str(multiview).lower()}}}}}\n")
        names[multiview] = [i.spec.name for i in resolve_order(load_specs(), load_project(p))]
    assert "register" in names[True] and "fuse" in names[True]
    assert "register" not in names[False] and "fuse" not in names[False]
    assert "mesh" in names[False]  # each capture is still reconstructed on its own
