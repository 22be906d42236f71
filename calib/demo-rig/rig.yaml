# The demo's virtual stereo rig (format: docs/synthetic.md, workflow/synth/rig.py).
# Units: pixels for intrinsics, mm for T; R is a Rodrigues vector whose length is in degrees.
image_size: [1024, 768]          # width, height
left:
  fx: 1010.0
  fy: 1008.5
  cx: 515.3
  cy: 380.8
  dist: [-0.16, 0.09, 0.0006, -0.0004, -0.02]    # k1 k2 p1 p2 k3 (OpenCV)
right:
  fx: 1004.2
  fy: 1003.0
  cx: 508.9
  cy: 386.1
  dist: [-0.15, 0.08, -0.0003, 0.0005, -0.015]
R_rodrigues_deg: [0.35, -1.1, 0.25]   # right-from-left: X_right = R @ X_left + T
T_mm: [-110.0, 0.6, -1.2]             # baseline ~110 mm, right camera on the +x side
noise_sigma: 1.2                      # sensor noise, grey levels (of 255)
blur_sigma_px: 0.7                    # optical blur: Gaussian PSF sigma (px)
exposure: [1.0, 0.93]                 # linear gain left, right
salt_pepper: 0.0                      # fraction of pixels forced to 0/255
supersample: 4                        # 4 x 4 samples on edge pixels
seed: 7
session: {views: 20, distance_mm: [480, 750], max_tilt_deg: 40, margin_mm: 30}
