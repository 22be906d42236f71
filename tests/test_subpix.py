"""Sub-pixel fit of the semi-global matcher (core.subpix, sgm.subpixel) with exact truth."""

from __future__ import annotations

import numpy as np
import pytest

from tests.test_refine import slanted_plane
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
