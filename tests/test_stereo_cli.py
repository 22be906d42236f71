"""``workflow stereo`` and ``workflow eval``: outputs, bad input as one line, evaluation table."""

from __future__ import annotations

import numpy as np
import pytest

from tests.synthetic import slanted_pair
from tests.tolerances import SLANTED_PLANE_MEDIAN_ERROR_PX
from workflow.cli import main
from workflow.io.images import read_image, read_pfm, write_image


@pytest.fixture()
def pair(tmp_path):
    left, right, gt = slanted_pair(h=80, w=120)
    lp, rp = tmp_path / "left.png", tmp_path / "right.png"
    write_image(lp, left)
    write_image(rp, right)
    return lp, rp, gt


def test_stereo_writes_middlebury_pfm_and_confidence(pair, tmp_path, capsys):
    lp, rp, gt = pair
    out, conf = tmp_path / "d.pfm", tmp_path / "c.png"
    rc = main(["stereo", str(lp), str(rp), "--max-disparity", "24", "--method", "window",
               "--out", str(out), "--confidence", str(conf)])
    assert rc == 0
    raw = out.read_bytes()
    assert raw.startswith(b"Pf\n120 80\n-1.0\n")            # grey, little-endian scale
    disp = read_pfm(out)
    body = np.frombuffer(raw[len(b"Pf\n120 80\n-1.0\n"):], "<f4").reshape(80, 120)
    np.testing.assert_array_equal(body[::-1], disp)          # rows stored bottom to top
    assert np.isinf(disp).any() and np.isfinite(disp).mean() > 0.8  # inf = no estimate
    m = np.isfinite(disp)
    m[:, :30] = False
    assert np.median(np.abs(disp[m] - gt[m])) < SLANTED_PLANE_MEDIAN_ERROR_PX  # as the library
    c = read_image(conf, grey=True)
    assert c.shape == disp.shape and c[~np.isfinite(disp)].max() == 0
    assert "density" in capsys.readouterr().out


def _one_line_error(argv, capsys):
    rc = main(argv)
    err = capsys.readouterr().err.strip()
    assert rc == 2 and err.startswith("workflow: error:") and "\n" not in err
    assert "Traceback" not in err
    return err


def test_different_sizes(pair, tmp_path, capsys):
    lp, _, _ = pair
    small = tmp_path / "small.png"
    write_image(small, np.zeros((40, 60, 3), np.uint8))
    err = _one_line_error(["stereo", str(lp), str(small), "--max-disparity", "16", "--out",
                           str(tmp_path / "o.pfm")], capsys)
    assert "differ in size (120x80 vs 60x40)" in err and "small.png" in err


def test_not_an_image(pair, tmp_path, capsys):
    lp, _, _ = pair
    bad = tmp_path / "notes.png"
    bad.write_text("not an image")
    err = _one_line_error(["stereo", str(lp), str(bad), "--max-disparity", "16", "--out",
                           str(tmp_path / "o.pfm")], capsys)
    assert "not a readable image" in err and "notes.png" in err


def test_max_not_above_min(pair, tmp_path, capsys):
    lp, rp, _ = pair
    err = _one_line_error(["stereo", str(lp), str(rp), "--min-disparity", "16",
                           "--max-disparity", "16", "--out", str(tmp_path / "o.pfm")], capsys)
    assert "maximum disparity 16 is not above the minimum 16" in err


def test_range_wider_than_image(pair, tmp_path, capsys):
    lp, rp, _ = pair
    err = _one_line_error(["stereo", str(lp), str(rp), "--max-disparity", "500", "--out",
                           str(tmp_path / "o.pfm")], capsys)
    assert "wider than the image (120 px)" in err
    assert not (tmp_path / "o.pfm").exists()


def test_unknown_method_suggests(pair, tmp_path, capsys):
    lp, rp, _ = pair
    err = _one_line_error(["stereo", str(lp), str(rp), "--max-disparity", "16", "--method",
                           "opencv-sgmb", "--out", str(tmp_path / "o.pfm")], capsys)
    assert "did you mean 'opencv-sgbm'?" in err


@pytest.mark.data
def test_eval_prints_scene_rows_and_means(shared_data, capsys):
    rc = main(["eval", str(shared_data / "middlebury_2001" / "tsukuba"), "--method", "opencv-sgbm"])
    out = capsys.readouterr().out.splitlines()
    assert rc == 0
    assert out[1].split()[:5] == ["scene", "nbad0.5", "nbad1", "nbad2", "nbad4"]
    row = out[2].split()
    assert row[0] == "middlebury_2001/tsukuba" and out[3].startswith("MEAN")
    nbad2, abad2, density = float(row[3]), float(row[7]), float(row[11])
    # SGBM on Tsukuba, measured here: bad-2 nonocc 3.2 %, density 99 %. Over all GT pixels the
    # occluded ones are added, so bad-2(all) >= bad-2(nonocc)
    assert 1.0 < nbad2 < 8.0 and abad2 >= nbad2 and density > 90


def test_eval_missing_root_is_one_line(tmp_path, capsys):
    err = _one_line_error(["eval", str(tmp_path / "nowhere")], capsys)
    assert "not a folder" in err


def test_old_method_names_are_aliases_of_the_new(pair, tmp_path, capsys):
    from workflow.core.stereo_methods import ALIASES, METHODS, resolve

    assert set(map(resolve, ALIASES)) <= set(METHODS) and not set(ALIASES) & set(METHODS)
    lp, rp, _ = pair
    outs = {}
    for name in ("seed000-ssd", "ssd-wta"):
        outs[name] = tmp_path / f"{name}.pfm"
        assert main(["stereo", str(lp), str(rp), "--max-disparity", "24", "--method", name,
                     "--out", str(outs[name])]) == 0
        assert "method ssd-wta," in capsys.readouterr().out   # the old name reports the new one
    assert outs["seed000-ssd"].read_bytes() == outs["ssd-wta"].read_bytes()
    with pytest.raises(SystemExit):
        main(["stereo", "--help"])
    helptext = " ".join(capsys.readouterr().out.split())
    assert "seed001-adaptive = adaptive-window" in helptext and "zncc-median" in helptext
