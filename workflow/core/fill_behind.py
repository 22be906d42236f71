"""Untextured surfaces whose every matched edge is an occluding contour of a neighbour.

Seed 004's edge planes are ambiguous for a segment bounded only by occluding edges (a wall seen
between objects standing in front of it): the edges lie on the planes of the objects in front, and
a plane of the wall that passes through them (a ramp from one object's contour to the next)
explains the edges exactly as well as a wall behind all of them. Such an edge is evidence of the
nearer segment's depth only; for the farther one it says that it lies behind.

:func:`behind_walls` finds the edge planes that own no edge of their own (every edge the plane
passes through also lies on the plane of the segment on the other side) and tests them against
the image itself: a fronto-parallel sweep, over the disparities behind every edge of the segment,
of the mean colour difference between the segment's left pixels and the right view at ``x - d``,
where a pixel whose partner is covered by a nearer surface (the dense map warped into the right
view) or lies outside the right image is left out. Window costs (census, a 5x5 box) are flat on
such a wall; summed over the whole segment the slow shading of a real wall is not, and its minimum
places the wall (docs/planefill.md, "Walls behind everything"). The sweep's value replaces the
plane only where it explains the pixels better than the plane does by ``gain`` (relative); where it
does not, the evidence is absent and the plane stays, reported as a guess.
"""

from __future__ import annotations

import numpy as np

from .fill_trust import on_planes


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
    h, w = dense.shape
    zb = np.full(h * w, -np.inf, np.float32)
    ys, xs = np.nonzero(~exclude)
    d = dense[ys, xs]
    x0 = np.floor(xs - d).astype(np.int64)
    for xr in (x0, x0 + 1):      # both neighbours: a forward warp leaves no one-pixel gaps
        ok = (xr >= 0) & (xr < w)
        np.maximum.at(zb, ys[ok] * w + xr[ok], d[ok])
    return zb.reshape(h, w)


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


def behind_walls(dense, source, left, right, labels, planes, tex_share, E, *, min_disp, max_disp,
                 opts=None, plane_code=2, max_pts=200000, min_px=500):
    """Re-place the untextured units that only occluding edges support (module doc).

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
        hi = min(float(ends[contours][..., 2].min()) + tol_px, max_disp)
        ds = np.arange(np.ceil(min_disp), np.floor(hi) + 1)
        if len(ds) < 3:
            continue
        xf = xs.astype(np.float64)
        costs = np.array([_mean(*_cost(L, R, ys, xf, float(d), zb)) for d in ds])
        k = int(np.argmin(costs))
        if not np.isfinite(costs[k]) or not 0 < k < len(ds) - 1:
            guessed |= m      # the lowest cost at an end of the sweep: no minimum, no evidence
            continue
        a, b, c = costs[k - 1], costs[k], costs[k + 1]
        den = a - 2 * b + c
        best = float(ds[k]) + (0.5 * (a - c) / den if den > 0 else 0.0)
        # the sweep's value against the plane, on the pixels both see: the paired difference
        # must stand out of the pixels' noise (z_min standard errors) and be gain of the cost
        cb, sb = _cost(L, R, ys, xf, best, zb)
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
