"""Stage ``fuse``: one closed, coloured mesh from all registered captures.

Inputs
------
``register``         ``registration.json`` (poses ``common_from_rect``, reference, failed).
``triangulate``      ``<cap>/points.ply`` (mm, its ``frame`` comment, row/col of each point).
``disparity=match``  ``<cap>/disparity.pfm``: the depth map where points.ply has no row/col.
                     Matched depth only, as ``sources`` fuses by default: plane-filled depth
                     at object outlines carves the objects (docs/multiview.md). (The input was
                     ``match|planefill``, whose planefill branch could never be taken: match is
                     active wherever planefill is.)
``rectify``          ``<cap>/stereo.yaml``.
``synth?``           ``<cap>/truth/``: with synthetic captures, ``fuse.json`` gets ``truth`` (the
                     fused box faces and sphere against the true objects of the reference
                     capture), ``truth_alignment`` (the one rigid motion of the whole model
                     onto the true box, sphere and floor) and ``truth_aligned`` (the check
                     after that motion: shape without the frame offset), and
                     ``depth_source: truth`` fuses the exact rendered depth.

Outputs
-------
``mesh.ply``   closed triangle mesh, binary PLY, mm, in the common frame (the original left
               camera frame of the reference capture; header ``frame: original``,
               ``capture: <reference>``), vertex colours and ``source`` (of the nearest point).
``fuse.json``  ICP corrections per capture, the fused region, voxel size, closedness, the
               triangles before decimation (``max_faces``).

Steps (docs/multiview.md): ICP point to plane refines each registered capture against the
others; a truncated signed distance volume integrates all depth maps, each pixel's vote weighted
by its expected depth error (``weight_depth_error``, ``incidence_power``); its zero level set is
the mesh. Captures that did not register are left out (register names them).
"""

from __future__ import annotations

import json
from dataclasses import dataclass, replace

import numpy as np

from ..core.errors import ConfigError, InputError
from ..core.fuse import FuseOptions
from ..core.options import param
from .base import StageSpec
from .captures import multiview


@dataclass(frozen=True)
class FuseParams(FuseOptions):
    """The fusion options (:class:`workflow.core.fuse.FuseOptions`) and where the depth comes
    from."""

    depth_source: str = param("points", "depth maps fused: the triangulated points ('points'), "
                              "or, for synthetic captures, the exact rendered depth ('truth': "
                              "measures registration and fusion without the matcher's errors)",
                              choices=("points", "truth"))


def applies(project) -> bool:
    return multiview(project)


def _load_cloud(path, geometry):
    """(points in the left rectified frame, PointCloud) of a triangulate points.ply."""
    from ..core.triangulate import to_rectified
    from ..io.points_io import read_points

    cloud = read_points(path)
    return to_rectified(cloud.points_mm, geometry, cloud.frame), cloud


def _depth_map(points_rect, cloud, geometry, disparity_path):
    """Z (mm) per rectified left pixel: from the points' row/col, else from the disparity."""
    from ..io.images import read_pfm

    depth, every = _pixel_depth(points_rect, cloud.pixel_rc, geometry.image_size)
    if len(cloud.pixel_rc) and every:
        return depth
    return geometry.depth_mm(read_pfm(disparity_path)).astype(np.float32)


def _pixel_depth(points_rect, rc, image_size):
    """(H, W) Z (mm) of the points at their row/col (NaN elsewhere; points whose pixel lies
    outside the image are left out) and whether every point had its pixel inside."""
    w, h = image_size
    ok = (rc >= 0).all(axis=1) & (rc[:, 0] < h) & (rc[:, 1] < w)
    depth = np.full((h, w), np.nan, np.float32)
    depth[rc[ok, 0], rc[ok, 1]] = points_rect[ok, 2]
    return depth, bool(ok.all())


def _truth_check(vertices, truth_json) -> list[dict]:
    """Fused surface against the true objects of the reference capture (its camera frame):
    :func:`workflow.core.fuse_truth.truth_check` on ``objects.json``."""
    from ..core.fuse_truth import truth_check

    return truth_check(vertices, json.loads(truth_json.read_text()))


def _o3d_mesh(vertices: np.ndarray, faces: np.ndarray):
    import open3d as o3d

    return o3d.geometry.TriangleMesh(o3d.utility.Vector3dVector(np.asarray(vertices, np.float64)),
                                     o3d.utility.Vector3iVector(np.asarray(faces, np.int32)))


def decimate(vertices: np.ndarray, faces: np.ndarray, max_faces: int,
             max_error: float = float("inf")) -> tuple[np.ndarray, np.ndarray]:
    """The mesh simplified towards ``max_faces`` triangles by quadric error metric decimation
    (open3d, Garland and Heckbert): edges collapse in the order of the error they cause, so flat
    faces keep few large triangles, and the surface stays closed (checked by the caller).
    ``max_error`` (mm^2) stops it earlier: on the rough fused turntable mesh (matching noise,
    channels under the floor) the collapses there cost the most, so with a bare target the
    smooth objects went first (the sphere became a coarse polyhedron). Colours are assigned
    afterwards, from the dense points."""
    out = _o3d_mesh(vertices, faces).simplify_quadric_decimation(int(max_faces),
                                                                 maximum_error=max_error)
    out = out.remove_unreferenced_vertices()
    return np.asarray(out.vertices, np.float64), np.asarray(out.triangles, np.int64)


def smooth_taubin(vertices: np.ndarray, faces: np.ndarray, iterations: int) -> np.ndarray:
    """Vertices after ``iterations`` Taubin (lambda/mu) smoothing passes (open3d; topology kept,
    so a closed mesh stays closed). On the turntable, 10 passes took the decimated mesh from
    1.19 M to 0.97 M faces and moved the measured box edges and sphere by at most 0.06 mm, within
    the fit's seed spread (docs/multiview.md)."""
    mesh = _o3d_mesh(vertices, faces).filter_smooth_taubin(number_of_iterations=int(iterations))
    return np.asarray(mesh.vertices)


def run(ctx) -> None:
    from ..core.fuse import (
        DepthView,
        clean_volume,
        close_solid,
        edge_use,
        is_closed,
        nearest_points,
        refine_poses,
        transform,
        tsdf_volume,
        vertex_colors,
        zero_surface,
    )
    from ..core.fuse_region import grid_frame, nearest_axes_point, supported_extent
    from ..core.fuse_weights import view_weights
    from ..core.triangulate import FRAME_TEXT, PointCloud
    from ..io.atomic import atomic_write_json
    from ..io.mesh_io import write_ply
    from ..io.rectified import read_geometry
    from ..io.truth import read_truth_depth

    p = ctx.params
    reg_path = ctx.input("register") / "registration.json"
    reg = json.loads(reg_path.read_text())
    names = [c.name for c in ctx.project.captures
             if reg["captures"].get(c.name, {}).get("registered")]
    if not names:
        raise InputError("no registered capture to fuse", path=str(reg_path),
                         fix="rerun the register stage; see its warning")
    names.remove(reg["reference"])
    names.insert(0, reg["reference"])              # the reference stays fixed in ICP
    clouds, views, colours, sources, poses, bands = [], [], [], [], [], []
    for name in ctx.progress(names, desc="fuse: load"):
        geom = read_geometry(ctx.input("rectify") / name / "stereo.yaml")
        pts, cloud = _load_cloud(ctx.input("triangulate") / name / "points.ply", geom)
        band = band_depth = None
        extra = [s for s in p.band_sources if s not in p.sources]
        if extra and p.depth_source != "truth":
            # filled depth only where the fused sources leave holes, voting near its surface
            fill = np.isin(cloud.source, extra)
            band_depth, _ = _pixel_depth(pts[fill], cloud.pixel_rc[fill], geom.image_size)
        use = np.isin(cloud.source, p.sources)
        pts, cloud = pts[use], cloud.subset(use)
        if p.depth_source == "truth":
            if ctx.optional("synth") is None:
                raise ConfigError("depth_source: truth needs synthetic captures",
                                  path=str(ctx.project.path), key="stages.fuse.depth_source",
                                  fix="use depth_source: points")
            depth = read_truth_depth(ctx.input("synth") / name / "truth", geom)
            if depth is None:
                raise ConfigError(f"capture {name} has no rendered depth",
                                  path=str(ctx.project.path), key="stages.fuse.depth_source",
                                  fix="use depth_source: points")
            rr, cc = np.nonzero(np.isfinite(depth))
            zz = depth[rr, cc].astype(np.float64)
            pts = geom.backproject(cc, rr, zz)
            cloud = PointCloud(pts, np.full((len(pts), 3), 128, np.uint8),
                                np.ones(len(pts), np.uint8), np.ones(len(pts), np.float32),
                                np.stack([rr, cc], axis=1).astype(np.int32), "rectified")
        else:
            depth = _depth_map(pts, cloud, geom,
                               ctx.input("disparity") / name / "disparity.pfm")
            if band_depth is not None:
                band = ~np.isfinite(depth) & np.isfinite(band_depth)
                depth = np.where(band, band_depth, depth)
        bands.append(band)
        clouds.append(pts)
        colours.append(cloud.colors)
        sources.append(cloud.source)
        poses.append(np.array(reg["captures"][name]["common_from_rect"], dtype=np.float64))
        views.append((depth, geom))
    centre = (nearest_axes_point(poses) if len(poses) > 1
              else transform(clouds[0], poses[0]).mean(axis=0))

    def in_roi(pts, T):
        if p.roi_radius_mm is None:
            return np.ones(len(pts), bool)
        return np.linalg.norm(transform(pts, T) - centre, axis=1) <= p.roi_radius_mm

    icp = [None] * len(names)
    icp_params, turntable = p, None
    if p.icp_motion == "turntable" and p.icp_rounds > 0 and len(poses) > 1:
        from ..core.turntable import turntable_misfit

        why = turntable_misfit(poses, centre, names)
        if why is not None:
            ctx.warn(f"icp_motion: turntable not used ({why}); each capture's pose is refined "
                     f"on its own (icp_motion: free)")
            icp_params = replace(p, icp_motion="free")
    if p.icp_rounds > 0:                           # ICP on the fused region only
        roi_clouds = [c[in_roi(c, T)] for c, T in zip(clouds, poses)]
        poses, icp = refine_poses(roi_clouds, poses, icp_params)
        if icp_params.icp_motion == "turntable":
            from ..core.turntable import fit_turntable

            turntable = fit_turntable(poses).as_dict()
        refused = [n for n, r in zip(names, icp) if not r.accepted]
        if refused:
            ctx.warn(f"ICP refinement refused for {', '.join(refused)} (too little overlap or a "
                     f"correction above {p.icp_max_correction_mm} mm); their registration is used")
    world = np.concatenate([transform(c, T) for c, T in zip(clouds, poses)])
    rgb = np.concatenate(colours)
    src = np.concatenate(sources)
    cap = np.concatenate([np.full(len(c), k, np.int64) for k, c in enumerate(clouds)])
    keep = np.concatenate([in_roi(c, T) for c, T in zip(clouds, poses)])
    if keep.sum() < 100:
        raise InputError(f"only {int(keep.sum())} points within roi_radius_mm="
                         f"{p.roi_radius_mm} of the common centre {np.round(centre, 1).tolist()}",
                         path=str(reg_path), fix="raise stages.fuse.roi_radius_mm")
    world, rgb, src, cap = world[keep], rgb[keep], src[keep], cap[keep]
    margin = 2 * p.trunc_mm
    # the volume's axes follow the points (z: the floor's normal, towards the cameras), its
    # extent their range; along z only the slabs at least two captures agree on
    # (supported_extent): one capture's stray depth far under the floor made the volume reach
    # 117 mm below it, and the unseen pockets there 1.5 M of the mesh's 1.84 M vertices
    common_from_grid = grid_frame(world[::7], np.array([T[:3, 3] for T in poses]))
    local = transform(world, np.linalg.inv(common_from_grid))
    lo, hi = local.min(axis=0) - margin, local.max(axis=0) + margin
    z_lo, z_hi = supported_extent(local, cap, p.voxel_mm, p.support_share)
    # the floor slab's closing underside: further than the 2 * trunc_mm within which a vertex
    # takes a dense point's source (unseen: source 0), and two voxels for the border layer
    lo[2] = max(lo[2], z_lo - margin - 2 * p.voxel_mm)
    hi[2] = min(hi[2], z_hi + margin)
    del local
    n_vox = int(np.prod(np.ceil((hi - lo) / p.voxel_mm) + 1))
    if n_vox > p.max_voxels:
        raise ConfigError(f"the fused region {np.round(hi - lo).tolist()} mm needs {n_vox} voxels "
                          f"of {p.voxel_mm} mm (max_voxels {p.max_voxels})",
                          path=str(ctx.project.path), key="stages.fuse",
                          fix="raise voxel_mm or lower roi_radius_mm")
    through = None
    if p.free_space_test and len(views) > 1:
        # depth that another capture sees through and none confirms: out of the volume. The
        # band is trunc_mm, the volume's own: a view votes a voxel free from trunc_mm in front
        # of its surface on, so a point that far in front of it is in its free space
        from ..core.fuse_consistency import seen_through

        masks = seen_through([d for d, _ in views], [(g.f_px, g.cx_px, g.cy_px) for _, g in views],
                             poses, p.trunc_mm)
        through = {n: round(float(m.sum()) / max(int(np.isfinite(d).sum()), 1), 5)
                   for n, m, (d, _) in zip(names, masks, views)}
        views = [(np.where(m, np.float32(np.nan), d), g) for m, (d, g) in zip(masks, views)]
        bands = [None if b is None else b & ~m for b, m in zip(bands, masks)]
    dviews = [DepthView(d, g.f_px, g.cx_px, g.cy_px, T,
                        view_weights(d, g.f_px, g.cx_px, g.cy_px, g.baseline_mm,
                                     incidence_power=p.incidence_power,
                                     depth_error=p.weight_depth_error), b)
              for (d, g), T, b in zip(views, poses, bands)]
    sdf, origin = tsdf_volume(dviews, lo, hi, voxel_mm=p.voxel_mm, trunc_mm=p.trunc_mm,
                              min_carving_views=p.min_carving_views,
                              common_from_grid=common_from_grid, hole_vote_px=p.hole_vote_px,
                              band_carving=p.band_carving)
    # under the lowest slab two captures agree on, free space is one capture's stray depth:
    # solid (but for the empty border layer that closes the mesh), so a channel carved down
    # through the floor ends in a shallow pocket instead of a hole through the floor slab
    below = int(np.ceil((z_lo - p.trunc_mm - lo[2]) / p.voxel_mm))
    under_floor = 0
    if below > 1:
        under = sdf[1:below, 1:-1, 1:-1]
        free = under >= 0
        under_floor = int(free.sum())
        under[free] = -np.abs(under[free]) - np.float32(1e-3)
    cleaned = None
    closed_voxels = 0
    if p.close_voxels > 0:
        sdf, closed_voxels = close_solid(sdf, p.close_voxels)
    if p.min_component_share > 0:
        sdf, cleaned = clean_volume(sdf, p.min_component_share)
    vertices, faces = zero_surface(sdf, origin, p.voxel_mm)
    # the walls that close the volume at its border (the floor slab's sides and underside)
    # are no seen surface, though the floor's edge lies near them: source 0 (measure and
    # report leave them out)
    cell = (vertices - origin) / p.voxel_mm
    on_border = np.any((cell < 1.0) | (cell > np.array(sdf.shape[::-1]) - 2.0), axis=1)
    vertices = transform(vertices, common_from_grid)
    if not len(faces):
        raise InputError("the fused volume holds no surface", path=str(reg_path),
                         fix="check the depth maps (match stage) and the registration")
    if p.smooth_iterations:
        vertices = smooth_taubin(vertices, faces, p.smooth_iterations)
    if p.denoise_iterations:
        from ..core.normal_filter import denoise_mesh

        vertices = denoise_mesh(vertices, faces, sigma_s_mm=p.denoise_sigma_mm,
                                sigma_r_deg=p.denoise_angle_deg,
                                normal_iterations=p.denoise_iterations,
                                vertex_iterations=p.denoise_vertex_iterations,
                                patch_mm=p.denoise_patch_mm)
    full = (vertices, faces)
    if p.max_faces is not None and len(faces) > p.max_faces:
        vertices, faces = decimate(vertices, faces, p.max_faces, p.max_quadric_error_mm2)
        on_border = np.zeros(len(vertices), bool)
    nn = nearest_points(vertices, world, k=4, max_distance_mm=2 * p.trunc_mm)
    nn[on_border] = -1
    vcol = vertex_colors(rgb, nn)
    vsrc = np.where(nn[:, 0] >= 0, src[np.maximum(nn[:, 0], 0)], 0).astype(np.uint8)
    closed = is_closed(faces)
    non_manifold = int((edge_use(faces) > 2).sum())
    write_ply(ctx.out / "mesh.ply", vertices.astype(np.float32), faces,
              {"red": vcol[:, 0], "green": vcol[:, 1], "blue": vcol[:, 2],
               "source": vsrc},
              ("units: mm", "frame: original", f"frame_axes: {FRAME_TEXT['original']}",
               f"capture: {reg['reference']}", f"fused captures: {' '.join(names)}",
               "generator: workflow fuse (TSDF of registered stereo captures)"))
    info = {
        "units": "mm", "frame": reg["frame"], "reference": reg["reference"],
        "fused": names, "left_out": reg.get("failed", []),
        "cleaned": cleaned, "channel_voxels_filled": closed_voxels,
        "under_floor_voxels_filled": under_floor,
        "icp": {n: (None if r is None else r.__dict__) for n, r in zip(names, icp)},
        "common_from_rect_refined": {n: T.tolist() for n, T in zip(names, poses)},
        "centre_mm": centre.tolist(), "region_mm": [lo.tolist(), hi.tolist()],
        "common_from_region": common_from_grid.tolist(),
        "voxel_mm": p.voxel_mm, "voxels": int(sdf.size),
        "vertices": int(len(vertices)), "faces": int(len(faces)), "closed": closed,
        "faces_before_decimation": int(len(full[1])),
        "non_manifold_edges": non_manifold,
    }
    if through is not None:
        info["seen_through_share"] = through
    if turntable is not None:
        info["turntable"] = turntable
    synth = ctx.optional("synth")
    truth_json = synth / reg["reference"] / "truth" / "objects.json" if synth else None
    if truth_json is not None and truth_json.is_file():
        from ..core.fuse_truth import align_to_truth, truth_check

        truth = json.loads(truth_json.read_text())
        info["truth"] = truth_check(vertices, truth)
        # the same after one rigid motion of the whole model onto the true objects: the shape
        # without the frame offset the calibration gives every capture (docs/multiview.md)
        T_true, info["truth_alignment"] = align_to_truth(vertices, truth)
        info["truth_aligned"] = truth_check(transform(vertices, T_true), truth)
        if len(full[1]) != len(faces):
            info["truth_before_decimation"] = truth_check(full[0], truth)
            info["truth_before_decimation_aligned"] = truth_check(transform(full[0], T_true),
                                                                  truth)
        # the check takes medians over vertices, which a decimated mesh has few of and unevenly
        # (docs/multiview.md): the metrics come from the mesh before decimation
        for t in info.get("truth_before_decimation", info["truth"]):
            if t["type"] == "box":
                ctx.metric(f"{t['name']}_edges_mm_vs_truth", [t["edges_mm"], t["true_edges_mm"]])
            else:
                ctx.metric(f"{t['name']}_diameter_mm_vs_truth",
                           [t["diameter_mm"], t["true_diameter_mm"]])
        for t in info["truth_aligned"]:
            if t["type"] == "box":
                ctx.metric(f"{t['name']}_face_rms_mm_aligned", t["face_rms_mm"])
            elif t["rms_mm"] is not None:
                ctx.metric(f"{t['name']}_rms_mm_aligned", t["rms_mm"])
    atomic_write_json(ctx.out / "fuse.json", info)
    ctx.metric("fused_captures", len(names))
    ctx.metric("faces", int(len(faces)))
    ctx.metric("closed", closed)
    ctx.metric("non_manifold_edges", non_manifold)
    if not closed:
        ctx.warn("the fused mesh is not closed (some edges border a single face)")


SPEC = StageSpec(
    name="fuse",
    run=run,
    params=FuseParams,
    inputs=("register", "triangulate", "disparity=match", "rectify", "synth?"),
    libraries=("numpy", "numba", "open3d", "pyvista", "vtk", "scipy"),
    applies=applies,
    description="fuse registered captures into one closed coloured mesh (ICP + TSDF)",
)
