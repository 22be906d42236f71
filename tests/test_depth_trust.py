"""Trusted depth: per-point depth uncertainty, the trust flag, and what the mesh keeps.

Truth is synthetic: exact disparities (depth from ``Z = f B / d``) and a textured step pair
(:func:`tests.synthetic.step_pair`) matched by the package's window matcher.
"""

from __future__ import annotations

import logging
from types import SimpleNamespace

import numpy as np
import pytest

from tests.synthetic import step_pair
from workflow.core import depth_trust as D
from workflow.core import mesh as M
from workflow.core import triangulate as T
from workflow.core.camera import RectifiedGeometry
from workflow.io import mesh_io
from workflow.io.points_io import read_points
from workflow.stages.base import StageContext
from workflow.stages.project import CaptureConfig

F_PX, B_MM = 1000.0, 100.0


def geometry(w, h):
    return RectifiedGeometry(F_PX, w / 2 - 0.5, h / 2 - 0.5, w / 2 - 0.5, B_MM, (w, h))


def test_depth_sigma_is_the_disparity_sigma_times_the_depth_step():
    g = geometry(8, 1)
    z = np.array([500.0, 1000.0, 2000.0, 4000.0])
    src = np.array([1, 1, 2, 3])
    conf = np.array([1.0, 0.25, 0.0, 0.0])
    s = D.depth_sigma(z, np.c_[np.zeros(4), np.arange(4)].astype(int), src, conf, (), g)
    o = D.TrustOptions()
    sigma_d = np.array([o.matched_sigma_px, o.matched_sigma_px / 0.5, o.plane_sigma_px,
                        o.interpolated_sigma_px])
    # dZ/dd of Z = f B / d is Z^2 / (f B); no discontinuity in an empty map list
    np.testing.assert_allclose(s.sigma_z_mm, z ** 2 / (F_PX * B_MM) * sigma_d, rtol=1e-6)
    np.testing.assert_allclose(s.sigma_noise_z_mm, s.sigma_z_mm, rtol=1e-6)
    np.testing.assert_array_equal(s.trusted, (s.sigma_z_mm <= 0.01 * z).astype(np.uint8))
    # a confidence of 0 counts as the floor 0.05, not as infinite uncertainty
    low = D.noise_sigma_px(np.array([1]), np.array([0.0]))
    assert low[0] == pytest.approx(o.matched_sigma_px / np.sqrt(D.CONFIDENCE_FLOOR))


def test_a_discontinuity_adds_half_its_jump_within_the_support_radius():
    d = np.full((20, 40), 10.0)
    d[:, 20:] = 30.0                       # a 20 px jump between columns 19 and 20
    d[5, 5] = 10.9                         # a 0.9 px step is no discontinuity
    jump = D.nearby_jump_px(d, 3)
    assert (jump[:, 17:23] == 20.0).all()  # columns 16..23 are within 3 px of the pair
    assert (jump[:, :16] == 0).all() and (jump[:, 24:] == 0).all()
    g = geometry(40, 20)
    z = F_PX * B_MM / d[10]
    rc = np.c_[np.full(40, 10), np.arange(40)]
    s = D.depth_sigma(z, rc, np.ones(40), np.ones(40), (d,), g,
                      D.TrustOptions(support_radius_px=3, edge_confidence=None,
                                     ring_radius_px=0))
    step = z ** 2 / (F_PX * B_MM)
    expected = step * np.hypot(D.TrustOptions().matched_sigma_px, jump[10] / 2)
    np.testing.assert_allclose(s.sigma_z_mm, expected, rtol=1e-6)
    np.testing.assert_allclose(s.sigma_noise_z_mm, step * D.TrustOptions().matched_sigma_px,
                               rtol=1e-6)


def test_the_default_support_radius_is_the_default_matchers_footprint():
    # the sub-pixel value of a match averages census costs over a square of census windows, so
    # a surface that far away (half the square's side plus half the census width) is in it
    from workflow.core.sgm_options import SgmOptions

    m = SgmOptions()
    footprint = m.subpixel_window_px // 2 + max(m.census_width_px, m.census_height_px) // 2
    assert D.TrustOptions().support_radius_px >= footprint
    # and a match that far from a jump gets the straddle term with the defaults: on a row with
    # a 20 px jump between columns 19 and 20, column 19 - 8 = 11 is within reach, 10 is not
    d = np.full((20, 40), 10.0)
    d[:, 20:] = 30.0
    jump = D.nearby_jump_px(d, D.TrustOptions().support_radius_px)
    assert jump[10, 19 - footprint] == 20.0 and jump[10, 19 - footprint - 1] == 0.0


def test_a_lone_noisy_pixel_is_no_discontinuity_but_an_edge_is():
    # a smooth ramp (0.05 px per row, like a floor) with one pixel 1.5 px off its neighbours (a
    # matcher's outlier) and, from column 30 on, a second surface 6 px nearer
    rows = np.arange(40, dtype=np.float64)[:, None]
    d = np.repeat(30.0 + 0.05 * rows, 50, axis=1)
    d[:, 30:] += 6.0
    d[12, 10] += 1.5
    d[20, 15] = np.inf                     # a hole stays a hole, next to no jump
    raw = D.nearby_jump_px(d, 6)
    med = D.nearby_jump_px(d, 6, median_px=3)
    assert raw[12, 10] >= 1.5 and raw[12, 4] > 0   # the raw test spreads a disc around it
    # the 3 x 3 median removes the lone pixel from the pairs: no disc around it; it carries only
    # its own 1.5 px off the median of its neighbours (its point is that uncertain itself)
    lone = np.zeros(d.shape, bool)
    lone[12, 10] = True
    assert (med[:, :23][~lone[:, :23]] == 0).all() and abs(med[12, 10] - 1.5) < 0.1
    # the edge keeps its size within the radius on both sides (columns 23..36); 0.15 px: the
    # median mixes rows one above and below on the 0.05 px-per-row ramp (up to 2 x 0.05)
    assert np.allclose(med[:, 24:36], 6.0, atol=0.15) and (med[:, 37:] == 0).all()
    assert D.TrustOptions().jump_median_px == 3


def textured_step(back_mm=2000.0, front_mm=1000.0, h=100, w=200):
    """A textured fronto-parallel strip before a textured background, matched by census-box
    (the mesh's handling of a step is tested here on that matcher's output, whose matching
    noise is well under 1 %; ``window`` = sgm-census fattens the strip into the occlusion left of
    it: bad-2 3.6 % against 1.3 %, 12 faces bridge without trust); the exact depth of both
    surfaces is known."""
    from workflow.core.stereo_methods import METHODS

    g = geometry(w, h)
    d_back, d_front = F_PX * B_MM / back_mm, F_PX * B_MM / front_mm   # 50 and 100 px
    left, right, truth, _ = step_pair(h=h, w=w, d_back=int(d_back), d_front=int(d_front),
                                      x0=110, x1=180)
    res = METHODS["census-box"](left, right, 0, 128)
    return g, left, res, truth


@pytest.mark.slow
def test_a_step_in_depth_is_not_bridged_by_the_mesh():
    g, left, res, truth = textured_step()
    cloud = T.points_from_disparity(res.disparity, g, left_bgr=left, confidence=res.confidence)
    for trusted_only in (True, False):
        c = cloud.with_depth_sigma((res.disparity,), g)
        mesh, _ = M.clean_mesh(M.grid_mesh(c, g, trusted_only=trusted_only))
        z = mesh.vertices_mm[mesh.faces][..., 2]          # (M, 3) depths of each face
        # the surfaces are 1000 mm apart; a face spanning more than 10 % of the nearer depth
        # bridges the step (matching noise here is well under 1 %)
        assert len(mesh.faces) > 1000
        assert (np.ptp(z, axis=1) < 0.1 * z.min(axis=1)).all(), trusted_only
    # with trust, the mesh's vertices lie on their true surfaces: at most 1 % farther than 2 %
    # of their depth. (What is left: the matched column next to the 50 px wide occlusion left
    # of the strip takes the strip's disparity; the occluded pixels beside it have no match,
    # so no neighbouring disparity shows the jump. 21 of 8443 vertices here.)
    c = cloud.with_depth_sigma((res.disparity,), g)
    mesh, _ = M.clean_mesh(M.grid_mesh(c, g))
    v = mesh.vertices_mm
    u = np.rint(F_PX * v[:, 0] / v[:, 2] + g.cx_px).astype(int)
    r = np.rint(F_PX * v[:, 1] / v[:, 2] + g.cy_px).astype(int)
    z_true = F_PX * B_MM / truth[r, u]
    assert len(v) > 5000 and np.mean(np.abs(v[:, 2] - z_true) > 0.02 * z_true) < 0.01


def synthetic_capture(tmp_path, disp, src=None, conf=None, cap="cap", **params):
    """Run the real triangulate stage on a given disparity (planefill and match folders)."""
    from workflow.io.images import write_image, write_pfm
    from workflow.io.rectified import write_geometry
    from workflow.stages import triangulate as tstage

    h, w = disp.shape
    g = geometry(w, h)
    for d in ("rectify", "planefill", "match", "tri"):
        (tmp_path / d / cap).mkdir(parents=True, exist_ok=True)
    write_geometry(tmp_path / "rectify" / cap / "stereo.yaml", g)
    write_image(tmp_path / "rectify" / cap / "left.png",
                np.random.RandomState(0).randint(0, 255, (h, w, 3)).astype(np.uint8))
    write_pfm(tmp_path / "planefill" / cap / "disparity.pfm", disp.astype(np.float32))
    write_image(tmp_path / "planefill" / cap / "source.png",
                np.ones((h, w), np.uint8) if src is None else src)
    write_pfm(tmp_path / "match" / cap / "disparity.pfm", disp.astype(np.float32))
    write_pfm(tmp_path / "match" / cap / "confidence.pfm",
              np.full((h, w), 1.0, np.float32) if conf is None else conf.astype(np.float32))
    project = SimpleNamespace(captures=(CaptureConfig(name=cap),))
    inputs = {"planefill": tmp_path / "planefill", "rectify": tmp_path / "rectify",
              "match": tmp_path / "match"}
    ctx = StageContext(tstage.SPEC, project,
                       tstage.SPEC.params(statistical_neighbors=0, **params),
                       inputs, tmp_path / "tri", logging.getLogger("t"), quiet=True)
    tstage.SPEC.run(ctx)
    return project, g, ctx


def run_mesh(tmp_path, project, **params):
    from workflow.stages import mesh as mstage

    out = tmp_path / "mesh"
    out.mkdir(exist_ok=True)
    ctx = StageContext(mstage.SPEC, project, mstage.MeshParams(formats=("ply",), **params),
                       {"triangulate": tmp_path / "tri", "rectify": tmp_path / "rectify"}, out,
                       logging.getLogger("t"), quiet=True)
    mstage.SPEC.run(ctx)
    return mesh_io.read_ply(out / "cap" / "mesh.ply"), ctx


def test_far_noisy_background_is_flagged_kept_in_points_and_left_out_of_the_mesh(tmp_path):
    rng = np.random.RandomState(3)
    h, w = 60, 120
    disp = 5.0 + rng.normal(0, 0.2, (h, w))       # background at 20 m, 0.2 px noise
    disp[10:50, 20:100] = 100.0                      # a near panel at 1 m
    conf = np.full((h, w), 0.5)
    project, _, tctx = synthetic_capture(tmp_path, disp, conf=conf)
    cloud = read_points(tmp_path / "tri" / "cap" / "points.ply")
    assert len(cloud) == h * w                       # nothing is lost: every pixel has a point
    far = cloud.points_mm[:, 2] > 5000
    # far: one disparity step is 20 % of the depth there, far beyond the 1 % bound
    assert far.sum() > 0.4 * h * w and (cloud.trusted[far] == 0).all()
    assert (cloud.sigma_z_mm[far] > 0.01 * cloud.points_mm[far, 2]).all()
    # the panel's interior (away from its edges by more than the support radius) is trusted
    r, c = cloud.pixel_rc.T
    m = D.TrustOptions().support_radius_px + 1
    inner = (r >= 10 + m) & (r < 50 - m) & (c >= 20 + m) & (c < 100 - m)
    assert (cloud.trusted[inner] == 1).all()
    (v, f, _, _), _ = run_mesh(tmp_path, project)
    assert len(f) > 0 and v[:, 2].max() < 1100       # only the panel (1000 mm) is meshed
    summary = tctx.metrics["captures"]["cap"]
    assert summary["trusted"] == int(cloud.trusted.sum()) < summary["points"]
    # with trusted_only off the background is meshed too (the flag is the only difference)
    (v2, _, _, _), _ = run_mesh(tmp_path, project, trusted_only=False)
    assert v2[:, 2].max() > 15000


def test_small_floating_fragments_are_removed(tmp_path):
    h, w = 120, 160
    disp = np.full((h, w), 50.0)            # a wall at 2 m
    disp[20:28, 20:28] = 80.0               # an 8 x 8 px fragment at 1.25 m: 98 faces
    disp[60:100, 90:140] = 80.0             # a 40 x 50 px panel at 1.25 m: 3822 faces
    # no straddle term, so that all of it is trusted and the pieces are only cut by the jumps
    project, g, _ = synthetic_capture(tmp_path, disp, support_radius_px=0)
    (v, _, _, _), ctx = run_mesh(tmp_path, project)
    near = v[:, 2] < 1500
    assert near.any()                        # the panel stays
    px = np.rint(F_PX * v[near, :2] / v[near, 2:] + [g.cx_px, g.cy_px]).astype(int)
    assert (px[:, 0] >= 85).all() and (px[:, 1] >= 55).all()   # nothing of the fragment
    removed = ctx.metrics["captures"]["cap"]["removed"]["small_components"]
    assert removed > 0
    # pieces below 1 % of the largest go too, whatever their face count
    (v2, _, _, _), _ = run_mesh(tmp_path, project, min_component_faces=0,
                                 min_component_share=0.5)
    assert (v2[:, 2] > 1500).all()          # the panel is < 50 % of the wall: removed


def test_points_ply_round_trips_the_uncertainty_and_flag(tmp_path):
    g = geometry(10, 10)
    disp = np.full((10, 10), 20.0, np.float32)
    cloud = T.points_from_disparity(disp, g).with_depth_sigma((disp,), g)
    path = mesh_io.write_ply(tmp_path / "p.ply", cloud.points_mm.astype(np.float32), None,
                             T.cloud_vertex_attributes(cloud), ("units: mm", "frame: rectified"))
    back = read_points(path)
    np.testing.assert_array_equal(back.trusted, cloud.trusted)
    np.testing.assert_allclose(back.sigma_z_mm, cloud.sigma_z_mm)
    assert back.trusted.dtype == np.uint8 and back.sigma_z_mm.dtype == np.float32
    sub = back.subset(back.points_mm[:, 0] > 0)
    assert len(sub.trusted) == len(sub) == len(sub.sigma_z_mm)


def test_a_user_depth_limit_still_applies_before_the_trust_bound(tmp_path):
    h, w = 40, 80
    disp = np.full((h, w), 100.0)           # 1 m
    disp[:, 40:] = 40.0                     # 2.5 m: trusted (0.16 px is 0.4 % of 40 px) ...
    project, _, _ = synthetic_capture(tmp_path, disp, max_depth_mm=2000.0)
    cloud = read_points(tmp_path / "tri" / "cap" / "points.ply")
    assert cloud.points_mm[:, 2].max() < 1001 and len(cloud) == h * 40   # ... but cut at 2 m
    (v, _, _, _), _ = run_mesh(tmp_path, project)
    assert v[:, 2].max() < 1001
