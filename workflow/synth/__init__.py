"""Synthetic stereo rig with exact ground truth (see docs/synthetic.md).

Numpy ray casting of analytic primitives through OpenCV's pinhole + distortion model: exact
truth for calibration (board corners), depth, disparity, meshes and object dimensions.
"""

from .camera import Camera, distort, undistort
from .primitives import Box, Cylinder, Light, Rect, Scene, Sphere, scene_mesh
from .rectified import RectifiedPair, mondrian_scene, render_rectified_pair, slanted_planes_scene
from .render import View, render_view, to_image, write_png
from .rig import Rig, load_rig, rig_true_text, write_rig_true
from .scene import load_scene, render_capture
from .session import Board, board_poses, ensure_session_images
from .textures import (Brushed, Cardboard, Checkerboard, Concrete, GaussianSpot, Noise, Solid,
                       Speckle3D, Wood)

__all__ = [
    "Camera", "distort", "undistort", "Box", "Cylinder", "Light", "Rect", "Scene", "Sphere",
    "scene_mesh", "RectifiedPair", "mondrian_scene", "render_rectified_pair",
    "slanted_planes_scene", "View", "render_view", "to_image", "write_png", "Rig", "load_rig",
    "rig_true_text", "write_rig_true", "load_scene", "render_capture", "Board", "board_poses",
    "ensure_session_images", "Brushed", "Cardboard", "Checkerboard", "Concrete", "GaussianSpot",
    "Noise", "Solid", "Speckle3D", "Wood",
]
