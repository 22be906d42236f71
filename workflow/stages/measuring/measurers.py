"""One measurer per object type: ``measure_<type>(obj, model, ctx) -> record fields``.

A measurer fits the object's shape on a :class:`~.measurable.Measurable` and returns the fields
of its ``measurements.json`` record (``points_used``, ``quantities``, optional ``problem`` and
extras). :data:`MEASURERS` maps each object type to its measurer; :func:`measure_object` adds
the name, type, model and verdict. The fits are those of :mod:`workflow.core.fit`.
"""

from __future__ import annotations

import io
from typing import Any

import numpy as np

from ...core.errors import ConfigError, InputError
from ...io.atomic import atomic_write_bytes, safe_name
from ..objects import tolerance_for
from .measurable import CaptureData, Measurable, region_mask


def quantity(name: str, measured: float | None, true: float | None, unit: str,
             tolerance: float | None) -> dict[str, Any]:
    """One row of the dimension table: error = measured - true; pass = |error| <= tolerance."""
    ok_m = measured is not None and np.isfinite(measured)
    err = float(measured - true) if ok_m and true is not None else None
    pct = 100.0 * err / true if err is not None and true else None
    passed = None
    if tolerance is not None:
        passed = bool(err is not None and abs(err) <= tolerance)
    return {"quantity": name, "measured": float(measured) if ok_m else None,
            "true": None if true is None else float(true), "error": err, "error_pct": pct,
            "unit": unit, "tolerance": tolerance, "pass": passed}


def _too_few(n: int, need: int, what: str) -> str:
    return f"{what}: {n} points in the region, at least {need} needed; check the region"


# ----------------------------------------------------------------------------------------- box

def _edge_names() -> list[str]:
    return [f"edge {k + 1}" for k in range(3)]


def _box_closed(obj, model, ctx) -> dict:
    """Box on a complete model: every face, or the surface it stands on."""
    from ...core.fit import fit_closed_box
    s = obj.spec
    samples = model.surface(s.region)
    fit = fit_closed_box(samples.points, samples.normals, min_points=s.min_points,
                         seed=ctx.params.seed)
    true = np.sort(np.asarray(s.edges_mm))[::-1]
    names = _edge_names()
    if fit is None or fit.missing:
        what = ("fewer than 3 x min_points surface samples in the region" if fit is None else
                "no face and no supporting surface for " + ", ".join(
                    f"end {'lo hi'.split()[e]} of the {fit.edges_mm[a]:.0f} mm axis"
                    for a, e in fit.missing))
        return {"points_used": 0 if fit is None else fit.points_used,
                "problem": f"{what}; check the region and that the model is complete",
                "quantities": [quantity(n, None, t, "mm", tolerance_for(s, t))
                               for n, t in zip(names, true)]}
    order = np.argsort(fit.edges_mm)[::-1]
    return {"points_used": fit.points_used, "centre_mm": fit.centre.tolist(),
            "axes": fit.axes[order].tolist(),
            "from_support": [[["lo", "hi"][e] for e in (0, 1) if fit.support[a][e]]
                             for a in order],
            "samples_per_mm2": round(float(samples.per_mm2), 4),
            "quantities": [quantity(n, fit.edges_mm[a], t, "mm", tolerance_for(s, t))
                           for n, a, t in zip(names, order, true)]}


def _box_seen(obj, model: CaptureData, ctx) -> dict:
    """Box seen by one camera: its visible faces, then the floor and its outline in the image."""
    from ...core.fit import fit_box
    from ...core.outline import refine_box_outline
    s = obj.spec
    pts = model.points(s.region)
    fit = fit_box(pts, s.inlier_mm, min_points=s.min_points, seed=ctx.params.seed)
    true = np.sort(np.asarray(s.edges_mm))[::-1]
    extra = {}
    if fit is not None:
        img, view = model.outline_view()
        fit, edges, used_floor = refine_box_outline(
            fit, pts, img, view, floor_points=model.floor_points(s.region), seed=ctx.params.seed)
        extra = {"height_from_floor": used_floor,
                 "outline_edges": [{"axis": e.axis, "end": e.end, "shift_px": e.shift_px,
                                    "support": e.support} for e in edges]}
    if fit is None:
        return {"points_used": 0, "problem": _too_few(len(pts), s.min_points, "fewer than two "
                "perpendicular faces found"),
                "quantities": [quantity(n, None, t, "mm", tolerance_for(s, t))
                               for n, t in zip(_edge_names(), true)]}
    measured = np.sort(fit.edges_mm)[::-1]
    return {"points_used": fit.points_used, "faces_seen": len(fit.faces), **extra,
            "quantities": [quantity(n, m, t, "mm", tolerance_for(s, t))
                           for n, m, t in zip(_edge_names(), measured, true)]}


def measure_box(obj, model: Measurable, ctx) -> dict:
    """Three edge lengths: on a complete model from all its faces, else from the visible ones."""
    return _box_closed(obj, model, ctx) if model.closed else _box_seen(obj, model, ctx)


# ------------------------------------------------------------------------- sphere, bar, plane

def measure_sphere(obj, model: Measurable, ctx) -> dict:
    """Probing error size (diameter) and form of one sphere."""
    from ...core.fit import fit_sphere, radius_range, refine_sphere
    from ...core.fit.sphere import SPHERE_RADIUS_SLACK
    s = obj.spec
    pts = model.points(s.region)
    fit = fit_sphere(pts, s.inlier_mm, radius_range=radius_range(s.diameter_mm,
                                                                 SPHERE_RADIUS_SLACK),
                     max_incidence_deg=model.incidence_limit(s.max_incidence_deg),
                     min_points=s.min_points, seed=ctx.params.seed)
    if fit is not None and model.closed:
        # a rough complete surface: RANSAC's pick moved the diameter with the seed there
        fit = refine_sphere(pts, fit)
    tol = tolerance_for(s, s.diameter_mm)
    if fit is None:
        return {"points_used": 0, "problem": _too_few(len(pts), s.min_points, "no sphere found"),
                "quantities": [quantity("diameter (probing error size)", None, s.diameter_mm,
                                        "mm", tol)]}
    return {"points_used": fit.points_used, "centre_mm": fit.centre.tolist(),
            "quantities": [quantity("diameter (probing error size)", fit.diameter_mm,
                                    s.diameter_mm, "mm", tol),
                           quantity("form (range of radial residuals)", fit.form_mm, 0.0, "mm",
                                    s.form_tolerance_mm)]}


def measure_ball_bar(obj, model: Measurable, ctx) -> dict:
    """Sphere-spacing error of a ball bar (the floor under it left out first)."""
    from ...core.fit import fit_ball_bar, without_dominant_plane
    s = obj.spec
    pts, floor = without_dominant_plane(model.points(s.region), 2 * s.inlier_mm,
                                        seed=ctx.params.seed)
    fit = fit_ball_bar(pts, s.sphere_diameter_mm, s.inlier_mm, min_points=s.min_points,
                       max_incidence_deg=model.incidence_limit(s.max_incidence_deg),
                       seed=ctx.params.seed)
    tol = tolerance_for(s, s.distance_mm)
    if fit is None:
        return {"points_used": 0, "problem": f"two spheres of about {s.sphere_diameter_mm} mm "
                f"not found among the {len(pts)} points of the region; check the region and "
                "sphere_diameter_mm",
                "quantities": [quantity("centre distance (sphere-spacing error)", None,
                                        s.distance_mm, "mm", tol)]}
    q = [quantity("centre distance (sphere-spacing error)", fit.distance_mm, s.distance_mm, "mm",
                  tol)]
    q += [quantity(f"sphere {k} diameter", sp.diameter_mm, s.sphere_diameter_mm, "mm", None)
          for k, sp in zip("AB", fit.spheres)]
    return {"points_used": fit.points_used, "quantities": q,
            "floor_points_removed": 0 if floor is None else floor.points_used,
            "centres_mm": [sp.centre.tolist() for sp in fit.spheres]}


def measure_plane(obj, model: Measurable, ctx) -> dict:
    """Flatness about the best-fit plane."""
    from ...core.fit import fit_plane
    s = obj.spec
    pts = model.points(s.region)
    fit = fit_plane(pts, s.inlier_mm, min_points=s.min_points, seed=ctx.params.seed)
    if fit is None:
        return {"points_used": 0, "problem": _too_few(len(pts), s.min_points, "no plane found"),
                "quantities": [quantity("flatness (range about best-fit plane)", None,
                                        s.flatness_mm, "mm", s.tolerance_mm)]}
    return {"points_used": fit.points_used, "normal": fit.normal.tolist(),
            "quantities": [quantity("flatness (range about best-fit plane)", fit.flatness_mm,
                                    s.flatness_mm, "mm", s.tolerance_mm),
                           quantity("RMS distance to the plane", fit.rms_mm, None, "mm", None)]}


# ------------------------------------------------------------------- image measurements (capture)

def measure_checkerboard(obj, model: CaptureData, ctx) -> dict:
    """Square size of a board: corners in the rectified pair, triangulated."""
    import cv2

    from ...core.checkerboard import board_spacing, detect_board, pair_board_corners
    from ...core.triangulate import triangulate_rectified
    s = obj.spec
    tol = tolerance_for(s, s.square_mm)
    greys = {}
    for side in ("left", "right"):
        g = cv2.cvtColor(model.image(side), cv2.COLOR_BGR2GRAY)
        if s.region is not None and side == "left":
            g = np.where(region_mask(s.region, model.geometry.image_size), g, 128
                         ).astype(np.uint8)
        greys[side] = g
    left, why = detect_board(greys["left"], s.inner_corners)
    fail = {"points_used": 0, "quantities": [quantity("square size (mean)", None, s.square_mm,
                                                      "mm", tol)]}
    if left is None:
        return {**fail, "problem": f"{s.inner_corners[0]}x{s.inner_corners[1]} board in the "
                f"rectified left image: {why}; check inner_corners and region"}
    if s.method == "right":
        right, why = detect_board(greys["right"], s.inner_corners)
        if right is None:
            return {**fail, "problem": f"board in the rectified right image: {why}; use "
                    "method: disparity"}
        right = pair_board_corners(left, right)
        disp = left[..., 0] - right[..., 0]
        rows_dy = float(np.abs(left[..., 1] - right[..., 1]).mean())
        v = (left[..., 1] + right[..., 1]) / 2
    else:
        d = model.disparity.astype(np.float32)
        disp = cv2.remap(np.where(np.isfinite(d), d, np.nan).astype(np.float32),
                         left[..., 0].astype(np.float32), left[..., 1].astype(np.float32),
                         cv2.INTER_LINEAR, borderValue=np.nan)
        rows_dy, v = None, left[..., 1]
    pts = triangulate_rectified(left[..., 0], v, disp, model.geometry)
    sp = board_spacing(pts)
    n = int(np.isfinite(pts).all(axis=2).sum())
    out = {"points_used": n, "method": s.method,
           "quantities": [quantity("square size (mean)", sp.mean_mm, s.square_mm, "mm", tol),
                          quantity("square size (std)", sp.std_mm, None, "mm", None)]}
    if rows_dy is not None:
        out["corner_row_difference_px"] = rows_dy
    if n < s.min_points:
        out["problem"] = f"only {n} corners triangulated"
    return out


def measure_distance(obj, model: CaptureData, ctx) -> dict:
    """Distance between the 3D points at two picked left-image pixels."""
    from ...core.triangulate import point_at_pixel, to_frame
    s = obj.spec
    g = model.geometry
    pts, counts = [], []
    for u, v in s.points_px:
        p, n = point_at_pixel(model.disparity, g, u, v, s.window_px)
        pts.append(to_frame(p[None], g, "original")[0])
        counts.append(n)
    a, b = pts
    tol = tolerance_for(s, s.distance_mm)
    q = [quantity("distance", float(np.linalg.norm(a - b)), s.distance_mm, "mm", tol)]
    if s.true_xyz_mm is not None:
        for k, (p, t) in enumerate(zip(pts, s.true_xyz_mm), start=1):
            q += [quantity(f"point {k} {ax}", p[i], t[i], "mm", None)
                  for i, ax in enumerate("xyz")]
        errs = np.abs(np.array(pts) - np.asarray(s.true_xyz_mm))
        q += [quantity(f"mean |error| {ax}", float(errs[:, i].mean()), 0.0, "mm", None)
              for i, ax in enumerate("xyz")]
    out = {"points_used": int(sum(counts)), "points_mm": [p.tolist() for p in pts],
           "quantities": q}
    if min(counts) < s.min_points:
        out["problem"] = (f"no valid disparity around a picked pixel ({counts[0]} and {counts[1]} "
                          f"pixels in the {s.window_px}x{s.window_px} windows); pick textured "
                          "points or widen window_px")
    return out


# ----------------------------------------------------------------------------------- reference

def _load_reference(obj, model: Measurable, ctx):
    """(vertices, faces or None) of the reference, in the rig frame."""
    from ...io import mesh_io
    ref = obj.spec.reference
    if ref == "truth":
        synth = ctx.optional("synth")
        if synth is None:
            raise ConfigError("reference 'truth' needs a synthetic capture", path=str(
                ctx.project.path), line=obj.line, fix="give a reference mesh file")
        path = synth / model.truth_capture / "truth" / "scene.ply"
    else:
        path = (ctx.project.root / ref).resolve()
    if not path.is_file():
        raise InputError("reference mesh not found", path=str(path),
                         fix=f"check 'reference' of object {obj.name!r} in project.yaml")
    if path.suffix.lower() == ".ply":
        v, f, _, _ = mesh_io.read_ply(path)
        return v, f
    import open3d as o3d
    m = o3d.io.read_triangle_mesh(str(path))
    if len(m.triangles):
        return np.asarray(m.vertices), np.asarray(m.triangles)
    pc = o3d.io.read_point_cloud(str(path))
    if not len(pc.points):
        raise InputError("reference has no triangles or points", path=str(path),
                         fix="give a .ply/.obj/.stl mesh or a .ply point cloud in mm")
    return np.asarray(pc.points), None


def _icp(points, reference, max_distance_mm):
    """Points moved by point-to-point ICP onto the reference (open3d)."""
    import open3d as o3d
    src = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(points))
    dst = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(np.asarray(reference)))
    reg = o3d.pipelines.registration.registration_icp(src, dst, max_distance_mm, np.eye(4))
    t = np.asarray(reg.transformation)
    return points @ t[:3, :3].T + t[:3, 3]


def measure_reference(obj, model: Measurable, ctx) -> dict:
    """Signed distances of the model's points to a reference mesh or cloud; where the model
    has an :meth:`~.measurable.Measurable.error_mesh`, its per-vertex errors are written."""
    from ...core.sampling import signed_distances_to_cloud, signed_distances_to_mesh
    s = obj.spec
    ref_v, ref_f = _load_reference(obj, model, ctx)

    def distances(points):
        if ref_f is not None and len(ref_f):
            return signed_distances_to_mesh(points, ref_v, ref_f, s.max_distance_mm)
        return signed_distances_to_cloud(points, ref_v, s.max_distance_mm)

    pts = model.points(s.region)
    if s.align == "icp" and len(pts):
        pts = _icp(pts, ref_v, s.max_distance_mm)
    sd = distances(pts)
    st = sd.stats()
    out = {"points_used": int(sd.inliers.sum()), "outliers": int((~sd.inliers).sum()),
           "quantities": [quantity("mean signed distance", st["mean"], 0.0, "mm", None),
                          quantity("std of signed distance", st["std"], None, "mm", None),
                          quantity("RMS signed distance", st["rms"], 0.0, "mm", s.tolerance_mm),
                          quantity("max |signed distance|", st["max"], None, "mm", None)]}
    if sd.inliers.sum() < s.min_points:
        out["problem"] = _too_few(int(sd.inliers.sum()), s.min_points,
                                  f"points within {s.max_distance_mm} mm of the reference")
    mesh = model.error_mesh()
    if mesh is not None and s.align == "none":
        vd = distances(mesh[0])
        err = np.where(vd.inliers, vd.distances, np.nan).astype(np.float32)
        (ctx.out / model.name).mkdir(parents=True, exist_ok=True)
        name = f"{safe_name(obj.name)}.vertex_error_mm.npy"
        buf = io.BytesIO()
        np.save(buf, err)
        atomic_write_bytes(ctx.out / model.name / name, buf.getvalue())
        out["vertex_error"] = f"{model.name}/{name}"
    return out


#: the measurer of each object type
MEASURERS = {"box": measure_box, "sphere": measure_sphere, "ball_bar": measure_ball_bar,
             "plane": measure_plane, "checkerboard": measure_checkerboard,
             "distance": measure_distance, "reference": measure_reference}


def measure_object(obj, model: Measurable, ctx) -> dict:
    """Measure one object: its record for measurements.json."""
    res = MEASURERS[obj.type](obj, model, ctx)
    checked = [q["pass"] for q in res["quantities"] if q["pass"] is not None]
    ok = None if not checked and "problem" not in res else \
        ("problem" not in res and all(checked))
    return {"name": obj.name, "type": obj.type, "capture": model.name, "pass": ok,
            "problem": res.pop("problem", None), **res}
