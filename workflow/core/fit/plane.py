"""Planes: the RANSAC plane fit, the dominant plane of a point set, the up direction of a model.

flatness = range of the signed distances to the best-fit plane (VDI/VDE 2634-style, see
:mod:`workflow.core.fit`). Points are ``(N, 3)`` float arrays in mm.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .robust import as_points, ransac, robust_range

#: RANSAC minimal samples of a plane fit (3 points each)
PLANE_ITERATIONS = 300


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


class PlaneModel:
    """The plane for :func:`~workflow.core.fit.robust.ransac`: a model is ``(normal, offset)``."""

    sample_size = 3
    score_chunk = None          # 300 hypotheses x 20 000 points fit in memory at once

    def propose(self, pts, rng, iterations):
        idx = rng.integers(0, len(pts), size=(iterations, 3))
        a, b, c = pts[idx[:, 0]], pts[idx[:, 1]], pts[idx[:, 2]]
        n = np.cross(b - a, c - a)
        norm = np.linalg.norm(n, axis=1)
        ok = norm > 1e-9                    # collinear samples span no plane
        if not ok.any():
            return None
        n = n[ok] / norm[ok, None]
        return n, np.einsum("ij,ij->i", n, a[ok])

    def distances(self, pts, hypotheses):
        n, d = hypotheses
        return (pts @ n.T - d).T

    def residuals(self, pts, model):
        normal, offset = model
        return pts @ normal - offset

    def refit(self, pts, model):
        return plane_lsq(pts)


def fit_plane(points, inlier_mm: float, *, iterations: int = PLANE_ITERATIONS, seed: int = 0,
              min_points: int = 3, adapt: bool = True) -> PlaneFit | None:
    """RANSAC plane, then least squares on the inliers. ``None`` if too few points.

    ``inlier_mm`` is the RANSAC band; with ``adapt`` the least-squares refits widen it to the
    noise (:func:`~workflow.core.fit.robust.adaptive_threshold`).
    """
    pts = as_points(points)
    found = ransac(pts, PlaneModel(), inlier_mm, iterations=iterations, seed=seed,
                   min_points=min_points, adapt=adapt)
    if found is None:
        return None
    (normal, offset), res, inl = found.model, found.residuals, found.inliers
    return PlaneFit(normal, offset, inl, res[inl], found.threshold_mm)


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
    pts = as_points(points)
    plane = fit_plane(pts, inlier_mm, seed=seed, min_points=3)
    if plane is None or plane.points_used < min_share * len(pts):
        return pts, None
    return pts[~plane.inliers], plane


#: Up direction of a model: surface samples for the floor fit, and its fixed RANSAC band, mm
#: (a turntable or floor is flat to well within 4 mm, and a band that wide holds it whole
#: where the fused surface is rough)
UP_SAMPLES, UP_BAND_MM = 20000, 4.0


def model_up(vertices: np.ndarray, faces: np.ndarray, *, seed: int = 0) -> np.ndarray:
    """Unit vertical of a fused model: the normal of the plane holding most of its surface (the
    floor or turntable; RANSAC on :data:`UP_SAMPLES` area-uniform surface samples, fixed band
    :data:`UP_BAND_MM`), turned towards the camera at the origin (the reference camera looks
    down on it). ``(0, -1, 0)`` (camera up) when no plane is found."""
    from ..sampling import sample_surface

    pts, _ = sample_surface(vertices, faces, UP_SAMPLES, seed=seed)
    plane = fit_plane(pts, UP_BAND_MM, seed=seed, adapt=False)
    up = plane.normal if plane is not None else np.array([0.0, -1.0, 0.0])
    return up if up @ (-np.median(vertices, axis=0)) > 0 else -up
