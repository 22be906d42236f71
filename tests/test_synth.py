"""The virtual rig (workflow.synth): agreement with OpenCV's camera model, pixel conventions,
exact truth, determinism, session and scene files, the synth stage."""

from __future__ import annotations

import dataclasses
import logging
import threading
from pathlib import Path
from types import SimpleNamespace

import cv2
import numpy as np
import pytest
import yaml

from tests.synthetic import small_rig_yaml
from workflow.core.errors import ConfigError
from workflow.io.images import read_pfm
from workflow.synth import (
    Board,
    Camera,
    GaussianSpot,
    Light,
    Rect,
    Scene,
    Solid,
    load_rig,
    mondrian_scene,
    render_rectified_pair,
    render_view,
    slanted_planes_scene,
)
from workflow.synth.scene import load_scene, render_capture
from workflow.synth.session import board_poses, ensure_session_images, render_session

REPO = Path(__file__).resolve().parents[1]
DEMO_RIG = REPO / "calib" / "demo-rig" / "rig.yaml"
DIST = (-0.16, 0.09, 0.0006, -0.0004, -0.02)

SMALL_RIG = small_rig_yaml(320, 240, 330.0, views=3)


def _small_project(tmp_path: Path) -> Path:
    """A scene file with the demo's objects, rendered through a 320 x 240 rig."""
    (tmp_path / "rig.yaml").write_text(SMALL_RIG)
    scene = yaml.safe_load((REPO / "projects" / "demo" / "scene.yaml").read_text())
    scene["rig"] = "rig.yaml"
    (tmp_path / "scene.yaml").write_text(yaml.safe_dump(scene))
    return tmp_path / "scene.yaml"


def test_undistortion_inverts_opencv_projection():
    K = np.array([[1010.0, 0, 515.3], [0, 1008.5, 380.8], [0, 0, 1]])
    cam = Camera(K, DIST, (1024, 768))
    rng = np.random.default_rng(0)
    uv = rng.uniform([-0.5, -0.5], [1023.5, 767.5], (5000, 2))
    x, y = cam.normalised(uv[:, 0], uv[:, 1])
    pts = np.stack([x, y, np.ones_like(x)], 1)
    proj, _ = cv2.projectPoints(pts, np.zeros(3), np.zeros(3), K, np.array(DIST))
    # 1e-6 px: the brief's requirement on the inverse; Newton stops at 1e-13 normalised units
    assert np.abs(proj[:, 0] - uv).max() < 1e-6


def _centroid(img: np.ndarray) -> np.ndarray:
    ys, xs = np.mgrid[0:img.shape[0], 0:img.shape[1]]
    return np.array([(img * xs).sum(), (img * ys).sum()]) / img.sum()


@pytest.mark.parametrize("dist", [(0, 0, 0, 0, 0), DIST])
def test_pixel_centres_are_integer_coordinates(dist):
    """A smooth spot's intensity centroid lands on its projected centre (OpenCV convention)."""
    K = np.array([[800.0, 0, 60.0], [0, 800.0, 50.0], [0, 0, 1]])
    cam = Camera(K, dist, (128, 100))
    centre = np.array([3.03, -1.71, 1000.0])  # projects to about (62.4, 48.6)
    spot = Rect.facing(centre, [0, 0, -1], (40, 40), GaussianSpot(sigma_mm=2.5))
    light = Light((0, 0, -1), ambient=1.0, diffuse=0.0, shadows=False)
    view = render_view(Scene([spot], light, background=(0, 0, 0)), cam, supersample=1)
    expect, _ = cv2.projectPoints(centre[None], np.zeros(3), np.zeros(3), K, np.array(dist, float))
    # sigma = 2 px, the spot is sampled at pixel centres: the centroid is exact to ~1e-4 px
    # (tails cut at 8 sigma; distortion bends the spot by < 1e-3 px over its width); a half-pixel
    # convention error would show as 0.5 px
    assert np.abs(_centroid(view.radiance[..., 0]) - expect.ravel()).max() < 0.005


def test_sharp_square_is_box_filtered_around_its_projection():
    """Edge pixels average n x n samples at offsets in (-0.5, 0.5): a sharp square's coverage
    centroid is its projected centre."""
    K = np.array([[800.0, 0, 60.0], [0, 800.0, 50.0], [0, 0, 1]])
    cam = Camera(K, size=(128, 100))
    centre = np.array([3.03, -1.71, 1000.0])
    sq = Rect.facing(centre, [0, 0, -1], (9.1, 7.3), Solid((1.0, 1.0, 1.0)))
    light = Light((0, 0, -1), ambient=1.0, diffuse=0.0, shadows=False)
    view = render_view(Scene([sq], light, background=(0, 0, 0)), cam, supersample=8)
    cov = view.radiance[..., 0]
    # coverage is exact to 1/8 px per edge position, so the centroid to < 1/16 px; the projected
    # area is 7.28 x 5.84 px
    assert np.abs(_centroid(cov) - [62.424, 48.632]).max() < 1.0 / 16
    assert abs(cov.sum() - 9.1 * 7.3 * 0.64) < 0.5


def _detect(img: np.ndarray, pattern: tuple) -> np.ndarray | None:
    grey = cv2.cvtColor(img, cv2.COLOR_BGR2GRAY)
    ok, corners = cv2.findChessboardCorners(grey, pattern)
    if not ok:
        return None
    corners = cv2.cornerSubPix(grey, corners, (5, 5), (-1, -1),
                               (cv2.TERM_CRITERIA_EPS + cv2.TERM_CRITERIA_MAX_ITER, 100, 1e-4))
    return corners.reshape(-1, 2)


@pytest.mark.slow
def test_board_corners_agree_with_projectpoints(tmp_path, capsys):
    """Must show: corners detected in rendered board views vs cv2.projectPoints of the true
    board corners through the true demo rig (first 4 of the 20 session views, both cameras)."""
    rig = load_rig(DEMO_RIG)
    rig = dataclasses.replace(rig, session=dataclasses.replace(rig.session, views=4))
    board = Board(margin_mm=rig.session.margin_mm)
    views = render_session(rig, board, tmp_path, workers=1)
    objp = board.object_points()
    errors = []
    for v in views:
        for side, K, D in (("left", rig.K1, rig.D1), ("right", rig.K2, rig.D2)):
            img = cv2.imread(str(tmp_path / f"{side}_{v['view']:02d}.png"))
            found = _detect(img, board.inner_corners)
            assert found is not None, f"board not found in {side}_{v['view']:02d}"
            proj, _ = cv2.projectPoints(objp, np.array(v[side]["rvec"]),
                                        np.array(v[side]["tvec"]), K, D)
            proj = proj.reshape(-1, 2)
            d = np.linalg.norm(found[:, None] - proj[None], axis=2)
            assert len(set(d.argmin(1))) == len(objp)  # one-to-one (order may be reversed)
            errors.append(d.min(1))
    errors = np.concatenate(errors)
    with capsys.disabled():
        print(f"\n  board corners: median {np.median(errors):.4f} px, "
              f"max {errors.max():.4f} px over {len(errors)} corners")
    # the acceptance limit; with the rig's 0.7 px optical blur, noise sigma 1.2 grey
    # levels and 4x4 edge supersampling ~0.03 px is typical (cornerSubPix's own pixel-locking
    # error on unblurred edges is ~0.05 px)
    assert np.median(errors) < 0.1
    assert errors.max() < 0.2  # no corner grossly off (a misplaced corner would be > 0.5 px)


def test_board_poses_keep_the_board_inside_both_images():
    rig = load_rig(DEMO_RIG)
    board = Board(margin_mm=rig.session.margin_mm)
    poses = board_poses(rig, board)
    assert len(poses) == rig.session.views >= 15
    left, right = rig.cameras()
    w, h = rig.image_size
    nx, ny = board.inner_corners
    sq, m = board.square_mm, board.margin_mm
    outline = np.array([[-sq - m, -sq - m, 0], [nx * sq + m, -sq - m, 0],
                        [nx * sq + m, ny * sq + m, 0], [-sq - m, ny * sq + m, 0]])
    tilts, centres = [], []
    for R, t in poses:
        for cam in (left, right):
            uv = cam.project(outline @ R.T + t)
            assert (uv >= 0).all() and (uv[:, 0] < w).all() and (uv[:, 1] < h).all()
        tilts.append(np.degrees(np.arccos(abs(R[2, 2]))))
        centres.append(left.project((R @ [nx * sq / 2, ny * sq / 2, 0] + t)[None])[0])
    centres = np.array(centres)
    assert max(tilts) > 30  # tilted views (the issue asks for tilts; max_tilt_deg is 40)
    # the board centres spread over the image: at least 40 % of its width and height
    assert np.ptp(centres[:, 0]) > 0.4 * w and np.ptp(centres[:, 1]) > 0.4 * h


def test_session_images_rendered_once_and_deterministic(tmp_path):
    sess = tmp_path / "sess"
    sess.mkdir()
    (sess / "rig.yaml").write_text(SMALL_RIG)
    (sess / "session.yaml").write_text(
        "board: {inner_corners: [9, 6], square_mm: 25.0}\nleft: 'images/left_*.png'\n"
        "right: 'images/right_*.png'\nsynthetic: rig.yaml\n")
    # two concurrent callers: the lock makes one render and the other find the images
    threads = [threading.Thread(target=ensure_session_images, args=(sess,)) for _ in range(2)]
    for th in threads:
        th.start()
    for th in threads:
        th.join()
    names = sorted(p.name for p in (sess / "images").glob("*.png"))
    assert names == sorted(f"{s}_{k:02d}.png" for k in (1, 2, 3) for s in ("left", "right"))
    first = {n: (sess / "images" / n).read_bytes() for n in names}
    mtime = (sess / "images" / names[0]).stat().st_mtime_ns
    ensure_session_images(sess)  # complete: nothing is rendered again
    assert (sess / "images" / names[0]).stat().st_mtime_ns == mtime
    (sess / "images" / "right_02.png").unlink()  # one missing: all re-rendered, same bytes
    ensure_session_images(sess)
    assert {n: (sess / "images" / n).read_bytes() for n in names} == first
    fs = cv2.FileStorage(str(sess / "rig_true.yaml"), cv2.FILE_STORAGE_READ)
    rig = load_rig(sess / "rig.yaml")
    for key, val in (("K1", rig.K1), ("D1", rig.D1), ("K2", rig.K2), ("D2", rig.D2),
                     ("R", rig.R), ("T", rig.T)):
        np.testing.assert_allclose(fs.getNode(key).mat().ravel(), np.ravel(val), rtol=0, atol=1e-15)
    assert fs.getNode("image_size").mat().ravel().tolist() == [320, 240]


@pytest.mark.slow
def test_capture_is_byte_identical_for_the_same_seed(tmp_path):
    scene = _small_project(tmp_path)
    a = render_capture(scene, tmp_path / "a")
    render_capture(scene, tmp_path / "b")
    files = sorted(p.relative_to(tmp_path / "a") for p in (tmp_path / "a").rglob("*")
                   if p.is_file())
    assert len(files) == 8
    for f in files:
        assert (tmp_path / "a" / f).read_bytes() == (tmp_path / "b" / f).read_bytes(), f
    data = yaml.safe_load(scene.read_text())
    data["seed"] = 12
    scene.write_text(yaml.safe_dump(data))
    render_capture(scene, tmp_path / "c")
    assert (tmp_path / "c" / "left.png").read_bytes() != (tmp_path / "a" / "left.png").read_bytes()
    assert {o["name"] for o in a["objects"]} >= {"box", "sphere", "ballbar", "plate"}


def test_depth_truth_lies_on_the_true_surfaces(tmp_path):
    """Back-projected truth depths fall on the true sphere, ball bar balls and floor."""
    scene = _small_project(tmp_path)
    meta = render_capture(scene, tmp_path / "cap")
    depth = read_pfm(tmp_path / "cap" / "truth" / "depth_left.pfm").astype(np.float64)
    labels = cv2.imread(str(tmp_path / "cap" / "truth" / "labels_left.png"), cv2.IMREAD_UNCHANGED)
    rig = load_rig(tmp_path / "rig.yaml")
    cam = Camera(rig.K1, rig.D1, rig.image_size)
    h, w = depth.shape
    v, u = np.mgrid[0:h, 0:w]
    x, y = cam.normalised(u.ravel().astype(float), v.ravel().astype(float))
    X = np.stack([x, y, np.ones_like(x)], 1) * depth.ravel()[:, None]
    objs = {o["name"]: o for o in meta["objects"]}
    sph = objs["sphere"]
    on = labels.ravel() == sph["label"]
    r = np.linalg.norm(X[on] - sph["center_mm"], axis=1)
    # depth is stored as float32 (7 digits at ~1000 mm: 1e-4 mm), the sphere is exact otherwise
    assert on.sum() > 50 and np.abs(r - sph["diameter_mm"] / 2).max() < 2e-3
    floor = labels.ravel() == 1
    n, off = np.array(meta["floor_plane"]["normal"]), meta["floor_plane"]["offset_mm"]
    assert floor.sum() > 1000 and np.abs(X[floor] @ n - off).max() < 2e-3
    bar = objs["ballbar"]
    assert abs(np.linalg.norm(np.subtract(*bar["centres_mm"])) - 300.0) < 1e-9
    box = objs["box"]
    assert sorted(box["edges_mm"]) == [100.0, 150.0, 200.0]
    x0, y0, x1, y1 = box["bbox_left_px"]
    assert (labels[y0:y1 + 1, x0:x1 + 1] == box["label"]).sum() == box["visible_px"]


def test_rectified_pair_has_exact_disparity():
    f, B = 500.0, 100.0
    pair = render_rectified_pair(slanted_planes_scene(seed=2), f, B, (320, 240))
    ok = np.isfinite(pair.disparity)
    np.testing.assert_allclose(pair.disparity[ok], f * B / pair.depth[ok], rtol=1e-6)
    h, w = pair.disparity.shape
    xs = (np.arange(w)[None, :] - np.where(ok, pair.disparity, 1e6)).astype(np.float32)
    ys = np.repeat(np.arange(h, dtype=np.float32)[:, None], w, 1)
    warped = cv2.remap(pair.right, xs, ys, cv2.INTER_LINEAR, borderValue=(0, 0, 0)).astype(float)
    diff = np.abs(warped - pair.left.astype(float)).max(axis=2)
    # interior pixels of one surface (same primitive in a 5x5 neighbourhood) and inside the
    # right image: the right view sampled at x - d reproduces the left view up to texture
    # interpolation (linear interpolation of a texture with ~2 px features)
    same = cv2.erode((pair.object_id + 1).astype(np.uint8), np.ones((5, 5))) == \
        cv2.dilate((pair.object_id + 1).astype(np.uint8), np.ones((5, 5)))
    inner = ok & same & (xs > 2) & (xs < w - 3)
    assert inner.mean() > 0.5 and np.median(diff[inner]) < 3.0
    # a wrong disparity by one pixel is clearly worse
    warped1 = cv2.remap(pair.right, xs - 1, ys, cv2.INTER_LINEAR).astype(float)
    assert np.median(np.abs(warped1 - pair.left).max(axis=2)[inner]) > 3 * np.median(diff[inner])


@pytest.mark.parametrize("kind", ["frontal", "slanted", "occluding", "gap"])
def test_mondrian_panels_are_solid_and_visible(kind):
    pair = render_rectified_pair(mondrian_scene(kind), 400.0, 100.0, (320, 240), supersample=2)
    ids = pair.object_id
    n = len(mondrian_scene(kind).primitives)
    for k in range(1, n):  # every panel (0 is the wall) is seen in the left view
        px = pair.left[(ids == k) & (cv2.erode((ids == k).astype(np.uint8), np.ones((3, 3))) > 0)]
        assert len(px) > 200, f"panel {k} hidden"
        assert np.ptp(px, axis=0).max() == 0  # untextured: one colour without noise
    if kind == "gap":  # the far panel appears between the two near ones on the centre row
        row = ids[120]
        assert (row[100:220] == 1).any() and (row[:100] == 2).any() and (row[220:] == 3).any()


def test_bad_files_raise_config_errors(tmp_path):
    (tmp_path / "rig.yaml").write_text(SMALL_RIG.replace("T_mm: [-110.0, 0.6, -1.2]",
                                                         "T_mm: [-110.0, 0.6]"))
    with pytest.raises(ConfigError, match="T_mm must be a list of 3 numbers"):
        load_rig(tmp_path / "rig.yaml")
    (tmp_path / "rig.yaml").write_text(SMALL_RIG)
    (tmp_path / "s.yaml").write_text(
        "rig: rig.yaml\nobjects: [{name: x, type: cube, at_mm: [0, 0]}]\n")
    with pytest.raises(ConfigError, match=r"objects\[0\]\.type: unknown object type 'cube'"):
        load_scene(tmp_path / "s.yaml")
    (tmp_path / "s.yaml").write_text("rig: rig.yaml\ncolour: red\n")
    with pytest.raises(ConfigError, match="unknown key"):
        load_scene(tmp_path / "s.yaml")


def test_scene_base_file_and_orbit_pose(tmp_path):
    scene = _small_project(tmp_path)
    (tmp_path / "side.yaml").write_text(
        "base: scene.yaml\ncamera: {look_at_mm: [0, 100, 60], distance_mm: 1150, azimuth_deg: 90}\n")
    a, b = load_scene(scene), load_scene(tmp_path / "side.yaml")
    assert len(a.world.primitives) == len(b.world.primitives)
    look = np.array([0, 100, 60.0])
    for spec, direction in ((a, [0, 1, 0]), (b, [-1, 0, 0])):  # optical axis seen from above
        z = spec.R_world[2]
        assert np.allclose(z[:2] / np.linalg.norm(z[:2]), direction[:2], atol=1e-12)
        centre = -spec.R_world.T @ spec.t_world
        assert abs(np.linalg.norm(centre - look) - 1150) < 1e-9
    assert tmp_path / "scene.yaml" in b.files and tmp_path / "rig.yaml" in b.files


def test_synth_stage_renders_every_synthetic_capture(tmp_path):
    from workflow.stages.base import StageContext
    from workflow.stages.project import CaptureConfig
    from workflow.stages.synth import SPEC

    scene = _small_project(tmp_path)
    project = SimpleNamespace(captures=(CaptureConfig("objects", synthetic=scene),
                                        CaptureConfig("real", left=scene, right=scene)))
    assert SPEC.applies(project)
    assert set(SPEC.files(project, None)) == {scene, tmp_path / "rig.yaml"}
    out = tmp_path / "out"
    ctx = StageContext(SPEC, project, None, {}, out, logging.getLogger("test"), quiet=True)
    SPEC.run(ctx)
    assert sorted(p.name for p in (out / "objects").iterdir()) == ["left.png", "right.png", "truth"]
    assert not (out / "real").exists()
    assert ctx.metrics["objects.objects"] == 7
    real_only = SimpleNamespace(captures=(CaptureConfig("real", left=scene, right=scene),))
    assert not SPEC.applies(real_only)
