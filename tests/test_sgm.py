"""Semi-global matching (workflow.core.sgm) on synthetic pairs with exact truth."""

from __future__ import annotations

import numpy as np
import pytest

from workflow.core.sgm import band_edges, semi_global
from workflow.core.sgm_options import SgmOptions
from workflow.core.stereo_methods import METHODS


def _texture(h, w, seed, sigma=1.0):
    import cv2

    rng = np.random.RandomState(seed)
    t = cv2.GaussianBlur(rng.uniform(0, 255, (h, w)).astype(np.float32), (0, 0), sigma)
    return cv2.normalize(t, None, 0, 255, cv2.NORM_MINMAX)


def _render(tex_x, disp):
    """Left and right views of a smooth surface: left pixel (y, x) shows texture column x, right
    pixel x - d(y, x) the same point. ``x - d(x)`` increases with x (slopes below 1 px / px), so
    each right pixel's texture column is found by inverting it with linear interpolation."""
    h, w = disp.shape
    cols = np.arange(tex_x.shape[1], dtype=np.float64)
    right = np.zeros((h, w), np.float64)
    xs = np.arange(w, dtype=np.float64)
    for y in range(h):
        seen_at = np.interp(xs, xs - disp[y], xs)   # left column seen by right column xs
        right[y] = np.interp(seen_at, cols, tex_x[y])
    return tex_x[:, :w], right


def _layers(tex, h, w, layers):
    """Views of fronto-parallel layers ``(mask_left, d)``, nearest last: the right pixel ``xr``
    sees texture column ``xr + d`` of the nearest layer covering it."""
    left = tex[:, :w].copy()
    right = tex[:, layers[0][1]:layers[0][1] + w].copy()
    truth = np.full((h, w), float(layers[0][1]), np.float32)
    for mask, d in layers[1:]:
        left[mask] = tex[:, :w][mask]
        truth[mask] = d
        shifted = np.zeros_like(mask)
        shifted[:, :w - d] = mask[:, d:]
        right[shifted] = tex[:, d:d + w][shifted]
    return left, right, truth


def _pair(disp, seed=0):
    h, w = disp.shape
    tex = _texture(h, w + 64, seed)
    left, right = _render(tex, disp)
    return np.round(left).astype(np.uint8), np.round(right).astype(np.uint8)


def _bad2_matched(d, truth, mask):
    ok = np.isfinite(d) & mask
    return 100.0 * float(np.mean(np.abs(d[ok] - truth[ok]) > 2)), 100.0 * float(ok.sum() / mask.sum())


@pytest.fixture(scope="module")
def slanted():
    h, w = 72, 120
    xx = np.arange(w, dtype=np.float32)[None, :].repeat(h, 0)
    truth = 8.0 + 0.05 * xx + 0.03 * np.arange(h, dtype=np.float32)[:, None]
    return truth, _pair(truth)


def test_slanted_plane(slanted):
    truth, (left, right) = slanted
    d, conf = semi_global(left, right, 0, 24)
    mask = np.zeros_like(truth, bool)
    mask[4:-4, 24:-4] = True          # columns 0..23 may have no partner for d up to 23
    bad, density = _bad2_matched(d, truth, mask)
    # a smooth slant (0.05 px / px) costs SGM only its P1 steps: exact to well under 2 px
    assert bad < 1.0 and density > 90
    err = np.abs(d - truth)[mask & np.isfinite(d)]
    assert np.median(err) < 0.3       # sub-pixel: the parabola halves the 0.5 px rounding
    assert conf.min() >= 0 and conf.max() <= 1
    assert np.all(conf[~np.isfinite(d)] == 0)


@pytest.mark.parametrize("slope", [0.12, -0.12])
def test_slant_in_y_is_unbiased(slope):
    # a floor seen from above: the disparity grows 0.12 px per row (the demo's floor: 0.11).
    # Paths from one vertical side only (the former single top-down sweep) lag behind the slant
    # and pulled the winner towards the rows above: median signed error -0.12 px for +0.12,
    # +0.11 for -0.12 (seeds 0-2), which scaled the demo's objects by ~1 %. With paths from
    # both sides the lag cancels: |median| <= 0.01 px measured; 0.04 leaves room for texture
    h, w = 96, 120
    truth = (14.0 + slope * (np.arange(h, dtype=np.float32)[:, None] - h / 2)).repeat(w, 1)
    left, right = _pair(truth, seed=1)
    d, _ = semi_global(left, right, 0, 28)
    mask = np.zeros_like(truth, bool)
    mask[4:-4, 28:-4] = True
    ok = mask & np.isfinite(d)
    assert ok.sum() > 0.9 * mask.sum()
    assert abs(np.median((d - truth)[ok])) < 0.04


def test_fronto_parallel_step():
    h, w = 64, 120
    near = np.zeros((h, w), bool)
    near[:, 60:] = True                   # near surface (d = 18) on the right half
    left, right, truth = _layers(_texture(h, w + 64, 3), h, w, [(None, 6), (near, 18)])
    d, _ = semi_global(np.round(left).astype(np.uint8), np.round(right).astype(np.uint8), 0, 24)
    mask = np.zeros_like(truth, bool)
    mask[4:-4, 10:-4] = True
    mask[:, 46:64] = False                # occluded in the right view (48..59) and the edge
    bad, density = _bad2_matched(d, truth, mask)
    # SGM keeps the step sharp: the P2 jump is paid once per path at the edge
    assert bad < 1.0 and density > 85


def noisy_wall_scene(sigma=2.0, gradient=(0.0, 0.0)):
    """A flat grey wall (d = 10) with camera noise ``sigma`` grey levels behind a textured box
    (d = 26); ``gradient`` (grey levels per px in x, y) lights the wall unevenly (128 at the
    centre of the wall's texture). Returns left, right (uint8), the exact disparity and the
    pixels whose partner is inside the right view for every searched d (0..47)."""
    rng = np.random.RandomState(7)
    h, w = 96, 160
    box = np.zeros((h, w), bool)
    box[30:70, 70:120] = True
    tex = _texture(h, w + 64, 11)
    yy, xx = np.mgrid[0:h, 0:w + 64].astype(np.float32)
    tex_wall = 128.0 + gradient[0] * (xx - (w + 64) / 2) + gradient[1] * (yy - h / 2)
    left, right, truth = _layers(tex_wall, h, w, [(None, 10)])
    bl, br, _ = _layers(tex, h, w, [(None, 10), (box, 26)])
    shifted = np.zeros_like(box)
    shifted[:, :w - 26] = box[:, 26:]
    left[box], right[shifted], truth[box] = bl[box], br[shifted], 26
    left = np.clip(left + rng.normal(0, sigma, left.shape), 0, 255).round().astype(np.uint8)
    right = np.clip(right + rng.normal(0, sigma, right.shape), 0, 255).round().astype(np.uint8)
    valid = np.ones_like(box)
    valid[:, :48] = False
    return left, right, truth, valid


# sigma 2 is the wall; 0.5 (below the grey step: most census comparisons are ties, the
# codes nearly empty and cheap at every disparity), 1 and 4 are other cameras. Before the
# unmatchable test judged the census cost against unrelated codes of the window's bit density
# and counted texture from 3 noise deviations, 0.5, 1 and 4 kept 61 %, 2.9 % and 5.8 % wrong
# matches
# a lighting gradient (0.5 grey levels per row; per row and column) sets the census bits that
# compare rows (and columns) the same way at every disparity: the winner's census cost stays at
# 0.1 to 0.3 of the bits, far below unrelated codes', as on the white wall behind the
# Bumblebee2's chair02. Before the blank test (docs/matching.md "Real walls") the walls kept
# 71, 65, 0.7 and 0 % (vertical) and 73, 69, 46 and 0 % (diagonal) wrong matches at sigma 0.5,
# 1, 2 and 4
@pytest.mark.parametrize("gradient", [(0.0, 0.0), (0.0, 0.5), (0.5, 0.5)],
                         ids=["even", "vertical", "diagonal"])
@pytest.mark.parametrize("sigma", [2.0, 0.5, 1.0, 4.0])
def test_noisy_untextured_wall_never_matches_confidently(sigma, gradient):
    """Every finite (matched) disparity must be right: noise on the wall must be rejected
    rather than matched, whatever the camera's noise and the wall's lighting."""
    left, right, truth, valid = noisy_wall_scene(sigma, gradient)
    box = truth == 26
    shifted = np.zeros_like(box)
    shifted[:, :-26] = box[:, 26:]
    d, _ = semi_global(left, right, 0, 48)
    ok = np.isfinite(d) & valid
    # the bar: matched (not filled) pixels have bad-2 <= 1 %
    assert 100.0 * np.mean(np.abs(d[ok] - truth[ok]) > 2) <= 1.0
    inner = np.zeros_like(box)
    inner[34:66, 74:116] = True
    assert np.isfinite(d[inner]).mean() > 0.8           # the textured box is matched
    wall = valid & ~box & ~shifted
    wall[26:74, 40:124] = False                         # away from the box and its occlusion
    assert np.isfinite(d[wall]).mean() < 0.05           # the wall is left to the fill


def _jpeg(grey, quality):
    """``grey`` through OpenCV's JPEG encoder and decoder (deterministic for a given build)."""
    import cv2

    ok, buf = cv2.imencode(".jpg", grey, [cv2.IMWRITE_JPEG_QUALITY, quality])
    assert ok
    return cv2.imdecode(buf, cv2.IMREAD_GRAYSCALE)


# the same walls saved as JPEG: the 8 x 8 block grid, fixed to the image, steps the intensity at
# the block boundaries (horizontal "signal" that matches at disparities that are multiples of 8)
# and compression removes the noise of some smooth blocks, so the quietest windows no longer
# measure the camera. Before the block grid entered the blank test (docs/matching.md "JPEG
# walls") 13 of these 16 failed: 18 to 73 % (quality 75) and 0 to 52 % (quality 90) wrong
# matches beyond the box's block; 7 still failed before the blank regions were judged by the
# evidence of their own codes (blank_cost_ref: the noise-free walls at 0.5 and 1, quality 75,
# and 0.5, quality 90, then 73, 64 and 39 % wrong)
# what is left (typical: the codes' census cost at the disparities but the winner's, a fraction
# of the bits, over the wall's blank region; tests measured at blank_cost_ref 0.1)
_LIT = ("the lighting gradient's quantisation steps give the wall codes that cost 0.15 to 0.26 of "
        "the bits at every disparity (above blank_cost_ref 0.1; 0.4 cleans the wall but rejects "
        "textured JPEG walls that SGM matches from their edges, Middlebury Piano)")
_AT_BOUND = ("compression kept the noise (codes cost 0.41 to 0.45 of the bits everywhere) and the "
             "region's mean peak ratio is 0.150, at blank_peak_frac")
_JPEG_FAILING = {(75, 2.0, 0.0): _AT_BOUND, (75, 0.5, 0.5): _LIT, (75, 1.0, 0.5): _LIT,
                 (75, 4.0, 0.5): _AT_BOUND}
_JPEG_CASES = [pytest.param(q, s, g, id=f"q{q}-{s}-{'lit' if g[0] else 'even'}",
                            marks=[pytest.mark.xfail(strict=True,
                                                     reason=_JPEG_FAILING[(q, s, g[0])])]
                            if (q, s, g[0]) in _JPEG_FAILING else [])
               for q in (75, 90) for s in (0.5, 1.0, 2.0, 4.0) for g in ((0.0, 0.0), (0.5, 0.5))]


@pytest.mark.parametrize("quality, sigma, gradient", _JPEG_CASES)
def test_jpeg_wall_never_matches_confidently(quality, sigma, gradient):
    import cv2

    left, right, truth, valid = noisy_wall_scene(sigma, gradient)
    d, _ = semi_global(_jpeg(left, quality), _jpeg(right, quality), 0, 48)
    box = truth == 26
    # compression spreads the box's edge over the whole 8 x 8 block holding it (ringing): up
    # to 7 px of wall beside the box carry its structure in both views and take its disparity
    # (a silhouette one block wide, 0 to 8 % of the matched pixels), which no census window
    # can tell from the box; the issue is the wall's random matches, judged beyond that block
    near = cv2.dilate(box.astype(np.uint8), np.ones((17, 17), np.uint8)).astype(bool) & ~box
    ok = np.isfinite(d) & valid & ~near
    # the bar: matched (not filled) pixels have bad-2 <= 1 %
    assert 100.0 * np.mean(np.abs(d[ok] - truth[ok]) > 2) <= 1.0
    inner = np.zeros_like(box)
    inner[34:66, 74:116] = True
    # the textured box is matched (94 to 100 % measured; its block-boundary columns are
    # signal like any other there)
    assert np.isfinite(d[inner]).mean() > 0.8
    shifted = np.zeros_like(box)
    shifted[:, :-26] = box[:, 26:]
    wall = valid & ~box & ~shifted
    wall[26:74, 40:124] = False
    assert np.isfinite(d[wall]).mean() < 0.05           # the wall is left to the fill


def _rectified(image, nearest=False):
    """``image`` resampled as a rectification does (cv2.remap's bilinear interpolation, as the
    rectify stage uses): 0.5 degrees of rotation and 5 % zoom about the centre."""
    import cv2

    h, w = image.shape
    turn = cv2.getRotationMatrix2D((w / 2, h / 2), 0.5, 1.05)
    return cv2.warpAffine(image, turn, (w, h), borderMode=cv2.BORDER_REPLICATE,
                          flags=cv2.INTER_NEAREST if nearest else cv2.INTER_LINEAR)


# the JPEG walls rectified: the resampling smears the block grid (none is found) and its
# bilinear weights smooth the noise by a factor that changes with the sub-pixel phase, 1 to 1/12
# of the energy of I(x-1) - 2 I(x) + I(x+1) (the 5 % zoom: a period of 20 px), so the quietest
# windows under-read the noise elsewhere; where compression kept some of the noise the wall then
# reads as signal and SGM carries the box's disparity (27 px) over it. Before blank_cost_ref 9
# of the 12 failed (all but quality 90 at noise 1, and at noise 2 on the even wall); the three
# noise-free walls it cleans had 26 to 80 % of the wall away from the box matched
_SMOOTHED = ("the rectification's interpolation smooths the noise by a factor of 1 to 12 that "
             "changes with the sub-pixel phase: where compression kept noise only 36 to 45 % of the "
             "image reads blank, the rest of the wall as signal (docs/matching.md, JPEG walls)")
_RECTIFIED_FAILING = {(75, 0.5, 0.5): _LIT, (75, 1.0, 0.5): _LIT, (75, 2.0, 0.0): _SMOOTHED,
                      (75, 2.0, 0.5): _SMOOTHED, (90, 2.0, 0.5): _SMOOTHED,
                      (90, 0.5, 0.5): _LIT.replace("0.15 to 0.26", "0.11 to 0.19")}
_RECTIFIED_CASES = [
    pytest.param(q, s, g, id=f"q{q}-{s}-{'lit' if g[0] else 'even'}",
                 marks=[pytest.mark.xfail(strict=True, reason=_RECTIFIED_FAILING[(q, s, g[0])])]
                 if (q, s, g[0]) in _RECTIFIED_FAILING else [])
    for q in (75, 90) for s in (0.5, 1.0, 2.0) for g in ((0.0, 0.0), (0.5, 0.5))]


@pytest.mark.parametrize("quality, sigma, gradient", _RECTIFIED_CASES)
def test_rectified_jpeg_wall_never_matches_confidently(quality, sigma, gradient):
    import cv2

    left, right, truth, valid = noisy_wall_scene(sigma, gradient)
    d, _ = semi_global(_rectified(_jpeg(left, quality)), _rectified(_jpeg(right, quality)), 0, 48)
    box = truth == 26
    shifted = np.zeros_like(box)
    shifted[:, :-26] = box[:, 26:]
    away = valid & ~box & ~shifted
    away[26:74, 40:124] = False                     # as in the unrectified test
    inner = np.zeros_like(box)
    inner[34:66, 74:116] = True
    # the masks and the exact disparity follow the pixels: nearest neighbour, disparities x 1.05
    # (the rotation's 0.5 degrees change them by 0.004 %)
    truth = _rectified(truth, nearest=True) * 1.05
    box, away, inner = (_rectified(m.astype(np.uint8), nearest=True).astype(bool)
                        for m in (box, away, inner))
    valid = _rectified(valid.astype(np.uint8), nearest=True).astype(bool)
    valid[:, :48] = False                           # every searched partner inside the image
    near = cv2.dilate(box.astype(np.uint8), np.ones((17, 17), np.uint8)).astype(bool) & ~box
    ok = np.isfinite(d) & valid & ~near
    # the bar: matched (not filled) pixels have bad-2 <= 1 %
    assert 100.0 * np.mean(np.abs(d[ok] - truth[ok]) > 2) <= 1.0
    # the textured box keeps its matches (100 % of its interior measured in every case)
    assert np.isfinite(d[inner]).mean() > 0.8
    assert np.isfinite(d[away & valid]).mean() < 0.05   # the wall is left to the fill


def test_mean_cost_against_brute_force():
    """sgm.mean_cost: the mean 5 x 5 census cost over the disparities at least 2 from the winner
    whose partner square is inside the right image, against a direct numpy computation; half the
    bits on unrelated noise, 0 on a surface without noise (every code empty)."""
    from workflow.core.sgm import census_codes, mean_cost

    rng = np.random.RandomState(5)
    h, w, d_min, n_disp = 18, 40, -2, 10
    left = rng.randint(0, 256, (h, w)).astype(np.uint8)
    right = rng.randint(0, 256, (h, w)).astype(np.uint8)
    cl, cr = census_codes(left, 4, 3), census_codes(right, 4, 3)
    win = rng.randint(-1, n_disp, (h, w)).astype(np.int16)
    need = rng.rand(h, w) < 0.7
    got = mean_cost(cl, cr, win, d_min, n_disp, 2, need)
    pop = np.bitwise_count
    for y in range(h):
        for x in range(w):
            ys, xs = slice(max(0, y - 2), y + 3), range(max(0, x - 2), min(w, x + 3))
            vals = [np.mean([pop(cl[ys, xx] ^ cr[ys, xx - d_min - di]) for xx in xs])
                    for di in range(n_disp) if abs(di - win[y, x]) >= 2
                    and min(xs) - d_min - di >= 0 and max(xs) - d_min - di < w]
            want = np.mean(vals) if need[y, x] and win[y, x] >= 0 and vals else np.inf
            assert got[y, x] == pytest.approx(want, rel=1e-5) if np.isfinite(want) \
                else not np.isfinite(got[y, x])
    # unrelated noise: half the 62 bits (3 bits: the scatter of a mean over few windows)
    assert abs(float(np.median(got[np.isfinite(got)])) - 31) < 3
    flat = census_codes(np.full((h, w), 128, np.uint8), 4, 3)
    assert np.all(mean_cost(flat, flat, np.zeros((h, w), np.int16), 0, 8, 2,
                            np.ones((h, w), bool))[:, 12:] == 0)


def test_mean_cost_bytes_of_the_per_sample_means():
    """sgm.mean_cost sums the square's costs over the samples as integers (a box sum of the
    per-pixel sums, less the samples next to the winner; running sums over the samples at
    the borders); its float32 result is exactly that of averaging the per-sample square means
    one by one in float64, the former arithmetic, here computed directly: sampled disparities
    (stride 3), a negative d_min (partners leave the image at both borders), square sides 5
    and 3, and pixels of both kinds, whole and at the borders."""
    from workflow.core.sgm import MEAN_COST_SAMPLES, census_codes, mean_cost

    rng = np.random.RandomState(11)
    h, w, d_min, n_disp = 14, 130, -5, 70
    stride = -(-n_disp // MEAN_COST_SAMPLES)
    assert stride == 3
    left = rng.randint(0, 256, (h, w)).astype(np.uint8)
    right = rng.randint(0, 256, (h, w)).astype(np.uint8)
    cl, cr = census_codes(left, 4, 3), census_codes(right, 4, 3)
    win = rng.randint(-1, n_disp, (h, w)).astype(np.int16)
    need = rng.rand(h, w) < 0.8
    ds = range(0, n_disp, stride)
    pc = np.zeros((len(ds), h, w), np.int64)       # cost of each pixel at each sample
    for i, di in enumerate(ds):
        d = d_min + di
        xs = np.arange(max(0, d), min(w, w + d))
        pc[i][:, xs] = np.bitwise_count(cl[:, xs] ^ cr[:, xs - d])
    for half in (2, 1):
        got = mean_cost(cl, cr, win, d_min, n_disp, half, need)
        want = np.full((h, w), np.inf, np.float32)
        for y in range(h):
            lo, hi = max(0, y - half), min(h, y + half + 1)
            for x in range(w):
                x0, x1 = max(0, x - half), min(w, x + half + 1)
                if not need[y, x] or win[y, x] < 0:
                    continue
                n, total, count = (hi - lo) * (x1 - x0), 0.0, 0
                for i, di in enumerate(ds):
                    d = d_min + di
                    if abs(di - win[y, x]) < 2 or x0 - d < 0 or x1 - 1 - d >= w:
                        continue
                    total += int(pc[i, lo:hi, x0:x1].sum()) / n
                    count += 1
                if count:
                    want[y, x] = total / count
        assert np.isfinite(want).sum() > 0.5 * h * w
        np.testing.assert_array_equal(got, want)


def test_block_grid_is_found_only_where_compression_left_it():
    """The grid of a JPEG wall is found, at its phase when the image was cropped after
    compression; an image that was never compressed, or was resampled after it (a
    rectification), has none."""
    import cv2

    from workflow.core.sgm import block_grid, second_difference

    ratio = SgmOptions().block_grid_ratio
    left, _, _, _ = noisy_wall_scene(2.0, (0.5, 0.5))
    jpeg = _jpeg(left, 90)
    assert block_grid(second_difference(jpeg), ratio) == 0
    assert block_grid(second_difference(jpeg[:, 3:]), ratio) == 5    # boundaries at 8k - 3
    assert block_grid(second_difference(left), ratio) is None
    # a rectification: 0.5 degrees and 5 % zoom (the period 8.4 px drifts a block over the image)
    turn = cv2.getRotationMatrix2D((80, 48), 0.5, 1.05)
    assert block_grid(second_difference(cv2.warpAffine(jpeg, turn, (160, 96))), ratio) is None
    assert block_grid(second_difference(_texture(96, 160, 4).round()), ratio) is None
    assert block_grid(second_difference(jpeg), 0.0) is None           # off


@pytest.mark.parametrize("sigma", [0.6, 2.0, 5.0])
def test_horizontal_snr_is_one_on_noise_whatever_the_camera(sigma):
    """The noise is estimated from the image itself: windows of noise alone read about 1,
    whether or not the noise rides on a lighting ramp, and clipped pixels (no noise) do not
    pull the estimate down; texture reads far above."""
    from workflow.core.sgm import horizontal_snr

    rng = np.random.RandomState(3)
    h, w = 120, 200
    yy, xx = np.mgrid[0:h, 0:w].astype(np.float32)
    ramp = 100 + 0.3 * xx + 0.2 * yy
    grey = np.clip(ramp + rng.normal(0, sigma, (h, w)), 0, 255).round()
    grey[:, :30] = 255                                   # a saturated band
    grey[:, 150:] = _texture(h, 50, 5)                   # a textured band
    snr = horizontal_snr(grey.astype(np.uint8), (7, 9))
    noise = snr[10:-10, 40:140]
    # mean 1 by construction of the estimate (the quietest 1 % over their white-noise ratio);
    # 0.15: rounding to integers at sigma 0.6 and the estimate's own scatter
    assert abs(float(np.median(noise)) - 1.0) < 0.15
    # blank at the default 1.66 (the 99th percentile of white noise's windows); 0.97: the
    # estimate's own scatter
    assert np.mean(noise <= SgmOptions().blank_snr) > 0.97
    assert np.mean(snr[10:-10, 160:-5] > 2.0) > 0.9      # texture is not, even at sigma 5


def test_deterministic_and_thread_independent(slanted):
    import numba

    _, (left, right) = slanted
    big_l, big_r = np.tile(left, (3, 1)), np.tile(right, (3, 1))   # > 1 band
    assert len(band_edges(big_l.shape[0])) > 2
    a = semi_global(big_l, big_r, 0, 24)
    b = semi_global(big_l, big_r, 0, 24)
    before = numba.get_num_threads()
    numba.set_num_threads(1)
    try:
        c = semi_global(big_l, big_r, 0, 24)
    finally:
        numba.set_num_threads(before)
    for x, y in ((a, b), (a, c)):
        assert x[0].tobytes() == y[0].tobytes() and x[1].tobytes() == y[1].tobytes()


def test_named_methods_and_options():
    # `window` is sgm-census (docs/matching.md "window is sgm-census"); census-box stays named
    assert METHODS["window"] is METHODS["sgm-census"]
    assert "census-box" in METHODS
    assert "sgm-census" in METHODS and "sgm-planefill" in METHODS
    left = np.zeros((20, 30), np.uint8)
    with pytest.raises(ValueError, match="no option window_px"):
        METHODS["sgm-census"](left, left, 0, 8, window_px=5)
    assert SgmOptions(census_width_px=9, census_height_px=9).check().startswith("census window")
    assert SgmOptions().check() is None


def test_match_stage_refuses_window_options_for_the_semi_global_method():
    from workflow.stages.match import MatchParams

    key, msg, _ = MatchParams(method="sgm-census", window_px=5).check()
    assert key == "window_px" and "census-box" in msg
    assert MatchParams(method="sgm-census", fill=False, median_px=5).check() is None
    # `window` is the semi-global matcher: its window keys are refused the same way
    key, msg, _ = MatchParams(method="window", window_px=5).check()
    assert key == "window_px" and "census-box" in msg
    assert MatchParams(method="census-box", window_px=5).check() is None


def test_planefill_views_after_the_sweep_give_the_same_bytes(monkeypatch):
    """Large pairs start the fill's views after the semi-global sweep (``after_sweep``), small
    ones before the matcher: a schedule only, so both give the bytes of the plain fill."""
    import cv2

    import workflow.core.stereo_methods as sm
    from workflow.core.mondrian import fill, range_top

    tex = _texture(90, 160 + 24, 5).astype(np.uint8)
    left = cv2.cvtColor(np.ascontiguousarray(tex[:, :160]), cv2.COLOR_GRAY2BGR)
    right = cv2.cvtColor(np.ascontiguousarray(tex[:, 12:172]), cv2.COLOR_GRAY2BGR)
    base = METHODS["window"](left, right, 0, 24)
    dense, source = fill(left, right, base.disparity, base.confidence, 0, range_top(24))
    from workflow.core import sgm

    calls = []
    real = sgm.semi_global

    def spy(*a, **k):
        calls.append(a[5] if len(a) > 5 else k.get("after_sweep"))
        return real(*a, **k)

    monkeypatch.setattr(sgm, "semi_global", spy)
    for limit in (0, 2**21):                     # 0: every pair counts as large
        monkeypatch.setattr(sm, "OVERLAP_MAX_PIXELS", limit)
        got = sm.METHODS["window-planefill"](left, right, 0, 24)
        assert got.disparity.tobytes() == dense.tobytes()
        assert got.source.tobytes() == source.tobytes()
    assert calls[0] is not None and calls[1] is None    # after the sweep, then before matching
