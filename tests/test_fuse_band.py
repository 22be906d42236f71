"""fuse core: filled depth that votes only near its own surface (``DepthView.band``,
the fuse option ``band_sources``).

Truth: the exact depth maps of tests/test_fuse.py (two spheres on a floor, five views). Two of
the views get what a plane fill does at an object's outline: the floor's depth spread over the
outer 6 pixels of each sphere. Voted like matched depth it says "free" for the spheres' rims;
as band depth it says nothing there, and the other views keep the rims.
"""

from __future__ import annotations

import numpy as np
from scipy import ndimage

from tests.test_fuse import F_PX, SPHERES, H, W, depth_map, world_from_cam
from workflow.core.fuse import DepthView, is_closed, tsdf_volume, zero_surface


def _floor_depth(T: np.ndarray) -> np.ndarray:
    u, v = np.meshgrid(np.arange(W), np.arange(H))
    d = np.stack([(u - (W - 1) / 2) / F_PX, (v - (H - 1) / 2) / F_PX, np.ones_like(u, float)],
                 axis=-1) @ T[:3, :3].T
    with np.errstate(divide="ignore"):
        t = -T[2, 3] / d[..., 2]
    return np.where(t > 0, t, np.inf).astype(np.float32)


def _rim_error(band: bool) -> tuple[float, bool]:
    poses = [world_from_cam(a) for a in (0, 72, 144, 216, 288)]
    views = []
    for k, T in enumerate(poses):
        depth = depth_map(T)
        mask = None
        if k < 2:
            floor = _floor_depth(T)
            obj = depth < floor - 1.0
            rim = obj & ~ndimage.binary_erosion(obj, iterations=6)
            depth = np.where(rim, floor, depth)
            mask = rim if band else None
        views.append(DepthView(depth, F_PX, (W - 1) / 2, (H - 1) / 2, T, None, mask))
    sdf, origin = tsdf_volume(views, [-80, -40, -10], [80, 50, 65], voxel_mm=1.0, trunc_mm=3.0)
    v, f = zero_surface(sdf, origin, 1.0)
    up = v[:, 2] > 3.0
    dist = np.min([np.linalg.norm(v[up] - c, axis=1) - r for c, r in SPHERES], axis=0)
    return float(np.percentile(dist, 5)), is_closed(f)


def test_band_depth_fills_without_carving_the_outline():
    carved, _ = _rim_error(band=False)
    kept, closed = _rim_error(band=True)
    # measured (5th percentile of the radial distance): the bled floor depth carves the rims
    # 8.0 mm into the spheres; as band depth -0.53 mm, the exact maps alone -0.51 mm (the
    # nearest-pixel lookup on slanted rims, tests/test_fuse.py); bounds halfway and 0.5 mm
    # above the exact maps' figure
    assert carved < -4.0
    assert kept > -1.0
    assert closed



BOX = (np.array([-40.0, -25.0, 0.0]), np.array([40.0, 25.0, 40.0]))   # on the floor, mm


def _box_depth(T: np.ndarray) -> np.ndarray:
    """Exact Z per pixel of a box on the floor (and the floor) seen by the camera ``T``."""
    u, v = np.meshgrid(np.arange(W), np.arange(H))
    d = np.stack([(u - (W - 1) / 2) / F_PX, (v - (H - 1) / 2) / F_PX, np.ones_like(u, float)],
                 axis=-1) @ T[:3, :3].T
    o = T[:3, 3]
    with np.errstate(divide="ignore", invalid="ignore"):
        t1, t2 = (BOX[0] - o) / d, (BOX[1] - o) / d
        t_in = np.minimum(t1, t2).max(axis=-1)
        t_out = np.maximum(t1, t2).min(axis=-1)
    t = np.where((t_in <= t_out) & (t_in > 0), t_in, np.inf)
    return np.minimum(t, _floor_depth(T)).astype(np.float32)


def _patch_offsets(band_carving: bool):
    """Five exact views of the box; in each, the pixels of a patch of its face y = -25 mm
    (x within 25 mm of the middle, z 8 to 32 mm: a blank print the matcher left unmatched) hold
    the floor's depth as band depth (a plane fill that spread the background over it). Returns
    the outward offsets of the mesh over the patch's inner part (and out to 12 mm from the
    face), and whether the mesh is closed."""
    views = []
    for a in (0, 72, 144, 216, 288):
        T = world_from_cam(a)
        depth = _box_depth(T)
        u, v = np.meshgrid(np.arange(W), np.arange(H))
        ray = np.stack([(u - (W - 1) / 2) / F_PX, (v - (H - 1) / 2) / F_PX,
                        np.ones_like(u, float)], axis=-1)
        with np.errstate(invalid="ignore"):
            p = (ray * depth[..., None]) @ T[:3, :3].T + T[:3, 3]
        patch = (np.abs(p[..., 1] + 25) < 0.01) & (np.abs(p[..., 0]) < 25) & \
            (p[..., 2] > 8) & (p[..., 2] < 32)
        depth = np.where(patch, _floor_depth(T), depth)
        views.append(DepthView(depth, F_PX, (W - 1) / 2, (H - 1) / 2, T, None, patch))
    sdf, origin = tsdf_volume(views, [-70, -60, -10], [70, 50, 60], voxel_mm=1.0, trunc_mm=3.0,
                              min_carving_views=2, hole_vote_px=4.0, band_carving=band_carving)
    vert, f = zero_surface(sdf, origin, 1.0)
    on = (np.abs(vert[:, 0]) < 20) & (vert[:, 2] > 13) & (vert[:, 2] < 27) & \
        (vert[:, 1] > -37) & (vert[:, 1] < -13)
    return -25.0 - vert[on, 1], is_closed(f)


def test_band_carving_clears_the_space_in_front_of_a_wrongly_filled_face():
    """Where the views of a box face hold band depth far behind it (the floor's plane spread
    over a blank patch) and no measured depth, no view votes in front of the patch (band depth
    does not carve) and the views from behind see that space hidden: it stays solid, a plateau
    standing out of the face (the turntable's side faces, docs/multiview.md). With
    ``band_carving`` two views whose band depth, and whose measured depth around the patch (the
    face's own plane), are far behind a voxel make it free; inside the box the face around the
    patch is in front, so nothing is carved there."""
    old, _ = _patch_offsets(band_carving=False)
    new, closed = _patch_offsets(band_carving=True)
    rms = [float(np.sqrt(np.mean(x ** 2))) for x in (old, new)]
    assert closed
    # measured: without band carving median +2.0 mm, RMS 2.35 mm (the exact views without the
    # patch: 0.00, 0.18 mm); with it median 0.00 mm, RMS 1.12 mm, 1st percentile -2.3 mm (the
    # nearest measured pixel around the patch lies on the slanted face, up to 7.7 mm further
    # than the patch's middle, so voxels just inside the face pass that test: the carving is
    # bounded by that depth, not zero; without the test, band depth alone, -3.5 mm median and
    # 3.5 mm RMS, a crater). Bounds about halfway between the old and the new figures.
    assert np.median(old) > 1.0
    assert abs(np.median(new)) < 0.5
    assert rms[1] < 0.6 * rms[0]
    assert np.percentile(new, 1) > -3.5

