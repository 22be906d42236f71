"""Boxes on a complete (closed, fused) model: every face, or the surface the box stands on.

:func:`fit_closed_box` measures the three edge lengths from area-uniform surface samples with
their normals (:func:`workflow.core.sampling.sample_surface`); see its docstring and
docs/measure.md ("On the fused model").
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..sampling import smooth_normals
from .box import _interval, _OrientedBox, _snap_axes
from .robust import MAD_TO_SIGMA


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
        keep = np.abs(r) < 3 * MAD_TO_SIGMA * np.median(np.abs(r[keep])) + 1e-9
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
    normals (:func:`~workflow.core.sampling.sample_surface`); the selections below use the
    normals averaged over 32 neighbours (:func:`~workflow.core.sampling.smooth_normals`). The
    axes start from the dominant normal directions (:func:`dominant_axes`; a floor is parallel
    to the top, so it gives the same axis). Then, ``iterations`` times, for each axis and each
    outward direction:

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

