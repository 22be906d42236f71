"""The measure stage on a ray-cast scene with exact truth (box, sphere, plate, board, two points).

The scene is ray-cast analytically into an ideal rectified pair (f = 800 px, B = 120 mm), so the
disparity, the triangulated points and every true dimension are known exactly; the stage runs on
hand-made upstream folders with a hand-made StageContext.
"""

import json
import logging
from pathlib import Path
from types import SimpleNamespace

import cv2
import numpy as np
import pytest

from workflow.core.camera import RectifiedGeometry
from workflow.core.triangulate import cloud_vertex_attributes, points_from_disparity
from workflow.io.images import write_image, write_pfm
from workflow.io.mesh_io import write_ply
from workflow.io.points_io import ply_comments
from workflow.io.rectified import write_geometry
from workflow.stages import measure
from workflow.stages.base import StageContext
from workflow.stages.objects import parse_objects

W, H, F, B = 800, 600, 800.0, 120.0
GEOM = RectifiedGeometry(F, W / 2, H / 2, W / 2, B, (W, H))
BOX_EDGES = np.array([200.0, 150.0, 100.0])
BOX_C = np.array([-170.0, -40.0, 800.0])
BOX_R = cv2.Rodrigues(np.array([0.5, -0.6, 0.15]))[0]     # three faces face the camera
SPHERE_C, SPHERE_D = np.array([120.0, -90.0, 700.0]), 120.0
PLATE_N = np.array([0.0, -0.8, -0.6])                      # plate: n . X = d, tilted floor
PLATE_D = float(PLATE_N @ np.array([0.0, 150.0, 900.0]))
BOARD_SQ, BOARD_INNER = 25.0, (7, 5)


def _rays():
    u, v = np.meshgrid(np.arange(W, dtype=float), np.arange(H, dtype=float))
    d = np.stack([(u - GEOM.cx_px) / F, (v - GEOM.cy_px) / F, np.ones_like(u)], axis=-1)
    return d


def _depth() -> np.ndarray:
    """Z (mm) of the nearest surface along every left-camera ray (inf: none)."""
    d = _rays()
    t_best = np.full((H, W), np.inf)
    # sphere
    b = d @ SPHERE_C
    dd = (d ** 2).sum(-1)
    disc = b ** 2 - dd * (SPHERE_C @ SPHERE_C - (SPHERE_D / 2) ** 2)
    t = np.where(disc >= 0, (b - np.sqrt(np.maximum(disc, 0))) / dd, np.inf)
    t_best = np.minimum(t_best, np.where(t > 0, t, np.inf))
    # oriented box: slabs in box coordinates
    o = -BOX_C @ BOX_R            # ray origin (camera centre) in box coordinates
    db = d @ BOX_R
    with np.errstate(divide="ignore", invalid="ignore"):
        t1 = (-BOX_EDGES / 2 - o) / db
        t2 = (BOX_EDGES / 2 - o) / db
    tn = np.minimum(t1, t2).max(-1)
    tf = np.maximum(t1, t2).min(-1)
    t_best = np.minimum(t_best, np.where((tn <= tf) & (tn > 0), tn, np.inf))
    # plate (infinite tilted floor, the background)
    t = PLATE_D / (d @ PLATE_N)
    t_best = np.minimum(t_best, np.where(t > 0, t, np.inf))
    return t_best  # d has z = 1, so t is Z


def _board_images():
    """Left/right rectified views of a chessboard on a slanted plane (homography warps)."""
    cols, rows = BOARD_INNER
    px_per_mm = 8
    sq = int(BOARD_SQ * px_per_mm)
    tex = np.kron((np.indices((rows + 1, cols + 1)).sum(0) % 2) * 255,
                  np.ones((sq, sq))).astype(np.uint8)
    tex = np.pad(tex, sq // 2, constant_values=255)
    R = cv2.Rodrigues(np.array([0.35, 0.3, 0.05]))[0]
    t = np.array([-120.0, -80.0, 650.0])
    K = np.array([[F, 0, GEOM.cx_px], [0, F, GEOM.cy_px], [0, 0, 1]])
    # texture pixel -> board mm (origin at the first inner corner)
    S = np.array([[1 / px_per_mm, 0, -(sq // 2 + sq) / px_per_mm],
                  [0, 1 / px_per_mm, -(sq // 2 + sq) / px_per_mm], [0, 0, 1]])
    out = []
    for cam_x in (0.0, B):
        tc = t - [cam_x, 0, 0]
        Hm = K @ np.c_[R[:, :2], tc] @ S
        img = cv2.warpPerspective(tex, Hm, (W, H), flags=cv2.INTER_AREA, borderValue=160)
        out.append(cv2.cvtColor(img, cv2.COLOR_GRAY2BGR))
    n = R[:, 2]
    z = (n @ t) / (_rays() @ n)          # depth of the board plane along every left ray
    return out[0], out[1], z


@pytest.fixture(scope="module")
def upstream(tmp_path_factory):
    root = tmp_path_factory.mktemp("measure")
    rng = np.random.default_rng(0)
    grey = np.full((H, W, 3), 128, np.uint8)
    for cap, (left, right, z) in {"scene": (grey, grey, _depth()),
                                  "board": _board_images()}.items():
        disp = (F * B / z).astype(np.float32)
        disp += rng.normal(0, 0.05, disp.shape).astype(np.float32)   # sub-pixel matching noise
        disp[~np.isfinite(z)] = np.inf
        for sub in ("rectify", "match", "triangulate"):
            (root / sub / cap).mkdir(parents=True)
        write_geometry(root / "rectify" / cap / "stereo.yaml", GEOM)
        write_image(root / "rectify" / cap / "left.png", left)
        write_image(root / "rectify" / cap / "right.png", right)
        write_pfm(root / "match" / cap / "disparity.pfm", disp)
        cloud = points_from_disparity(disp, GEOM, left_bgr=left)
        write_ply(root / "triangulate" / cap / "points.ply", cloud.points_mm.astype(np.float32),
                  None, cloud_vertex_attributes(cloud), ply_comments("rectified", cap))
    return root


def _project(root: Path, objects: list) -> SimpleNamespace:
    objs = parse_objects(objects, path=str(root / "project.yaml"))
    caps = (SimpleNamespace(name="scene"), SimpleNamespace(name="board"))
    return SimpleNamespace(objects=objs, captures=caps, root=root, path=root / "project.yaml")


def _run(root: Path, objects: list, points: str = "all") -> tuple[list, StageContext]:
    out = root / f"out_{len(list(root.glob('out_*')))}"
    out.mkdir()
    ctx = StageContext(spec=measure.SPEC, project=_project(root, objects),
                       params=measure.MeasureParams(points=points),
                       inputs={s: root / s for s in ("triangulate", "rectify", "match")}, out=out,
                       log=logging.getLogger("test"), quiet=True)
    measure.run(ctx)
    return json.loads((out / "measurements.json").read_text()), ctx


def _project_px(p):
    return p[0] * F / p[2] + GEOM.cx_px, p[1] * F / p[2] + GEOM.cy_px


def _bbox_px(centre, half):
    """Image box of a sphere/box around ``centre`` (rough, for the region)."""
    corners = [centre + (2 * np.array(s) - 1) * half for s in np.ndindex(2, 2, 2)]
    us, vs = zip(*[_project_px(c) for c in corners])
    return [min(us) - 5, min(vs) - 5, max(us) + 5, max(vs) + 5]


def test_box_sphere_plane_within_tolerance(upstream):
    half = np.abs(BOX_R) @ BOX_EDGES / 2
    plate_pt = np.array([0.0, 150.0, 900.0])
    objs = [
        {"name": "crate", "type": "box", "edges_mm": BOX_EDGES.tolist(),
         "region": {"box_mm": [(BOX_C - half - 3).tolist(), (BOX_C + half + 3).tolist()]}},
        {"name": "ball", "type": "sphere", "diameter_mm": SPHERE_D,
         "region": {"box_px": _bbox_px(SPHERE_C, SPHERE_D / 2)}},
        {"name": "floor", "type": "plane", "tolerance_mm": 2.0,
         "region": {"polygon_px": [[300, 560], [700, 560], [700, 590], [300, 590]]}},
    ]
    res, ctx = _run(upstream, objs)
    by = {r["name"]: r for r in res}
    edges = [q for q in by["crate"]["quantities"]]
    # the rig's resolution, not the object's tolerance: each end of an edge is found to half a
    # pixel's footprint (Z / f = 1 mm at the box's Z = 800 mm), so an edge's length to one
    # footprint; the 0.05 px disparity noise (0.33 mm of depth at 800 mm) averages out over the
    # > 10000 points of a face (measured errors -0.47, -0.24, -0.21 mm)
    footprint_mm = BOX_C[2] / F
    assert [q["true"] for q in edges] == [200.0, 150.0, 100.0]
    assert all(abs(q["error"]) < footprint_mm for q in edges), edges
    assert by["crate"]["faces_seen"] == 3 and by["crate"]["points_used"] > 10000
    d = by["ball"]["quantities"][0]
    # 1 % of 120 mm; the fitted diameter on a visible cap with 0.25 mm noise is good to ~0.1 mm
    assert d["pass"] and abs(d["error"]) < 0.3 and by["ball"]["points_used"] > 5000
    assert by["ball"]["quantities"][1]["quantity"].startswith("form")
    fl = by["floor"]["quantities"][0]
    # a perfect plane: the flatness is the range of the noise, 5.9 sigma of Gaussian noise after
    # the 0.3 % exclusion; sigma = dZ (0.05 px of disparity) times |n . ray| across the region
    z = _depth()[560:590, 300:700]
    v = np.arange(560, 590)[:, None]
    ray_n = np.abs(PLATE_N[1] * (v - GEOM.cy_px) / F + PLATE_N[2])
    sigma = float(np.mean(z ** 2 / (F * B) * 0.05 * ray_n))
    assert fl["measured"] == pytest.approx(5.9 * sigma, rel=0.15) and fl["pass"]
    assert ctx.metrics["checks_failed"] == 0


def test_board_square_size_from_right_corners_and_from_disparity(upstream):
    objs = [{"name": m, "type": "checkerboard", "inner_corners": list(BOARD_INNER),
             "square_mm": BOARD_SQ, "capture": "board", "method": m}
            for m in ("right", "disparity")]
    res, _ = _run(upstream, objs)
    for r in res:
        q = r["quantities"][0]
        # 0.5 % is the real-data target; corners on an ideal rectified pair are good to ~0.05 px
        # and the disparity noise (0.05 px) averages over the 82 corner pairs
        assert r["points_used"] == 35 and abs(q["error_pct"]) < 0.3 and q["pass"], r
    assert res[0]["corner_row_difference_px"] < 0.1


def test_distance_table_and_failed_check(upstream):
    # two points on the floor plate: solve for the floor point on the rays of two pixels
    px = [(250.0, 560.0), (620.0, 575.0)]
    rays = [np.array([(u - GEOM.cx_px) / F, (v - GEOM.cy_px) / F, 1.0]) for u, v in px]
    true = [r * PLATE_D / (r @ PLATE_N) for r in rays]
    dist = float(np.linalg.norm(true[0] - true[1]))
    objs = [{"name": "tape", "type": "distance", "points_px": [list(p) for p in px],
             "distance_mm": dist, "true_xyz_mm": [t.tolist() for t in true]},
            {"name": "wrong", "type": "distance", "points_px": [list(p) for p in px],
             "distance_mm": dist + 10, "tolerance_mm": 1.0}]
    res, ctx = _run(upstream, objs)
    tape, wrong = res
    # the median of a 5x5 window on a plane is the centre point to ~0.1 mm (noise / 5)
    assert abs(tape["quantities"][0]["error"]) < 0.5 and tape["pass"]
    names = [q["quantity"] for q in tape["quantities"]]
    assert names[1:4] == ["point 1 x", "point 1 y", "point 1 z"] and "mean |error| z" in names
    assert wrong["pass"] is False and ctx.metrics["checks_failed"] == 1
    assert abs(wrong["quantities"][0]["error"] + 10) < 0.5


def test_empty_region_is_reported_not_crashed(upstream):
    res, ctx = _run(upstream, [{"name": "ghost", "type": "sphere", "diameter_mm": 50,
                                "region": {"box_mm": [[1000, 1000, 1000], [1100, 1100, 1100]]}}])
    assert res[0]["pass"] is False and "0 points in the region" in res[0]["problem"]
    assert res[0]["quantities"][0]["measured"] is None and ctx.warnings


def test_every_object_type_has_a_measurer_and_fused_types_need_no_image():
    from workflow.stages.measuring.measurable import ON_FUSED, FusedModel
    from workflow.stages.measuring.measurers import MEASURERS
    from workflow.stages.objects import OBJECT_TYPES

    # the registry covers exactly the types project.yaml accepts
    assert set(MEASURERS) == set(OBJECT_TYPES)
    assert set(ON_FUSED) <= set(MEASURERS)
    # image measurements (board corners, picked pixels) never run on the fused model
    assert not {"checkerboard", "distance"} & set(ON_FUSED)
    assert FusedModel.closed and FusedModel(None).incidence_limit(70.0) is None
