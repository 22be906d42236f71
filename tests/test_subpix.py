"""Sub-pixel fit of the semi-global matcher (core.subpix, sgm.subpixel) with exact truth."""

from __future__ import annotations

import numpy as np
import pytest

from tests.test_refine import _texture, slanted_plane
from workflow.core.stereo_methods import METHODS
from workflow.core.subpix import offset


def test_each_fit_is_exact_on_its_own_cost_shape():
    s = np.linspace(-0.5, 0.5, 21, dtype=np.float32)
    k = np.array([-1, 0, 1], np.float32)[:, None]
    v = 3 + 2 * np.abs(k - s)                       # an L1-like (SAD, census) cost
    q = 3 + 2 * (k - s) ** 2                        # a quadratic (SSD-like) cost
    np.testing.assert_allclose(offset(*v, "equiangular"), s, atol=1e-6)
    np.testing.assert_allclose(offset(*q, "parabola"), s, atol=1e-6)
    # the parabola on the V is the locking curve s / (2 (1 - |s|)): pulled towards 0
    np.testing.assert_allclose(offset(*v, "parabola"), s / (2 * (1 - np.abs(s))), atol=1e-6)


def test_no_offset_where_the_costs_do_not_bend_up():
    cm = np.array([1.0, np.inf, 1.0, 3.0], np.float32)
    c0 = np.array([1.0, 0.5, 0.5, 1.0], np.float32)
    cp = np.array([1.0, 1.0, np.inf, 0.0], np.float32)
    for fit in ("parabola", "equiangular"):
        got = offset(cm, c0, cp, fit)
        assert got[:3].tolist() == [0, 0, 0]
        assert got[3] == 0.5                        # minimum beyond the neighbour: clipped


def _errors(method_opts):
    left, right, truth = slanted_plane()
    mask = np.zeros(truth.shape, bool)
    mask[6:-6, 30:-6] = True          # columns below 30 may have no partner (d up to 26)
    d = METHODS["sgm-census"](left, right, 0, 32, **method_opts).disparity
    ok = mask & np.isfinite(d)
    assert ok.sum() > 0.9 * mask.sum()
    e = (d - truth)[ok].astype(np.float64)
    # share of disparities within 0.1 px of a whole pixel: 20 % when the fractional parts of
    # the plane (d = 12.3 + 0.06 x + 0.04 y, every fraction equally often) are not locked
    frac = d[ok] - np.round(d[ok])
    return float(np.sqrt(np.mean(e * e))), 100 * float(np.mean(np.abs(frac) < 0.1))


#: The former default: the parabola on the 5 x 5 square.
FORMER = {"subpixel_fit": "parabola", "subpixel_window_px": 5, "subpixel_step_px": 1}


@pytest.fixture(scope="module")
def default_and_former():
    return _errors({}), _errors(FORMER)


def test_default_fit_does_not_lock_to_whole_pixels(default_and_former):
    (rms, lock), (rms_p, lock_p) = default_and_former
    # measured (noise 1 grey level): the parabola on the 5 x 5 square RMS 0.077 px, 32.5 %
    # within 0.1 px of a whole pixel (locked); the equiangular fit on the 5 x 5 square 0.051 px,
    # 18.9 %; on the sparse 9 x 9 square (the default) 0.041 px, 17.6 % (flat: 20 %). The bounds
    # sit between the parabola and the default with room for other noise draws
    assert 15 < lock < 24, lock
    assert rms < 0.056, rms
    assert lock_p > 28 and rms_p > 0.068       # the parabola, kept as a named choice


def test_match_stage_keys_name_the_problem():
    from workflow.core.errors import ConfigError
    from workflow.core.options import params_from_mapping
    from workflow.stages.match import MatchParams

    former = params_from_mapping(MatchParams, FORMER, key="stages.match")
    assert former.overrides() == FORMER
    with pytest.raises(ConfigError, match="half the side must be a multiple"):
        params_from_mapping(MatchParams, {"subpixel_window_px": 7, "subpixel_step_px": 2},
                            key="stages.match")
    with pytest.raises(ConfigError, match="choose method window"):
        params_from_mapping(MatchParams, {"method": "census-box", "subpixel_fit": "parabola"},
                            key="stages.match")
    assert params_from_mapping(MatchParams, {"subpixel_centre_px": 1},
                               key="stages.match").overrides() == {"subpixel_centre_px": 1}
    with pytest.raises(ConfigError, match="subpixel_centre_px"):
        params_from_mapping(MatchParams, {"subpixel_centre_px": 4}, key="stages.match")
    with pytest.raises(ConfigError, match="choose method window"):
        params_from_mapping(MatchParams, {"method": "census-box", "subpixel_centre_px": 1},
                            key="stages.match")


def _steep_weak_plane(seed):
    """A plane slanted down the rows as a floor seen obliquely, d = 12.3 + 0.2 y, with a weak
    texture (+-20 grey levels) under 2 grey levels of camera noise: the census costs of
    neighbouring disparities differ little, so SGM's P1 holds its winner on whole-pixel steps
    (the Bumblebee2 floors). Views as in tests.test_refine.slanted_plane: exact, not
    interpolated."""
    y, x = np.mgrid[0:100, 0:160].astype(np.float64)
    d0, gy = 12.3, 0.2
    left = 128 + (_texture(x, y) - 128) * 0.2
    right = 128 + (_texture(x + d0 + gy * y, y) - 128) * 0.2
    rng = np.random.default_rng(seed)

    def camera(img):
        return np.clip(np.rint(img + rng.normal(0, 2.0, img.shape)), 0, 255).astype(np.uint8)
    return camera(left), camera(right), (d0 + gy * y).astype(np.float32)


@pytest.fixture(scope="module")
def steep_plane():
    left, right, truth = _steep_weak_plane(0)
    got = {c: METHODS["sgm-census"](left, right, 0, 40, subpixel_centre_px=c).disparity
           for c in (0, 1)}
    mask = np.zeros(truth.shape, bool)
    mask[6:-6, 40:-6] = True          # columns below 40 may have no partner (d up to 32)
    return got, truth, mask


def _half(d):
    """Share (%) of values exactly half-way between whole pixels: the fits clipped at 0.5."""
    return 100 * float(np.mean(np.abs(np.abs(d - np.floor(d)) - 0.5) < 1e-4))


def test_centred_fit_removes_the_clip_plateaus_on_a_steep_plane(steep_plane):
    got, truth, mask = steep_plane
    ok = mask & np.isfinite(got[0]) & np.isfinite(got[1])
    assert ok.sum() > 0.95 * mask.sum()
    old, new = got[0][ok], got[1][ok]
    rms = {c: float(np.sqrt(np.mean((got[c][ok] - truth[ok]) ** 2))) for c in (0, 1)}
    # measured (seeds 0, 1, 2): around the winner 24 % of the values sit at exactly d +- 0.5
    # (the clip; 20 % of a plane's fractions lie within 0.1 px of it, none exactly on it),
    # centred 0.7 %; RMS 0.197 -> 0.186, 0.188 -> 0.179, 0.197 -> 0.188 px. The bounds leave
    # room for other noise draws and still fail a fit that piles at the clip
    assert _half(old) > 15, _half(old)
    assert _half(new) < 3, _half(new)
    assert rms[1] < 0.98 * rms[0], rms
    # where the former fit stopped at the clip, the data's minimum lay beyond it: there the
    # centred fit is clearly closer (measured RMS 0.221 -> 0.195 px)
    at_clip = np.abs(np.abs(old - np.floor(old)) - 0.5) < 1e-4
    e_old = np.sqrt(np.mean((old - truth[ok])[at_clip] ** 2))
    e_new = np.sqrt(np.mean((new - truth[ok])[at_clip] ** 2))
    assert e_new < 0.95 * e_old, (e_old, e_new)


def test_centred_fit_stays_within_its_reach_and_the_search_range(steep_plane):
    got, _, _ = steep_plane
    d_old, d_new = got[0], got[1]
    both = np.isfinite(d_old) & np.isfinite(d_new)
    assert np.array_equal(np.isfinite(d_old), np.isfinite(d_new))   # no test reads the offset
    # each is within half a pixel of its centre; the centres at most 1 px apart (the median
    # filter after the fit can pick another neighbour's value, so 2 px bounds both)
    assert np.abs(d_new[both] - d_old[both]).max() <= 2.0
    assert d_new[both].min() >= 0 and d_new[both].max() < 40      # inside [min, max)


def test_centred_costs_are_the_sparse_costs_around_the_centre():
    from workflow.core.sgm import census_codes
    from workflow.core.subpix_kernels import centred_costs, sparse_costs

    left, right, truth = slanted_plane(h=40, w=80)
    code_l, code_r = census_codes(left, 4, 3), census_codes(right, 4, 3)
    d_int = np.clip(np.rint(truth - 0.4), 0, 31).astype(np.int32)   # off by about 0.4 px
    d_int[0, :5] = -1                                               # no winner
    c, shift = centred_costs(code_l, code_r, d_int, 0, 32, 4, 2, 0)
    ref = sparse_costs(code_l, code_r, d_int, 0, 4, 2, np.array([-1, 0, 1], np.int64))
    np.testing.assert_allclose(c, ref, rtol=1e-6)                  # reach 0: the winner's costs
    assert not shift.any()
    c, shift = centred_costs(code_l, code_r, d_int, 0, 32, 4, 2, 2)
    assert set(np.unique(shift)) <= {-2, -1, 0, 1, 2} and not shift[0, :5].any()
    for j, s in enumerate((-1, 0, 1)):                              # the costs around the centre
        ref = sparse_costs(code_l, code_r, (d_int + shift).astype(np.int32), 0, 4, 2,
                           np.array([s], np.int64))[0]
        np.testing.assert_allclose(c[j][d_int >= 0], ref[d_int >= 0], rtol=1e-6)
    # where the walk stopped short of its reach, no neighbour beats the centre (or they tie)
    ok = (d_int >= 0) & (np.abs(shift) < 2)
    assert ok.sum() > 0.9 * (d_int >= 0).sum() and (shift != 0).any()
    stays = ((c[1] <= c[0]) & (c[1] <= c[2])) | (c[0] == c[2])
    assert stays[ok].all()


def test_sparse_offsets_are_the_bytes_of_the_numpy_fit():
    """The fused kernel (sgm.subpixel's sparse square, the default) against the numpy code it
    replaced: sparse_costs at -1, 0, 1 divided by the float32 bits, then subpix.valid and
    subpix.offset. Bit for bit (assert_array_equal, inf included), for both fits, with winners
    at -1 (none) and 0 (no lower neighbour), a negative d_min and noisy costs (offsets that
    reach the clip), so any float64 step or reordered operation in the kernel would show."""
    from workflow.core.sgm import census_codes
    from workflow.core.subpix import valid
    from workflow.core.subpix_kernels import sparse_costs, sparse_offsets

    left, right, truth = slanted_plane(h=40, w=80)
    rng = np.random.default_rng(5)
    noisy = np.clip(right + rng.normal(0, 6, right.shape), 0, 255).astype(np.uint8)
    code_l, code_r = census_codes(left, 4, 3), census_codes(noisy, 4, 3)
    d_min = -3
    d_int = np.clip(np.rint(truth - d_min + rng.normal(0, 0.7, truth.shape)), 0, 40)
    d_int = d_int.astype(np.int16)
    d_int[0, :5], d_int[1, :7] = -1, 0
    bits = np.float32(62)
    for fit in ("parabola", "equiangular"):
        cm, c0, cp = sparse_costs(code_l, code_r, d_int, d_min, 4, 2,
                                  np.array([-1, 0, 1], np.int64)) / bits
        whole = np.where(d_int >= 0, np.float32(d_min) + d_int, np.float32(np.inf))
        ok = valid(cm, c0, cp) & (d_int > 0)
        ref = np.where(ok, whole + offset(cm, c0, cp, fit), whole).astype(np.float32)
        got = sparse_offsets(code_l, code_r, d_int, d_min, 4, 2, bits, fit == "equiangular")
        np.testing.assert_array_equal(got, ref)
        off = np.abs(ref[ok] - whole[ok])
        assert ok.mean() > 0.5 and (off == 0.5).any() and ((off > 0) & (off < 0.5)).any()
    # long runs of one winner along the rows (the kernel then slides its sums by a column),
    # broken by a -1 and a 0 mid-run, and reaching both image borders (with d_min < 0 the
    # partners of the last columns leave the right image)
    runs = np.clip(np.rint(truth - d_min), 0, 40).astype(np.int16)
    runs[20, 30], runs[21, 40] = -1, 0
    assert (runs[:, 2:] == runs[:, :-2]).mean() > 0.5
    cm, c0, cp = sparse_costs(code_l, code_r, runs, d_min, 4, 2, np.array([-1, 0, 1], np.int64)) \
        / bits
    whole = np.where(runs >= 0, np.float32(d_min) + runs, np.float32(np.inf))
    ok = valid(cm, c0, cp) & (runs > 0)
    ref = np.where(ok, whole + offset(cm, c0, cp, "equiangular"), whole).astype(np.float32)
    np.testing.assert_array_equal(sparse_offsets(code_l, code_r, runs, d_min, 4, 2, bits, True),
                                  ref)
