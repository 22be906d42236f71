"""Boxes seen from one camera: edge lengths of an oriented box from its 2 or 3 visible faces.

The faces are found by sequential RANSAC planes (:func:`~.plane.fit_plane`), refitted on the
points nearest to each, and snapped to an orthonormal frame. The ends no visible face fixes come
from the outline of the face points here, and can be refined from the floor and the image by
:func:`workflow.core.outline.refine_box_outline`. Points are ``(N, 3)`` float arrays in mm.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .plane import PlaneFit, fit_plane, plane_lsq
from .robust import adaptive_threshold, as_points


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
    pts = as_points(points)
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



def match_edges(measured, true) -> tuple[np.ndarray, np.ndarray]:
    """Pair measured and true edge lengths by sorting both (box edges come in no fixed order)."""
    order = np.argsort(true)
    inv = np.empty(3, int)
    inv[order] = np.arange(3)
    return np.sort(np.asarray(measured, float))[inv], np.asarray(true, float)

