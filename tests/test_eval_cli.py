"""`workflow eval` with several methods in one run: per-method tables and the comparison.

The printed scores are checked against bad-2 recomputed here from the data files themselves
(Teddy 2003: ``disp2.png`` / 4, 0 = unknown, as its README says), with the untextured mask
written out from its definition in the README (7 x 7 grey standard deviation < 2).
"""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from workflow.cli import main
from workflow.core.stereo_methods import METHODS

# the scores are printed with 2 decimals: equal to within half the last digit, plus float noise
PRINTED_2DP = 0.005 + 1e-9


def _teddy_truth(folder):
    """Left, right (BGR), GT disparity (NaN = unknown), the untextured mask of Teddy 2003 and
    the pixels on the mask's threshold."""
    left = cv2.imread(str(folder / "imL.png"), cv2.IMREAD_COLOR)
    right = cv2.imread(str(folder / "imR.png"), cv2.IMREAD_COLOR)
    raw = cv2.imread(str(folder / "disp2.png"), cv2.IMREAD_GRAYSCALE).astype(np.float64)
    gt = np.where(raw > 0, raw / 4.0, np.nan)
    grey = cv2.cvtColor(left, cv2.COLOR_BGR2GRAY).astype(np.float64)
    pad = np.pad(grey, 3, mode="symmetric")
    std = np.lib.stride_tricks.sliding_window_view(pad, (7, 7)).std(axis=(-1, -2))
    # integer grey levels put many windows at a std of exactly 2; the eval sums in float32, whose
    # rounding moves them by up to 4e-4 (measured), so those within 1e-3 may fall either side
    return left, right, gt, std < 2.0, np.abs(std - 2.0) < 1e-3


def _bad2(disp, gt, mask):
    """bad-2 (%) over ``mask``: |d - gt| > 2 px, a missing estimate counts as bad."""
    d, g = disp[mask].astype(np.float64), gt[mask]
    return 100.0 * float(np.mean(~(np.abs(d - g) <= 2.0)))


@pytest.mark.data
def test_several_methods_in_one_run_with_ratios_to_sgbm(shared_data, capsys):
    folder = shared_data / "middlebury_2003" / "teddy"
    left, right, gt, flat, borderline = _teddy_truth(folder)
    has_gt = np.isfinite(gt)
    n_flat, n_border = (flat & has_gt).sum(), (borderline & has_gt).sum()
    # bad-2 over the flat pixels, allowing each borderline pixel to be counted the other way
    flat_tol = PRINTED_2DP + 100.0 * n_border / (n_flat - n_border)
    # the data README: 2.0 % of Teddy's pixels have no GT and 11 % are untextured; this checks the
    # mask written out above against the README, not against the package
    assert 100 * (~has_gt).mean() == pytest.approx(2.0, abs=0.05)
    assert 100 * flat.mean() == pytest.approx(11.0, abs=0.5)

    rc = main(["eval", str(shared_data / "middlebury_2003"), "--method", "window,opencv-sgbm"])
    out = capsys.readouterr().out
    assert rc == 0
    assert out.count("method window:") == 1 and out.count("method opencv-sgbm:") == 1
    comp = {line.split()[0]: line.split() for line in out.splitlines()[-2:]}
    # columns: method nbad2 abad2 flat2 flat2pool dens% sec nbad2/sgbm abad2/sgbm ...
    nbad2_window, nbad2_sgbm = float(comp["window"][1]), float(comp["opencv-sgbm"][1])
    assert float(comp["window"][7]) == pytest.approx(nbad2_window / nbad2_sgbm, abs=2e-3)

    # the methods are deterministic: run them again and score the disparities here
    for name in ("window", "opencv-sgbm"):
        disp = METHODS[name](left, right, 0, 64).disparity  # Teddy: GT <= 52.75 px, range 0..64
        row = comp[name]
        # bad-2 over every pixel with GT (occlusions included: no mask needed)
        assert float(row[2]) == pytest.approx(_bad2(disp, gt, has_gt), abs=PRINTED_2DP), name
        # bad-2 over the untextured pixels with GT; one scene, so the pooled value is the same
        expect = _bad2(disp, gt, flat & has_gt)
        assert float(row[3]) == pytest.approx(expect, abs=flat_tol), name
        assert float(row[4]) == pytest.approx(expect, abs=flat_tol), name


@pytest.mark.data
def test_unknown_method_fails_before_any_work(shared_data, capsys):
    rc = main(["eval", str(shared_data / "middlebury_2003"), "--method", "window,nope"])
    assert rc == 2 and "nope" in capsys.readouterr().err
