"""Regression guard: the ``window`` method against OpenCV SGBM on real Middlebury scenes."""

from __future__ import annotations

import pytest

from workflow.cli.eval import evaluate_scene
from workflow.io.middlebury import find_scenes, load_scene
from workflow.core.stereo_methods import METHODS


@pytest.mark.data
@pytest.mark.parametrize("scene", ["middlebury_2003/teddy", "middlebury_2005_2006_third/Aloe",
                                   "middlebury_2001/venus"])
def test_window_beats_the_sgbm_floor(shared_data, scene):
    files = next(f for f in find_scenes(shared_data) if f.name == scene)
    s = load_scene(files)
    ours = evaluate_scene(s, METHODS["window"])
    sgbm = evaluate_scene(s, METHODS["opencv-sgbm"])
    # the floor is mean bad-2 <= 1.1x SGBM over all scenes; on these three scenes
    # `window` (no fill, holes count as bad) measures 0.65x (Teddy), 0.27x (Aloe), 0.54x (Venus).
    # 0.85x leaves ~30 % margin over the worst and still fails a plain SSD 7x7 WTA (1.13x on
    # Teddy, 1.17x on Venus)
    assert ours["nonocc_bad2"] <= 0.85 * sgbm["nonocc_bad2"]
    assert ours["nonocc_density"] >= 90.0  # measured 94.6-97.5 %: the LR check rejects a few %
    assert ours["nonocc_avgerr"] < 1.0      # measured 0.2-0.74 px on these scenes


@pytest.mark.data
def test_confidence_ranks_errors(shared_data):
    import numpy as np

    from workflow.core.matching import MatchOptions, match

    files = next(f for f in find_scenes(shared_data) if f.name == "middlebury_2003/teddy")
    s = load_scene(files)
    r = match(s.left, s.right, s.min_disp, s.max_disp, MatchOptions(median_px=0))
    m = s.nonocc & r.matched
    bad = np.abs(np.where(m, r.disparity, 0) - np.where(m, s.gt, 0)) > 2
    q1, q2 = np.quantile(r.confidence[m], [0.25, 0.5])
    low, high = m & (r.confidence < q1), m & (r.confidence >= q2)
    # measured: 13.1 % bad-2 in the lowest confidence quartile, 1.8 % in the upper half; demand
    # a factor 3 so that a confidence unrelated to correctness (factor ~1) fails
    assert bad[low].mean() > 3 * bad[high].mean()
