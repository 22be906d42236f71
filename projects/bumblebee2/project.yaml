# A real rig with default settings: the BoofCV Bumblebee2 stereo camera (640x480), its own
# checkerboard session (calib/bumblebee2) and its eight scenes, read in place from the shared data
# beside the repository (../shared/data/boofcv_bumblebee2, never copied here). No search range,
# no depth limits: everything is chosen by the defaults (docs/getting-started.md, docs/mesh.md).
# The scenes are unrelated, so they are not registered into one model (register.multiview).
schema_version: 1
name: bumblebee2
description: Real Bumblebee2 rig, eight unrelated scenes, every setting at its default.
calibration: ../../calib/bumblebee2
captures:
  - {name: chair01, left: ../../../shared/data/boofcv_bumblebee2/scenes/chair01_left.jpg,
     right: ../../../shared/data/boofcv_bumblebee2/scenes/chair01_right.jpg}
  - {name: chair02, left: ../../../shared/data/boofcv_bumblebee2/scenes/chair02_left.jpg,
     right: ../../../shared/data/boofcv_bumblebee2/scenes/chair02_right.jpg}
  - {name: garden01, left: ../../../shared/data/boofcv_bumblebee2/scenes/garden01_left.jpg,
     right: ../../../shared/data/boofcv_bumblebee2/scenes/garden01_right.jpg}
  - {name: garden02, left: ../../../shared/data/boofcv_bumblebee2/scenes/garden02_left.jpg,
     right: ../../../shared/data/boofcv_bumblebee2/scenes/garden02_right.jpg}
  - {name: lantern01, left: ../../../shared/data/boofcv_bumblebee2/scenes/lantern01_left.jpg,
     right: ../../../shared/data/boofcv_bumblebee2/scenes/lantern01_right.jpg}
  - {name: stones01, left: ../../../shared/data/boofcv_bumblebee2/scenes/stones01_left.jpg,
     right: ../../../shared/data/boofcv_bumblebee2/scenes/stones01_right.jpg}
  - {name: sundial01, left: ../../../shared/data/boofcv_bumblebee2/scenes/sundial01_left.jpg,
     right: ../../../shared/data/boofcv_bumblebee2/scenes/sundial01_right.jpg}
  - {name: wall01, left: ../../../shared/data/boofcv_bumblebee2/scenes/wall01_left.jpg,
     right: ../../../shared/data/boofcv_bumblebee2/scenes/wall01_right.jpg}
stages:
  register: {multiview: false}
