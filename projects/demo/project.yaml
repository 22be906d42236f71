# The built-in demo: a virtual stereo rig (calib/demo-rig) looking at objects of known size.
# `make demo` renders whatever is missing (calibration views, the capture) and runs every stage.
schema_version: 1
name: demo
description: Virtual rig, objects of known size on a wooden floor (exact ground truth).
calibration: ../../calib/demo-rig
captures:
  - name: objects
    synthetic: scene.yaml
stages: {}
# Objects of known size (docs/measure.md). True sizes from scene.yaml; image regions are the
# objects' outlines in the rectified left image (projected from the scene's truth), boxes
# in mm are in the rig frame (left camera, x right, y down, z forward).
objects:
  - {name: box, type: box, edges_mm: [200.0, 150.0, 100.0], tolerance_mm: 0.5, tolerance_pct: 0.5,
     region: {polygon_px: [[415.7, 408.0], [244.3, 455.6], [214.1, 379.0], [200.1, 309.6],
                           [367.9, 271.4], [411.8, 337.9]]}}
  - {name: sphere, type: sphere, diameter_mm: 120.0, tolerance_pct: 1.0,
     region: {box_mm: [[-10.0, -162.3, 1198.2], [130.0, -22.3, 1338.2]]}}
  - {name: ballbar, type: ball_bar, distance_mm: 300.0, sphere_diameter_mm: 40.0,
     tolerance_pct: 0.3, region: {box_mm: [[-214.9, 131.5, 917.0], [134.9, 239.3, 1038.2]]}}
  - {name: plate, type: plane,
     region: {polygon_px: [[623.3, 482.1], [803.6, 461.4], [860.2, 553.6], [659.2, 580.2]]}}
  - {name: plate diagonal, type: distance, points_px: [[662.8, 576.9], [802.0, 462.3]],
     distance_mm: 245.18, true_xyz_mm: [[161.4, 193.2, 990.4], [338.6, 88.9, 1123.9]],
     tolerance_pct: 0.5}
  - {name: scene vs truth, type: reference, reference: truth, max_distance_mm: 20}
fail_on_check: false
