# Turntable: the virtual demo rig (calib/demo-rig) sees a box and a sphere from 8 sides (every
# 45 degrees of azimuth, 35 degrees above the turntable). register puts the 8 stereo captures in
# one metric frame (pycolmap, fixed rig), fuse makes one closed mesh; docs/multiview.md.
# Object regions are in the common frame: the original left camera of cap_00 (mm).
schema_version: 1
name: turntable
description: Eight stereo captures around a box and a sphere, registered and fused into one model.
calibration: ../../calib/demo-rig
captures:
  - {name: cap_00, synthetic: cap_00.yaml}
  - {name: cap_01, synthetic: cap_01.yaml}
  - {name: cap_02, synthetic: cap_02.yaml}
  - {name: cap_03, synthetic: cap_03.yaml}
  - {name: cap_04, synthetic: cap_04.yaml}
  - {name: cap_05, synthetic: cap_05.yaml}
  - {name: cap_06, synthetic: cap_06.yaml}
  - {name: cap_07, synthetic: cap_07.yaml}
stages:
  # match: census-box, named (main's `window` became sgm-census). sgm-census was measured on
  # these captures (docs/multiview.md, "Matcher and vote weights for the turntable"): side-face
  # RMS 1.06-1.33 mm instead of 1.49-1.92 mm, but the largest edge error stays 0.32 % (edge 3
  # +0.04 -> +0.32 %), the per-capture meshes grow from 57-180 k to 0.1-1.07 M faces, and match +
  # mesh took about 70 s more at load 5-7 (plus ~48 s compiling core/sgm.py on a cold numba
  # cache), a third of the 3-minute budget for no gain in the dimensions.
  # refine: lk, the slanted-window Gauss-Newton refinement of every match on the images
  # (docs/multiview.md, "Slanted-window refinement on the turntable"): per-capture error on the
  # box sides 1.13-1.69 -> 0.47-0.84 mm RMS, fused sides 0.87-1.37 -> 0.47-0.92 mm.
  # Since issue 16's "Why the refined matches are off on the box faces", the matches lk cannot
  # confirm take the plane of their refined neighbours: fused faces 0.42-0.60 -> 0.38-0.50 mm.
  match: {method: census-box, depth_min_mm: 450, depth_max_mm: 1400, fill: false, refine: lk}
  # motion: turntable. The eight captures are one rig on one orbit, so the registration holds
  # every pose to one turning axis (docs/multiview.md, "The turntable model"): the poses' weak
  # direction, which left edge 2 at -0.18 %, is gone; camera centres 0.99 -> 0.30 mm RMS off
  # the truth, every box edge and the sphere within 0.06 %.
  register: {motion: turntable}
  # band_carving: the plane fill's band depth also carves where the measured depth around it
  # agrees (docs/multiview.md, "Plateaus on the box sides"): side faces 0.86-1.40 mm instead
  # of 0.95-1.53 mm RMS.
  fuse: {roi_radius_mm: 200, voxel_mm: 1.5, trunc_mm: 6.0, band_carving: true}
objects:
  - {name: box, type: box, edges_mm: [160, 110, 80], tolerance_pct: 0.5, tolerance_mm: null,
     region: {box_mm: [[-179, -78, 597], [29, 98, 792]]}}
  - {name: sphere, type: sphere, diameter_mm: 100, tolerance_pct: 1.0,
     region: {box_mm: [[35, -104, 646], [155, 55, 805]]}}
fail_on_check: false
