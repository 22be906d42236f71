"""Numeric tolerances used by more than one test, each with the reason for its value.

Not collected (no ``test_`` prefix). A bound that only one test uses stays in that test, next to
its own comment. None of these values is read from the package: a tolerance taken from the code's
defaults would move with the code and could not catch it.
"""

# --- window matching on synthetic pairs (tests.synthetic.slanted_pair) ---------------------------

# The matching issue's requirement for a synthetic slanted plane: median absolute disparity
# error below 0.2 px. Used by the matcher itself (test_match_synthetic), the match stage
# (test_match_stage) and `workflow stereo` (test_stereo_cli), which must not lose accuracy on the
# way to a file.
SLANTED_PLANE_MEDIAN_ERROR_PX = 0.2

# Any cost with the parabola sub-pixel step and no median, on a noise-free texture. An
# integer-only result on a slanted plane has a median error of about 0.25 px (its rounding error
# is uniform in +-0.5 px), so this demands that the refined result beats rounding;
# test_subpixel_refinement_reduces_error checks the refinement itself (it must halve the error).
SUBPIXEL_MEDIAN_ERROR_PX = 0.25

# Share of the interior of a noise-free, well-textured plane that a window method must match
# (and, for the coarse methods, match within 1 px): the left-right check and the uniqueness test
# reject only a few % at ambiguous texture, so 95 % fails a check that rejects good matches.
TEXTURED_INTERIOR_MATCHED_SHARE = 0.95

# --- plane fill on synthetic Mondrian scenes -----------------------------------------------------

# The plane-fill issue's bound for synthetic Mondrian scenes: bad-2 (|d - d_true| > 2 px, a
# missing estimate counts as bad) at most 3 % of all pixels, at 100 % density. Used by the fill
# itself (test_mondrian) and by the planefill stage (test_planefill).
MONDRIAN_BAD2_PCT = 3.0

# --- rectification of the virtual demo rig -------------------------------------------------------

# The calibration issue's bar: after rectification the board corners / features of a pair lie on
# common rows to a mean |dy| below 0.1 px.
RECTIFIED_ROW_DY_PX = 0.1

# How much worse than the true rig the estimated calibration may rectify. With the true rig the
# measures read their own floor (detector noise: 0.078 px for the feature measure on the demo
# capture, measured); the estimated calibration measured 0.080 px. 0.02 px leaves room for that
# noise, while a calibration error that matters (the 0.6 degree tilt of
# test_rectify_stage_warns_on_a_wrong_calibration: ~5 px) is far above it.
CALIBRATION_ADDED_DY_PX = 0.02

# --- stereo calibration of the synthetic board renders (test_calibration) -----------------------

# RMS reprojection error of a calibration on 2x2-supersampled renders with 1 grey level of noise:
# 0.11 px measured; 0.2 px still fails for a wrong corner order or a distortion model that does
# not fit. The clean calibration and the one with an outlier view rejected must
# both reach it.
SYNTHETIC_RIG_RMS_PX = 0.2
