# A capture that sees something unrelated (a bare concrete floor, away from the objects): it
# cannot register with the others. Used by the failure check in docs/multiview.md.
base: scene_base.yaml
floor: {texture: concrete, size_mm: [3000, 3000]}
objects: []
camera: {look_at_mm: [0, 0, 0], distance_mm: 700, azimuth_deg: 10, elevation_deg: 60}
