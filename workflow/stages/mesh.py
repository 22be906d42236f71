"""Stage ``mesh``: point cloud -> cleaned, coloured triangle mesh per capture, in several formats.

Inputs
------
``triangulate``  ``<cap>/points.ply`` (mm; its ``frame`` comment; row/col pixel of each point)
``rectify``      ``<cap>/stereo.yaml`` (focal length and baseline set the depth-jump threshold)

The grid mesh is built from the points' pixel indices, so it needs no disparity: points the
triangulate stage removed (depth cut, outliers) leave holes, and so (with ``trusted_only``, the
default) do the points it flagged untrusted (``trusted`` 0: depth uncertainty beyond the bound).

Outputs
-------
``<cap>/mesh.ply``      binary PLY, mm, frame as the points; red green blue, ``source`` (uchar)
``<cap>/mesh.obj``      mm, vertex colours (``v x y z r g b``); units/frame in ``#`` comments;
                        with ``texture`` (default) also ``vt`` per vertex and ``mtllib mesh.mtl``
``<cap>/mesh.mtl``      (``texture``) material ``texture``: ``map_Kd texture.png``
``<cap>/texture.png``   (``texture``) the rectified left image (rectify's ``<cap>/left.png``)
``<cap>/mesh.stl``      binary, mm; units/frame in the 80-byte header
``<cap>/mesh.glb``      glTF 2.0: metres, y up, (x, -y, -z) of the camera frame; _SOURCE; with
                        ``texture`` TEXCOORD_0 and the image embedded as the base-colour
                        texture, else COLOR_0

Texture coordinates are each vertex's projection into the rectified left image (for the grid
mesh: the pixel the point was triangulated from), ``u = (x + 0.5) / W``,
``v = 1 - (y + 0.5) / H`` (:mod:`workflow.core.texture`).

Parameters: see :class:`MeshParams` (:class:`workflow.core.mesh.MeshOptions` and ``formats``)
and docs/mesh.md.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..core.errors import InputError
from ..core.mesh import MeshOptions
from ..core.options import param
from .base import StageSpec

FORMATS = ("ply", "obj", "stl", "glb")


@dataclass(frozen=True)
class MeshParams(MeshOptions):
    """The surface options (:class:`workflow.core.mesh.MeshOptions`) and the files written."""

    formats: tuple[str, ...] = param(FORMATS, "files to write besides mesh.ply",
                                     choices=FORMATS)
    texture: bool = param(True, "obj and glb carry the rectified left image as a texture "
                          "(texture.png, mesh.mtl; embedded in the glb) at each vertex's pixel; "
                          "false: vertex colours only")


def run(ctx) -> None:
    from ..core import mesh as M
    from ..io import mesh_io
    from ..io.points_io import ply_comments, read_points
    from ..io.rectified import read_geometry

    p = ctx.params
    tri_dir, rect_dir = ctx.input("triangulate"), ctx.input("rectify")
    build = {"grid": lambda c, g: M.grid_mesh(c, g, jump_sigma=p.jump_sigma,
                                              max_slant_deg=p.max_slant_deg,
                                              trusted_only=p.trusted_only),
             "poisson": lambda c, g: M.poisson_mesh(c, g, depth=p.poisson_depth,
                                                    density_quantile=p.poisson_density_quantile),
             "ball_pivoting": M.ball_pivoting_mesh}[p.method]
    summary = {}
    for cap in ctx.progress([c.name for c in ctx.project.captures], desc="mesh"):
        geom = read_geometry(rect_dir / cap / "stereo.yaml")
        ply = tri_dir / cap / "points.ply"
        cloud = read_points(ply)
        if p.method == "grid" and len(cloud) and (cloud.pixel_rc < 0).all():
            raise InputError("points have no row/col pixel properties", path=str(ply),
                             fix="rerun the triangulate stage, or use method: poisson")
        if len(cloud) < 3:
            raise InputError(f"only {len(cloud)} points, too few for a mesh", path=str(ply),
                             fix="check the disparity and the triangulate depth range")
        if p.trusted_only and p.method != "grid" and cloud.trusted is not None:
            cloud = cloud.subset(cloud.trusted > 0)   # the surface fits see trusted points only
            if len(cloud) < 3:
                raise InputError(f"only {len(cloud)} trusted points, too few for a mesh",
                                 path=str(ply), fix="raise stages.triangulate.trusted_sigma_pct "
                                 "or set stages.mesh.trusted_only: false")
        try:
            mesh = build(cloud, geom)
        except ValueError as exc:  # pixel indices from another rectification
            raise InputError(str(exc), path=str(ply),
                             fix="rerun the stages from triangulate") from None
        if p.target_faces:
            mesh = M.decimate(M.clean_mesh(mesh, min_component_faces=0)[0], p.target_faces)
        mesh, removed = M.clean_mesh(mesh, min_component_faces=p.min_component_faces,
                                     min_component_share=p.min_component_share)
        if not len(mesh.faces):
            ctx.warn(f"{cap}: the mesh is empty after clean-up"
                     + (" (no trusted points: raise stages.triangulate.trusted_sigma_pct)"
                        if p.trusted_only and cloud.trusted is not None
                        and not cloud.trusted.any() else ""))
        out = ctx.out / cap
        frame = cloud.frame
        comments = ply_comments(frame, cap)
        mesh_io.write_ply(out / "mesh.ply", mesh.vertices_mm.astype(np.float32), mesh.faces,
                          M.mesh_vertex_attributes(mesh), comments)
        uv = png = None
        if p.texture and {"obj", "glb"} & set(p.formats):
            uv, png = _texture(rect_dir / cap / "left.png", geom, mesh, out)
        if "obj" in p.formats:
            if uv is not None:
                mesh_io.write_mtl(out / "mesh.mtl", "texture", "texture.png")
            mesh_io.write_obj(out / "mesh.obj", mesh.vertices_mm, mesh.faces, mesh.colors,
                              comments, uv=uv,
                              material=None if uv is None else ("mesh.mtl", "texture"))
        if "stl" in p.formats:
            mesh_io.write_stl(out / "mesh.stl", mesh.vertices_mm, mesh.faces,
                              f"workflow mesh {cap}; units mm; frame {frame} left camera")
        if "glb" in p.formats:
            # with a texture no COLOR_0: glTF would multiply it into the texture's colour
            mesh_io.write_glb(out / "mesh.glb", mesh.vertices_mm, mesh.faces,
                              mesh.colors if uv is None else None,
                              mesh.source, {"units": "m", "capture": cap,
                                            "from_frame": f"{frame} left camera",
                                            "axes": "glTF (x, y, z) = (x, -y, -z) / 1000 of the "
                                                    "camera frame (x right, y down, z forward)"},
                              uv=uv, texture_png=png)
        ctx.metric("frame", frame)  # the same for every capture (one triangulate setting)
        summary[cap] = {"vertices": len(mesh.vertices_mm), "faces": len(mesh.faces),
                        "points": len(cloud),
                        "trusted_points": None if cloud.trusted is None
                        else int(cloud.trusted.sum()),
                        "removed": removed, "area_mm2": float(mesh.face_areas_mm2().sum())}
    ctx.metric("units", "mm (glb: m, y up)")
    ctx.metric("method", p.method)
    ctx.metric("captures", summary)


def _texture(left_png, geom, mesh, out):
    """Write ``out/texture.png`` (the rectified left image); the vertices' UVs and its bytes."""
    from ..core.texture import pixel_uv, vertex_pixels
    from ..io.images import read_image, write_image

    left = read_image(left_png)
    w, h = geom.image_size
    if left.shape[:2] != (h, w):
        raise InputError(f"rectified left image is {left.shape[1]}x{left.shape[0]} but "
                         f"stereo.yaml says {w}x{h}", path=str(left_png),
                         fix="rerun the stages from rectify")
    tex = write_image(out / "texture.png", left)
    return pixel_uv(vertex_pixels(mesh.vertices_mm, geom, mesh.frame), (w, h)), tex.read_bytes()


SPEC = StageSpec(
    name="mesh",
    run=run,
    params=MeshParams,
    inputs=("triangulate", "rectify"),
    libraries=("numpy", "scipy", "open3d"),
    description="points -> cleaned coloured triangle mesh (PLY/OBJ/STL/GLB; OBJ/GLB textured)",
)
