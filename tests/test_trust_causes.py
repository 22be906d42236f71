"""Why a point is not trusted (``DepthSigma.cause``, ``TRUST_CAUSES``), on synthetic maps whose
every value is exact: which rule decides each pixel is known by construction (distance to a
step, the source code written in, the confidence given), so each cause can be checked."""

from __future__ import annotations

import numpy as np

from workflow.core import depth_trust as D
from workflow.core.camera import RectifiedGeometry
from workflow.core.triangulate import points_from_disparity

F_PX, B_MM = 1000.0, 100.0
CAUSE = {name: i for i, name in enumerate(D.TRUST_CAUSES)}


def _sigma(disp, source, conf, **opts):
    h, w = disp.shape
    rr, cc = np.mgrid[0:h, 0:w]
    rc = np.c_[rr.ravel(), cc.ravel()]
    z = F_PX * B_MM / disp.ravel()
    g = RectifiedGeometry(F_PX, w / 2 - 0.5, h / 2 - 0.5, w / 2 - 0.5, B_MM, (w, h))
    return D.depth_sigma(z, rc, source.ravel(), conf.ravel(), (disp,), g, D.TrustOptions(**opts))


def test_each_cause_where_its_rule_decides():
    h, w = 40, 96
    d = np.full((h, w), 40.0)                # 1 % bound: 0.4 px
    d[:, 64:] = 60.0                         # a 20 px step between columns 63 and 64
    src = np.ones((h, w), np.uint8)
    conf = np.ones((h, w))
    src[:, 4:8] = 2                          # plane-filled: 4.6 px > 0.4 px
    src[:, 12:16] = 3                        # interpolated: 11 px
    conf[:, 20:24] = 0.05                    # matched, noise 0.16 / sqrt(0.05) = 0.72 px
    conf[:, 28:32] = 0.5                     # matched, noise 0.23 px: trusted, far from the step
    s = _sigma(d, src, conf, ring_radius_px=0)
    cause = s.cause.reshape(h, w)
    assert (cause[:, 4:8] == CAUSE["plane_fill"]).all()
    assert (cause[:, 12:16] == CAUSE["interpolated"]).all()
    assert (cause[:, 20:24] == CAUSE["match_noise"]).all()
    assert (cause[:, 28:32] == CAUSE["trusted"]).all()
    # within support_radius_px (8) of the step: noise 0.16 px is within the bound, half the
    # 20 px jump is not; beyond 8 px trusted again (column 54 is 9 px from column 63)
    assert (cause[:, 56:72] == CAUSE["depth_step"]).all()
    assert (cause[:, 40:54] == CAUSE["trusted"]).all()
    # the flag and the cause agree everywhere
    np.testing.assert_array_equal(s.trusted == 1, np.isin(s.cause, (0, 1)))


def test_ring_confirmed_points_are_told_apart():
    rr, cc = np.mgrid[0:64, 0:64].astype(np.float64)
    d = 40.0 + 0.05 * cc + 0.03 * rr         # a slanted plane, exact
    conf = np.ones(d.shape)
    hole = (rr - 32) ** 2 + (cc - 30) ** 2 <= 7 ** 2
    conf[hole] = 0.001                       # noise 5 px: untrusted by its own sigma
    src = np.ones(d.shape, np.uint8)
    on = _sigma(d, src, conf).cause.reshape(d.shape)
    off = _sigma(d, src, conf, ring_radius_px=0).cause.reshape(d.shape)
    assert (off[hole] == CAUSE["match_noise"]).all()
    assert (on[hole] == CAUSE["ring"]).all() and (on[~hole] == CAUSE["trusted"]).all()


def test_the_cloud_carries_the_cause_through_a_subset():
    d = np.full((20, 30), 40.0)
    d[:, 15:] = 60.0
    w, h = 30, 20
    g = RectifiedGeometry(F_PX, w / 2 - 0.5, h / 2 - 0.5, w / 2 - 0.5, B_MM, (w, h))
    cloud = points_from_disparity(d, g).with_depth_sigma((d,), g)
    assert cloud.trust_cause is not None and len(cloud.trust_cause) == len(cloud)
    keep = cloud.trusted == 0
    sub = cloud.subset(keep)
    assert (sub.trust_cause == CAUSE["depth_step"]).all() and len(sub) == keep.sum() > 0
