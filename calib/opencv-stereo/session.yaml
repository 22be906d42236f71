# OpenCV's sample stereo calibration images (13 pairs, 640x480), read in place from the shared
# test data beside the repository (../shared/data/opencv_stereo_calib, never copied here).
# square_mm: 30 is INFERRED, not given by OpenCV: the images match J.-Y. Bouguet's Camera
# Calibration Toolbox stereo example 5, which uses 30 mm squares (see that folder's README.md).
board: {inner_corners: [9, 6], square_mm: 30.0}
left: "../../../shared/data/opencv_stereo_calib/left*.jpg"
right: "../../../shared/data/opencv_stereo_calib/right*.jpg"
