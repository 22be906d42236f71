"""Robust geometric fits for checking a model against measured dimensions (VDI/VDE 2634-style).

Every fit runs RANSAC on minimal samples, then least squares on the inliers, and reports how many
points it used. Points are ``(N, 3)`` float arrays in mm. Pure functions: no files, no YAML.

Quantities (ALGORITHMS.md section 6):

* sphere: probing error size = fitted minus true diameter; probing error form = range
  (max - min) of the radial residuals of the points used.
* ball bar: sphere-spacing error = distance of the two fitted centres minus the true distance.
* plane: flatness = range of the signed distances to the best-fit plane.
* box: three edge lengths from the visible faces (2 or 3) of an oriented box.
* checkerboard: mean and spread of neighbouring-corner distances.
* reference: signed distances from model points to a reference mesh or cloud.

Range statistics are taken after dropping the ``RANGE_EXCLUDE`` most extreme fraction of the
residuals, in the spirit of the guideline's allowance for excluding a small share of outliers.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

RANGE_EXCLUDE = 0.003   # share of the most extreme residuals left out of range statistics
_MAX_SCORE_POINTS = 20000  # RANSAC scores hypotheses on at most this many points (a fixed subset)


def _as_points(points) -> np.ndarray:
    pts = np.asarray(points, dtype=np.float64)
    if pts.ndim != 2 or pts.shape[1] != 3:
        raise ValueError(f"points must be (N, 3), got {pts.shape}")
    return pts[np.all(np.isfinite(pts), axis=1)]


def robust_range(residuals: np.ndarray, exclude: float = RANGE_EXCLUDE) -> float:
    """Max minus min of ``residuals`` after dropping the ``exclude`` share split over both tails."""
    r = np.asarray(residuals, dtype=np.float64)
    if r.size == 0:
        return float("nan")
    lo, hi = np.quantile(r, [exclude / 2, 1 - exclude / 2])
    return float(hi - lo)


def adaptive_threshold(residuals: np.ndarray, inlier_mm: float, *, k: float = 2.5,
                       widen: float = 5.0) -> float:
    """Inlier distance matched to the noise: ``k`` robust sigmas, within [inlier_mm, widen x].

    Sigma is 1.4826 x the median absolute residual of the points within ``widen x inlier_mm``
    of the model, so noisy models keep their points and clean ones keep a tight band.
    """
    r = np.abs(residuals[np.abs(residuals) < widen * inlier_mm])
    if r.size < 10:
        return inlier_mm
    sigma = 1.4826 * float(np.median(r))
    return float(np.clip(k * sigma, inlier_mm, widen * inlier_mm))


def _score_subset(pts: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    if len(pts) <= _MAX_SCORE_POINTS:
        return pts
    return pts[rng.choice(len(pts), _MAX_SCORE_POINTS, replace=False)]


# --------------------------------------------------------------------------------------- plane

@dataclass(frozen=True)
class PlaneFit:
    """Plane ``normal . x = offset`` (unit normal); ``inliers`` indexes the input points."""

    normal: np.ndarray
    offset: float
    inliers: np.ndarray  # bool mask over the input points
    residuals: np.ndarray  # signed distances of the inliers, mm
    threshold_mm: float = 0.0  # the inlier distance used (see adaptive_threshold)

    @property
    def points_used(self) -> int:
        return int(self.inliers.sum())

    @property
    def flatness_mm(self) -> float:
        return robust_range(self.residuals)

    @property
    def rms_mm(self) -> float:
        return float(np.sqrt(np.mean(self.residuals ** 2)))


def plane_lsq(pts: np.ndarray) -> tuple[np.ndarray, float]:
    """Least-squares plane (orthogonal distances): unit normal and offset."""
    c = pts.mean(axis=0)
    _, _, vt = np.linalg.svd(pts - c, full_matrices=False)
    n = vt[2]
    return n, float(n @ c)


def fit_plane(points, inlier_mm: float, *, iterations: int = 300, seed: int = 0,
              min_points: int = 3, adapt: bool = True) -> PlaneFit | None:
    """RANSAC plane, then least squares on the inliers. ``None`` if too few points.

    ``inlier_mm`` is the RANSAC band; with ``adapt`` the least-squares refits widen it to the
    noise (:func:`adaptive_threshold`).
    """
    pts = _as_points(points)
    if len(pts) < max(3, min_points):
        return None
    rng = np.random.default_rng(seed)
    sub = _score_subset(pts, rng)
    idx = rng.integers(0, len(pts), size=(iterations, 3))
    a, b, c = pts[idx[:, 0]], pts[idx[:, 1]], pts[idx[:, 2]]
    n = np.cross(b - a, c - a)
    norm = np.linalg.norm(n, axis=1)
    ok = norm > 1e-9
    if not ok.any():
        return None
    n = n[ok] / norm[ok, None]
    d = np.einsum("ij,ij->i", n, a[ok])
    counts = (np.abs(sub @ n.T - d) < inlier_mm).sum(axis=0)
    best = int(np.argmax(counts))
    normal, offset = n[best], d[best]
    thr = inlier_mm
    for it in range(3):
        res = pts @ normal - offset
        if it == 1 and adapt:
            thr = adaptive_threshold(res, inlier_mm)
        inl = np.abs(res) < thr
        if inl.sum() < max(3, min_points):
            return None
        normal, offset = plane_lsq(pts[inl])
    res = pts @ normal - offset
    inl = np.abs(res) < thr
    return PlaneFit(normal, offset, inl, res[inl], thr)


# -------------------------------------------------------------------------------------- sphere

@dataclass(frozen=True)
class SphereFit:
    centre: np.ndarray
    radius: float
    inliers: np.ndarray     # bool mask over the input points
    residuals: np.ndarray   # radial residuals |p - c| - r of the inliers, mm
    threshold_mm: float = 0.0  # the inlier distance used (see adaptive_threshold)

    @property
    def diameter_mm(self) -> float:
        return 2.0 * self.radius

    @property
    def points_used(self) -> int:
        return int(self.inliers.sum())

    @property
    def form_mm(self) -> float:
        """Probing error form: range of the radial residuals."""
        return robust_range(self.residuals)


def _sphere_algebraic(pts: np.ndarray) -> tuple[np.ndarray, float]:
    a = np.c_[2 * pts, np.ones(len(pts))]
    sol, *_ = np.linalg.lstsq(a, (pts ** 2).sum(axis=1), rcond=None)
    c = sol[:3]
    return c, float(np.sqrt(max(sol[3] + c @ c, 0.0)))


def sphere_lsq(pts: np.ndarray, centre=None, radius=None, iterations: int = 20):
    """Geometric least-squares sphere (Gauss-Newton on ``|p - c| - r``)."""
    if centre is None:
        centre, radius = _sphere_algebraic(pts)
    c, r = np.asarray(centre, dtype=np.float64), float(radius)
    for _ in range(iterations):
        v = pts - c
        dist = np.linalg.norm(v, axis=1)
        dist = np.maximum(dist, 1e-12)
        res = dist - r
        jac = np.c_[-v / dist[:, None], -np.ones(len(pts))]
        step, *_ = np.linalg.lstsq(jac, -res, rcond=None)
        c, r = c + step[:3], r + step[3]
        if np.abs(step).max() < 1e-9:
            break
    return c, abs(r)


def incidence_deg(points: np.ndarray, centre: np.ndarray, eye=np.zeros(3)) -> np.ndarray:
    """Angle between each point's sphere normal and its line of sight to ``eye``, degrees."""
    n = points - centre
    v = eye - points
    cos = np.einsum("ij,ij->i", n, v) / (np.linalg.norm(n, axis=1) * np.linalg.norm(v, axis=1))
    return np.degrees(np.arccos(np.clip(cos, -1.0, 1.0)))


def _sphere_samples(pts: np.ndarray, k: int, radius_range, rng) -> np.ndarray:
    """(k, 4) indices of minimal samples. With a known radius range, the three partners of each
    random seed point are drawn from within one diameter of it, so a small sphere in a cluttered
    region still gets all-inlier samples."""
    if radius_range is None:
        return rng.integers(0, len(pts), size=(k, 4))
    from scipy.spatial import cKDTree

    seeds = rng.integers(0, len(pts), size=k)
    near = cKDTree(pts).query_ball_point(pts[seeds], 2.0 * radius_range[1])
    out = np.empty((k, 4), np.int64)
    for j, (s0, nb) in enumerate(zip(seeds, near)):
        out[j, 0] = s0
        out[j, 1:] = rng.choice(nb, 3, replace=len(nb) < 3)
    return out


def fit_sphere(points, inlier_mm: float, *, radius_range: tuple[float, float] | None = None,
               max_incidence_deg: float | None = None, iterations: int = 500, seed: int = 0,
               min_points: int = 4) -> SphereFit | None:
    """RANSAC sphere (4-point samples, optional radius bounds), then geometric least squares.

    The refits widen the inlier band to the noise (:func:`adaptive_threshold`) and, with
    ``max_incidence_deg``, leave out points seen at grazing incidence (camera at the origin):
    near the silhouette stereo depth is biased outwards (window fattening), so the limb would
    inflate the diameter.
    """
    pts = _as_points(points)
    if len(pts) < max(4, min_points):
        return None
    rng = np.random.default_rng(seed)
    sub = _score_subset(pts, rng)
    s = pts[_sphere_samples(pts, iterations, radius_range, rng)]   # (K, 4, 3)
    a = np.concatenate([2 * s, np.ones((iterations, 4, 1))], axis=2)
    rhs = (s ** 2).sum(axis=2)
    good = np.abs(np.linalg.det(a)) > 1e-6
    if not good.any():
        return None
    sol = np.linalg.solve(a[good], rhs[good][..., None])[..., 0]
    c = sol[:, :3]
    r2 = sol[:, 3] + (c ** 2).sum(axis=1)
    ok = r2 > 0
    c, r = c[ok], np.sqrt(r2[ok])
    if radius_range is not None:
        keep = (r >= radius_range[0]) & (r <= radius_range[1])
        c, r = c[keep], r[keep]
    if len(r) == 0:
        return None
    # score in chunks to bound memory
    counts = np.concatenate([
        (np.abs(np.linalg.norm(sub[None] - c[k:k + 64, None], axis=2) - r[k:k + 64, None])
         < inlier_mm).sum(axis=1) for k in range(0, len(r), 64)])
    best = int(np.argmax(counts))
    centre, radius = c[best], r[best]
    thr = inlier_mm

    def select(centre, radius):
        res = np.linalg.norm(pts - centre, axis=1) - radius
        inl = np.abs(res) < thr
        if max_incidence_deg is not None:
            inl &= incidence_deg(pts, centre) < max_incidence_deg
        return res, inl

    for it in range(4):
        res, inl = select(centre, radius)
        if it == 1:
            thr = adaptive_threshold(res[inl] if max_incidence_deg is not None else res,
                                     inlier_mm)
            res, inl = select(centre, radius)
        if inl.sum() < max(4, min_points):
            return None
        centre, radius = sphere_lsq(pts[inl], centre, radius)
    res, inl = select(centre, radius)
    return SphereFit(centre, radius, inl, res[inl], thr)


@dataclass(frozen=True)
class BallBarFit:
    spheres: tuple[SphereFit, SphereFit]

    @property
    def distance_mm(self) -> float:
        return float(np.linalg.norm(self.spheres[0].centre - self.spheres[1].centre))

    @property
    def points_used(self) -> int:
        return sum(s.points_used for s in self.spheres)


def fit_ball_bar(points, sphere_diameter_mm: float, inlier_mm: float, *, seed: int = 0,
                 max_incidence_deg: float | None = None, min_points: int = 4
                 ) -> BallBarFit | None:
    """Two spheres of about the nominal diameter (±15 %): fit one, remove its points, fit again."""
    pts = _as_points(points)
    r0 = sphere_diameter_mm / 2.0
    bounds = (0.85 * r0, 1.15 * r0)
    first = fit_sphere(pts, inlier_mm, radius_range=bounds, seed=seed, min_points=min_points,
                       max_incidence_deg=max_incidence_deg)
    if first is None:
        return None
    # drop everything inside (or on) the first sphere before looking for the second
    rest = pts[np.linalg.norm(pts - first.centre, axis=1) > first.radius + 2 * first.threshold_mm]
    second = fit_sphere(rest, inlier_mm, radius_range=bounds, seed=seed + 1, min_points=min_points,
                        max_incidence_deg=max_incidence_deg)
    if second is None:
        return None
    return BallBarFit((first, second))


# ----------------------------------------------------------------------------------------- box

@dataclass(frozen=True)
class BoxFit:
    """Oriented box from its visible faces.

    ``axes`` are the rows of an orthonormal frame (row ``i`` is the normal of ``faces[i]``; a
    third by cross product when only two faces are seen); ``bounds[a] = (lo, hi)`` the box's
    extent along ``axes[a]`` (mm); ``plane_end[a]`` which end (0 lo, 1 hi) is the plane of a
    visible face, -1 for none. The other ends are the box's outline.
    """

    axes: np.ndarray
    bounds: np.ndarray
    plane_end: tuple[int, int, int]
    faces: tuple[PlaneFit, ...]

    @property
    def edges_mm(self) -> np.ndarray:
        return self.bounds[:, 1] - self.bounds[:, 0]

    @property
    def centre(self) -> np.ndarray:
        return self.axes.T @ self.bounds.mean(axis=1)

    @property
    def points_used(self) -> int:
        return sum(f.points_used for f in self.faces)


def _nearest_orthonormal(m: np.ndarray) -> np.ndarray:
    """Closest orthonormal rows to the rows of ``m`` (normals' signs are free, so no reflection
    fix-up is needed: a left-handed frame measures the same extents)."""
    u, _, vt = np.linalg.svd(m)
    return u @ vt


def _interval(x: np.ndarray, q: float = 0.01) -> tuple[float, float]:
    """Support [lo, hi] of roughly uniform samples ``x``, from inner quantiles (outlier-robust).

    For samples uniform on [lo, hi], the q and 1-q quantiles sit q*(hi-lo) inside the ends; the
    ends are extrapolated from them.
    """
    a, b = np.quantile(x, [q, 1 - q])
    pad = q * (b - a) / (1 - 2 * q)
    return float(a - pad), float(b + pad)


def fit_box(points, inlier_mm: float, *, min_points: int = 50, seed: int = 0,
            max_angle_deg: float = 10.0) -> BoxFit | None:
    """Edge lengths of an oriented box seen on 2 or 3 faces.

    Faces are found by sequential RANSAC; a plane counts as a face when its normal is within
    ``max_angle_deg`` of perpendicular to the faces found before. The normals are snapped to the
    nearest orthonormal frame. Along a visible face's normal the box ends at that face's plane
    (precise); the opposite end, and both ends along an axis without a visible face, come from the
    outline of the other faces' points (:func:`_interval`).
    """
    pts = _as_points(points)
    remaining = np.ones(len(pts), bool)
    faces: list[PlaneFit] = []
    cos_tol = np.sin(np.radians(max_angle_deg))
    for k in range(6):                       # a few tries to find up to 3 mutually orthogonal faces
        if len(faces) == 3 or remaining.sum() < min_points:
            break
        cand_idx = np.flatnonzero(remaining)
        # a fixed band: widened to the noise, a face would swallow its neighbours' edge strips
        fit = fit_plane(pts[cand_idx], inlier_mm, seed=seed + k, min_points=min_points,
                        adapt=False)
        if fit is None:
            break
        if all(abs(fit.normal @ f.normal) < cos_tol for f in faces):
            mask = np.zeros(len(pts), bool)
            mask[cand_idx[fit.inliers]] = True
            faces.append(PlaneFit(fit.normal, fit.offset, mask, fit.residuals, fit.threshold_mm))
        remaining[cand_idx[fit.inliers]] = False
    if len(faces) < 2:
        return None
    normals = np.array([f.normal for f in faces])
    if len(faces) == 2:
        normals = np.vstack([normals, np.cross(normals[0], normals[1])])
    axes = _nearest_orthonormal(normals)
    bounds, plane_end = np.zeros((3, 2)), [-1, -1, -1]
    face_pts = [pts[f.inliers] for f in faces]
    for a in range(3):
        others = [p @ axes[a] for i, p in enumerate(face_pts) if i != a]
        bounds[a] = _interval(np.concatenate(others))
        if a < len(faces):
            plane = float(np.median(face_pts[a] @ axes[a]))
            end = int(abs(plane - bounds[a, 1]) < abs(plane - bounds[a, 0]))
            bounds[a, end] = plane
            plane_end[a] = end
    return BoxFit(axes, bounds, tuple(plane_end), tuple(faces))


def match_edges(measured, true) -> tuple[np.ndarray, np.ndarray]:
    """Pair measured and true edge lengths by sorting both (box edges come in no fixed order)."""
    order = np.argsort(true)
    inv = np.empty(3, int)
    inv[order] = np.arange(3)
    return np.sort(np.asarray(measured, float))[inv], np.asarray(true, float)


# -------------------------------------------------------------------------------- checkerboard

@dataclass(frozen=True)
class BoardSpacing:
    mean_mm: float
    std_mm: float
    count: int          # neighbouring-corner pairs
    distances: np.ndarray


def board_spacing(corners_3d: np.ndarray) -> BoardSpacing:
    """Distances between neighbouring corners of a ``(rows, cols, 3)`` grid of 3D corners."""
    g = np.asarray(corners_3d, dtype=np.float64)
    d = np.concatenate([np.linalg.norm(np.diff(g, axis=0), axis=2).ravel(),
                        np.linalg.norm(np.diff(g, axis=1), axis=2).ravel()])
    d = d[np.isfinite(d)]
    return BoardSpacing(float(d.mean()), float(d.std(ddof=1)) if d.size > 1 else 0.0, d.size, d)


def detect_board(grey: np.ndarray, inner_corners: tuple[int, int]
                 ) -> tuple[np.ndarray | None, str | None]:
    """Inner corners ``(rows, cols, 2)`` (pixels) of a chessboard, or ``(None, reason)``.

    ``inner_corners`` is ``(cols, rows)``; detection, sub-pixel refinement and the canonical
    corner order are those of calibration (:func:`workflow.core.checkerboard.detect_corners`).
    """
    from .checkerboard import detect_corners

    cols, rows = inner_corners
    det = detect_corners(grey, (cols, rows))
    if det.corners is None:
        return None, det.reason
    return np.asarray(det.corners, np.float64).reshape(rows, cols, 2), None


def pair_board_corners(left: np.ndarray, right: np.ndarray) -> np.ndarray:
    """Right-image corners reordered to match the left ones (detectors may start at either end).

    In a rectified pair matching corners share a row, so the order with the smaller mean row
    difference wins.
    """
    flipped = right[::-1, ::-1]
    dy = lambda r: np.abs(left[..., 1] - r[..., 1]).mean()  # noqa: E731
    return right if dy(right) <= dy(flipped) else flipped


# ----------------------------------------------------------------------------- stereo geometry

def triangulate_rectified(u: np.ndarray, v: np.ndarray, disparity: np.ndarray, geom
                          ) -> np.ndarray:
    """3D points (mm, left rectified frame) from left pixels and disparities (stereo.yaml model)."""
    d = np.asarray(disparity, dtype=np.float64) + geom.doffs_px
    with np.errstate(divide="ignore", invalid="ignore"):
        z = np.where(d > 0, geom.f_px * geom.baseline_mm / d, np.nan)
    return np.stack([(np.asarray(u) - geom.cx_px) * z / geom.f_px,
                     (np.asarray(v) - geom.cy_px) * z / geom.f_px, z], axis=-1)


def point_at_pixel(disparity: np.ndarray, geom, u: float, v: float, window_px: int
                   ) -> tuple[np.ndarray, int]:
    """Median 3D point of the valid disparities in a window around left pixel (u, v), and count."""
    h, w = disparity.shape
    r = window_px // 2
    x0, x1 = int(round(u)) - r, int(round(u)) + r + 1
    y0, y1 = int(round(v)) - r, int(round(v)) + r + 1
    x0, y0, x1, y1 = max(x0, 0), max(y0, 0), min(x1, w), min(y1, h)
    if x0 >= x1 or y0 >= y1:
        return np.full(3, np.nan), 0
    ys, xs = np.mgrid[y0:y1, x0:x1]
    d = disparity[y0:y1, x0:x1]
    ok = np.isfinite(d)
    if not ok.any():
        return np.full(3, np.nan), 0
    pts = triangulate_rectified(xs[ok], ys[ok], d[ok], geom)
    return np.median(pts, axis=0), int(ok.sum())


# ---------------------------------------------------------------------------------- reference

@dataclass(frozen=True)
class SignedDistances:
    distances: np.ndarray   # per model point (nan where it is an outlier)
    inliers: np.ndarray     # bool: |d| <= max_distance

    @property
    def used(self) -> np.ndarray:
        return self.distances[self.inliers]

    def stats(self) -> dict[str, float]:
        d = self.used
        if d.size == 0:
            return dict(mean=np.nan, std=np.nan, rms=np.nan, max=np.nan)
        return dict(mean=float(d.mean()), std=float(d.std()), rms=float(np.sqrt(np.mean(d ** 2))),
                    max=float(np.abs(d).max()))


def signed_distances_to_mesh(points, vertices, triangles, max_distance_mm: float
                             ) -> SignedDistances:
    """Signed distance of each point to a triangle mesh (positive on the side the normals face)."""
    import open3d as o3d

    pts = np.asarray(points, dtype=np.float32)
    mesh = o3d.t.geometry.TriangleMesh()
    mesh.vertex.positions = o3d.core.Tensor(np.asarray(vertices, np.float32))
    mesh.triangle.indices = o3d.core.Tensor(np.asarray(triangles, np.int32))
    scene = o3d.t.geometry.RaycastingScene()
    scene.add_triangles(mesh)
    ans = scene.compute_closest_points(o3d.core.Tensor(pts))
    closest = ans["points"].numpy().astype(np.float64)
    normals = ans["primitive_normals"].numpy().astype(np.float64)
    d = np.einsum("ij,ij->i", pts - closest, normals)
    return SignedDistances(d, np.abs(d) <= max_distance_mm)


def signed_distances_to_cloud(points, reference, max_distance_mm: float, *, k: int = 12
                              ) -> SignedDistances:
    """Signed point-to-plane distance to the nearest reference point (normals from k neighbours,
    oriented towards the camera at the origin)."""
    import open3d as o3d
    from scipy.spatial import cKDTree

    ref = np.asarray(reference, dtype=np.float64)
    pc = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(ref))
    pc.estimate_normals(o3d.geometry.KDTreeSearchParamKNN(k))
    pc.orient_normals_towards_camera_location(np.zeros(3))
    normals = np.asarray(pc.normals)
    pts = np.asarray(points, dtype=np.float64)
    _, nn = cKDTree(ref).query(pts)
    d = np.einsum("ij,ij->i", pts - ref[nn], normals[nn])
    return SignedDistances(d, np.abs(d) <= max_distance_mm)
