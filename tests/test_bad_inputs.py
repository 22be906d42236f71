"""Bad input and faults, as a hostile but realistic user produces them: every case is refused with
exit code != 0 and exactly one line on stderr that names the file or key, without a traceback,
and without deleting or changing any file that existed before the command.

Each case is a function ``(root) -> (argv, expected)``: it builds its files under ``root`` (a
valid project, :func:`base`, to spoil) and returns the command line and a text the error line
must contain. The commands run in-process through :func:`workflow.cli.main.main` (fast: the corpus
takes seconds) under a 20 s alarm, so a hang fails instead of blocking the suite.
"""

from __future__ import annotations

import hashlib
import os
import signal
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from workflow.cli.main import main

REPO = Path(__file__).resolve().parents[1]

RIG = """image_size: [320, 240]
left:  {fx: 330.0, fy: 329.5, cx: 161.2, cy: 118.7, dist: [-0.16, 0.09, 0.0006, -0.0004, -0.02]}
right: {fx: 328.0, fy: 328.4, cx: 158.9, cy: 121.3, dist: [-0.15, 0.08, -0.0003, 0.0005, -0.015]}
R_rodrigues_deg: [0.35, -1.1, 0.25]
T_mm: [-110.0, 0.6, -1.2]
noise_sigma: 1.0
seed: 3
session: {views: 3}
"""
SCENE = """rig: rig.yaml
seed: 1
camera: {look_at_mm: [0, 100, 60], distance_mm: 1150, elevation_deg: 38}
light: {direction: [-0.4, -0.7, 1.0], ambient: 0.35, diffuse: 0.75}
floor: {texture: wood, size_mm: [4000, 4000]}
objects:
  - {name: ball, type: sphere, diameter_mm: 120, at_mm: [60, 250], texture: speckle}
  - {name: box, type: box, size_mm: [200, 150, 100], at_mm: [-230, 150]}
"""
SESSION = "board: {inner_corners: [9, 6], square_mm: 25.0}\nleft: 'l*.png'\nright: 'r*.png'\n"


def png(path: Path, w: int = 32, h: int = 24) -> Path:
    import cv2

    path.parent.mkdir(parents=True, exist_ok=True)
    img = (np.arange(w * h * 3).reshape(h, w, 3) % 251).astype(np.uint8)
    cv2.imwrite(str(path), img)
    return path


def base(root: Path, *, objects: str = "", stages: str = "{}", extra: str = "",
         synthetic: bool = False) -> Path:
    """A valid project ``root/proj`` (photos in images/, session in ../calib/s1) and its path."""
    proj = root / "proj"
    png(proj / "images" / "left.png")
    png(proj / "images" / "right.png")
    (root / "calib" / "s1").mkdir(parents=True, exist_ok=True)
    (root / "calib" / "s1" / "session.yaml").write_text(SESSION)
    caps = "  - {name: front, left: images/left.png, right: images/right.png}\n"
    if synthetic:
        (proj / "rig.yaml").write_text(RIG)
        (proj / "scene.yaml").write_text(SCENE)
        caps += "  - {name: synth, synthetic: scene.yaml}\n"
    (proj / "project.yaml").write_text(
        f"schema_version: 1\nname: t\ncalibration: ../calib/s1\ncaptures:\n{caps}"
        f"stages: {stages}\n" + (f"objects:\n{objects}" if objects else "") + extra)
    return proj / "project.yaml"


def check(p: Path) -> list[str]:
    return ["check", str(p)]


def spoil(p: Path, old: str, new: str) -> Path:
    text = p.read_text()
    assert old in text, old
    p.write_text(text.replace(old, new, 1))
    return p


def append(p: Path, text: str) -> Path:
    p.write_text(p.read_text() + text)
    return p


SPHERE = "  - {name: ball, type: sphere, diameter_mm: %s, region: {box_px: [0, 0, 10, 10]}}\n"
LAUGHS = "".join(f"l{i}: &l{i} [" + ", ".join([f"*l{i - 1}"] * 9) + "]\n" for i in range(1, 10))


# ----- project.yaml: outputs ---------------------------------------------------------------------
def case_report_is_the_photo_folder(root):
    return check(base(root, extra="output: {report: images}\n")), "output.report"


def case_work_is_the_photo_folder(root):
    return check(base(root, extra="output: {work: images/}\n")), "output.work"


def case_output_inside_calibration_session(root):
    p = base(root)
    (p.parent / "cal").mkdir()
    (p.parent / "cal" / "session.yaml").write_text(SESSION)
    spoil(p, "calibration: ../calib/s1", "calibration: cal")
    return check(append(p, "output: {work: cal/work}\n")), "output.work"


def case_default_report_holds_the_photos(root):
    p = base(root)
    png(p.parent / "report" / "left.png")
    return check(spoil(p, "left: images/left.png", "left: report/left.png")), "output.report"


def case_work_symlink_out_of_project(root):
    p = base(root)
    (root / "outside").mkdir()
    (p.parent / "work").symlink_to(root / "outside")
    return check(p), "output.work"


def case_report_symlink_out_of_project(root):
    p = base(root)
    (root / "outside").mkdir()
    (p.parent / "report").symlink_to(root / "outside")
    return check(p), "output.report"


def case_explicit_output_symlink_out(root):
    p = base(root, extra="output: {report: out}\n")
    (root / "outside").mkdir()
    (p.parent / "out").symlink_to(root / "outside")
    return check(p), "output.report"


def case_output_escapes(root):
    return check(base(root, extra="output: {work: ../elsewhere}\n")), "output.work"


def case_output_is_project_folder(root):
    return check(base(root, extra="output: {report: .}\n")), "output.report"


# ----- project.yaml: the file itself -------------------------------------------------------------
def case_billion_laughs(root):
    p = base(root)
    return check(append(p, "description: &l0 [lol, lol, lol, lol, lol, lol, lol, lol, lol]\n"
                        "junk:\n" + "".join("  " + line + "\n" for line in LAUGHS.splitlines()))
                 ), "aliases expand"


def case_recursive_alias(root):
    return check(append(base(root), "description: &d [1, *d]\n")), "alias"


def case_fifo_as_project(root):
    root.mkdir(parents=True, exist_ok=True)
    os.mkfifo(root / "project.yaml")
    return check(root / "project.yaml"), "FIFO"


def case_device_as_project(root):
    root.mkdir(parents=True, exist_ok=True)
    (root / "project.yaml").symlink_to("/dev/zero")
    return check(root / "project.yaml"), "device"


def case_huge_project_file(root):
    root.mkdir(parents=True, exist_ok=True)
    with open(root / "project.yaml", "wb") as fh:
        fh.truncate(17 << 20)  # sparse: costs no disk
    return check(root / "project.yaml"), "too large"


def case_nested_20000_deep(root):
    root.mkdir(parents=True, exist_ok=True)
    (root / "project.yaml").write_text("a: " + "[" * 20000 + "]" * 20000 + "\n")
    return check(root / "project.yaml"), "nested deeper"


def case_block_nested_deep(root):
    root.mkdir(parents=True, exist_ok=True)
    (root / "project.yaml").write_text("".join(" " * i + f"k{i}:\n" for i in range(300)))
    return check(root / "project.yaml"), "nested deeper"


def case_project_is_a_folder(root):
    (root / "project.yaml").mkdir(parents=True)
    return check(root / "project.yaml"), "folder"


def case_project_not_utf8(root):
    root.mkdir(parents=True, exist_ok=True)
    (root / "project.yaml").write_bytes(b"name: \xff\xfe\x00bad\n")
    return check(root / "project.yaml"), "UTF-8"


def case_python_tag(root):
    return check(append(base(root), "description: !!python/object/apply:os.system [ls]\n")), \
        "tag not allowed"


def case_duplicate_top_key(root):
    return check(append(base(root), "stages: {match: {window_px: 9}}\n")), "duplicate key 'stages'"


def case_duplicate_nested_key(root):
    return check(base(root, stages="{match: {window_px: 9, window_px: 7}}")), "duplicate key"


def case_missing_project(root):
    return check(root / "nope" / "project.yaml"), "file not found"


# ----- project.yaml: values ----------------------------------------------------------------------
def case_schema_version_true(root):
    return check(spoil(base(root), "schema_version: 1", "schema_version: true")), "schema_version"


def case_schema_version_string(root):
    return check(spoil(base(root), "schema_version: 1", "schema_version: '1'")), "schema_version"


def case_nan_stage_parameter(root):
    return check(base(root, stages="{planefill: {confidence_min: .nan}}")), \
        "stages.planefill.confidence_min"


def case_inf_depth_limit(root):
    return check(base(root, stages="{match: {depth_max_mm: .inf}}")), "stages.match.depth_max_mm"


def case_overflowing_float(root):
    return check(base(root, stages="{planefill: {confidence_min: 1.0e+999}}")), "confidence_min"


def case_huge_integer_as_float(root):
    return check(base(root, stages="{planefill: {confidence_min: %s}}" % ("9" * 400))), \
        "confidence_min"


def case_nan_via_set(root):
    return ["run", str(base(root)), "--set", "planefill.confidence_min=.nan", "--dry-run"], \
        "planefill.confidence_min"


def case_bomb_via_set(root):
    bomb = "[&a [1,1,1,1,1,1,1,1], &b [*a,*a,*a,*a,*a,*a,*a,*a], &c [*b,*b,*b,*b,*b,*b,*b,*b]]"
    return ["run", str(base(root)), "--set", f"match.window_px={bomb}", "--dry-run"], "window_px"


def case_empty_stage_selection(root):
    return ["run", str(base(root)), "--from", "rectify", "--until", "calibrate"], \
        "no stage selected"


def case_unknown_stage_in_from(root):
    return ["run", str(base(root)), "--from", "mach"], "--from"


def case_sphere_diameter_zero(root):
    return check(base(root, objects=SPHERE % "0")), "objects[0].diameter_mm"


def case_sphere_diameter_nan(root):
    return check(base(root, objects=SPHERE % ".nan")), "objects[0].diameter_mm"


def case_box_edge_zero(root):
    return check(base(root, objects="  - {name: b, type: box, edges_mm: [200, 0, 100], "
                                    "region: {box_px: [0, 0, 9, 9]}}\n")), "objects[0].edges_mm"


def case_tolerance_nan(root):
    return check(base(root, objects="  - {name: b, type: sphere, diameter_mm: 50, tolerance_pct: "
                                    ".nan, region: {box_px: [0, 0, 9, 9]}}\n")), "tolerance_pct"


def case_region_px_nan(root):
    return check(base(root, objects="  - {name: b, type: sphere, diameter_mm: 50, "
                                    "region: {box_px: [0, 0, .nan, 9]}}\n")), "region.box_px"


def case_region_mm_inf(root):
    return check(base(root, objects="  - {name: b, type: sphere, diameter_mm: 50, region: "
                                    "{box_mm: [[0, 0, 0], [1, 1, .inf]]}}\n")), "region.box_mm"


def case_polygon_nan(root):
    return check(base(root, objects="  - {name: b, type: plane, region: {polygon_px: "
                                    "[[0, 0], [9, .nan], [0, 9]]}}\n")), "region.polygon_px"


def case_object_in_unknown_capture(root):
    return check(base(root, objects="  - {name: b, type: sphere, diameter_mm: 50, capture: back, "
                                    "region: {box_px: [0, 0, 9, 9]}}\n")), "objects[0].capture"


def case_missing_reference_file(root):
    return check(base(root, objects="  - {name: r, type: reference, reference: scan.ply}\n")), \
        "objects[0].reference"


def case_truth_reference_without_synthetic(root):
    return check(base(root, objects="  - {name: r, type: reference, reference: truth}\n")), \
        "objects[0].reference"


def case_fail_on_check_number(root):
    return check(append(base(root), "fail_on_check: 1\n")), "fail_on_check"


def case_capture_file_missing(root):
    return check(spoil(base(root), "right: images/right.png", "right: images/nope.png")), \
        "captures[0].right"


# ----- session.yaml ------------------------------------------------------------------------------
def _session(root: Path, text: str) -> list[str]:
    p = base(root)
    (root / "calib" / "s1" / "session.yaml").write_text(text)
    return check(p)


def case_session_option_nan(root):
    return _session(root, SESSION + "options: {max_rms_px: .nan}\n"), "options.max_rms_px"


def case_session_square_nan(root):
    return _session(root, SESSION.replace("25.0", ".nan")), "board.square_mm"


def case_session_duplicate_key(root):
    return _session(root, SESSION + "left: 'x*.png'\n"), "duplicate key 'left'"


def case_session_billion_laughs(root):
    return _session(root, SESSION + "description: &l0 [a, a, a, a, a, a, a, a, a]\n" + LAUGHS), \
        "aliases expand"


def case_session_fifo(root):
    p = base(root)
    (root / "calib" / "s1" / "session.yaml").unlink()
    os.mkfifo(root / "calib" / "s1" / "session.yaml")
    return check(p), "FIFO"


def _rig(root: Path, old: str, new: str) -> list[str]:
    p = base(root)
    s1 = root / "calib" / "s1"
    (s1 / "rig.yaml").write_text(RIG.replace(old, new) if old else new)
    (s1 / "session.yaml").write_text(SESSION + "synthetic: rig.yaml\n")
    return check(p)


def case_rig_noise_nan(root):
    return _rig(root, "noise_sigma: 1.0", "noise_sigma: .nan"), "noise_sigma"


def case_rig_focal_nan(root):
    return _rig(root, "fx: 330.0", "fx: .nan"), "left"


def case_rig_image_size_zero(root):
    return _rig(root, "[320, 240]", "[0, 0]"), "image_size"


def case_rig_seed_text(root):
    return _rig(root, "seed: 3", "seed: abc"), "seed"


def case_rig_views_text(root):
    return _rig(root, "{views: 3}", "{views: many}"), "views"


def case_rig_not_yaml_mapping(root):
    return _rig(root, "", "- just\n- a list\n"), "rig.yaml"


# ----- scene files -------------------------------------------------------------------------------
def _scene(root: Path, old: str, new: str) -> list[str]:
    p = base(root, synthetic=True)
    spoil(p.parent / "scene.yaml", old, new)
    return check(p)


def case_scene_diameter_nan(root):
    return _scene(root, "diameter_mm: 120", "diameter_mm: .nan"), "objects[0].diameter_mm"


def case_scene_size_zero(root):
    return _scene(root, "[200, 150, 100]", "[200, 0, 100]"), "objects[1].size_mm"


def case_scene_position_inf(root):
    return _scene(root, "at_mm: [60, 250]", "at_mm: [.inf, 250]"), "objects[0].at_mm"


def case_scene_seed_text(root):
    return _scene(root, "seed: 1", "seed: one"), "seed"


def case_scene_light_nan(root):
    return _scene(root, "ambient: 0.35", "ambient: .nan"), "light.ambient"


def case_scene_camera_not_mapping(root):
    return _scene(root, "camera: {look_at_mm: [0, 100, 60], distance_mm: 1150, elevation_deg: 38}",
                  "camera: [1, 2]"), "camera"


def case_scene_texture_scale_nan(root):
    return _scene(root, "texture: speckle", "texture: {type: speckle, scale_mm: .nan}"), \
        "scale_mm"


def case_scene_duplicate_key(root):
    return _scene(root, "seed: 1\n", "seed: 1\nseed: 2\n"), "duplicate key 'seed'"


def case_scene_missing_rig(root):
    return _scene(root, "rig: rig.yaml", "rig: nope.yaml"), "nope.yaml"


# ----- commands: stereo, eval, init, calibrate, synth --------------------------------------------
def _pair(root: Path) -> list[str]:
    return [str(png(root / "l.png", 64, 48)), str(png(root / "r.png", 64, 48)),
            "--max-disparity", "16"]


def case_stereo_png_out(root):
    return ["stereo", *_pair(root), "--out", str(root / "x.png")], "--out"


def case_stereo_out_is_folder(root):
    (root / "d.pfm").mkdir(parents=True)
    return ["stereo", *_pair(root), "--out", str(root / "d.pfm")], "d.pfm"


def case_stereo_out_folder_missing(root):
    return ["stereo", *_pair(root), "--out", str(root / "no" / "x.pfm")], "no"


def case_stereo_confidence_jpeg(root):
    return ["stereo", *_pair(root), "--out", str(root / "x.pfm"), "--confidence",
            str(root / "c.jpg")], "--confidence"


def case_stereo_confidence_is_folder(root):
    (root / "c.png").mkdir(parents=True)
    return ["stereo", *_pair(root), "--out", str(root / "x.pfm"), "--confidence",
            str(root / "c.png")], "c.png"


def case_stereo_image_not_an_image(root):
    root.mkdir(parents=True, exist_ok=True)
    (root / "l.png").write_text("not an image")
    return ["stereo", str(root / "l.png"), str(root / "l.png"), "--max-disparity", "16", "--out",
            str(root / "x.pfm")], "l.png"


def case_stereo_image_declaring_20000_squared(root):
    import zlib

    raw = bytearray(png(root / "big.png").read_bytes())  # a valid header declaring 20000 x 20000
    raw[16:24] = (20000).to_bytes(4, "big") * 2
    raw[29:33] = zlib.crc32(bytes(raw[12:29])).to_bytes(4, "big")
    (root / "big.png").write_bytes(bytes(raw))
    return ["stereo", str(root / "big.png"), str(root / "big.png"), "--max-disparity", "16",
            "--out", str(root / "x.pfm")], "20000x20000 pixels"


def _middlebury(root: Path) -> Path:
    """A 2014-layout scene folder (im0, im1, disp0GT.pfm, mask0nocc) of 64 x 48 pixels."""
    from workflow.io.images import write_image, write_pfm

    scene = root / "mb" / "Toy-perfect"
    png(scene / "im0.png", 64, 48)
    png(scene / "im1.png", 64, 48)
    write_pfm(scene / "disp0GT.pfm", np.full((48, 64), 4.0, np.float32))
    write_image(scene / "mask0nocc.png", np.full((48, 64), 255, np.uint8))
    return scene


def case_eval_truncated_pfm(root):
    scene = _middlebury(root)
    raw = (scene / "disp0GT.pfm").read_bytes()
    (scene / "disp0GT.pfm").write_bytes(raw[:len(raw) // 2])
    return ["eval", str(root / "mb")], "disp0GT.pfm"


def case_eval_pfm_bad_header(root):
    scene = _middlebury(root)
    (scene / "disp0GT.pfm").write_bytes(b"P7\nhello\n")
    return ["eval", str(root / "mb")], "disp0GT.pfm"


def case_eval_pfm_huge_dimensions(root):
    scene = _middlebury(root)
    (scene / "disp0GT.pfm").write_bytes(b"Pf\n100000 100000\n-1.0\n" + b"\0" * 64)
    return ["eval", str(root / "mb")], "disp0GT.pfm"


def case_eval_pfm_zero_scale(root):
    scene = _middlebury(root)
    raw = (scene / "disp0GT.pfm").read_bytes()
    (scene / "disp0GT.pfm").write_bytes(raw.replace(b"-1.0", b"0.0", 1))
    return ["eval", str(root / "mb")], "disp0GT.pfm"


def case_eval_mask_size_differs(root):
    from workflow.io.images import write_image

    scene = _middlebury(root)
    write_image(scene / "mask0nocc.png", np.full((10, 10), 255, np.uint8))
    return ["eval", str(root / "mb")], "mask0nocc.png"


def case_eval_not_a_folder(root):
    root.mkdir(parents=True, exist_ok=True)
    (root / "f").write_text("x")
    return ["eval", str(root / "f")], "not a folder"


def case_init_on_a_file(root):
    root.mkdir(parents=True, exist_ok=True)
    (root / "afile").write_text("keep me")
    return ["init", str(root / "afile")], "afile"


def case_init_below_a_file(root):
    root.mkdir(parents=True, exist_ok=True)
    (root / "afile").write_text("keep me")
    return ["init", str(root / "afile" / "new")], "afile"


def case_init_existing_project(root):
    return ["init", str(base(root).parent)], "already exists"


def case_calibrate_no_session(root):
    (root / "empty").mkdir(parents=True)
    return ["calibrate", str(root / "empty")], "session"


def case_calibrate_session_nan(root):
    (root / "s").mkdir(parents=True)
    (root / "s" / "session.yaml").write_text(SESSION.replace("25.0", ".inf"))
    return ["calibrate", str(root / "s")], "board.square_mm"


def case_synth_scene_nan(root):
    root.mkdir(parents=True, exist_ok=True)
    (root / "rig.yaml").write_text(RIG)
    (root / "scene.yaml").write_text(SCENE.replace("diameter_mm: 120", "diameter_mm: .nan"))
    return ["synth", str(root / "scene.yaml"), "--out", str(root / "out")], "diameter_mm"


def case_synth_session_over_real_photos(root):
    s = root / "s"
    png(s / "images" / "left_01.png")  # real photos where the rendered views would go
    (s / "rig.yaml").write_text(RIG)
    (s / "session.yaml").write_text(SESSION + "synthetic: rig.yaml\n")
    return ["synth", str(s)], "images"


def case_synth_rig_bomb(root):
    root.mkdir(parents=True, exist_ok=True)
    (root / "rig.yaml").write_text(RIG + "x0: &l0 [a, a, a, a, a, a, a, a, a]\n" + LAUGHS)
    (root / "scene.yaml").write_text(SCENE)
    return ["synth", str(root / "scene.yaml"), "--out", str(root / "out")], "rig.yaml"


CASES = sorted((name[5:], fn) for name, fn in globals().items() if name.startswith("case_"))


def snapshot(root: Path) -> dict[str, str]:
    """Digest of every regular file under ``root`` (symlinks not followed)."""
    out = {}
    for dirpath, dirs, files in os.walk(root):
        for f in files:
            p = Path(dirpath) / f
            if p.is_symlink() or not p.is_file():
                out[str(p)] = "special"
                continue
            out[str(p)] = hashlib.sha256(p.read_bytes()).hexdigest()
    return out


@pytest.fixture
def alarm():
    """Fail a case that hangs (a FIFO read, a YAML bomb) after 20 s instead of blocking."""
    def ring(signum, frame):
        raise TimeoutError("the command hung for 20 s")
    old = signal.signal(signal.SIGALRM, ring)
    signal.alarm(20)
    yield
    signal.alarm(0)
    signal.signal(signal.SIGALRM, old)


def test_corpus_is_large_enough():
    assert len(CASES) >= 60


@pytest.mark.parametrize("name,case", CASES, ids=[n for n, _ in CASES])
def test_bad_input_is_refused_in_one_line(name, case, tmp_path, capsys, alarm):
    argv, expected = case(tmp_path)
    before = snapshot(tmp_path)
    capsys.readouterr()
    rc = main(argv)
    out, err = capsys.readouterr()
    assert rc != 0, (out, err)
    lines = [line for line in err.splitlines() if line.strip()]
    assert len(lines) == 1, err
    assert "Traceback" not in err
    assert lines[0].startswith("workflow: error: ")
    assert expected in lines[0], lines[0]
    after = snapshot(tmp_path)
    lost = {p for p in before if p not in after or after[p] != before[p]}
    assert not lost, f"files deleted or changed: {sorted(lost)}"


# ----- faults: folders the runner did not make, read-only and full disks, damaged state -------
def _toy(root: Path, extra: str = "") -> Path:
    root.mkdir(parents=True, exist_ok=True)
    (root / "l.png").write_bytes(b"l")
    (root / "r.png").write_bytes(b"r")
    (root / "project.yaml").write_text("schema_version: 1\nname: t\ncaptures:\n"
                                       "  - {name: c1, left: l.png, right: r.png}\n" + extra)
    return root / "project.yaml"


def _toy_runner(p: Path):
    from tests import toy_stages
    from workflow.pipeline.config import load_project
    from workflow.pipeline.runner import Runner

    return Runner(load_project(p, specs=toy_stages.SPECS), specs=toy_stages.SPECS, quiet=True)


def test_runner_never_replaces_a_folder_it_did_not_make(tmp_path):
    from workflow.core.errors import ConfigError

    p = _toy(tmp_path)
    (tmp_path / "work" / "b").mkdir(parents=True)
    (tmp_path / "work" / "b" / "mine.txt").write_text("user data")
    with pytest.raises(ConfigError, match="did not create"):
        _toy_runner(p).run()
    with pytest.raises(ConfigError, match="did not create"):
        _toy_runner(p).clean()
    assert (tmp_path / "work" / "b" / "mine.txt").read_text() == "user data"
    (tmp_path / "work" / "b" / "mine.txt").unlink()  # an empty folder is fine to replace
    items = {i.spec.name: i.status for i in _toy_runner(p).run()}
    assert items["b"] == "run" and items["a"] == "skip"  # a ran before b was refused
    assert (tmp_path / "work" / "b" / ".workflow-output").is_file()
    assert all(i.status == "skip" for i in _toy_runner(p).run())  # the mark is not output
    assert (tmp_path / "work" / "b") in _toy_runner(p).clean()


def test_clean_never_follows_a_symlink_out_of_the_project(tmp_path):
    from workflow.core.errors import ConfigError

    p = _toy(tmp_path / "proj")
    assert _toy_runner(p).run()
    outside = tmp_path / "outside"
    outside.mkdir()
    (outside / "precious.txt").write_text("keep")
    import shutil

    shutil.rmtree(tmp_path / "proj" / "work" / "b")
    (tmp_path / "proj" / "work" / "b").symlink_to(outside)
    with pytest.raises(ConfigError):
        _toy_runner(p).clean()
    assert (outside / "precious.txt").read_text() == "keep"
    # and a work/ that became a symlink after the check is refused by run and clean
    shutil.rmtree(tmp_path / "proj" / "work")
    (tmp_path / "proj" / "work").symlink_to(outside)
    from workflow.pipeline.config import load_project

    with pytest.raises(ConfigError, match="symlink"):
        load_project(p)
    assert (outside / "precious.txt").read_text() == "keep"


def test_damaged_lock_and_digest_files_mean_rerun_not_crash(tmp_path, capsys):
    p = _toy(tmp_path)
    assert _toy_runner(p).run()
    (tmp_path / "work" / "lock.json").write_text("[1, 2, 3]")
    (tmp_path / "work" / ".digests.json").write_text('{"x": 5, "y": [1, 2]}')
    items = _toy_runner(p).run()
    assert all(i.status == "run" and i.reason == "never run" for i in items)
    (tmp_path / "work" / "lock.json").write_text('{"a": 7}')
    (tmp_path / "work" / ".digests.json").write_text("[]")
    assert _toy_runner(p).plan()


def test_full_disk_is_one_line_and_resumes(tmp_path, monkeypatch, capsys):
    import errno

    from workflow.io import atomic

    p = base(tmp_path)
    real = atomic.os.fsync

    def full(fd):
        raise OSError(errno.ENOSPC, "No space left on device")

    monkeypatch.setattr(atomic.os, "fsync", full)
    capsys.readouterr()
    rc = main(["run", str(p), "--only", "calibrate"])
    err = capsys.readouterr().err.strip().splitlines()
    assert rc != 0 and "Traceback" not in "\n".join(err)
    assert len([e for e in err if e.startswith("workflow: error")]) == 1
    assert "no space left" in err[-1] and "free some disk space" in err[-1]
    monkeypatch.setattr(atomic.os, "fsync", real)
    assert (tmp_path / "proj" / "images" / "left.png").is_file()


READ_ONLY_CMDS = [["status"], ["run", "--dry-run"], ["run"], ["clean"]]
#: as root, permissions bind only without these capabilities (setpriv drops them)
_NO_OVERRIDE = ["setpriv", "--bounding-set=-dac_override,-dac_read_search,-fowner",
                "--inh-caps=-dac_override,-dac_read_search,-fowner", "--"]


@pytest.mark.skipif(os.geteuid() == 0 and not Path("/usr/bin/setpriv").exists(),
                    reason="as root, needs setpriv to make permissions bind")
@pytest.mark.parametrize("with_work", [False, True], ids=["fresh", "after-a-run"])
@pytest.mark.parametrize("cmd", READ_ONLY_CMDS, ids=[" ".join(c) for c in READ_ONLY_CMDS])
def test_read_only_project_is_one_line(tmp_path, cmd, with_work):
    """A project the user may read but not write (read-only medium, another user's project)."""
    p = base(tmp_path)
    if with_work:
        (p.parent / "work" / "calibrate").mkdir(parents=True)
        (p.parent / "work" / "lock.json").write_text("{}")
    before = snapshot(tmp_path)
    for d in [tmp_path] + [x for x in tmp_path.rglob("*") if x.is_dir()]:
        os.chmod(d, 0o555)
    try:
        env = dict(os.environ, PYTHONPATH=str(REPO))
        pre = _NO_OVERRIDE if os.geteuid() == 0 else []
        r = subprocess.run([*pre, sys.executable, "-m", "workflow", cmd[0], str(p), *cmd[1:]],
                           env=env, capture_output=True, text=True, timeout=120, check=False)
    finally:
        for d in [tmp_path] + [x for x in tmp_path.rglob("*") if x.is_dir()]:
            os.chmod(d, 0o755)
    assert "Traceback" not in r.stderr
    if cmd[0] == "status" or "--dry-run" in cmd:  # reading is all they need
        assert r.returncode == 0, r.stderr
    else:
        lines = r.stderr.strip().splitlines()
        assert r.returncode != 0 and len(lines) == 1, r.stderr
        assert "work" in lines[0] and "permission denied" in lines[0], lines[0]
    assert snapshot(tmp_path) == before
