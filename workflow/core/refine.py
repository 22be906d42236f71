"""Sub-pixel refinement of a matched disparity on the rectified images (slanted Lucas-Kanade).

The matchers' sub-pixel step is a parabola through three matching costs. Two things make it
rough on smooth surfaces: the parabola is not the shape of a census or box cost near its
minimum, so its offsets are pulled towards whole pixels ("pixel locking"), and the window the
costs were summed over is fronto-parallel, so on a slanted face its pixels disagree about the
disparity. :func:`refine_disparity` re-estimates each matched pixel's disparity ``d`` from the
intensities themselves:

1. the local disparity plane ``d + g_x dx + g_y dy`` is fitted (least squares) to the matches in
   a ``plane_px`` square around the pixel that lie within ``same_surface_px`` of its disparity;
2. over a ``window_px`` square (Gaussian weights, only matched neighbours on that plane, so a
   window at a depth edge ignores the other surface) the model ``L(x) = a R(x - d(x)) + b`` with
   ``d(x)`` the slanted plane is fitted by Gauss-Newton in ``(d, a, b)``: gain ``a`` and offset
   ``b`` free (the zero-mean, gain-normalised SSD), ``R`` sampled between pixels by the cubic
   convolution kernel (Keys, a = -1/2) along the row, whose derivative gives the Jacobian;
3. a pixel keeps its input disparity when the fit has too little support, no texture along the
   row (no information about ``d``), a gain outside [0.5, 2], moves more than ``max_shift_px``
   or does not converge within ``iterations``.

``passes`` repeats 1-3 with the planes fitted to the previous pass's result (the first planes
come from the pixel-locked input). :func:`refine_matches` is the matchers' entry: with
``lk-strict`` a match that the last pass found without support or that diverged is dropped.
Both images are smoothed by the same small Gaussian first.
The inner loop is compiled with numba (``cache=True``); pure (arrays in, arrays out).
"""

from __future__ import annotations

import numpy as np

# numba through sgm_kernels, which imports it without scipy.linalg
from .refine_options import RefineOptions
from .sgm_kernels import njit, prange

#: Status codes of :func:`refine_disparity`'s ``status`` (the last pass's).
KEPT, REFINED, NO_SUPPORT, FLAT, DIVERGED = 0, 1, 2, 3, 4


@njit(cache=True, inline="always")
def _cubic(row, xr):
    """Value and derivative at ``xr`` of the cubic convolution (a = -1/2) through ``row``;
    ``1 <= xr < len(row) - 2``."""
    i = np.int64(np.floor(xr))
    t = xr - i
    p0, p1, p2, p3 = row[i - 1], row[i], row[i + 1], row[i + 2]
    c1 = 0.5 * (p2 - p0)
    c2 = p0 - 2.5 * p1 + 2.0 * p2 - 0.5 * p3
    c3 = 0.5 * (p3 - p0) + 1.5 * (p1 - p2)
    return p1 + t * (c1 + t * (c2 + t * c3)), c1 + t * (2.0 * c2 + 3.0 * t * c3)


@njit(cache=True, inline="always")
def _det3(a00, a01, a02, a11, a12, a22):
    """Determinant of the symmetric 3 x 3 matrix with upper triangle ``a``."""
    return (a00 * (a11 * a22 - a12 * a12) - a01 * (a01 * a22 - a12 * a02)
            + a02 * (a01 * a12 - a11 * a02))


@njit(cache=True, inline="always")
def _plane(disp, status, y, x, d0, r, step, same, c0, gx0, gy0, cut):
    """Least-squares plane ``disp - d0 = c + gx dx + gy dy`` through the pixels of the
    ``2 r + 1`` square around ``(y, x)`` (every ``step``-th) within ``same`` of ``d0``, only the
    :data:`REFINED` ones where ``status`` is not empty, and only those within ``cut`` of the
    plane ``(c0, gx0, gy0)``. Returns ``(n, c, gx, gy, rss)``; ``n = 0`` (and a zero plane)
    where they do not fix a plane."""
    h, w = disp.shape
    refined_only = status.shape[0] > 0
    s1 = sx = sy = sxx = sxy = syy = sd = sxd = syd = see = 0.0
    for dy in range(-r, r + 1, step):
        yy = y + dy
        if yy < 0 or yy >= h:
            continue
        for dx in range(-r, r + 1, step):
            xx = x + dx
            if xx < 0 or xx >= w or (refined_only and status[yy, xx] != REFINED):
                continue
            dn = disp[yy, xx]
            if not abs(dn - d0) <= same:      # inf / NaN fail too
                continue
            e = dn - d0
            if abs(e - (c0 + gx0 * dx + gy0 * dy)) > cut:
                continue
            s1 += 1.0
            sx += dx
            sy += dy
            sxx += dx * dx
            sxy += dx * dy
            syy += dy * dy
            sd += e
            sxd += dx * e
            syd += dy * e
            see += e * e
    det = _det3(s1, sx, sy, sxx, sxy, syy)
    if s1 < 3 or det <= 1e-6 * s1 * s1 * s1:
        return 0.0, 0.0, 0.0, 0.0, 0.0
    # Cramer's rule for (c, gx, gy); the residual sum of squares from the normal equations
    c = _det3c(sd, sxd, syd, s1, sx, sy, sxx, sxy, syy, 0) / det
    gx = _det3c(sd, sxd, syd, s1, sx, sy, sxx, sxy, syy, 1) / det
    gy = _det3c(sd, sxd, syd, s1, sx, sy, sxx, sxy, syy, 2) / det
    return s1, c, gx, gy, max(see - (c * sd + gx * sxd + gy * syd), 0.0)


@njit(cache=True, parallel=True)
def _pass(gl, gr, disp, start, todo, weights, step, rp, same, max_shift, iters, tol, min_support,
          min_info, out, status):
    h, w = gl.shape
    r = step * (weights.shape[0] // 2)      # every step-th row and column of the window
    total_w = weights.sum()
    n = weights.size
    no_status = np.empty((0, 0), np.uint8)
    for yu in prange(h):
        y = np.int64(yu)
        s_res, s_j0, s_val = np.empty(n), np.empty(n), np.empty(n)
        s_wt, s_abs = np.empty(n), np.empty(n)
        for x in range(w):
            if not todo[y, x]:
                continue
            d0 = disp[y, x]
            out[y, x] = d0
            status[y, x] = KEPT
            if not np.isfinite(d0):
                continue
            # 1. the local plane: least squares over same-surface matches
            s1, c, gx, gy, _rss = _plane(disp, no_status, y, x, d0, rp, step, same, 0.0, 0.0,
                                         0.0, np.inf)
            if s1 < 6 or abs(gx) > 1.0 or abs(gy) > 1.0:   # steeper than 45 deg in disparity
                c, gx, gy = 0.0, 0.0, 0.0
            centre = d0 + c
            # 2. Gauss-Newton on (d, a, b); d is the disparity at the centre pixel
            dc = d0
            a = 1.0
            b = 0.0
            code = DIVERGED
            cut = 0.0
            for it in range(iters):
                m = 0
                wsum = 0.0
                for dy in range(-r, r + 1, step):
                    yy = y + dy
                    if yy < 0 or yy >= h:
                        continue
                    grow = gr[yy]
                    for dx in range(-r, r + 1, step):
                        xx = x + dx
                        if xx < 0 or xx >= w:
                            continue
                        if not abs(disp[yy, xx] - (centre + gx * dx + gy * dy)) <= same:
                            continue
                        xr = xx - (dc + gx * dx + gy * dy)
                        if xr < 1.0 or xr >= w - 2:
                            continue
                        val, der = _cubic(grow, xr)
                        s_res[m] = gl[yy, xx] - a * val - b
                        s_j0[m] = a * der
                        s_val[m] = val
                        s_wt[m] = weights[(dy + r) // step, (dx + r) // step]
                        wsum += s_wt[m]
                        m += 1
                if wsum < min_support * total_w:
                    code = NO_SUPPORT
                    break
                if it == 1:
                    # Tukey's biweight on the residuals, scaled by their median absolute value
                    # after the first step (the first residuals still hold the unknown offset
                    # b), then kept: a window pixel that does not fit (a mismatch the matcher
                    # gave this plane, a highlight, an occluded pixel) stops pulling
                    for i in range(m):
                        s_abs[i] = abs(s_res[i])
                    cut = 4.685 * max(1.4826 * np.median(s_abs[:m]), 0.5)
                if it > 0:
                    for i in range(m):
                        u = s_res[i] / cut
                        s_wt[i] *= (1.0 - u * u) ** 2 if abs(u) < 1.0 else 0.0
                a00 = a01 = a02 = a11 = a12 = a22 = 0.0
                g0 = g1 = g2 = 0.0
                for i in range(m):
                    wt, j0, j1, res = s_wt[i], s_j0[i], -s_val[i], s_res[i]
                    a00 += wt * j0 * j0
                    a01 += wt * j0 * j1
                    a02 -= wt * j0
                    a11 += wt * j1 * j1
                    a12 -= wt * j1
                    a22 += wt
                    g0 += wt * j0 * res
                    g1 += wt * j1 * res
                    g2 -= wt * res
                wsum = a22
                det = _det3(a00, a01, a02, a11, a12, a22)
                det2 = a11 * a22 - a12 * a12
                # the gradient energy left once gain and offset are explained: the information
                # about d (Schur complement of the (a, b) block), at least min_info
                if det2 <= 1e-9 * a22 * a22 or det <= min_info * det2:
                    code = FLAT
                    break
                p0 = -_det3c(g0, g1, g2, a00, a01, a02, a11, a12, a22, 0) / det
                p1 = -_det3c(g0, g1, g2, a00, a01, a02, a11, a12, a22, 1) / det
                p2 = -_det3c(g0, g1, g2, a00, a01, a02, a11, a12, a22, 2) / det
                dc += p0
                a += p1
                b += p2
                if abs(dc - start[y, x]) > max_shift or not (0.5 <= a <= 2.0):
                    code = DIVERGED
                    break
                if abs(p0) < tol:
                    code = REFINED
                    break
            status[y, x] = code
            if code == REFINED:
                out[y, x] = dc


@njit(cache=True, inline="always")
def _det3c(r0, r1, r2, a00, a01, a02, a11, a12, a22, k):
    """Determinant of the symmetric matrix ``a`` with column ``k`` replaced by ``r`` (Cramer)."""
    if k == 0:
        return (r0 * (a11 * a22 - a12 * a12) - a01 * (r1 * a22 - a12 * r2)
                + a02 * (r1 * a12 - a11 * r2))
    if k == 1:
        return (a00 * (r1 * a22 - a12 * r2) - r0 * (a01 * a22 - a12 * a02)
                + a02 * (a01 * r2 - r1 * a02))
    return (a00 * (a11 * r2 - r1 * a12) - a01 * (a01 * r2 - r1 * a02)
            + r0 * (a01 * a12 - a11 * a02))


@njit(cache=True, parallel=True)
def _predict(disp, status, r, same, min_n, out, done):
    """For every ``NO_SUPPORT`` / ``DIVERGED`` pixel: the value at the pixel of the plane fitted
    (least squares, then again without the neighbours off it by over 3 RMS or 0.25 px) to the
    ``REFINED`` neighbours in the ``2 r + 1`` square within ``same`` of its own value."""
    h, w = disp.shape
    for yu in prange(h):
        y = np.int64(yu)
        for x in range(w):
            st = status[y, x]
            if st != NO_SUPPORT and st != DIVERGED:
                continue
            d0 = disp[y, x]
            c, gx, gy, cut = 0.0, 0.0, 0.0, np.inf
            ok = False
            for _rnd in range(2):
                s1, c, gx, gy, rss = _plane(disp, status, y, x, d0, r, 1, same, c, gx, gy, cut)
                if s1 < min_n:
                    ok = False
                    break
                cut = max(3.0 * np.sqrt(rss / s1), 0.25)
                ok = abs(gx) <= 1.0 and abs(gy) <= 1.0 and abs(c) <= same
            if ok:
                out[y, x] = d0 + c
                done[y, x] = True


def predict_unrefined(disparity: np.ndarray, status: np.ndarray,
                      opts: RefineOptions | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Replace the matches :func:`refine_disparity` could not confirm (``NO_SUPPORT``,
    ``DIVERGED``) by the prediction of the plane through their refined neighbours.

    The neighbours: :data:`REFINED` pixels in the ``predict_px`` square within
    ``same_surface_px`` of the pixel's own value (the other surface at a depth edge stays out);
    a robust least-squares plane (one refit without the neighbours off it by more than 3 RMS
    or 0.25 px), at least ``predict_min`` of them, not steeper than 45 degrees. Returns the
    disparity (float32, a copy) and the mask of the pixels replaced; a pixel without such
    neighbours keeps its value (no hole)."""
    opts = opts or RefineOptions()
    d = np.ascontiguousarray(disparity, dtype=np.float32)
    out = d.copy()
    done = np.zeros(d.shape, bool)
    _predict(d, np.ascontiguousarray(status, dtype=np.uint8), opts.predict_px // 2,
             opts.same_surface_px, opts.predict_min, out, done)
    return out, done


def refine_disparity(left: np.ndarray, right: np.ndarray, disparity: np.ndarray,
                     opts: RefineOptions | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Refine the finite pixels of ``disparity`` (float32 px, left ``x`` matches right
    ``x - d``, ``inf`` = none) on the rectified pair ``left``, ``right`` (grey or BGR uint8).

    Returns ``(refined, status)``: float32 disparity (the input wherever a pixel was not
    refined; ``inf`` stays ``inf``) and the uint8 status of the last pass (:data:`REFINED`,
    :data:`KEPT` for no estimate, :data:`NO_SUPPORT`, :data:`FLAT`, :data:`DIVERGED`).
    """
    import cv2

    from .costs import to_grey

    opts = opts or RefineOptions()
    grey = []
    for image in (left, right):
        g = to_grey(image).astype(np.float32)
        if opts.smooth_sigma_px > 0:
            g = cv2.GaussianBlur(g, (0, 0), opts.smooth_sigma_px, borderType=cv2.BORDER_REPLICATE)
        grey.append(np.ascontiguousarray(g, dtype=np.float64))
    # the least information about d a window must hold: that of the base window with a
    # gradient of 0.5 grey levels / px (RMS, after gain and offset) everywhere
    min_info = 0.25 * _weights(opts.window_px).sum()
    start = np.ascontiguousarray(disparity, dtype=np.float32)
    cur = start
    status = np.zeros(start.shape, np.uint8)
    for _ in range(opts.passes):
        out = cur.copy()
        todo = np.isfinite(start)
        window = opts.window_px
        while todo.any():
            # a window without texture (FLAT) grows to 2 w - 1, up to max_window_px: on a
            # planar face the slanted model holds for any size, and a larger window reaches
            # the texture around a uniform patch; it is sampled every step-th row and column
            # (as many samples as the base window, the same cost per pixel)
            step = max(1, (window - 1) // (opts.window_px - 1))
            side = (window - 1) // step + 1
            plane = max(opts.plane_px, window)
            _pass(grey[0], grey[1], cur, start, todo, _weights(side), step, plane // 2,
                  opts.same_surface_px, opts.max_shift_px, opts.iterations, opts.tolerance_px,
                  opts.min_support, min_info, out, status)
            if window >= opts.max_window_px:
                break
            window = min(2 * window - 1, opts.max_window_px)
            todo = status == FLAT
        cur = out
    return cur, status


def refine_matches(method: str, left: np.ndarray, right: np.ndarray,
                   disparity: np.ndarray) -> np.ndarray:
    """The matchers' ``refine`` step on ``disparity`` (``inf`` = no match): unchanged for
    ``parabola``; :func:`refine_disparity` for ``lk`` and ``lk-strict``, the latter setting to
    ``inf`` every match whose last pass ended :data:`NO_SUPPORT` (under ``min_support`` of the
    window on matches of its surface: an isolated match among holes or other surfaces) or
    :data:`DIVERGED` (the intensities do not hold it within ``max_shift_px``). A pixel without
    texture (:data:`FLAT`) keeps its match: the images neither confirm nor refute it."""
    if method == "parabola":
        return disparity
    refined, status = refine_disparity(left, right, disparity)
    if method == "lk-strict":
        refined[(status == NO_SUPPORT) | (status == DIVERGED)] = np.inf
    else:
        refined, _ = predict_unrefined(refined, status)
    return refined


def _weights(window_px: int) -> np.ndarray:
    """Gaussian weights of a ``window_px`` square, its edge at 2 sigma."""
    r = window_px // 2
    k = np.arange(-r, r + 1, dtype=np.float64)
    sigma = window_px / 4.0
    return np.exp(-(k[:, None] ** 2 + k[None, :] ** 2) / (2 * sigma * sigma))
