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


def without_dominant_plane(points, inlier_mm: float, *, min_share: float = 0.25,
                           seed: int = 0) -> tuple[np.ndarray, PlaneFit | None]:
    """``points`` less those of the plane they mostly lie on (the floor under a sphere).

    The plane (RANSAC band ``inlier_mm``, refits widened to the noise) is removed only when it
    holds at least ``min_share`` of the points; a sphere's own points never do (a band of a few
    mm holds a small cap of it). Floor points next to a small resting ball can pull the fit:
    on the demo ball bar (40 mm balls) with a floor biased by the matcher, 301.13 mm with the
    floor, 300.17 mm without it.
    (Not used for the 120 mm demo sphere: there the widened band cuts into the ball's lower
    half, 119.44 mm with the floor, 121.8-125.9 mm without it over three seeds.)
    """
    pts = _as_points(points)
    plane = fit_plane(pts, inlier_mm, seed=seed, min_points=3)
    if plane is None or plane.points_used < min_share * len(pts):
        return pts, None
    return pts[~plane.inliers], plane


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

class _OrientedBox:
    """Edge lengths and centre of a box from ``axes`` (rows) and ``bounds`` ((lo, hi) per
    axis, mm), for the box fits below."""

    axes: np.ndarray
    bounds: np.ndarray

    @property
    def edges_mm(self) -> np.ndarray:
        return self.bounds[:, 1] - self.bounds[:, 0]

    @property
    def centre(self) -> np.ndarray:
        return self.axes.T @ self.bounds.mean(axis=1)


@dataclass(frozen=True)
class BoxFit(_OrientedBox):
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
    def points_used(self) -> int:
        return sum(f.points_used for f in self.faces)


def _nearest_orthonormal(m: np.ndarray) -> np.ndarray:
    """Closest orthonormal rows to the rows of ``m`` (normals' signs are free, so no reflection
    fix-up is needed: a left-handed frame measures the same extents)."""
    u, _, vt = np.linalg.svd(m)
    return u @ vt


def _refit_faces(pts: np.ndarray, faces: list[PlaneFit], inlier_mm: float,
                 iterations: int = 4) -> list[PlaneFit]:
    """Face planes refitted on every point nearest to them, within a band matched to the noise.

    The RANSAC band (``inlier_mm``) separates the faces but, narrower than the matcher's noise,
    it is a slab around the chosen hypothesis that least squares hardly moves, so the plane
    depends on the random samples. Here each point belongs to its nearest face plane and each
    face is refitted on its own points within :func:`adaptive_threshold` of it.
    """
    normals = np.array([f.normal for f in faces])
    offsets = np.array([f.offset for f in faces])
    thr = np.full(len(faces), inlier_mm)
    for it in range(iterations):
        d = pts @ normals.T - offsets
        owner = np.argmin(np.abs(d), axis=1)
        for i in range(len(faces)):
            mine = owner == i
            if it == 1:
                thr[i] = adaptive_threshold(d[mine, i], inlier_mm)
            sel = mine & (np.abs(d[:, i]) < thr[i])
            if sel.sum() >= 3:
                normals[i], offsets[i] = plane_lsq(pts[sel])
    d = pts @ normals.T - offsets
    owner = np.argmin(np.abs(d), axis=1)
    out = []
    for i in range(len(faces)):
        sel = (owner == i) & (np.abs(d[:, i]) < thr[i])
        out.append(PlaneFit(normals[i], float(offsets[i]), sel, d[sel, i], float(thr[i])))
    return out


def _snap_axes(normals: np.ndarray, anchor: int) -> np.ndarray:
    """Orthonormal rows close to the face ``normals`` (2 or 3), keeping ``normals[anchor]``.

    The face with the most points keeps its own normal and the others are made perpendicular
    to it, then snapped among themselves. On the demo box the window matcher tilts the two
    slanted side faces by about 1 deg in opposite senses about the vertical while the top face
    is within 0.2 deg: snapping all three equally spread the tilt into every axis (0.46-0.63
    deg), anchored on the top the axes are within 0.21-0.29 deg of the truth.
    """
    n = normals / np.linalg.norm(normals, axis=1)[:, None]
    t = n[anchor]
    rest = np.delete(n, anchor, axis=0)
    rest = rest - np.outer(rest @ t, t)
    rest /= np.linalg.norm(rest, axis=1)[:, None]
    if len(rest) == 1:
        rest = np.vstack([rest, np.cross(t, rest[0])])
    others = _nearest_orthonormal(np.vstack([rest, t]))[:2]
    axes = np.insert(others, anchor, t, axis=0) if len(normals) == 3 else \
        np.vstack([np.insert(others[:1], anchor, t, axis=0), others[1]])
    return axes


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
    faces = _refit_faces(pts, faces, inlier_mm)
    axes = _snap_axes(np.array([f.normal for f in faces]),
                      int(np.argmax([f.points_used for f in faces])))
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


@dataclass(frozen=True)
class PinholeView:
    """The camera the points were seen from: pixel ~ ``K @ R @ x`` (camera centre at the origin)."""

    K: np.ndarray   # 3x3 intrinsics of the image the outline is searched in
    R: np.ndarray   # 3x3 rotation, points' frame -> camera frame

    def project(self, x: np.ndarray) -> np.ndarray:
        """(N, 2) pixels of (N, 3) points."""
        c = np.asarray(x, np.float64) @ (self.K @ self.R).T
        return c[:, :2] / c[:, 2:3]

    def rays(self, uv: np.ndarray) -> np.ndarray:
        """(N, 3) directions (points' frame) of the rays through (N, 2) pixels."""
        h = np.c_[np.asarray(uv, np.float64), np.ones(len(uv))]
        return h @ np.linalg.inv(self.K).T @ self.R


@dataclass(frozen=True)
class OutlineEdge:
    """A box outline edge found in the image: the fitted line and its support."""

    axis: int            # the box axis whose end it sets
    end: int             # 0 lo, 1 hi
    face: int            # the visible face (axis index) whose plane the line is back-projected on
    coordinate_mm: float  # the end's coordinate along ``axes[axis]``
    shift_px: float      # mean shift of the found line from the predicted outline (+ = outward)
    support: float       # share of the samples along the edge on the fitted line


def _face_visible(axes, bounds, a: int, e: int) -> bool:
    """Whether the face at end ``e`` of axis ``a`` faces the camera (at the origin)."""
    centre = axes.T @ bounds.mean(axis=1)
    normal = axes[a] * (1 if e else -1)
    face_centre = centre + normal * (bounds[a, e] - bounds[a].mean())
    return bool(face_centre @ normal < 0)


def _step_profile_edge(image: np.ndarray, p0, p1, outward, band_px, *, step_px=0.25,
                       half_px=1.5, spacing_px=1.0, inlier_px=0.4, max_lines=3, seed=0):
    """Straight step edge near the image segment p0-p1, searched across it within ``band_px``.

    For samples every ``spacing_px`` along the middle 80 % of the segment, the colour profile
    across it (``outward`` unit normal, offsets ``band_px = (inner, outer)`` px) gives a step
    response ``|mean(before) - mean(after)|`` over ``half_px`` on each side; the two strongest
    local maxima per sample are candidates; RANSAC then least squares fit straight lines
    ``offset = a + b t`` (t along the segment from p0, px) through them, up to ``max_lines``
    one after the other. Returns ``([(a, b, support), ...], length)``; support is the share of
    the samples on the line.
    """
    import cv2

    p0, p1, n = (np.asarray(v, np.float64) for v in (p0, p1, outward))
    length = float(np.linalg.norm(p1 - p0))
    if length < 10:
        return [], length
    d = (p1 - p0) / length
    t = np.arange(0.1 * length, 0.9 * length, spacing_px)
    w = int(round(half_px / step_px))
    s = np.arange(band_px[0] - half_px, band_px[1] + half_px + step_px / 2, step_px)
    xy = p0 + t[:, None, None] * d + s[None, :, None] * n          # (T, S, 2)
    prof = cv2.remap(image, xy[..., 0].astype(np.float32), xy[..., 1].astype(np.float32),
                     cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE).astype(np.float64)
    if prof.ndim == 2:
        prof = prof[..., None]
    cs = np.concatenate([np.zeros((len(t), 1, prof.shape[2])), np.cumsum(prof, axis=1)], axis=1)
    k = np.arange(w, len(s) - w)
    resp = np.linalg.norm((cs[:, k + w] - cs[:, k]) - (cs[:, k] - cs[:, k - w]), axis=2) / w
    sk = s[k] - step_px / 2              # the step of window pair k lies between samples k-1, k
    # local maxima with sub-sample (parabola) positions
    left, mid, right = resp[:, :-2], resp[:, 1:-1], resp[:, 2:]
    peak = (mid >= left) & (mid > right)
    denom = left - 2 * mid + right
    frac = np.where(peak & (denom < 0), 0.5 * (left - right) / np.where(denom < 0, denom, -1), 0)
    pos = sk[1:-1] + frac * step_px
    score = np.where(peak, mid, 0.0)
    top = np.argsort(-score, axis=1)[:, :2]
    rows = np.repeat(np.arange(len(t)), 2)
    cand_s = pos[rows, top.ravel()]
    cand_w = score[rows, top.ravel()]
    ok = cand_w > 0.25 * np.quantile(score.max(axis=1), 0.9)
    ct, cs_, cw = t[rows][ok], cand_s[ok], cand_w[ok]
    if len(ct) < 10:
        return [], length
    rng = np.random.default_rng(seed)
    pairs = rng.integers(0, len(ct), size=(300, 2))
    dt = ct[pairs[:, 1]] - ct[pairs[:, 0]]
    good = np.abs(dt) > 0.2 * length
    pairs, dt = pairs[good], dt[good]
    if not len(pairs):
        return [], length
    b = (cs_[pairs[:, 1]] - cs_[pairs[:, 0]]) / dt
    a = cs_[pairs[:, 0]] - b * ct[pairs[:, 0]]
    keep = np.abs(b) < 0.1                      # the outline runs within ~6 deg of the prediction
    if not keep.any():
        return [], length
    a, b = a[keep], b[keep]
    lines, free = [], np.ones(len(ct), bool)
    for _ in range(max_lines):
        inl = (np.abs(cs_[None] - (a[:, None] + b[:, None] * ct[None])) < inlier_px) & free
        best = int(np.argmax((inl * cw[None]).sum(axis=1)))
        m = inl[best]
        for _ in range(2):
            if m.sum() < 10:
                break
            bb, aa = np.polyfit(ct[m], cs_[m], 1, w=np.sqrt(cw[m]))
            m = (np.abs(cs_ - (aa + bb * ct)) < inlier_px) & free
        if m.sum() < 10:
            break
        lines.append((float(aa), float(bb), len(np.unique(ct[m])) / len(t)))
        free &= np.abs(cs_ - (aa + bb * ct)) >= 2 * inlier_px
    return lines, length


def _parallel_gap(a: np.ndarray, b: np.ndarray, b_init: np.ndarray,
                  iterations: int = 5) -> float:
    """Distance between two parallel planes fitted jointly to point sets ``a`` and ``b``.

    One normal for both (smallest eigenvector of the two scatter matrices, each weighted by
    1 / its robust residual variance), offsets through each set's centroid; ``b``'s points are
    re-selected within 3 robust sigmas of its plane every round, starting from the mask
    ``b_init``. A normal fitted to one set alone, tilted by ``e``, moves the gap by ``e`` times
    the sideways distance of the centroids (on the demo: floor ring 140 mm off the top face's
    centroid, the floor's own tilt 0.84 deg: +1.3 mm; with the joint normal: -0.1 mm).
    """
    sel = b_init.copy()

    def scatter(p):
        c = p - p.mean(axis=0)
        n, _ = plane_lsq(p)
        sig = max(1.4826 * float(np.median(np.abs(c @ n))), 1e-6)
        return c.T @ c / sig ** 2

    sa = scatter(a)
    for _ in range(iterations):
        if sel.sum() < 3:
            break
        n = np.linalg.eigh(sa + scatter(b[sel]))[1][:, 0]
        r = b @ n - np.median(b[sel] @ n)
        sel = np.abs(r) < 3 * 1.4826 * np.median(np.abs(r[sel]))
    n = np.linalg.eigh(sa + scatter(b[sel]))[1][:, 0]
    return float(abs(n @ (a.mean(axis=0) - b[sel].mean(axis=0))))


def refine_box_outline(fit: BoxFit, points, image: np.ndarray, view: PinholeView, *,
                       floor_points=None, floor_inlier_mm: float = 2.0,
                       min_floor_points: int = 200, band_px: tuple[float, float] = (-6.0, 4.0),
                       min_support: float = 0.4, max_floor_deg: float = 3.0, seed: int = 0
                       ) -> tuple[BoxFit, list[OutlineEdge], bool]:
    """Box ends that no visible face fixes, from the floor plane and the outline in the image.

    The point cloud's outline is fattened by the matcher (foreground disparity spreads onto
    the background), so an end taken from the extent of the points is too long. Here

    * the end opposite a face parallel to the plane of ``floor_points`` (within
      ``max_floor_deg``; RANSAC band ``floor_inlier_mm``) is the floor (the box stands on it):
      the height is the gap between the face and the floor fitted as two parallel planes
      (:func:`_parallel_gap`);
    * every other end whose face is turned away from the camera is found in ``image``: for
      each edge it shares with a visible, fitted face, the straight colour step next to the
      edge's projection (searched within ``band_px``, inner and outer, px) is back-projected
      onto that face's plane, and the end is the support-weighted mean of the edges found.

    Ends without a usable edge (support below ``min_support``) keep their outline value.
    ``points`` are those given to :func:`fit_box`. Returns the refined fit, the edges used,
    and whether the floor set an end.
    """
    pts = _as_points(points)
    axes, bounds = fit.axes, fit.bounds.copy()
    fitted = {a: fit.plane_end[a] for a in range(len(fit.faces))}
    used_floor = False
    floor = None
    if floor_points is not None:
        floor_points = _as_points(floor_points)
        floor = fit_plane(floor_points, floor_inlier_mm, seed=seed, min_points=min_floor_points)
    if floor is not None:
        for a, e_top in fitted.items():
            if abs(floor.normal @ axes[a]) > np.cos(np.radians(max_floor_deg)):
                bounds[a, 1 - e_top] = bounds[a, e_top] - (2 * e_top - 1) * _parallel_gap(
                    pts[fit.faces[a].inliers], floor_points, floor.inliers)
                used_floor = True
                floor_axis = a
                break
    edges: list[OutlineEdge] = []
    for a in range(3):
        for e in (0, 1):
            if fitted.get(a) == e or (used_floor and a == floor_axis) \
                    or _face_visible(axes, bounds, a, e):
                continue
            found = []
            for j, ej in fitted.items():
                if j == a or not _face_visible(axes, bounds, j, ej):
                    continue
                k = 3 - a - j
                ends = np.zeros((2, 3))
                for i in (0, 1):
                    coords = np.zeros(3)
                    coords[a], coords[j], coords[k] = bounds[a, e], bounds[j, ej], bounds[k, i]
                    ends[i] = axes.T @ coords
                p = view.project(ends)
                mid = bounds.mean(axis=1)
                mid[j] = bounds[j, ej]                   # centre of the visible face j
                inward = view.project((axes.T @ mid)[None])[0] - p.mean(axis=0)
                d = (p[1] - p[0]) / np.linalg.norm(p[1] - p[0])
                n = np.array([-d[1], d[0]])
                if n @ inward > 0:
                    n = -n
                lines, length = _step_profile_edge(image, p[0], p[1], n, band_px, seed=seed)
                lines = [ln for ln in lines if ln[2] >= min_support]
                if not lines:
                    continue
                # the outermost well-supported line: print and creases lie inside the outline
                aa, bb, support = max(lines, key=lambda ln: ln[0] + ln[1] * length / 2)
                tt = np.array([0.1, 0.9]) * length
                uv = p[0] + tt[:, None] * d + (aa + bb * tt)[:, None] * n
                ray = view.rays(uv)
                plane_c = bounds[j, ej]
                lam = plane_c / (ray @ axes[j])
                q = ray * lam[:, None]
                found.append(OutlineEdge(a, e, j, float(np.mean(q @ axes[a])),
                                         float(aa + bb * length / 2), support))
            if found:
                wts = np.array([f.support for f in found])
                bounds[a, e] = float(np.average([f.coordinate_mm for f in found], weights=wts))
                edges += found
    return BoxFit(axes, bounds, fit.plane_end, fit.faces), edges, used_floor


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


# ------------------------------------------------------------------------- complete (fused) models

def sample_surface(vertices, faces, n: int, *, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """``n`` points uniformly distributed by area over a triangle mesh, with their face normals.

    Triangles are drawn with probability proportional to their area, then a point in each by
    uniform barycentric coordinates (``(1 - sqrt(r1), sqrt(r1) (1 - r2), sqrt(r1) r2)``), so the
    samples do not depend on how finely the mesh is tessellated. Normals follow the winding
    (outward for a closed mesh wound outward). Returns ``(points (n, 3), normals (n, 3))``;
    empty arrays for a mesh without area.
    """
    v = np.asarray(vertices, np.float64)
    f = np.asarray(faces, np.int64)
    if n <= 0 or not len(f):
        return np.zeros((0, 3)), np.zeros((0, 3))
    a, b, c = v[f[:, 0]], v[f[:, 1]], v[f[:, 2]]
    cross = np.cross(b - a, c - a)
    area = np.linalg.norm(cross, axis=1)
    total = area.sum()
    if not total > 0:
        return np.zeros((0, 3)), np.zeros((0, 3))
    rng = np.random.default_rng(seed)
    tri = np.minimum(np.searchsorted(np.cumsum(area), rng.random(n) * total, side="right"),
                     len(f) - 1)
    r1, r2 = np.sqrt(rng.random(n)), rng.random(n)
    pts = ((1 - r1)[:, None] * a[tri] + (r1 * (1 - r2))[:, None] * b[tri]
           + (r1 * r2)[:, None] * c[tri])
    return pts, cross[tri] / area[tri, None]


@dataclass(frozen=True)
class ClosedBoxFit(_OrientedBox):
    """Oriented box measured on a complete (closed, fused) model.

    ``axes`` rows are the box axes, ``bounds[a] = (lo, hi)`` the extent along ``axes[a]`` (mm);
    ``support[a][e]`` says whether end ``e`` (0 lo, 1 hi) of axis ``a`` is a supporting
    surface (the box stands on it, so that face is not on the model) rather than a face;
    ``face_counts[a][e]`` how many samples set it; ``missing`` the (axis, end) pairs that
    neither a face nor a supporting surface could set (their bounds are the initial guess).
    """

    axes: np.ndarray
    bounds: np.ndarray
    support: tuple[tuple[bool, bool], ...]
    face_counts: tuple[tuple[int, int], ...]
    missing: tuple[tuple[int, int], ...]

    @property
    def points_used(self) -> int:
        return int(sum(sum(p) for p in self.face_counts))


def _facing_peak(x: np.ndarray, *, bin_mm: float = 1.0, rel: float = 0.3,
                 over_background: float = 3.0, min_count: int = 30) -> tuple[float, ...]:
    """Positions of the dense planar clusters in coordinates ``x`` (outward = larger), outermost
    first: 3-bin sums of a ``bin_mm`` histogram that are local maxima, at least ``rel`` x the
    highest and ``over_background`` x the median bin (the background of scattered samples)."""
    if len(x) < min_count:
        return ()
    edges = np.arange(x.min() - 2 * bin_mm, x.max() + 3 * bin_mm, bin_mm)
    h = np.convolve(np.histogram(x, bins=edges)[0], np.ones(3), mode="same")
    thr = max(rel * h.max(), over_background * float(np.median(h)), min_count)
    peak = (h >= thr) & (h >= np.roll(h, 1)) & (h >= np.roll(h, -1))
    centres = (edges[:-1] + edges[1:]) / 2
    return tuple(float(c) for c in centres[peak][::-1])


def _weighted_median(x: np.ndarray, w: np.ndarray) -> float:
    """Median of ``x`` with non-negative weights ``w`` (plain median if they sum to 0)."""
    if not w.sum() > 0:
        return float(np.median(x))
    o = np.argsort(x)
    c = np.cumsum(w[o])
    return float(x[o][min(np.searchsorted(c, c[-1] / 2), len(x) - 1)])


def _support_offset(q: np.ndarray, a: int, centre: np.ndarray, w: np.ndarray,
                    rounds: int = 3) -> float:
    """Height (coordinate ``a``) under the footprint centre of the plane through supporting
    samples ``q`` (box coordinates): weighted least squares ``q_a = c0 + c1 q_b + c2 q_c``,
    leaving out points beyond 3 robust sigmas. A ring median instead depends on which parts
    of the ring the region holds when the floor is slightly tilted."""
    b = np.delete(np.arange(3), a)
    x = np.c_[np.ones(len(q)), q[:, b] - centre[b]]
    keep = np.ones(len(q), bool)
    for _ in range(rounds):
        sw = np.sqrt(w[keep])
        coef = np.linalg.lstsq(x[keep] * sw[:, None], q[keep, a] * sw, rcond=None)[0]
        r = q[:, a] - x @ coef
        keep = np.abs(r) < 3 * 1.4826 * np.median(np.abs(r[keep])) + 1e-9
    return float(coef[0])


def dominant_axes(normals: np.ndarray, *, seed: int = 0, cone_deg: float = 15.0,
                 candidates: int = 1000, subset: int = 20000) -> np.ndarray:
    """Three orthonormal box axes (rows) from the dominant directions of surface normals.

    The direction (either sign) shared by most normals within ``cone_deg`` is the first axis
    (on a box on a floor: the top and the floor); the most shared direction within 10 deg of
    perpendicular to it is the second; each is refined as the principal direction of the normals
    in its cone. Random normals (rough or spurious surfaces) add the same count to every
    direction, so they do not move the maxima.
    """
    rng = np.random.default_rng(seed)
    sub = normals[rng.choice(len(normals), min(len(normals), subset), replace=False)]
    cand = sub[:candidates]
    cos_c = np.cos(np.radians(cone_deg))

    def best(c):
        d = c[int(np.argmax((np.abs(c @ sub.T) > cos_c).sum(axis=1)))]
        for _ in range(3):
            near = sub[np.abs(sub @ d) > cos_c]
            d = np.linalg.eigh(near.T @ near)[1][:, -1] if len(near) >= 3 else d
            d = d - (axes[0] @ d) * axes[0] if axes else d
            d /= np.linalg.norm(d)
        return d

    axes: list[np.ndarray] = []
    axes.append(best(cand))
    perp = cand[np.abs(cand @ axes[0]) < np.sin(np.radians(10.0))]
    perp = perp - np.outer(perp @ axes[0], axes[0])
    if not len(perp):
        perp = np.cross(axes[0], np.eye(3)[np.argmin(np.abs(axes[0]))])[None]
    axes.append(best(perp / np.linalg.norm(perp, axis=1)[:, None]))
    return np.array([axes[0], axes[1], np.cross(axes[0], axes[1])])


def _end_samples(a: int, e: int, bounds: np.ndarray, *, q, m, cos_t, band_mm, margin_mm, ring_mm,
                 min_points) -> tuple[np.ndarray | None, bool]:
    """The samples that set end ``e`` of axis ``a`` (box coordinates ``q``, smoothed normals
    ``m``): its face, else the supporting surface (see :func:`fit_closed_box`); ``(None,
    False)`` when neither has ``min_points``. Returns ``(mask, from_support)``."""
    s = 1.0 if e else -1.0
    centre, half = bounds.mean(axis=1), (bounds[:, 1] - bounds[:, 0]) / 2
    others = np.delete(np.abs(q - centre) - half, a, axis=1)   # > 0: outside along that axis
    slab = np.abs(q[:, a] - bounds[a, e]) < band_mm
    inner = slab & np.all(others < -np.minimum(margin_mm, 0.25 * np.delete(half, a)), axis=1)
    face = inner & (m[:, a] * s > cos_t)
    if face.sum() >= min_points and face.sum() >= 0.35 * inner.sum():
        return face, False
    ring = np.any(others > ring_mm[0], axis=1) & np.all(others < ring_mm[1], axis=1)
    sup = slab & ring & (m[:, a] * -s > cos_t)
    return (sup, True) if sup.sum() >= min_points else (None, False)


def fit_closed_box(points, normals, *, seed: int = 0, min_points: int = 200,
                   max_normal_deg: float = 45.0, band_mm: float = 3.0, margin_mm: float = 8.0,
                   ring_mm: tuple[float, float] = (2.0, 30.0), iterations: int = 4
                   ) -> ClosedBoxFit | None:
    """Box edge lengths on a closed model: every face, or the surface the box stands on.

    ``points``/``normals`` are samples of the model surface, uniform by area, with their face
    normals (:func:`sample_surface`); the selections below use the normals averaged over 32
    neighbours (:func:`smooth_normals`). The axes start from the dominant normal directions
    (:func:`dominant_axes`; a floor is parallel to the top, so it gives the same axis). Then,
    ``iterations`` times, for each axis and each outward direction:

    * the **face** is the samples whose normal is within ``max_normal_deg`` of that direction,
      inside the face's inner area (``margin_mm`` from its edges: the fused volume rounds the
      edges) and within ``band_mm`` of the current bound. It counts with ``min_points``
      samples holding at least 35 % of all samples in that slab (a random normal points within
      45 deg of a direction 15 % of the time). The bound is their median along the axis, each
      weighted by its projected area (the face normal's component along the axis: on a rough
      surface, uniform-by-area samples over-weight the steep flanks of bumps);
    * where no face counts (the box stands on that side), the **supporting surface**: samples
      in a ring ``ring_mm`` outside the footprint, within the band, whose normals point the
      other way (the floor faces up); the bound is the height of their plane (weighted least
      squares) under the centre of the footprint;

    and the axes are refitted from the face samples (per axis one normal for both faces; the
    axis with the most samples is kept, the others made perpendicular, as in ``_snap_axes``).
    Initial bounds: dense clusters of samples facing outwards (face candidates) or inwards
    (supporting surfaces) along each axis (:func:`_facing_peak`), each checked as above; per
    end the densest valid supporting surface inside the outermost valid face (the box stands
    on it: rough channels below a floor are no face), else that face, else any valid
    supporting surface (a face candidate inside the box, such as a channel's roof, fails the
    check).
    Returns ``None`` with fewer than ``3 * min_points`` samples.
    """
    pts, nrm = np.asarray(points, np.float64), np.asarray(normals, np.float64)
    ok = np.all(np.isfinite(pts), axis=1) & np.all(np.isfinite(nrm), axis=1)
    pts, raw = pts[ok], nrm[ok]
    if len(pts) < 3 * min_points:
        return None
    nrm = smooth_normals(pts, raw)
    axes = dominant_axes(nrm, seed=seed)
    cos_t = np.cos(np.radians(max_normal_deg))
    q, m = pts @ axes.T, nrm @ axes.T
    # candidate planes per end: dense clusters of samples facing outwards (faces, outermost
    # first) and facing inwards (supporting surfaces)
    faces_c, sup_c = {}, {}
    bounds = np.zeros((3, 2))
    for a in range(3):
        for e, s in ((0, -1.0), (1, 1.0)):
            faces_c[a, e] = [s * x for x in _facing_peak(s * q[m[:, a] * s > cos_t, a])]
            sup_c[a, e] = [-s * x for x in _facing_peak(-s * q[m[:, a] * -s > cos_t, a], rel=0.2)]
        ends = faces_c[a, 0][:1] + faces_c[a, 1][:1]
        bounds[a] = ends if len(ends) == 2 else _interval(q[:, a])
    ends = dict(q=q, m=m, cos_t=cos_t, band_mm=band_mm, margin_mm=margin_mm, ring_mm=ring_mm,
                min_points=min_points)
    gap = 2 * band_mm + margin_mm                     # clear of both faces' rounded edges
    for _ in range(2):
        for a in range(3):
            for e, s in ((0, -1.0), (1, 1.0)):
                other = bounds[a, 1 - e]

                def valid(b, want_support):
                    trial = bounds.copy()
                    trial[a, e] = b
                    k, sup = _end_samples(a, e, trial, **ends)
                    return k is not None and sup == want_support

                face = next((b for b in faces_c[a, e] if s * (b - other) > gap
                             and valid(b, False)), None)
                sups = [b for b in sup_c[a, e] if s * (b - other) > gap and valid(b, True)]
                inner = [b for b in sups if face is None or s * (face - b) > gap]
                if inner:          # the box stands on it: a "face" beyond it is not the box's
                    bounds[a, e] = max(inner, key=lambda b: np.sum(
                        np.abs(q[:, a] - b) < band_mm))
                elif face is not None:
                    bounds[a, e] = face
    support = np.zeros((3, 2), bool)
    counts = np.zeros((3, 2), int)
    for it in range(iterations + 1):
        q, m = pts @ axes.T, nrm @ axes.T
        ends.update(q=q, m=m)
        centre = bounds.mean(axis=1)
        sel = {}
        for a in range(3):
            for e, s in ((0, -1.0), (1, 1.0)):
                k, sup = _end_samples(a, e, bounds, **ends)
                if k is None:
                    continue
                sel[a, e], support[a, e] = k, sup
                counts[a, e] = int(k.sum())
                if sup:
                    bounds[a, e] = _support_offset(q[k], a, centre, w=np.abs(raw[k] @ axes[a]))
                else:
                    bounds[a, e] = _weighted_median(q[k, a], np.maximum(s * raw[k] @ axes[a], 0))
        missing = tuple((a, e) for a in range(3) for e in (0, 1) if (a, e) not in sel)
        if it == iterations:
            break
        # refit the axes from the face samples (not the supporting surface)
        normals_fit, weight = np.zeros((3, 3)), np.zeros(3)
        for a in range(3):
            sc = np.zeros((3, 3))
            for e in (0, 1):
                if (a, e) in sel and not support[a, e]:
                    p = pts[sel[a, e]]
                    c = p - p.mean(axis=0)
                    sc += c.T @ c
                    weight[a] += len(p)
            if weight[a] == 0:
                normals_fit[a] = axes[a]
                continue
            n = np.linalg.eigh(sc)[1][:, 0]
            normals_fit[a] = n if n @ axes[a] > 0 else -n
        new = _snap_axes(normals_fit, int(np.argmax(weight)))
        new *= np.sign(np.einsum("ij,ij->i", new, axes))[:, None]
        # the bounds move with the axes: re-express them about the same box centre
        c_world = axes.T @ bounds.mean(axis=1)
        bounds = bounds - bounds.mean(axis=1, keepdims=True) + (new @ c_world)[:, None]
        axes = new
    counts = np.where([[(a, e) in missing for e in (0, 1)] for a in range(3)], 0, counts)
    return ClosedBoxFit(axes, bounds, tuple(tuple(bool(x) for x in r) for r in support),
                        tuple(tuple(int(x) for x in r) for r in counts), missing)


def smooth_normals(points, normals, *, k: int = 32) -> np.ndarray:
    """Unit normals averaged over each point's ``k`` nearest neighbours (samples of a surface).

    For samples uniform by area, the mean of the face normals over a patch is the patch's
    vector area over its area: the normal of its mean plane, whatever the roughness inside it
    (the staircase of a zero level set cancels). Triangle normals of a fused mesh scatter by
    tens of degrees about the surface (and cluster on the voxel grid's axes); these do not.
    """
    from scipy.spatial import cKDTree

    pts, nrm = np.asarray(points, np.float64), np.asarray(normals, np.float64)
    if len(pts) <= 1:
        return nrm.copy()
    _, nn = cKDTree(pts).query(pts, k=min(k, len(pts)))
    s = nrm[nn].sum(axis=1)
    norm = np.linalg.norm(s, axis=1)
    return s / np.where(norm > 0, norm, 1.0)[:, None]


class OuterSurface:
    """Which surface samples of a closed mesh lie on its outside (seen from somewhere outside).

    A sample is outside when at least one of nine rays from it (along its smoothed normal and 8
    more at ``cone_deg`` around it, starting ``offset_mm`` off the surface) leaves the mesh
    without hitting it. Fused meshes hold rough closed channels below what the cameras saw
    (the turntable floor: half the samples in the box's region lay 3-76 mm below it); their
    rays hit the channel walls. (Turntable box region: samples more than 10 mm below the floor
    50 % -> 0.4 %; 77-95 % of each side face's samples kept, the side facing the sphere the
    fewest; with the normal ray alone 4 % of that face.)
    """

    def __init__(self, vertices, faces, *, cone_deg: float = 45.0, offset_mm: float = 0.75):
        import open3d as o3d

        mesh = o3d.t.geometry.TriangleMesh()
        mesh.vertex.positions = o3d.core.Tensor(np.asarray(vertices, np.float32))
        mesh.triangle.indices = o3d.core.Tensor(np.asarray(faces, np.int32))
        self._scene = o3d.t.geometry.RaycastingScene()
        self._scene.add_triangles(mesh)
        self.cone, self.offset = np.radians(cone_deg), offset_mm

    def mask(self, points, smoothed_normals) -> np.ndarray:
        """Boolean mask of the samples on the outside."""
        import open3d as o3d

        p, n = np.asarray(points, np.float64), np.asarray(smoothed_normals, np.float64)
        helper = np.where(np.abs(n[:, :1]) < 0.9, [[1.0, 0, 0]], [[0, 1.0, 0]])
        t1 = np.cross(n, helper)
        t1 /= np.linalg.norm(t1, axis=1)[:, None]
        t2 = np.cross(n, t1)
        out = np.zeros(len(p), bool)
        dirs = [n] + [np.cos(self.cone) * n + np.sin(self.cone) * (np.cos(k) * t1 + np.sin(k) * t2)
                      for k in np.arange(8) * np.pi / 4]
        for d in dirs:
            rays = np.c_[p + self.offset * d, d].astype(np.float32)
            hit = self._scene.cast_rays(o3d.core.Tensor(rays))["t_hit"].numpy()
            out |= ~np.isfinite(hit)
        return out


def refine_sphere(points, fit: SphereFit, *, k: float = 3.0, iterations: int = 10) -> SphereFit:
    """``fit`` refitted to its fixed point: least squares on the points within ``k`` robust
    sigmas (1.4826 x median |radial residual| of the current inliers) of the sphere, repeated.

    RANSAC's pick and the adaptive band of :func:`fit_sphere` vary with the seed; on a rough
    fused surface (form ~3 mm) that moved the turntable sphere's diameter by 0.26 mm over three
    seeds. Started from any of them, the iteration ends at the same sphere.
    """
    pts = _as_points(points)
    c, r, inl = fit.centre, fit.radius, fit.inliers
    for _ in range(iterations):
        res = np.linalg.norm(pts - c, axis=1) - r
        thr = k * 1.4826 * float(np.median(np.abs(res[inl])))
        new = np.abs(res) < thr
        if new.sum() < 4:
            break
        c, r = sphere_lsq(pts[new], c, r)
        if np.array_equal(new, inl):
            break
        inl = new
    res = np.linalg.norm(pts - c, axis=1) - r
    return SphereFit(c, r, inl, res[inl], thr)
