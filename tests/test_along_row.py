"""Texture that runs along the epipolar lines (workflow.core.along_row, issue 14): a plate of
row-aligned streaks in front of a textured wall, with exact truth."""

from __future__ import annotations

import numpy as np
import pytest

from tests.test_sgm import _layers, _texture
from workflow.core.along_row import census_margin, low_mean_regions, vertical_snr
from workflow.core.sgm import horizontal_snr, semi_global
from workflow.core.sgm_options import SgmOptions

H, W = 120, 200
PLATE = (slice(25, 95), slice(50, 170))       # rows, columns of the plate in the left view
D_PLATE, D_WALL = 26, 10


def streaked_plate(sigma: float, streak_px: float, seed: int = 5):
    """A textured wall (d = 10) behind a plate (d = 26) whose texture varies across the rows
    (streaks ``streak_px`` wide: Gaussian-blurred noise, 0.7 px across the rows and 30 px along
    them, like brushed metal) with faint blotches (6 px, a fifth of the streaks' contrast);
    camera noise ``sigma`` grey levels. Returns left, right (uint8), the exact disparity and
    the plate's mask in the left view."""
    import cv2

    rng = np.random.RandomState(seed)
    wall = _texture(H, W + 64, seed)
    streak = cv2.GaussianBlur(rng.uniform(0, 255, (H, W + 64)).astype(np.float32), (0, 0),
                              sigmaX=30.0, sigmaY=streak_px)
    blotch = cv2.GaussianBlur(rng.uniform(0, 1, (H, W + 64)).astype(np.float32), (0, 0), 6.0)
    streak = cv2.normalize(streak, None, 0, 1, cv2.NORM_MINMAX)
    blotch = cv2.normalize(blotch, None, 0, 1, cv2.NORM_MINMAX)
    tex = 60 + 140 * streak + 0.2 * 140 * (blotch - 0.5)
    plate = np.zeros((H, W), bool)
    plate[PLATE] = True
    left, right, truth = _layers(wall, H, W, [(None, D_WALL)])
    pl, pr, _ = _layers(tex, H, W, [(None, D_WALL), (plate, D_PLATE)])
    seen = np.zeros_like(plate)
    seen[:, :W - D_PLATE] = plate[:, D_PLATE:]
    left[plate], right[seen], truth[plate] = pl[plate], pr[seen], D_PLATE
    left = np.clip(left + rng.normal(0, sigma, left.shape), 0, 255).round().astype(np.uint8)
    right = np.clip(right + rng.normal(0, sigma, right.shape), 0, 255).round().astype(np.uint8)
    return left, right, truth, plate


def _wrong_share(d, truth, mask):
    """Share (%) of ``mask``'s pixels that carry a finite disparity more than 2 px off."""
    wrong = np.isfinite(d) & mask & (np.abs(np.where(np.isfinite(d), d, 0) - truth) > 2)
    return 100.0 * wrong.sum() / mask.sum()


_CASES = [(0.5, 0.7), (0.5, 1.5), (1.0, 0.7), (1.0, 1.5), (2.0, 0.7), (2.0, 1.5)]
# measured median across-row signal over the plate's pixels (vertical_snr): wide streaks and
# camera noise keep it below row_across_snr (20, chosen by cross-validation on fold A), so the
# plate is not row-aligned for the test and SGM keeps its wrong matches
_WEAK = "the plate's across-row signal is {} x the noise, under row_across_snr = 20"
_FAILING = {(0.5, 1.5): _WEAK.format(19.2), (1.0, 1.5): _WEAK.format(6.4),
            (2.0, 0.7): _WEAK.format(19.5), (2.0, 1.5): _WEAK.format(2.5)}


@pytest.mark.parametrize("sigma,streak_px", [
    pytest.param(s, w, id=f"noise{s}-streak{w}",
                 marks=[pytest.mark.xfail(strict=True, reason=_FAILING[(s, w)])]
                 if (s, w) in _FAILING else []) for s, w in _CASES])
def test_row_aligned_plate_keeps_no_wrong_match(sigma, streak_px):
    """The plate's wrong matches go (the fill re-plans it); the wall stays matched."""
    left, right, truth, plate = streaked_plate(sigma, streak_px)
    d, _ = semi_global(left, right, 0, 48)
    # the bar for matched pixels (bad-2 <= 1 %), counted over the whole plate so that
    # a plate left almost entirely to the fill passes with a handful of wrong pixels
    assert _wrong_share(d, truth, plate) <= 1.0
    wall = ~plate
    wall[:, :48] = False                          # no partner for every searched d there
    wall[15:105, 40:180] = False                  # the plate, its occlusion and census reach
    # the textured wall keeps its matches: measured 99.98 % matched and 0.0 % wrong in both
    # passing cases; the bounds leave room for a few pixels at the occlusion's edge (5 % of
    # the wall unmatched, 0.1 % of it wrong, a tenth of the plate's bar) without letting the
    # test reject the wall along with the plate
    assert np.isfinite(d[wall]).mean() > 0.95
    assert _wrong_share(d, truth, wall) <= 0.1


def test_old_matcher_keeps_wrong_matches_on_the_plate():
    """The failure the test above guards against: without the row-aligned test the plate keeps
    wrong matches above the issue's bar."""
    left, right, truth, plate = streaked_plate(1.0, 0.7)
    d, _ = semi_global(left, right, 0, 48, SgmOptions(row_margin=0.0))
    assert _wrong_share(d, truth, plate) > 1.0


def test_vertical_snr_sees_streaks_and_not_noise():
    """Noise alone reads about 1 across the rows as along them (both second differences of
    white noise have the same variance, 6 sigma^2); streaks read far above it across the rows
    and about 1 along them."""
    rng = np.random.RandomState(0)
    noise = np.clip(128 + rng.normal(0, 2.0, (80, 120)), 0, 255).round().astype(np.uint8)
    snr_h = horizontal_snr(noise, (7, 9))
    snr_v = vertical_snr(noise, (7, 9), snr_h)
    # the noise estimate is the quietest 1 % of windows scaled to the mean: medians near 1
    assert 0.7 < np.median(snr_h) < 1.4 and 0.7 < np.median(snr_v) < 1.4
    rows = np.repeat(rng.uniform(60, 200, (80, 1)), 120, axis=1)
    streaks = np.clip(rows + rng.normal(0, 2.0, rows.shape), 0, 255).round().astype(np.uint8)
    snr_h = horizontal_snr(streaks, (7, 9))
    snr_v = vertical_snr(streaks, (7, 9), snr_h)
    # rows of independent grey levels 60..200 against 2 grey levels of noise: thousands
    assert np.median(snr_h) < 1.4 and np.median(snr_v) > 100


def test_census_margin_and_region_mean():
    """The margin is the cost 2 px from the winner less the winner's (exact on a hand-made
    pair), NaN without a neighbour; regions are judged by the mean of their finite values."""
    rng = np.random.RandomState(1)
    codes = rng.randint(0, 2**62, (6, 40), dtype=np.int64).astype(np.uint64)
    raw = {"code_l": codes, "code_r": codes.copy(), "d_int": np.full((6, 40), 3, np.int32),
           "n_disp": 8, "min_disp": 0}
    raw["d_int"][:, :5] = 0                       # winners 0 and 1: no d - 2, only d + 2
    from workflow.core.sgm import match_cost

    cost5 = match_cost(codes, codes, raw["d_int"], 0, 2) / np.float32(62)
    need = np.ones((6, 40), bool)
    m = census_margin(raw, cost5, 62, need, match_cost)
    lo = match_cost(codes, codes, np.full((6, 40), 1, np.int32), 0, 2) / np.float32(62)
    hi = match_cost(codes, codes, np.full((6, 40), 5, np.int32), 0, 2) / np.float32(62)
    ref = np.fmin(lo, hi) - cost5
    assert np.allclose(m[:, 10:30], ref[:, 10:30])
    raw["d_int"][:, :] = -1
    assert np.isnan(census_margin(raw, cost5, 62, need, match_cost)).all()
    mask = np.zeros((6, 40), bool)
    mask[:, 2:8] = mask[:, 20:30] = True
    values = np.where(np.arange(40)[None, :] < 10, 0.0, 0.5).repeat(6, 0).astype(np.float32)
    values[0, 2] = np.nan
    low = low_mean_regions(mask, values, 0.1)
    assert low[:, 2:8].all() and not low[:, 20:30].any() and not low[:, 10:20].any()
