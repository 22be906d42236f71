"""Measuring on a fused (closed) model: surface sampling, the closed-box fit, the measure stage.

Truth: a scene built from an exact signed distance function (a box and a sphere standing on a
floor slab) whose zero level set is extracted like the fuse stage does (VTK flying edges), then
tilted, turned and moved in front of the camera, with seeded noise on the vertices. The faces of
the box are planes of the SDF, so the mesh lies on them up to the added noise.
"""

from __future__ import annotations

import json
import logging
from types import SimpleNamespace

import cv2
import numpy as np
import pytest

from workflow.core.errors import ConfigError
from workflow.core.fit import fit_closed_box
from workflow.core.fuse import zero_surface
from workflow.core.sampling import sample_surface
from workflow.io.mesh_io import write_ply
from workflow.stages import measure
from workflow.stages.base import StageContext
from workflow.stages.measuring.measurers import quantity
from workflow.stages.objects import parse_objects

EDGES = np.array([120.0, 80.0, 60.0])          # box x, y, z (z up), standing on the floor z = 0
BOX_C, YAW = np.array([-45.0, -5.0, 30.0]), np.radians(25.0)
SPHERE_C, SPHERE_D = np.array([70.0, 15.0, 36.0]), 72.0   # resting on the floor
VOXEL, NOISE = 1.5, 0.3                        # mm
POSE_R = cv2.Rodrigues(np.array([1.9, -0.25, 0.3]))[0]   # scene -> camera: tilted and turned
POSE_T = np.array([10.0, -20.0, 700.0])


def _box_sdf(p, centre, half, yaw=0.0):
    c, s = np.cos(yaw), np.sin(yaw)
    r = np.array([[c, -s, 0], [s, c, 0], [0, 0, 1.0]])
    q = np.abs((p - centre) @ r) - half
    return np.linalg.norm(np.maximum(q, 0), axis=-1) + np.minimum(q.max(axis=-1), 0)


def _scene(floor: bool = True):
    """(vertices in the camera frame, faces) of the closed zero surface of the scene SDF."""
    lo, hi = np.array([-150.0, -120.0, -40.0]), np.array([150.0, 120.0, 90.0])
    axes = [np.arange(lo[i], hi[i] + VOXEL / 2, VOXEL) for i in range(3)]
    zz, yy, xx = np.meshgrid(axes[2], axes[1], axes[0], indexing="ij")
    p = np.stack([xx, yy, zz], axis=-1)
    sdf = _box_sdf(p, BOX_C, EDGES / 2, YAW)
    sdf = np.minimum(sdf, np.linalg.norm(p - SPHERE_C, axis=-1) - SPHERE_D / 2)
    if floor:
        sdf = np.minimum(sdf, _box_sdf(p, np.array([0.0, 0.0, -15.0]),
                                       np.array([140.0, 110.0, 15.0])))
    v, f = zero_surface(sdf.astype(np.float32), lo, VOXEL)
    v = v + np.random.default_rng(1).normal(0.0, NOISE, v.shape)
    return v @ POSE_R.T + POSE_T, f


def _to_cam(p):
    return np.asarray(p) @ POSE_R.T + POSE_T


def _region(points, margin):
    pts = _to_cam(points)
    return {"box_mm": [(pts.min(axis=0) - margin).tolist(), (pts.max(axis=0) + margin).tolist()]}


def _box_corners():
    c, s = np.cos(YAW), np.sin(YAW)
    r = np.array([[c, -s, 0], [s, c, 0], [0, 0, 1.0]])
    return BOX_C + (np.array(list(np.ndindex(2, 2, 2))) - 0.5) * EDGES @ r.T


@pytest.fixture(scope="module")
def scene():
    return _scene()


def test_sample_surface_is_uniform_by_area_with_face_normals():
    v = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [10, 0, 0], [13, 0, 0], [10, 2, 0.0]])
    f = np.array([[0, 1, 2], [3, 4, 5]])           # areas 0.5 and 3
    pts, nrm = sample_surface(v, f, 70000, seed=3)
    share = np.mean(pts[:, 0] >= 10)
    # binomial spread of the share: sqrt(p (1 - p) / n) = 0.0013; 5 sigma
    assert abs(share - 3 / 3.5) < 0.0065
    small = pts[pts[:, 0] < 10]
    assert np.all(small[:, :2] >= -1e-12) and np.all(small.sum(axis=1) <= 1 + 1e-12)
    # inside the triangle, uniformly: the mean is the centroid (1/3, 1/3); sigma ~ 0.24/sqrt(n)
    assert np.allclose(small[:, :2].mean(axis=0), 1 / 3, atol=0.01)
    assert np.allclose(nrm, [0, 0, 1])


def test_closed_box_on_a_floor_recovers_the_edges(scene):
    v, f = scene
    fuse = SimpleNamespace(name="fused")
    region = parse_objects([{"name": "b", "type": "box", "edges_mm": EDGES.tolist(),
                             "region": _region(_box_corners(), 25.0)}], path="p.yaml")[0]
    lo, hi = (np.asarray(x) for x in region.spec.region.values)
    pts, nrm = sample_surface(v, f, 60000, seed=0)
    keep = np.all((pts >= lo) & (pts <= hi), axis=1)
    fit = fit_closed_box(pts[keep], nrm[keep])
    del fuse
    assert fit is not None and not fit.missing
    # each face bound is a median of >= 500 samples with 0.3 mm noise (1.25 x 0.3 / sqrt(500)
    # = 0.017 mm), an edge the difference of two: 0.024 mm; 0.1 mm is 4 sigma
    np.testing.assert_allclose(np.sort(fit.edges_mm), np.sort(EDGES), atol=0.1)
    up = np.argmin(np.abs(fit.edges_mm - EDGES[2]))
    assert sum(fit.support[up]) == 1                 # the bottom came from the floor
    assert sum(map(sum, fit.support)) == 1
    true_up = POSE_R[:, 2]
    # the axes are refitted on >= 1000 samples per face over 60-120 mm: well below 0.3 deg
    assert np.degrees(np.arccos(abs(fit.axes[up] @ true_up))) < 0.3


@pytest.mark.slow
def test_closed_box_without_a_face_or_a_floor_is_a_problem(tmp_path):
    v, f = _scene(floor=False)
    # remove the bottom face: the model is open there and nothing supports the box
    bottom = _to_cam(BOX_C - [0, 0, EDGES[2] / 2])
    down = -POSE_R[:, 2]
    c = v[f].mean(axis=1)
    f = f[np.abs((c - bottom) @ down) > 1.5]
    pts, nrm = sample_surface(v, f, 60000, seed=0)
    lo, hi = (np.asarray(x) for x in _region(_box_corners(), 10.0)["box_mm"])
    keep = np.all((pts >= lo) & (pts <= hi), axis=1)
    fit = fit_closed_box(pts[keep], nrm[keep])
    assert fit is not None and len(fit.missing) == 1
    rec, = _stage(tmp_path, v, f, [{"name": "box", "type": "box", "edges_mm": EDGES.tolist(),
                                    "region": _region(_box_corners(), 10.0)}])
    assert rec["pass"] is False and "no face and no supporting surface" in rec["problem"]
    assert all(q["measured"] is None for q in rec["quantities"])


def _stage(tmp_path, v, f, objects, captures=("cap_a", "cap_b")):
    (tmp_path / "fuse").mkdir(exist_ok=True)
    write_ply(tmp_path / "fuse" / "mesh.ply", v.astype(np.float32), f, None,
              ("units: mm", "frame: original", "capture: cap_a"))
    out = tmp_path / f"out_{len(list(tmp_path.glob('out_*')))}"
    out.mkdir()
    project = SimpleNamespace(objects=parse_objects(objects, path=str(tmp_path / "p.yaml")),
                              captures=tuple(SimpleNamespace(name=c) for c in captures),
                              root=tmp_path, path=tmp_path / "p.yaml")
    ctx = StageContext(spec=measure.SPEC, project=project,
                       params=measure.MeasureParams(surface_samples=60000),
                       inputs={s: tmp_path / s for s in ("triangulate", "rectify", "match",
                                                         "fuse")},
                       out=out, log=logging.getLogger("test"), quiet=True)
    measure.run(ctx)
    return json.loads((out / "measurements.json").read_text())


@pytest.mark.slow
def test_stage_measures_box_and_sphere_on_the_fused_model(tmp_path, scene):
    v, f = scene
    sphere_box = [SPHERE_C - SPHERE_D / 2 - 8, SPHERE_C + SPHERE_D / 2 + 8]
    recs = _stage(tmp_path, v, f, [
        {"name": "box", "type": "box", "edges_mm": EDGES.tolist(),
         "region": _region(_box_corners(), 25.0)},
        {"name": "ball", "type": "sphere", "diameter_mm": SPHERE_D,
         "region": _region(np.array(sphere_box), 0.0)}])
    box, ball = recs
    assert box["capture"] == ball["capture"] == "fused"
    assert box["pass"] and ball["pass"], (box, ball)
    got = np.array([q["measured"] for q in box["quantities"]])
    np.testing.assert_allclose(got, np.sort(EDGES)[::-1], atol=0.1)   # as in the fit test
    # a sphere fit on ~20 000 samples with 0.3 mm noise: the radius to ~0.003 mm; the mesh's
    # chords lie inside the sphere by r (1 - cos) ~ voxel^2 / (8 r) = 0.008 mm; 0.05 mm
    assert abs(ball["quantities"][0]["measured"] - SPHERE_D) < 0.05


def test_image_region_without_capture_on_a_fused_project_is_a_config_error(tmp_path, scene):
    v, f = scene
    with pytest.raises(ConfigError, match="box_mm"):
        _stage(tmp_path, v, f, [{"name": "box", "type": "box", "edges_mm": [1, 2, 3],
                                 "region": {"box_px": [0, 0, 10, 10]}}])


@pytest.mark.slow
def test_decimated_model_stays_closed_and_measures_the_same(scene):
    from workflow.core.fuse import is_closed
    from workflow.stages.fuse import FuseParams, decimate

    v, f = scene
    dv, df = decimate(v, f, 20000, FuseParams().max_quadric_error_mm2)
    # the error bound stops it above the target (the vertices carry 0.3 mm noise), still a
    # fifth of the triangles
    assert is_closed(df) and 20000 <= len(df) < len(f) / 5
    lo, hi = (np.asarray(x) for x in _region(_box_corners(), 25.0)["box_mm"])
    edges = []
    for verts, faces in ((v, f), (dv, df)):
        pts, nrm = sample_surface(verts, faces, 60000, seed=0)
        keep = np.all((pts >= lo) & (pts <= hi), axis=1)
        edges.append(np.sort(fit_closed_box(pts[keep], nrm[keep]).edges_mm))
    # the truth tolerance of the fit test, for both: decimation moves no face measurably
    np.testing.assert_allclose(edges, [np.sort(EDGES)] * 2, atol=0.1)


@pytest.mark.slow
def test_report_renders_the_fused_model_and_lists_its_rows(tmp_path, scene):
    from workflow.io.images import read_image
    from workflow.stages import fuse, report

    v, f = fuse.decimate(*scene, 20000)
    (tmp_path / "fuse").mkdir()
    grey = np.full(len(v), 150, np.uint8)
    write_ply(tmp_path / "fuse" / "mesh.ply", v.astype(np.float32), f,
              {"red": grey, "green": (v[:, 0] % 255).astype(np.uint8), "blue": grey},
              ("units: mm", "frame: original", "capture: cap_a"))
    (tmp_path / "measure").mkdir()
    rows = [{"name": "box", "type": "box", "capture": "fused", "pass": True, "points_used": 9,
             "problem": None, "quantities": [quantity("edge 1", 120.02, 120.0, "mm", 0.6)]}]
    (tmp_path / "measure" / "measurements.json").write_text(json.dumps(rows))
    project = SimpleNamespace(name="t", path=tmp_path / "p.yaml", root=tmp_path,
                              work_dir=tmp_path / "work", objects=(), captures=())
    out = tmp_path / "report"
    out.mkdir()
    ctx = StageContext(spec=report.SPEC, project=project,
                       params=report.ReportParams(render_size_px=(320, 240), fused_views=2),
                       inputs={s: tmp_path / s for s in ("rectify", "fuse", "measure")}, out=out,
                       log=logging.getLogger("test"), quiet=True)
    report.run(ctx)
    shots = sorted((out / "img").glob("fused_*.png"))
    assert len(shots) == 3 == ctx.metrics["figures"]          # 2 turned views + shaded top
    a, b = (read_image(s).astype(float) for s in shots[:2])
    assert a.std() > 5 and np.abs(a - b).mean() > 2           # pictures, and not the same one
    assert "<td class=l>fused</td>" in (out / "index.html").read_text()
    assert "| box | fused | edge 1 |" in (out / "summary.md").read_text()
