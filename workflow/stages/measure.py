"""Stage ``measure``: check the model against the measured objects of project.yaml.

Dimension checks in the style of VDI/VDE 2634 (ALGORITHMS.md section 6).

Inputs
------
``triangulate``      ``<cap>/points.ply`` (mm, its ``frame`` comment, row/col of each point)
``rectify``          ``<cap>/stereo.yaml``, ``<cap>/left.png``, ``<cap>/right.png``
``planefill|match``  ``<cap>/disparity.pfm`` (distance and checkerboard-by-disparity objects)
``mesh?``            ``<cap>/mesh.ply`` (compared with a reference where an object asks for it)
``fuse?``            ``mesh.ply``: the fused model of all captures (common frame). Where it is
                     active, box/sphere/ball_bar/plane/reference objects without ``capture:``
                     are measured on it (``"capture": "fused"``), from surface samples.
``synth?``           ``<cap>/truth/scene.ply`` (the reference ``truth``)

Outputs
-------
``measurements.json``  list of ``{name, type, capture, points_used, pass, problem,
                       quantities: [{quantity, measured, true, error, error_pct, unit,
                       tolerance, pass}]}``; ``pass`` is null where no tolerance applies.
``<cap>/<object>.vertex_error_mm.npy``  signed distance of every mesh vertex to the reference
                       (float32, NaN beyond ``max_distance_mm``), for ``reference`` objects.

All fits work in the rig frame (original left camera, mm; for the fused model, that of the
reference capture). The metric ``checks_failed`` counts
objects out of tolerance; with ``fail_on_check: true`` the CLI exits 1 after the run (so the
results and the report are still written).
"""

from __future__ import annotations

import io
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from ..core.errors import ConfigError, InputError
from ..core.options import param
from ..io.atomic import atomic_write_bytes
from .base import StageSpec


@dataclass(frozen=True)
class MeasureParams:
    points: str = param("all", "which model points the fits use: 'all', or only 'matched' "
                        "ones (not plane-filled or interpolated)", choices=("all", "matched"))
    seed: int = param(0, "random seed of the RANSAC samples (and of the fused model's surface "
                      "samples)", min=0)
    surface_samples: int = param(50_000, "points sampled uniformly by area over the fused "
                                 "model's surface inside each object's region", min=1000)


def _reference_files(project) -> list[Path]:
    return [(project.root / o.spec.reference).resolve() for o in project.objects
            if o.type == "reference" and o.spec.reference != "truth"]


def _files(project, params) -> list[Path]:
    return _reference_files(project)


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


class _Capture:
    """Lazily loaded data of one capture: geometry, cloud (rig frame), disparity, images."""

    def __init__(self, ctx, name: str):
        self.ctx, self.name = ctx, name
        self._cache: dict[str, Any] = {}

    def _get(self, key, make):
        if key not in self._cache:
            self._cache[key] = make()
        return self._cache[key]

    @property
    def geometry(self):
        from ..io.rectified import read_geometry
        return self._get("geom", lambda: read_geometry(
            self.ctx.input("rectify") / self.name / "stereo.yaml"))

    def image(self, side: str) -> np.ndarray:
        from ..io.images import read_image
        return self._get(side, lambda: read_image(self.ctx.input("rectify") / self.name
                                                  / f"{side}.png"))

    @property
    def disparity(self) -> np.ndarray:
        from .triangulate import load_disparity
        stage = "planefill" if "planefill" in self.ctx.inputs else "match"
        return self._get("disp", lambda: load_disparity(
            self.ctx.input(stage) / self.name / "disparity.pfm", self.geometry))

    @property
    def cloud(self):
        """(points in the rig frame, PointCloud) of triangulate's points.ply."""
        def load():
            from ..core.triangulate import to_frame, to_rectified
            from ..io.points import read_points
            cloud = read_points(self.ctx.input("triangulate") / self.name / "points.ply")
            frame = cloud.frame
            if self.ctx.params.points == "matched":
                cloud = cloud.subset(cloud.source == 1)
            rig = to_frame(to_rectified(cloud.points_mm, self.geometry, frame), self.geometry,
                           "original")
            return rig, cloud
        return self._get("cloud", load)

    def mesh(self):
        """(vertices in the rig frame, faces) of the mesh stage's mesh.ply, or None."""
        def load():
            from ..core.triangulate import FRAMES, to_frame, to_rectified
            from ..io import mesh_io
            if "mesh" not in self.ctx.inputs:
                return None
            path = self.ctx.inputs["mesh"] / self.name / "mesh.ply"
            verts, faces, _, comments = mesh_io.read_ply(path)
            frame = mesh_io.ply_comment_value(comments, "frame")
            frame = frame if frame in FRAMES else "rectified"
            rig = to_frame(to_rectified(verts, self.geometry, frame), self.geometry, "original")
            return rig, faces
        return self._get("mesh", load)


FUSED = "fused"  # the "capture" of a measurement on the fused model


class _Fused:
    """The fuse stage's closed mesh (common frame), measured through surface samples."""

    name = FUSED
    fused = True

    def __init__(self, ctx):
        self.ctx = ctx
        self._mesh = self._outer = None
        self.density = 0.0

    def mesh(self):
        """(vertices, faces) of the fused mesh (one solid piece: fuse cleans its volume)."""
        if self._mesh is None:
            from ..io import mesh_io
            path = self.ctx.input("fuse") / "mesh.ply"
            v, f, _, comments = mesh_io.read_ply(path)
            if mesh_io.ply_comment_value(comments, "frame") != "original":
                raise InputError("the fused mesh is not in the original camera frame", path=str(
                    path), fix="rerun the fuse stage")
            self._mesh = (v, f)
            self._reference = (mesh_io.ply_comment_value(comments, "capture")
                               or self.ctx.project.captures[0].name)
        return self._mesh

    @property
    def reference(self) -> str:
        """The capture whose original left camera frame is the fused model's frame."""
        self.mesh()
        return self._reference

    def samples(self, region, seed: int):
        """(points, face normals) sampled uniformly by area inside ``region`` (all: ``None``)."""
        from ..core.dimensions import sample_surface
        v, f = self.mesh()
        n = self.ctx.params.surface_samples
        if region is None:
            self.density = n / (0.5 * np.linalg.norm(np.cross(v[f[:, 1]] - v[f[:, 0]],
                                                              v[f[:, 2]] - v[f[:, 0]]),
                                                     axis=1).sum())
            return self._outside(*sample_surface(v, f, n, seed=seed))
        lo, hi = (np.asarray(x) for x in region.values)
        c = (v[f[:, 0]] + v[f[:, 1]] + v[f[:, 2]]) / 3
        span = np.linalg.norm(v[f[:, 0]] - v[f[:, 1]], axis=1)[:, None]
        near = np.all((c >= lo - span) & (c <= hi + span), axis=1)
        area = 0.5 * np.linalg.norm(np.cross(v[f[near, 1]] - v[f[near, 0]],
                                             v[f[near, 2]] - v[f[near, 0]]), axis=1).sum()
        pts, nrm = sample_surface(v, f[near], n, seed=seed)
        inside = np.all((pts >= lo) & (pts <= hi), axis=1)
        self.density = n / area if area > 0 else 0.0
        return self._outside(pts[inside], nrm[inside])

    def _outside(self, pts, nrm):
        """The samples on the model's outside (:class:`~workflow.core.dimensions.OuterSurface`)."""
        from ..core.dimensions import OuterSurface, smooth_normals
        if self._outer is None:
            self._outer = OuterSurface(*self.mesh())
        keep = self._outer.mask(pts, smooth_normals(pts, nrm))
        return pts[keep], nrm[keep]


def region_polygon(region) -> np.ndarray:
    """Corners (K, 2) of an image region, in pixels."""
    if region.kind == "box_px":
        u0, v0, u1, v1 = region.values
        return np.array([[u0, v0], [u1, v0], [u1, v1], [u0, v1]], dtype=np.float64)
    return np.asarray(region.values, dtype=np.float64)


def region_mask(region, size: tuple[int, int]) -> np.ndarray:
    """Boolean (H, W) mask of an image region (``size`` is (width, height))."""
    import cv2

    w, h = size
    mask = np.zeros((h, w), np.uint8)
    cv2.fillPoly(mask, [np.round(region_polygon(region)).astype(np.int32)], 1)
    return mask.astype(bool)


def select_points(cap: _Capture, region) -> np.ndarray:
    """Rig-frame points of the capture's cloud inside ``region`` (all points for ``None``); for
    the fused model, surface samples in the common frame."""
    if getattr(cap, "fused", False):
        return cap.samples(region, cap.ctx.params.seed)[0]
    rig, cloud = cap.cloud
    if region is None:
        return rig
    if region.in_image:
        mask = region_mask(region, cap.geometry.image_size)
        r, c = cloud.pixel_rc[:, 0], cloud.pixel_rc[:, 1]
        h, w = mask.shape
        ok = (r >= 0) & (r < h) & (c >= 0) & (c < w)
        keep = np.zeros(len(rig), bool)
        keep[ok] = mask[r[ok], c[ok]]
        return rig[keep]
    lo, hi = (np.asarray(v) for v in region.values)
    return rig[np.all((rig >= lo) & (rig <= hi), axis=1)]


FLOOR_RING_PX = (8, 40)  # the floor around a box: this far outside its image region, px


def floor_ring(cap: _Capture, region) -> np.ndarray | None:
    """Rig-frame matched points in a ring around an image region (the floor a box stands on).

    Only matched points: on the demo the plane-filled floor around the box was off by tens of
    mm (10-90 % range of distances to the true floor -167..+66 mm; matched ones -5..+7 mm).
    ``None`` for regions in mm.
    """
    import cv2
    if region is None or not region.in_image:
        return None
    rig, cloud = cap.cloud
    mask = region_mask(region, cap.geometry.image_size).astype(np.uint8)
    near, far = (cv2.dilate(mask, np.ones((2 * r + 1, 2 * r + 1), np.uint8)) > 0
                 for r in FLOOR_RING_PX)
    ring = far & ~near
    r, c = cloud.pixel_rc[:, 0], cloud.pixel_rc[:, 1]
    h, w = ring.shape
    ok = (r >= 0) & (r < h) & (c >= 0) & (c < w) & (cloud.source == 1)
    keep = np.zeros(len(rig), bool)
    keep[ok] = ring[r[ok], c[ok]]
    return rig[keep]


# ------------------------------------------------------------------------- per type

def _too_few(n: int, need: int, what: str) -> str:
    return f"{what}: {n} points in the region, at least {need} needed; check the region"


def _box_fused(obj, cap, ctx) -> dict:
    from ..core import dimensions as dim
    from .objects import tolerance_for
    s = obj.spec
    pts, nrm = cap.samples(s.region, ctx.params.seed)
    fit = dim.fit_closed_box(pts, nrm, min_points=s.min_points, seed=ctx.params.seed)
    true = np.sort(np.asarray(s.edges_mm))[::-1]
    names = [f"edge {k + 1}" for k in range(3)]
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
            "samples_per_mm2": round(float(cap.density), 4),
            "quantities": [quantity(n, fit.edges_mm[a], t, "mm", tolerance_for(s, t))
                           for n, a, t in zip(names, order, true)]}


def _box(obj, cap, ctx) -> dict:
    from ..core import dimensions as dim
    from .objects import tolerance_for
    if getattr(cap, "fused", False):
        return _box_fused(obj, cap, ctx)
    s = obj.spec
    pts = select_points(cap, s.region)
    fit = dim.fit_box(pts, s.inlier_mm, min_points=s.min_points, seed=ctx.params.seed)
    true = np.sort(np.asarray(s.edges_mm))[::-1]
    extra = {}
    if fit is not None:
        import cv2
        g = cap.geometry
        k = np.array([[g.f_px, 0, g.cx_px], [0, g.f_px, g.cy_px], [0, 0, 1.0]])
        # light smoothing: the step search samples the image bilinearly at 1/4 px
        img = cv2.GaussianBlur(cap.image("left").astype(np.float32), (0, 0), 0.7)
        fit, edges, used_floor = dim.refine_box_outline(
            fit, pts, img, dim.PinholeView(k, np.asarray(g.R1)), floor_points=floor_ring(cap, s.region),
            seed=ctx.params.seed)
        extra = {"height_from_floor": used_floor,
                 "outline_edges": [{"axis": e.axis, "end": e.end, "shift_px": e.shift_px,
                                    "support": e.support} for e in edges]}
    if fit is None:
        return {"points_used": 0, "problem": _too_few(len(pts), s.min_points, "fewer than two "
                "perpendicular faces found"),
                "quantities": [quantity(f"edge {k + 1}", None, t, "mm", tolerance_for(s, t))
                               for k, t in enumerate(true)]}
    measured = np.sort(fit.edges_mm)[::-1]
    return {"points_used": fit.points_used, "faces_seen": len(fit.faces), **extra,
            "quantities": [quantity(f"edge {k + 1}", m, t, "mm", tolerance_for(s, t))
                           for k, (m, t) in enumerate(zip(measured, true))]}


def _incidence(spec, cap) -> float | None:
    """The incidence limit: none on the fused model (its surface is not seen from one camera)."""
    return None if getattr(cap, "fused", False) else spec.max_incidence_deg


def _sphere(obj, cap, ctx) -> dict:
    from ..core import dimensions as dim
    from .objects import tolerance_for
    s = obj.spec
    pts = select_points(cap, s.region)
    r = s.diameter_mm / 2
    fit = dim.fit_sphere(pts, s.inlier_mm, radius_range=(0.5 * r, 1.5 * r),
                         max_incidence_deg=_incidence(s, cap), min_points=s.min_points,
                         seed=ctx.params.seed)
    if fit is not None and getattr(cap, "fused", False):
        fit = dim.refine_sphere(pts, fit)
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


def _ball_bar(obj, cap, ctx) -> dict:
    from ..core import dimensions as dim
    from .objects import tolerance_for
    s = obj.spec
    pts, floor = dim.without_dominant_plane(select_points(cap, s.region), 2 * s.inlier_mm,
                                            seed=ctx.params.seed)
    fit = dim.fit_ball_bar(pts, s.sphere_diameter_mm, s.inlier_mm, min_points=s.min_points,
                           max_incidence_deg=_incidence(s, cap), seed=ctx.params.seed)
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


def _plane(obj, cap, ctx) -> dict:
    from ..core import dimensions as dim
    s = obj.spec
    pts = select_points(cap, s.region)
    fit = dim.fit_plane(pts, s.inlier_mm, min_points=s.min_points, seed=ctx.params.seed)
    if fit is None:
        return {"points_used": 0, "problem": _too_few(len(pts), s.min_points, "no plane found"),
                "quantities": [quantity("flatness (range about best-fit plane)", None,
                                        s.flatness_mm, "mm", s.tolerance_mm)]}
    return {"points_used": fit.points_used, "normal": fit.normal.tolist(),
            "quantities": [quantity("flatness (range about best-fit plane)", fit.flatness_mm,
                                    s.flatness_mm, "mm", s.tolerance_mm),
                           quantity("RMS distance to the plane", fit.rms_mm, None, "mm", None)]}


def _checkerboard(obj, cap, ctx) -> dict:
    import cv2

    from ..core import dimensions as dim
    from .objects import tolerance_for
    s = obj.spec
    tol = tolerance_for(s, s.square_mm)
    greys = {}
    for side in ("left", "right"):
        g = cv2.cvtColor(cap.image(side), cv2.COLOR_BGR2GRAY)
        if s.region is not None and side == "left":
            g = np.where(region_mask(s.region, cap.geometry.image_size), g, 128).astype(np.uint8)
        greys[side] = g
    left, why = dim.detect_board(greys["left"], s.inner_corners)
    fail = {"points_used": 0, "quantities": [quantity("square size (mean)", None, s.square_mm,
                                                      "mm", tol)]}
    if left is None:
        return {**fail, "problem": f"{s.inner_corners[0]}x{s.inner_corners[1]} board in the "
                f"rectified left image: {why}; check inner_corners and region"}
    g = cap.geometry
    if s.method == "right":
        right, why = dim.detect_board(greys["right"], s.inner_corners)
        if right is None:
            return {**fail, "problem": f"board in the rectified right image: {why}; use "
                    "method: disparity"}
        right = dim.pair_board_corners(left, right)
        disp = left[..., 0] - right[..., 0]
        rows_dy = float(np.abs(left[..., 1] - right[..., 1]).mean())
        v = (left[..., 1] + right[..., 1]) / 2
    else:
        d = cap.disparity.astype(np.float32)
        disp = cv2.remap(np.where(np.isfinite(d), d, np.nan).astype(np.float32),
                         left[..., 0].astype(np.float32), left[..., 1].astype(np.float32),
                         cv2.INTER_LINEAR, borderValue=np.nan)
        rows_dy, v = None, left[..., 1]
    pts = dim.triangulate_rectified(left[..., 0], v, disp, g)
    sp = dim.board_spacing(pts)
    n = int(np.isfinite(pts).all(axis=2).sum())
    out = {"points_used": n, "method": s.method,
           "quantities": [quantity("square size (mean)", sp.mean_mm, s.square_mm, "mm", tol),
                          quantity("square size (std)", sp.std_mm, None, "mm", None)]}
    if rows_dy is not None:
        out["corner_row_difference_px"] = rows_dy
    if n < s.min_points:
        out["problem"] = f"only {n} corners triangulated"
    return out


def _distance(obj, cap, ctx) -> dict:
    from ..core import dimensions as dim
    from ..core.triangulate import to_frame
    from .objects import tolerance_for
    s = obj.spec
    g = cap.geometry
    pts, counts = [], []
    for u, v in s.points_px:
        p, n = dim.point_at_pixel(cap.disparity, g, u, v, s.window_px)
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


def _load_reference(obj, cap, ctx):
    """(vertices, faces or None) of the reference, in the rig frame."""
    from ..io import mesh_io
    ref = obj.spec.reference
    if ref == "truth":
        if "synth" not in ctx.inputs:
            raise ConfigError("reference 'truth' needs a synthetic capture", path=str(
                ctx.project.path), line=obj.line, fix="give a reference mesh file")
        name = cap.reference if getattr(cap, "fused", False) else cap.name
        path = ctx.inputs["synth"] / name / "truth" / "scene.ply"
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


def _reference(obj, cap, ctx) -> dict:
    from ..core import dimensions as dim
    s = obj.spec
    ref_v, ref_f = _load_reference(obj, cap, ctx)

    def distances(points):
        if ref_f is not None and len(ref_f):
            return dim.signed_distances_to_mesh(points, ref_v, ref_f, s.max_distance_mm)
        return dim.signed_distances_to_cloud(points, ref_v, s.max_distance_mm)

    pts = select_points(cap, s.region)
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
    mesh = None if getattr(cap, "fused", False) else cap.mesh()
    if mesh is not None and s.align == "none":
        vd = distances(mesh[0])
        err = np.where(vd.inliers, vd.distances, np.nan).astype(np.float32)
        (ctx.out / cap.name).mkdir(parents=True, exist_ok=True)
        name = f"{safe_name(obj.name)}.vertex_error_mm.npy"
        buf = io.BytesIO()
        np.save(buf, err)
        atomic_write_bytes(ctx.out / cap.name / name, buf.getvalue())
        out["vertex_error"] = f"{cap.name}/{name}"
    return out


def _icp(points, reference, max_distance_mm):
    """Points moved by point-to-point ICP onto the reference (open3d)."""
    import open3d as o3d
    src = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(points))
    dst = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(np.asarray(reference)))
    reg = o3d.pipelines.registration.registration_icp(src, dst, max_distance_mm, np.eye(4))
    t = np.asarray(reg.transformation)
    return points @ t[:3, :3].T + t[:3, 3]


def safe_name(name: str) -> str:
    """``name`` with characters other than letters, digits, - and _ replaced by _ (file names)."""
    return "".join(c if c.isalnum() or c in "-_" else "_" for c in name)


MEASURES = {"box": _box, "sphere": _sphere, "ball_bar": _ball_bar, "plane": _plane,
            "checkerboard": _checkerboard, "distance": _distance, "reference": _reference}


def measure_object(obj, cap: _Capture, ctx) -> dict:
    """Measure one object: its record for measurements.json."""
    res = MEASURES[obj.type](obj, cap, ctx)
    checked = [q["pass"] for q in res["quantities"] if q["pass"] is not None]
    ok = None if not checked and "problem" not in res else \
        ("problem" not in res and all(checked))
    return {"name": obj.name, "type": obj.type, "capture": cap.name, "pass": ok,
            "problem": res.pop("problem", None), **res}


#: types measured on the fused model when a project fuses and the object names no capture
ON_FUSED = ("box", "sphere", "ball_bar", "plane", "reference")


def _record(obj, cap, ctx) -> dict:
    rec = measure_object(obj, cap, ctx)
    if rec["problem"]:
        ctx.warn(f"{obj.name}: {rec['problem']}")
    for q in rec["quantities"]:
        if q["measured"] is not None and q["true"] is not None:
            ctx.metric(f"{obj.name}: {q['quantity']}", round(q["measured"], 4))
    return rec


def run(ctx) -> None:
    from ..io.atomic import atomic_write_json

    project = ctx.project
    caps = {c.name: c for c in project.captures}
    loaded: dict[str, _Capture] = {}
    results = []
    fused = _Fused(ctx) if "fuse" in ctx.inputs else None
    for obj in ctx.progress(project.objects, desc="measure"):
        if fused is not None and obj.spec.capture is None and obj.type in ON_FUSED:
            region = obj.spec.region
            if region is not None and region.in_image:
                raise ConfigError(f"object {obj.name!r}: an image region ({region.kind}) has no "
                                  "meaning on the fused model", path=str(project.path),
                                  line=obj.line, fix="give region: {box_mm: ...} in the "
                                  "reference capture's camera frame, or capture: NAME")
            results.append(_record(obj, fused, ctx))
            continue
        cname = obj.spec.capture or project.captures[0].name
        if cname not in caps:
            raise ConfigError(f"object {obj.name!r}: unknown capture {cname!r}",
                              path=str(project.path), line=obj.line,
                              fix="use one of " + ", ".join(caps))
        cap = loaded.setdefault(cname, _Capture(ctx, cname))
        results.append(_record(obj, cap, ctx))
    failed = [r["name"] for r in results if r["pass"] is False]
    atomic_write_json(ctx.out / "measurements.json", results)
    ctx.metric("objects", len(results))
    ctx.metric("checks_failed", len(failed))
    if failed:
        ctx.warn("out of tolerance: " + ", ".join(failed))


SPEC = StageSpec(
    name="measure",
    version="4",
    run=run,
    params=MeasureParams,
    inputs=("triangulate", "rectify", "planefill|match", "mesh?", "fuse?", "synth?"),
    files=_files,
    libraries=("numpy", "opencv-contrib-python-headless", "open3d", "scipy"),
    applies=lambda project: bool(project.objects),
    description="dimension checks against the measured objects (VDI/VDE 2634-style)",
)
