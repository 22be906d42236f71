"""An untextured wall whose every matched edge is an occluding contour of an object in front
(workflow.core.fill_behind): exact synthetic truth, the default matcher and the trusted fill."""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np
import pytest

from workflow.core.fill_options import FillOptions
from workflow.core.mondrian import fill
from workflow.core.stereo_methods import METHODS
from workflow.synth.primitives import Rect
from workflow.synth.rectified import render_rectified_pair
from workflow.synth.textures import Noise, Solid


@dataclass(frozen=True)
class Lamplit:
    """A plain wall lit by a lamp: grey albedo falling smoothly (1 m Gaussian) from a point up
    and left of the view's centre; its 7x7 grey std is under 1 grey level, so it is untextured
    for the fill (texture threshold 3 sigma = 6 grey levels)."""

    def albedo(self, uv, p):
        r2 = ((uv[:, 0] + 400.0) ** 2 + (uv[:, 1] + 300.0) ** 2) / 1000.0 ** 2
        g = 0.3 + 0.55 * np.exp(-r2)
        return np.repeat(g[:, None], 3, axis=1) * np.array([1.0, 0.97, 0.9])


def scene(wall_texture):
    """A wall 2 m away (25 px at f = 500 px, B = 100 mm) behind two textured panels standing on
    a textured floor (1.25 m and 1.15 m: 40 and 43.5 px); the floor meets the wall along a
    horizontal line (no scanline edge), so every edge the wall has in the image is a panel's
    contour. 400 x 300 px, camera noise sigma 2 grey levels."""
    prims = [Rect.facing([0, -600, 2000], [0, 0, -1], (6000, 1800), wall_texture, name="wall"),
             Rect([0, 300, 1250], [1, 0, 0], [0, 0, -1], (6000, 1500.0),
                  Noise((0.2, 0.15, 0.1), (0.8, 0.6, 0.4), 10.0, 4, 5), name="floor"),
             Rect.facing([-420, 100, 1250], [0, 0, -1], (360, 400),
                         Noise((0.1, 0.1, 0.3), (0.9, 0.8, 0.9), 8.0, 4, 7), name="a"),
             Rect.facing([380, 50, 1150], [0, 0, -1], (300, 500),
                         Noise((0.3, 0.1, 0.1), (0.9, 0.9, 0.6), 8.0, 4, 9), name="b")]
    return render_rectified_pair(prims, 500.0, 100.0, (400, 300), noise_sigma=2.0, seed=1)


def _run(p, gain):
    win = METHODS["window"](p.left, p.right, 0, 64)
    dense, _ = fill(p.left, p.right, win.disparity, win.confidence, 0, 63,
                    replace(FillOptions(), behind_gain=gain))
    assert np.isfinite(dense).all() and dense.min() >= 0 and dense.max() <= 63
    return np.abs(dense - p.disparity), p.object_id == 0


@pytest.mark.slow
def test_wall_behind_its_contours_is_placed_by_its_shading():
    p = scene(Lamplit())
    err_old, wall = _run(p, -1.0)
    err, _ = _run(p, 0.0)
    assert wall.mean() > 0.45                     # half the view is wall
    # before: the wall's edge plane is a ramp through the panels' contours (40 -> 48 px), all
    # of it wrong (measured 100 % bad-2)
    assert np.mean(err_old[wall] > 2) > 0.9
    # now: the sweep's minimum is at 25.1 px (truth 25); the wall's pixels within 2 px but the
    # strips along the panels that the fill's border step gives their own values (measured
    # 0.28 % bad-2; bound 2 %, the bar for a wall after the fill)
    assert np.mean(err[wall] > 2) <= 0.02
    # nothing else gets worse (measured 0.30 % bad-2 over the whole view)
    assert np.mean(err[~wall & np.isfinite(p.disparity)] > 2) <= \
        np.mean(err_old[~wall & np.isfinite(p.disparity)] > 2) + 0.002


@pytest.mark.slow
def test_wall_without_shading_keeps_its_plane():
    """A wall of one flat colour carries no evidence of its depth: the sweep finds no minimum
    that stands out of the noise and the fill stays as it was (the ambiguity of seed 004)."""
    p = scene(Solid((0.7, 0.68, 0.63)))
    err_old = _run(p, -1.0)[0]
    err = _run(p, 0.0)[0]
    assert np.array_equal(err, err_old)


def _numpy_front_in_right(dense, exclude):
    """The forward warp as numpy wrote it before the kernel (the reference)."""
    h, w = dense.shape
    zb = np.full(h * w, -np.inf, np.float32)
    ys, xs = np.nonzero(~exclude)
    d = dense[ys, xs]
    with np.errstate(invalid="ignore"):         # not finite: the most negative int64
        x0 = np.floor(xs - d).astype(np.int64)
    for xr in (x0, x0 + 1):
        ok = (xr >= 0) & (xr < w)
        np.maximum.at(zb, ys[ok] * w + xr[ok], d[ok])
    return zb.reshape(h, w)


@pytest.mark.parametrize("channels", [3, 1])
def test_sweep_kernels_are_the_bytes_of_the_numpy_steps(channels):
    """The compiled sweep of a wall's costs and the forward warp against the numpy steps they
    replaced (``_cost`` then ``_mean`` per disparity; ``np.maximum.at``), bit for bit: random
    colours and disparities with fractions, partners outside the image on both sides, a
    covering surface over part of the row, disparities that are not finite, a subsampled
    (strided) pixel list, and disparities where fewer than 50 pixels are seen (inf)."""
    from workflow.core.fill_behind import _cost, _front_in_right, _mean, sweep_costs

    rng = np.random.default_rng(3)
    h, w = 40, 90
    L = rng.uniform(0, 255, (h, w, channels)).astype(np.float32)
    R = rng.uniform(0, 255, (h, w, channels)).astype(np.float32)
    dense = rng.uniform(-2, 30, (h, w)).astype(np.float32)
    dense[rng.random((h, w)) < 0.05] = np.inf
    dense[rng.random((h, w)) < 0.02] = np.nan
    exclude = rng.random((h, w)) < 0.3
    zb = _front_in_right(dense, exclude)
    np.testing.assert_array_equal(zb, _numpy_front_in_right(dense, exclude))
    ys, xs = np.nonzero(rng.random((h, w)) < 0.6)
    ys, xs = ys[::2], xs[::2]                   # behind_walls subsamples large units so
    xf = xs.astype(np.float64)
    ds = np.arange(0.0, 95.0)                   # up to beyond the image: fewer than 50 seen
    want = np.array([_mean(*_cost(L, R, ys, xf, float(d), zb)) for d in ds])
    got = sweep_costs(L, R, ys, xf, ds, zb)
    assert np.isinf(want[-5:]).all() and np.isfinite(want[:40]).all()
    np.testing.assert_array_equal(got, want)


def test_sweep_minimum_next_to_an_unseen_disparity_stays_finite():
    """A neighbour of the sweep's minimum that saw too few pixels costs inf; the parabola through
    it would be inf / inf = NaN (found on Lampshade1 through a JPEG encoder). The whole-pixel
    minimum stays instead; with three finite convex costs the vertex is exact."""
    from workflow.core.fill_behind import _parabola_min

    ds = np.arange(10.0, 15.0)
    assert _parabola_min(ds, np.array([5.0, 4.0, 3.0, np.inf, 6.0]), 2) == 12.0
    assert _parabola_min(ds, np.array([5.0, np.inf, 3.0, np.inf, 6.0]), 2) == 12.0
    # costs (d - 12.25)^2 + 1 sampled at 11, 12, 13: the parabola's vertex is 12.25 exactly
    costs = (ds - 12.25) ** 2 + 1.0
    assert _parabola_min(ds, costs, 2) == pytest.approx(12.25, abs=1e-12)
    # not convex (a plateau): the whole pixel
    assert _parabola_min(ds, np.array([5.0, 3.0, 3.0, 3.0, 6.0]), 2) == 12.0
