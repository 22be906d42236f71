# A real-data check: OpenCV's sample stereo pair 01 (640x480) of a 9x6 chessboard, measured as the
# object. The images are read in place from the shared test data beside the repository
# (../shared/data/opencv_stereo_calib, never copied here). square_mm: 30 is INFERRED (J.-Y.
# Bouguet's stereo example 5, see that folder's README.md); the calibration session uses the same
# 30 mm, and pair 01 is also one of its 13 calibration views.
schema_version: 1
name: opencv-board
calibration: ../../calib/opencv-stereo
captures:
  - name: pair01
    left: ../../../shared/data/opencv_stereo_calib/left01.jpg
    right: ../../../shared/data/opencv_stereo_calib/right01.jpg
stages: {}
objects:
  # corners found in both rectified images, triangulated from their x difference
  - {name: board, type: checkerboard, inner_corners: [9, 6], square_mm: 30.0, tolerance_pct: 0.5}
  # the same corners, depth from the dense disparity map instead: a check of the dense matcher,
  # reported only (a chessboard is periodic, so window matching may lock onto the wrong square)
  - {name: board (disparity), type: checkerboard, inner_corners: [9, 6], square_mm: 30.0,
     tolerance_pct: null, method: disparity}
fail_on_check: false
