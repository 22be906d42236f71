"""Synthetic stereo rig with exact ground truth (see docs/synthetic.md).

Numpy ray casting of analytic primitives through OpenCV's pinhole + distortion model: exact
truth for calibration (board corners), depth, disparity, meshes and object dimensions.
Names are imported lazily (PEP 562), so ``import workflow.synth`` stays cheap for the stage
registry.
"""

from importlib import import_module

RENDER_VERSION = "3"  # bump when rendering changes pixels or truth (session .stamp, stage key)

_WHERE = {
    "camera": ("Camera", "distort", "undistort"),
    "primitives": ("Box", "Cylinder", "Light", "Rect", "Scene", "Sphere", "scene_mesh"),
    "rectified": ("RectifiedPair", "mondrian_scene", "render_rectified_pair",
                  "slanted_planes_scene", "TEST_LIGHT"),
    "render": ("View", "render_view", "to_image", "write_png", "parallel_map"),
    "rig": ("Rig", "load_rig", "rig_true_text", "write_rig_true"),
    "scene": ("SceneSpec", "load_scene", "render_capture"),
    "session": ("Board", "board_poses", "ensure_session_images", "render_session"),
    "textures": ("Brushed", "Cardboard", "Checkerboard", "Concrete", "GaussianSpot", "Noise",
                 "Solid", "Speckle3D", "Wood"),
}
_MODULE_OF = {name: mod for mod, names in _WHERE.items() for name in names}

__all__ = ["RENDER_VERSION", *_MODULE_OF]


def __getattr__(name: str):
    if name in _MODULE_OF:
        return getattr(import_module(f".{_MODULE_OF[name]}", __name__), name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
