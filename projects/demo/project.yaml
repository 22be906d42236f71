# The built-in demo: a virtual stereo rig (calib/demo-rig) looking at objects of known size.
# `make demo` renders whatever is missing (calibration views, the capture) and runs every stage.
schema_version: 1
name: demo
description: Virtual rig, objects of known size on a wooden floor (exact ground truth).
calibration: ../../calib/demo-rig
captures:
  - name: objects
    synthetic: scene.yaml
stages:
  # the scene's depth range (objects at 0.8-1.6 m): a narrower search is faster and keeps plane
  # fills from running off to infinity along the floor's vanishing rows
  match: {depth_min_mm: 600, depth_max_mm: 2500}
  triangulate: {max_depth_mm: 2500}
# Objects of known size (docs/measure.md). True sizes from scene.yaml; image regions are the
# objects' outlines in the rectified left image (projected from the scene's truth), boxes
# in mm are in the rig frame (left camera, x right, y down, z forward).
objects:
  - {name: box, type: box, edges_mm: [200.0, 150.0, 100.0], tolerance_mm: 0.5, tolerance_pct: 0.5,
     region: {polygon_px: [[416.5, 385.2], [341.8, 455.6], [209.3, 398.5], [194.2, 330.8],
                           [280.1, 271.5], [412.6, 318.2]]}}
  - {name: sphere, type: sphere, diameter_mm: 120.0, tolerance_pct: 1.0,
     region: {box_mm: [[-10.0, -162.3, 1198.2], [130.0, -22.3, 1338.2]]}}
  - {name: ballbar, type: ball_bar, distance_mm: 300.0, sphere_diameter_mm: 40.0,
     tolerance_pct: 0.3, region: {box_mm: [[-214.9, 131.5, 917.0], [134.9, 239.3, 1038.2]]}}
  - {name: plate, type: plane,
     region: {polygon_px: [[623.3, 482.1], [803.6, 461.4], [860.2, 553.6], [659.2, 580.2]]}}
  # two points picked on the box's printed top face (the brushed plate's streaks run along the
  # epipolar lines: no reliable match there); truth = where the pixels' rays meet the true top
  - {name: box top, type: distance, points_px: [[222, 329], [386, 320]], distance_mm: 187.75,
     true_xyz_mm: [[-323.2, -55.7, 1156.3], [-136.7, -68.9, 1173.3]], tolerance_pct: 0.5}
  - {name: scene vs truth, type: reference, reference: truth, max_distance_mm: 20}
fail_on_check: false
