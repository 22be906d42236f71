"""Fuse registered stereo captures into one closed, coloured mesh.

Three steps, each a function over arrays:

1. :func:`refine_poses` -- ICP (open3d, point to plane) of each capture's dense points against
   the union of the others, starting from the registration; a correction larger than
   ``max_correction_mm`` or with too few overlapping points is refused (the registration pose
   stays).
2. :func:`tsdf_volume` -- a truncated signed distance grid integrates every capture's depth map
   (Z in its left rectified frame) with the refined pose; averaging all views removes much of
   the per-capture matching noise. Space that no view saw in front of a surface counts as solid,
   so the surface closes behind what was seen (and at the border of the region).
3. :func:`zero_surface` -- the zero level set (VTK flying edges) is a closed triangle mesh;
   :func:`vertex_colors` colours it from the nearest dense points.

Units are mm throughout; poses are 4x4 ``common_from_rect`` matrices (see
:mod:`workflow.core.register`).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .fuse_icp import balanced, joint, multiway, residual_spread, turntable_joint, up_axis
from .options import param


@dataclass(frozen=True)
class FuseOptions:
    """Options of the fusion (YAML ``stages.fuse``): ICP (:func:`refine_poses`), the signed
    distance volume (:func:`tsdf_volume`, :func:`clean_volume`; the per-pixel vote weights of
    :func:`workflow.core.fuse_weights.view_weights`) and the region, point sources, smoothing
    and decimation the ``fuse`` stage applies around them.

    The ICP and truncation defaults are those the fuse stage used (turntable, docs/multiview.md);
    the keyword defaults the core functions had of their own (ICP voxel 3 mm, distance 6 mm,
    2 rounds; truncation 4 mm) were never used by the pipeline and are gone.
    """

    icp_voxel_mm: float = param(2.0, "ICP thins each capture's points to one per voxel of this "
                                "side, mm", min=0.1)
    icp_max_distance_mm: float = param(4.0, "largest point-pair distance ICP uses, mm", min=0.1)
    icp_max_correction_mm: float = param(20.0, "an ICP correction moving a capture further than "
                                         "this is refused (the registration stays), mm", min=0.0)
    icp_rounds: int = param(3, "ICP passes over all captures (0 turns ICP off); with "
                            "icp_tolerance_mm the most passes", min=0, max=20)
    icp_tolerance_mm: float = param(0.0, "stop the ICP passes once no capture moved more than "
                                    "this in a pass, mm (0: always icp_rounds passes)", min=0.0)
    icp_method: str = param("sequential", "sequential: each capture against all others, one "
                            "after another; multiway: pairwise ICP of overlapping captures, "
                            "all poses at once by a pose graph; joint: all poses in one "
                            "least-squares problem over every capture's nearest partners",
                            choices=("sequential", "multiway", "joint"))
    icp_robust: float = param(0.0, "ICP weighs each point pair by Tukey's biweight at this "
                              "many robust standard deviations of the pairs' residuals (at "
                              "the registration's poses; joint: at each step's), e.g. 4.685 "
                              "(95 % efficiency for Gaussian noise): pairs beyond it (an "
                              "outline's stray depth, a wrong partner) do not pull; 0: plain "
                              "least squares", min=0.0)
    icp_motion: str = param("free", "free: six pose parameters per capture; turntable: "
                            "every pose is the reference's turned about one common axis (an "
                            "object on a turntable before a fixed rig, or a rig on an orbit "
                            "around it): the ICP solves for the axis and one angle per "
                            "capture, all captures at once (icp_rounds Gauss-Newton steps)",
                            choices=("free", "turntable"))
    icp_balance: bool = param(False, "thin the floor-like ICP points (normal along the "
                              "dominant normal) to as many as all others together")
    voxel_mm: float = param(1.0, "voxel side of the signed distance volume, mm", min=0.1)
    trunc_mm: float = param(3.0, "truncation distance of the signed distance, mm (>= 2 voxels, "
                            "above the depth noise)", min=0.2)
    roi_radius_mm: float | None = param(250.0, "fuse only points within this distance of the "
                                        "point nearest to all optical axes (the turntable "
                                        "centre), mm; null: all points", min=1.0, nullable=True)
    min_carving_views: int = param(2, "a voxel that fewer than this many views see (in front of "
                                   "or near their surface), while at least as many see it "
                                   "1 to 3 trunc_mm behind theirs, is solid: one view's stray "
                                   "depth cannot carve a tunnel; and fewer views than this "
                                   "that see a voxel far in front of their surface do not vote "
                                   "where others see it near theirs; 1: any view carves", min=1,
                                   max=8)
    support_share: float = param(0.005, "the region's extent along its up axis (from the "
                                 "points towards the cameras): from the lowest to the highest "
                                 "slab, one voxel thick, whose voxels holding points of at "
                                 "least two captures number at least this share of the "
                                 "fullest slab's (one capture's stray depth under a floor or "
                                 "above the objects is left out); 0: all points", min=0.0,
                                 max=1.0)
    close_voxels: int = param(1, "free channels inside the solid thinner than about 2 x this "
                              "+ 1 voxels are filled (stray depth; a morphological opening of "
                              "the free space); 0: none", min=0, max=10)
    max_voxels: int = param(80_000_000, "refuse volumes with more voxels than this (memory)",
                            min=1000)
    sources: tuple[int, ...] = param((1,), "point sources fused: 1 matched, 2 plane-filled, "
                                     "3 interpolated (filled depth at object outlines carves "
                                     "into the objects)", min=1, max=3)
    band_sources: tuple[int, ...] = param((2,), "point sources whose depth fills the holes of "
                                          "the others but votes only within trunc_mm of its "
                                          "surface: it never carves the space in front (so "
                                          "background depth spread over an object's outline "
                                          "cannot carve the object); [] : none", min=1, max=3)
    min_component_share: float = param(0.01, "solid pieces of the volume smaller than this share "
                                       "of the largest are removed and enclosed voids filled "
                                       "(matching outliers); 0: keep everything", min=0.0,
                                       max=1.0)
    max_faces: int | None = param(None, "decimate meshes with more triangles than this "
                                  "towards this many (quadric error metric); null: keep them "
                                  "all", min=1000, nullable=True)
    max_quadric_error_mm2: float = param(50.0, "no decimation step may exceed this quadric "
                                         "error (sum of squared distances to the merged "
                                         "triangles' planes, mm^2): rough surfaces keep their "
                                         "triangles rather than flat ones losing their shape",
                                         min=0.0)
    weight_depth_error: bool = param(True, "weigh each pixel's vote by its inverse squared "
                                     "depth error per pixel of disparity error, (f B / Z^2)^2: "
                                     "a nearer or wider-baseline view counts more")
    incidence_power: float = param(1.0, "weigh each pixel's vote by cos(theta) to this power, "
                                   "theta the angle between its viewing ray and the surface "
                                   "normal of its depth map (grazing views are the noisiest); "
                                   "0: off", min=0.0, max=8.0)
    hole_vote_px: float = param(4.0, "a view whose pixel is a hole of its depth map votes, "
                                "for a voxel that no view's measured depth reaches, with the "
                                "nearest known depth within this many pixels (0: such voxels "
                                "are solid when a view sees them hidden, which grows the "
                                "surface outwards at scattered holes)", min=0.0, max=50.0)
    band_carving: bool = param(False, "band depth, and the measured depth nearest to it, "
                               "both more than trunc_mm behind a voxel count as that view "
                               "seeing it free (with the small holes' such votes) where no "
                               "measured depth votes: min_carving_views of them carve it")
    free_space_test: bool = param(True, "leave out of the volume the depth pixels that another "
                                  "capture sees through (its depth more than trunc_mm behind "
                                  "them) and none confirms within trunc_mm "
                                  "(core/fuse_consistency.py); false: every pixel votes")
    smooth_iterations: int = param(10, "Taubin smoothing passes over the mesh before "
                                   "decimation (shape-preserving: no shrinkage); 0: none",
                                   min=0, max=200)
    denoise_iterations: int = param(0, "bilateral normal filtering passes over the mesh after "
                                    "smoothing (feature preserving, core/normal_filter.py); "
                                    "0: none", min=0, max=50)
    denoise_sigma_mm: float = param(2.0, "spatial sigma of the normal filter, mm (faces within "
                                    "2 sigma count)", min=0.1, max=50.0)
    denoise_angle_deg: float = param(20.0, "normal sigma of the normal filter, degrees: faces "
                                     "whose normals differ by much more (an edge) barely count",
                                     min=1.0, max=90.0)
    denoise_patch_mm: float = param(0.0, "before filtering, each face normal becomes the area "
                                    "vector of the faces within this radius, mm (robust to "
                                    "steep bumps; rounds edges over about this much); 0: off",
                                    min=0.0, max=50.0)
    denoise_vertex_iterations: int = param(100, "vertex updates fitting the mesh to the "
                                           "filtered normals", min=1, max=2000)

    def check(self):
        if self.trunc_mm < 2 * self.voxel_mm:
            return ("trunc_mm", f"must be at least 2 voxels ({2 * self.voxel_mm} mm)",
                    "raise trunc_mm or lower voxel_mm")
        return None


@dataclass(frozen=True)
class DepthView:
    """One capture's depth map in its left rectified camera.

    Attributes
    ----------
    depth_mm : (H, W) float32, Z in mm, non-finite or 0 where unknown.
    f_px, cx_px, cy_px : pinhole intrinsics (OpenCV pixel centres).
    common_from_rect : (4, 4) float64 pose of the camera in the common frame.
    weight : (H, W) float32 weight of each pixel's vote (:func:`~workflow.core.fuse_weights.
        view_weights`); ``None``: 1 everywhere.
    band : (H, W) bool, pixels whose depth votes only within ``trunc_mm`` of it and never
        carves the space further in front (filled depth); ``None``: none.
    """

    depth_mm: np.ndarray
    f_px: float
    cx_px: float
    cy_px: float
    common_from_rect: np.ndarray
    weight: np.ndarray | None = None
    band: np.ndarray | None = None


@dataclass(frozen=True)
class IcpResult:
    """Outcome of the pose refinement of one capture."""

    accepted: bool
    correction_mm: float       # translation of the correction at the capture's points' centroid
    correction_deg: float      # rotation angle of the correction
    fitness: float             # share of the capture's points with a partner within max_distance
    rmse_mm: float             # RMS point-to-plane residual of those pairs


def transform(points: np.ndarray, T: np.ndarray) -> np.ndarray:
    """Apply a 4x4 rigid transform to (N, 3) points."""
    return points @ T[:3, :3].T + T[:3, 3]


def _pcd(points: np.ndarray, voxel_mm: float):
    import open3d as o3d

    pcd = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(np.asarray(points, np.float64)))
    pcd = pcd.voxel_down_sample(voxel_mm)
    pcd.estimate_normals(o3d.geometry.KDTreeSearchParamHybrid(radius=4 * voxel_mm, max_nn=30))
    return pcd


def refine_poses(clouds: list[np.ndarray], poses: list[np.ndarray],
                 options: FuseOptions = FuseOptions(), *, min_fitness: float = 0.2,
                 fixed: int = 0) -> tuple[list[np.ndarray], list[IcpResult]]:
    """Refine capture poses by point-to-plane ICP of each cloud against all the others.

    Parameters
    ----------
    clouds : per capture, (N_k, 3) float64 points in its own (left rectified) frame, mm.
    poses : per capture, (4, 4) ``common_from_rect`` from the registration.
    options : its ``icp_*`` fields: the clouds are thinned to one point per ``icp_voxel_mm``
        voxel; point pairs up to ``icp_max_distance_mm`` apart are used; a correction that
        moves the capture's points (at their centroid) further than ``icp_max_correction_mm``
        is refused (the registration is then kept); ``icp_rounds`` passes over all captures
        (each pass aligns to the latest poses of the others), fewer once a pass moved no
        capture more than ``icp_tolerance_mm``; ``icp_method`` multiway: each pass is one
        pose graph (:func:`~workflow.core.fuse_icp.multiway`), joint: all poses in one
        least-squares problem (:func:`~workflow.core.fuse_icp.joint`, ``icp_rounds`` its
        Gauss-Newton steps); ``icp_robust``: Tukey's biweight at that many times
        :func:`~workflow.core.fuse_icp.residual_spread`; ``icp_balance``: floor-like
        points thinned (:func:`~workflow.core.fuse_icp.balanced`).
    min_fitness : a result where fewer than this share of the points have a partner is refused.
    fixed : index of the capture that stays put (it anchors the common frame).

    Returns
    -------
    poses : refined (4, 4) poses.
    results : per capture, an :class:`IcpResult` of the last pass (the fixed one: identity).
    """
    import open3d as o3d

    est = o3d.pipelines.registration.TransformationEstimationPointToPlane()
    crit = o3d.pipelines.registration.ICPConvergenceCriteria(relative_fitness=1e-5,
                                                             relative_rmse=1e-5, max_iteration=30)
    max_distance_mm, max_correction_mm = options.icp_max_distance_mm, options.icp_max_correction_mm
    local = [_pcd(c, options.icp_voxel_mm) for c in clouds]  # thinned, normals in capture frame
    poses = [np.array(p, dtype=np.float64) for p in poses]
    if options.icp_balance and len(clouds) > 1:
        up = up_axis(local, poses)
        local = [balanced(pc, T, up) for pc, T in zip(local, poses)]
    results = [IcpResult(True, 0.0, 0.0, 1.0, 0.0) for _ in clouds]
    turntable = options.icp_motion == "turntable" and len(clouds) > 1
    if (options.icp_robust and options.icp_method != "joint" and not turntable
            and len(clouds) > 1 and options.icp_rounds):
        scale = options.icp_robust * residual_spread(local, poses, max_distance_mm)
        if scale > 0:                               # joint re-estimates it at every step
            est = o3d.pipelines.registration.TransformationEstimationPointToPlane(
                o3d.pipelines.registration.TukeyLoss(k=scale))
    if (options.icp_method == "joint" or turntable) and len(clouds) > 1 and options.icp_rounds:
        solve = turntable_joint if turntable else joint
        new, fitness = solve(local, poses, max_distance_mm, fixed,
                             iterations=options.icp_rounds,
                             tolerance_mm=max(options.icp_tolerance_mm, 1e-3),
                             robust=options.icp_robust)
        for k, T in enumerate(new):
            if k == fixed:
                continue
            centroid = transform(np.asarray(local[k].points), poses[k]).mean(axis=0)
            moved, angle = _motion(T @ np.linalg.inv(poses[k]), centroid)
            ok = fitness[k] >= min_fitness and moved <= max_correction_mm
            results[k] = IcpResult(bool(ok), moved, angle, fitness[k], 0.0)
            if ok:
                poses[k] = _snap(T)
        return poses, results
    for _ in range(options.icp_rounds if len(clouds) > 1 else 0):
        if options.icp_method == "multiway":
            new = multiway(local, poses, max_distance_mm, fixed, min_fitness, est, crit)
            largest = 0.0
            for k, T in enumerate(new):
                centroid = transform(np.asarray(local[k].points), poses[k]).mean(axis=0)
                moved = float(np.linalg.norm(transform(centroid[None], T @ np.linalg.inv(
                    poses[k]))[0] - centroid))
                results[k] = IcpResult(moved <= max_correction_mm, moved, 0.0, 1.0, 0.0)
                if moved <= max_correction_mm:
                    poses[k] = _snap(T) if k != fixed else poses[k]
                    largest = max(largest, moved)
            if largest < options.icp_tolerance_mm:
                break
            continue
        largest = 0.0
        for k in range(len(clouds)):
            if k == fixed:
                continue
            target = o3d.geometry.PointCloud()
            for j in range(len(clouds)):
                if j != k:
                    target += o3d.geometry.PointCloud(local[j]).transform(poses[j])
            source = o3d.geometry.PointCloud(local[k]).transform(poses[k])
            reg = o3d.pipelines.registration.registration_icp(
                source, target, max_distance_mm, np.eye(4), est, crit)
            delta = np.asarray(reg.transformation)
            moved, angle = _motion(delta, np.asarray(source.points).mean(axis=0))
            ok = reg.fitness >= min_fitness and moved <= max_correction_mm
            results[k] = IcpResult(bool(ok), moved, angle, float(reg.fitness),
                                   float(reg.inlier_rmse))
            if ok:
                poses[k] = _snap(delta @ poses[k])
                largest = max(largest, moved)
        if largest < options.icp_tolerance_mm:
            break
    return poses, results


def _motion(delta: np.ndarray, centroid: np.ndarray) -> tuple[float, float]:
    """How far the correction ``delta`` (4 x 4) moves ``centroid`` (mm), and its rotation angle
    (degrees)."""
    moved = float(np.linalg.norm(transform(centroid[None], delta)[0] - centroid))
    angle = float(np.degrees(np.arccos(np.clip((np.trace(delta[:3, :3]) - 1) / 2, -1, 1))))
    return moved, angle


def _snap(T: np.ndarray) -> np.ndarray:
    """A pose rounded to 1e-9 (rotation) and 1e-6 mm (translation). open3d's ICP sums over
    threads in whatever order they finish, so two runs differ by ~1e-15 in the rotation and
    ~1e-12 mm in the translation (measured: turntable, two folders); rounding makes them
    byte-identical but for a ~1e-6 chance per entry of a difference straddling a rounding
    boundary, at no measurable cost (1 nm)."""
    out = np.array(T, dtype=np.float64)
    out[:3, :3] = np.round(out[:3, :3], 9)
    out[:3, 3] = np.round(out[:3, 3], 6)
    return out


def _vote_kernel():
    """The compiled voxel loop of :func:`tsdf_volume` (numba; compiled on first use, cached)."""
    import numba

    # OpenMP, else numba's own work queue, before TBB (an installed TBB older than numba
    # supports is refused with a warning on every run)
    numba.config.THREADING_LAYER_PRIORITY = ["omp", "workqueue", "tbb"]

    @numba.njit(parallel=True, cache=True)
    def votes(depth, wts, band, filled, near, hole_px, intr, rect_from_grid, lo, voxel, shape,
              trunc, min_carve, band_carve, mfilled, out):
        nz, ny, nx = shape[0], shape[1], shape[2]
        nv, h, w = depth.shape
        for iz in numba.prange(nz):                 # each voxel on its own: any thread order
            z0 = lo[2] + iz * voxel
            for iy in range(ny):
                y0 = lo[1] + iy * voxel
                for ix in range(nx):
                    x0 = lo[0] + ix * voxel
                    total = 0.0
                    weight = 0.0
                    plain = 0.0
                    n = 0
                    hidden = 0
                    shell = 0
                    carve = 0
                    hole_total = 0.0
                    hole_n = 0
                    hole_free = 0
                    free_weight = 0.0
                    band_free = 0
                    for k in range(nv):
                        m = rect_from_grid[k]
                        z = m[2, 0] * x0 + m[2, 1] * y0 + m[2, 2] * z0 + m[2, 3]
                        if z <= 0.0:
                            continue
                        x = m[0, 0] * x0 + m[0, 1] * y0 + m[0, 2] * z0 + m[0, 3]
                        y = m[1, 0] * x0 + m[1, 1] * y0 + m[1, 2] * z0 + m[1, 3]
                        u = np.rint(intr[k, 0] * x / z + intr[k, 1])
                        r = np.rint(intr[k, 0] * y / z + intr[k, 2])
                        if u < 0 or u >= w or r < 0 or r >= h:
                            continue
                        d = depth[k, int(r), int(u)] - z
                        if not d > -1e30:           # unknown depth: hidden behind the hole's
                            f = filled[k, int(r), int(u)] - z            # surroundings
                            if f < -trunc:
                                hidden += 1
                            elif near[k, int(r), int(u)] <= hole_px:
                                if f <= trunc:              # a small hole: near the depth
                                    hole_total += f / trunc     # around it
                                    hole_n += 1
                                else:
                                    hole_free += 1
                            continue
                        if d > trunc:
                            if band[k, int(r), int(u)]:
                                if band_carve and mfilled[k, int(r), int(u)] - z > trunc:
                                    band_free += 1  # and in front of the measured depth
                                continue            # filled depth: no free space beyond
                            carve += 1
                            wk = wts[k, int(r), int(u)]
                            free_weight += wk
                            n += 1
                        elif d >= -trunc:
                            vote = d / trunc
                            wk = wts[k, int(r), int(u)]
                            total += wk * vote
                            weight += wk
                            plain += vote
                            n += 1
                        else:
                            hidden += 1
                            if d >= -3.0 * trunc:
                                shell += 1          # just behind that view's surface
                    extra = band_free + hole_free if band_carve else 0
                    if n + extra < min_carve and shell >= min_carve:
                        out[iz, iy, ix] = -1.0      # too few views see it: stray depth
                    elif n > carve and carve < min_carve and weight > 0:
                        out[iz, iy, ix] = total / weight    # near surfaces: a lone view
                    elif n > carve and carve < min_carve:   # far behind is a stray there
                        out[iz, iy, ix] = plain / (n - carve)
                    elif n > 0 and weight + free_weight > 0:
                        out[iz, iy, ix] = (total + free_weight) / (weight + free_weight)
                    elif n > 0:                     # seen, by weight-0 pixels only
                        out[iz, iy, ix] = (plain + carve) / n
                    elif hole_n > 0:                # near the depth around small holes
                        out[iz, iy, ix] = hole_total / hole_n
                    elif hole_free + (band_free if band_carve else 0) >= min_carve:
                        out[iz, iy, ix] = 1.0
                    elif hidden > 0:
                        out[iz, iy, ix] = -1.0
                    else:
                        out[iz, iy, ix] = 1.0

    return votes


_KERNEL = []


def _fill_holes(depth: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Each depth map's holes (nan) filled with the nearest known depth (all nan: inf), and
    each pixel's distance to that known pixel (px; 0 where known). The hidden test uses the
    fill: space behind a hole's surroundings is taken as hidden, not free (the matcher leaves
    40-60 % of a textureless floor unmatched; space under such holes in every view was empty
    and filled the volume under the floor with channels); the votes at small holes
    (``hole_vote_px``) use it where the distance is small."""
    from scipy import ndimage

    out = np.empty_like(depth)
    dist = np.full(depth.shape, np.inf, np.float32)
    for k, d in enumerate(depth):
        hole = ~np.isfinite(d)
        if hole.all():
            out[k] = np.inf
            continue
        dk, idx = ndimage.distance_transform_edt(hole, return_indices=True)
        out[k] = d[tuple(idx)]
        dist[k] = dk
    return out, dist


def tsdf_volume(views: list[DepthView], lo_mm: np.ndarray, hi_mm: np.ndarray, *,
                voxel_mm: float = FuseOptions.voxel_mm, trunc_mm: float = FuseOptions.trunc_mm,
                min_carving_views: int = 1, common_from_grid: np.ndarray | None = None,
                hole_vote_px: float = 0.0, band_carving: bool = False
                ) -> tuple[np.ndarray, np.ndarray]:
    """Fuse depth maps into a truncated signed distance grid; space seen only behind surfaces
    is solid.

    Each view votes, for every voxel in front of its surface or within ``trunc_mm`` behind it,
    the signed distance along its line of sight ``clip(D(u, v) - z, -trunc, trunc) / trunc``
    (positive in front of the surface; ``D`` at the nearest pixel); the votes are averaged,
    each with its pixel's ``DepthView.weight`` (:mod:`workflow.core.fuse_weights`; views
    without weights: 1 per pixel, the plain mean). A
    voxel without votes is solid (-1) when some view sees it hidden behind a surface (or behind
    the nearest known depth around a hole of its depth map), else empty (+1): the zero level set closes behind what was seen (the underside of a floor, the
    inside of an object). With ``hole_vote_px`` > 0, a view whose pixel is a hole no more than
    that many pixels from known depth first votes for such a voxel as if that nearest known
    depth were its own (the mean of those votes is the voxel's value): in front of a face that
    its views left scattered holes in, where some view behind the object sees the voxel
    hidden, the hidden rule alone made it solid and grew the face outwards. The grid's outer layer is empty, so the surface also closes at the
    border of the region. A voxel that only clear free-space votes (more than ``trunc_mm`` in
    front of the surface) reach, from fewer than ``min_carving_views`` views, while at least
    that many views see it just behind their surface (``trunc_mm`` to ``3 trunc_mm`` behind),
    is solid: one view's stray depth (a matching outlier far behind the true surface) then
    cannot carve a tunnel through the shell below what the others see (the tunnel's rest is
    an enclosed void that :func:`clean_volume` fills). Space deep behind an object in the
    other views (beside an object's foot, seen by one camera) is still carved by one view.
    For the same reason a voxel that some views see near their surface (within ``trunc_mm``)
    averages only those votes while fewer than ``min_carving_views`` views see it far in
    front of theirs: a stray far behind the surface voted a full +1 there, while a stray in
    front casts no vote at the surface, so strays pulled every surface inwards.

    Every voxel is evaluated (a compiled loop, numba, threads over z slices; each voxel's value
    depends on nothing but the views, so the result does not depend on the thread count).

    Parameters
    ----------
    views : depth maps (Z, mm; nan, inf or 0 where unknown), intrinsics and poses.
    lo_mm, hi_mm : (3,) corners of the axis-aligned region in the common frame, mm.
    voxel_mm : voxel side, mm.
    trunc_mm : truncation distance, mm (a few voxels, more than the depth noise).
    min_carving_views : see above (1: any view carves).
    hole_vote_px : see above (0: holes never vote).
    band_carving : band depth (``DepthView.band``) more than ``trunc_mm`` behind a voxel, where
        the measured depth nearest to that pixel is too, and small holes whose surroundings
        are, count as views seeing the voxel free: where no measured depth votes, that many
        (``min_carving_views``) carve it, and they count against the stray rule above. Else
        band depth never carves (a fill that spread the floor over a blank patch of a face
        left the space in front of it solid: plateaus on the turntable's box sides).
    common_from_grid : (4, 4) rigid pose of the grid's axes in the common frame (default:
        identity); ``lo_mm``, ``hi_mm`` and the returned origin are in the grid's frame.

    Returns
    -------
    sdf : (nz, ny, nx) float32, values in [-1, 1] at voxel centres ``lo + (i, j, k) * voxel``.
    origin : (3,) float64, the centre of voxel (0, 0, 0).
    """
    lo = np.asarray(lo_mm, dtype=np.float64)
    n = np.maximum(np.ceil((np.asarray(hi_mm, np.float64) - lo) / voxel_mm), 1).astype(int) + 1
    shape = np.asarray(n[::-1], np.int64)                  # z, y, x
    if not views:
        return np.ones(tuple(shape), np.float32), lo
    size = np.array([v.depth_mm.shape for v in views])
    h, w = size.max(axis=0)
    depth = np.full((len(views), h, w), np.nan, np.float32)
    wts = np.zeros((len(views), h, w), np.float32)
    band = np.zeros((len(views), h, w), np.bool_)
    for k, v in enumerate(views):
        d = np.asarray(v.depth_mm, np.float32)
        depth[k, :d.shape[0], :d.shape[1]] = np.where(np.isfinite(d) & (d > 0), d, np.nan)
        wts[k, :d.shape[0], :d.shape[1]] = 1.0 if v.weight is None else v.weight
        if v.band is not None:
            band[k, :d.shape[0], :d.shape[1]] = v.band
    filled, near = _fill_holes(depth)
    mfilled = (_fill_holes(np.where(band, np.float32(np.nan), depth))[0]
               if band_carving and band.any() else np.zeros((1, 1, 1), np.float32))
    intr = np.array([[v.f_px, v.cx_px, v.cy_px] for v in views], np.float64)
    grid = np.eye(4) if common_from_grid is None else np.asarray(common_from_grid, np.float64)
    rect = np.stack([(np.linalg.inv(np.asarray(v.common_from_rect, np.float64)) @ grid)[:3]
                     for v in views])
    if not _KERNEL:
        _KERNEL.append(_vote_kernel())
    sdf = np.empty(tuple(shape), np.float32)
    _KERNEL[0](depth, wts, band, filled, near, float(hole_vote_px), intr, rect, lo,
               float(voxel_mm), shape, float(trunc_mm), int(min_carving_views),
               bool(band_carving), mfilled, sdf)
    sdf[[0, -1], :, :] = 1.0
    sdf[:, [0, -1], :] = 1.0
    sdf[:, :, [0, -1]] = 1.0
    return sdf, lo


def close_solid(sdf: np.ndarray, voxels: int) -> tuple[np.ndarray, int]:
    """Fill free space thinner than about ``2 * voxels + 1`` voxels inside the solid.

    Stray depth (matching outliers behind the true surface, tens of thousands per capture on a
    hard-to-match floor) leaves a sponge of thin free channels in what every other view sees as
    solid (the turntable: 7.4 M faces, four fifths of them under the floor). A morphological
    opening of the free space (``voxels`` erosions then as many dilations by a 3 x 3 x 3 cube) keeps
    every free region wider than that; of the rest, what lies more than ``voxels + 1`` voxels
    from such a region is filled (made solid: only the sign changes). So the dips of a rough
    surface and the crease where an object stands on the floor stay as they are (filling them
    raised the turntable's floor by 0.35 mm and widened the box by 0.4 mm); a channel keeps a
    mouth that deep.

    Returns
    -------
    sdf : a copy with the filled voxels solid.
    filled : how many voxels were filled.
    """
    from scipy import ndimage

    free = sdf >= 0
    cube = ndimage.generate_binary_structure(3, 3)
    kept = ndimage.binary_opening(free, cube, iterations=int(voxels), border_value=1)
    # what lies within voxels + 1 of the wide free space stays: the dips of a rough surface
    near = ndimage.binary_dilation(kept, cube, iterations=int(voxels) + 1)
    fill = free & ~near
    out = sdf.copy()
    out[fill] = -np.abs(out[fill]) - np.float32(1e-3)
    return out, int(fill.sum())


def clean_volume(sdf: np.ndarray, min_share: float = FuseOptions.min_component_share
                 ) -> tuple[np.ndarray, dict]:
    """Drop small solid islands and fill enclosed voids of a signed distance grid.

    Matching outliers leave, around the real surface, thousands of small blobs floating in free
    space and bubbles carved inside the objects (the turntable mesh: 60 006 connected
    components, 9 % of its faces outside the largest). A solid component (``sdf < 0``,
    6-connected) smaller than ``min_share`` of the largest is made empty; an empty component
    that does not reach the grid's border is enclosed, so no camera can have seen into it: it
    is made solid. Only the sign of those voxels changes (magnitude at least 1e-3), so the
    rest of the surface does not move.

    Parameters
    ----------
    sdf : (nz, ny, nx) float32 grid from :func:`tsdf_volume` (border layer empty).
    min_share : smallest solid component kept, as a share of the largest one's voxels.

    Returns
    -------
    sdf : cleaned copy.
    stats : {"solid_islands_removed", "voids_filled"} (component counts).
    """
    from scipy import ndimage

    out = sdf.copy()
    solid = sdf < 0
    lab, n = ndimage.label(solid)
    removed = 0
    if n > 1:
        size = np.bincount(lab.ravel())[1:]
        small = np.concatenate([[False], size < min_share * size.max()])
        removed = int(small.sum())
        drop = small[lab]
        out[drop] = np.abs(out[drop]) + np.float32(1e-3)
    empty = out >= 0
    lab, n = ndimage.label(empty)
    border = np.unique(np.concatenate([lab[[0, -1]].ravel(), lab[:, [0, -1]].ravel(),
                                       lab[:, :, [0, -1]].ravel()]))
    enclosed = np.ones(n + 1, bool)
    enclosed[0] = False
    enclosed[border] = False
    fill = enclosed[lab]
    out[fill] = -np.abs(out[fill]) - np.float32(1e-3)
    return out, {"solid_islands_removed": removed, "voids_filled": int(enclosed.sum())}


def zero_surface(sdf: np.ndarray, origin: np.ndarray,
                 voxel_mm: float) -> tuple[np.ndarray, np.ndarray]:
    """Triangle mesh of the zero level set of a grid (VTK flying edges), outward normals.

    Parameters
    ----------
    sdf : (nz, ny, nx) float32 values at ``origin + (i, j, k) * voxel_mm`` (x = last axis).
    origin : (3,) position of voxel (0, 0, 0), mm.
    voxel_mm : voxel side, mm.

    Returns
    -------
    vertices : (V, 3) float64 mm, faces : (F, 3) int64.
    """
    import pyvista as pv

    nz, ny, nx = sdf.shape
    grid = pv.ImageData(dimensions=(nx, ny, nz), spacing=(voxel_mm,) * 3,
                        origin=tuple(float(c) for c in origin))
    # a value of exactly 0 puts contour points of several edges on one voxel centre, which
    # ``clean`` would merge into a non-manifold vertex: nudge it off the level
    grid.point_data["sdf"] = np.where(sdf == 0, np.float32(1e-6), sdf).ravel()
    surf = grid.contour([0.0], scalars="sdf", method="flying_edges").triangulate().clean()
    vertices = np.asarray(surf.points, dtype=np.float64)
    faces = np.asarray(surf.faces).reshape(-1, 4)[:, 1:].astype(np.int64)
    if len(faces):
        # outward winding (normals towards positive sdf) gives a positive enclosed volume
        a, b, c = (vertices[faces[:, i]] for i in range(3))
        if np.einsum("ij,ij->i", a, np.cross(b, c)).sum() < 0:
            faces = faces[:, ::-1]
    return vertices, faces


def nearest_points(vertices: np.ndarray, points: np.ndarray, k: int = 4,
                   max_distance_mm: float = 5.0) -> np.ndarray:
    """(V, k) indices of the ``k`` points nearest to each vertex, -1 where none is within
    ``max_distance_mm`` (surfaces that no capture saw: the closing walls of the volume)."""
    from scipy.spatial import cKDTree

    k = max(1, min(k, len(points)))
    _, idx = cKDTree(points).query(vertices, k=k, distance_upper_bound=max_distance_mm)
    idx = np.asarray(idx).reshape(len(vertices), k)
    idx[idx >= len(points)] = -1
    return idx


def vertex_colors(colors: np.ndarray, neighbours: np.ndarray,
                  unseen=(128, 128, 128)) -> np.ndarray:
    """(V, 3) uint8: mean colour of each vertex's neighbours (``nearest_points``); ``unseen``
    for vertices without any."""
    ok = neighbours >= 0
    c = colors[np.maximum(neighbours, 0)].astype(np.float64) * ok[..., None]
    n = ok.sum(axis=1, keepdims=True)
    mean = np.where(n > 0, c.sum(axis=1) / np.maximum(n, 1), np.asarray(unseen, np.float64))
    return np.rint(mean).astype(np.uint8)


def edge_use(faces: np.ndarray) -> np.ndarray:
    """How many faces share each (undirected) edge of a triangle mesh, one count per edge."""
    e = np.sort(np.concatenate([faces[:, [0, 1]], faces[:, [1, 2]], faces[:, [2, 0]]]), axis=1)
    _, counts = np.unique(e[:, 0].astype(np.int64) * (int(faces.max()) + 1) + e[:, 1],
                          return_counts=True)
    return counts


def is_closed(faces: np.ndarray) -> bool:
    """True when the mesh has no boundary: every edge joins an even number (>= 2) of faces.

    (Where two closed sheets touch along an edge it joins 4 faces: still closed, though not
    manifold there; :func:`edge_use` counts those.)
    """
    return bool(len(faces)) and bool(np.all(edge_use(faces) % 2 == 0))
