"""Stage ``synth``: render every synthetic capture of the project (``synthetic: scene.yaml``).

Inputs: none (files: each capture's scene YAML, the ``base:`` files it extends and the rig YAML
it names; all hashed into the cache key). Outputs per synthetic capture ``<cap>/``:
``left.png``, ``right.png`` (raw, distorted images of the true rig, BGR) and ``truth/``:
``depth_left.pfm``, ``depth_right.pfm`` (Z in mm along each camera's axis at pixel centres,
inf = no surface), ``labels_left.png`` (object label per left pixel), ``scene.ply`` (triangle
mesh in the left camera frame, mm, face property ``label``), ``objects.json`` (true dimensions,
poses in the left camera frame, left-image bounding boxes, floor plane, world_from_left) and
``rig_true.yaml`` (cv2.FileStorage K1 D1 K2 D2 R T image_size). See docs/synthetic.md.
"""

from __future__ import annotations

from pathlib import Path

from .base import StageSpec


def _synthetic(project):
    return [c for c in project.captures if c.synthetic is not None]


def files(project, params) -> list[Path]:
    from ..synth.scene import load_scene

    out: list[Path] = []
    for cap in _synthetic(project):
        for f in load_scene(cap.synthetic).files:
            if f not in out:
                out.append(f)
    return out


def run(ctx) -> None:
    from ..synth.scene import render_capture

    for cap in ctx.progress(_synthetic(ctx.project), desc="synth"):
        meta = render_capture(cap.synthetic, ctx.out / cap.name)
        ctx.metric(f"{cap.name}.objects", len(meta["objects"]))
        hidden = [o["name"] for o in meta["objects"] if not o["visible_px"]]
        if hidden:
            ctx.warn(f"{cap.name}: objects not visible in the left image: {', '.join(hidden)}")


SPEC = StageSpec(
    name="synth",
    run=run,
    inputs=(),
    files=files,
    libraries=("numpy", "numba", "opencv-contrib-python-headless"),
    applies=lambda project: bool(_synthetic(project)),
    description="render synthetic captures (virtual rig) with exact ground truth",
)
