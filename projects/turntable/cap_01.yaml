# Turntable capture 1: the rig on an orbit around the objects, azimuth 45 deg.
base: scene_base.yaml
camera: {look_at_mm: [0, 0, 45], distance_mm: 700, azimuth_deg: 45, elevation_deg: 35}
