"""Per-point depth uncertainty and the *trusted* flag (docs/triangulation.md, "Trusted depth").

Pure functions over arrays. A point's depth ``Z = f B / (d + doffs)`` changes by
``dZ/dd = Z**2 / (f B)`` mm per px of disparity, so a disparity uncertainty ``sigma_d`` (px)
becomes the depth uncertainty::

    sigma_Z = Z**2 / (f B) * sigma_d                                              [mm]

``sigma_d`` is a 1-sigma value in the sense that 95 % of the errors lie within 1.96 sigma_d (the
Gaussian relation applied to the measured 95th percentile, because the errors have heavier tails
than a Gaussian). It has two parts, added in quadrature:

noise
    matched pixels (source 1): ``matched_sigma_px / sqrt(max(c, 0.05))`` for the matching
    confidence ``c``; plane-filled (2) ``plane_sigma_px`` (with ``fill_support``, from the
    support of the pixel's plane, :func:`fill_sigma_px`); interpolated (3)
    ``interpolated_sigma_px``. The constants were measured against Middlebury ground truth
    (docs/triangulation.md: chosen on four scenes, checked on the other three).
straddle
    a window matcher assumes one surface inside its support window; within
    ``support_radius_px`` of a depth discontinuity (4-neighbours whose disparities differ by
    more than 1 px, a disparity gradient no surface seen by both cameras reaches short of grazing
    view) the window covered two surfaces and the estimate can belong to either: half the largest
    such jump ``J`` nearby (the standard deviation of a value that is one of two ``J`` apart).

Two exceptions (docs/mesh.md, "Edges and holes"): a match of confidence >= ``edge_confidence``
(an option, off by default) gets no straddle term (a window over two surfaces does not give one clear, cheap cost minimum),
and an untrusted point enclosed by trusted points that fit one plane, and lying on it, within
the bound, takes the ring's sigma (:func:`ring_sigma_px`).

A point is *trusted* when ``sigma_Z / Z <= trusted_sigma_pct / 100``; with the 95 % convention
above, 95 % of the points at the bound lie within 2 x the bound of their true depth, those below it
closer. The point cloud keeps every point, flagged; the mesh stage leaves the untrusted out.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .options import param

#: Confidence below which a match counts as confidence 0.05 (its noise sigma is capped at
#: ``matched_sigma_px / sqrt(0.05)`` = 4.5 x, instead of growing without bound).
CONFIDENCE_FLOOR = 0.05
#: Neighbouring disparities differing by more than this (px) are a depth discontinuity.
DISCONTINUITY_PX = 1.0


@dataclass(frozen=True)
class TrustOptions:
    """The disparity uncertainty model and the trust bound (YAML ``stages.triangulate``)."""

    matched_sigma_px: float = param(0.16, "disparity uncertainty of a match of confidence 1, px "
                                    "(1 sigma, 95 % of errors within 1.96 sigma); a match of "
                                    "confidence c gets this / sqrt(max(c, 0.05))", min=0.0)
    plane_sigma_px: float = param(4.6, "disparity uncertainty of a plane-filled pixel, px (with "
                                  "fill_support: of one whose plane has no support near it)",
                                  min=0.0)
    fill_support: bool = param(False, "use planefill's plane_support.pfm (written with "
                               "stages.planefill.plane_support: true) for plane-filled "
                               "pixels (fill_base_px ...); off: every plane-filled pixel gets "
                               "plane_sigma_px. Off by default: on the checking scenes of "
                               "Middlebury the supported fills were 4-5 x worse than on the "
                               "choosing ones (docs/triangulation.md)")
    fill_base_px: float = param(0.41, "plane-filled pixel with planefill's plane_support.pfm: "
                                "disparity uncertainty next to a match on its plane, px; it "
                                "grows by fill_slope_px per px of distance from the nearest one",
                                min=0.0)
    fill_slope_px: float = param(0.063, "growth of a plane-filled pixel's uncertainty with its "
                                 "distance to the nearest match on its plane, px per px",
                                 min=0.0)
    fill_max_dist_px: float = param(8.0, "plane-filled pixels farther than this from every "
                                    "match on their plane get plane_sigma_px, px", min=0.0)
    fill_min_matches: int = param(1000, "a plane-filled pixel's plane needs at least this many "
                                  "matches on it (within the fill's plane tolerance) for the "
                                  "per-pixel uncertainty; with fewer, outside the plane's "
                                  "support span or without plane_support.pfm the pixel gets "
                                  "plane_sigma_px", min=1)
    interpolated_sigma_px: float = param(11.0, "disparity uncertainty of an interpolated "
                                         "(scanline-filled) pixel, px", min=0.0)
    support_radius_px: int = param(8, "radius of the matcher's support window, px (the default "
                                   "matcher's sub-pixel fit averages a 9 x 9 square of 9 x 7 "
                                   "census windows: 4 + 4); within it a depth discontinuity "
                                   "adds half its jump to the uncertainty", min=0, max=64)
    jump_median_px: int = param(3, "discontinuities are found on the k x k median of the "
                                "finite disparities (3 or 5; 0: on the raw map): a depth edge "
                                "between two surfaces survives the median, a single noisy pixel "
                                "more than 1 px off its neighbours does not",
                                choices=(0, 3, 5))
    edge_confidence: float | None = param(None, "a match of at least this confidence gets no "
                                          "straddle term near a depth discontinuity: its cost "
                                          "curve had one clear minimum at a low census cost, "
                                          "which a window over two surfaces at different "
                                          "disparities does not give (docs/mesh.md, \"Edges "
                                          "and holes\": 0.85 kept the bound's promise on the "
                                          "scenes it was chosen on, not on the held-out ones, "
                                          "so it is off); null: every match near a "
                                          "discontinuity gets it", min=0.0, max=1.0,
                                          nullable=True)
    ring_radius_px: int = param(16, "hole confirmation: half-size of the square window around "
                                "an untrusted point; it is trusted when the window's four "
                                "quadrants hold trusted points (ring_share), a plane (in "
                                "disparity) fits those within half the trust bound (RMS) and "
                                "the point lies within half the bound of it (docs/mesh.md, "
                                "\"Edges and holes\"); 2 x support_radius_px reaches across "
                                "the disc of distrust one discontinuity leaves; 0: off",
                                min=0, max=64)
    ring_share: float = param(0.25, "hole confirmation: least share of each window quadrant's "
                              "pixels that must be trusted (the point is enclosed, not at the "
                              "edge of a trusted region)", min=0.01, max=1.0)
    trusted_sigma_pct: float | None = param(1.0, "a point is trusted when its depth uncertainty "
                                            "sigma_Z is at most this percentage of its depth Z; "
                                            "untrusted points stay in points.ply (trusted = 0) "
                                            "and are left out of the mesh (null: all trusted)",
                                            min=0.0, nullable=True)


def depth_step_mm(z_mm, f_px: float, baseline_mm: float) -> np.ndarray:
    """Depth change of one disparity step at depth ``z_mm``: ``Z**2 / (f B)`` in mm."""
    return np.asarray(z_mm, np.float64) ** 2 / (f_px * baseline_mm)


def nearby_jump_px(disparity: np.ndarray, radius_px: int, median_px: int = 0) -> np.ndarray:
    """(H, W) largest depth discontinuity within ``radius_px`` (a disc) of each pixel, px.

    A discontinuity is a pair of 4-neighbours whose finite disparities differ by more than
    :data:`DISCONTINUITY_PX`; both pixels of the pair carry its size. 0 where none is near.
    With ``median_px`` (3 or 5) the pairs are compared on the ``median_px`` x ``median_px``
    median of the finite disparities (holes stay holes): a step between two surfaces keeps its
    size under a median, an isolated pixel off its neighbours by the matcher's noise is gone
    from the pairs; it keeps its own distance to the median (when over 1 px) for itself.
    Without it, such pixels (on a real carpet at 30-40 px of disparity, 1.5 % of the neighbour
    pairs differ by more than 1 px) each spread a disc of distrust, and the mesh gets round holes.
    """
    import cv2

    from .matching import valid_median

    d = np.asarray(disparity, np.float64)
    own = np.zeros(d.shape)
    if median_px:
        med = valid_median(d.astype(np.float32), int(median_px)).astype(np.float64)
        # a value off the median of its neighbourhood is uncertain by that much itself: the
        # median hides it from the pairs, not from its own point
        with np.errstate(invalid="ignore"):
            own = np.abs(d - med)
        own[~np.isfinite(own) | (own <= DISCONTINUITY_PX)] = 0.0
        d = med
    jump = np.zeros(d.shape)
    with np.errstate(invalid="ignore"):
        for axis in (0, 1):
            step = np.abs(np.diff(d, axis=axis))
            step[~np.isfinite(step)] = 0.0
            step[step <= DISCONTINUITY_PX] = 0.0
            lo = [slice(None)] * 2
            hi = [slice(None)] * 2
            lo[axis], hi[axis] = slice(None, -1), slice(1, None)
            jump[tuple(lo)] = np.maximum(jump[tuple(lo)], step)
            jump[tuple(hi)] = np.maximum(jump[tuple(hi)], step)
    if radius_px > 0:
        r = int(radius_px)
        yy, xx = np.mgrid[-r:r + 1, -r:r + 1]
        disc = (xx ** 2 + yy ** 2 <= r * r + r).astype(np.uint8)
        jump = cv2.dilate(jump.astype(np.float32), disc, borderType=cv2.BORDER_REPLICATE)
    return np.maximum(jump, own)


def fill_sigma_px(support, opts: TrustOptions = TrustOptions()) -> np.ndarray:
    """(N,) disparity sigma (px) of plane-filled points from their plane support (N, 3):
    distance to the nearest on-plane match of the same segment, RMS residual of the plane's
    on-plane matches (not used: it did not predict the error), their number (planefill's
    ``plane_support.pfm``): ``fill_base_px + fill_slope_px * distance``; ``plane_sigma_px``
    beyond ``fill_max_dist_px``, with fewer than ``fill_min_matches`` matches or where the
    distance is not finite (outside the plane's support span); never more than it."""
    s = np.asarray(support, np.float64).reshape(-1, 3)
    dist, n = s[:, 0], s[:, 2]
    with np.errstate(invalid="ignore"):
        ok = np.isfinite(dist) & (dist <= opts.fill_max_dist_px) & (n >= opts.fill_min_matches)
    sig = opts.fill_base_px + opts.fill_slope_px * np.where(ok, dist, 0.0)
    return np.where(ok, np.minimum(sig, opts.plane_sigma_px), opts.plane_sigma_px)


def noise_sigma_px(source: np.ndarray, confidence: np.ndarray,
                   opts: TrustOptions = TrustOptions(), plane_support=None) -> np.ndarray:
    """Per-point disparity noise sigma (px) from the source code and the matching confidence.

    Codes other than 2 (plane) and 3 (interpolated) count as matched. ``plane_support``: (N, 3)
    per point (:func:`fill_sigma_px`, used with ``opts.fill_support``); None: every plane-filled
    point gets ``plane_sigma_px``.
    """
    c = np.maximum(np.nan_to_num(np.asarray(confidence, np.float64), nan=0.0), CONFIDENCE_FLOOR)
    src = np.asarray(source)
    plane = opts.plane_sigma_px if plane_support is None or not opts.fill_support else \
        fill_sigma_px(plane_support, opts)
    return np.where(src == 2, plane,
                    np.where(src == 3, opts.interpolated_sigma_px,
                             opts.matched_sigma_px / np.sqrt(c)))


def _rect_sums(integral: np.ndarray, r0, r1, c0, c1) -> np.ndarray:
    """Sums of the image whose ``cv2.integral`` is ``integral`` over rows [r0, r1) and columns
    [c0, c1) (arrays, clipped to the image)."""
    h, w = integral.shape[0] - 1, integral.shape[1] - 1
    r0, r1 = np.clip(r0, 0, h), np.clip(r1, 0, h)
    c0, c1 = np.clip(c0, 0, w), np.clip(c1, 0, w)
    return integral[r1, c1] - integral[r0, c1] - integral[r1, c0] + integral[r0, c0]


def ring_sigma_px(disparity: np.ndarray, rc: np.ndarray, trusted: np.ndarray,
                  bound_px: np.ndarray, radius_px: int, share: float) -> np.ndarray:
    """(N,) disparity sigma (px) that the trusted points around each point give it; inf where
    they do not confirm it (docs/mesh.md, "Edges and holes").

    For each point that is not ``trusted``, the trusted points of the (2 r + 1)^2 window centred
    on it (``r = radius_px``) are fitted with a plane ``d = a + b dx + c dy`` (least squares,
    offsets from the point; a plane in space is a plane in disparity). The point is confirmed
    when (1) each of the window's four r x r quadrants has at least ``share`` of its pixels
    trusted: the trusted points enclose it (a hole, not the edge of a trusted region or of the
    image, where the plane would be extrapolated); (2) the RMS residual of the fit is at most
    half of ``bound_px``: the ring is one surface (a ring across a depth step, or a curved one,
    fails); (3) the point's own disparity is within half of ``bound_px`` of the plane's ``a``.
    Its sigma is then the two in quadrature, at most 0.71 ``bound_px``: the point is within the
    bound of the surface its ring measured. (With whole bounds instead of halves the confirmed
    points of Middlebury's choosing scenes were off by > 2 % 5.9 % of the time, against 0.7 %
    with halves: docs/mesh.md.) Trusted points get inf too
    (they need no confirmation).

    ``disparity`` (H, W) is the map the points came from, ``rc`` (N, 2) their pixels,
    ``trusted`` (N,) bool, ``bound_px`` (N,) the trust bound as a disparity (px).
    """
    import cv2

    out = np.full(len(rc), np.inf)
    r = int(radius_px)
    cand = np.flatnonzero(~trusted)
    if r <= 0 or not len(cand) or not trusted.any():
        return out
    h, w = disparity.shape
    t_img = np.zeros((h, w))
    d_img = np.zeros((h, w))
    tr = rc[trusted]
    d_t = np.asarray(disparity, np.float64)[tr[:, 0], tr[:, 1]]
    fin = np.isfinite(d_t)
    t_img[tr[fin, 0], tr[fin, 1]] = 1.0
    d_img[tr[fin, 0], tr[fin, 1]] = d_t[fin]
    yy, xx = np.mgrid[0:h, 0:w].astype(np.float64)
    ii = {k: cv2.integral(v, sdepth=cv2.CV_64F) for k, v in {
        "1": t_img, "x": t_img * xx, "y": t_img * yy, "xx": t_img * xx * xx,
        "xy": t_img * xx * yy, "yy": t_img * yy * yy, "d": d_img, "xd": d_img * xx,
        "yd": d_img * yy, "dd": d_img * d_img}.items()}
    r0, c0 = rc[cand, 0], rc[cand, 1]
    need = share * r * r
    ok = np.ones(len(cand), bool)
    for rows in ((r0 - r, r0), (r0 + 1, r0 + r + 1)):
        for cols in ((c0 - r, c0), (c0 + 1, c0 + r + 1)):
            ok &= _rect_sums(ii["1"], *rows, *cols) >= need
    cand, r0, c0 = cand[ok], r0[ok], c0[ok]
    if not len(cand):
        return out
    s = {k: _rect_sums(v, r0 - r, r0 + r + 1, c0 - r, c0 + r + 1) for k, v in ii.items()}
    x0, y0 = c0.astype(np.float64), r0.astype(np.float64)
    # moments about the point itself (dx = x - x0, dy = y - y0): well conditioned
    n = s["1"]
    sx, sy = s["x"] - x0 * n, s["y"] - y0 * n
    sxx = s["xx"] - 2 * x0 * s["x"] + x0 * x0 * n
    syy = s["yy"] - 2 * y0 * s["y"] + y0 * y0 * n
    sxy = s["xy"] - x0 * s["y"] - y0 * s["x"] + x0 * y0 * n
    sd, sxd, syd = s["d"], s["xd"] - x0 * s["d"], s["yd"] - y0 * s["d"]
    a = np.stack([np.stack([n, sx, sy], -1), np.stack([sx, sxx, sxy], -1),
                  np.stack([sy, sxy, syy], -1)], -2)
    v = np.stack([sd, sxd, syd], -1)
    good = np.abs(np.linalg.det(a)) > 1e-9 * np.maximum(n, 1.0) ** 3
    coef = np.zeros_like(v)
    coef[good] = np.linalg.solve(a[good], v[good][..., None])[..., 0]
    rms = np.sqrt(np.maximum(s["dd"] - np.sum(coef * v, -1), 0.0) / np.maximum(n - 3, 1.0))
    own = np.asarray(disparity, np.float64)[r0, c0]
    with np.errstate(invalid="ignore"):
        off = np.abs(own - coef[:, 0])
        b = bound_px[cand] / 2.0     # the plane's scatter and the point's offset, each
        conf = good & (rms <= b) & (off <= b)
    out[cand[conf]] = np.hypot(rms[conf], off[conf])
    return out


#: Why a point is trusted or not (``DepthSigma.cause``, the triangulate stage's manifest), in
#: the order the rules apply: its own uncertainty is within the bound; the ring rule confirmed
#: it; its noise part alone is over the bound as a plane-filled, an interpolated or a matched
#: point (a match of low confidence, or one where the bound, 1 % of the depth as a disparity,
#: is below the noise of even a confident match); or the noise is within but the straddle term
#: of a depth discontinuity within ``support_radius_px`` takes it over.
TRUST_CAUSES = ("trusted", "ring", "plane_fill", "interpolated", "match_noise", "depth_step")


@dataclass(frozen=True)
class DepthSigma:
    """Per-point depth uncertainty (mm) and trust flag; see the module notes."""

    sigma_z_mm: np.ndarray        # (N,) float32: noise and straddle, in quadrature
    sigma_noise_z_mm: np.ndarray  # (N,) float32: the noise part alone
    trusted: np.ndarray           # (N,) uint8: 1 when sigma_z_mm <= bound * Z
    cause: np.ndarray | None = None  # (N,) uint8: index into TRUST_CAUSES


def trust_causes(trusted_own: np.ndarray, trusted: np.ndarray, source: np.ndarray,
                 noise_over: np.ndarray) -> np.ndarray:
    """(N,) uint8 index into :data:`TRUST_CAUSES` for each point: ``trusted_own`` by its own
    sigma, ``trusted`` in the end (the ring rule added the rest), ``noise_over`` where the noise
    part alone exceeds the bound (else the straddle term did), ``source`` its source code."""
    i = TRUST_CAUSES.index
    src = np.asarray(source).reshape(-1)
    lost = np.where(src == 2, i("plane_fill"), np.where(src == 3, i("interpolated"),
                                                         i("match_noise")))
    cause = np.where(noise_over, lost, i("depth_step"))
    cause = np.where(trusted, i("ring"), cause)
    return np.where(trusted_own, i("trusted"), cause).astype(np.uint8)


def depth_sigma(z_mm: np.ndarray, pixel_rc: np.ndarray, source: np.ndarray,
                confidence: np.ndarray, disparities, geometry,
                opts: TrustOptions = TrustOptions(), plane_support=None) -> DepthSigma:
    """Depth uncertainty and trust of points at rectified pixels ``pixel_rc`` (row, col).

    Parameters
    ----------
    z_mm : (N,) depth Z in the left rectified frame.
    pixel_rc : (N, 2) int rectified left pixel of each point.
    source, confidence : (N,) per-point source code and matching confidence.
    disparities : sequence of (H, W) disparity maps (px, non-finite = none) whose
        discontinuities count (the map the points came from first, and the matcher's own where
        a fill replaced it: a fill can hide the jump the matcher's window straddled; the
        later maps count for matched and interpolated points only).
    geometry : RectifiedGeometry (``f_px``, ``baseline_mm``).
    opts : TrustOptions.
    plane_support : (H, W, 3) planefill's ``plane_support.pfm`` or None (:func:`fill_sigma_px`).
    """
    rc = np.asarray(pixel_rc, np.int64).reshape(-1, 2)
    sup = None if plane_support is None else np.asarray(plane_support)[rc[:, 0], rc[:, 1]]
    noise = noise_sigma_px(source, confidence, opts, sup)
    jump = np.zeros(len(rc))
    # a plane-filled value comes from no matching window: only the jumps of the map it is in
    # count for it (measured: next to no jump of the dense map, the matcher's own jumps leave
    # its error at 0.2-0.4 px; docs/triangulation.md)
    filled = np.asarray(source).reshape(-1) == 2
    for i, disp in enumerate(disparities):
        if disp is not None and len(rc):
            near = nearby_jump_px(disp, opts.support_radius_px, opts.jump_median_px)
            near = near[rc[:, 0], rc[:, 1]]
            jump = np.maximum(jump, near if i == 0 else np.where(filled, 0.0, near))
    if opts.edge_confidence is not None:
        # a window across two surfaces gives two cost minima and mismatches part of itself at
        # either: a match with one clear, cheap minimum was not such a window
        c = np.nan_to_num(np.asarray(confidence, np.float64).reshape(-1), nan=0.0)
        jump = np.where((np.asarray(source).reshape(-1) == 1) & (c >= opts.edge_confidence),
                        0.0, jump)
    step = depth_step_mm(z_mm, geometry.f_px, geometry.baseline_mm)
    sigma = step * np.hypot(noise, jump / 2.0)
    noise_mm = step * noise
    if opts.trusted_sigma_pct is None:
        trusted = np.ones(len(rc), bool)
        cause = np.zeros(len(rc), np.uint8)
    else:
        z = np.asarray(z_mm, np.float64)
        with np.errstate(invalid="ignore"):
            trusted = sigma <= opts.trusted_sigma_pct / 100.0 * z
            noise_over = ~(noise_mm <= opts.trusted_sigma_pct / 100.0 * z)
        trusted_own = trusted
        if opts.ring_radius_px and len(disparities) and disparities[0] is not None:
            # holes the trusted points around them confirm (ring_sigma_px): their sigma is the
            # ring's, within the bound by construction
            with np.errstate(divide="ignore", invalid="ignore"):
                bound_px = opts.trusted_sigma_pct / 100.0 * z / step
            ring = ring_sigma_px(disparities[0], rc, trusted, bound_px, opts.ring_radius_px,
                                 opts.ring_share)
            hit = np.isfinite(ring)
            sigma = np.where(hit, step * ring, sigma)
            noise_mm = np.where(hit, np.minimum(noise_mm, step * ring), noise_mm)
            trusted = trusted | hit
        cause = trust_causes(trusted_own, trusted, source, noise_over)
    return DepthSigma(sigma.astype(np.float32), noise_mm.astype(np.float32),
                      trusted.astype(np.uint8), cause)
