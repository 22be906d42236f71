"""The fused model's truth check (core/fuse_truth.py) on exact synthetic surfaces: the rigid
alignment takes a frame offset out of the per-face RMS and leaves a shape error in it."""

import numpy as np
import pytest

from workflow.core.fuse import transform
from workflow.core.fuse_truth import align_to_truth, truth_check


def _rotation(w) -> np.ndarray:
    """Rotation matrix of the rotation vector ``w`` (radians)."""
    import cv2

    return cv2.Rodrigues(np.asarray(w, np.float64).reshape(3, 1))[0]


EDGES = np.array([160.0, 110.0, 80.0])
RADIUS = 50.0


def _scene():
    """objects.json-like truth in a camera frame looking down at 35 deg onto a floor, and the
    exact surface samples (2 mm grid) of what the cameras see: the box's five free faces, the
    sphere above 20 deg below its equator, the floor outside both footprints."""
    tilt = _rotation(np.radians([-125.0, 0.0, 0.0])) @ _rotation(np.radians([0.0, 0.0, 20.0]))
    floor_point = np.array([0.0, 60.0, 700.0])
    up = tilt @ np.array([0.0, 0.0, 1.0])
    box_c = floor_point + tilt @ np.array([-60.0, 0.0, EDGES[2] / 2])
    box_axes = tilt @ _rotation(np.radians([0.0, 0.0, 30.0]))
    sph_c = floor_point + tilt @ np.array([90.0, 20.0, RADIUS])
    truth = {"floor_plane": {"normal": up.tolist(), "offset_mm": float(up @ floor_point)},
             "objects": [{"name": "box", "type": "box", "edges_mm": EDGES.tolist(),
                          "center_mm": box_c.tolist(), "axes_R": box_axes.tolist()},
                         {"name": "sphere", "type": "sphere", "diameter_mm": 2 * RADIUS,
                          "center_mm": sph_c.tolist()}]}
    half = EDGES / 2
    pts, top = [], None
    for a in range(3):
        b, c = [k for k in range(3) if k != a]
        # cell centres (1 mm off the edges): no sample on the inner part's border, where the
        # fit's 1e-9 mm could move it in or out of the face's selection
        u, v = np.meshgrid(np.arange(1 - half[b], half[b], 2.0),
                           np.arange(1 - half[c], half[c], 2.0))
        for sgn in (-1, 1):
            if a == 2 and sgn < 0:
                continue                                   # stands on the floor
            q = np.zeros((u.size, 3))
            q[:, a], q[:, b], q[:, c] = sgn * half[a], u.ravel(), v.ravel()
            if a == 2:
                top = (len(np.concatenate(pts)) if pts else 0, q)
            pts.append(q @ box_axes.T + box_c)
    k = np.arange(20000) + 0.5                             # Fibonacci sphere
    phi, z = np.pi * (3 - np.sqrt(5)) * k, 1 - 2 * k / 20000
    s = np.stack([np.sqrt(1 - z ** 2) * np.cos(phi), np.sqrt(1 - z ** 2) * np.sin(phi), z], 1)
    s = s[s[:, 2] > -np.sin(np.radians(20))]
    pts.append(s @ tilt.T * RADIUS + sph_c)
    g = np.arange(-250.0, 250.0, 2.0)
    fx, fy = np.meshgrid(g, g)
    f = np.stack([fx.ravel(), fy.ravel(), np.zeros(fx.size)], 1)
    qb = (f - [-60.0, 0.0, 0.0]) @ _rotation(np.radians([0.0, 0.0, 30.0]))
    keep = np.any(np.abs(qb[:, :2]) > half[:2], axis=1)
    keep &= np.linalg.norm(f[:, :2] - [90.0, 20.0], axis=1) > RADIUS
    pts.append(f[keep] @ tilt.T + floor_point)
    return truth, np.concatenate(pts), top


def _motion(rot_deg, shift_mm):
    T = np.eye(4)
    T[:3, :3] = _rotation(np.radians(rot_deg))
    T[:3, 3] = shift_mm
    return T


def _box(check):
    return next(t for t in check if t["type"] == "box")


def test_rigidly_moved_exact_model_reads_zero():
    truth, pts, _ = _scene()
    # the turntable's frame offset is ~0.4 mm and 0.03 deg; a larger one shows the fit is not
    # just first order. Rotation about the camera origin: 0.05 deg at 700 mm is 0.6 mm.
    moved = transform(pts, _motion([0.05, -0.03, 0.02], [0.3, -0.5, 0.4]))
    raw = _box(truth_check(moved, truth))["face_rms_mm"]
    assert min(raw.values()) > 0.1                        # the offset shows unaligned
    T, info = align_to_truth(moved, truth)
    aligned = truth_check(transform(moved, T), truth)
    # exact surfaces: what is left is the solver's convergence (1e-6 mm steps)
    assert max(_box(aligned)["face_rms_mm"].values()) < 1e-4
    sphere = next(t for t in aligned if t["type"] == "sphere")
    assert sphere["rms_mm"] < 1e-4
    assert info["rms_after_mm"] < 1e-4 < info["rms_before_mm"]
    assert set(_box(aligned)["face_rms_mm"]) == {"-0", "+0", "-1", "+1", "+2"}
    # the motion found undoes the one applied
    assert np.allclose(T @ _motion([0.05, -0.03, 0.02], [0.3, -0.5, 0.4]), np.eye(4), atol=1e-6)


def test_bump_on_top_reads_its_rms():
    truth, pts, (start, q) = _scene()
    half = EDGES / 2
    inner = np.all(np.abs(q[:, :2]) < half[:2] - 8, axis=1)
    # a ripple over the top's inner part: cos x cos y, two whole periods across the inner
    # samples each way (n samples 2 mm apart: period n mm), so its mean and first moments over
    # them vanish (no rigid motion can take any of it) and its RMS is A / 2
    amp = 0.6
    lx, ly = (len(np.unique(q[inner, k])) * 2.0 / 2 for k in (0, 1))
    ripple = amp * np.cos(2 * np.pi * q[:, 0] / lx) * np.cos(2 * np.pi * q[:, 1] / ly)
    up_box = np.array(truth["objects"][0]["axes_R"])[:, 2]
    bumped = pts.copy()
    bumped[start:start + len(q)] += np.outer(np.where(inner, ripple, 0.0), up_box)
    expect = float(np.sqrt(np.mean(ripple[inner] ** 2)))
    assert expect == pytest.approx(amp / 2, rel=1e-9)      # whole periods: exactly A/2
    moved = transform(bumped, _motion([0.02, 0.04, -0.03], [-0.4, 0.2, 0.3]))
    T, _ = align_to_truth(moved, truth)
    rms = _box(truth_check(transform(moved, T), truth))["face_rms_mm"]
    # the ripple is orthogonal to every rigid motion: what is left is convergence
    assert rms["+2"] == pytest.approx(expect, rel=1e-4)
    assert max(v for k, v in rms.items() if k != "+2") < 1e-3

    # a one-sided bump (a 40 mm square 0.8 mm high) has a mean the fit can partly take as a
    # shift of the top, held back by the floor and the sides; it still reads most of its RMS
    bump = np.where(np.all(np.abs(q[:, :2]) < 20, axis=1), 0.8, 0.0)
    bumped = pts.copy()
    bumped[start:start + len(q)] += np.outer(bump, up_box)
    expect = float(np.sqrt(np.mean(bump[inner] ** 2)))
    T, _ = align_to_truth(transform(bumped, _motion([0.0, 0.03, 0.0], [0.2, 0.2, -0.2])), truth)
    got = _box(truth_check(transform(transform(bumped, _motion([0.0, 0.03, 0.0],
                                                                 [0.2, 0.2, -0.2])), T),
                           truth))["face_rms_mm"]["+2"]
    assert 0.9 * expect < got <= expect * 1.001


def test_no_box_is_not_degenerate():
    truth, pts, _ = _scene()
    truth = dict(truth, objects=[o for o in truth["objects"] if o["type"] == "sphere"])
    up, c = np.array(truth["floor_plane"]["normal"]), np.array(truth["objects"][0]["center_mm"])
    on_floor = np.abs(pts @ up - truth["floor_plane"]["offset_mm"]) < 1e-6
    pts = pts[on_floor | (np.abs(np.linalg.norm(pts - c, axis=1) - RADIUS) < 1e-6)]
    moved = transform(pts, _motion([0.0, 0.0, 0.0], [0.3, -0.2, 0.1]))
    T, info = align_to_truth(moved, truth)
    assert np.all(np.isfinite(T))
    assert info["rms_after_mm"] < 1e-4
