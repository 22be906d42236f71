"""The fused region of :mod:`workflow.core.fuse`: where the volume sits and how far it reaches.

Pure functions on point arrays (numpy): the turntable centre the cameras' optical axes point
at (:func:`nearest_axes_point`), the volume's axes (:func:`grid_frame`) and its extent along
the floor's normal that two captures agree on (:func:`supported_extent`). Moved here from
``fuse.py`` unchanged (``fuse`` re-exports them).
"""

from __future__ import annotations

import numpy as np


def supported_extent(local: np.ndarray, capture: np.ndarray, voxel_mm: float,
                     share: float) -> tuple[float, float]:
    """(lowest, highest) z of the points that at least two captures agree on, mm.

    The points (in the region's frame, z up) are binned into voxels of ``voxel_mm``; a voxel
    holding points of two or more captures is *supported* (one capture's stray depth rarely
    falls in the same voxel as another's: on the turntable, 240 000 stray points under the
    floor and above the objects, against a floor and box top that every capture sees). The
    extent runs from the lowest to the highest slab (one voxel thick along z) with at least
    ``share`` of the supported voxels of the fullest slab. ``share`` 0, or fewer than two
    captures: the points' whole range.
    """
    z = local[:, 2]
    if share <= 0 or len(np.unique(capture)) < 2:
        return float(z.min()), float(z.max())
    cell = np.floor(local / voxel_mm).astype(np.int64)
    cmin = cell.min(axis=0)
    cell -= cmin
    dims = cell.max(axis=0) + 1
    n_cap = int(capture.max()) + 1
    key = (cell[:, 2] * dims[1] + cell[:, 1]) * dims[0] + cell[:, 0]
    vox, count = np.unique(np.unique(key * n_cap + capture) // n_cap, return_counts=True)
    slab = np.bincount(vox[count >= 2] // (dims[0] * dims[1]), minlength=int(dims[2]))
    if not slab.any():
        return float(z.min()), float(z.max())
    ok = np.nonzero(slab >= share * slab.max())[0]
    return float((ok[0] + cmin[2]) * voxel_mm), float((ok[-1] + 1 + cmin[2]) * voxel_mm)


def grid_frame(points: np.ndarray, camera_centres: np.ndarray) -> np.ndarray:
    """(4, 4) rigid ``common_from_grid``: axes along the principal directions of the points, z
    the direction of least spread (a floor's normal) turned towards the cameras, origin at the
    points' mean. A volume on these axes fits a turntable's floor and objects snugly.

    Parameters
    ----------
    points : (N, 3) points in the common frame, mm (N >= 3).
    camera_centres : (K, 3) camera positions in the common frame, mm.
    """
    mean = points.mean(axis=0)
    _, vec = np.linalg.eigh(np.cov((points - mean).T))      # ascending eigenvalues
    z = vec[:, 0]
    if (np.asarray(camera_centres) - mean).mean(axis=0) @ z < 0:
        z = -z
    x = vec[:, 2] if vec[0, 2] >= 0 else -vec[:, 2]           # a fixed sign: reproducible
    T = np.eye(4)
    T[:3, :3] = np.stack([x, np.cross(z, x), z], axis=1)
    T[:3, 3] = mean
    return T


def nearest_axes_point(poses: list[np.ndarray]) -> np.ndarray:
    """The point closest (least squares) to all cameras' optical axes: a turntable's centre.

    Parameters
    ----------
    poses : (4, 4) ``common_from_rect`` of at least two cameras with non-parallel axes.
    """
    A = np.zeros((3, 3))
    b = np.zeros(3)
    for T in poses:
        d = T[:3, 2] / np.linalg.norm(T[:3, 2])
        P = np.eye(3) - np.outer(d, d)
        A += P
        b += P @ T[:3, 3]
    return np.linalg.solve(A, b)
