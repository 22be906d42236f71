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
objects: []
fail_on_check: false
