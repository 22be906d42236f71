"""The free-space test between the captures' depth maps (workflow/core/fuse_consistency.py)."""

from __future__ import annotations

import numpy as np

from tests.test_fuse import F_PX, SPHERES, H, W, depth_map, world_from_cam
from workflow.core.fuse import DepthView, clean_volume, close_solid, tsdf_volume, zero_surface
from workflow.core.fuse_consistency import seen_through

CX, CY = (W - 1) / 2, (H - 1) / 2


def _sphere_pixels(T, c, r, d):
    """Pixels of camera ``T`` whose exact depth ``d`` lies on the sphere (c, r)."""
    v, u = np.nonzero(np.isfinite(d))
    z = d[v, u].astype(np.float64)
    p = np.stack([(u - CX) * z / F_PX, (v - CY) * z / F_PX, z], 1) @ T[:3, :3].T + T[:3, 3]
    on = np.abs(np.linalg.norm(p - c, axis=1) - r) < 0.01
    m = np.zeros(d.shape, bool)
    m[v[on], u[on]] = True
    return m


def test_bump_that_other_views_see_through_goes_and_the_rest_stays():
    # three cameras around two spheres on a floor, exact depth; one camera's depth gets a patch
    # 10 mm nearer on the first sphere (a matcher's outward blob) and a patch 10 mm farther on
    # the floor (a dent: hidden from the others, which therefore cannot judge it)
    poses = [world_from_cam(a) for a in (0, 40, 80)]
    depths = [depth_map(T) for T in poses]
    d0 = depths[0].copy()
    on_sphere = _sphere_pixels(poses[0], *SPHERES[0], d0)
    bump = on_sphere & (np.arange(W)[None, :] < np.percentile(np.nonzero(on_sphere)[1], 50))
    d0[bump] -= 10.0
    dent = np.zeros(d0.shape, bool)
    dent[200:220, 20:60] = True
    dent &= np.isfinite(d0) & ~on_sphere
    d0[dent] += 10.0
    depths[0] = d0
    intr = [(F_PX, CX, CY)] * 3
    masks = seen_through(depths, intr, poses, 3.0)
    # the bump: seen through by the views that see that side of the sphere (measured 99.9 %;
    # 95 % leaves room for the bump's rim, whose 3 x 3 window in the other view may reach
    # past the sphere's outline onto the floor behind, where the point is not nearer than all)
    assert masks[0][bump].mean() > 0.95
    # exact depth elsewhere is never seen through (only at the outlines, where a 3 x 3 window of
    # the other view straddles a depth step: 1 % of one view's pixels at most)
    rest = np.isfinite(d0) & ~bump & ~dent
    assert masks[0][rest].mean() < 0.01
    for k in (1, 2):
        assert masks[k][np.isfinite(depths[k])].mean() < 0.01
    # the dent is hidden from the others (behind their surface), and a point behind a surface
    # is never nearer than all its 3 x 3 depths there: every dent pixel is kept
    assert not masks[0][dent].any()
    # whatever the number of threads, the same masks
    again = seen_through(depths, intr, poses, 3.0, threads=1)
    assert all(np.array_equal(a, b) for a, b in zip(masks, again))


def test_fused_sphere_loses_the_bump_one_capture_had():
    # two views of exact depth, one with a 6 mm outward blob on the first sphere. The other view
    # sees through the blob, but one view is fewer than min_carving_views (2), so the volume
    # keeps the blob whole; without the blob's pixels (the test) the sphere is back to within a
    # voxel's quantisation
    poses = [world_from_cam(a) for a in (0, 40)]
    depths = [depth_map(T) for T in poses]
    on_sphere = _sphere_pixels(poses[0], *SPHERES[0], depths[0])
    rows, cols = np.nonzero(on_sphere)
    blob = on_sphere & (np.hypot(*np.mgrid[:H, :W] - np.array(
        [rows.mean(), cols.mean()])[:, None, None]) < 12)
    # the blob's centre on the true sphere
    z = depths[0][int(rows.mean()), int(cols.mean())]
    centre = poses[0][:3, :3] @ np.array([(cols.mean() - CX) * z / F_PX,
                                          (rows.mean() - CY) * z / F_PX, z]) + poses[0][:3, 3]
    depths[0][blob] -= 6.0

    def fused_error(ds):
        views = [DepthView(d, F_PX, CX, CY, T) for d, T in zip(ds, poses)]
        sdf, origin = tsdf_volume(views, [-80, -40, -40], [80, 50, 65], voxel_mm=1.0,
                                  trunc_mm=3.0, min_carving_views=2)
        sdf, _ = close_solid(sdf, 1)
        sdf, _ = clean_volume(sdf)
        v, _ = zero_surface(sdf, origin, 1.0)
        c, r = SPHERES[0]
        there = np.linalg.norm(v - centre, axis=1) < 10.0      # the surface where the blob was
        return float(np.abs(np.linalg.norm(v[there] - c, axis=1) - r).max())

    masks = seen_through(depths, [(F_PX, CX, CY)] * 2, poses, 3.0)
    assert masks[0][blob].mean() > 0.9
    cleaned = [np.where(m, np.float32(np.nan), d) for m, d in zip(masks, depths)]
    before, after = fused_error(depths), fused_error(cleaned)
    # measured 6.11 mm with the blob, 0.38 mm without: the bulge is the blob's 6 mm; without
    # it the exact sphere comes out within the 1 mm voxel's interpolation error (< 0.5 voxel)
    assert before > 5.0
    assert after < 0.5
