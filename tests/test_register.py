"""register: pycolmap SfM of rectified stereo captures into one metric frame.

Truth: a box and a sphere on a textured floor rendered by workflow.synth through ideal rectified
pairs from known poses around the objects (small images, so the test stays fast).
"""

from __future__ import annotations

import numpy as np
import pytest

from workflow.core.register import (RegisterOptions, StereoCapture, colmap_pinhole_params,
                                    register_captures, similarity_fit)
from workflow.io.images import write_image
from workflow.io.rectified import RectifiedGeometry

F_PX, B_MM, SIZE = 320.0, 60.0, (320, 240)


def turntable_world(unrelated: bool = False):
    """World scene (mm, z up, floor z = 0); ``unrelated``: a floor of another texture only."""
    from workflow.synth import Box, Cardboard, Light, Noise, Rect, Scene, Speckle3D, Sphere

    light = Light((-0.4, -0.7, 1.0), ambient=0.4, diffuse=0.7, shadows=False)
    if unrelated:
        return Scene([Rect([0, 0, 0.0], [1, 0, 0], [0, 1, 0], (3000, 3000),
                           Noise((0.1, 0.3, 0.1), (0.6, 0.9, 0.5), 6.0, seed=9))], light)

    c, s = np.cos(np.radians(20)), np.sin(np.radians(20))
    yaw = np.array([[c, -s, 0], [s, c, 0], [0, 0, 1.0]])
    return Scene([Rect([0, 0, 0.0], [1, 0, 0], [0, 1, 0], (3000, 3000),
                       Noise((0.3, 0.25, 0.2), (0.85, 0.75, 0.6), 8.0, seed=3)),
                  Box([-60, -10, 40.0], (120, 90, 80), [Cardboard(seed=k) for k in range(6)],
                      yaw, "box"),
                  Sphere([80, 30, 40.0], 40.0, Speckle3D(seed=4), "sphere")], light)


def left_from_world(azimuth_deg: float, distance_mm: float = 480.0, elevation_deg: float = 35.0,
                    target=(0.0, 0.0, 40.0)) -> np.ndarray:
    """4x4 pose ``x_left = T @ x_world`` of a camera on an orbit, looking at ``target``."""
    az, el = np.radians(azimuth_deg), np.radians(elevation_deg)
    target = np.asarray(target)
    pos = target + distance_mm * np.array([np.cos(el) * np.sin(az), -np.cos(el) * np.cos(az),
                                           np.sin(el)])
    z = (target - pos) / np.linalg.norm(target - pos)
    x = np.cross(z, [0, 0, 1.0])
    x /= np.linalg.norm(x)
    R = np.stack([x, np.cross(z, x), z])
    T = np.eye(4)
    T[:3, :3], T[:3, 3] = R, -R @ pos
    return T


def render_captures(folder, azimuths, unrelated=()):
    """Render rectified pairs; return (StereoCapture list, {name: left_from_world}, {name: pair})."""
    from workflow.synth import render_rectified_pair

    geom = RectifiedGeometry(F_PX, (SIZE[0] - 1) / 2, (SIZE[1] - 1) / 2, (SIZE[0] - 1) / 2,
                             B_MM, SIZE)
    caps, poses, pairs = [], {}, {}
    for k, az in enumerate(azimuths):
        name = f"u{k}" if k in unrelated else f"c{k}"
        T = left_from_world(az, elevation_deg=60.0 if k in unrelated else 35.0)
        scene = turntable_world(unrelated=k in unrelated).transformed(T[:3, :3], T[:3, 3])
        pair = render_rectified_pair(scene, F_PX, B_MM, SIZE, supersample=1, noise_sigma=1.0,
                                     seed=k)
        d = folder / name
        write_image(d / "left.png", pair.left)
        write_image(d / "right.png", pair.right)
        caps.append(StereoCapture(name, d / "left.png", d / "right.png", geom))
        poses[name], pairs[name] = T, pair
    return caps, poses, pairs


@pytest.fixture(scope="module")
def registered(tmp_path_factory):
    """Five captures around the objects and one of a bare floor elsewhere, registered."""
    import pycolmap

    pycolmap.logging.minloglevel = 2
    tmp = tmp_path_factory.mktemp("register")
    caps, poses, pairs = render_captures(tmp / "rect", [0, 60, 120, 180, 240, 300], unrelated=(5,))
    reg = register_captures(caps, tmp / "colmap", RegisterOptions(max_features=2000, num_threads=1))
    return reg, poses, pairs, caps


def test_colmap_principal_point_moves_half_a_pixel():
    # COLMAP's documented example: an 800x600 image has its centre at (400, 300); OpenCV
    # puts that same point at (399.5, 299.5).
    assert colmap_pinhole_params(500.0, 399.5, 299.5) == [500.0, 500.0, 400.0, 300.0]


def test_similarity_fit_recovers_a_known_transform():
    rng = np.random.RandomState(3)
    src = rng.uniform(-100, 100, (20, 3))
    q, _ = np.linalg.qr(rng.normal(size=(3, 3)))
    R = q * np.sign(np.linalg.det(q))
    dst = 1.37 * src @ R.T + [5.0, -2.0, 40.0]
    s, R_est, t = similarity_fit(src, dst)
    # exact data: only floating-point error remains
    np.testing.assert_allclose([s], [1.37], rtol=1e-12)
    np.testing.assert_allclose(R_est, R, atol=1e-12)
    np.testing.assert_allclose(t, [5.0, -2.0, 40.0], atol=1e-9)


def test_unrelated_capture_fails_and_the_rest_register(registered):
    reg, _, _, _ = registered
    assert reg.failed == ["u5"]
    assert reg.reference == "c0"
    assert [c.registered for c in reg.captures] == [True] * 5 + [False]


def test_registration_is_metric_and_matches_the_true_poses(registered):
    reg, poses, _, _ = registered
    ok = [c for c in reg.captures if c.registered]
    # common frame = left camera of c0: the true pose of capture k there is c0 <- world <- k
    true = {c.name: poses["c0"] @ np.linalg.inv(poses[c.name]) for c in ok}
    est_c = np.array([c.common_from_rect[:3, 3] for c in ok])
    true_c = np.array([true[c.name][:3, 3] for c in ok])
    s, R, t = similarity_fit(est_c, true_c)
    # 320x240 images, f = 320 px, B = 60 mm at ~0.5 m: disparities ~40 px, so 0.1 px of
    # feature noise is 0.25 % in depth per point; thousands of points average it to below 0.3 %
    assert abs(s - 1) < 3e-3, s
    # after the similarity, camera centres within 4 mm RMS (0.8 % of the 480 mm orbit radius;
    # measured 3.0 mm with 2000 SIFT features on 320x240 images;
    # without it the reference camera's own orientation error, ~0.3 deg at f = 320 px, adds
    # a few mm at 400 mm)
    res = true_c - (s * est_c @ R.T + t)
    assert np.sqrt((res ** 2).sum(axis=1).mean()) < 4.0
    for c in ok:
        # the rig is fixed in the mapper, so the model baseline is the calibration's exactly
        np.testing.assert_allclose(c.baseline_model_mm, B_MM, rtol=1e-9)
        # the right view re-posed alone (PnP on points other captures see): 2 % of 60 mm, since
        # one view's pose from ~100 points at 0.5 m is uncertain by about 1 mm along x
        assert c.baseline_check_mm is not None
        np.testing.assert_allclose(c.baseline_check_mm, B_MM, rtol=0.02)
        # synthetic pinhole images: SIFT localises to a fraction of a pixel
        assert c.reprojection_error_px < 0.5
