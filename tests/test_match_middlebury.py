"""Regression guard: the ``window`` method against OpenCV SGBM on real Middlebury scenes."""

from __future__ import annotations

import pytest

from workflow.eval_cli import evaluate_scene
from workflow.io.middlebury import find_scenes, load_scene
from workflow.stereo_methods import METHODS


@pytest.mark.parametrize("scene", ["middlebury_2003/teddy", "middlebury_2005_2006_third/Aloe",
                                   "middlebury_2001/venus"])
def test_window_beats_the_sgbm_floor(shared_data, scene):
    files = next(f for f in find_scenes(shared_data) if f.name == scene)
    s = load_scene(files)
    ours = evaluate_scene(s, METHODS["window"])
    sgbm = evaluate_scene(s, METHODS["opencv-sgbm"])
    # the floor is mean bad-2 <= 1.1x SGBM over all scenes; on these three scenes the
    # bench measures 0.41x (Teddy), 0.14x (Aloe), 0.17x (Venus). 0.6x leaves ~50 % margin over
    # the worst and still fails a plain SSD 7x7 WTA (1.13x on Teddy, 1.17x on Venus)
    assert ours["nonocc_bad2"] <= 0.6 * sgbm["nonocc_bad2"]
    assert ours["nonocc_density"] == 100.0  # the scanline fill leaves no hole
    assert ours["nonocc_avgerr"] < 1.0      # measured 0.3-0.9 px on these scenes
