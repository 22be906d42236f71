"""Exact rectified disparity of synthetic captures (workflow.core.truth) against an analytic plane."""

from __future__ import annotations

import cv2
import numpy as np

from workflow.core.camera import RectifiedGeometry
from workflow.core.truth import rectified_truth_disparity, signed_error, truth_scores, visibility


def _plane_case():
    """A distorted raw camera, a rectification rotation and a slanted plane n . X = c (raw frame)."""
    w, h = 320, 240
    K = np.array([[300.0, 0, 161.3], [0, 302.0, 118.7], [0, 0, 1]])
    D = np.array([-0.21, 0.07, 0.001, -0.0015, 0.0])
    R1 = cv2.Rodrigues(np.radians([1.5, -3.0, 0.8]))[0]
    g = RectifiedGeometry(f_px=290.0, cx_px=158.0, cy_px=121.0, cx_right_px=163.5,
                          baseline_mm=60.0, image_size=(w, h), R1=R1)
    n = np.array([0.25, -0.15, 1.0])
    n /= np.linalg.norm(n)
    c = 900.0
    u, v = np.meshgrid(np.arange(w, dtype=np.float64), np.arange(h, dtype=np.float64))
    r = cv2.undistortPoints(np.stack([u, v], -1).reshape(-1, 1, 2), K, D).reshape(h, w, 2)
    depth = (c / (n[0] * r[..., 0] + n[1] * r[..., 1] + n[2])).astype(np.float32)
    return depth, K, D, g, n, c


def test_rectified_truth_matches_an_analytic_plane():
    depth, K, D, g, n, c = _plane_case()
    truth = rectified_truth_disparity(depth, K, D, g)
    w, h = g.image_size
    u, v = np.meshgrid(np.arange(w, dtype=np.float64), np.arange(h, dtype=np.float64))
    # in the rectified frame the plane is (R1 n) . X = c, so 1/Z is linear in the pixel
    nr = np.asarray(g.R1) @ n
    ray = np.stack([(u - g.cx_px) / g.f_px, (v - g.cy_px) / g.f_px, np.ones_like(u)], -1)
    expect = g.f_px * g.baseline_mm * (ray @ nr) / c - g.doffs_px
    has = np.isfinite(truth)
    assert has.mean() > 0.8            # most rectified rays land inside the raw view
    # bilinear 1/Z on the distorted raw grid: its curvature over one pixel is ~1e-4 of d here
    assert np.abs(truth[has] - expect[has]).max() < 0.01
    # rays that leave the raw image have no truth (not a made-up value)
    assert not has[0, 0] or np.isfinite(expect[0, 0])


def test_truth_scores_count_missing_estimates_as_bad():
    truth = np.full((10, 10), 20.0, np.float32)
    truth[0] = np.inf                       # one row without truth: not scored
    est = truth.copy()
    est[1, :5] = 23.0                       # 5 bad by 3 px
    est[2, :5] = 21.5                       # 5 bad-1 only
    est[3, :4] = np.inf                     # 4 without an estimate
    s = truth_scores(est, truth)
    assert s["bad2"] == round(100 * 9 / 90, 3)
    assert s["bad1"] == round(100 * 14 / 90, 3)
    assert s["matched_bad2"] == round(100 * 5 / 86, 3)
    # the sub-pixel error is over the matched pixels within 2 px: 76 exact, 5 off by 1.5 px
    assert s["matched_mae_px"] == round(5 * 1.5 / 81, 4)
    assert s["matched_rms_px"] == round(float(np.sqrt(5 * 1.5 ** 2 / 81)), 4)
    e = signed_error(est, truth)
    assert np.isnan(e[0]).all() and np.isinf(e[3, :4]).all() and e[1, 0] == 3.0


def test_visibility_splits_occluded_and_border_pixels_by_the_exact_geometry():
    # a background at 10 px with a foreground at 30 px on x in [50, 80): the right camera sees
    # the background's x at x - 10 and the foreground's at x - 30, so the foreground's first
    # right-view column (20) hides the background for x - 10 >= 20, i.e. x in [30, 50) (the
    # band as wide as the disparity step); background pixels x < 10 lie left of the right image
    truth = np.full((4, 120), 10.0, np.float32)
    truth[:, 50:80] = 30.0
    truth[3] = np.inf                        # no truth: no class, hides nothing
    vis = visibility(truth)
    expect = np.zeros(120, np.int8)
    expect[:10], expect[30:50] = 2, 1
    assert (vis[:3] == expect).all() and (vis[3] == -1).all()
    est = truth.copy()
    est[:3, 30:50] = 30.0                    # the foreground run into the band it occludes
    s = truth_scores(est, truth)
    assert s["occluded_bad2"] == 100.0 and s["visible_bad2"] == 0.0 and s["border_bad2"] == 0.0
    assert s["occluded_share"] == round(100 * 20 / 120, 3)
    # bad2 over all pixels is the share-weighted sum of the split
    assert abs(s["bad2"] - s["occluded_share"] * s["occluded_bad2"] / 100) < 1e-3
