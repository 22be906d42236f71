"""Per-pixel uncertainty of plane-filled pixels (core/fill_sigma.py, depth_trust.fill_sigma_px).

Exact synthetic geometry: a textured slanted plane whose matches are cut out in small patches
(the fill then fills them with the plane fitted to the rest), and a hand-made fill whose plane is
used beyond the disparity span of its support (an extrapolation).
"""

from __future__ import annotations

import numpy as np

from tests.synthetic import slanted_pair
from workflow.core import depth_trust as D
from workflow.core.camera import RectifiedGeometry
from workflow.core.fill_sigma import plane_support

F_PX, B_MM = 500.0, 100.0


def geometry(w, h):
    return RectifiedGeometry(f_px=F_PX, baseline_mm=B_MM, cx_px=w / 2, cy_px=h / 2,
                             cx_right_px=w / 2, image_size=(w, h))


def test_a_well_supported_plane_fill_is_trusted_and_accurate():
    from workflow.core.mondrian import PLANE, fill
    from workflow.core.stereo_methods import METHODS

    h, w = 120, 160
    left, right, truth = slanted_pair(h=h, w=w, a=0.05, b=0.03, c=80.0)
    res = METHODS["window"](left, right, 64, 112)
    disp, conf = res.disparity.copy(), res.confidence.copy()
    # cut 5 x 5 px holes into the matches on a 16 px grid: the fill has to fill them
    holes = np.zeros((h, w), bool)
    for y in range(12, h - 12, 16):
        for x in range(12, w - 12, 16):
            holes[y:y + 5, x:x + 5] = True
    disp[holes], conf[holes] = np.inf, 0.0
    info = {}
    dense, source = fill(left, right, disp, conf, 64, 112, info=info)
    sup = plane_support(dense, source, info)
    g = geometry(w, h)
    rows, cols = np.nonzero(holes & (source == PLANE))
    assert len(rows) > 0.5 * holes.sum()          # most of the holes are plane-filled
    z = F_PX * B_MM / dense[rows, cols]
    o = D.TrustOptions(fill_support=True)
    s = D.depth_sigma(z, np.c_[rows, cols], source[rows, cols], np.zeros(len(rows)), (), g, o,
                      plane_support=sup)
    z_true = F_PX * B_MM / truth[rows, cols]
    # a filled pixel within 3 px of a match on its plane, where that plane has the support the
    # model asks for (>= fill_min_matches matches), has sigma <= 0.41 + 3 x 0.063 = 0.6 px,
    # within the 1 % bound at d = 80-92 px (0.8-0.92 px): trusted. (A hole across a segment
    # border is farther from its own segment's matches.) With the flat 4.6 px none would be.
    dist = sup[rows, cols, 0]
    supported = (sup[rows, cols, 2] >= o.fill_min_matches) & (dist <= 3)
    assert supported.mean() > 0.5
    assert s.trusted[supported].all() and np.mean(s.trusted) > 0.5
    # and they are right: 95 % of the trusted ones within 2 % of their true depth (the bound's
    # 95 % convention), all within 4 %
    t = s.trusted.astype(bool)
    err = np.abs(z[t] - z_true[t]) / z_true[t]
    assert np.mean(err <= 0.02) >= 0.95 and err.max() < 0.04


def _one_plane_fill(h=60, w=200, span=(60.0, 64.0)):
    """A hand-made fill of one segment with the exact plane d = 60 + 0.04 x, whose matches (every
    other pixel of the columns x < 100) span d = 60-64: right of them the plane is carried on
    beyond what its support measured."""
    xx = np.mgrid[0:h, 0:w][1].astype(np.float64)
    truth = 60.0 + 0.04 * xx
    source = np.full((h, w), 2, np.uint8)
    source[:, :100:2] = 1
    info = {"labels": np.zeros((h, w), np.int32), "planes": np.array([[0.04, 0.0, 60.0]]),
            "window_planes": np.array([[0.04, 0.0, 60.0]]), "lo": np.array([span[0]]),
            "hi": np.array([span[1]])}
    rng = np.random.default_rng(3)
    dense = truth + np.where(source == 1, rng.normal(0, 0.1, (h, w)), 0.0)
    return dense.astype(np.float32), source, info, truth


def test_a_plane_fill_beyond_its_support_is_not_trusted():
    dense, source, info, _ = _one_plane_fill()
    sup = plane_support(dense, source, info)
    h, w = source.shape
    rows, cols = np.nonzero(source == 2)
    o = D.TrustOptions(fill_support=True)
    sig = D.fill_sigma_px(sup[rows, cols], o)
    inside, beyond = cols < 100, cols > 102
    # beside the matches (1 px away): fill_base_px + fill_slope_px = 0.47 px, within the 1 %
    # bound at d = 60-64 px
    assert np.allclose(sig[inside], o.fill_base_px + o.fill_slope_px)
    # beyond the span (x > 100, plane values > 64 px): the flat sigma of an unsupported fill
    assert np.all(sig[beyond] == o.plane_sigma_px)
    z = F_PX * B_MM / dense[rows, cols]
    s = D.depth_sigma(z, np.c_[rows, cols], source[rows, cols], np.zeros(len(rows)), (),
                      geometry(w, h), o, plane_support=sup)
    assert s.trusted[inside].all() and not s.trusted[beyond].any()
    # off (the default): the flat sigma of a plane fill everywhere, nothing trusted
    off = D.depth_sigma(z, np.c_[rows, cols], source[rows, cols], np.zeros(len(rows)), (),
                        geometry(w, h), plane_support=sup)
    assert not off.trusted.any()


def test_the_nearest_match_must_lie_on_the_pixels_own_plane():
    dense, source, info, _ = _one_plane_fill()
    # the right half is another segment with a plane of its own but no match on it
    info["labels"] = np.where(np.arange(source.shape[1])[None, :] >= 100, 1, 0) \
        .astype(np.int32) * np.ones(source.shape, np.int32)
    info["planes"] = np.array([[0.04, 0.0, 60.0], [0.0, 0.0, 70.0]])
    info["window_planes"] = info["planes"].copy()
    info["lo"], info["hi"] = np.array([60.0, 70.0]), np.array([64.0, 70.0])
    dense[:, 100:] = 70.0
    sup = plane_support(dense, source, info)
    assert np.isinf(sup[:, 100:, 0]).all()          # nearest match is on segment 0
    assert np.isfinite(sup[:, 1:99:2, 0]).all() and (sup[:, 1:99:2, 0] == 1).all()
