"""Robust fits (workflow/core/fit/, outline.py, sampling.py) and the board and
triangulation helpers, on synthetic point sets with exact truth."""

import numpy as np
import pytest

from workflow.core.camera import RectifiedGeometry
from workflow.core.checkerboard import board_spacing, pair_board_corners
from workflow.core.fit import (
    adaptive_threshold,
    fit_ball_bar,
    fit_box,
    fit_plane,
    fit_sphere,
    incidence_deg,
    match_edges,
)
from workflow.core.outline import PinholeView, refine_box_outline
from workflow.core.sampling import signed_distances_to_cloud, signed_distances_to_mesh
from workflow.core.triangulate import point_at_pixel

ROT = np.array([[0.80, -0.36, 0.48], [0.48, 0.85, -0.20], [-0.34, 0.38, 0.86]])
ROT = np.linalg.svd(ROT)[0] @ np.linalg.svd(ROT)[2]  # a fixed, generic rotation


def box_points(edges, faces=(0, 1, 2), density=0.5, noise=0.2, outliers=0.0, seed=0):
    """Points on the -axis faces of a box (centre 0), rotated by ROT, moved to z = 600 mm."""
    rng = np.random.default_rng(seed)
    e = np.asarray(edges, float)
    parts = []
    for a in faces:
        b, c = [i for i in range(3) if i != a]
        n = int(e[b] * e[c] * density)
        p = np.zeros((n, 3))
        p[:, a] = -e[a] / 2
        p[:, b] = rng.uniform(-e[b] / 2, e[b] / 2, n)
        p[:, c] = rng.uniform(-e[c] / 2, e[c] / 2, n)
        parts.append(p)
    p = np.concatenate(parts) @ ROT.T + [0, 0, 600]
    p += rng.normal(0, noise, p.shape)
    k = int(outliers * len(p))
    p[:k] += rng.normal(0, 30, (k, 3))
    return p


def sphere_cap(diameter, centre=(0, 0, 600), n=5000, noise=0.1, cap_deg=70, seed=0):
    """Points on the camera-facing cap (within cap_deg of the view ray) of a sphere."""
    rng = np.random.default_rng(seed)
    u = rng.uniform(np.cos(np.radians(cap_deg)), 1, n)
    phi = rng.uniform(0, 2 * np.pi, n)
    s = np.sqrt(1 - u ** 2)
    dirs = np.c_[s * np.cos(phi), s * np.sin(phi), -u]
    return np.asarray(centre) + dirs * (diameter / 2 + rng.normal(0, noise, n))[:, None]


@pytest.mark.parametrize("faces", [(0, 1, 2), (0, 1), (1, 2)])
@pytest.mark.parametrize("outliers", [0.0, 0.05])
def test_box_edges_from_two_or_three_faces(faces, outliers):
    true = np.array([200.0, 150.0, 100.0])
    pts = box_points(true, faces=faces, outliers=outliers)
    fit = fit_box(pts, inlier_mm=1.0)
    measured, _ = match_edges(fit.edges_mm, true)
    # 0.5 mm is the demo's box tolerance; with 0.2 mm noise the faces' outlines land well inside
    assert np.abs(measured - true).max() < 0.5
    assert len(fit.faces) == len(faces)
    # gross outliers (30 mm) are not counted as used points
    assert fit.points_used <= len(pts) - int(0.9 * outliers * len(pts))


def test_sphere_cap_size_and_form_with_outliers():
    rng = np.random.default_rng(3)
    cap = sphere_cap(50.8, noise=0.1)
    clutter = rng.uniform(-100, 100, (800, 3)) + [0, 0, 600]
    fit = fit_sphere(np.r_[cap, clutter], inlier_mm=0.5)
    # 0.1 mm radial noise on 5000 points: the diameter is good to ~0.02 mm; 0.1 mm is 0.2 %
    assert fit.diameter_mm == pytest.approx(50.8, abs=0.1)
    assert fit.points_used >= 0.99 * len(cap) and fit.points_used < len(cap) + 40
    # form = range of radial residuals; Gaussian 0.1 mm noise gives ~6 sigma = 0.6 mm range
    assert 0.4 < fit.form_mm < 0.8


def test_sphere_radius_bounds_reject_other_shapes():
    pts = box_points([100, 100, 100], faces=(0,), noise=0.05)
    assert fit_sphere(pts, 0.5, radius_range=(20, 30), min_points=100) is None


def test_ball_bar_spacing():
    a, b = np.array([-100.0, 10, 600]), np.array([150.0, -20, 650])
    bar = np.linspace(a, b, 400) + np.random.default_rng(0).normal(0, 0.3, (400, 3))
    pts = np.r_[sphere_cap(40, a, n=3000, seed=1), sphere_cap(40, b, n=3000, seed=2), bar]
    fit = fit_ball_bar(pts, 40.0, inlier_mm=0.5)
    true = float(np.linalg.norm(a - b))
    # 0.3 % of 256 mm = 0.77 mm is the demo tolerance; the centres here are good to ~0.02 mm
    assert fit.distance_mm == pytest.approx(true, abs=0.1)
    assert all(s.diameter_mm == pytest.approx(40, abs=0.1) for s in fit.spheres)


def test_plane_flatness_of_a_bent_plate():
    rng = np.random.default_rng(4)
    xy = rng.uniform(-100, 100, (20000, 2))
    sag = 0.5 * (xy[:, 0] / 100) ** 2            # 0.5 mm bow across the plate
    pts = np.c_[xy, 500 + sag + rng.normal(0, 0.02, len(xy))]
    fit = fit_plane(np.r_[pts, rng.uniform(-100, 100, (500, 3)) + [0, 0, 500]], inlier_mm=2)
    # the range about the best-fit plane of a 0.5 mm parabola bow is 0.5 mm, widened by the
    # noise tails: at most +-3 sigma (0.06 mm each side) after the 0.3 % exclusion
    assert 0.5 <= fit.flatness_mm <= 0.5 + 6 * 0.02
    assert abs(fit.normal[2]) > 0.999
    assert len(pts) <= fit.points_used < len(pts) + 60  # few clutter points lie within 2 mm


def test_board_spacing_and_corner_pairing():
    grid = np.stack(np.meshgrid(np.arange(9) * 30.0, np.arange(6) * 30.0), axis=-1)
    g3 = np.concatenate([grid, np.full((6, 9, 1), 400.0)], axis=2) @ ROT.T
    s = board_spacing(g3)
    assert s.mean_mm == pytest.approx(30.0) and s.std_mm < 1e-9 and s.count == 8 * 6 + 9 * 5
    left = grid + [100, 50]
    right = (left - [20, 0])[::-1, ::-1]          # detector started at the other end
    assert np.allclose(pair_board_corners(left, right), left - [20, 0])


def test_triangulate_and_point_at_pixel():
    geom = RectifiedGeometry(f_px=1000, cx_px=320, cy_px=240, cx_right_px=330, baseline_mm=100,
                             image_size=(640, 480))
    disp = np.full((480, 640), 190.0, np.float32)  # d + doffs = 200 -> Z = 500 mm
    disp[:, :300] = np.inf
    p, n = point_at_pixel(disp, geom, 420, 240, 5)
    assert n == 25 and np.allclose(p, [50.0, 0.0, 500.0])
    _, n = point_at_pixel(disp, geom, 299, 240, 5)
    assert n == 2 * 5  # only the two columns right of 300 are valid


def test_signed_distances_to_mesh_and_cloud():
    import pyvista as pv

    ref = pv.Plane(center=(0, 0, 500), direction=(0, 0, -1), i_size=200, j_size=200,
                   i_resolution=20, j_resolution=20).triangulate()
    faces = ref.faces.reshape(-1, 4)[:, 1:]
    rng = np.random.default_rng(5)
    pts = np.c_[rng.uniform(-80, 80, (2000, 2)), 500 - 0.3 + rng.normal(0, 0.1, 2000)]
    pts[:20, 2] = 400  # outliers 100 mm off
    sd = signed_distances_to_mesh(pts, ref.points, faces, max_distance_mm=20)
    st = sd.stats()
    # normals face -z (the camera), so points 0.3 mm in front are at +0.3 mm
    assert st["mean"] == pytest.approx(0.3, abs=0.02) and st["std"] == pytest.approx(0.1, abs=0.01)
    assert sd.inliers.sum() == 1980
    sc = signed_distances_to_cloud(pts[20:], np.asarray(ref.points), 20).stats()
    assert sc["mean"] == pytest.approx(0.3, abs=0.02)


def test_small_sphere_in_clutter_and_limb_bias():
    rng = np.random.default_rng(6)
    centre = np.array([30.0, -20.0, 900.0])
    cap = sphere_cap(40.0, centre, n=1500, noise=0.1, cap_deg=85, seed=7)
    # in the silhouette zone points are pushed outwards, as window matching does (measured on
    # the demo's sphere: +1.8 mm at 70-80 deg, +4.5 mm at 80-90 deg)
    inc = incidence_deg(cap, centre)
    push = 6.0 * np.clip((inc - 70) / 20, 0, None)
    cap += push[:, None] * (cap - centre) / 20.0
    floor = np.c_[rng.uniform(-300, 300, (30000, 2)), np.zeros(30000)] + [0, 0, 960]
    pts = np.r_[cap, floor]                      # 1500 sphere points among 30000 floor points
    plain = fit_sphere(pts, 1.0, radius_range=(17, 23), min_points=100)
    capped = fit_sphere(pts, 1.0, radius_range=(17, 23), max_incidence_deg=70,
                        min_points=100)
    # local sampling finds the 5 % of sphere points at all; leaving out the biased limb gives
    # the true diameter (0.1 mm noise: ~0.05 mm), keeping it inflates it by more than 0.2 mm
    assert capped.diameter_mm == pytest.approx(40.0, abs=0.1)
    assert plain.diameter_mm - 40.0 > 0.2
    assert np.linalg.norm(capped.centre - centre) < 0.1


def test_adaptive_threshold_follows_the_noise():
    rng = np.random.default_rng(8)
    res = rng.normal(0, 1.0, 5000)
    # 2.5 robust sigmas of unit noise, inside [inlier, 5 x inlier]
    assert adaptive_threshold(res, 1.0) == pytest.approx(2.5, rel=0.1)
    assert adaptive_threshold(0.01 * res, 1.0) == 1.0


def _box_scene(fatten_mm, seed=0):
    """A box on a floor seen by an ideal camera at the origin: its points (the visible faces
    spread ``fatten_mm`` past their outline, as a window matcher does), floor points around it,
    and an anti-aliased image of the faces over a darker floor. Returns (points, floor, image,
    view, true edges)."""
    import cv2

    rng = np.random.default_rng(seed)
    e = np.array([200.0, 150.0, 100.0])
    rot = cv2.Rodrigues(np.array([0.5, -0.6, 0.15]))[0]        # columns = box axes
    c = np.array([-60.0, 20.0, 900.0])
    k = np.array([[1000.0, 0, 512], [0, 1000.0, 384], [0, 0, 1]])
    view = PinholeView(k, np.eye(3))
    parts, polys = [], []
    floor_axis = None
    for a in range(3):
        for sgn in (-1, 1):
            n = sgn * rot[:, a]
            fc = c + n * e[a] / 2
            if fc @ n >= 0:                       # turned away from the camera
                if floor_axis is None:
                    floor_axis, floor_n, floor_c = a, n, fc
                continue
            b, d = [i for i in range(3) if i != a]
            m = int(e[b] * e[d] * 0.4)
            u = rng.uniform(-e[b] / 2 - fatten_mm, e[b] / 2 + fatten_mm, m)
            v = rng.uniform(-e[d] / 2 - fatten_mm, e[d] / 2 + fatten_mm, m)
            parts.append(fc + np.outer(u, rot[:, b]) + np.outer(v, rot[:, d]))
            corners = np.array([fc + su * e[b] / 2 * rot[:, b] + sv * e[d] / 2 * rot[:, d]
                                for su, sv in ((-1, -1), (1, -1), (1, 1), (-1, 1))])
            polys.append(view.project(corners))
    pts = np.concatenate(parts) + rng.normal(0, 0.3, (sum(map(len, parts)), 3))
    # floor: the plane of the bottom face, 60-250 mm around the box centre
    b, d = [i for i in range(3) if i != floor_axis]
    r = rng.uniform(-250, 250, (20000, 2))
    r = r[np.abs(r).max(axis=1) > 130]
    floor = floor_c + np.outer(r[:, 0], rot[:, b]) + np.outer(r[:, 1], rot[:, d])
    floor += rng.normal(0, 1.5, floor.shape)
    ss = 8                                        # supersampled polygons: anti-aliased edges
    big = np.full((768 * ss, 1024 * ss, 3), 60, np.uint8)
    for i, p in enumerate(polys):
        face = np.zeros(big.shape[:2], np.uint8)
        cv2.fillPoly(face, [np.round((p + 0.5) * ss - 0.5).astype(np.int32)], 1)
        big[face > 0] = (170 + 25 * i, 150 + 20 * i, 120 + 30 * i)
        # a dark printed frame 4-5 px inside each face: stronger straight edges than the outline
        band = cv2.erode(face, np.ones((8 * ss + 1, 8 * ss + 1), np.uint8)) & \
            ~cv2.erode(face, np.ones((10 * ss + 1, 10 * ss + 1), np.uint8))
        big[band > 0] = 20
    img = cv2.resize(big, (1024, 768), interpolation=cv2.INTER_AREA).astype(np.float32)
    img += rng.normal(0, 2.0, img.shape).astype(np.float32)
    return pts, floor, img, view, e


def test_box_outline_and_floor_undo_fattening():
    pts, floor, img, view, true = _box_scene(fatten_mm=2.0)
    fit = fit_box(pts, inlier_mm=1.0)
    before, _ = match_edges(fit.edges_mm, true)
    # the fattened outline makes every edge from point extents about 2 x 2 mm too long
    assert np.abs(before - true).min() > 1.0
    ref, edges, used_floor = refine_box_outline(fit, pts, img, view, floor_points=floor)
    after, _ = match_edges(ref.edges_mm, true)
    assert used_floor
    # the image edges are exact to ~1/8 px (8x supersampled polygons, grey noise 2): 0.3 mm is
    # 0.33 px at Z ~ 900 mm, f = 1000 px (measured: max 0.16 mm); the inner frame is not taken
    assert np.abs(after - true).max() < 0.3, (before, after)
    assert len(edges) >= 2 and all(ed.support > 0.8 for ed in edges)


def test_box_outline_without_edges_keeps_the_points_outline():
    pts, floor, img, view, true = _box_scene(fatten_mm=0.0)
    fit = fit_box(pts, inlier_mm=1.0)
    flat = np.full_like(img, 100.0)               # no contrast: nothing to find
    ref, edges, used_floor = refine_box_outline(fit, pts, flat, view)
    assert edges == [] and not used_floor
    np.testing.assert_allclose(ref.bounds, fit.bounds)
