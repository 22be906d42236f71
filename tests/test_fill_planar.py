"""The trusted fill's planar test on an untextured segment (docs/planefill.md, "Planes that
their own matches contradict").

A solid-coloured panel bent along a vertical crease (a frontal half at 30 px, a half slanted at
0.15 px/px from 30 to 45 px) is one colour segment, so one plane cannot describe it. Its matches
(exact disparity plus 0.1 px noise on every other 4-column band, as a matcher with partial but
correct matches) are the only evidence of the bend. Before, the segment kept the plane of its
frontal half (its RANSAC plane) and, being untextured, that plane replaced every match off it:
31 % of the panel off by more than 2 px. The planar test now applies to untextured segments too,
so the plane is dropped and the matches are interpolated.
"""

from __future__ import annotations

import numpy as np

import workflow.core.mondrian as M
from workflow.synth.mondrian_panels import Panel, render_pair

WALL = (0.01, 0.004, 8.0)
GREY, BLUE = (200, 205, 210), (190, 80, 30)
PANEL = (slice(80, 220), slice(100, 300))


def _bent_panel():
    panels = [Panel(WALL, None, GREY),
              Panel((0.0, 0.0, 30.0), (100, 80, 200, 220), BLUE),
              Panel((0.15, 0.0, 30.0 - 0.15 * 200), (200, 80, 300, 220), BLUE)]
    left, right, truth, _ = render_pair(panels, (400, 300), noise=1.0, seed=2)
    rng = np.random.default_rng(0)
    cols = np.arange(truth.shape[1])[None].repeat(truth.shape[0], 0)
    disp = np.where(cols % 8 < 4, truth + rng.normal(0, 0.1, truth.shape), np.inf)
    return left, right, truth, disp.astype(np.float32)


def test_bent_untextured_panel_keeps_its_matches():
    left, right, truth, disp = _bent_panel()
    dense, source = M.fill(left, right, disp, np.ones_like(disp), 0, 63)
    assert np.isfinite(dense).all() and dense.min() >= 0 and dense.max() <= 63
    kept = source == M.MATCHED
    assert np.array_equal(dense[kept], disp[kept])
    bad = np.abs(dense - truth) > 2
    # measured 2.5 % (the first columns of the panel take the wall's value from the row fill's
    # background side); a plane for the whole panel leaves 25-31 % off
    assert 100 * bad[PANEL].mean() <= 5.0
    # the slanted half's matches are kept, none replaced by the frontal half's plane
    slanted = np.zeros_like(kept)
    slanted[80:220, 240:300] = np.isfinite(disp[80:220, 240:300])
    assert kept[slanted].mean() > 0.99
