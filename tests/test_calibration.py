"""Checkerboard detection and stereo calibration: synthetic truth, real OpenCV set, bad input."""

from __future__ import annotations

import multiprocessing
import re
import shutil
from pathlib import Path

import cv2
import numpy as np
import pytest

from tests.tolerances import SYNTHETIC_RIG_RMS_PX
from workflow.core.calibrate import calibrate_stereo, coverage, quality_warnings, unusable
from workflow.core.checkerboard import board_points, detect_corners
from workflow.core.rectify import triangulate_corners
from workflow.core.errors import CalibrationError, InputError
from workflow.io.calibration_io import read_calibration, write_calibration
from workflow.core.calibrate import CalibrationOptions
from workflow.stages.calibrate import calibrate_session, summary

PATTERN = (9, 6)
SQUARE = 30.0


# --- a tiny exact board renderer (ray-plane intersection per sub-pixel, through K and D) ----------

def _rays(K, D, size, ss=2):
    """Undistorted normalised coordinates (x, y) of an ss x ss sub-pixel grid, float32 each.

    Inverts the 5-term distortion by fixed-point iteration (as cv2.undistortPoints does).
    """
    w, h = size
    off = (np.arange(ss) + 0.5) / ss - 0.5
    u = (np.arange(w)[:, None] + off[None]).ravel()
    v = (np.arange(h)[:, None] + off[None]).ravel()
    uu, vv = np.meshgrid(u, v)
    xd = ((uu.ravel() - K[0, 2]) / K[0, 0]).astype(np.float32)
    yd = ((vv.ravel() - K[1, 2]) / K[1, 1]).astype(np.float32)
    k1, k2, p1, p2, k3 = np.ravel(D)[:5]
    x, y = xd.copy(), yd.copy()
    for _ in range(12):  # contraction ~0.1 per step at these distortions: converged to 1e-9
        r2 = x * x + y * y
        radial = 1 + r2 * (k1 + r2 * (k2 + r2 * k3))
        x = (xd - (2 * p1 * x * y + p2 * (r2 + 2 * x * x))) / radial
        y = (yd - (p1 * (r2 + 2 * y * y) + 2 * p2 * x * y)) / radial
    return x, y


def _render(rays, size, R_b, t_b, ss=2, noise=1.0, seed=0):
    """Grey image of a board with pose X_cam = R_b @ X_board + t_b (mm), on a mid-grey wall."""
    w, h = size
    x, y = rays
    G = np.linalg.inv(np.column_stack([R_b[:, 0], R_b[:, 1], t_b])).astype(np.float32)
    den = G[2, 0] * x + G[2, 1] * y + G[2, 2]  # board plane point = G @ (x, y, 1), homogeneous
    bx = (G[0, 0] * x + G[0, 1] * y + G[0, 2]) / den
    by = (G[1, 0] * x + G[1, 1] * y + G[1, 2]) / den
    i = np.floor(bx / np.float32(SQUARE)).astype(np.int32)
    j = np.floor(by / np.float32(SQUARE)).astype(np.int32)
    cols, rows = PATTERN
    on_squares = (i >= -1) & (i <= cols - 1) & (j >= -1) & (j <= rows - 1)
    on_board = (i >= -2) & (i <= cols) & (j >= -2) & (j <= rows) & (den > 0)
    val = np.where(on_board, np.float32(235), np.float32(110))
    val[on_squares & ((i + j) % 2 == 0)] = 25
    img = val.reshape(h, ss, w, ss).mean(axis=(1, 3), dtype=np.float32)
    img += np.random.default_rng(seed).normal(0, noise, img.shape).astype(np.float32)
    return np.clip(np.rint(img), 0, 255).astype(np.uint8)


def _rot(rx, ry, rz):
    return cv2.Rodrigues(np.deg2rad(np.array([rx, ry, rz], float)))[0]


RIG = dict(K1=np.array([[640.0, 0, 322.5], [0, 641.0, 238.0], [0, 0, 1]]),
           D1=np.array([[-0.12, 0.05, 0.0005, -0.0003, 0.0]]),
           K2=np.array([[636.0, 0, 317.0], [0, 636.5, 243.5], [0, 0, 1]]),
           D2=np.array([[-0.10, 0.03, -0.0004, 0.0002, 0.0]]),
           R=_rot(0.4, -1.5, 0.3), T=np.array([-80.0, 0.6, 1.2]), size=(640, 480))


def _poses(n, seed=1):
    """Board poses filling the view at 450-750 mm, tilted up to 35 degrees."""
    rng = np.random.default_rng(seed)
    cols, rows = PATTERN
    centre = np.array([(cols - 1) * SQUARE / 2, (rows - 1) * SQUARE / 2, 0])
    for k in range(n):
        R_b = _rot(*rng.uniform(-35, 35, 2), rng.uniform(-20, 20))
        z = rng.uniform(450, 750)
        c = np.array([rng.uniform(-0.2, 0.2) * z, rng.uniform(-0.15, 0.15) * z, z])
        c[0] += 40  # centre the boards between the two cameras
        yield R_b, c - R_b @ centre


@pytest.fixture(scope="module")
def synthetic_views():
    """Stereo views of a 9x6 board rendered through RIG with their true corners; a frontal view."""
    size = RIG["size"]
    r1, r2 = _rays(RIG["K1"], RIG["D1"], size), _rays(RIG["K2"], RIG["D2"], size)
    obj = board_points(PATTERN, SQUARE).astype(np.float64)
    views = []
    for k, (R_b, t_b) in enumerate(_poses(10)):
        R_b2, t_b2 = RIG["R"] @ R_b, RIG["R"] @ t_b + RIG["T"]
        imgs = (_render(r1, size, R_b, t_b, seed=2 * k),
                _render(r2, size, R_b2, t_b2, seed=2 * k + 1))
        truth = [cv2.projectPoints(obj, cv2.Rodrigues(Rb)[0], tb, RIG[K], RIG[D])[0].reshape(-1, 2)
                 for Rb, tb, K, D in ((R_b, t_b, "K1", "D1"), (R_b2, t_b2, "K2", "D2"))]
        views.append((imgs, truth))
    frontal = _render(r1, size, np.eye(3), np.array([-100.0, -60.0, 500.0]))
    return views, frontal


def test_detected_corners_match_the_projected_truth(synthetic_views):
    errs = []
    for (left, right), truth in synthetic_views[0]:
        for img, t in zip((left, right), truth):
            d = detect_corners(img, PATTERN)
            assert d.accepted, d.reason
            errs.append(np.linalg.norm(d.corners - t, axis=1))
    errs = np.concatenate(errs)
    # sub-pixel detectors reach ~0.05 px on clean renders; 0.15 px mean / 0.6 px max leaves margin
    # for 1 grey-level noise and 2x2 supersampling, and still catches an ordering slip (>= 30 px)
    assert errs.mean() < 0.15 and errs.max() < 0.6


def test_corner_order_survives_a_180_degree_turn(synthetic_views):
    (img, _), _ = synthetic_views[0][0]
    a = detect_corners(img, PATTERN).corners
    b = detect_corners(np.ascontiguousarray(img[::-1, ::-1]), PATTERN).corners
    h, w = img.shape
    # the turned image's corner k, mapped back, is the same physical corner; 0.05 px = the
    # detector's repeatability on identical pixels (the symmetry is exact up to pixel centres)
    np.testing.assert_allclose(np.column_stack([w - 1 - b[:, 0], h - 1 - b[:, 1]]), a, atol=0.05)


def test_rejections_have_reasons(synthetic_views):
    img = synthetic_views[1]
    assert detect_corners(np.full_like(img, 128), PATTERN).reason == "board not found"
    blurred = cv2.GaussianBlur(img, (0, 0), 4.0)
    d = detect_corners(blurred, PATTERN)
    assert d.reason is not None and d.reason.startswith("blur: edge width"), d.reason
    corners = detect_corners(img, PATTERN).corners
    cut = img.copy()
    x_cut = int(corners[:, 0].max() - 0.5 * abs(corners[1, 0] - corners[0, 0]))  # drop a column
    cut[:, x_cut:] = 110
    d = detect_corners(cut, PATTERN)
    assert d.reason is not None and d.reason.startswith("partial board"), d.reason


def test_calibration_recovers_the_synthetic_rig(synthetic_views):
    left = [detect_corners(v[0][0], PATTERN).corners for v in synthetic_views[0]]
    right = [detect_corners(v[0][1], PATTERN).corners for v in synthetic_views[0]]
    names = [f"v{k:02d}" for k in range(len(left))]
    calib, rejected = calibrate_stereo(names, left, right, board_points(PATTERN, SQUARE),
                                       RIG["size"], CalibrationOptions())
    assert rejected == []
    # corners on 2x2-supersampled renders with 1 grey level of noise: 0.11 px measured; 0.2 px
    # still fails for a wrong corner order or a distortion model that does not fit
    assert calib.rms < SYNTHETIC_RIG_RMS_PX
    for K, Kt in ((calib.K1, RIG["K1"]), (calib.K2, RIG["K2"])):
        # 12 views at 450-750 mm pin the focal length to ~0.1 %: 0.3 % catches unit or model slips
        np.testing.assert_allclose(np.diag(K)[:2], np.diag(Kt)[:2], rtol=3e-3)
        np.testing.assert_allclose(K[:2, 2], Kt[:2, 2], atol=2.0)  # principal point: ~1 px std
    # baseline 80.04 mm: 0.3 % = 0.24 mm
    assert calib.baseline_mm == pytest.approx(np.linalg.norm(RIG["T"]), rel=3e-3)
    # std devs are reported and plausible (positive, below 1 % of fx)
    assert 0 < calib.std1["fx"] < 6.4


def test_outlier_view_is_rejected(synthetic_views):
    left = [detect_corners(v[0][0], PATTERN).corners for v in synthetic_views[0]]
    right = [detect_corners(v[0][1], PATTERN).corners for v in synthetic_views[0]]
    rng = np.random.default_rng(5)
    left[4] = left[4] + rng.normal(0, 2.0, left[4].shape).astype(np.float32)  # a moved board
    names = [f"v{k:02d}" for k in range(len(left))]
    calib, rejected = calibrate_stereo(names, left, right, board_points(PATTERN, SQUARE),
                                       RIG["size"], CalibrationOptions())
    assert [r.name for r in rejected] == ["v04"] and rejected[0].reason.startswith("outlier")
    assert "v04" not in calib.view_names and calib.rms < SYNTHETIC_RIG_RMS_PX


def test_recommendations_missed_are_warnings_with_the_option_to_change(synthetic_views):
    left = [detect_corners(v[0][0], PATTERN).corners for v in synthetic_views[0][:6]]
    right = [detect_corners(v[0][1], PATTERN).corners for v in synthetic_views[0][:6]]
    calib, _ = calibrate_stereo([str(k) for k in range(6)], left, right,
                                board_points(PATTERN, SQUARE), RIG["size"], CalibrationOptions())
    cov = (coverage(left, RIG["size"]), coverage(right, RIG["size"]))
    assert quality_warnings(calib, cov, CalibrationOptions()) == [] and unusable(calib) == []
    strict = CalibrationOptions(max_rms_px=0.01, min_views=8, min_coverage=0.99)
    warned = quality_warnings(calib, cov, strict)
    assert [p[0] for p in warned] == ["min_views", "max_rms_px", "min_coverage", "min_coverage"]
    assert all(fix for _, _, fix in warned)           # each with its fix
    assert unusable(calib) == []                      # ... and still used


def test_unusable_calibrations_are_refused(synthetic_views):
    from dataclasses import replace

    left = [detect_corners(v[0][0], PATTERN).corners for v in synthetic_views[0][:6]]
    right = [detect_corners(v[0][1], PATTERN).corners for v in synthetic_views[0][:6]]
    calib, _ = calibrate_stereo([str(k) for k in range(6)], left, right,
                                board_points(PATTERN, SQUARE), RIG["size"], CalibrationOptions())
    # the hard limits of docs/calibration.md: 3 views, 3 px stereo RMS, finite positive numbers
    assert [p[0] for p in unusable(replace(calib, view_names=("0", "1")))] == ["min_views"]
    assert [p[0] for p in unusable(replace(calib, rms=3.5))] == ["max_rms_px"]
    assert unusable(replace(calib, rms=2.9)) == []
    assert "degenerate" in unusable(replace(calib, T=calib.T * np.nan))[0][1]
    assert "degenerate" in unusable(replace(calib, T=calib.T * 0))[0][1]


def test_calibration_yaml_round_trip(tmp_path, synthetic_views):
    left = [detect_corners(v[0][0], PATTERN).corners for v in synthetic_views[0][:6]]
    right = [detect_corners(v[0][1], PATTERN).corners for v in synthetic_views[0][:6]]
    calib, _ = calibrate_stereo([f"v{k}" for k in range(6)], left, right,
                                board_points(PATTERN, SQUARE), RIG["size"], CalibrationOptions())
    back = read_calibration(write_calibration(tmp_path / "calibration.yaml", calib))
    for k in ("K1", "D1", "K2", "D2", "R", "T", "E", "F"):
        np.testing.assert_allclose(getattr(back, k), getattr(calib, k), rtol=1e-12)
    for k in ("R1", "R2", "P1", "P2", "Q"):
        np.testing.assert_allclose(getattr(back.rect, k), getattr(calib.rect, k), rtol=1e-12)
    assert back.view_names == calib.view_names and back.image_size == (640, 480)
    np.testing.assert_allclose(back.per_view_errors, calib.per_view_errors)
    assert back.std1 == pytest.approx(calib.std1) and back.rms == pytest.approx(calib.rms)


# --- the real OpenCV sample set ----------------------------------------------------------------

def _real_session(dst: Path, src: Path, board="[9, 6]", files=None, options="") -> Path:
    """A session over copies (or, without ``files``, the originals) of the OpenCV images."""
    dst.mkdir(parents=True, exist_ok=True)
    if files is None:
        left, right = f"{src}/left*.jpg", f"{src}/right*.jpg"
    else:
        for f in files:
            shutil.copy(src / f, dst / f)
        left, right = "left*.jpg", "right*.jpg"
    (dst / "session.yaml").write_text(f"board: {{inner_corners: {board}, square_mm: 30}}\n"
                                      f"left: \"{left}\"\nright: \"{right}\"\n{options}")
    return dst


@pytest.fixture(scope="module")
def opencv_set(shared_data, tmp_path_factory):
    src = shared_data / "opencv_stereo_calib"
    session = _real_session(tmp_path_factory.mktemp("opencv"), src)
    result = calibrate_session(session)
    return src, session, result


@pytest.mark.data
def test_real_session_every_pair_accepted(opencv_set):
    _, _, result = opencv_set
    s = summary(result)
    assert [v["used"] for v in s["views"]] == [True] * 13
    assert s["rms_px"] <= 0.5  # the bar; OpenCV's own sample reports ~0.45 px
    # |T| = 3.33 +- 0.05 squares (Bouguet's published stereo result for this set: 99.80 mm at 30 mm)
    assert abs(s["baseline_mm"] / SQUARE - 3.33) <= 0.05
    c = read_calibration(result / "calibration.yaml")
    assert c.T[0, 0] < 0  # right camera on the +x side of the left one
    for name in ("reprojection_errors.png", "coverage.png"):
        assert cv2.imread(str(result / name)).shape[0] > 100


@pytest.mark.data
def test_real_cross_validation_corner_spacing(opencv_set):
    """Calibrate on the odd pairs, triangulate the even pairs' corners: spacing = 30 mm."""
    src, _, _ = opencv_set
    pairs = sorted(src.glob("left*.jpg"))
    num = [int(re.findall(r"\d+", p.name)[0]) for p in pairs]
    det = {n: [detect_corners(cv2.imread(str(src / f"{s}{n:02d}.jpg"), 0), PATTERN).corners
               for s in ("left", "right")] for n in num}
    train = [n for n in num if n % 2 == 1]
    calib, _ = calibrate_stereo([str(n) for n in train], [det[n][0] for n in train],
                                [det[n][1] for n in train], board_points(PATTERN, SQUARE),
                                (640, 480), CalibrationOptions())
    spacing = []
    for n in (n for n in num if n % 2 == 0):
        X = triangulate_corners(det[n][0], det[n][1], calib.K1, calib.D1, calib.K2, calib.D2,
                                calib.rect).reshape(PATTERN[1], PATTERN[0], 3)
        spacing += [np.linalg.norm(np.diff(X, axis=1), axis=2).ravel(),
                    np.linalg.norm(np.diff(X, axis=0), axis=2).ravel()]
    spacing = np.concatenate(spacing)
    assert len(spacing) == 6 * (8 * 6 + 9 * 5)
    # the bar: mean neighbour distance within 0.3 % of the square (measured: -0.08 %)
    assert spacing.mean() == pytest.approx(SQUARE, rel=3e-3)


@pytest.mark.data
def test_result_is_cached_in_the_session(opencv_set):
    _, session, result = opencv_set
    stamp = (result / "calibration.yaml").stat().st_mtime_ns
    assert calibrate_session(session) == result
    assert (result / "calibration.yaml").stat().st_mtime_ns == stamp
    assert result.parent == session / "work"


def _calibrate_in_child(session, queue):
    queue.put(str(calibrate_session(session)))


@pytest.mark.data
def test_two_processes_calibrating_at_once(shared_data, tmp_path):
    src = shared_data / "opencv_stereo_calib"
    files = [f"{s}{n:02d}.jpg" for s in ("left", "right") for n in range(1, 8)]
    session = _real_session(tmp_path / "s", src, files=files, options="options: {detector: sb}\n")
    ctx = multiprocessing.get_context("fork")
    q = ctx.Queue()
    procs = [ctx.Process(target=_calibrate_in_child, args=(session, q)) for _ in range(2)]
    for p in procs:
        p.start()
    for p in procs:
        p.join(60)
    assert [p.exitcode for p in procs] == [0, 0]
    results = {q.get(timeout=5), q.get(timeout=5)}
    assert len(results) == 1
    assert sorted(p.name for p in (session / "work").iterdir()) == \
        sorted([Path(results.pop()).name, "calibrate.lock"])  # no temporary folders left behind


# --- bad input: one line naming the files --------------------------------------------------------

def test_no_board_found_names_files(tmp_path):
    rng = np.random.default_rng(0)
    for s in ("left", "right"):
        for n in range(1, 3):  # blotchy grey images: no checkerboard anywhere
            noise = rng.integers(0, 255, (240, 320)).astype(np.uint8)
            blotches = cv2.GaussianBlur(noise, (0, 0), 3)
            cv2.imwrite(str(tmp_path / f"{s}{n:02d}.png"), cv2.normalize(blotches, None, 0, 255,
                                                                         cv2.NORM_MINMAX))
    (tmp_path / "session.yaml").write_text(
        'board: {inner_corners: [9, 6], square_mm: 25}\nleft: "left*.png"\nright: "right*.png"\n')
    with pytest.raises(CalibrationError) as e:
        calibrate_session(tmp_path)
    msg = str(e.value)
    assert ("board not found in any of the 4 images (left01.png, right01.png, left02.png, ...)"
            in msg)
    assert msg.startswith(f"{tmp_path / 'session.yaml'}:1: board.inner_corners:")
    assert "\n" not in msg


@pytest.mark.data
def test_images_of_different_sizes(shared_data, tmp_path):
    src = shared_data / "opencv_stereo_calib"
    files = [f"{s}{n:02d}.jpg" for s in ("left", "right") for n in (1, 2, 3)]
    session = _real_session(tmp_path, src, files=files)
    img = cv2.imread(str(tmp_path / "right02.jpg"))
    cv2.imwrite(str(tmp_path / "right02.jpg"), cv2.resize(img, (320, 240)))
    with pytest.raises(InputError) as e:
        calibrate_session(session)
    msg = str(e.value)
    assert "images differ in size: right02.jpg is 320x240, the others 640x480" in msg
    assert "\n" not in msg


@pytest.mark.data
def test_missing_right_image(shared_data, tmp_path):
    src = shared_data / "opencv_stereo_calib"
    files = [f"left{n:02d}.jpg" for n in (1, 2, 3)] + [f"right{n:02d}.jpg" for n in (1, 3)]
    with pytest.raises(InputError, match=r"3 left images but 2 right images \(left02.jpg has no "
                                         r"right image\)"):
        calibrate_session(_real_session(tmp_path, src, files=files))


@pytest.mark.data
def test_wrong_board_size_suggests_the_right_one(shared_data, tmp_path):
    src = shared_data / "opencv_stereo_calib"
    files = ["left01.jpg", "right01.jpg"]
    session = _real_session(tmp_path, src, board="[10, 7]", files=files)  # squares, not corners
    with pytest.raises(CalibrationError) as e:
        calibrate_session(session)
    msg = str(e.value)
    assert "board.inner_corners: board not found in any of the 2 images" in msg
    assert "set board.inner_corners: [9, 6]" in msg and "\n" not in msg


@pytest.mark.data
def test_cli_prints_summary_and_rejected_views(shared_data, tmp_path, capsys):
    from workflow.cli import main

    src = shared_data / "opencv_stereo_calib"
    files = [f"{s}{n:02d}.jpg" for s in ("left", "right") for n in range(1, 8)]
    session = _real_session(tmp_path / "s", src, files=files,
                            options="options: {detector: classic}\n")
    img = cv2.imread(str(session / "left03.jpg"))
    cv2.imwrite(str(session / "left03.jpg"), cv2.GaussianBlur(img, (0, 0), 3.5))
    assert main(["calibrate", str(session), "--out", str(tmp_path / "c.yaml")]) == 0
    out = capsys.readouterr().out
    assert re.search(r"stereo RMS   0\.\d+ px", out) and re.search(r"baseline     \d+\.\d\d mm", out)
    assert "views        6 used, 1 rejected" in out
    assert re.search(r"rejected   left03.jpg \+ right03.jpg: left: blur: edge width \d+\.\d px", out)
    # 6 views meet the recommended count: no warning
    assert "warning" not in out
    assert read_calibration(tmp_path / "c.yaml").view_names == ("01", "02", "04", "05", "06", "07")


@pytest.mark.data
def test_calibrate_stage_copies_the_cached_result(opencv_set, tmp_path):
    import logging
    from types import SimpleNamespace

    from workflow.stages.base import StageContext
    from workflow.stages import calibrate as stage

    _, session, result = opencv_set
    project = SimpleNamespace(calibration=session, rectified=None)
    assert stage.SPEC.applies(project)
    assert len(stage.SPEC.files(project, None)) == 1 + 26  # session.yaml + the images
    ctx = StageContext(spec=stage.SPEC, project=project, params=None, inputs={}, out=tmp_path,
                       log=logging.getLogger("test"), quiet=True)
    stage.run(ctx)
    for name in stage.OUTPUTS:
        assert (tmp_path / name).read_bytes() == (result / name).read_bytes()
    assert ctx.metrics["views_used"] == 13 and ctx.metrics["views_rejected"] == {}
    assert not stage.SPEC.applies(SimpleNamespace(calibration=None, rectified=object()))


@pytest.mark.data
def test_few_views_are_a_warning_and_two_a_refusal(shared_data, tmp_path):
    src = shared_data / "opencv_stereo_calib"
    files = [f"{s}{n:02d}.jpg" for s in ("left", "right") for n in (1, 2, 3, 4)]
    # 4 good pairs, below the recommended 6: calibrated, with the warning and its fix
    s = summary(calibrate_session(_real_session(tmp_path / "four", src, files=files)))
    assert [w["key"] for w in s["warnings"]] == ["options.min_views"]
    assert "only 4 stereo views used (recommended >= 6)" in s["warnings"][0]["problem"]
    # 2 pairs: too few for any calibration (Zhang's method needs 3 views), one line
    files = [f"{s}{n:02d}.jpg" for s in ("left", "right") for n in (1, 2)]
    with pytest.raises(CalibrationError) as e:
        calibrate_session(_real_session(tmp_path / "two", src, files=files))
    assert "only 2 of 2 image pairs usable, a calibration needs 3" in str(e.value)
    assert "\n" not in str(e.value)


@pytest.mark.data
def test_bumblebee2_calibrates_with_default_options(shared_data, tmp_path):
    """The real Bumblebee2 session (11 pairs, 4 x 6 inner corners, 30 mm; its boards cover 29 %
    of the left image) with no options at all, against BoofCV's calibration of the same images
    (boofcv_stereo.yaml: fx 524.61 px, baseline 120.05 mm)."""
    import yaml

    src = shared_data / "boofcv_bumblebee2"
    (tmp_path / "session.yaml").write_text(
        f"board: {{inner_corners: [4, 6], square_mm: 30}}\n"
        f"left: \"{src}/calib/left*.jpg\"\nright: \"{src}/calib/right*.jpg\"\n")
    s = summary(calibrate_session(tmp_path))
    boof = yaml.safe_load((src / "boofcv_stereo.yaml").read_text())
    fx = boof["left"]["pinhole"]["fx"]
    t = boof["rightToLeft"]
    baseline = float(np.linalg.norm([t["x"], t["y"], t["z"]]))
    assert (fx, baseline) == pytest.approx((524.61, 120.05), abs=0.01)  # the README's values
    # issue 15's acceptance bound: fx and baseline within 0.2 % of BoofCV's (a peer's result, not
    # ground truth; measured +0.13 % baseline, -0.02 % fx)
    assert s["fx_px"][0] == pytest.approx(fx, rel=2e-3)
    assert s["baseline_mm"] == pytest.approx(baseline, rel=2e-3)
    # the weak coverage is a warning with its fix, not a refusal
    cover = [w for w in s["warnings"] if w["key"] == "options.min_coverage"]
    assert cover and "of the left image (recommended >= 30 %)" in cover[0]["problem"]
    assert "near the image corners" in cover[0]["fix"]


def test_calibration_figures_mark_rejected_views_and_every_corner():
    from workflow.render.calibration import coverage_image, reprojection_chart

    red = np.array([60, 60, 220], np.uint8)            # the rejected-view bar colour (BGR)
    per_view = np.array([[0.2, 0.3], [0.25, 0.2]])
    plain = reprojection_chart(["a", "b"], per_view, 0.25)
    marked = reprojection_chart(["a", "b"], per_view, 0.25, [("c", 1.5)])
    assert plain.shape == marked.shape == (360, 640, 3)   # at least 640 px wide
    is_red = lambda im: (im == red).all(axis=2).sum()  # noqa: E731
    # the legend swatch is red in both; the 1.5 px bar adds a tall red column in the second
    assert is_red(marked) > is_red(plain) + 9 * 100
    bg = np.zeros((100, 120), np.uint8)
    corners = [np.array([[20.0, 30.0], [60.0, 30.0], [60.0, 70.0], [20.0, 70.0]])]
    cov = coverage_image(bg, corners)
    assert cov.shape == (100, 120, 3)
    # inside the board's hull the dimmed image is tinted green, outside it is not
    assert cov[50, 40, 1] > cov[50, 40, 2] and cov[5, 5, 1] == cov[5, 5, 2]
