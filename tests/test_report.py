"""The report stage on hand-made upstream folders: files, escaping, pictures that exist."""

import json
import logging
import re
from types import SimpleNamespace

import numpy as np
import pytest

from workflow.io.images import read_image, write_image, write_pfm
from workflow.io.mesh_io import write_ply
from workflow.core.camera import RectifiedGeometry
from workflow.io.rectified import write_geometry
from workflow.stages.objects import parse_objects
from workflow.stages.base import StageContext
from workflow.stages import report

EVIL = "<script>alert('x')</script> & co"


@pytest.fixture(scope="module")
def built(tmp_path_factory):
    import pyvista as pv

    root = tmp_path_factory.mktemp("report")
    cap = "cap<1>"
    for sub in ("rectify", "match", "mesh", "measure", "calibrate"):
        (root / sub / cap).mkdir(parents=True)
    geom = RectifiedGeometry(400.0, 160.0, 120.0, 160.0, 100.0, (320, 240))
    write_geometry(root / "rectify" / cap / "stereo.yaml", geom)
    rng = np.random.default_rng(0)
    img = rng.integers(0, 255, (240, 320, 3), dtype=np.uint8)
    write_image(root / "rectify" / cap / "left.png", img)
    write_image(root / "rectify" / cap / "right.png", np.roll(img, -8, axis=1))
    disp = np.full((240, 320), 8.0, np.float32)
    disp[:, :10] = np.inf
    write_pfm(root / "match" / cap / "disparity.pfm", disp)
    write_pfm(root / "match" / cap / "confidence.pfm", np.full((240, 320), 0.7, np.float32))
    (root / "match" / cap / "search_range.json").write_text(json.dumps(
        {"d_min": 3, "d_max": 41, "source": "automatic", "matches": 321}))
    (root / "calibrate" / "views.json").write_text(json.dumps({"warnings": [
        {"key": "options.min_coverage", "problem": "boards cover 28.6 % of the left image "
         "(recommended >= 30 %)", "fix": "add views with the board near the image corners"}]}))
    m = (pv.Sphere(radius=40, center=(0, 0, 500)) + pv.Cube(center=(90, 0, 520), x_length=60,
                                                             y_length=60, z_length=60)
         ).triangulate().clean()
    v = np.asarray(m.points, np.float32)
    f = m.faces.reshape(-1, 4)[:, 1:]
    src = np.where(v[:, 0] > 50, 2, 1).astype(np.uint8)
    col = np.full((len(v), 3), 200, np.uint8)
    write_ply(root / "mesh" / cap / "mesh.ply", v, f,
              {"red": col[:, 0], "green": col[:, 1], "blue": col[:, 2], "source": src},
              ("units: mm", "frame: rectified"))
    np.save(root / "measure" / cap / "ref.vertex_error_mm.npy",
            (0.2 * np.sin(v[:, 0] / 10)).astype(np.float32))
    objs = parse_objects([{"name": EVIL, "type": "sphere", "diameter_mm": 80,
                           "region": {"box_px": [100, 60, 220, 180]}}], path="p.yaml")
    meas = [{"name": EVIL, "type": "sphere", "capture": cap, "pass": False, "points_used": 1234,
             "problem": "form <bad>", "vertex_error": f"{cap}/ref.vertex_error_mm.npy",
             "quantities": [{"quantity": "diameter (probing error size)", "measured": 80.5,
                             "true": 80.0, "error": 0.5, "error_pct": 0.625, "unit": "mm",
                             "tolerance": 0.4, "pass": False}]}]
    (root / "measure" / "measurements.json").write_text(json.dumps(meas))
    project = SimpleNamespace(name=EVIL, path=root / "project.yaml", root=root,
                              work_dir=root / "work", objects=objs,
                              captures=(SimpleNamespace(name=cap),))
    out = root / "report_out"
    out.mkdir()
    ctx = StageContext(spec=report.SPEC, project=project,
                       params=report.ReportParams(views=("camera", "top"),
                                                  render_size_px=(320, 240)),
                       inputs={s: root / s for s in ("rectify", "match", "mesh", "measure",
                                                     "calibrate")},
                       out=out, log=logging.getLogger("test"), quiet=True)
    report.run(ctx)
    return out, ctx


@pytest.mark.slow
def test_outputs_exist_and_pictures_resolve(built):
    out, ctx = built
    page = (out / "index.html").read_text()
    srcs = re.findall(r"<img src='([^']+)'", page)
    # 2 views + 2 colour (camera, front-left) + depth + depth over the photograph + source +
    # error renders, rectified pair, regions, disparity, confidence
    assert len(srcs) == 12 == ctx.metrics["figures"]
    for s in srcs:
        img = read_image(out / s)
        assert img.shape[0] > 100 and img.std() > 5   # a picture, not a blank canvas
    assert json.loads((out / "measurements.json").read_text())[0]["points_used"] == 1234


@pytest.mark.slow
def test_project_strings_are_escaped(built):
    out, _ = built
    page = (out / "index.html").read_text()
    assert "<script>" not in page and "&lt;script&gt;" in page
    assert "form &lt;bad&gt;" in page and "FAIL" in page
    md = (out / "summary.md").read_text()
    row = "| 80.500 | 80.000 | 0.500 | 0.62 | 0.400 | mm | FAIL | 1234 |"
    assert "**FAIL**" in md and row in md


@pytest.mark.slow
def test_error_render_uses_a_diverging_map(built):
    out, _ = built
    err = read_image(next((out / "img").glob("*_mesh_error_*.png")))
    b, g, r = (err[..., k].astype(int) for k in range(3))
    # RdBu_r: both strongly red and strongly blue pixels appear on the mesh
    assert ((r - b) > 80).sum() > 200 and ((b - r) > 80).sum() > 200


@pytest.mark.slow
def test_calibration_warnings_and_search_ranges_are_shown(built):
    out, _ = built
    page = (out / "index.html").read_text()
    warning = ("boards cover 28.6 % of the left image (recommended &gt;= 30 %); add views with "
               "the board near the image corners")
    # prominent: above the first picture, in its own box
    assert "Calibration warnings" in page and warning in page
    assert page.index(warning) < page.index("<img ")
    line = "search range: 3..41 px (automatic, from 321 feature matches)"
    assert f"cap&lt;1&gt;: {line}" in page
    md = (out / "summary.md").read_text()
    assert "**Calibration warnings**" in md and f"- cap<1>: {line}" in md


def test_range_line_says_where_the_range_came_from():
    assert report.range_line({"d_min": 0, "d_max": 24, "source": "project.yaml"}) == \
        "search range: 0..24 px (set in project.yaml)"
    assert "a quarter of the image width: no automatic range from 2 feature matches" in \
        report.range_line({"d_min": 0, "d_max": 32, "source": "fallback", "matches": 2})


@pytest.mark.slow
def test_captures_after_detail_captures_get_one_disparity_figure(built, tmp_path):
    out, ctx = built
    root = out.parent
    for cap in ("b", "c"):                      # only a matched disparity: nothing else is read
        (root / "match" / cap).mkdir(exist_ok=True)
        write_pfm(root / "match" / cap / "disparity.pfm", np.full((240, 320), 5.0, np.float32))
    project = SimpleNamespace(**{**vars(ctx.project), "captures": (
        *ctx.project.captures, SimpleNamespace(name="b"), SimpleNamespace(name="c"))})
    ctx2 = StageContext(spec=report.SPEC, project=project, params=ctx.params,
                        inputs=ctx.inputs, out=tmp_path, log=logging.getLogger("test"), quiet=True)
    report.run(ctx2)
    names = sorted(p.name for p in (tmp_path / "img").iterdir())
    # the first capture's 12 figures as before, then one small figure per other capture
    assert ctx2.metrics["figures"] == 14
    assert [n for n in names if n[:2] in ("b_", "c_")] == ["b_disparity_match.png",
                                                           "c_disparity_match.png"]
    full = [n for n in names if n.endswith("_disparity_match.png") and n[:2] not in ("b_", "c_")]
    # half the width of the first capture's disparity figure
    assert (read_image(tmp_path / "img" / "b_disparity_match.png").shape[1]
            < 0.6 * read_image(tmp_path / "img" / full[0]).shape[1])
