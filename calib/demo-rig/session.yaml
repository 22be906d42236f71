# Calibration session of the virtual demo rig: the images are rendered on first use from rig.yaml
# (workflow.synth.ensure_session_images); rig_true.yaml beside this file holds the true rig.
board: {inner_corners: [9, 6], square_mm: 25.0}
left: "images/left_*.png"
right: "images/right_*.png"
synthetic: rig.yaml
