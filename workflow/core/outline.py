"""A box's outline in the image: the ends of a one-camera box fit that no visible face fixes.

The point cloud's outline is fattened by the matcher, so :func:`refine_box_outline` takes those
ends from the floor the box stands on (fitted jointly with the parallel top face) and from the
straight colour steps of the box's outline in the rectified image (:func:`_step_profile_edge`),
back-projected through the camera (:class:`PinholeView`) onto the visible faces' planes.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .fit.box import BoxFit
from .fit.plane import fit_plane, plane_lsq
from .fit.robust import MAD_TO_SIGMA, as_points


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
        sig = max(MAD_TO_SIGMA * float(np.median(np.abs(c @ n))), 1e-6)
        return c.T @ c / sig ** 2

    sa = scatter(a)
    for _ in range(iterations):
        if sel.sum() < 3:
            break
        n = np.linalg.eigh(sa + scatter(b[sel]))[1][:, 0]
        r = b @ n - np.median(b[sel] @ n)
        sel = np.abs(r) < 3 * MAD_TO_SIGMA * np.median(np.abs(r[sel]))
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
    pts = as_points(points)
    axes, bounds = fit.axes, fit.bounds.copy()
    fitted = {a: fit.plane_end[a] for a in range(len(fit.faces))}
    used_floor = False
    floor = None
    if floor_points is not None:
        floor_points = as_points(floor_points)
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

