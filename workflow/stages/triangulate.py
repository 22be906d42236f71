"""Stage ``triangulate``: disparity + rectified geometry -> coloured metric point cloud per capture.

Inputs
------
``disparity=planefill|match``  ``<cap>/disparity.pfm`` (px, inf = none) and ``<cap>/source.png``
                     (0 none, 1 matched, 2 plane-filled, 3 interpolated; required from
                     planefill, used from match when it writes one, else every point is 1);
                     ``<cap>/plane_support.pfm`` from planefill, read with ``fill_support``
                     (the support of each plane-filled pixel: its disparity sigma,
                     core/depth_trust.fill_sigma_px; planefill writes it with ``plane_support``)
``match?``           ``<cap>/confidence.pfm`` (float32 in [0, 1]); ``<cap>/disparity.pfm``, whose
                     depth discontinuities count towards the uncertainty too when a fill
                     replaced it
``rectify``          ``<cap>/stereo.yaml`` (workflow/io/rectified.py), ``<cap>/left.png``

Outputs
-------
``<cap>/points.ply``  binary little-endian PLY; x y z float (mm), red green blue, source (uchar),
                      confidence (float), row col (int: the rectified left pixel),
                      sigma_z_mm sigma_noise_z_mm (float: depth uncertainty, mm) and trusted
                      (uchar 0/1: within ``trusted_sigma_pct``; the mesh uses only these).
                      Header comments state ``units: mm`` and ``frame: rectified|original``.

Parameters: :class:`workflow.core.triangulate.TriangulateOptions` and docs/triangulation.md.
"""

from __future__ import annotations

import numpy as np

from ..core.errors import InputError
from ..core.triangulate import TriangulateOptions
from .base import StageSpec


def run(ctx) -> None:
    from ..io.workers import parallel_map

    p = ctx.params
    disp_stage = ctx.resolved["disparity"]
    disp_dir, rect_dir = ctx.input("disparity"), ctx.input("rectify")
    match_dir = ctx.optional("match")
    caps = [c.name for c in ctx.project.captures]
    jobs = [(cap, disp_stage, disp_dir, rect_dir, match_dir, ctx.out, p) for cap in caps]
    summary = {}
    # the captures are independent: two worker processes (results in capture order)
    for cap, (record, warnings) in zip(caps, parallel_map(
            _triangulate_capture, jobs,
            progress=lambda it, total=None: ctx.progress(it, desc="triangulate", total=total))):
        for w in warnings:
            ctx.warn(w)
        summary[cap] = record
    ctx.metric("units", "mm")
    ctx.metric("frame", p.frame)
    ctx.metric("captures", summary)


def _triangulate_capture(cap, disp_stage, disp_dir, rect_dir, match_dir, out, p):
    """One capture: writes ``out/<cap>/points.ply``; returns its summary and warnings."""
    from ..core.depth_trust import TRUST_CAUSES
    from ..core.triangulate import cloud_vertex_attributes, points_from_disparity, remove_outliers
    from ..io.images import load_disparity, read_image, read_pfm
    from ..io.mesh_io import write_ply
    from ..io.points_io import ply_comments
    from ..io.rectified import read_geometry

    warnings = []
    geom = read_geometry(rect_dir / cap / "stereo.yaml")
    disp = load_disparity(disp_dir / cap / "disparity.pfm", geom)
    left = read_image(rect_dir / cap / "left.png")
    if left.shape[:2] != disp.shape:
        raise InputError(f"rectified left image is {left.shape[1]}x{left.shape[0]} but the "
                         f"disparity is {disp.shape[1]}x{disp.shape[0]}",
                         path=str(rect_dir / cap / "left.png"),
                         fix="rerun the stages from rectify")
    src_path = disp_dir / cap / "source.png"
    if disp_stage == "planefill" and not src_path.is_file():
        raise InputError("planefill wrote no source.png", path=str(src_path),
                         fix="rerun the stages from planefill")
    source = read_image(src_path, grey=True) if src_path.is_file() else None
    conf_path = match_dir / cap / "confidence.pfm" if match_dir else None
    confidence = None
    if conf_path is not None and conf_path.is_file():
        confidence = read_pfm(conf_path)
    else:
        warnings.append(f"{cap}: no confidence.pfm from match; point confidence set to 1")
    try:
        cloud = points_from_disparity(disp, geom, left_bgr=left, source=source,
                                      confidence=confidence, min_depth_mm=p.min_depth_mm,
                                      max_depth_mm=p.max_depth_mm, frame=p.frame)
    except ValueError as exc:  # a source/confidence map of the wrong size
        raise InputError(str(exc), path=str(disp_dir / cap),
                         fix="rerun the stages from match") from None
    match_disp = None
    if disp_stage != "match" and match_dir and (match_dir / cap / "disparity.pfm").is_file():
        match_disp = read_pfm(match_dir / cap / "disparity.pfm")
        if match_disp.shape != disp.shape:
            match_disp = None
    support = None    # planefill's per-pixel support of its planes (core/fill_sigma.py)
    sup_path = disp_dir / cap / "plane_support.pfm"
    if disp_stage == "planefill" and p.fill_support:
        if not sup_path.is_file():
            raise InputError("fill_support needs the plane fill's plane_support.pfm, which is "
                             "missing", path=str(sup_path),
                             fix="set stages.planefill.plane_support: true")
        support = read_pfm(sup_path)
        if support.shape != disp.shape + (3,):
            raise InputError(f"plane_support.pfm is {support.shape[1]}x{support.shape[0]}, the "
                             f"disparity {disp.shape[1]}x{disp.shape[0]}", path=str(sup_path),
                             fix="rerun the stages from planefill")
    cloud = cloud.with_depth_sigma((disp, match_disp), geom, p, support)
    n_in = len(cloud)
    cloud, removed = remove_outliers(
        cloud, statistical_neighbors=p.statistical_neighbors,
        statistical_std_ratio=p.statistical_std_ratio, radius_mm=p.radius_mm,
        radius_min_points=p.radius_min_points)
    if not len(cloud):
        warnings.append(f"{cap}: no points left (disparity empty or all outside the depth range)")
    elif not cloud.trusted.any():
        warnings.append(f"{cap}: no point's depth uncertainty is within trusted_sigma_pct "
                        f"({p.trusted_sigma_pct} %); the mesh will be empty (raise "
                        "stages.triangulate.trusted_sigma_pct, or bring the scene nearer)")
    write_ply(out / cap / "points.ply", cloud.points_mm.astype(np.float32), None,
              cloud_vertex_attributes(cloud), ply_comments(p.frame, cap))
    z = cloud.points_mm[:, 2]
    n_trusted = int(cloud.trusted.sum())
    record = {
        "points": len(cloud), "triangulated": n_in, "removed_outliers": removed,
        "trusted": n_trusted,
        "trusted_share": round(n_trusted / len(cloud), 4) if len(cloud) else None,
        "source_counts": {str(k): int(v) for k, v in
                          zip(*np.unique(cloud.source, return_counts=True))},
        # why the points are (not) trusted: the first rule that decided (docs/mesh.md, "Where
        # the real-rig mesh loses each part")
        "trust_causes": ({name: int(np.sum(cloud.trust_cause == i))
                          for i, name in enumerate(TRUST_CAUSES)}
                         if cloud.trust_cause is not None else None),
        "depth_mm": ([float(z.min()), float(np.median(z)), float(z.max())] if len(z)
                     else None),
    }
    return record, warnings


SPEC = StageSpec(
    name="triangulate",
    run=run,
    params=TriangulateOptions,
    inputs=("disparity=planefill|match", "match?", "rectify"),
    libraries=("numpy", "open3d", "opencv-contrib-python-headless"),
    description="disparity -> coloured metric point cloud (PLY, mm, left rectified frame)",
)
