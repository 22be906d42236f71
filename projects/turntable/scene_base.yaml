# Turntable scene shared by every capture (format: docs/synthetic.md). World frame: mm, z up,
# the floor (the turntable top) is z = 0. Each cap_XX.yaml adds only the rig's orbit position.
rig: ../../calib/demo-rig/rig.yaml
seed: 23
light: {direction: [-0.4, -0.7, 1.0], ambient: 0.4, diffuse: 0.7, shadows: true}
floor: {texture: wood, size_mm: [3000, 3000]}
objects:
  - {name: box, type: box, size_mm: [160, 110, 80], at_mm: [-75, -10], yaw_deg: 20,
     texture: cardboard}
  - {name: sphere, type: sphere, diameter_mm: 100, at_mm: [95, 35], texture: speckle}
