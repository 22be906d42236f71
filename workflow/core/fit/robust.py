"""The one RANSAC harness of the geometric fits, and the robust statistics they share.

:func:`ransac` runs the loop every fit of this package uses (plane, sphere, and through them the
box faces and the ball bar's two spheres):

1. **score subset**: hypotheses are scored on at most :data:`MAX_SCORE_POINTS` points, a fixed
   random subset, so the cost does not grow with the cloud;
2. **minimal samples**: the model proposes ``iterations`` hypotheses from random minimal samples
   (3 points for a plane, 4 for a sphere), all at once;
3. **score**: the hypothesis with the most subset points within the RANSAC band ``inlier_mm``
   wins (first one on ties);
4. **inlier refits**: least squares on the points within the band, ``refits`` times; after
   :data:`ADAPT_ROUND` refits the band is widened to the noise (:func:`adaptive_threshold`).

A model kind is a small object with four methods (:class:`RobustModel`); the plane and sphere
models live beside their fits (:mod:`.plane`, :mod:`.sphere`). Points are ``(N, 3)`` float
arrays in mm. Pure functions: no files.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, Protocol

import numpy as np

#: Standard deviation per median absolute deviation of normal noise (1 / Phi^-1(3/4)): sigma is
#: estimated as ``MAD_TO_SIGMA x median |residual|`` wherever a fit needs a robust noise level.
MAD_TO_SIGMA = 1.4826

#: Share of the most extreme residuals left out of range statistics (form, flatness), in the
#: spirit of VDI/VDE 2634's allowance for excluding a small share of outliers.
RANGE_EXCLUDE = 0.003

#: RANSAC scores hypotheses on at most this many points (a fixed random subset): enough to tell
#: a 1 % better hypothesis apart, and bounded time and memory on clouds of millions of points.
MAX_SCORE_POINTS = 20000

#: The inlier band is widened to the noise after this many least-squares refits: the hypothesis
#: of a minimal sample is too rough to measure the noise about, one refit on its band is not.
ADAPT_ROUND = 1

#: Adaptive band: this many robust sigmas (2.5: a normal variable's 98.8 % two-sided quantile) ...
ADAPT_SIGMAS = 2.5
#: ... never narrower than the RANSAC band nor wider than this many times it; noise is measured
#: on the residuals within that widest band.
ADAPT_WIDEN = 5.0

#: Least-squares refits on the inliers after the RANSAC pick (fits may ask for more).
REFITS = 3


def as_points(points) -> np.ndarray:
    """``points`` as a float64 ``(N, 3)`` array without its non-finite rows (ValueError for
    another shape)."""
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


def adaptive_threshold(residuals: np.ndarray, inlier_mm: float, *, k: float = ADAPT_SIGMAS,
                       widen: float = ADAPT_WIDEN) -> float:
    """Inlier distance matched to the noise: ``k`` robust sigmas, within [inlier_mm, widen x].

    Sigma is :data:`MAD_TO_SIGMA` x the median absolute residual of the points within
    ``widen x inlier_mm`` of the model, so noisy models keep their points and clean ones keep a
    tight band.
    """
    r = np.abs(residuals[np.abs(residuals) < widen * inlier_mm])
    if r.size < 10:
        return inlier_mm
    sigma = MAD_TO_SIGMA * float(np.median(r))
    return float(np.clip(k * sigma, inlier_mm, widen * inlier_mm))


def score_subset(pts: np.ndarray, rng: np.random.Generator,
                 limit: int = MAX_SCORE_POINTS) -> np.ndarray:
    """``pts``, or ``limit`` of them drawn without replacement when there are more."""
    if len(pts) <= limit:
        return pts
    return pts[rng.choice(len(pts), limit, replace=False)]


class RobustModel(Protocol):
    """One kind of geometric model, as the harness needs it.

    A *hypothesis set* is a tuple of arrays whose rows are the hypotheses (e.g. ``(normals,
    offsets)``); a *model* is one row of each (e.g. ``(normal, offset)``).
    """

    #: points of a minimal sample (also the fewest points a fit may use)
    sample_size: int
    #: hypotheses scored at once (bounds the (chunk, points) distance array); None: all
    score_chunk: int | None

    def propose(self, points: np.ndarray, rng: np.random.Generator, iterations: int
                ) -> tuple[np.ndarray, ...] | None:
        """Hypotheses from ``iterations`` random minimal samples of ``points`` (None: none)."""

    def distances(self, points: np.ndarray, hypotheses: tuple[np.ndarray, ...]) -> np.ndarray:
        """(K, N) distances of the points to each of K hypotheses (sign free)."""

    def residuals(self, points: np.ndarray, model: tuple) -> np.ndarray:
        """(N,) signed residuals of the points about one model."""

    def refit(self, points: np.ndarray, model: tuple) -> tuple:
        """Least-squares model on ``points`` (the inliers), starting from ``model``."""


@dataclass(frozen=True)
class RansacResult:
    """What :func:`ransac` found: the model, the residuals of all points, the inlier mask, and
    the inlier distance used last (the adaptive one after :data:`ADAPT_ROUND`)."""

    model: tuple
    residuals: np.ndarray
    inliers: np.ndarray
    threshold_mm: float


def best_hypothesis(pts: np.ndarray, kind: RobustModel, inlier_mm: float, *, iterations: int,
                    rng: np.random.Generator) -> tuple | None:
    """Steps 1-3 of :func:`ransac`: the hypothesis with the most subset points within
    ``inlier_mm`` (None when the samples gave no usable hypothesis)."""
    sub = score_subset(pts, rng)
    hyp = kind.propose(pts, rng, iterations)
    if hyp is None or not len(hyp[0]):
        return None
    k = len(hyp[0])
    step = kind.score_chunk or k
    counts = np.concatenate([
        (np.abs(kind.distances(sub, tuple(h[i:i + step] for h in hyp))) < inlier_mm).sum(axis=1)
        for i in range(0, k, step)])
    best = int(np.argmax(counts))
    return tuple(h[best] for h in hyp)


def ransac(points: np.ndarray, kind: RobustModel, inlier_mm: float, *, iterations: int,
           seed: int = 0, min_points: int = 0, refits: int = REFITS, adapt: bool = True,
           keep: Callable[[tuple], np.ndarray] | None = None) -> RansacResult | None:
    """RANSAC pick, then least squares on the inliers (see the module docstring).

    ``points`` are finite ``(N, 3)`` (see :func:`as_points`). ``adapt`` widens the band to the
    noise after :data:`ADAPT_ROUND` refits. ``keep(model)`` is an extra mask of the points a
    model may use (e.g. those not seen at grazing incidence); with it, the noise is measured on
    the kept points within the band only. Returns None when fewer than ``max(sample_size,
    min_points)`` points are left at any step.
    """
    need = max(kind.sample_size, min_points)
    if len(points) < need:
        return None
    rng = np.random.default_rng(seed)
    model: Any = best_hypothesis(points, kind, inlier_mm, iterations=iterations, rng=rng)
    if model is None:
        return None
    thr = inlier_mm

    def select(model):
        res = kind.residuals(points, model)
        inl = np.abs(res) < thr
        if keep is not None:
            inl &= keep(model)
        return res, inl

    for it in range(refits):
        res, inl = select(model)
        if adapt and it == ADAPT_ROUND:
            thr = adaptive_threshold(res[inl] if keep is not None else res, inlier_mm)
            res, inl = select(model)
        if inl.sum() < need:
            return None
        model = kind.refit(points[inl], model)
    res, inl = select(model)
    return RansacResult(model, res, inl, thr)
