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
