"""Rectification: exact geometry on a known rig, the row-alignment measure, the rectify stage
(calibrated and already-rectified input), the Middlebury calib.txt reader, the virtual demo rig."""

from __future__ import annotations

import json
import logging
from dataclasses import replace
from types import SimpleNamespace

import cv2
import numpy as np
import pytest

from tests.tolerances import CALIBRATION_ADDED_DY_PX, RECTIFIED_ROW_DY_PX
from workflow.core.rectify import (rectification, rectified_points, row_alignment,
    triangulate_corners)
from workflow.core.errors import InputError
from workflow.io.calibration_io import read_calibration, write_calibration
from workflow.io.middlebury_calib import read_middlebury_calib
from workflow.io.rectified import read_geometry
from workflow.stages.project import CaptureConfig, RectifiedInput
from workflow.stages.base import StageContext
from workflow.stages import rectify as rectify_stage
from workflow.stages.calibrate import calibrate_session, summary

K1 = np.array([[800.0, 0, 330.0], [0, 802.0, 245.0], [0, 0, 1]])
D1 = np.array([[-0.2, 0.1, 0.001, -0.0005, 0.0]])
K2 = np.array([[790.0, 0, 315.0], [0, 791.0, 238.0], [0, 0, 1]])
D2 = np.array([[-0.18, 0.08, -0.0008, 0.0004, 0.0]])
R = cv2.Rodrigues(np.deg2rad([0.8, -2.0, 0.5]))[0]
T = np.array([[-120.0], [1.5], [-2.0]])
SIZE = (640, 480)


def _scene_points(n=200, seed=0):
    rng = np.random.default_rng(seed)
    return np.column_stack([rng.uniform(-300, 300, n), rng.uniform(-200, 200, n),
                            rng.uniform(800, 2000, n)])


def _project(X, K, D, R_=np.eye(3), t=np.zeros(3)):
    return cv2.projectPoints(X, cv2.Rodrigues(R_)[0], t.reshape(3), K, D)[0].reshape(-1, 2)


@pytest.mark.parametrize("zero_disparity", [True, False])
def test_rectified_rows_agree_and_depth_follows_the_contract(zero_disparity):
    X = _scene_points()
    pl, pr = _project(X, K1, D1), _project(X, K2, D2, R, T)
    rect = rectification(K1, D1, K2, D2, R, T, SIZE, zero_disparity=zero_disparity)
    ul, ur = rectified_points(pl, pr, K1, D1, K2, D2, rect)
    # exact synthetic projections: rows agree to the undistortion solver's precision (1e-3 px)
    np.testing.assert_allclose(ul[:, 1], ur[:, 1], atol=1e-3)
    g = rect.geometry()
    assert g.baseline_mm == pytest.approx(np.linalg.norm(T), rel=1e-9)
    if zero_disparity:
        assert g.doffs_px == 0
    z_true = (rect.R1 @ X.T)[2]  # depth in the left rectified frame
    # Z = f B / (d + doffs) of io/rectified.py; 1e-4 relative = 0.2 mm at 2 m from 1e-3 px rows
    np.testing.assert_allclose(g.depth_mm(ul[:, 0] - ur[:, 0]), z_true, rtol=1e-4)
    Xr = triangulate_corners(pl, pr, K1, D1, K2, D2, rect)
    np.testing.assert_allclose(Xr, (rect.R1 @ X.T).T, rtol=1e-4)


def test_swapped_cameras_are_refused():
    with pytest.raises(ValueError, match="swap left and right"):
        rectification(K1, D1, K2, D2, R, -T, SIZE)


def _texture(shape=(360, 480), seed=0):
    rng = np.random.default_rng(seed)
    img = cv2.GaussianBlur(rng.uniform(0, 255, shape).astype(np.float32), (0, 0), 1.5)
    return cv2.normalize(img, None, 0, 255, cv2.NORM_MINMAX).astype(np.uint8)


@pytest.mark.parametrize("dy", [0.0, 1.5])
def test_row_alignment_measures_a_known_vertical_shift(dy):
    left = _texture()
    shift = np.float32([[1, 0, -6.0], [0, 1, dy]])  # 6 px disparity, dy px down
    right = cv2.warpAffine(left, shift, left.shape[::-1], flags=cv2.INTER_CUBIC)
    q = row_alignment(left, right)
    assert q.n_matches > 100
    # SIFT keypoints localise to a few hundredths of a px on this sharp texture; 0.05 px margin
    assert q.mean_abs_dy_px == pytest.approx(dy, abs=0.05)


def test_row_alignment_without_texture_reports_no_matches():
    q = row_alignment(np.full((120, 160), 90, np.uint8), np.full((120, 160), 90, np.uint8))
    assert q.n_matches == 0 and np.isnan(q.mean_abs_dy_px)


# --- the stage ------------------------------------------------------------------------------------

def _ctx(tmp_path, captures, *, calibration=None, rectified=None, inputs=None, **params):
    project = SimpleNamespace(path=tmp_path / "project.yaml", captures=tuple(captures),
                              calibration=calibration, rectified=rectified)
    out = tmp_path / "out"
    out.mkdir()
    return StageContext(spec=rectify_stage.SPEC, project=project,
                        params=rectify_stage.RectifyParams(**params), inputs=inputs or {},
                        out=out, log=logging.getLogger("test"), quiet=True)


@pytest.fixture(scope="module")
def opencv_calibration(shared_data, repo, tmp_path_factory):
    """The OpenCV sample session calibrated (the repository session when it points at the data)."""
    session = repo / "calib" / "opencv-stereo"
    src = shared_data / "opencv_stereo_calib"
    if (shared_data.resolve() != (repo.parent / "shared" / "data").resolve()):
        session = tmp_path_factory.mktemp("opencv")
        (session / "session.yaml").write_text(
            f'board: {{inner_corners: [9, 6], square_mm: 30}}\nleft: "{src}/left*.jpg"\n'
            f'right: "{src}/right*.jpg"\n')
    return src, calibrate_session(session)


@pytest.mark.data
@pytest.mark.slow
def test_rectify_stage_on_a_real_pair(tmp_path, opencv_calibration):
    src, calib_dir = opencv_calibration
    cap = CaptureConfig("pair12", left=src / "left12.jpg", right=src / "right12.jpg")
    ctx = _ctx(tmp_path, [cap], calibration=src, inputs={"calibrate": calib_dir})
    rectify_stage.run(ctx)
    out = ctx.out / "pair12"
    assert cv2.imread(str(out / "left.png")).shape == (480, 640, 3)
    g = read_geometry(out / "stereo.yaml")
    c = read_calibration(calib_dir / "calibration.yaml")
    assert g.baseline_mm == pytest.approx(c.baseline_mm, rel=1e-9) and g.doffs_px == 0
    q = json.loads((out / "quality.json").read_text())
    # a good calibration leaves features on their rows: the stage's warning level is 0.5 px
    assert q["n_matches"] > 50 and q["mean_abs_dy_px"] < 0.5
    assert ctx.warnings == []


@pytest.mark.data
@pytest.mark.slow
def test_rectify_stage_warns_on_a_wrong_calibration(tmp_path, opencv_calibration):
    src, calib_dir = opencv_calibration
    bad = tmp_path / "bad"
    c = read_calibration(calib_dir / "calibration.yaml")
    tilt = cv2.Rodrigues(np.deg2rad([0.6, 0.0, 0.0]))[0]  # 0.6 deg about x: ~5 px row error
    write_calibration(bad / "calibration.yaml", replace(c, R=tilt @ c.R))
    cap = CaptureConfig("pair12", left=src / "left12.jpg", right=src / "right12.jpg")
    ctx = _ctx(tmp_path, [cap], calibration=src, inputs={"calibrate": bad})
    rectify_stage.run(ctx)
    assert len(ctx.warnings) == 1 and "rows misaligned after rectification" in ctx.warnings[0]


@pytest.mark.data
@pytest.mark.slow
def test_rectify_stage_refuses_another_resolution(tmp_path, opencv_calibration):
    src, calib_dir = opencv_calibration
    for s in ("left", "right"):
        cv2.imwrite(str(tmp_path / f"{s}.png"), cv2.resize(cv2.imread(str(src / f"{s}01.jpg")),
                                                           (320, 240)))
    cap = CaptureConfig("small", left=tmp_path / "left.png", right=tmp_path / "right.png")
    ctx = _ctx(tmp_path, [cap], calibration=src, inputs={"calibrate": calib_dir})
    with pytest.raises(InputError, match=r"left.png: image is 320x240 but the calibration is for "
                                         r"640x480"):
        rectify_stage.run(ctx)


@pytest.mark.data
@pytest.mark.slow
def test_another_resolution_is_refused_from_the_header_before_decoding(tmp_path,
                                                                        opencv_calibration):
    src, calib_dir = opencv_calibration
    for s in ("left", "right"):
        ok, png = cv2.imencode(".png", cv2.resize(cv2.imread(str(src / f"{s}01.jpg")), (320, 240)))
        # header and the first bytes only: decoding this file would fail, so the size error
        # below can only come from the header
        (tmp_path / f"{s}.png").write_bytes(png.tobytes()[:200])
    cap = CaptureConfig("cut", left=tmp_path / "left.png", right=tmp_path / "right.png")
    ctx = _ctx(tmp_path, [cap], calibration=src, inputs={"calibrate": calib_dir})
    with pytest.raises(InputError, match=r"left.png: image is 320x240 but the calibration is for "
                                         r"640x480"):
        rectify_stage.run(ctx)


@pytest.mark.data
def test_already_rectified_input_passes_through(tmp_path, shared_data):
    scene = shared_data / "middlebury_2014_quarter" / "Playroom"
    cap = CaptureConfig("playroom", left=scene / "im0.png", right=scene / "im1.png")
    ctx = _ctx(tmp_path, [cap], rectified=RectifiedInput(scene / "calib.txt"))
    rectify_stage.run(ctx)
    out = ctx.out / "playroom"
    for s, f in (("left", "im0.png"), ("right", "im1.png")):
        np.testing.assert_array_equal(cv2.imread(str(out / f"{s}.png")), cv2.imread(str(scene / f)))
    g = read_geometry(out / "stereo.yaml")
    # the values of Playroom/calib.txt
    assert (g.f_px, g.cx_px, g.cy_px, g.baseline_mm) == pytest.approx((1004.821, 323.033, 240.899,
                                                                        342.789))
    assert g.doffs_px == pytest.approx(69.796) and g.image_size == (699, 476)
    np.testing.assert_array_equal(g.R1, np.eye(3))


# --- calib.txt ------------------------------------------------------------------------------------

def test_calib_txt_tolerant_forms(tmp_path):
    p = tmp_path / "calib.txt"
    p.write_text("# my rig\r\ncam0 = [1000, 0, 300; 0, 1000, 200; 0, 0, 1]\r\n"
                 "cam1=[ 1000 0 310 ; 0 1000 200 ; 0 0 1 ]  # right\r\n\r\n baseline= 120.5 \r\n"
                 "vmin=3\r\n")
    c = read_middlebury_calib(p)
    assert c.doffs_px == pytest.approx(10.0) and c.baseline_mm == 120.5  # doffs from cam1 - cam0
    assert c.width is None and c.extra == {"vmin": "3"}
    g = c.geometry((640, 400))
    assert g.cx_right_px == pytest.approx(310.0) and g.image_size == (640, 400)


@pytest.mark.parametrize("text, message", [
    ("cam0=[1 0 0; 0 1 0; 0 0 1]\ncam1=[1 0 0; 0 1 0; 0 0 1]\n", r"missing baseline"),
    ("cam0=[1 0 0; 0 1 0]\ncam1=[1 0 0; 0 1 0; 0 0 1]\nbaseline=1\n",
     r"calib.txt:1: cam0 must be a 3x3 matrix, 6 numbers found"),
    ("cam0=[9 0 3; 0 9 2; 0 0 1]\ncam1=[9 0 4; 0 9 2; 0 0 1]\ndoffs=3\nbaseline=1\n",
     r"calib.txt:3: doffs 3 disagrees with cam1 cx - cam0 cx = 1"),
    ("cam0=[9 0 3; 0 9 2; 0 0 1]\ncam1=[9 0 3; 0 9 7; 0 0 1]\nbaseline=1\n",
     r"calib.txt:2: cam0 and cam1 differ in f or cy"),
    ("cam0=[9 0 3; 0 9 2; 0 0 1]\ncam1=[9 0 3; 0 9 2; 0 0 1]\nbaseline=ten\n",
     r"calib.txt:3: baseline must be a number \(got 'ten'\)"),
])
def test_calib_txt_errors_are_one_line(tmp_path, text, message):
    p = tmp_path / "calib.txt"
    p.write_text(text)
    with pytest.raises(InputError, match=message) as e:
        read_middlebury_calib(p)
    assert "\n" not in str(e.value)


@pytest.mark.data
def test_every_shared_calib_txt_parses(shared_data):
    files = sorted(shared_data.glob("*/*/calib.txt"))
    assert len(files) >= 8  # 7 Middlebury 2014 scenes + ETH3D
    for f in files:
        g = read_middlebury_calib(f).geometry()
        assert g.f_px > 100 and g.baseline_mm > 0


# --- the virtual demo rig: calibration against rig_true.yaml --------------------------------------

@pytest.fixture(scope="module")
def demo_rig(repo, tmp_path_factory):
    session = repo / "calib" / "demo-rig"
    if not (session / "session.yaml").is_file():
        pytest.fail("calib/demo-rig/session.yaml is missing")
    result = calibrate_session(session)  # renders the session images on first use
    fs = cv2.FileStorage(str(session / "rig_true.yaml"), cv2.FILE_STORAGE_READ)
    truth = {k: fs.getNode(k).mat() for k in ("K1", "D1", "K2", "D2", "R", "T")}
    fs.release()
    return session, result, truth


@pytest.mark.slow
def test_demo_rig_recovers_the_true_rig(demo_rig):
    _, result, t = demo_rig
    c = read_calibration(result / "calibration.yaml")
    for K, Kt in ((c.K1, t["K1"]), (c.K2, t["K2"])):
        # the bars: fx, fy within 0.2 % (measured 0.02 %), cx, cy within 1 px (0.5 px)
        np.testing.assert_allclose([K[0, 0], K[1, 1]], [Kt[0, 0], Kt[1, 1]], rtol=2e-3)
        np.testing.assert_allclose(K[:2, 2], Kt[:2, 2], atol=1.0)
    assert c.baseline_mm == pytest.approx(np.linalg.norm(t["T"]), rel=2e-3)  # measured 0.012 %


@pytest.mark.slow
def test_demo_rig_rectified_rows(demo_rig):
    """Board corners land on common rows after rectification: mean |dy| < 0.1 px (issue's bar)."""
    from workflow.core.checkerboard import detect_corners, sector_corners

    session, result, t = demo_rig
    assert summary(result)["rectified_corner_dy_px"]["mean"] < RECTIFIED_ROW_DY_PX  # measured 0.043
    c = read_calibration(result / "calibration.yaml")
    rect_true = rectification(t["K1"], t["D1"], t["K2"], t["D2"], t["R"], t["T"], c.image_size)
    corners = []
    for s in ("left", "right"):
        img = cv2.imread(str(session / "images" / f"{s}_01.png"), 0)
        corners.append(sector_corners(img, (9, 6), detect_corners(img, (9, 6)).corners))
    dy = []
    for cal, rect in ((c, c.rect), (SimpleNamespace(K1=t["K1"], D1=t["D1"], K2=t["K2"],
                                                    D2=t["D2"]), rect_true)):
        ul, ur = rectified_points(*corners, cal.K1, cal.D1, cal.K2, cal.D2, rect)
        dy.append(np.abs(ul[:, 1] - ur[:, 1]).mean())
    # with the true rig the |dy| is corner noise alone; the estimate may add at most 0.02 px
    assert dy[0] < RECTIFIED_ROW_DY_PX and dy[0] < dy[1] + CALIBRATION_ADDED_DY_PX, dy


@pytest.mark.slow
def test_demo_capture_rows_after_rectification(demo_rig, repo, tmp_path):
    """The rectify stage's feature measure on the rendered demo capture: mean |dy| < 0.1 px."""
    from workflow.core.rectify import rectify_pair
    from workflow.synth import render_capture

    _, result, t = demo_rig
    render_capture(repo / "projects" / "demo" / "scene.yaml", tmp_path)
    left, right = cv2.imread(str(tmp_path / "left.png")), cv2.imread(str(tmp_path / "right.png"))
    c = read_calibration(result / "calibration.yaml")
    est = row_alignment(*rectify_pair(left, right, c.K1, c.D1, c.K2, c.D2, c.rect))
    rect_true = rectification(t["K1"], t["D1"], t["K2"], t["D2"], t["R"], t["T"], c.image_size)
    true = row_alignment(*rectify_pair(left, right, t["K1"], t["D1"], t["K2"], t["D2"], rect_true))
    assert est.n_matches > 100
    # measured 0.080 px; the true rig reads 0.078 px (the measure's floor): the calibration may add
    # at most 0.02 px to it
    assert est.mean_abs_dy_px < RECTIFIED_ROW_DY_PX
    assert est.mean_abs_dy_px < true.mean_abs_dy_px + CALIBRATION_ADDED_DY_PX


def test_remap_view_interpolations_against_the_exact_texture():
    """rectify's `interpolation`: each choice resamples a band-limited texture (plane waves up to
    0.3 cycles / px, known everywhere) at sub-pixel positions that vary over the view, as a
    rectification's do; compared with the texture's exact values there."""
    from workflow.core.rectify import INTERPOLATION, remap_view

    rng = np.random.default_rng(3)
    waves = [(rng.uniform(0.02, 0.3), rng.uniform(0, np.pi), rng.uniform(0, 2 * np.pi))
             for _ in range(40)]

    def texture(x, y):
        return 128 + 3 * sum(np.cos(2 * np.pi * f * (np.cos(t) * x + np.sin(t) * y) + p)
                             for f, t, p in waves)

    y, x = np.mgrid[0:80, 0:120].astype(np.float64)
    raw = texture(x, y).astype(np.float32)
    th = np.deg2rad(1.0)                       # a small rotation: every sub-pixel phase occurs
    mx = (60 + np.cos(th) * (x - 60) - np.sin(th) * (y - 40) + 0.3).astype(np.float32)
    my = (40 + np.sin(th) * (x - 60) + np.cos(th) * (y - 40) + 0.2).astype(np.float32)
    exact = texture(mx.astype(np.float64), my.astype(np.float64))
    inner = (slice(8, -8), slice(8, -8))
    rms = {k: float(np.sqrt(np.mean((remap_view(raw, (mx, my), k) - exact)[inner] ** 2)))
           for k in INTERPOLATION}
    # measured: linear 1.96, cubic 0.38, lanczos4 0.17 grey levels (texture RMS 13): bilinear
    # weights average neighbours by the sub-pixel position, a low-pass filter that changes
    # from pixel to pixel; the bounds keep that order with room for other textures
    assert rms["lanczos4"] < 0.5 * rms["linear"], rms
    assert rms["cubic"] < 0.75 * rms["linear"], rms
    assert remap_view(raw, (mx, my)).dtype == raw.dtype     # default: linear, as before
    assert np.array_equal(remap_view(raw, (mx, my)), remap_view(raw, (mx, my), "linear"))
