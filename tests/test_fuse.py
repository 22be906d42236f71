"""fuse core: ICP pose refinement, the carving TSDF volume and its closed zero surface.

Truth: analytic depth maps (ray-sphere and ray-plane intersections) of two spheres on a floor
seen from known poses; no rendering, so the tests are fast.
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from workflow.core.fuse import (
    DepthView,
    FuseOptions,
    clean_volume,
    close_solid,
    edge_use,
    is_closed,
    refine_poses,
    transform,
    tsdf_volume,
    zero_surface,
)
from workflow.core.fuse_region import nearest_axes_point

F_PX, W, H = 240.0, 320, 240
SPHERES = [(np.array([-40.0, 0.0, 30.0]), 30.0), (np.array([45.0, 10.0, 25.0]), 25.0)]


def world_from_cam(azimuth_deg: float, distance_mm: float = 330.0, elevation_deg: float = 40.0):
    """4x4 camera-to-world pose of a camera on an orbit looking at (0, 0, 20) (x right, y down)."""
    az, el = np.radians(azimuth_deg), np.radians(elevation_deg)
    target = np.array([0.0, 0.0, 20.0])
    pos = target + distance_mm * np.array([np.cos(el) * np.sin(az), -np.cos(el) * np.cos(az),
                                           np.sin(el)])
    z = (target - pos) / np.linalg.norm(target - pos)
    x = np.cross(z, [0, 0, 1.0])
    x /= np.linalg.norm(x)
    T = np.eye(4)
    T[:3, :3] = np.stack([x, np.cross(z, x), z], axis=1)
    T[:3, 3] = pos
    return T


def depth_map(T: np.ndarray, floor: bool = True) -> np.ndarray:
    """Exact Z (mm) per pixel of the camera ``T`` (camera -> world), inf where nothing is hit."""
    u, v = np.meshgrid(np.arange(W), np.arange(H))
    d_cam = np.stack([(u - (W - 1) / 2) / F_PX, (v - (H - 1) / 2) / F_PX, np.ones_like(u, float)],
                     axis=-1)
    d = d_cam @ T[:3, :3].T                       # world ray directions, z-component 1 in camera
    o = T[:3, 3]
    t = np.full(u.shape, np.inf)
    if floor:
        with np.errstate(divide="ignore"):
            tf = -o[2] / d[..., 2]
        t = np.where(tf > 0, tf, np.inf)
    for c, r in SPHERES:
        oc = o - c
        a = (d * d).sum(-1)
        b = 2 * (d @ oc)
        disc = b * b - 4 * a * (oc @ oc - r * r)
        ts = np.where(disc >= 0, (-b - np.sqrt(np.maximum(disc, 0))) / (2 * a), np.inf)
        t = np.minimum(t, np.where(ts > 0, ts, np.inf))
    return t.astype(np.float32)                   # t along d_cam, whose z is 1: t = Z


def cloud(depth: np.ndarray) -> np.ndarray:
    r, c = np.nonzero(np.isfinite(depth))
    z = depth[r, c].astype(np.float64)
    return np.stack([(c - (W - 1) / 2) * z / F_PX, (r - (H - 1) / 2) * z / F_PX, z], axis=1)


def test_is_closed_needs_no_boundary_edge():
    tetra = np.array([[0, 1, 2], [0, 3, 1], [1, 3, 2], [2, 3, 0]])
    assert is_closed(tetra)
    assert not is_closed(tetra[:3])
    # two tetrahedra sharing the edge (0, 1): that edge joins 4 faces, the mesh is still closed
    other = np.array([[0, 1, 4], [0, 5, 1], [1, 5, 4], [4, 5, 0]])
    both = np.vstack([tetra, other])
    assert is_closed(both) and sorted(set(edge_use(both))) == [2, 4]


def test_nearest_axes_point_is_the_orbit_target():
    poses = [world_from_cam(a) for a in (0, 90, 200)]
    # all optical axes pass through the target exactly
    np.testing.assert_allclose(nearest_axes_point(poses), [0, 0, 20], atol=1e-9)


def test_tsdf_surface_is_closed_and_on_the_spheres():
    poses = [world_from_cam(a) for a in (0, 72, 144, 216, 288)]
    views = [DepthView(depth_map(T), F_PX, (W - 1) / 2, (H - 1) / 2, T) for T in poses]
    voxel = 1.0
    sdf, origin = tsdf_volume(views, [-80, -40, -10], [80, 50, 65], voxel_mm=voxel,
                              trunc_mm=3.0)
    v, f = zero_surface(sdf, origin, voxel)
    assert is_closed(f)
    up = v[:, 2] > 3.0                              # off the floor: on a sphere
    dist = np.min([np.abs(np.linalg.norm(v[up] - c, axis=1) - r) for c, r in SPHERES], axis=0)
    # exact depth: the zero crossing is linearly interpolated between voxel centres, and the
    # nearest-pixel depth lookup (1 px = 1.4 mm at 330 mm) errs on slanted rims and near the
    # floor contact; 0.3 mm median and 1.5 mm at the 95th percentile
    assert np.median(dist) < 0.3
    assert np.percentile(dist, 95) < 1.5
    floor = v[(np.abs(v[:, 0]) < 70) & (v[:, 1] < -30) & (np.abs(v[:, 2]) < 3)]
    # the floor in front of the spheres: flat at z = 0 to 0.1 mm (exact depth, averaged)
    assert len(floor) > 100 and abs(np.median(floor[:, 2])) < 0.1
    # outward winding: the enclosed volume (floor slab + spheres) is positive
    a, b, c = (v[f[:, i]] for i in range(3))
    assert np.einsum("ij,ij->i", a, np.cross(b, c)).sum() > 0


def test_clean_volume_removes_islands_and_fills_voids_only():
    # a solid ball of radius 12 voxels with a void of radius 3 inside, and a floating blob of
    # radius 2: exact signed distances (voxel units, clipped like the TSDF's [-1, 1])
    n = 48
    g = np.stack(np.meshgrid(*(np.arange(n),) * 3, indexing="ij"), axis=-1).astype(np.float32)
    ball = np.linalg.norm(g - 20, axis=-1) - 12
    void = 3 - np.linalg.norm(g - [20, 20, 24], axis=-1)
    blob = np.linalg.norm(g - 40, axis=-1) - 2
    sdf = np.clip(np.minimum(np.maximum(ball, void), blob) / 3, -1, 1).astype(np.float32)
    out, stats = clean_volume(sdf, min_share=0.01)
    assert stats == {"solid_islands_removed": 1, "voids_filled": 1}
    expected = np.clip(ball / 3, -1, 1)
    # the ball's own surface is untouched: same values wherever neither the void nor the blob is
    away = (void < -1) & (blob > 3)
    assert np.array_equal(out[away], sdf[away])
    assert (out[np.linalg.norm(g - [20, 20, 24], axis=-1) < 3] < 0).all()   # void now solid
    assert (out[np.linalg.norm(g - 40, axis=-1) < 2] > 0).all()             # blob now empty
    assert np.array_equal(out < 0, expected < 0)              # solid exactly where the ball is
    v, f = zero_surface(out, np.zeros(3), 1.0)
    assert is_closed(f)


@pytest.mark.slow
def test_icp_undoes_a_small_pose_error_and_refuses_a_large_one():
    poses = [world_from_cam(a) for a in (0, 120, 240)]
    clouds = [cloud(depth_map(T)) for T in poses]
    bad = [p.copy() for p in poses]
    bad[1][:3, 3] += [1.5, -1.0, 1.0]
    icp = FuseOptions(icp_voxel_mm=2.0, icp_max_distance_mm=4.0, icp_rounds=3)
    refined, res = refine_poses(clouds, bad, icp)
    # the capture's points land where they belong: RMS displacement below 0.3 mm (from 2 mm),
    # limited by the 2 mm thinning and the 1.4 mm pixel footprint of the exact clouds
    moved = transform(clouds[1], refined[1]) - transform(clouds[1], poses[1])
    assert np.sqrt((moved ** 2).sum(axis=1).mean()) < 0.3
    assert res[1].accepted and res[0].correction_mm == 0.0
    # a tolerance above any correction stops after the first pass: the poses of one pass
    one, _ = refine_poses(clouds, bad, replace(icp, icp_rounds=1))
    stopped, _ = refine_poses(clouds, bad, replace(icp, icp_rounds=20, icp_tolerance_mm=100.0))
    np.testing.assert_array_equal(stopped[1], one[1])
    assert not np.array_equal(refined[1], one[1])   # while 3 passes do move it further
    refined, res = refine_poses(clouds, bad, replace(icp, icp_rounds=1, icp_max_correction_mm=0.5))
    # a 2 mm correction is above the 0.5 mm limit: refused, the given pose is kept
    assert not res[1].accepted
    np.testing.assert_array_equal(refined[1], bad[1])


def _four_views_off():
    """Four exact views of the spheres on the floor, three of them off by 1.3-1.6 mm RMS
    (0.1 deg about the vertical and ~1 mm): views that share mostly floor and little object."""
    poses = [world_from_cam(a) for a in (0, 90, 180, 270)]
    clouds = [cloud(depth_map(T)) for T in poses]
    bad = [p.copy() for p in poses]
    c, s = np.cos(np.radians(0.1)), np.sin(np.radians(0.1))
    turn = np.array([[c, -s, 0, 0], [s, c, 0, 0], [0, 0, 1, 0], [0, 0, 0, 1.0]])
    for k, dt in ((1, [1.0, -0.8, 0.6]), (2, [-0.8, 0.9, -0.5]), (3, [0.4, 0.8, 1.0])):
        bad[k] = turn @ bad[k]
        bad[k][:3, 3] += dt
    return poses, clouds, bad


@pytest.mark.slow
def test_multiway_icp_undoes_pose_errors_of_several_captures():
    # four exact views; three of them off by 1.3-1.6 mm RMS (0.1 deg about the vertical and
    # ~1 mm). The pose graph brings each capture's points back within 0.5 mm RMS (measured
    # 0.28-0.39 mm: 2 mm thinning, 1.4 mm pixel footprint, the far floor amplifying any tilt);
    # the sequential passes settle 1.1-1.3 mm off for two of them (measured, 3 or 10 passes)
    poses, clouds, bad = _four_views_off()
    icp = FuseOptions(icp_voxel_mm=2.0, icp_max_distance_mm=4.0, icp_rounds=10,
                      icp_tolerance_mm=0.01, icp_method="multiway")
    refined, _ = refine_poses(clouds, bad, icp)
    for k in (1, 2, 3):
        before = transform(clouds[k], bad[k]) - transform(clouds[k], poses[k])
        moved = transform(clouds[k], refined[k]) - transform(clouds[k], poses[k])
        assert np.sqrt((before ** 2).sum(axis=1).mean()) > 1.0
        assert np.sqrt((moved ** 2).sum(axis=1).mean()) < 0.5, k
    np.testing.assert_array_equal(refined[0], poses[0])     # the fixed capture stays put


@pytest.mark.slow
def test_robust_icp_brings_views_sharing_mostly_floor_nearer_the_truth():
    # Views that share mostly floor and a little sphere surface. Plain least squares (the old
    # ICP, icp_robust 0) leaves captures 1 and 3 at 1.18 and 1.23 mm RMS (measured, 3 passes;
    # 0.43 mm for capture 2). Tukey's biweight at 4.685 robust sigmas of the residuals (pairs
    # well off their partner's plane stop pulling) gives 0.22 / 0.45 / 0.67 mm (measured); the
    # bound 0.8 mm sits between the two, above the 2 mm thinning's ~0.2 mm floor
    poses, clouds, bad = _four_views_off()
    icp = FuseOptions(icp_voxel_mm=2.0, icp_max_distance_mm=4.0, icp_rounds=3,
                      icp_robust=4.685)
    refined, res = refine_poses(clouds, bad, icp)
    for k in (1, 2, 3):
        moved = transform(clouds[k], refined[k]) - transform(clouds[k], poses[k])
        assert np.sqrt((moved ** 2).sum(axis=1).mean()) < 0.8, k
        assert res[k].accepted
    np.testing.assert_array_equal(refined[0], poses[0])     # the fixed capture stays put
    # all poses in one robust least-squares problem: 0.62 / 0.34 / 0.33 mm (measured, 20
    # steps), the same 0.8 mm bound
    refined, res = refine_poses(clouds, bad, replace(icp, icp_method="joint", icp_rounds=20,
                                                     icp_tolerance_mm=0.01))
    for k in (1, 2, 3):
        moved = transform(clouds[k], refined[k]) - transform(clouds[k], poses[k])
        assert np.sqrt((moved ** 2).sum(axis=1).mean()) < 0.8, k
        assert res[k].accepted
    np.testing.assert_array_equal(refined[0], poses[0])


def test_transform_applies_rotation_then_translation():
    T = np.eye(4)
    T[:3, :3] = [[0, -1, 0], [1, 0, 0], [0, 0, 1]]
    T[:3, 3] = [1, 2, 3]
    np.testing.assert_array_equal(transform(np.array([[1.0, 0, 0]]), T), [[1, 3, 3]])


def test_fused_surface_is_smoother_than_each_views_depth_noise():
    # five views with 0.6 mm Gaussian depth noise per pixel and 2 % stray pixels 20-120 mm
    # behind the true surface (matching outliers). The volume as it was (any view carves, no
    # channel filling: min_carving_views 1, no close_solid) gives 0.94 mm RMS on the spheres
    # and 40 % of its vertices in channels under the floor; now 0.74 mm and 5 %
    rng = np.random.default_rng(3)
    poses = [world_from_cam(a) for a in (0, 72, 144, 216, 288)]
    views = []
    for T in poses:
        d = depth_map(T)
        d = d + rng.normal(0, 0.6, d.shape).astype(np.float32)
        stray = rng.random(d.shape) < 0.02
        d[stray] += rng.uniform(20, 120, stray.sum()).astype(np.float32)
        views.append(DepthView(d, F_PX, (W - 1) / 2, (H - 1) / 2, T))
    voxel = 1.0
    sdf, origin = tsdf_volume(views, [-80, -40, -40], [80, 50, 65], voxel_mm=voxel,
                              trunc_mm=3.0, min_carving_views=2)
    sdf, _ = close_solid(sdf, 1)
    sdf, _ = clean_volume(sdf)
    v, f = zero_surface(sdf, origin, voxel)
    assert is_closed(f)
    up = v[:, 2] > 5.0
    dist = np.min([np.abs(np.linalg.norm(v[up] - c, axis=1) - r) for c, r in SPHERES], axis=0)
    near = dist < 3.0                                # the spheres (not the floor's rim)
    assert near.sum() > 2000
    # rougher than one view's 0.6 mm only by the pits that strays leave where one view sees
    assert np.sqrt(np.mean(dist[near] ** 2)) < 0.8
    # few channels under the floor: most vertices below it are on the volume's border
    below = v[:, 2] < -4.0
    inner = np.all((v > np.asarray(origin) + 1.5 * voxel) &
                   (v < np.asarray(origin) + (np.array(sdf.shape[::-1]) - 2.5) * voxel), axis=1)
    assert (below & inner).sum() < 0.1 * len(v)


def test_close_solid_fills_thin_channels_and_keeps_wide_free_space():
    sdf = np.full((40, 40, 40), -1.0, np.float32)
    sdf[20:, :, :] = 1.0                            # free half space above z = 20
    sdf[5:20, 10, 10] = 0.5                         # a 1-voxel channel from it into the solid
    sdf[5:12, 25:32, 25:32] = 0.5                   # a wide pocket (enclosed: clean fills it)
    out, filled = close_solid(sdf, 1)
    # the channel is filled but for its mouth: the 2 voxels next to the wide free space
    assert filled == 13 and (out[5:18, 10, 10] < 0).all() and (out[18:20, 10, 10] > 0).all()
    assert (out[5:12, 25:32, 25:32] > 0).all() and (out[21:] > 0).all()


def test_supported_extent_leaves_out_one_captures_stray_depth():
    """A floor (z = 0) and a dome (radius 30 mm, top at z = 30) seen by four captures, each
    with 20 % stray points of its own spread from 100 mm under the floor to 120 mm above it:
    the extent is the floor to the dome's top, within a voxel; share 0 keeps every point."""
    from workflow.core.fuse_region import supported_extent

    rng = np.random.default_rng(3)
    pts, cap = [], []
    for k in range(4):
        xy = rng.uniform(-100, 100, (40000, 2))
        floor = np.c_[xy, rng.normal(0, 0.2, len(xy))]
        d = rng.normal(size=(8000, 3))
        d[:, 2] = np.abs(d[:, 2])
        dome = 30 * d / np.linalg.norm(d, axis=1, keepdims=True)
        stray = np.c_[rng.uniform(-150, 150, (12000, 2)), rng.uniform(-100, 120, 12000)]
        p = np.vstack([floor, dome, stray])
        pts.append(p)
        cap.append(np.full(len(p), k))
    pts, cap = np.vstack(pts), np.concatenate(cap)
    lo, hi = supported_extent(pts, cap, 1.5, 0.005)
    # floor noise 0.2 mm: its lowest slab starts at most a voxel (1.5 mm) under it
    assert -1.5 - 1.0 <= lo <= 0.0
    # the dome's top slab (a cap of few voxels) is kept: hi within a voxel above 30 mm
    assert 30.0 - 1.5 <= hi <= 30.0 + 1.5
    lo0, hi0 = supported_extent(pts, cap, 1.5, 0.0)
    assert lo0 < -90 and hi0 > 110


def test_scattered_holes_do_not_grow_the_surface():
    """Half of every view's pixels are holes (scattered, as a matcher leaves them on the
    turntable's box sides: 37-46 % matched), the rest exact depth with 0.6 mm noise and 2 %
    strays 20-120 mm behind. A voxel no measured depth reaches used to be solid when any view
    saw it hidden (from behind the object): in front of a face whose views had holes there,
    the surface grew outwards (median +0.30 mm, RMS 1.6 mm on the spheres). With the votes of
    the depth around small holes (``hole_vote_px``) it stays on the spheres."""
    rng = np.random.default_rng(3)
    poses = [world_from_cam(a) for a in (0, 72, 144, 216, 288)]
    views = []
    for T in poses:
        d = depth_map(T) + rng.normal(0, 0.6, (H, W)).astype(np.float32)
        stray = rng.random(d.shape) < 0.02
        d[stray] += rng.uniform(20, 120, stray.sum()).astype(np.float32)
        d[rng.random(d.shape) < 0.5] = np.nan
        views.append(DepthView(d, F_PX, (W - 1) / 2, (H - 1) / 2, T))
    opts = FuseOptions()
    assert opts.hole_vote_px > 0
    sdf, origin = tsdf_volume(views, [-80, -40, -40], [80, 50, 65], voxel_mm=1.0, trunc_mm=3.0,
                              min_carving_views=2, hole_vote_px=opts.hole_vote_px)
    sdf, _ = close_solid(sdf, 1)
    sdf, _ = clean_volume(sdf)
    v, f = zero_surface(sdf, origin, 1.0)
    assert is_closed(f)
    up = v[:, 2] > 5.0
    dist = np.min([np.linalg.norm(v[up] - c, axis=1) - r for c, r in SPHERES], axis=0)
    dist = dist[np.abs(dist) < 5]
    # measured -0.09 mm median, 0.84 mm RMS with two noise seeds (the strays' carving pulls
    # a little inwards); the old rule gave +0.27 to +0.30 mm and 1.5-1.6 mm
    assert abs(np.median(dist)) < 0.15
    assert np.sqrt(np.mean(dist ** 2)) < 1.0
