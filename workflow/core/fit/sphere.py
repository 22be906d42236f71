"""Spheres and ball bars: RANSAC sphere fit, its fixed-point refinement, two-sphere ball bar.

* sphere: probing error size = fitted minus true diameter; probing error form = range
  (max - min) of the radial residuals of the points used.
* ball bar: sphere-spacing error = distance of the two fitted centres minus the true distance.

Points are ``(N, 3)`` float arrays in mm, the camera (where it matters) at the origin.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .robust import MAD_TO_SIGMA, as_points, ransac, robust_range

#: RANSAC minimal samples of a sphere fit (4 points each)
SPHERE_ITERATIONS = 500
#: Least-squares refits of a sphere on its inliers (one more than a plane's, as the sphere fit
#: has always done)
SPHERE_REFITS = 4

#: How far a RANSAC hypothesis's radius may be from the nominal one, as a share of it (see
#: :func:`radius_range`). The two sites use different values, each the one it has always used,
#: because either change moves a demo result (measured with the demo's points):
#:
#: * one sphere in its region (the measure stage's ``sphere``): +-50 %, a bound that only
#:   rules out hypotheses that are not the ball at all. Demo sphere (120 mm): 119.773 mm;
#:   with +-15 % it would read 120.021 mm, a change of output left to a separate decision;
#: * the two balls of a ball bar (:func:`fit_ball_bar`): +-15 %. The region also holds the bar
#:   and the floor, whose chance spheres a wide bound lets in: demo bar (300 mm, 40 mm balls)
#:   300.021 mm; with +-50 % 300.453 mm (ball A 38.75 mm instead of 39.93 mm).
SPHERE_RADIUS_SLACK = 0.5
BALL_BAR_RADIUS_SLACK = 0.15


def radius_range(diameter_mm: float, slack: float) -> tuple[float, float]:
    """RANSAC radius bounds ``(1 - slack, 1 + slack) x`` the nominal radius."""
    r = diameter_mm / 2.0
    return (1 - slack) * r, (1 + slack) * r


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


class SphereModel:
    """The sphere for :func:`~workflow.core.fit.robust.ransac`: a model is ``(centre,
    radius)``; hypotheses outside ``radius_range`` (if given) are dropped."""

    sample_size = 4
    score_chunk = 64            # (64, 20 000, 3) differences at a time

    def __init__(self, radius_range: tuple[float, float] | None = None):
        self.radius_range = radius_range

    def _samples(self, pts: np.ndarray, k: int, rng) -> np.ndarray:
        """(k, 4) indices of minimal samples. With a known radius range, the three partners of
        each random seed point are drawn from within one diameter of it, so a small sphere in a
        cluttered region still gets all-inlier samples."""
        if self.radius_range is None:
            return rng.integers(0, len(pts), size=(k, 4))
        from scipy.spatial import cKDTree

        seeds = rng.integers(0, len(pts), size=k)
        near = cKDTree(pts).query_ball_point(pts[seeds], 2.0 * self.radius_range[1])
        out = np.empty((k, 4), np.int64)
        for j, (s0, nb) in enumerate(zip(seeds, near)):
            out[j, 0] = s0
            out[j, 1:] = rng.choice(nb, 3, replace=len(nb) < 3)
        return out

    def propose(self, pts, rng, iterations):
        s = pts[self._samples(pts, iterations, rng)]   # (K, 4, 3)
        a = np.concatenate([2 * s, np.ones((iterations, 4, 1))], axis=2)
        rhs = (s ** 2).sum(axis=2)
        good = np.abs(np.linalg.det(a)) > 1e-6      # coplanar samples fix no sphere
        if not good.any():
            return None
        sol = np.linalg.solve(a[good], rhs[good][..., None])[..., 0]
        c = sol[:, :3]
        r2 = sol[:, 3] + (c ** 2).sum(axis=1)
        ok = r2 > 0
        c, r = c[ok], np.sqrt(r2[ok])
        if self.radius_range is not None:
            keep = (r >= self.radius_range[0]) & (r <= self.radius_range[1])
            c, r = c[keep], r[keep]
        return c, r

    def distances(self, pts, hypotheses):
        c, r = hypotheses
        return np.linalg.norm(pts[None] - c[:, None], axis=2) - r[:, None]

    def residuals(self, pts, model):
        centre, radius = model
        return np.linalg.norm(pts - centre, axis=1) - radius

    def refit(self, pts, model):
        return sphere_lsq(pts, *model)


def fit_sphere(points, inlier_mm: float, *, radius_range: tuple[float, float] | None = None,
               max_incidence_deg: float | None = None, iterations: int = SPHERE_ITERATIONS,
               seed: int = 0, min_points: int = 4) -> SphereFit | None:
    """RANSAC sphere (4-point samples, optional radius bounds), then geometric least squares.

    The refits widen the inlier band to the noise (:func:`~.robust.adaptive_threshold`) and,
    with ``max_incidence_deg``, leave out points seen at grazing incidence (camera at the
    origin): near the silhouette stereo depth is biased outwards (window fattening), so the
    limb would inflate the diameter.
    """
    pts = as_points(points)
    keep = None
    if max_incidence_deg is not None:
        def keep(model):
            return incidence_deg(pts, model[0]) < max_incidence_deg
    found = ransac(pts, SphereModel(radius_range), inlier_mm, iterations=iterations, seed=seed,
                   min_points=min_points, refits=SPHERE_REFITS, keep=keep)
    if found is None:
        return None
    (centre, radius), res, inl = found.model, found.residuals, found.inliers
    return SphereFit(centre, radius, inl, res[inl], found.threshold_mm)


def refine_sphere(points, fit: SphereFit, *, k: float = 3.0, iterations: int = 10) -> SphereFit:
    """``fit`` refitted to its fixed point: least squares on the points within ``k`` robust
    sigmas (:data:`~.robust.MAD_TO_SIGMA` x median |radial residual| of the current inliers)
    of the sphere, repeated.

    RANSAC's pick and the adaptive band of :func:`fit_sphere` vary with the seed; on a rough
    fused surface (form ~3 mm) that moved the turntable sphere's diameter by 0.26 mm over three
    seeds. Started from any of them, the iteration ends at the same sphere.
    """
    pts = as_points(points)
    c, r, inl = fit.centre, fit.radius, fit.inliers
    for _ in range(iterations):
        res = np.linalg.norm(pts - c, axis=1) - r
        thr = k * MAD_TO_SIGMA * float(np.median(np.abs(res[inl])))
        new = np.abs(res) < thr
        if new.sum() < 4:
            break
        c, r = sphere_lsq(pts[new], c, r)
        if np.array_equal(new, inl):
            break
        inl = new
    res = np.linalg.norm(pts - c, axis=1) - r
    return SphereFit(c, r, inl, res[inl], thr)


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
                 max_incidence_deg: float | None = None, min_points: int = 4,
                 radius_slack: float = BALL_BAR_RADIUS_SLACK) -> BallBarFit | None:
    """Two spheres of about the nominal diameter (``radius_slack``, see
    :data:`SPHERE_RADIUS_SLACK`): fit one, remove its points, fit again."""
    pts = as_points(points)
    bounds = radius_range(sphere_diameter_mm, radius_slack)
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
