"""Feature-preserving mesh denoising (core/normal_filter.py) on meshes with exact truth.

Truth: the zero level set of an exact signed distance (a 80 x 60 x 40 mm box, a 50 mm sphere)
plus a smooth random field (Gaussian-filtered white noise, 4 mm correlation length, 1 mm
standard deviation in the distance), extracted like the fused mesh (core.fuse.zero_surface,
1.5 mm voxels). The noise has the fused turntable mesh's scale: bumps a few mm across and about
1 mm high (the top face there: 0.82 mm RMS).
"""

from __future__ import annotations

import numpy as np
import pytest
from scipy import ndimage

from workflow.core.fuse import is_closed, zero_surface
from workflow.core.normal_filter import denoise_mesh

HALF = np.array([40.0, 30.0, 20.0])
RADIUS = 50.0
VOXEL = 1.5
OPTS = {"sigma_s_mm": 3.0, "sigma_r_deg": 20.0, "normal_iterations": 10, "vertex_iterations": 200}


def _noisy(kind: str, seed: int = 0):
    ax = np.arange(-60.0, 60.0 + VOXEL, VOXEL)
    z, y, x = np.meshgrid(ax, ax, ax, indexing="ij")
    if kind == "box":
        q = np.stack([np.abs(x) - HALF[0], np.abs(y) - HALF[1], np.abs(z) - HALF[2]])
        sdf = np.linalg.norm(np.maximum(q, 0), axis=0) + np.minimum(q.max(axis=0), 0)
    else:
        sdf = np.sqrt(x * x + y * y + z * z) - RADIUS
    noise = ndimage.gaussian_filter(np.random.default_rng(seed).standard_normal(sdf.shape),
                                    4.0 / VOXEL)
    sdf = sdf + noise / noise.std()
    return zero_surface(sdf.astype(np.float32), np.full(3, ax[0]), VOXEL)


def _face_bands(v: np.ndarray):
    """Per face (axis, sign): the offsets from the true plane of the vertices over its inner
    part (8 mm in from its edges, within 5 mm of it), mm."""
    for a in range(3):
        o = np.delete(np.arange(3), a)
        inner = np.all(np.abs(v[:, o]) < HALF[o] - 8, axis=1)
        for s in (-1, 1):
            band = inner & (np.abs(v[:, a] - s * HALF[a]) < 5)
            yield v[band, a] - s * HALF[a]


def _face_rms(v: np.ndarray) -> np.ndarray:
    return np.array([np.sqrt(np.mean(d ** 2)) for d in _face_bands(v)])


def _face_offsets(v: np.ndarray) -> np.ndarray:
    return np.array([np.median(d) for d in _face_bands(v)])


def _edge_rounding(v: np.ndarray) -> float:
    """How far the vertices next to the box's 4 vertical edges stay from the nearer true face
    plane (95th percentile, mm): a rounded edge cuts the corner, a sharp one keeps to the
    planes."""
    near = ((np.abs(np.abs(v[:, 0]) - HALF[0]) < 4) & (np.abs(np.abs(v[:, 1]) - HALF[1]) < 4)
            & (np.abs(v[:, 2]) < HALF[2] - 8))
    d = np.minimum(np.abs(np.abs(v[near, 0]) - HALF[0]), np.abs(np.abs(v[near, 1]) - HALF[1]))
    return float(np.percentile(d, 95))


@pytest.fixture(scope="module")
def box():
    return _noisy("box")


@pytest.mark.slow
def test_flat_faces_get_flatter_and_edges_stay(box):
    v, f = box
    w = denoise_mesh(v, f, **OPTS)
    before, after = _face_rms(v), _face_rms(w)
    # measured (seed 0): 0.59-0.99 mm before, 0.37-0.50 after, each face 0.50-0.62 x its
    # own; another draw (seed 1) 0.27-0.86 after, 0.35-0.75 x. Bounds between the two
    assert before.min() > 0.5
    assert after.max() < 0.6 and np.all(after < 0.7 * before)
    # the faces stay where they were: the median offset moves by 0.22 mm at most (seed 0;
    # 0.25 seed 1: the bumps' mean is not their vertices' median), under a third of the
    # noise's 1 mm
    assert np.abs(_face_offsets(w) - _face_offsets(v)).max() < 0.3
    # edges: sharper than before (the noise rounds them; measured 1.50 -> 1.08 mm), and
    # sharper than the same spatial support without the normal weight (sigma 90 deg: 2.32 mm,
    # and faces rougher than before: 0.70-1.50 mm, the edges smeared into the faces)
    plain = denoise_mesh(v, f, **{**OPTS, "sigma_r_deg": 90.0})
    assert _edge_rounding(w) < 0.8 * _edge_rounding(v)
    assert _edge_rounding(w) < 0.6 * _edge_rounding(plain)
    assert is_closed(f)


def test_sphere_keeps_its_radius():
    v, f = _noisy("sphere")
    w = denoise_mesh(v, f, **OPTS)
    r0, r1 = np.linalg.norm(v, axis=1), np.linalg.norm(w, axis=1)
    rms0, rms1 = np.sqrt(np.mean((r0 - RADIUS) ** 2)), np.sqrt(np.mean((r1 - RADIUS) ** 2))
    # measured 0.95 -> 0.54 mm (seed 1: 0.92 -> 0.50); the curvature (a face's 2 sigma = 6 mm
    # neighbourhood turns by 7 deg) is well below the 20 deg normal sigma, so the sphere is
    # smoothed as a whole
    assert rms1 < 0.65 * rms0
    # the radius: the mean moves by 0.0014 mm; bound 0.05 mm (0.1 % of the diameter: 0.1 mm)
    assert abs(r1.mean() - r0.mean()) < 0.05


def test_off_returns_the_vertices_and_a_clean_cube_keeps_its_faces():
    v, f = _noisy("sphere")
    assert np.array_equal(denoise_mesh(v, f, **{**OPTS, "normal_iterations": 0}), v)
    # a noise-free axis-aligned cube: the vertices over its faces' inner parts (8 mm in from
    # the edges, as on the box) stay on their planes within 0.09 mm (measured): the
    # extraction's 45 deg bevel at the edges, 2.2 sigma off in normal, still pulls a little,
    # and the ten passes carry it inwards; bound 0.15 mm
    ax = np.arange(-30.0, 30.0 + VOXEL, VOXEL)
    z, y, x = np.meshgrid(ax, ax, ax, indexing="ij")
    sdf = np.maximum(np.maximum(np.abs(x), np.abs(y)), np.abs(z)) - 20.2
    cv, cf = zero_surface(sdf.astype(np.float32), np.full(3, ax[0]), VOXEL)
    cw = denoise_mesh(cv, cf, **OPTS)
    flat = np.sum(np.abs(cv) < 20.2 - 8, axis=1) == 2
    assert flat.sum() > 100
    on = np.abs(cv[flat]).max(axis=1)
    assert np.abs(np.abs(cw[flat]).max(axis=1) - on).max() < 0.15


def test_threads_do_not_change_the_result(box):
    import numba

    v, f = box
    ref = denoise_mesh(v, f, **{**OPTS, "normal_iterations": 2, "vertex_iterations": 10})
    old = numba.get_num_threads()
    try:
        numba.set_num_threads(1)
        one = denoise_mesh(v, f, **{**OPTS, "normal_iterations": 2, "vertex_iterations": 10})
    finally:
        numba.set_num_threads(old)
    assert np.array_equal(ref, one)
