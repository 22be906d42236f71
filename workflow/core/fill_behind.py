"""Untextured surfaces whose every matched edge is an occluding contour of a neighbour.

Seed 004's edge planes are ambiguous for a segment bounded only by occluding edges (a wall seen
between objects standing in front of it): the edges lie on the planes of the objects in front, and
a plane of the wall that passes through them (a ramp from one object's contour to the next)
explains the edges exactly as well as a wall behind all of them. Such an edge is evidence of the
nearer segment's depth only; for the farther one it says that it lies behind.

:func:`behind_walls` takes the untextured units whose plane owns edges (with ``behind_share``
of their rows also on the plane of the segment on the other side: 0, every such unit, since
docs/planefill.md "Walls of resampled views"; those shared edges are the contours the unit must
lie behind) and tests their planes against the image itself: a fronto-parallel sweep, over the
disparities behind those contours (the whole range where there are none), of the mean colour
difference between the segment's left pixels and the right view at ``x - d``,
where a pixel whose partner is covered by a nearer surface (the dense map warped into the right
view) or lies outside the right image is left out. Window costs (census, a 5x5 box) are flat on
such a wall; summed over the whole segment the slow shading of a real wall is not, and its minimum
places the wall (docs/planefill.md, "Walls behind everything"). The sweep's value replaces the
plane only where it explains the pixels better than the plane does by ``gain`` (relative); where it
does not, the evidence is absent and the plane stays, reported as a guess. The minimum is located
by the views' horizontal derivatives where they are sure of it (:func:`_located`), by colour
elsewhere; the test is in colour, at the whole-pixel minimum.
"""

from __future__ import annotations

import numba
import numpy as np

from .fill_kernels import _psum
from .fill_trust import on_planes

_jit = numba.njit(cache=True, nogil=True)


def _units(planes: np.ndarray, tex_share: np.ndarray, textured_share: float, E, tol_px: float,
           share: float = 0.5):
    """Groups of untextured segments sharing one edge plane whose owned edges (rows) lie at
    least ``share`` on the plane of the segment on their other side (a neighbour's
    over-segmented piece with a poor plane must not hide the rest): ``[(members, contours)]``
    (``contours``: the owned edges that the neighbour's plane explains too, the occluding
    contours the unit lies behind)."""
    incident: dict[int, list[int]] = {}
    for i in range(len(E)):
        incident.setdefault(int(E.la[i]), []).append(i)
        incident.setdefault(int(E.lb[i]), []).append(i)
    seen, out = set(), []
    for s in np.flatnonzero(~np.isnan(planes[:, 0]) & (tex_share < textured_share)):
        if s in seen:
            continue
        c = planes[s]
        members = np.flatnonzero(np.all(planes == c, axis=1))
        seen.update({int(m) for m in members})
        if np.any(tex_share[members] >= textured_share):
            continue
        mset = {int(m) for m in members}
        lines = sorted({i for m in mset for i in incident.get(m, ())
                        if not (int(E.la[i]) in mset and int(E.lb[i]) in mset)})
        lines = np.asarray(lines, np.int64)
        owned = lines[on_planes(E, lines, np.broadcast_to(c, (len(lines), 3)), tol_px)]
        if not len(owned):
            continue
        other = np.where(np.isin(E.la[owned], members), E.lb[owned], E.la[owned])
        rows = E.length(owned)
        theirs = on_planes(E, owned, planes[other], tol_px)
        if rows[theirs].sum() >= share * rows.sum():
            out.append((members, [int(i) for i in owned[theirs]]))
    return out


def _front_in_right(dense: np.ndarray, exclude: np.ndarray) -> np.ndarray:
    """Per right-view pixel the largest disparity of a left pixel (outside ``exclude``) landing
    on it; -inf where none."""
    return _front_kernel(dense, exclude)


@_jit
def _front_kernel(dense, exclude):
    """:func:`_front_in_right` in one pass: a maximum does not depend on the order; a
    disparity that is not finite lands nowhere (numpy's cast of its ``floor`` to int64 gives
    the most negative integer, outside the image)."""
    h, w = dense.shape
    zb = np.full((h, w), -np.inf, np.float32)
    for y in range(h):
        for x in range(w):
            if exclude[y, x]:
                continue
            d = dense[y, x]
            xr = np.float64(x) - np.float64(d)       # int64 - float32: float64 in numpy
            if not np.isfinite(xr):
                continue
            x0 = np.int64(np.floor(xr))
            for xn in (x0, x0 + 1):  # both neighbours: a forward warp leaves no one-pixel gaps
                if 0 <= xn < w and d > zb[y, xn]:
                    zb[y, xn] = d
    return zb


def _cost(L, R, ys, xs, d, zb):
    """Per-pixel colour difference (grey levels, channels averaged, truncated at 32) of the
    pixels ``ys, xs`` against the right view at ``x - d`` (``d`` per pixel or scalar), and the
    mask of those whose partner is inside the right view and not covered by a nearer surface."""
    w = L.shape[1]
    xr = xs - d
    inside = (xr >= 0) & (xr <= w - 1)
    x0 = np.clip(np.floor(xr).astype(np.int64), 0, w - 2)
    t = np.clip(xr - x0, 0, 1)[:, None]
    r = (1 - t) * R[ys, x0] + t * R[ys, x0 + 1]
    seen = inside & ~(zb[ys, np.clip(np.rint(xr).astype(np.int64), 0, w - 1)] > d + 1)
    diff = L[ys, xs.astype(np.int64)] - r
    # the two cameras' exposures differ by an offset, which on a shaded wall would move the
    # minimum: the median difference over the seen pixels is taken out per channel
    if seen.any():
        diff = diff - np.median(diff[seen], axis=0)
    return np.minimum(np.abs(diff).mean(-1), 32.0), seen


def _mean(c, seen) -> float:
    return float(c[seen].mean()) if seen.sum() >= 50 else np.inf


@_jit
def sweep_costs(L, R, ys, xf, ds, zb):
    """``_mean(*_cost(L, R, ys, xf, d, zb))`` for every ``d`` of ``ds`` (float64), with numpy's
    float64 steps in the same order: the interpolated right colour ``(1 - t) r0 + t r1``, the
    per-channel median of the seen pixels' differences (an order statistic, or the mean of
    the two middle ones), the channel mean of the absolute differences added in channel order
    and divided by their number, and numpy's pairwise sum of the seen pixels' costs. The test
    of the covering surface compares in float32, as numpy compares a float32 map with a
    Python float."""
    n, nc = len(ys), L.shape[2]
    w = L.shape[1]
    out = np.empty(len(ds))
    diff = np.empty((n, nc))
    seen = np.empty(n, np.bool_)
    buf = np.empty(n)
    cost = np.empty(n)
    med = np.empty(nc)
    for k in range(len(ds)):
        d = ds[k]
        m = 0
        for i in range(n):
            y = ys[i]
            xr = xf[i] - d
            x0 = min(max(np.int64(np.floor(xr)), 0), w - 2)
            t = min(max(xr - x0, 0.0), 1.0)
            xc = min(max(np.int64(np.rint(xr)), 0), w - 1)
            seen[i] = (xr >= 0) and (xr <= w - 1) and not (zb[y, xc] > np.float32(d + 1))
            m += seen[i]
            xi = np.int64(xf[i])
            for c in range(nc):
                r = (1 - t) * np.float64(R[y, x0, c]) + t * np.float64(R[y, x0 + 1, c])
                diff[i, c] = np.float64(L[y, xi, c]) - r
        if m < 50:
            out[k] = np.inf
            continue
        for c in range(nc):
            j = 0
            for i in range(n):
                if seen[i]:
                    buf[j] = diff[i, c]
                    j += 1
            med[c] = np.median(buf[:m])
        j = 0
        for i in range(n):
            if seen[i]:
                s = 0.0
                for c in range(nc):
                    s += abs(diff[i, c] - med[c])
                cost[j] = min(s / nc, 32.0)
                j += 1
        out[k] = _psum(cost, 0, m) / m
    return out


def _row_gradient(img: np.ndarray) -> np.ndarray:
    """The horizontal derivative (3 x 3 Sobel, per channel, float32) of an H x W x C image."""
    import cv2

    return np.ascontiguousarray(np.stack(
        [cv2.Sobel(np.ascontiguousarray(img[..., c]), cv2.CV_32F, 1, 0, ksize=3)
         for c in range(img.shape[2])], -1))


def _located(L, R, GL, GR, ys, xf, ds, zb, z_min):
    """``(k, costs)``: the sweep's minimum (index into ``ds``) and the curve it came from.

    The colour sweep's minimum, unless the sweep of the views' horizontal derivatives (``GL``,
    ``GR``) has its minimum elsewhere and the derivatives prefer it to the colour's by
    ``z_min`` standard errors (paired per pixel, on the pixels both see). Colour differences
    carry what the two cameras add that is not the scene: an offset (taken out) but also each
    camera's own vignetting, whose difference moves the colour minimum by the sub-pixel phase
    of the views' resampling (Midd1's wall at 16-18 px under shifts of 0-0.5 px; truth 18.7).
    The derivative along the row keeps the wall's structure that fixes a disparity and drops
    slow per-view changes, its minimum stays at 19 px; but on a wall whose shading is very slow
    it is noise (the lamp-lit wall of tests/test_fill_behind.py), where colour decides."""
    d64 = ds.astype(np.float64)
    costs = sweep_costs(L, R, ys, xf, d64, zb)
    k = int(np.argmin(costs))
    g_costs = sweep_costs(GL, GR, ys, xf, d64, zb)
    kg = int(np.argmin(g_costs))
    if kg == k or not np.isfinite(g_costs[kg]) or not 0 < kg < len(ds) - 1:
        return k, costs
    cg, sg = _cost(GL, GR, ys, xf, float(ds[kg]), zb)
    cc, sc = _cost(GL, GR, ys, xf, float(ds[k]), zb)
    both = sg & sc
    diff = (cc - cg)[both]
    if len(diff) < 50:
        return k, costs
    z = diff.mean() / max(diff.std() / np.sqrt(len(diff)), 1e-9)
    return (kg, g_costs) if z >= z_min else (k, costs)


def _parabola_min(ds: np.ndarray, costs: np.ndarray, k: int) -> float:
    """The sub-pixel minimum of the parabola through the sweep's costs at ``k - 1, k, k + 1``;
    ``ds[k]`` itself where a neighbour saw too few pixels (an infinite cost: ``inf - inf`` would
    make the value NaN, and a NaN wall would pass into the map) or the three are not convex."""
    a, b, c = costs[k - 1], costs[k], costs[k + 1]
    den = a - 2 * b + c
    if not (np.isfinite(a) and np.isfinite(c)) or not den > 0:
        return float(ds[k])
    return float(ds[k]) + 0.5 * (a - c) / den


def behind_walls(dense, source, left, right, labels, planes, tex_share, E, *, min_disp, max_disp,
                 opts=None, plane_code=2, max_pts=200000, min_px=500):
    """Re-place the untextured units whose edge planes the image contradicts (module doc).

    ``dense``/``source``: the composed map and its sources (only pixels with ``plane_code`` are
    changed; ``opts``: :class:`FillOptions`, its ``behind_*`` fields). A unit's value is the minimum of the sweep over ``[min_disp, lowest contour]``; it
    replaces the plane when its paired cost difference over the pixels both see is ``z_min``
    standard errors above zero and at least ``gain`` of the plane's cost. Returns ``(dense,
    guessed)``: the new map and a mask of the pixels of such units whose depth the image does
    not decide (no interior minimum, or not better than the plane: their plane is kept)."""
    from .fill_options import FillOptions

    o = FillOptions() if opts is None else opts
    gain, share, z_min, tol_px = o.behind_gain, o.behind_share, o.behind_z, o.plane_tol_px
    dense = dense.copy()
    guessed = np.zeros(labels.shape, bool)
    units = _units(planes, tex_share, o.textured_share, E, tol_px, share)
    if not units:
        return dense, guessed
    L = left.astype(np.float32)
    R = right.astype(np.float32)
    if L.ndim == 2:
        L, R = L[..., None], R[..., None]
    GL, GR = _row_gradient(L), _row_gradient(R)
    ends = E.ends
    for members, contours in units:
        m = np.isin(labels, members) & (source == plane_code)
        ys, xs = np.nonzero(m)
        if len(ys) < min_px:
            continue
        if len(ys) > max_pts:
            step = len(ys) // max_pts + 1
            ys, xs = ys[::step], xs[::step]
        zb = _front_in_right(dense, np.isin(labels, members))
        # behind the contours it touches: at most the lowest disparity on them
        hi = min(float(ends[contours][..., 2].min()) + tol_px, max_disp) if len(contours) \
            else max_disp
        ds = np.arange(np.ceil(min_disp), np.floor(hi) + 1)
        if len(ds) < 3:
            continue
        xf = xs.astype(np.float64)
        k, costs = _located(L, R, GL, GR, ys, xf, ds, zb, z_min)
        if not np.isfinite(costs[k]) or not 0 < k < len(ds) - 1:
            guessed |= m      # the lowest cost at an end of the sweep: no minimum, no evidence
            continue
        best = _parabola_min(ds, costs, k)
        # the sweep's value against the plane, on the pixels both see: the paired difference
        # must stand out of the pixels' noise (z_min standard errors) and be gain of the cost
        # the sweep's side of the test at its whole-pixel minimum: the right view interpolated
        # at a fraction t of a pixel averages two pixels' noise, which lowers the colour
        # difference on a wall of noise alone by up to 13 % at t = 0.5 (a plane's pixels mix
        # every t), so the refined value, compared at its fraction, would beat a right plane by
        # the interpolation alone (a slanted wall of one colour: by 2.6 %, z above 8)
        cb, sb = _cost(L, R, ys, xf, float(ds[k]), zb)
        cn, sn = _cost(L, R, ys, xf, dense[ys, xs].astype(np.float64), zb)
        both = sb & sn
        diff = (cn - cb)[both]
        if len(diff) < 50:
            guessed |= m
            continue
        z = diff.mean() / max(diff.std() / np.sqrt(len(diff)), 1e-9)
        if z >= z_min and diff.mean() >= gain * cn[both].mean():
            dense[m] = np.float32(np.clip(best, min_disp, max_disp))
        else:
            guessed |= m
    return dense, guessed
