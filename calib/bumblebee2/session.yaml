# The checkerboard session of BoofCV's Point Grey Bumblebee2 stereo camera (11 pairs, 640x480),
# read in place from the shared test data beside the repository
# (../shared/data/boofcv_bumblebee2/calib, never copied here). Board: 5 x 7 squares of 30 mm, i.e.
# 4 x 6 inner corners (that folder's README.md and boofcv_info.txt). BoofCV's own calibration of
# the same images is ../shared/data/boofcv_bumblebee2/boofcv_stereo.yaml (fx 524.61 px, baseline
# 120.05 mm). The boards cover about 29 % of the left image: with the default options that is a
# warning (docs/calibration.md), not a refusal.
board: {inner_corners: [4, 6], square_mm: 30.0}
left: "../../../shared/data/boofcv_bumblebee2/calib/left*.jpg"
right: "../../../shared/data/boofcv_bumblebee2/calib/right*.jpg"
