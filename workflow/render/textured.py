"""Offscreen pyvista render of a texture-mapped mesh, seen from a capture's camera.

The mesh is given in that camera's frame (x right, y down, z forward, mm) and drawn with the
camera's pinhole (:class:`workflow.render.mesh.PinholeView`), so the render can be compared with
the capture's photograph. The texture is drawn unlit (the photographs hold the light), with
bilinear filtering.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from ..io.images import write_image
from .mesh import PinholeView, view_camera


def render_textured(vertices_cam: np.ndarray, faces: np.ndarray, uv: np.ndarray,
                    texture_rgb: np.ndarray, path: str | Path, camera: PinholeView, *,
                    width_px: int = 960, title: str = "") -> Path:
    """Write a PNG of the textured mesh seen by ``camera``; returns its path.

    ``uv`` (N, 2) per vertex in the OBJ convention (v = 0 at the texture's bottom row);
    ``texture_rgb`` (H, W, 3) uint8. The render keeps the camera's aspect ratio,
    ``width_px`` wide.
    """
    import pyvista as pv

    v = np.asarray(vertices_cam, np.float64)
    f = np.asarray(faces, np.int64)
    mesh = pv.PolyData(v, np.c_[np.full(len(f), 3), f].ravel())
    mesh.active_texture_coordinates = np.asarray(uv, np.float32)
    tex = pv.Texture(np.ascontiguousarray(texture_rgb))   # pyvista flips the rows for VTK
    tex.interpolate = True
    size = (int(width_px), max(1, int(round(width_px * camera.height / camera.width))))
    pl = pv.Plotter(off_screen=True, window_size=list(size))
    pl.set_background("white")
    pl.add_mesh(mesh, texture=tex, lighting=False)
    cam = view_camera("camera", v, camera, aspect=size[0] / size[1])
    clip = cam.clipping_range
    pl.camera = cam
    pl.camera.clipping_range = clip
    if title:
        pl.add_text(title, position="upper_left", font_size=11, color="#202020")
    img = pl.screenshot(return_img=True)
    pl.close()
    return write_image(path, np.ascontiguousarray(img[:, :, 2::-1]))
