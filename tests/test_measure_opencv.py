"""Square size of the real OpenCV stereo boards, measured the way the measure stage does.

Calibrated on 7 of the 13 pairs (01 03 05 07 09 12 14), measured on the 6 held-out pairs, so the
check does not grade the calibration on its own views. The 30 mm square is inferred (see
../shared/data/opencv_stereo_calib/README.md); the calibration takes the same 30 mm, so this
checks the consistency of rectification, detection and triangulation, not an independent scale.
"""

import cv2
import numpy as np
import pytest

from workflow.core.calibrate import calibrate_stereo
from workflow.core.camera import RectifiedGeometry
from workflow.core.checkerboard import board_points, board_spacing, detect_board, pair_board_corners
from workflow.core.rectify import rectify_pair
from workflow.core.triangulate import triangulate_rectified

CAL = ("01", "03", "05", "07", "09", "12", "14")
HELD_OUT = ("02", "04", "06", "08", "11", "13")


@pytest.mark.data
def test_held_out_board_square_size(shared_data):
    folder = shared_data / "opencv_stereo_calib"
    grey = {(s, n): cv2.imread(str(folder / f"{s}{n}.jpg"), cv2.IMREAD_GRAYSCALE)
            for s in ("left", "right") for n in CAL + HELD_OUT}
    corners = {k: detect_board(g, (9, 6))[0] for k, g in grey.items()}
    calib, _ = calibrate_stereo(list(CAL), [corners["left", n].reshape(-1, 2).astype(np.float32)
                                            for n in CAL],
                                [corners["right", n].reshape(-1, 2).astype(np.float32)
                                 for n in CAL], board_points((9, 6), 30.0), (640, 480))
    r = calib.rect
    geom = RectifiedGeometry(r.P1[0, 0], r.P1[0, 2], r.P1[1, 2], r.P2[0, 2],
                             -r.P2[0, 3] / r.P2[0, 0], (640, 480), r.R1)
    errors = []
    for n in HELD_OUT:
        left, right = rectify_pair(grey["left", n], grey["right", n], calib.K1, calib.D1,
                                   calib.K2, calib.D2, r)
        lc, _ = detect_board(left, (9, 6))
        rc = pair_board_corners(lc, detect_board(right, (9, 6))[0])
        pts = triangulate_rectified(lc[..., 0], (lc[..., 1] + rc[..., 1]) / 2,
                                    lc[..., 0] - rc[..., 0], geom)
        errors.append(100 * (board_spacing(pts).mean_mm - 30.0) / 30.0)
    errors = np.array(errors)
    print("held-out square size error %:", errors.round(3).tolist())
    # the target is 0.5 %; at 330-480 mm a 0.1 px disparity error is ~0.1 % of depth
    assert np.abs(errors).max() < 0.5
    assert np.abs(errors).mean() < 0.25
