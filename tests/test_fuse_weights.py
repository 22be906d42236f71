"""Vote weights of the fused volume (core.fuse_weights, tsdf_volume's weights and robust mean).

Truth: a plane z = 0 seen by two analytic cameras (ray-plane intersections, no rendering): one
nearly frontal and near, one slanted and further away. Their depth noise follows the stereo
error model that the weights assume: a disparity error of ``SIGMA_D_PX / cos(theta)`` (a window
matcher's error grows with the slant in its window), so a depth error of
``Z^2 / (f B) * SIGMA_D_PX / cos(theta)`` along the line of sight; spatially coherent (a Gaussian
blur of white noise, like the bumps a matching window leaves), with a fixed seed.
"""

from __future__ import annotations

import numpy as np
from scipy import ndimage

from tests.test_fuse import world_from_cam
from workflow.core.fuse import DepthView, tsdf_volume, zero_surface
from workflow.core.fuse_weights import incidence_cosine, view_weights

F_PX, W, H, B_MM = 240.0, 320, 240, 150.0
SIGMA_D_PX = 0.25
CX, CY = (W - 1) / 2, (H - 1) / 2


def plane_depth(T: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Exact Z (mm) of the plane z = 0 per pixel of camera ``T`` (camera -> world; inf where
    the ray misses it) and |cos| of the incidence angle there."""
    u, v = np.meshgrid(np.arange(W), np.arange(H))
    d_cam = np.stack([(u - CX) / F_PX, (v - CY) / F_PX, np.ones_like(u, float)], axis=-1)
    d = d_cam @ T[:3, :3].T
    with np.errstate(divide="ignore"):
        t = -T[2, 3] / d[..., 2]
    z = np.where(t > 0, t, np.inf)
    cos = np.abs(d[..., 2]) / np.linalg.norm(d, axis=-1)
    return z.astype(np.float32), cos


def noisy_view(T: np.ndarray, rng) -> tuple[np.ndarray, np.ndarray]:
    z, cos = plane_depth(T)
    white = ndimage.gaussian_filter(rng.normal(size=z.shape), 3.0)
    white /= white.std()
    sigma = z.astype(np.float64) ** 2 / (F_PX * B_MM) * SIGMA_D_PX / cos
    return (z + sigma * white).astype(np.float32), sigma


def test_incidence_cosine_of_a_slanted_plane_is_exact():
    T = world_from_cam(0.0, distance_mm=400.0, elevation_deg=35.0)
    z, cos = plane_depth(T)
    est = incidence_cosine(z, F_PX, CX, CY)
    inner = np.zeros(z.shape, bool)
    inner[10:-10, 10:-10] = True
    # exact depth: the box filter of a plane's depth is not a plane (Z is not linear in the
    # pixel), which tilts the normal by far less than a degree: 0.005 in the cosine
    assert np.nanmax(np.abs(est[inner] - cos[inner])) < 0.005
    w = view_weights(z, F_PX, CX, CY, B_MM, incidence_power=2.0)
    expected = (F_PX * B_MM / z.astype(np.float64) ** 2) ** 2 * cos ** 2
    # rtol 0.02: measured at most 0.47 % (the cosine's relative error, at most 0.23 % down to
    # cos 0.16, doubled by the square); 4 x that leaves room, a wrong power (cos instead of
    # cos^2) is off by 16-84 %
    np.testing.assert_allclose(w[inner], expected[inner], rtol=0.02)


def fused_plane_rms(weighted: bool, views_used=(0, 1), incidence_power: float = 1.0) -> float:
    """RMS (mm) of the fused plane's vertices over its inner part against z = 0."""
    rng = np.random.default_rng(5)
    poses = [world_from_cam(0.0, distance_mm=300.0, elevation_deg=80.0),
             world_from_cam(90.0, distance_mm=450.0, elevation_deg=35.0)]
    views = []
    for k, T in enumerate(poses):
        d, _ = noisy_view(T, rng)
        wt = (view_weights(d, F_PX, CX, CY, B_MM, incidence_power=incidence_power)
              if weighted else None)
        if k in views_used:
            views.append(DepthView(d, F_PX, CX, CY, T, wt))
    voxel = 1.0
    sdf, origin = tsdf_volume(views, [-45, -45, -12], [45, 45, 12], voxel_mm=voxel,
                              trunc_mm=8.0)
    v, _ = zero_surface(sdf, origin, voxel)
    inner = np.all(np.abs(v[:, :2]) < 35, axis=1) & (np.abs(v[:, 2]) < 10)
    assert inner.sum() > 2000
    return float(np.sqrt(np.mean(v[inner, 2] ** 2)))


def test_weighted_votes_beat_equal_votes_on_a_plane_seen_from_two_angles():
    # the near frontal view's depth error is about 0.64 mm, the far slanted one's 2.4 mm
    # (Z^2 / (f B) * 0.25 px / cos 55 deg at 450 mm). Equal votes let the worse one in by half:
    # measured 1.05 mm RMS; the default weights (f B / Z^2)^2 cos(theta) 0.66 mm, the better
    # view alone 0.63 mm (the slanted view's nearest-pixel depth lookup and its noisy normals
    # keep the weighted fusion from the 0.57 mm of ideal inverse-variance weights)
    equal = fused_plane_rms(False)
    weighted = fused_plane_rms(True)
    assert weighted < 0.7 * equal
    assert weighted < 1.1 * fused_plane_rms(False, views_used=(0,))
    # the depth-error weight alone (incidence_power 0) already helps (measured 0.72 mm)
    assert fused_plane_rms(True, incidence_power=0.0) < 0.8 * equal


def test_equal_weights_are_the_unweighted_volume():
    # weights of 1 (the default without view_weights) give the same bits as before the
    # weights existed: the vote sum is 1.0 * vote, the same operations in the same order
    rng = np.random.default_rng(1)
    T = world_from_cam(30.0, distance_mm=350.0, elevation_deg=50.0)
    d, _ = noisy_view(T, rng)
    a, _ = tsdf_volume([DepthView(d, F_PX, CX, CY, T)], [-30, -30, -8], [30, 30, 8],
                       voxel_mm=1.5, trunc_mm=4.0)
    ones = np.where(np.isfinite(d), 1.0, 0.0).astype(np.float32)
    b, _ = tsdf_volume([DepthView(d, F_PX, CX, CY, T, ones)], [-30, -30, -8], [30, 30, 8],
                       voxel_mm=1.5, trunc_mm=4.0)
    assert np.array_equal(a, b)
    # a voxel seen only by pixels of weight 0 takes their plain mean (it is not unseen)
    z, _ = tsdf_volume([DepthView(d, F_PX, CX, CY, T, np.zeros_like(ones))], [-30, -30, -8],
                       [30, 30, 8], voxel_mm=1.5, trunc_mm=4.0)
    assert np.array_equal(z, a)
    # scaling every weight by one factor changes nothing but rounding
    w = view_weights(d, F_PX, CX, CY, B_MM)
    c, _ = tsdf_volume([DepthView(d, F_PX, CX, CY, T, w)], [-30, -30, -8], [30, 30, 8],
                       voxel_mm=1.5, trunc_mm=4.0)
    np.testing.assert_allclose(c, a, atol=1e-6)
