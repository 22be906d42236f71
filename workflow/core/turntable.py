"""The turntable motion model: every capture's pose is the reference's turned about one line.

A rig that stays put while the object turns on a turntable (or a rig carried on an orbit around
a fixed object) sees the object from poses ``common_from_rect_k = M(theta_k) common_from_rect_0``,
where ``M(theta)`` turns by ``theta`` about one fixed line (direction ``axis``, through ``point``)
of the common frame. Instead of six free parameters per capture, the poses then have four for the
line and one angle per capture. :func:`fit_turntable` finds that model nearest to a set of poses;
:func:`turntable_bundle` refines it on the registration's image features (the register stage's
``motion: turntable``), :func:`workflow.core.fuse_icp.turntable_joint` on the captures' points
(the fuse stage's ``icp_motion: turntable``).

Why it matters (docs/multiview.md, "The turntable model"): with free poses, ICP on a box and a
sphere on a floor is almost blind to one half of the ring turning and moving outwards against the
other (a ratio of about a million between its weakest and stiffest directions); the model has no
such direction, since a capture cannot move off its circle. One ring only: captures from a
second height or tilt of the rig are no turntable's (:func:`turntable_misfit`).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


#: the registration's poses count as a turntable when every capture lies within this of the
#: nearest model (degrees, and mm at the objects' centre): ten times the scatter the turntable
#: project's SfM poses show about their model (0.05-0.16 deg, 0.13-0.49 mm), far under what a
#: hand-held walk-around deviates from any one circle (centimetres, degrees)
MAX_OFF_DEG = 1.0
MAX_OFF_MM = 5.0
#: and when some capture is turned this far from the reference (degrees): the axis of a
#: smaller turn is too poorly defined to hold the others to
MIN_TURN_DEG = 10.0


@dataclass(frozen=True)
class Turntable:
    """A turntable model in the common frame (mm, radians).

    Attributes
    ----------
    axis : (3,) unit direction of the turning axis (sign: its largest component positive).
    point : (3,) the axis' point nearest to the common frame's origin.
    angles : per capture, the turn from the reference's pose (the reference's is 0).
    """

    axis: np.ndarray
    point: np.ndarray
    angles: np.ndarray

    def turn(self, k: int) -> np.ndarray:
        """The (4, 4) motion ``M(angles[k])`` of the common frame."""
        return turn_about(self.axis, self.point, float(self.angles[k]))

    def poses(self, reference: np.ndarray) -> list[np.ndarray]:
        """Every capture's ``common_from_rect``: the reference's pose turned by its angle."""
        return [self.turn(k) @ reference for k in range(len(self.angles))]

    def moved(self, d: np.ndarray, free: list[int]) -> "Turntable":
        """The model moved by the small parameters ``d``: the axis tilted by ``d[0], d[1]``
        (rad) and shifted by ``d[2], d[3]`` (mm) along :func:`across_axis`, then the angle of
        each capture in ``free`` changed by ``d[4:]`` (rad)."""
        e1, e2 = across_axis(self.axis)
        axis = self.axis + d[0] * e1 + d[1] * e2
        axis = axis / np.linalg.norm(axis)
        point = self.point + d[2] * e1 + d[3] * e2
        angles = np.array(self.angles, dtype=np.float64)
        angles[free] += d[4:]
        return Turntable(axis, point - axis * (axis @ point), angles)

    def as_dict(self) -> dict:
        return {"axis": [round(float(v), 9) for v in self.axis],
                "point_mm": [round(float(v), 6) for v in self.point],
                "angles_deg": [round(float(np.degrees(a)), 6) for a in self.angles]}


def turn_about(axis: np.ndarray, point: np.ndarray, angle: float) -> np.ndarray:
    """The (4, 4) rigid motion turning by ``angle`` (radians) about the line through ``point``
    along the unit vector ``axis``."""
    import cv2

    R = cv2.Rodrigues((np.asarray(axis, np.float64) * angle).reshape(3, 1))[0]
    M = np.eye(4)
    M[:3, :3] = R
    M[:3, 3] = point - R @ point
    return M


def fit_turntable(poses: list[np.ndarray], fixed: int = 0) -> Turntable:
    """The turntable model nearest to ``poses`` (``common_from_rect``, capture ``fixed`` the
    reference): the axis is the direction every relative rotation ``R_k`` leaves in place (the
    least-squares null vector of the stacked ``R_k - I``), the point the least-squares solution
    of ``(I - R_k) p = t_k`` across the ``t_k`` of the relative motions, and each angle the
    turn about that axis that is nearest to ``R_k``. Needs at least one capture turned by more
    than a few degrees from the reference (the axis is undefined otherwise)."""
    ref_inv = np.linalg.inv(poses[fixed])
    rel = [T @ ref_inv for k, T in enumerate(poses) if k != fixed]
    A = sum((D[:3, :3] - np.eye(3)).T @ (D[:3, :3] - np.eye(3)) for D in rel)
    _, vec = np.linalg.eigh(A)
    axis = vec[:, 0] * np.sign(vec[np.argmax(np.abs(vec[:, 0])), 0])
    M = np.concatenate([np.eye(3) - D[:3, :3] for D in rel])
    t = np.concatenate([D[:3, 3] for D in rel])
    point = np.linalg.lstsq(M, t, rcond=None)[0]
    point = point - axis * (axis @ point)          # the foot nearest the origin
    angles, it = [], iter(rel)
    for k in range(len(poses)):
        if k == fixed:
            angles.append(0.0)
            continue
        R = next(it)[:3, :3]
        s = axis @ rotation_sine_vector(R)
        c = (np.trace(R) - axis @ R @ axis) / 2
        angles.append(float(np.arctan2(s, c)))
    return Turntable(axis, point, np.array(angles))


def off_model(poses: list[np.ndarray], model: Turntable, reference: np.ndarray,
              at: np.ndarray) -> list[tuple[float, float]]:
    """Per capture, how far its pose lies from the model's: the rotation (degrees) and the move
    of the point ``at`` (mm) of the motion from one to the other."""
    out = []
    for T, S in zip(poses, model.poses(reference)):
        D = T @ np.linalg.inv(S)
        angle = np.degrees(np.arccos(np.clip((np.trace(D[:3, :3]) - 1) / 2, -1, 1)))
        out.append((float(angle), float(np.linalg.norm(D[:3, :3] @ at + D[:3, 3] - at))))
    return out


def rotation_sine_vector(R: np.ndarray) -> np.ndarray:
    """``sin(angle) * axis`` of the rotation matrix ``R`` (half the vector of ``R - R^T``):
    the rotation vector itself to third order for small rotations."""
    return np.array([R[2, 1] - R[1, 2], R[0, 2] - R[2, 0], R[1, 0] - R[0, 1]]) / 2


def turntable_misfit(poses: list[np.ndarray], at: np.ndarray, names: list[str] | None = None,
                     fixed: int = 0) -> str | None:
    """Why ``poses`` are not a turntable's (one line, naming the capture by ``names``, default
    its index), or None when they are: within :data:`MAX_OFF_DEG` and :data:`MAX_OFF_MM` of
    their nearest model at the point ``at``, with some capture turned by at least
    :data:`MIN_TURN_DEG`."""
    if len(poses) < 2:
        return "a turntable needs at least two captures"
    model = fit_turntable(poses, fixed)
    turn = float(np.degrees(np.max(np.abs(model.angles))))
    if turn < MIN_TURN_DEG:
        return f"the captures are turned by at most {turn:.1f} deg (at least {MIN_TURN_DEG:g})"
    off = off_model(poses, model, poses[fixed], at)
    k = int(np.argmax([max(deg / MAX_OFF_DEG, mm / MAX_OFF_MM) for deg, mm in off]))
    deg, mm = off[k]
    if deg <= MAX_OFF_DEG and mm <= MAX_OFF_MM:
        return None
    name = names[k] if names is not None else f"capture {k}"     # the worst one
    return (f"{name} lies {deg:.2f} deg and {mm:.1f} mm off the nearest turntable "
            f"(limits {MAX_OFF_DEG:g} deg, {MAX_OFF_MM:g} mm)")


def turntable_bundle(sfm_from_rect: list[np.ndarray], right_from_left: np.ndarray,
                     points: np.ndarray, observations: np.ndarray, fixed: int = 0,
                     max_steps: int = 200):
    """Bundle adjustment of a fixed stereo rig's captures held to one turntable.

    Parameters
    ----------
    sfm_from_rect : per capture, the (4, 4) pose of its left camera in the model's frame.
    right_from_left : (4, 4) the rig: right camera from left camera (the same for every capture).
    points : (M, 3) the model's 3-D points.
    observations : (N, 8) rows ``capture, side (0 left, 1 right), point, x, y, fx, fy, cx, cy``:
        each observation's pixel and its pinhole camera (px; COLMAP's convention, as the
        model's cameras).
    fixed : the reference capture, whose pose stays put (it and the rig fix the frame and the
        scale).

    The unknowns are the model's 4 + (n - 1) parameters (:func:`fit_turntable` of the poses,
    the start) and every point; the reprojection errors are minimised in squared pixels (the
    loss COLMAP's own bundle adjustment uses by default) by scipy's trust-region least squares
    with the problem's sparsity (each residual depends on the model and on one point).

    Returns ``(model, poses, points, rms_start_px, rms_px)``: the adjusted model, every
    capture's ``sfm_from_rect`` on it, the adjusted points and the RMS reprojection error (px,
    per image coordinate) at the model's start and at its end.
    """
    from scipy.optimize import least_squares
    from scipy.sparse import lil_matrix

    start = fit_turntable(sfm_from_rect, fixed)
    reference = np.asarray(sfm_from_rect[fixed], np.float64)
    free = [k for k in range(len(sfm_from_rect)) if k != fixed]
    n_model = 4 + len(free)
    obs = np.asarray(observations, np.float64)
    cap, side, pt = obs[:, 0].astype(int), obs[:, 1].astype(int), obs[:, 2].astype(int)
    def residuals(x):
        poses = start.moved(x[:n_model], free).poses(reference)
        cam = np.stack([np.linalg.inv(T) for T in poses])          # left cam_from_sfm
        cams = np.stack([cam, np.einsum("ij,njk->nik", right_from_left, cam)])
        R = cams[side, cap]
        X = x[n_model:].reshape(-1, 3)[pt]
        pc = np.einsum("nij,nj->ni", R[:, :3, :3], X) + R[:, :3, 3]
        u = obs[:, 5] * pc[:, 0] / pc[:, 2] + obs[:, 7] - obs[:, 3]
        v = obs[:, 6] * pc[:, 1] / pc[:, 2] + obs[:, 8] - obs[:, 4]
        return np.concatenate([u, v])

    sparsity = lil_matrix((2 * len(obs), n_model + 3 * len(points)), dtype=np.int8)
    rows = np.arange(len(obs))
    for r in (rows, rows + len(obs)):
        sparsity[np.repeat(r, n_model), np.tile(np.arange(n_model), len(r))] = 1
        for c in range(3):
            sparsity[r, n_model + 3 * pt + c] = 1
    x0 = np.concatenate([np.zeros(n_model), np.asarray(points, np.float64).ravel()])
    rms_start = float(np.sqrt(np.mean(residuals(x0) ** 2)))
    sol = least_squares(residuals, x0, jac_sparsity=sparsity.tocsr(), x_scale="jac",
                        method="trf", xtol=1e-10, ftol=1e-10, max_nfev=max_steps)
    model = start.moved(sol.x[:n_model], free)
    return (model, model.poses(reference), sol.x[n_model:].reshape(-1, 3), rms_start,
            float(np.sqrt(np.mean(sol.fun ** 2))))


def across_axis(axis: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Two unit vectors perpendicular to ``axis`` and to each other (deterministic)."""
    helper = np.eye(3)[int(np.argmin(np.abs(axis)))]
    e1 = np.cross(axis, helper)
    e1 /= np.linalg.norm(e1)
    return e1, np.cross(axis, e1)
