"""Trust near depth edges (``edge_confidence``) and holes confirmed by their ring (``ring_*``).

Truth is synthetic: disparity maps of planes and steps with exact values, so whether a point
lies on the surface around it, or across a step, is known by construction.
"""

from __future__ import annotations

import numpy as np

from workflow.core import depth_trust as D
from workflow.core.camera import RectifiedGeometry

F_PX, B_MM = 1000.0, 100.0


def geometry(w, h):
    return RectifiedGeometry(F_PX, w / 2 - 0.5, h / 2 - 0.5, w / 2 - 0.5, B_MM, (w, h))


def trust(disp, conf, **opts):
    """depth_sigma of every pixel of ``disp`` (all matched) with confidences ``conf``."""
    h, w = disp.shape
    rr, cc = np.mgrid[0:h, 0:w]
    rc = np.c_[rr.ravel(), cc.ravel()]
    z = F_PX * B_MM / disp.ravel()
    s = D.depth_sigma(z, rc, np.ones(len(rc)), conf.ravel(), (disp,), geometry(w, h),
                      D.TrustOptions(**opts))
    return s, z


def test_a_confident_match_beside_a_step_keeps_its_noise_sigma():
    d = np.full((24, 48), 40.0)
    d[:, 24:] = 60.0                        # a 20 px step between columns 23 and 24
    conf = np.full(d.shape, 0.9)
    conf[:12] = 0.5                          # the top half: weaker matches
    s, _ = trust(d, conf, ring_radius_px=0, edge_confidence=0.85)   # the option (off by default)
    t = s.trusted.reshape(d.shape).astype(bool)
    # column 20 is 3 px from the step: half the 20 px jump (10 px) is far beyond the 1 % bound
    # (0.4 px at 40 px); confidence 0.9 >= 0.85 waives it, 0.5 does not
    assert t[12:, 20].all() and not t[:12, 20].any()
    # the sigma of a waived point is its noise alone, the trusted flag its bound
    np.testing.assert_allclose(s.sigma_z_mm.reshape(d.shape)[12:, 20],
                               s.sigma_noise_z_mm.reshape(d.shape)[12:, 20], rtol=1e-6)
    # off: every point within the support radius of the step is untrusted, as before
    s0, _ = trust(d, conf, ring_radius_px=0, edge_confidence=None)
    t0 = s0.trusted.reshape(d.shape).astype(bool)
    assert not t0[:, 16:32].any() and t0[:, :15].all()


def _plane(h=64, w=64):
    rr, cc = np.mgrid[0:h, 0:w].astype(np.float64)
    return 40.0 + 0.05 * cc + 0.03 * rr      # a slanted plane: 40-45 px


def test_a_hole_on_a_plane_is_confirmed_by_its_ring():
    d = _plane()
    conf = np.ones(d.shape)
    rr, cc = np.mgrid[0:64, 0:64]
    hole = (rr - 32) ** 2 + (cc - 30) ** 2 <= 7 ** 2
    conf[hole] = 0.001                       # noise sigma 0.72 px > the 1 % bound (0.4 px)
    bound = 0.01 * d
    d_off = d.copy()
    d_off[32, 30] += 0.7 * bound[32, 30]     # one hole point off the plane by 0.7 x the bound
    d_off[30, 30] += 0.3 * bound[30, 30]     # and one within half the bound
    s, z = trust(d_off, conf)
    t = s.trusted.reshape(d.shape).astype(bool)
    assert not trust(d_off, conf, ring_radius_px=0)[0].trusted.reshape(d.shape)[hole].any()
    on = hole.copy()
    on[32, 30] = False
    assert t[on].all() and not t[32, 30]
    # the confirmed points keep trusted <=> sigma within the bound
    np.testing.assert_array_equal(t.ravel(), s.sigma_z_mm <= 0.01 * z * (1 + 1e-6))
    # their sigma is the ring's: at most 0.71 x the bound, at least the off-plane distance
    sig_d = (s.sigma_z_mm / (z ** 2 / (F_PX * B_MM))).reshape(d.shape)
    assert sig_d[30, 30] >= 0.3 * bound[30, 30] * (1 - 1e-4)
    assert (sig_d[on] <= 0.71 * bound[on]).all()


def test_no_ring_confirmation_across_a_step_or_at_an_open_edge():
    d = _plane()
    d[:, 32:] += 10.0                        # a step through the hole
    conf = np.ones(d.shape)
    rr, cc = np.mgrid[0:64, 0:64]
    hole = (rr - 32) ** 2 + (cc - 32) ** 2 <= 6 ** 2
    conf[hole] = 0.001
    t = trust(d, conf)[0].trusted.reshape(d.shape).astype(bool)
    # the ring holds both surfaces: no plane fits it within the bound
    assert not t[hole].any()
    # an untrusted band along the image's left edge is not enclosed: nothing is extrapolated
    d2 = _plane()
    conf2 = np.ones(d2.shape)
    conf2[:, :6] = 0.001
    t2 = trust(d2, conf2)[0].trusted.reshape(d2.shape).astype(bool)
    assert not t2[:, :6].any() and t2[:, 6:].all()
    # nor is a bay open to one side: trusted on three sides only (no pixel of the window's
    # left quadrants is trusted for a point at the bay's far end)
    conf3 = np.ones(d2.shape)
    conf3[28:36, :20] = 0.001
    t3 = trust(d2, conf3)[0].trusted.reshape(d2.shape).astype(bool)
    assert not t3[28:36, :4].any()
