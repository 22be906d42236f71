"""What the plane fill (:func:`workflow.core.mondrian.fill`, variant ``trusted``) trusts.

Pieces used by the default variant of the fill (docs/planefill.md, "Trusted fill"):

* :func:`noise_sigma`: the camera noise of a view (grey levels), so that "textured" means
  "varies more than the noise does" rather than a fixed grey-level threshold;
* :func:`weighted_plane`: a plane through matches weighted by the matcher's confidence (RANSAC on
  triples scored by the summed confidence of the inliers, then iteratively reweighted least
  squares with Tukey weights);
* :func:`bounded_planes`: each plane is only valid over the disparities its own support spans
  (plus a margin), so a plane is never extrapolated beyond the segment that supports it;

All functions are pure (numpy/OpenCV, no files).
"""

from __future__ import annotations

import cv2
import numpy as np

# Immerkaer's noise operator: the difference of two Laplacians; on a smooth image it cancels,
# on white noise of std sigma its output has std 6 sigma
_NOISE_KERNEL = np.array([[1, -2, 1], [-2, 4, -2], [1, -2, 1]], np.float32)


#: the 20 % quantile of the 8x8-block RMS of white Gaussian noise, relative to its RMS (measured
#: on pure noise of sigma 1, 2 and 5 grey levels: 0.86 each)
_QUANTILE_BIAS = 0.86


def noise_sigma(img: np.ndarray, block_px: int = 8, quantile: float = 0.2) -> float:
    """Robust camera-noise estimate (grey levels, std) of a BGR or grey uint8 image.

    Immerkaer's operator cancels smooth shading; on white noise of std sigma its response has std
    ``6 sigma``. The response's RMS is taken per ``block_px`` square block and the ``quantile``
    of the blocks divided by 6: edges and texture raise the RMS of the blocks they cross, so a low
    quantile reads the noise wherever at least that share of the view is smooth (walls, floors,
    sky), and overestimates it (texture thresholds then err on the safe side) only in views that
    are textured everywhere. Tested against a known sigma in tests/test_fill_trust.py.
    """
    g = (cv2.cvtColor(img, cv2.COLOR_BGR2GRAY) if img.ndim == 3 else img).astype(np.float32)
    r = cv2.filter2D(g, -1, _NOISE_KERNEL, borderType=cv2.BORDER_REFLECT)[1:-1, 1:-1]
    h, w = (r.shape[0] // block_px) * block_px, (r.shape[1] // block_px) * block_px
    if h == 0 or w == 0:
        return float(np.sqrt(np.mean(r * r)) / 6.0)
    blocks = (r[:h, :w] ** 2).reshape(h // block_px, block_px, w // block_px, block_px)
    rms = np.sqrt(blocks.mean(axis=(1, 3)))
    return float(np.quantile(rms, quantile) / (6.0 * _QUANTILE_BIAS))


def fit_planes(Q: np.ndarray, ridge: float = 1e-3) -> np.ndarray:
    """Least-squares planes ``d = c1 x + c2 y + c3`` through each set of points ``Q`` (k x n x
    (x, y, d)) -> k x 3.

    A small ridge on the slopes (relative to the point spread) makes a single edge give a plane
    that is fronto-parallel across it instead of an undetermined one. One set's plane is
    :func:`workflow.core.mondrian.fit_plane`.
    """
    m = Q.mean(1)
    q = Q - m[:, None, :]
    sxx, sxy, syy = (q[..., 0] ** 2).sum(1), (q[..., 0] * q[..., 1]).sum(1), \
        (q[..., 1] ** 2).sum(1)
    reg = ridge * 100.0 * Q.shape[1]
    a, e = sxx + reg, syy + reg
    u, v = (q[..., 0] * q[..., 2]).sum(1), (q[..., 1] * q[..., 2]).sum(1)
    det = a * e - sxy * sxy
    c1, c2 = (e * u - sxy * v) / det, (a * v - sxy * u) / det
    return np.stack([c1, c2, m[:, 2] - c1 * m[:, 0] - c2 * m[:, 1]], 1)


def weighted_plane(P: np.ndarray, w: np.ndarray, rng: np.random.Generator, *,
                   tol_px: float = 1.0, iters: int = 64, irls: int = 3):
    """Robust plane through points ``P`` (n x 3: x, y, d) with weights ``w`` (confidence).

    RANSAC on ``iters`` random triples, each scored by the summed weight of the points within
    ``tol_px``; then ``irls`` rounds of weighted least squares with weight ``w * tukey(r / (2
    tol_px))`` (points more than twice the tolerance away get weight 0).

    Returns ``(plane, inlier_share, inliers)``: the share is weighted (sum of inlier weights over
    the sum of all weights), ``inliers`` a bool mask over ``P``.
    """
    return plane_fit(P, w, *plane_draws(P, rng, iters=iters), tol_px=tol_px, irls=irls)


def plane_draws(P: np.ndarray, rng: np.random.Generator, *, iters: int = 64):
    """The random part of :func:`weighted_plane`: ``(cand, sub)``, the candidate planes of
    ``iters`` random triples and the points that score them (None: all). Drawn in the order of the
    segments, so that :func:`plane_fit` of many segments may run in any order or thread."""
    from .fill_kernels import ransac_candidates

    n = len(P)
    cand = ransac_candidates(np.ascontiguousarray(P, np.float64),
                             rng.integers(0, n, size=(iters, 3)))
    sub = None if not len(cand) or n <= 1500 else rng.choice(n, 1500, replace=False)
    return cand, sub


def plane_fit(P: np.ndarray, w: np.ndarray, cand: np.ndarray, sub: np.ndarray, *,
              tol_px: float = 1.0, irls: int = 3):
    """The rest of :func:`weighted_plane` after :func:`plane_draws` (no random numbers; the
    compiled kernel releases the GIL): ``(plane, inlier_share, inliers)``."""
    from .fill_kernels import weighted_plane_fit

    n = len(P)
    P = np.ascontiguousarray(P, np.float64)
    w = np.ascontiguousarray(w, np.float64)
    sub = np.arange(n) if sub is None else sub
    ok, c, share, inl = weighted_plane_fit(P, w, cand, sub, float(tol_px), int(irls))
    if not ok:
        return np.full(3, np.nan), 0.0, np.zeros(n, bool)
    return c, float(share), inl


def window_fits(pts, wts, bounds, draws: dict, tol_px: float):
    """``(segment, plane, share, span)`` for the segments of ``draws`` (their
    :func:`plane_draws`), in their order: :func:`plane_fit` of the points ``pts[bounds[s]:
    bounds[s + 1]]`` and, where at least 3 are inliers, the :func:`support_span` of those (else
    None). One compiled call per half of the points fits them, in two threads
    (``fill_kernels.window_fits_batch``, without the GIL; the random draws are made, so the
    order of the fits changes nothing; tests/test_fill_kernels.py checks it against
    :func:`plane_fit` one segment at a time)."""
    from .fill_kernels import window_fits_batch

    items = list(draws.items())
    if not items:
        return []
    seg = np.array([s for s, _ in items], np.int64)
    starts, ends = np.asarray(bounds)[seg], np.asarray(bounds)[seg + 1]
    cands = [np.asarray(c, np.float64).reshape(-1, 3) for _, (c, _) in items]
    subs = [np.arange(e - b) if sub is None else np.asarray(sub)
            for (_, (_, sub)), b, e in zip(items, starts, ends)]
    cand_at = np.concatenate([[0], np.cumsum([len(c) for c in cands])]).astype(np.int64)
    sub_at = np.concatenate([[0], np.cumsum([len(x) for x in subs])]).astype(np.int64)
    args = (np.ascontiguousarray(pts, np.float64), np.ascontiguousarray(wts, np.float64))
    flat = (np.concatenate(cands), np.concatenate(subs).astype(np.int64))
    starts, ends = starts.astype(np.int64), ends.astype(np.int64)

    def fit(a, b):
        return window_fits_batch(*args, starts[a:b], ends[a:b], flat[0], cand_at[a:b + 1],
                                 flat[1], sub_at[a:b + 1], float(tol_px), 3)

    if len(items) < 64:
        parts = [fit(0, len(items))]
    else:   # two threads fit halves of the points (the kernel releases the GIL)
        from concurrent.futures import ThreadPoolExecutor

        sizes = np.cumsum(ends - starts)
        half = int(np.searchsorted(sizes, sizes[-1] / 2))
        with ThreadPoolExecutor(1) as pool:
            second = pool.submit(fit, half, len(items))
            parts = [fit(0, half), second.result()]
    ok, planes, share, n_in, lo, hi = (np.concatenate(x) for x in zip(*parts))
    out = []
    for k, s in enumerate(seg):
        if not ok[k]:
            out.append((int(s), np.full(3, np.nan), 0.0, None))
            continue
        span = (float(lo[k]), float(hi[k])) if n_in[k] >= 3 else None
        out.append((int(s), planes[k].copy(), float(share[k]), span))
    return out


def plane_values(c: np.ndarray, x, y):
    return c[0] * x + c[1] * y + c[2]


def support_span(c: np.ndarray, P: np.ndarray) -> tuple[float, float]:
    """The disparity range plane ``c`` takes over its support points ``P`` (x, y columns)."""
    v = plane_values(c, P[:, 0], P[:, 1])
    return float(v.min()), float(v.max())


def bounded_planes(planes: np.ndarray, labels: np.ndarray, lo: np.ndarray, hi: np.ndarray,
                   margin_px: float) -> np.ndarray:
    """Per-pixel plane disparity of each pixel's segment, clamped to ``[lo - margin, hi +
    margin]`` of that segment (NaN where the segment has no plane).

    ``lo``, ``hi`` are the per-segment spans of the plane over its support
    (:func:`support_span`); outside them the plane would be an extrapolation that nothing
    measured.
    """
    from .fill_kernels import plane_image

    return plane_image(np.ascontiguousarray(planes, np.float64), np.ascontiguousarray(labels),
                       np.asarray(lo, np.float64), np.asarray(hi, np.float64), float(margin_px))


def on_planes(E, lines: np.ndarray, c: np.ndarray, tol_px: float) -> np.ndarray:
    """Whether each of ``lines`` of the matched edges ``E`` (``mondrian.EdgeMatches``) lies on
    its row of ``c`` (planes, len(lines) x 3) within ``tol_px`` at its ends and middle (False
    for a NaN plane); tests/test_mondrian.py checks it against the test of one line at a time
    that it replaced."""
    P = E.ends[lines]                                               # n x 3 points x (x, y, d)
    v = c[:, 0, None] * P[:, :, 0] + c[:, 1, None] * P[:, :, 1] + c[:, 2, None]
    with np.errstate(invalid="ignore"):
        return np.all(np.abs(v - P[:, :, 2]) <= tol_px, axis=1) & ~np.isnan(c[:, 0])


def edge_spans(planes, wplanes, lo, hi, E, tol_px):
    """Spans ``lo, hi`` of every plane over its support: the window inliers' span for a window
    plane, the span over the endpoints of the matched edges on the plane (of any segment with
    that plane, as joined segments share one) for an edge plane; NaN where none. ``E``: the
    matched edges (``mondrian.EdgeMatches``; moved here from mondrian.py for its line limit)."""
    lo, hi = lo.copy(), hi.copy()
    is_window = np.all(planes == wplanes, axis=1)
    lo[~is_window], hi[~is_window] = np.nan, np.nan
    todo = np.flatnonzero(~np.isnan(planes[:, 0]) & ~is_window)
    if not len(todo) or not len(E):
        return lo, hi
    ends = E.ends                                                   # lines x 3 x (x, y, d)
    # the lines on each plane, found once: segments share a plane exactly where their rows are
    # equal (+ 0.0 makes -0.0 and 0.0 one value, as the comparison of rows had them; numpy's
    # unique along an axis compares values too, the sum keeps that from depending on it)
    valid = ~np.isnan(planes).any(axis=1)
    pid = np.full(len(planes), -1, np.int64)
    pid[valid] = np.unique(planes[valid] + 0.0, axis=0, return_inverse=True)[1].ravel()
    ids = np.concatenate([pid[E.la], pid[E.lb]])
    line = np.concatenate([np.arange(len(E.la))] * 2)
    use = ids >= 0
    order = np.lexsort((line[use], ids[use]))
    ids, line = ids[use][order], line[use][order]
    cut = np.searchsorted(ids, np.arange(int(pid.max()) + 2))
    for s in todo:
        c = planes[s]
        lines = np.unique(line[cut[pid[s]]:cut[pid[s] + 1]])   # ascending, as flatnonzero's
        if not len(lines):
            continue
        P = ends[lines].reshape(-1, 3)
        on = np.abs(plane_values(c, P[:, 0], P[:, 1]) - P[:, 2]) <= tol_px
        if on.any():
            v = plane_values(c, P[on, 0], P[on, 1])
            lo[s], hi[s] = float(v.min()), float(v.max())
    return lo, hi
