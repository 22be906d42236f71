"""The fill where no match can exist (workflow.core.fill_border): the left-border zone and the
occluded band beside a depth edge get the background plane, against exact synthetic truth."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from workflow.core.fill_border import fill_unmatchable
from workflow.core.fill_options import FillOptions
from workflow.core.mondrian import fill
from workflow.core.stereo_methods import METHODS
from workflow.synth.primitives import Rect
from workflow.synth.rectified import render_rectified_pair
from workflow.synth.textures import Noise


def unmatchable(truth: np.ndarray):
    """Border zone (partner left of the right image) and occluded pixels (a nearer pixel to the
    right lands at or left of this one's right-view position) of an exact disparity map."""
    h, w = truth.shape
    x = np.arange(w)[None]
    r = x - truth
    nxt = np.concatenate([np.minimum.accumulate(r[:, ::-1], 1)[:, ::-1][:, 1:],
                          np.full((h, 1), np.inf)], 1)
    zone = x < truth
    return zone, (r > nxt + 0.5) & ~zone


def layered(h=60, w=200):
    """Exact disparity of a slanted background (d = 30 - 0.08 x + 0.02 y, so 30 px at the left
    border) with a box at 60 px over columns 120-159."""
    y, x = np.mgrid[0:h, 0:w].astype(np.float64)
    truth = 30.0 - 0.08 * x + 0.02 * y
    truth[:, 120:160] = 60.0
    return truth.astype(np.float32)


def test_zone_and_band_take_the_background_plane():
    truth = layered()
    zone, occ = unmatchable(truth)
    assert zone.sum() > 0 and occ.sum() > 0
    kept = ~zone & ~occ
    rng = np.random.default_rng(0)
    dense = truth + rng.normal(0, 0.1, truth.shape).astype(np.float32)   # sub-pixel matches
    dense[zone] = 5.0                      # a wrong plane at the border
    dense[occ] = 60.0                      # the box's disparity run into the band it occludes
    out, changed = fill_unmatchable(dense, kept, 0, 63)
    assert np.isfinite(out).all() and out.min() >= 0 and out.max() <= 63
    # every zone pixel; in the band all but the column next to the box, whose value 60 reads
    # as the box one pixel wider (nothing contradicts it: its right-view position 59 lies left
    # of the box's 60 by less than cross_px), and the vertical median over the replaced pixels
    # follows that column's majority
    assert changed[zone].all() and changed[occ].mean() > 0.95
    # the background plane continued along the rows: exact up to the matches' 0.1 px noise,
    # from a 15 x 7 px fit (slope error ~0.0025 px/px, 0.09 px over the band's 34 px), followed
    # 31 px and held beyond (0.08 px/px x 3 px = 0.24 px at the band's last columns): 0.6 px
    # (measured 0.52; with the 31 px window of before 0.31)
    band = occ & (np.arange(truth.shape[1])[None] < 119)
    assert np.abs(out - truth)[zone | band].max() < 0.6
    # kept matches change only at the zone's edge (partner within edge_px = 5 of the right
    # image's border, where a matcher's window is cut): none of them contradicts another
    x = np.broadcast_to(np.arange(truth.shape[1])[None], truth.shape)
    assert np.all((x - truth)[changed & kept] < 5)
    # a constant (the value of the nearest match) would be off by 0.08 px per px, over 2 px at
    # the far end of the zone: the value is a plane, not a constant
    const_err = 0.08 * np.where(zone)[1].max()
    assert const_err > 2


def test_zone_plane_from_beside_the_gap_only():
    """A near slanted surface cut by the left border (d = 50 - 0.08 x, a 47 px wide zone) whose
    right edge steps back to a far wall (20 px) 30 px right of the zone: the zone's plane must
    come from the strip of near surface beside it, not from a window that reaches over the
    step. Exact truth; matches with 0.1 px noise, the zone filled with a wrong far value."""
    h, w = 60, 200
    y, x = np.mgrid[0:h, 0:w].astype(np.float64)
    truth = 50.0 - 0.08 * x + 0.02 * y
    truth[:, 80:] = 20.0 + 0.02 * y[:, 80:]
    truth = truth.astype(np.float32)
    zone, occ = unmatchable(truth)
    assert zone.sum(1).min() >= 46 and not occ.any()   # a right edge occludes nothing here
    rng = np.random.default_rng(0)
    dense = truth + rng.normal(0, 0.1, truth.shape).astype(np.float32)
    dense[zone] = 20.0
    out, _ = fill_unmatchable(dense, ~zone, 0, 63)
    err = np.abs(out - truth)
    # the first anchor is at x = 51 (partner 5 px inside the right image); its 15 px window lies
    # on the near surface alone, so the plane is exact to the noise's precision; it is followed
    # 31 px and held beyond, which costs at most 0.08 px/px x (51 - 31) px = 1.6 px at x = 0:
    # every zone pixel within 2 px (measured: max 1.80 px over seeds 0-2)
    assert err[zone].max() <= 2.0
    assert err[~zone].max() < 0.5                        # the matches stay (0.1 px noise)
    # the 31 px window of before reached 2 columns past the step: its least-squares start was
    # tilted by them, fewer than a third of its pixels stayed within 1 px and the plane fell back
    # to fronto-parallel at the anchor's value: 58.5 % of the zone off by more than 2 px
    old, _ = fill_unmatchable(dense, ~zone, 0, 63, reach_px=31)
    assert np.mean(np.abs(old - truth)[zone] > 2) > 0.3


@pytest.fixture(scope="module")
def box_pair():
    """A textured wall 2 m away slanted about the vertical (disparity 40 px at the left border
    falling to 10 px at the right), a textured box 1 m away (50 px) in front of it;
    f = 500 px, B = 100 mm, 400 x 300, sensor noise 1 grey level."""
    prims = [Rect.facing([0, 0, 2000], [1.5, 0, -1], (20000, 12000),
                         Noise((0.1, 0.1, 0.1), (0.9, 0.9, 0.9), 40.0, 4, 3), name="wall"),
             Rect.facing([100, 0, 1000], [0, 0, -1], (160, 200),
                         Noise((0.1, 0.05, 0.0), (0.95, 0.8, 0.6), 8.0, 4, 7), name="box")]
    return render_rectified_pair(prims, 500.0, 100.0, (400, 300), noise_sigma=1.0, seed=1)


@pytest.mark.slow
def test_rendered_border_and_occlusion(box_pair):
    p = box_pair
    zone, occ = unmatchable(p.disparity)
    assert zone.mean() > 0.05 and occ.mean() > 0.01        # a 38 px zone, a 26 px band
    # census-box: its left-right check leaves the occluded band unmatched, which is what this
    # step fills; sgm-census (now `window`) fattens the box into part of the band (its kept
    # matches there are the box's, 3.7 % bad-1 in the band, a limit in docs/planefill.md)
    win = METHODS["census-box"](p.left, p.right, 0, 64)
    res = {}
    for mode in ("none", "occlusion"):
        dense, _ = fill(p.left, p.right, win.disparity, win.confidence, 0, 63,
                        replace(FillOptions(), border_fill=mode))
        assert np.isfinite(dense).all() and dense.min() >= 0 and dense.max() <= 63
        res[mode] = np.abs(dense - p.disparity)
    # the wall is a plane in disparity (exact), the anchor planes come from 15 x 7 windows of
    # sub-pixel matches, followed 31 px and held beyond. Zone: bad-1 <= 1 % (measured 0.85 %;
    # without the step, none, 2.50 %: segment planes clamped to their support, constants).
    # Band: bad-2 <= 0.5 % (0.26 %; none 0.78 %) and bad-1 <= 1.5 % (1.30 %; none 1.48 %): a
    # 15 px window's slope is about 2.8 x less precise than a 31 px one's (least squares:
    # ~ width^-1.5), which over the 26 px band moves some pixels past 1 px (0.96 % with 31 px)
    # but none past 2; the narrower window is what wins on Middlebury (docs/planefill.md)
    assert 100 * np.mean(res["occlusion"][zone] > 1) <= 1.0
    assert 100 * np.mean(res["none"][zone] > 1) > 1.0
    assert 100 * np.mean(res["occlusion"][occ] > 2) <= 0.5
    assert 100 * np.mean(res["none"][occ] > 2) > 0.5
    assert 100 * np.mean(res["occlusion"][occ] > 1) <= 1.5
    # and nothing else gets worse (0.1 points: a few pixels along the box's edges)
    rest = ~zone & ~occ
    assert np.mean(res["occlusion"][rest] > 2) <= np.mean(res["none"][rest] > 2) + 0.001


def test_drop_speckles_removes_islands_keeps_surfaces():
    """Small islands of a different disparity go (random matches on a wall), a large region
    whose neighbours change by under 1 px stays, whatever its slant."""
    from workflow.core.mondrian import drop_speckles

    h, w = 60, 80
    x = np.arange(w, dtype=np.float32)[None].repeat(h, 0)
    disp = 20.0 + 0.05 * x                      # a slanted plane: 0.05 px per px, one region
    disp[10:14, 10:14] = 40.0                   # a 16 px island 19 px off the plane
    disp[30:50, 40:70] = 35.0                   # a 600 px block: a real surface in front
    disp[0, :5] = np.inf                        # unmatched pixels stay unmatched
    conf = np.ones_like(disp)
    out, c = drop_speckles(disp, conf, 0, 50)
    assert np.isinf(out[10:14, 10:14]).all() and (c[10:14, 10:14] == 0).all()
    assert np.isinf(out[0, :5]).all()
    keep = np.ones_like(disp, bool)
    keep[10:14, 10:14] = False
    keep[0, :5] = False
    assert np.array_equal(out[keep], disp[keep]) and (c[keep] == 1).all()


# ----------------------------------------------------------------------------- compiled windows

def _ref_wls(px, py, pd, m):
    """The numpy code that fill_border._local_planes ran before it was compiled (reference)."""
    sw = np.maximum(m.sum(1), 1e-9)
    mx, my, md = ((m * v).sum(1) / sw for v in (px, py, pd))
    qx, qy, qd = px - mx[:, None], py - my[:, None], pd - md[:, None]
    a = (m * qx * qx).sum(1) + 1e-3 * sw
    b = (m * qx * qy).sum(1)
    e = (m * qy * qy).sum(1) + 1e-3 * sw
    u, v = (m * qx * qd).sum(1), (m * qy * qd).sum(1)
    det = a * e - b * b
    with np.errstate(invalid="ignore", divide="ignore"):
        c0, c1 = (e * u - b * v) / det, (a * v - b * u) / det
    return np.stack([c0, c1, md - c0 * mx - c1 * my], 1)


def _ref_local_planes(d, anchors, ys, xs, side, reach_px, rows_px, tol_px):
    h, w = d.shape
    out = np.zeros((len(ys), 3))
    out[:, 2] = d[ys, xs]
    half = rows_px // 2
    oy, ox = np.mgrid[-half:half + 1, 0:reach_px]
    oy, ox = oy.ravel(), side * ox.ravel()
    yy, xx = ys[:, None] + oy[None], xs[:, None] + ox[None]
    inside = (yy >= 0) & (yy < h) & (xx >= 0) & (xx < w)
    yy, xx = yy.clip(0, h - 1), xx.clip(0, w - 1)
    m = (inside & anchors[yy, xx]).astype(np.float64)
    px, py = (xx - xs[:, None]).astype(np.float64), (yy - ys[:, None]).astype(np.float64)
    pd = d[yy, xx].astype(np.float64)
    for _ in range(2):
        c = _ref_wls(px, py, pd, m)
        res = np.abs(c[:, :1] * px + c[:, 1:2] * py + c[:, 2:] - pd)
        m = m * (res <= tol_px)
    c = _ref_wls(px, py, pd, m)
    good = (m.sum(1) >= oy.size / 3) & np.all(np.isfinite(c), 1)
    c[:, 2] -= c[:, 0] * xs + c[:, 1] * ys
    out[good] = c[good]
    return out


@pytest.mark.parametrize("side,reach,rows", [(1, 31, 7), (-1, 31, 7), (1, 5, 1), (-1, 20, 4)])
def test_local_planes_kernel_is_byte_identical(side, reach, rows):
    """The compiled window fit gives the bytes of the numpy code it replaced (no tolerance):
    noisy slanted planes with steps, sparse and dense anchors, windows cut by every border."""
    from workflow.core.fill_border import _local_planes

    rng = np.random.default_rng(7 + reach)
    h, w = 40, 90
    y, x = np.mgrid[0:h, 0:w].astype(np.float64)
    d = 20 + 0.13 * x - 0.07 * y + rng.normal(0, 0.4, (h, w))
    d[:, 50:] += 9.0                                  # a depth step inside many windows
    d[rng.random((h, w)) < 0.05] += rng.normal(0, 30, 1).item()
    for density in (0.9, 0.4, 0.1):
        anchors = rng.random((h, w)) < density
        ys, xs = np.nonzero(np.ones((h, w), bool))
        got = _local_planes(d, anchors, ys, xs, side, reach, rows, 1.0)
        ref = _ref_local_planes(d, anchors, ys, xs, side, reach, rows, 1.0)
        assert got.tobytes() == ref.tobytes()


def test_bands_give_the_same_bytes():
    """Filled band by band (with the halo of rows each step looks at), the map has the bytes of
    the whole-image fill: a slanted background with boxes, noisy matches with holes, wrong
    values in the zone and the bands, planed pixels and segments crossing band edges."""
    rng = np.random.default_rng(5)
    h, w = 130, 160
    y, x = np.mgrid[0:h, 0:w].astype(np.float64)
    truth = 30.0 - 0.08 * x + 0.03 * y
    truth[20:70, 100:130] = 55.0
    truth[80:125, 40:70] = 45.0 + 0.05 * y[80:125, 40:70]
    zone, occ = unmatchable(truth.astype(np.float32))
    dense = (truth + rng.normal(0, 0.2, truth.shape)).astype(np.float32)
    dense[zone], dense[occ] = 4.0, 58.0
    kept = ~zone & ~occ & (rng.random((h, w)) > 0.15)
    planed = ~kept & (rng.random((h, w)) > 0.5)
    labels = (y // 23 * 7 + x // 31).astype(np.int32)
    whole = fill_unmatchable(dense, kept, 0, 63, planed=planed, labels=labels)
    assert whole[1].sum() > 100                    # the test replaces pixels in every band
    for band in (1, 9, 40, 129):
        out, changed = fill_unmatchable(dense, kept, 0, 63, planed=planed, labels=labels,
                                        band_rows=band)
        assert out.tobytes() == whole[0].tobytes() and np.array_equal(changed, whole[1])


def test_run_and_next_min_kernels_are_the_numpy_steps():
    """fill_border_kernels.long_runs / next_min against the numpy code they replaced (kept here
    as the reference): runs touching both borders, a row of one run, NaN and inf values."""
    from workflow.core.fill_border_kernels import long_runs, next_min

    def runs_numpy(mask, run_px):
        h = mask.shape[0]
        starts = mask & ~np.concatenate([np.zeros((h, 1), bool), mask[:, :-1]], 1)
        rid = np.cumsum(starts.ravel()).reshape(mask.shape)
        length = np.bincount(rid[mask], minlength=int(rid.max()) + 1)
        return mask & (length[rid] >= run_px)

    def next_min_numpy(r):
        h = r.shape[0]
        return np.concatenate([np.minimum.accumulate(r[:, ::-1], axis=1)[:, ::-1][:, 1:],
                               np.full((h, 1), np.inf)], 1)

    rng = np.random.default_rng(2)
    mask = rng.random((40, 57)) < 0.7
    mask[0] = True
    mask[1] = False
    mask[2, :5] = mask[2, -5:] = True
    for run_px in (1, 3, 5, 57, 58):
        assert np.array_equal(long_runs(mask, run_px), runs_numpy(mask, run_px))
    r = rng.normal(0, 10, (40, 57))
    r[rng.random(r.shape) < 0.2] = np.inf
    r[3, 20] = np.nan
    r[4, -1] = np.nan
    assert np.array_equal(next_min(r), next_min_numpy(r), equal_nan=True)
