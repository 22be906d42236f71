"""``workflow init DIR``: a new project folder with a commented project.yaml."""

from __future__ import annotations

from pathlib import Path

from ..core.errors import InputError
from ..io.atomic import atomic_write_text

HELP = "create a new project folder"

TEMPLATE = """\
# project.yaml: one stereo photogrammetry project (reference: docs/project-yaml.md)
schema_version: 1
name: {name}

# The calibration session (a folder under calib/ with session.yaml and the board images),
# relative to this file. For already-rectified pairs with a Middlebury calib.txt use instead:
#   calibration: {{calib_txt: capture/calib.txt}}
calibration: ../../calib/my-rig

# One entry per stereo capture: left/right image files relative to this file.
captures:
  - name: front
    left: capture/left.png
    right: capture/right.png

# Per-stage parameters; everything omitted keeps its default (see docs/project-yaml.md).
stages: {{}}

# Objects of known size to check the model against (docs/measure.md).
objects: []

# Exit with code 1 when a dimension check is out of tolerance.
fail_on_check: false
"""


def init_project(folder: Path) -> Path:
    """Create ``folder/project.yaml`` (and ``capture/``); refuse to overwrite an existing one."""
    folder = Path(folder)
    path = folder / "project.yaml"
    if folder.exists() and not folder.is_dir():
        raise InputError("is a file, not a folder", path=str(folder),
                         fix="give the folder to create the project in (it may not exist yet)")
    if path.exists():
        raise InputError("project.yaml already exists", path=str(path),
                         fix="choose a new folder or edit the existing file")
    (folder / "capture").mkdir(parents=True, exist_ok=True)
    atomic_write_text(path, TEMPLATE.format(name=folder.resolve().name))
    return path


def add_arguments(parser) -> None:
    parser.add_argument("dir")


def run(args) -> int:
    path = init_project(Path(args.dir))
    print(f"created {path}; edit it, then: workflow check {path}")
    return 0
