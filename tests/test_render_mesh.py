"""Mesh renders: the camera view is the left camera; orbit views frame the model's bulk.

Truth: a synthetic scene rendered through an ideal rectified camera by :mod:`workflow.synth`
(its own ray caster, independent of VTK), with the exact depth of every pixel.
"""

from __future__ import annotations

import numpy as np
import pytest

from workflow.core.camera import RectifiedGeometry
from workflow.render import mesh as R
from workflow.synth.rectified import render_rectified_pair, slanted_planes_scene

SIZE = (160, 120)
F_PX = 150.0


@pytest.fixture(scope="module")
def scene():
    # an off-centre principal point, so that a render that ignores it would be shifted
    cx, cy = 70.0, 66.0
    pair = render_rectified_pair(slanted_planes_scene(n=2, seed=4), F_PX, 100.0, SIZE, cx=cx,
                                 cy=cy, supersample=1)
    g = RectifiedGeometry(F_PX, cx, cy, cx, 100.0, SIZE)
    rows, cols = np.mgrid[0:SIZE[1], 0:SIZE[0]]
    ok = np.isfinite(pair.depth)
    pts = g.backproject(cols[ok], rows[ok], pair.depth[ok].astype(np.float64))
    return pair, g, pts, np.c_[cols[ok], rows[ok]]


def test_camera_view_puts_each_scene_point_on_its_pixel(scene):
    pair, g, pts, uv = scene
    cam = R.PinholeView.from_geometry(g)
    assert cam.view_angle_deg == pytest.approx(np.degrees(2 * np.arctan(60 / F_PX)))
    vtk_cam = R.view_camera("camera", pts, cam)
    size = R.render_size("camera", (320, 999), cam)
    assert size == (320, 240)                       # the camera image's aspect ratio
    scale = size[0] / SIZE[0]
    got = R.render_pixels(vtk_cam, pts, size)
    # pixel centres of the render are at (u + 0.5) * scale - 0.5 for image pixel u
    want = (uv + 0.5) * scale - 0.5
    np.testing.assert_allclose(got, want, atol=1e-6)  # exact up to float rounding
    assert R._in_view_share(vtk_cam, pts, size[0] / size[1]) == 1.0


@pytest.mark.slow
def test_camera_view_render_overlays_the_rectified_image(scene, tmp_path):
    """The rendered model covers the same pixels as the scene in the rectified image."""
    import cv2

    pair, g, pts, uv = scene
    plane = pair.object_id >= 1                      # the slanted planes (0: the backdrop)
    keep = plane[uv[:, 1], uv[:, 0]]
    index = -np.ones(plane.shape, np.int64)
    index[uv[keep, 1], uv[keep, 0]] = np.arange(keep.sum())
    a, b, c, d = index[:-1, :-1], index[:-1, 1:], index[1:, :-1], index[1:, 1:]
    full = (a >= 0) & (b >= 0) & (c >= 0) & (d >= 0)
    faces = np.r_[np.c_[a[full], c[full], d[full]], np.c_[a[full], d[full], b[full]]]
    red = np.tile([255, 0, 0], (keep.sum(), 1)).astype(np.uint8)
    out = R.render_mesh(pts[keep], faces, tmp_path / "c.png", view="camera",
                        camera=R.PinholeView.from_geometry(g), size=SIZE,
                        colouring=R.Colouring("shaded", rgb=red))
    img = cv2.imread(str(out.path))
    b_, g_, r_ = (img[..., k].astype(int) for k in range(3))
    drawn = (r_ > g_ + 40) & (r_ > b_ + 40)          # red (shaded) against the grey background
    # the mesh spans pixel centres, so the truth region shrinks by half a pixel at its border:
    # compare inside a 1 px erosion / dilation of it, away from the caption boxes
    inner = cv2.erode(plane.astype(np.uint8), np.ones((3, 3), np.uint8)) > 0
    outer = cv2.dilate(plane.astype(np.uint8), np.ones((3, 3), np.uint8)) > 0
    rows = slice(20, 100)
    assert np.mean(drawn[rows][inner[rows]]) > 0.97
    assert np.mean(drawn[rows][~outer[rows]]) < 0.01
    assert out.in_view_share == 1.0 and "left camera" in out.caption


def test_orbit_views_frame_the_bulk_not_the_outliers():
    rng = np.random.default_rng(0)
    body = rng.normal([0, 0, 1500], [100, 80, 60], (5000, 3))
    spikes = np.c_[rng.normal(0, 100, (100, 2)), rng.uniform(1e4, 1e5, 100)]  # 2 % far away
    pts = np.r_[body, spikes]
    centre, radius = R.bulk(pts)
    assert np.linalg.norm(centre - [0, 0, 1500]) < 20      # the median stays on the body
    assert radius < 1000                                     # far smaller than the spikes' span
    for view in ("front-left", "top", "side"):
        cam = R.view_camera(view, pts)
        share = R._in_view_share(cam, body, 4 / 3)
        assert share > 0.95, view                          # the body is in view ...
        px = R.render_pixels(cam, body, (960, 720))
        span = np.ptp(np.quantile(px, [0.05, 0.95], axis=0), axis=0)
        assert span.max() > 300, view                      # ... and fills a good part of it
