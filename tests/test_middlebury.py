"""Middlebury scene discovery and loading, checked against the data READMEs."""

from __future__ import annotations

import numpy as np
import pytest

from workflow.core.errors import InputError
from workflow.io.middlebury import find_scenes, load_scene, occlusion_free_mask, untextured_mask


def test_occlusion_mask_from_left_right_check():
    # a 10-px foreground strip at d=6 before a background at d=2: left pixels just left of the
    # strip are hidden in the right view; the right GT shows the strip there instead
    h, w = 5, 40
    left = np.full((h, w), 2.0, np.float32)
    left[:, 20:30] = 6
    right = np.full((h, w), 2.0, np.float32)
    right[:, 14:24] = 6
    mask = occlusion_free_mask(left, right)
    hidden = np.zeros(w, bool)
    hidden[16:20] = True   # x - 2 in [14, 18) lands on the strip in the right view
    hidden[:2] = True      # x - 2 < 0: outside the right image
    np.testing.assert_array_equal(mask[0], ~hidden)
    left[0, 35] = np.inf   # unknown GT is never "non-occluded"
    assert not occlusion_free_mask(left, right)[0, 35]


def test_untextured_mask():
    img = np.zeros((30, 30), np.uint8)
    img[:, 15:] = np.random.RandomState(0).randint(0, 255, (30, 15))
    m = untextured_mask(img)
    assert m[:, :10].all() and not m[:, 18:].any()


def test_no_scene_is_one_line_error(tmp_path):
    with pytest.raises(InputError) as e:
        find_scenes(tmp_path)
    assert "no Middlebury scene found" in str(e.value) and "\n" not in str(e.value)


@pytest.mark.data
def test_finds_all_scenes_with_readme_values(shared_data):
    scenes = {s.name: s for s in find_scenes(shared_data)}
    layouts = {}
    for s in scenes.values():
        layouts[s.layout] = layouts.get(s.layout, 0) + 1
    # READMEs: 2001 tsukuba + venus/poster/barn1, 2003 teddy, 9 scenes 2005/06, 7 scenes 2014
    assert layouts == {"2001-tsukuba": 1, "2001": 3, "2003": 1, "2005": 9, "2014": 7}
    ts = load_scene(scenes["middlebury_2001/tsukuba"])
    g = ts.gt[ts.has_gt]
    # README: GT 5.00 - 14.00 px (scale 16), 20.7 % without GT, nonocc.png 77.3 %
    assert (g.min(), g.max()) == (5.0, 14.0)
    assert abs(100 * (~ts.has_gt).mean() - 20.7) < 0.1
    assert abs(100 * ts.nonocc.mean() - 77.3) < 0.1
    aloe = load_scene(scenes["middlebury_2005_2006_third/Aloe"])
    g = aloe.gt[aloe.has_gt]
    # README: 14.33 - 70.33 px (scale 3); search range 0..96 (255 / 3 rounded up to 16)
    np.testing.assert_allclose([g.min(), g.max()], [14.33, 70.33], atol=0.01)
    assert (aloe.min_disp, aloe.max_disp) == (0, 96)
    adk = load_scene(scenes["middlebury_2014_quarter/Adirondack"])
    # calib.txt ndisp = 73 -> 80; README: GT 9.46 - 63.04 px, 91 % non-occluded
    assert adk.max_disp == 80 and adk.calib.baseline_mm == pytest.approx(176.252)
    np.testing.assert_allclose(adk.gt[adk.has_gt].min(), 9.46, atol=0.01)
    assert abs(100 * adk.nonocc.mean() - 91) < 1


@pytest.mark.data
def test_derived_occlusion_mask_agrees_with_official(shared_data):
    # Teddy appears twice: 2003 (no mask; derived by the GT left-right check) and MiddEval3
    # (official mask0nocc). Measured agreement 99.0 %; the GT versions differ slightly, so
    # demand 98 %
    derived = load_scene(find_scenes(shared_data / "middlebury_2003" / "teddy")[0])
    official = load_scene(find_scenes(shared_data / "middlebury_2014_quarter" / "Teddy")[0])
    assert (derived.nonocc == official.nonocc).mean() > 0.98


@pytest.mark.data
def test_root_can_be_a_single_scene_folder(shared_data):
    scenes = find_scenes(shared_data / "middlebury_2001" / "venus")
    assert [s.name for s in scenes] == ["middlebury_2001/venus"]
