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
