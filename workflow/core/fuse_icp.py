"""Helpers of :func:`workflow.core.fuse.refine_poses`: normal-balanced thinning of the ICP
points and simultaneous (pose graph) alignment of all captures.

Clouds here are open3d point clouds with normals, in each capture's own frame; poses are 4x4
``common_from_rect`` (mm).
"""

from __future__ import annotations

import numpy as np


def balanced(pcd, pose: np.ndarray, up: np.ndarray, cos_floor: float = 0.9):
    """The cloud with its floor-like points (normal within ~25 deg of ``up``, in the common
    frame) thinned, every k-th kept in point order, to at most as many as all the others
    together: the few object points then weigh as much as the floor in a point-to-plane fit.
    Floor pairs fix only height and tilt; the object's walls fix the other three degrees."""
    n = np.asarray(pcd.normals) @ pose[:3, :3].T
    floor = np.abs(n @ up) > cos_floor
    nf, no = int(floor.sum()), int((~floor).sum())
    if nf <= no or no == 0:
        return pcd
    step = int(np.ceil(nf / no))
    keep = ~floor
    idx = np.flatnonzero(floor)[::step]
    keep[idx] = True
    return pcd.select_by_index(np.flatnonzero(keep).tolist())


def up_axis(local: list, poses: list[np.ndarray]) -> np.ndarray:
    """The dominant normal direction over all captures in the common frame (the floor's):
    the principal axis of the normals' scatter matrix, sign made positive on its largest
    component (deterministic)."""
    n = np.concatenate([np.asarray(p.normals) @ T[:3, :3].T for p, T in zip(local, poses)])
    _, v = np.linalg.eigh(n.T @ n)
    a = v[:, -1]
    return a * np.sign(a[np.argmax(np.abs(a))])


def multiway(local: list, poses: list[np.ndarray], max_distance_mm: float, fixed: int,
             min_fitness: float, est, crit) -> list[np.ndarray]:
    """All poses at once: pairwise point-to-plane ICP between every two captures that overlap
    (fitness >= ``min_fitness`` at the current poses), then one pose graph over those edges
    optimised by Levenberg-Marquardt (open3d ``global_optimization``), capture ``fixed`` the
    reference node. Returns the new ``common_from_rect`` (the fixed capture's unchanged)."""
    import open3d as o3d

    reg = o3d.pipelines.registration
    graph = reg.PoseGraph()
    for T in poses:
        graph.nodes.append(reg.PoseGraphNode(np.array(T)))
    for i in range(len(local)):
        for j in range(i + 1, len(local)):
            init = np.linalg.inv(poses[j]) @ poses[i]          # i's frame -> j's frame
            r = reg.registration_icp(local[i], local[j], max_distance_mm, init, est, crit)
            if r.fitness < min_fitness:
                continue
            info = reg.get_information_matrix_from_point_clouds(
                local[i], local[j], max_distance_mm, r.transformation)
            graph.edges.append(reg.PoseGraphEdge(i, j, r.transformation, info, uncertain=False))
    option = reg.GlobalOptimizationOption(max_correspondence_distance=max_distance_mm,
                                          edge_prune_threshold=0.25,
                                          preference_loop_closure=1.0, reference_node=fixed)
    with o3d.utility.VerbosityContextManager(o3d.utility.VerbosityLevel.Error):
        reg.global_optimization(graph, reg.GlobalOptimizationLevenbergMarquardt(),
                                reg.GlobalOptimizationConvergenceCriteria(), option)
    out = [np.asarray(nd.pose) for nd in graph.nodes]
    G = poses[fixed] @ np.linalg.inv(out[fixed])                # keep the fixed capture put
    return [G @ T for T in out]


def residual_spread(local: list, poses: list[np.ndarray], max_distance_mm: float) -> float:
    """The robust standard deviation (1.4826 x the median absolute value) of the point-to-plane
    residuals of every capture's points against their nearest partner among all the other
    captures (common frame, within ``max_distance_mm``): the depth noise plus the registration's
    error, the scale of :func:`~workflow.core.fuse.refine_poses`' robust loss."""
    from scipy.spatial import cKDTree

    world = [np.asarray(p.points) @ T[:3, :3].T + T[:3, 3] for p, T in zip(local, poses)]
    normal = [np.asarray(p.normals) @ T[:3, :3].T for p, T in zip(local, poses)]
    res = []
    for k in range(len(local)):
        others = [j for j in range(len(local)) if j != k]
        pool = np.concatenate([world[j] for j in others])
        d, idx = cKDTree(pool).query(world[k], distance_upper_bound=max_distance_mm, workers=1)
        ok = np.isfinite(d)
        m = np.concatenate([normal[j] for j in others])[idx[ok]]
        res.append(np.abs(np.sum(m * (world[k][ok] - pool[idx[ok]]), axis=1)))
    res = np.concatenate(res)
    return 1.4826 * float(np.median(res)) if len(res) else 0.0


def joint(local: list, poses: list[np.ndarray], max_distance_mm: float, fixed: int, *,
          weights: list[np.ndarray] | None = None, iterations: int = 30,
          tolerance_mm: float = 0.001, robust: float = 0.0) -> tuple[list[np.ndarray],
                                                                      list[float]]:
    """All poses at once by one point-to-plane least-squares problem: each point of every
    capture pairs with its nearest point among all the other captures (common frame, within
    ``max_distance_mm``), residual the distance along that partner's normal; every
    Gauss-Newton step solves for the six small-motion parameters of all captures but
    ``fixed`` together (rotation about the points' centre), both captures of a pair moving.
    Unlike one capture after another against the others' current poses, no capture waits for
    the others to come to it: a sideways error that the floor does not see is shared out over
    all the captures whose object surfaces constrain it. Unlike :func:`multiway`, no pair is
    aligned on its own. ``robust`` > 0: Tukey's biweight at ``robust`` times the residuals'
    spread (1.4826 x their median absolute value at each step's poses). Pair weight: the
    product of the two points' ``weights`` over their sum, 1 each by default.

    Returns the new ``common_from_rect`` and, per capture, the share of its points paired in
    the last step (its fitness). Deterministic: scipy's k-d tree with one worker, numpy sums
    in a fixed order.
    """
    n = len(local)
    pts, nrm, wts = _prepared(local, weights)
    poses = [np.array(T, dtype=np.float64) for T in poses]
    free = [k for k in range(n) if k != fixed]
    col = {k: 6 * i for i, k in enumerate(free)}
    fitness = [1.0] * n
    for _ in range(iterations):
        H, g, centre, fitness, world = _normal_equations(pts, nrm, wts, poses, max_distance_mm,
                                                         free, robust)
        delta = np.linalg.solve(H + 1e-9 * np.trace(H) / len(H) * np.eye(len(H)), -g)
        largest = 0.0
        for k in free:
            D = np.eye(4)
            D[:3, :3] = _rotation(delta[col[k]:col[k] + 3])
            D[:3, 3] = centre + delta[col[k] + 3:col[k] + 6] - D[:3, :3] @ centre
            poses[k] = D @ poses[k]
            c = world[k].mean(axis=0)
            largest = max(largest, float(np.linalg.norm(D[:3, :3] @ c + D[:3, 3] - c)))
        if largest < tolerance_mm:
            break
    return poses, fitness


def turntable_joint(local: list, poses: list[np.ndarray], max_distance_mm: float, fixed: int,
                    *, iterations: int = 30, tolerance_mm: float = 0.001, robust: float = 0.0):
    """:func:`joint`'s least-squares problem with every pose held to a turntable model
    (:mod:`workflow.core.turntable`): the unknowns are the axis' direction (2) and place (2)
    and the angle of each capture but ``fixed``, started from the model nearest to ``poses``.
    Each Gauss-Newton step maps those unknowns onto the six small-motion parameters of every
    capture (a numerical Jacobian, steps of 1e-6 rad and mm, exact to that order since the
    motion is smooth) and solves the reduced normal equations ``B^T H B``.

    Returns the model's poses and the per-capture fitness of the last step (as :func:`joint`)."""
    from .turntable import fit_turntable

    n = len(local)
    pts, nrm, wts = _prepared(local, None)
    reference = np.array(poses[fixed], dtype=np.float64)
    model = fit_turntable(poses, fixed)
    free = [k for k in range(n) if k != fixed]
    fitness = [1.0] * n
    cur = model.poses(reference)
    for _ in range(iterations):
        H, g, centre, fitness, world = _normal_equations(pts, nrm, wts, cur, max_distance_mm,
                                                         free, robust)
        B = _turntable_basis(model, reference, free, centre)
        Hr, gr = B.T @ H @ B, B.T @ g
        d = np.linalg.solve(Hr + 1e-9 * np.trace(Hr) / len(Hr) * np.eye(len(Hr)), -gr)
        model = model.moved(d, free)
        new = model.poses(reference)
        largest = 0.0
        for k in free:
            D, c = new[k] @ np.linalg.inv(cur[k]), world[k].mean(axis=0)
            largest = max(largest, float(np.linalg.norm(D[:3, :3] @ c + D[:3, 3] - c)))
        cur = new
        if largest < tolerance_mm:
            break
    return cur, fitness


def _turntable_basis(model, reference: np.ndarray, free: list[int], centre: np.ndarray):
    """(6 x len(free), 4 + len(free)) Jacobian of :func:`_normal_equations`' small-motion
    parameters (rotation vector, translation about ``centre``) of each capture in ``free`` with
    respect to :meth:`~workflow.core.turntable.Turntable.moved`'s small parameters, by forward
    differences."""
    from .turntable import rotation_sine_vector

    eps = 1e-6
    base = model.poses(reference)
    B = np.zeros((6 * len(free), 4 + len(free)))
    for i in range(4 + len(free)):
        d = np.zeros(4 + len(free))
        d[i] = eps
        moved = model.moved(d, free).poses(reference)
        for c, k in enumerate(free):
            D = moved[k] @ np.linalg.inv(base[k])
            # a rotation of ~eps: its vector to O(eps^3) (cv2.Rodrigues returns 0 under 1e-5 rad)
            w = rotation_sine_vector(D[:3, :3])
            t = D[:3, 3] + D[:3, :3] @ centre - centre
            B[6 * c:6 * c + 6, i] = np.r_[w, t] / eps
    return B


def _prepared(local: list, weights):
    """Points, normals and pair weights (mean 1) of open3d clouds, as numpy arrays."""
    pts = [np.asarray(p.points) for p in local]
    nrm = [np.asarray(p.normals) for p in local]
    wts = weights if weights is not None else [np.ones(len(p)) for p in pts]
    mean = float(np.mean(np.concatenate(wts)))
    return pts, nrm, [w / mean for w in wts]       # mean 1: the damping is relative


def _normal_equations(pts, nrm, wts, poses, max_distance_mm: float, free: list[int],
                      robust: float):
    """Gauss-Newton normal equations ``H d = -g`` of :func:`joint`'s point-to-plane problem at
    ``poses``: six small-motion parameters (rotation vector, then translation, about the
    points' centre) per capture in ``free``, in that order. Returns ``H``, ``g``, the centre,
    the per-capture fitness and the points in the common frame."""
    n = len(pts)
    col = {k: 6 * i for i, k in enumerate(free)}
    world = [p @ T[:3, :3].T + T[:3, 3] for p, T in zip(pts, poses)]
    wn = [m @ T[:3, :3].T for m, T in zip(nrm, poses)]
    centre = np.concatenate(world).mean(axis=0)
    fitness = [1.0] * n
    pairs = []                                      # (k, j, x, q, m, w, r) per capture pair
    for k in range(n):
        fitness[k], found = capture_pairs(world, k, max_distance_mm)
        for j, sel, q_idx in found:
            x, q, m = world[k][sel], world[j][q_idx], wn[j][q_idx]
            wk, wj = wts[k][sel], wts[j][q_idx]
            pairs.append((k, j, x, q, m, wk * wj / (wk + wj), np.sum(m * (x - q), axis=1)))
    scale = None
    if robust and pairs:
        scale = robust * 1.4826 * float(np.median(np.abs(np.concatenate(
            [p[6] for p in pairs]))))
    H = np.zeros((6 * len(free),) * 2)
    g = np.zeros(6 * len(free))
    for k, j, x, q, m, w, r in pairs:
        if scale is not None:
            w = w * np.clip(1 - (r / scale) ** 2, 0, None) ** 2
        Jk = np.c_[np.cross(x - centre, m), m]
        Jj = -np.c_[np.cross(q - centre, m), m]
        for a, Ja in ((k, Jk), (j, Jj)):
            if a not in col:
                continue
            ca = col[a]
            g[ca:ca + 6] += (Ja * (w * r)[:, None]).sum(axis=0)
            for b, Jb in ((k, Jk), (j, Jj)):
                if b in col:
                    H[ca:ca + 6, col[b]:col[b] + 6] += (Ja * w[:, None]).T @ Jb
    return H, g, centre, fitness, world


def capture_pairs(world: list[np.ndarray], k: int, max_distance_mm: float):
    """Each point of capture ``k`` paired with its nearest point among all the other
    captures' (``world``: (N_j, 3) arrays in one frame) within ``max_distance_mm`` (scipy's
    k-d tree, one worker: deterministic). Returns the share of ``k``'s points paired and, per
    other capture ``j`` that holds partners, ``(j, sel, q_idx)``: the mask of ``k``'s points
    paired into ``j`` and their partners' indices in ``world[j]``."""
    from scipy.spatial import cKDTree

    others = [j for j in range(len(world)) if j != k]
    label = np.concatenate([np.full(len(world[j]), j) for j in others])
    start = {j: s for j, s in zip(others, np.cumsum([0] + [len(world[j]) for j in others]))}
    d, idx = cKDTree(np.concatenate([world[j] for j in others])).query(
        world[k], distance_upper_bound=max_distance_mm, workers=1)
    ok = np.isfinite(d)
    found = []
    for j in others:
        sel = ok.copy()
        sel[ok] = label[idx[ok]] == j
        if sel.any():
            found.append((j, sel, idx[sel] - start[j]))
    return (float(ok.mean()) if len(ok) else 0.0), found


def _rotation(w: np.ndarray) -> np.ndarray:
    """Rotation matrix of the rotation vector ``w`` (radians; OpenCV's Rodrigues)."""
    import cv2

    return cv2.Rodrigues(np.asarray(w, np.float64).reshape(3, 1))[0]
