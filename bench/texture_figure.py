"""Render a capture's textured mesh (mesh.obj + texture.png) offscreen and compare it with the photo.

Usage (after ``workflow run projects/demo/project.yaml``)::

    .venv/bin/python bench/texture_figure.py projects/demo/work objects docs/img/demo-textured.jpg

Prints how much of the camera-view render the mesh covers and the absolute difference between
that render and the rectified left image (8-bit levels): the median over covered pixels, and the
mean over pixels 2 px or more from a hole, at the whole-pixel shift within +-3 px where it is
least ((0, 0) when the UVs and the camera are right). Writes a
2x2 figure: the full mesh from the left camera and from an orbit, and a decimated copy (about
20 000 faces, written to a temporary folder with the same writers) with vertex colours and
with the texture: a coarse mesh keeps the photograph's detail only through the texture.
"""

from __future__ import annotations

import math
import sys
import tempfile
from pathlib import Path

import numpy as np

from workflow.core import mesh as M
from workflow.core.texture import pixel_uv, vertex_pixels
from workflow.io import mesh_io
from workflow.io.images import read_image
from workflow.io.points_io import read_points
from workflow.io.rectified import read_geometry


def render(mesh, texture, geometry, size, *, position=(0.0, 0.0, 0.0), focal=(0.0, 0.0, 1.0),
           camera_centre=True):
    """(h, w, 3) uint8 render with the left camera's field of view, y down, unlit."""
    import pyvista as pv

    w_img, h_img = geometry.image_size
    pl = pv.Plotter(off_screen=True, window_size=size)
    pl.set_background("white")
    if texture is not None:
        pl.add_mesh(mesh, texture=texture, lighting=False)
    else:
        pl.add_mesh(mesh, scalars="rgb", rgb=True, lighting=False)
    cam = pl.camera
    cam.position, cam.focal_point, cam.up = position, focal, (0.0, -1.0, 0.0)
    cam.view_angle = math.degrees(2 * math.atan(h_img / 2 / geometry.f_px))
    cam.clipping_range = (10.0, 1e5)
    if camera_centre:  # the principal point, in VTK's [-1, 1] window coordinates (y up)
        cam.SetWindowCenter(1 - 2 * (geometry.cx_px + 0.5) / w_img,
                            2 * (geometry.cy_px + 0.5) / h_img - 1)
    img = pl.screenshot(return_img=True)[..., :3]
    pl.close()
    return img


def photo_difference(render_rgb, photo_rgb, background=255):
    """Covered share; median |render - photo| (levels, covered pixels); and the mean over
    pixels at least 2 px from any hole (hole edges blend with the background), with the
    whole-pixel shift within +-3 px that minimises it."""
    from scipy import ndimage

    covered = (render_rgb != background).any(axis=2)
    inner = ndimage.binary_erosion(covered, iterations=2)
    diff = np.abs(render_rgb.astype(np.float64) - photo_rgb).mean(axis=2)
    best = None
    for dy in range(-3, 4):
        for dx in range(-3, 4):
            r = np.roll(render_rgb, (dy, dx), (0, 1)).astype(np.float64)
            m = np.roll(inner, (dy, dx), (0, 1))
            e = float(np.abs(r - photo_rgb).mean(axis=2)[m].mean())
            if best is None or e < best[0]:
                best = (e, dx, dy)
    return float(covered.mean()), float(np.median(diff[covered])), best


def main(work: Path, cap: str, out_path: Path) -> None:
    import pyvista as pv
    from PIL import Image, ImageDraw

    mesh_dir = work / "mesh" / cap
    g = read_geometry(work / "rectify" / cap / "stereo.yaml")
    w, h = g.image_size
    texture = pv.read_texture(mesh_dir / "texture.png")
    full = pv.read(mesh_dir / "mesh.obj")
    photo = read_image(mesh_dir / "texture.png")[..., ::-1]
    cover, med, (err, dx, dy) = photo_difference(render(full, texture, g, (w, h)), photo)
    print(f"camera view at {w}x{h}: mesh covers {100 * cover:.1f} % of the image; "
          f"|render - photo| median {med:.1f} levels, mean {err:.2f} levels 2 px away from "
          f"holes, least at shift ({dx}, {dy}) px")

    cloud = read_points(work / "triangulate" / cap / "points.ply")
    coarse = M.decimate(M.clean_mesh(M.grid_mesh(cloud, g), min_component_faces=0)[0], 20000)
    coarse = M.clean_mesh(coarse)[0]
    uv = pixel_uv(vertex_pixels(coarse.vertices_mm, g, coarse.frame), (w, h))
    with tempfile.TemporaryDirectory() as tmp:
        mesh_io.write_obj(Path(tmp) / "mesh.obj", coarse.vertices_mm, coarse.faces, None, (),
                          uv=uv)
        coarse_tex = pv.read(Path(tmp) / "mesh.obj")
    coarse_rgb = pv.PolyData(coarse.vertices_mm,
                             np.hstack([np.full((len(coarse.faces), 1), 3), coarse.faces]).ravel())
    coarse_rgb.point_data["rgb"] = coarse.colors

    pts = np.asarray(full.points)
    bulk = np.median(pts[pts[:, 2] < np.percentile(pts[:, 2], 90)], axis=0)
    az, el = math.radians(35), math.radians(25)
    orbit = bulk + np.linalg.norm(bulk) * np.array([math.sin(az) * math.cos(el), -math.sin(el),
                                                    -math.cos(az) * math.cos(el)])
    size = (400, round(400 * h / w))
    n_full, n_coarse = full.n_cells, len(coarse.faces)
    panels = [
        (render(full, texture, g, size), f"full mesh ({n_full} faces), texture, camera view"),
        (render(full, texture, g, size, position=tuple(orbit), focal=tuple(bulk),
                camera_centre=False), "full mesh, texture, 35 deg right and 25 deg up"),
        (render(coarse_rgb, None, g, size), f"decimated ({n_coarse} faces), vertex colours"),
        (render(coarse_tex, texture, g, size), f"decimated ({n_coarse} faces), texture"),
    ]
    band, gap = 18, 6
    sheet = Image.new("RGB", (2 * size[0] + gap, 2 * (size[1] + band) + gap), "white")
    for i, (img, caption) in enumerate(panels):
        x, y = (i % 2) * (size[0] + gap), (i // 2) * (size[1] + band + gap)
        ImageDraw.Draw(sheet).text((x + 4, y + 3), caption, fill="black")
        sheet.paste(Image.fromarray(img), (x, y + band))
    sheet.save(out_path, quality=85)
    print(f"wrote {out_path} ({out_path.stat().st_size / 1024:.0f} kB)")


if __name__ == "__main__":
    if len(sys.argv) != 4:
        sys.exit("usage: texture_figure.py WORK_DIR CAPTURE OUT.jpg|png")
    main(Path(sys.argv[1]), sys.argv[2], Path(sys.argv[3]))
