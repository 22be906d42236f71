"""The turntable motion model (core/turntable.py) and the ICP held to it (fuse_icp)."""

from dataclasses import replace

import numpy as np
import pytest
from tests.test_fuse import cloud, depth_map, world_from_cam

from workflow.core.fuse import FuseOptions, refine_poses, transform
from workflow.core.turntable import fit_turntable, off_model, turn_about, turntable_misfit

AXIS = np.array([0.0, 0.0, 1.0])             # test_fuse's orbit turns about the world's z axis


def _orbit(azimuths, axis=AXIS, point=np.zeros(3)):
    """Poses on an exact turntable: the first camera turned about (axis, point)."""
    first = world_from_cam(azimuths[0])
    return [turn_about(axis, point, np.radians(a - azimuths[0])) @ first for a in azimuths]


def test_fit_recovers_an_exact_turntable():
    # a tilted axis away from the origin, the reference not at angle 0 of the world: the fit
    # is closed form, so it recovers the model to rounding (1e-9)
    axis = np.array([0.1, -0.2, 1.0]) / np.linalg.norm([0.1, -0.2, 1.0])
    point = np.array([30.0, -12.0, 0.0])
    point = point - axis * (axis @ point)
    poses = _orbit([10, 55, 100, 190, 280], axis, point)
    model = fit_turntable(poses)
    np.testing.assert_allclose(model.axis, axis, atol=1e-9)
    np.testing.assert_allclose(model.point, point, atol=1e-9)
    np.testing.assert_allclose(np.degrees(model.angles), [0, 45, 90, 180, 270 - 360], atol=1e-9)
    for T, S in zip(poses, model.poses(poses[0])):
        np.testing.assert_allclose(T, S, atol=1e-9)
    assert max(mm for _, mm in off_model(poses, model, poses[0], np.zeros(3))) < 1e-9


def test_misfit_names_the_capture_off_the_circle():
    poses = _orbit([0, 90, 180, 270])
    assert turntable_misfit(poses, np.zeros(3)) is None
    # 0.3 mm off the circle: within the 5 mm a registration may scatter (the turntable
    # project's SfM poses lie 0.13-0.49 mm off theirs)
    near = [p.copy() for p in poses]
    near[2][:3, 3] += [0.3, 0.0, 0.0]
    assert turntable_misfit(near, np.zeros(3)) is None
    far = [p.copy() for p in poses]
    far[2][:3, 3] += [0.0, 0.0, 40.0]           # a hand-held capture 40 mm higher
    why = turntable_misfit(far, np.zeros(3), ["a", "b", "c", "d"])
    assert why is not None and why.startswith("c lies") and "mm off the nearest turntable" in why
    # captures turned by 3 deg only: the axis is not defined well enough
    assert "turned by at most 3.0 deg" in turntable_misfit(_orbit([0, 2, 3]), np.zeros(3))
    # a second ring (the rig 20 deg higher for two of the captures) is no one turntable's
    rings = _orbit([0, 90, 180, 270]) + [world_from_cam(a, elevation_deg=60.0) for a in (45, 225)]
    assert "mm off the nearest turntable" in turntable_misfit(rings, np.zeros(3))


def _at_objects(clouds, poses, truth, k, radius_mm=80.0):
    """RMS (mm) of capture ``k``'s points within ``radius_mm`` of the turning axis (the
    spheres and the floor under them: the far floor would weigh a rotation by its lever)."""
    X = transform(clouds[k], truth[k])
    m = np.linalg.norm(X[:, :2], axis=1) < radius_mm
    return float(np.sqrt(((transform(clouds[k], poses[k]) - X)[m] ** 2).sum(axis=1).mean()))


@pytest.mark.slow
def test_icp_held_to_the_turntable_undoes_its_errors():
    # four exact views of the spheres on the floor, the registration off along the model
    # itself: the axis tilted by 0.2 deg and shifted by 0.8 mm, the angles off by 0.1-0.2 deg
    # (1.2-1.8 mm RMS at the objects). Held to the turntable, the ICP takes every capture
    # within 0.3 mm RMS there (measured 0.17-0.24 mm; the free joint solve reaches 0.20-0.22
    # and the pose graph 0.22-0.31 mm on the same start, the limit of this fixture's 2 mm
    # thinning and 1.4 mm pixel footprint), and the default free passes (3) stay at
    # 0.29-0.82 mm
    truth = _orbit([0, 90, 180, 270])
    clouds = [cloud(depth_map(T)) for T in truth]
    tilt = np.array([np.radians(0.2), 0.0, 1.0])
    bad = [truth[0]] + [turn_about(tilt / np.linalg.norm(tilt), np.array([0.8, 0.0, 0.0]),
                                   np.radians(a + d)) @ truth[0]
                        for a, d in ((90, 0.1), (180, -0.2), (270, 0.15))]
    icp = FuseOptions(icp_voxel_mm=2.0, icp_max_distance_mm=4.0, icp_rounds=20,
                      icp_tolerance_mm=0.001, icp_motion="turntable")
    refined, res = refine_poses(clouds, bad, icp)
    for k in (1, 2, 3):
        assert _at_objects(clouds, bad, truth, k) > 1.0, k
        assert _at_objects(clouds, refined, truth, k) < 0.3, k
        assert res[k].accepted
    np.testing.assert_array_equal(refined[0], truth[0])     # the reference stays put
    # the result is a turntable: every refined pose on one model (to the 1e-6 mm rounding)
    model = fit_turntable(refined)
    assert max(mm for _, mm in off_model(refined, model, refined[0], np.zeros(3))) < 1e-4
    np.testing.assert_allclose(model.axis, AXIS, atol=1e-4)  # 0.2 deg tilt -> < 0.006 deg
    free, _ = refine_poses(clouds, bad, replace(icp, icp_motion="free", icp_rounds=3))
    assert (max(_at_objects(clouds, refined, truth, k) for k in (1, 2, 3))
            < max(_at_objects(clouds, free, truth, k) for k in (1, 2, 3)))


def _rig_scene(noise_px, seed=0):
    """Six captures of a fixed stereo rig (100 mm baseline, f 500 px) on a turntable about the
    world's z axis, 400 points in a 200 mm cube at the axis; pinhole observations with
    Gaussian noise. Returns the true left poses (sfm_from_rect), the rig, the points and the
    observation rows of :func:`workflow.core.turntable.turntable_bundle`."""
    rng = np.random.default_rng(seed)
    first = world_from_cam(0.0, distance_mm=500.0, elevation_deg=30.0)
    poses = [turn_about(AXIS, np.zeros(3), np.radians(a)) @ first for a in range(0, 360, 60)]
    right_from_left = np.eye(4)
    right_from_left[0, 3] = -100.0
    X = rng.uniform(-100, 100, (400, 3)) + [0.0, 0.0, 20.0]
    f, cx, cy = 500.0, 320.0, 240.0
    rows = []
    for k, T in enumerate(poses):
        for side, C in ((0, np.linalg.inv(T)), (1, right_from_left @ np.linalg.inv(T))):
            pc = X @ C[:3, :3].T + C[:3, 3]
            uv = f * pc[:, :2] / pc[:, 2:] + [cx, cy] + rng.normal(0, noise_px, (len(X), 2))
            seen = (uv[:, 0] > 0) & (uv[:, 0] < 640) & (uv[:, 1] > 0) & (uv[:, 1] < 480)
            for i in np.flatnonzero(seen):
                rows.append((k, side, i, uv[i, 0], uv[i, 1], f, f, cx, cy))
    return poses, right_from_left, X, np.array(rows)


def test_bundle_held_to_the_turntable_recovers_the_rig_poses():
    # 0.3 px of noise; the start is off the model (each capture 0.3 deg and 2 mm off its true
    # pose) and the points 1 mm off. The adjustment ends at the noise (RMS per image coordinate
    # 1.15 -> 0.281 px measured; 0.25-0.35 allows for the noise's own spread over 4 800
    # observations and the free points), the poses on one turntable, its angles within 0.05 deg
    # of the 60 deg steps (measured 0.03) and within 0.2 mm of the truth at the points
    # (measured 0.03-0.06 mm; the start is 0.8-3.8 mm off there)
    from workflow.core.turntable import turntable_bundle

    poses, rig, X, obs = _rig_scene(0.3)
    rng = np.random.default_rng(1)
    start = [poses[0]]
    for T in poses[1:]:
        D = turn_about(rng.normal(size=3) / np.sqrt(3), rng.normal(size=3), np.radians(0.3))
        D[:3, 3] += rng.normal(0, 2.0 / np.sqrt(3), 3)
        start.append(D @ T)
    model, out, points, rms0, rms = turntable_bundle(start, rig, X + rng.normal(0, 1.0, X.shape),
                                                     obs)
    assert rms0 > 1.0 and 0.25 < rms < 0.35, (rms0, rms)
    np.testing.assert_allclose(np.abs(model.axis), AXIS, atol=1e-3)   # 0.06 deg
    steps = (np.diff(np.degrees(model.angles)) + 180.0) % 360.0 - 180.0
    np.testing.assert_allclose(steps, 60.0, atol=0.05)
    for k in range(1, 6):
        moved = transform(X, out[k] @ np.linalg.inv(poses[k])) - X
        assert np.sqrt((moved ** 2).sum(axis=1).mean()) < 0.2, k
    np.testing.assert_array_equal(out[0], start[0])                   # the reference stays
