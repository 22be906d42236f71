# The demo capture: objects of known size on a wooden floor, seen by the virtual demo rig.
# Format: docs/synthetic.md. World frame: mm, z up, floor at z = 0; objects stand on the floor
# at at_mm = [x, y] (their centre seen from above), turned by yaw_deg about z.
rig: ../../calib/demo-rig/rig.yaml
seed: 11
camera:                       # pose of the LEFT camera: an orbit around look_at_mm
  look_at_mm: [0, 100, 60]
  distance_mm: 1150
  azimuth_deg: 0              # 0: camera on the -y side looking along +y; 90: on the +x side
  elevation_deg: 38
light: {direction: [-0.4, -0.7, 1.0], ambient: 0.35, diffuse: 0.75, shadows: true}
floor: {texture: wood, size_mm: [4000, 4000], grain_deg: 90}   # planks run away from the rig
backdrop: {y_mm: 650, size_mm: [2600, 1100], texture: concrete}
objects:
  - {name: box, type: box, size_mm: [200, 150, 100], at_mm: [-230, 150], yaw_deg: -30,
     texture: cardboard}
  - {name: sphere, type: sphere, diameter_mm: 120, at_mm: [60, 250], texture: speckle}
  - {name: ballbar, type: ball_bar, ball_diameter_mm: 40, centre_distance_mm: 300,
     bar_diameter_mm: 8, at_mm: [-40, -150], yaw_deg: -15}
  - {name: plate, type: plate, size_mm: [240, 160, 6], at_mm: [250, -60], yaw_deg: 10,
     texture: brushed}
  # Mondrian: solid-colour untextured panels; red and yellow partly occlude blue, and blue is
  # seen through the gap between them
  - {name: panel_blue, type: panel, size_mm: [320, 260], at_mm: [330, 430], colour: [0.08, 0.16, 0.55]}
  - {name: panel_red, type: panel, size_mm: [140, 200], at_mm: [230, 300], yaw_deg: 15,
     colour: [0.6, 0.07, 0.05]}
  - {name: panel_yellow, type: panel, size_mm: [120, 160], at_mm: [430, 260], yaw_deg: -20,
     colour: [0.75, 0.6, 0.08]}
