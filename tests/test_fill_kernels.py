"""The compiled kernels of the plane fill (workflow.core.fill_kernels) give bit for bit what the
numpy code they replaced gave: each is run against that code (kept here as the reference) on
small random inputs, and the results must have the same bytes (no tolerance: the fill's output
is meant to be byte-identical)."""

from __future__ import annotations

import numpy as np
import pytest

from workflow.core import fill_kernels as fk
from workflow.core.fill_trust import weighted_plane

# ----------------------------------------------------------------------------- references

def _ref_wls_plane(P, w):
    sw = float(w.sum())
    if sw <= 0:
        return None
    m = (P * w[:, None]).sum(0) / sw
    q = P - m
    A = np.array([[(w * q[:, 0] ** 2).sum(), (w * q[:, 0] * q[:, 1]).sum()],
                  [(w * q[:, 0] * q[:, 1]).sum(), (w * q[:, 1] ** 2).sum()]])
    b = np.array([(w * q[:, 0] * q[:, 2]).sum(), (w * q[:, 1] * q[:, 2]).sum()])
    A += np.eye(2) * 1e-6 * max(np.trace(A), 1e-9)
    try:
        c1, c2 = np.linalg.solve(A, b)
    except np.linalg.LinAlgError:
        return None
    return np.array([c1, c2, m[2] - c1 * m[0] - c2 * m[1]])


def _ref_weighted_plane(P, w, rng, *, tol_px=1.0, iters=64, irls=3):
    n = len(P)
    w = np.asarray(w, np.float64)
    tri = rng.integers(0, n, size=(iters, 3))
    p0, p1, p2 = P[tri[:, 0]], P[tri[:, 1]], P[tri[:, 2]]
    nrm = np.cross(p1 - p0, p2 - p0)
    good = np.abs(nrm[:, 2]) > 1e-6
    c = None
    if good.any():
        nrm, p0 = nrm[good], p0[good]
        c1, c2 = -nrm[:, 0] / nrm[:, 2], -nrm[:, 1] / nrm[:, 2]
        c3 = p0[:, 2] - c1 * p0[:, 0] - c2 * p0[:, 1]
        sub = np.arange(n) if n <= 1500 else rng.choice(n, 1500, replace=False)
        S = P[sub]
        res = np.abs(c1[:, None] * S[:, 0] + c2[:, None] * S[:, 1] + c3[:, None] - S[:, 2])
        k = int(((res < tol_px) * w[sub]).sum(1).argmax())
        c = np.array([c1[k], c2[k], c3[k]])
    if c is None:
        c = _ref_wls_plane(P, w)
        if c is None:
            return np.full(3, np.nan), 0.0, np.zeros(n, bool)
    for _ in range(irls):
        r = np.abs(c[0] * P[:, 0] + c[1] * P[:, 1] + c[2] - P[:, 2]) / (2.0 * tol_px)
        c_new = _ref_wls_plane(P, w * np.where(r < 1, (1 - r * r) ** 2, 0.0))
        if c_new is None:
            break
        c = c_new
    inl = np.abs(c[0] * P[:, 0] + c[1] * P[:, 1] + c[2] - P[:, 2]) < tol_px
    share = float(w[inl].sum() / max(w.sum(), 1e-12))
    return c, share, inl


# ----------------------------------------------------------------------------- tests

def test_pairwise_sum_is_numpys():
    rng = np.random.default_rng(3)
    # every size up to 300 crosses the 8-accumulator, 128-block and halving branches
    for n in list(range(300)) + [1000, 4099]:
        a = rng.standard_normal(n) * 10.0 ** rng.uniform(-3, 5, n)
        assert np.float64(fk._psum(a, 0, n)).tobytes() == np.sum(a).tobytes(), n


def test_solve2_is_lapacks():
    rng = np.random.default_rng(4)
    for _ in range(3000):
        M = rng.standard_normal((2, 2)) * 10.0 ** rng.uniform(-3, 4)
        b = rng.standard_normal(2)
        ok, x1, x2 = fk._solve2(M[0, 0], M[0, 1], M[1, 0], M[1, 1], b[0], b[1])
        assert ok
        assert np.array([x1, x2]).tobytes() == np.linalg.solve(M, b).tobytes()
    ok, _, _ = fk._solve2(1.0, 2.0, 2.0, 4.0, 1.0, 1.0)      # singular: numpy raises
    assert not ok
    with pytest.raises(np.linalg.LinAlgError):
        np.linalg.solve([[1.0, 2.0], [2.0, 4.0]], [1.0, 1.0])


@pytest.mark.parametrize("n", [3, 7, 20, 150, 1600])
def test_weighted_plane_is_the_numpy_one(n):
    """Noisy planes with outliers, a degenerate (collinear) support and zero weights."""
    rng = np.random.default_rng(n)
    for trial in range(4):
        x, y = rng.uniform(0, 300, n), rng.uniform(0, 200, n)
        if trial == 3:
            x = np.full(n, 5.0)                                  # collinear: no RANSAC triple
        d = 0.05 * x - 0.02 * y + 30 + rng.normal(0, 0.3, n)
        d[rng.random(n) < 0.3] += rng.uniform(-20, 20)
        P = np.stack([x, y, d], 1)
        w = rng.uniform(0, 1, n) * (trial != 2 or rng.random(n) < 0.5)
        seed = 10 * n + trial
        got = weighted_plane(P, w, np.random.default_rng(seed))
        ref = _ref_weighted_plane(P, w, np.random.default_rng(seed))
        assert got[0].tobytes() == ref[0].tobytes()
        assert np.float64(got[1]).tobytes() == np.float64(ref[1]).tobytes()
        assert got[2].tobytes() == ref[2].tobytes()


def test_points_by_label_is_the_sorted_nonzero_order():
    rng = np.random.default_rng(5)
    labels = rng.integers(0, 7, (23, 31)).astype(np.int32)
    mask = rng.random((23, 31)) < 0.6
    disp = rng.uniform(-5, 40, (23, 31)).astype(np.float32)
    ys, xs = np.nonzero(mask)
    lab = labels[ys, xs]
    order = np.argsort(lab, kind="stable")
    ref = np.stack([xs, ys, disp[ys, xs]], 1).astype(np.float64)[order]
    bounds = np.searchsorted(lab[order], np.arange(9))
    pts, start = fk.points_by_label(mask, labels, disp, 8)      # label 7 of 8 unused
    assert pts.tobytes() == ref.tobytes()
    assert start.tolist() == bounds.tolist()


def test_plane_image_is_the_clipped_numpy_planes():
    rng = np.random.default_rng(6)
    n, h, w = 9, 17, 25
    planes = rng.normal(0, 1, (n, 3)) * [0.1, 0.1, 20]
    planes[2] = np.nan                                          # a segment without a plane
    lo, hi = rng.uniform(0, 10, n), rng.uniform(10, 30, n)
    lo[4] = hi[5] = np.nan                                      # a plane without a span
    labels = rng.integers(0, n, (h, w)).astype(np.int32)
    gx, gy = np.meshgrid(np.arange(w, dtype=np.float32), np.arange(h, dtype=np.float32))
    pl = planes[labels]
    pd = pl[..., 0] * gx + pl[..., 1] * gy + pl[..., 2]
    with np.errstate(invalid="ignore"):
        ref = np.clip(pd, lo[labels] - 2.0, hi[labels] + 2.0).astype(np.float32)
    assert fk.plane_image(planes, labels, lo, hi, 2.0).tobytes() == ref.tobytes()


def _ref_segment_colour(img, *, k=300.0, min_size=40, sigma=0.5, absorb_passes=3):
    """segment_colour as it was in numpy (full-size branch)."""
    import cv2

    seg = cv2.ximgproc.segmentation.createGraphSegmentation(sigma, k, min_size)
    labels = seg.processImage(img).astype(np.int32)
    imgf = img.astype(np.float32)
    pad = np.pad(labels, 1, mode="edge")
    for _ in range(absorb_passes):
        n = int(labels.max()) + 1
        pad[1:-1, 1:-1] = labels
        interior = ((pad[:-2, 1:-1] == labels) & (pad[2:, 1:-1] == labels)
                    & (pad[1:-1, :-2] == labels) & (pad[1:-1, 2:] == labels))
        n_interior = np.bincount(labels[interior], minlength=n)
        area = np.bincount(labels.ravel(), minlength=n)
        thin = n_interior < np.maximum(3, 0.1 * area)
        ys, xs = np.nonzero(thin[labels])
        if len(ys) == 0:
            break
        cnt = np.maximum(area, 1)
        flat = imgf.reshape(-1, 3)
        mean = np.stack([np.bincount(labels.ravel(), flat[:, c], minlength=n) / cnt
                         for c in range(3)], axis=1).astype(np.float32)
        pix = imgf[ys, xs]
        nbs = np.stack([pad[ys + 1 + dy, xs + 1 + dx] for dy, dx in
                        ((-1, 0), (1, 0), (0, -1), (0, 1), (-1, -1), (-1, 1), (1, -1), (1, 1))], 1)
        cost = np.linalg.norm(pix[:, None, :] - mean[nbs], axis=2)
        cost[thin[nbs]] = np.inf
        k_best = cost.argmin(1)
        ok = np.isfinite(cost[np.arange(len(ys)), k_best])
        labels[ys[ok], xs[ok]] = nbs[ok, k_best[ok]]
    _, labels = np.unique(labels, return_inverse=True)
    return labels.reshape(img.shape[:2]).astype(np.int32)


def test_segment_colour_is_the_numpy_one():
    """Blocks of colour with anti-aliased (blended) borders and noise: thin strips to absorb."""
    from workflow.core.segment import segment_colour

    rng = np.random.default_rng(7)
    img = np.zeros((60, 80, 3), np.float32)
    for _ in range(12):
        y, x = rng.integers(0, 50), rng.integers(0, 70)
        img[y:y + rng.integers(5, 30), x:x + rng.integers(5, 40)] = rng.uniform(0, 255, 3)
    img = (0.5 * img + 0.25 * np.roll(img, 1, 1) + 0.25 * np.roll(img, 1, 0)
           + rng.normal(0, 2, img.shape))
    img = img.clip(0, 255).astype(np.uint8)
    for min_size in (5, 40):
        got = segment_colour(img, min_size=min_size)
        assert got.tobytes() == _ref_segment_colour(img, min_size=min_size).tobytes()


@pytest.mark.parametrize("fractional", [False, True])
def test_best_line_pairs_row_index_tries_every_candidate(fractional):
    """The row-block index of best_line_pairs finds the best pairs that trying every left x right
    pair finds (reference: the pair cost over the full matrix, first index among equal costs as
    argmin): many lines, long ones over several blocks, ties, rows half a row apart."""
    rng = np.random.default_rng(3 + fractional)
    n_l, n_r = 160, 150
    args = []
    for n in (n_l, n_r):
        y0 = rng.integers(0, 300, n).astype(np.float64)
        y1 = y0 + rng.choice([4, 9, 30, 70, 140], n)
        if fractional:
            y0, y1 = y0 + rng.choice([0.0, 0.25, 0.5], n), y1 - rng.choice([0.0, 0.5], n)
        a = rng.normal(0, 0.05, n)
        b = rng.uniform(0, 400, n)
        cols = rng.choice(np.float32([10, 30, 50]), (n, 2, 3)) + rng.integers(0, 3, (n, 2, 3))
        args.append((np.ascontiguousarray(cols[:, 0], np.float32),
                     np.ascontiguousarray(cols[:, 1], np.float32), y0, y1, a, b))
    (mla, mlb, ly0, ly1, la, lb), (mra, mrb, ry0, ry1, ra, rb) = args
    rest = (0.0, 120.0, 30.0, 5)
    bi, bj, found = fk.best_line_pairs(mla, mlb, ly0, ly1, la, lb, mra, mrb, ry0, ry1, ra, rb,
                                       *rest)
    tol32, den32, one32 = np.float32(30.0), np.float32(60.0), np.float32(1.0)
    cost = np.array([[fk._pair_cost(i, j, mla, mlb, ly0, ly1, la, lb, mra, mrb, ry0, ry1, ra, rb,
                                    0.0, 120.0, tol32, den32, one32, 5) for j in range(n_r)]
                     for i in range(n_l)])
    assert np.isfinite(cost).sum() > n_l          # the test has many candidates to find
    assert np.array_equal(bi, cost.argmin(1))
    assert np.array_equal(bj, cost.argmin(0))
    assert np.array_equal(found, np.isfinite(cost.min(1)))


def test_window_fits_in_one_kernel_are_the_sequential_fits():
    """fill_trust.window_fits (draws in segment order, all fits in one parallel kernel) gives
    each segment the plane, share and span of weighted_plane called segment after segment with
    the same generator, as mondrian.fill did before; also where the fit fails (every point at
    one place: no candidate plane, a singular least-squares system) and where fewer than 3
    points are inliers."""
    from workflow.core.fill_trust import plane_draws, support_span, window_fits

    rng = np.random.default_rng(7)
    sizes = rng.integers(3, 2500, 150)            # above and below the 1500-point subsample
    sizes[::17] = 3000
    pts, wts = [], []
    for k, n in enumerate(sizes):
        x, y = rng.uniform(0, 300, n), rng.uniform(0, 200, n)
        d = 0.03 * x - 0.01 * y + k + rng.normal(0, 0.3, n)
        d[rng.random(n) < 0.3] += rng.uniform(-20, 20)
        pts.append(np.stack([x, y, d], 1))
        wts.append(rng.uniform(0, 1, n))
    pts[4] = np.tile([[5.0, 6.0, 7.0]], (sizes[4], 1))          # degenerate: the fit fails
    wts[4] = np.zeros(sizes[4])
    # two places, each at disparities 0 and 100: no triple spans a plane, the least-squares
    # plane passes through neither level, so no point is an inlier
    pts[6] = np.array([[1.0, 1.0, 0.0], [1.0, 1.0, 100.0], [9.0, 1.0, 0.0],
                       [9.0, 1.0, 100.0]])[np.arange(sizes[6]) % 4]
    bounds = np.concatenate([[0], np.cumsum(sizes)])
    P_all, w_all = np.concatenate(pts), np.concatenate(wts)
    seq = np.random.default_rng(11)
    ref = {s: weighted_plane(pts[s], wts[s], seq) for s in range(0, len(sizes), 2)}
    par = np.random.default_rng(11)
    draws = {s: plane_draws(pts[s], par) for s in range(0, len(sizes), 2)}
    got = window_fits(P_all, w_all, bounds, draws, 1.0)
    assert [g[0] for g in got] == sorted(ref)
    assert np.isnan(ref[4][0]).all() and not ref[4][2].any()    # the failure is exercised
    few = 0
    for s, c, frac, span in got:
        c_ref, frac_ref, inl_ref = ref[s]
        assert c.tobytes() == c_ref.tobytes() and frac == frac_ref
        assert span == (support_span(c_ref, pts[s][inl_ref]) if inl_ref.sum() >= 3 else None)
        few += not np.isnan(c_ref[0]) and inl_ref.sum() < 3
    assert few > 0                                  # the span-less case is exercised
    assert window_fits(P_all, w_all, bounds, {}, 1.0) == []


def _numpy_background(disp, valid):
    """mondrian.background_fill's rows as numpy wrote them before the kernel (the reference)."""
    h, w = disp.shape
    cols = np.arange(w, dtype=np.int32)[None]
    left = np.maximum.accumulate(np.where(valid, cols, -1), axis=1)
    right = np.minimum.accumulate(np.where(valid, cols, w)[:, ::-1], axis=1)[:, ::-1]
    rows = np.arange(h)[:, None]
    big = np.float32(np.inf)
    dl = np.where(left >= 0, disp[rows, left.clip(0, w - 1)], big)
    dr = np.where(right < w, disp[rows, right.clip(0, w - 1)], big)
    return np.where(valid, disp, np.minimum(dl, dr)).astype(np.float32)


def test_row_background_is_the_numpy_one():
    """fill_kernels.row_background: each invalid pixel the smaller of its row's nearest valid
    values left and right (inf where a row has none on a side), the same bytes as the numpy
    code it replaced; rows with no valid pixel stay inf."""
    rng = np.random.default_rng(5)
    disp = rng.uniform(0, 60, (40, 73)).astype(np.float32)
    valid = rng.random((40, 73)) < 0.3
    valid[3] = False                                   # a row without any valid pixel
    valid[7, :5] = False
    valid[7, 5] = True                                 # nothing valid to its left
    got = fk.row_background(disp, valid)
    assert got.tobytes() == _numpy_background(disp, valid).tobytes()
    assert np.isinf(got[3]).all() and (got[7, :5] == disp[7, 5]).all()


def test_plane_counts_are_the_numpy_counts():
    """fill_split.plane_counts: per segment, its masked matches within tol of its plane and
    those beyond, as numpy's residuals count them (mondrian._inliers, fill_split._residuals);
    a NaN plane counts in neither, unmasked matches and those left of the strip not at all."""
    from workflow.core.fill_split import _residuals, plane_counts

    rng = np.random.default_rng(9)
    sizes = rng.integers(0, 60, 12)
    bounds = np.concatenate([[0], np.cumsum(sizes)]).astype(np.int64)
    n = int(bounds[-1])
    pts = np.stack([rng.integers(0, 50, n), rng.integers(0, 30, n),
                    rng.uniform(0, 20, n)], 1).astype(np.float64)
    planes = np.stack([rng.normal(0, 0.1, 12), rng.normal(0, 0.1, 12),
                       rng.uniform(0, 20, 12)], 1)
    planes[3] = np.nan
    interior = rng.random((30, 50)) < 0.7
    on, off = plane_counts(pts, bounds, planes, interior, 10.0, 1.5)
    for s in range(12):
        P = pts[bounds[s]:bounds[s + 1]]
        m = interior[P[:, 1].astype(int), P[:, 0].astype(int)] & (P[:, 0] >= 10.0)
        r = _residuals(planes[s][None], P[m])[0]
        assert on[s] == int((r < 1.5).sum()) and off[s] == int((r >= 1.5).sum())
    assert on[3] == off[3] == 0 and on.sum() > 0 and off.sum() > 0


def test_serial_census_is_the_matchers_census():
    """fill_border's census (serial, for the forked fill workers) gives the bits of the
    matcher's parallel census_codes, borders included."""
    from workflow.core.fill_border import _serial_census
    from workflow.core.sgm import census_codes

    grey = np.random.default_rng(2).integers(0, 256, (37, 61)).astype(np.uint8)
    assert _serial_census(grey, 4, 3).tobytes() == census_codes(grey, 4, 3).tobytes()
