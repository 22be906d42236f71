"""Stage ``texture``: the fused model with a UV atlas and a texture baked from the captures.

Inputs
------
``fuse``      ``mesh.ply`` (the fused mesh, common frame, mm) and ``fuse.json``
              (``common_from_rect_refined``: the ICP-refined poses, when fuse wrote them).
``register``  ``registration.json`` (``common_from_rect`` of every registered capture: the
              poses used where fuse.json has none).
``rectify``   ``<cap>/left.png`` and ``<cap>/stereo.yaml`` (the rectified, undistorted left
              image and its pinhole) of every registered capture.

Outputs
-------
``mesh.obj``     the textured mesh (mm, common frame; ``vt`` per vertex, ``mtllib mesh.mtl``)
``mesh.mtl``     material ``texture``: ``map_Kd texture.png``
``texture.png``  the baked texture atlas (RGB; texels no capture saw are filled from the nearest
                 seen texel of the atlas)
``mesh.glb``     the same mesh, glTF conventions (metres, y up), the texture embedded as the
                 base colour
``textured.npz`` ``vertices`` (mm), ``faces``, ``uv`` of the textured mesh (for the report's
                 views, without an OBJ reader)
``texture.json`` the cameras used (pose, pinhole), texel size (mm) and how it was chosen, atlas size, faces, the share of chart
                 texels some capture saw, the share each capture was the best view for, times.

The vertex-coloured ``mesh.ply`` of fuse stays as it is. Method and numbers: docs/texture.md.
"""

from __future__ import annotations

import io
import json
import time

import numpy as np

from ..core.atlas import TextureOptions
from ..core.errors import InputError
from .base import StageSpec
from .captures import multiview


def applies(project) -> bool:
    return multiview(project)


def _views(ctx):
    """(names, :class:`View` list) of the registered captures, with fuse's refined poses."""
    from ..core.atlas import View
    from ..io.images import read_image
    from ..io.rectified import read_geometry

    reg_path = ctx.input("register") / "registration.json"
    reg = json.loads(reg_path.read_text())
    fuse_info = json.loads((ctx.input("fuse") / "fuse.json").read_text())
    refined = fuse_info.get("common_from_rect_refined") or {}
    names, views = [], []
    for cap in ctx.project.captures:
        pose = refined.get(cap.name) or reg["captures"].get(cap.name, {}).get("common_from_rect")
        if pose is None:
            continue
        d = ctx.input("rectify") / cap.name
        geom = read_geometry(d / "stereo.yaml")
        img = read_image(d / "left.png")
        w, h = geom.image_size
        if img.shape[:2] != (h, w):
            raise InputError(f"rectified left image is {img.shape[1]}x{img.shape[0]} but "
                             f"stereo.yaml says {w}x{h}", path=str(d / "left.png"),
                             fix="rerun the stages from rectify")
        rgb = np.ascontiguousarray(img[..., ::-1]) if img.ndim == 3 else np.repeat(
            img[..., None], 3, axis=2)
        names.append(cap.name)
        views.append(View(rgb, geom.f_px, geom.cx_px, geom.cy_px, np.array(pose, np.float64)))
    if not views:
        raise InputError("no registered capture to take a texture from", path=str(reg_path),
                         fix="rerun the register stage; see its warning")
    return names, views


def run(ctx) -> None:
    from ..core.atlas import bake_texture, simplify, texel_size_mm
    from ..io import mesh_io
    from ..io.atomic import atomic_write_bytes, atomic_write_json
    from ..io.images import write_image

    p = ctx.params
    times = {}
    t0 = time.perf_counter()
    mesh_path = ctx.input("fuse") / "mesh.ply"
    v, f, attrs, comments = mesh_io.read_ply(mesh_path)
    if f is None or not len(f):
        raise InputError("the fused mesh has no faces", path=str(mesh_path),
                         fix="rerun the fuse stage; see its warnings")
    names, views = _views(ctx)
    times["load_s"] = time.perf_counter() - t0
    fallback = ((v, np.stack([attrs["red"], attrs["green"], attrs["blue"]], axis=1))
                if "red" in attrs else None)
    t = time.perf_counter()
    v, f = simplify(v, f, p.max_faces)
    times["simplify_s"] = time.perf_counter() - t
    footprint = texel_size_mm(v, f, views, p)
    texel = p.texel_mm if p.texel_mm is not None else footprint
    if not np.isfinite(texel):
        raise InputError("no capture sees the fused mesh", path=str(mesh_path),
                         fix="check the registration (register stage)")
    t = time.perf_counter()
    res = bake_texture(v, f, views, p, texel, fallback=fallback)
    times["atlas_and_bake_s"] = time.perf_counter() - t
    t = time.perf_counter()
    out = ctx.out
    png = write_image(out / "texture.png", res["image"][..., ::-1]).read_bytes()
    frame = mesh_io.ply_comment_value(comments, "frame") or "original"
    capture = mesh_io.ply_comment_value(comments, "capture") or ""
    head = ("units: mm", f"frame: {frame}", f"capture: {capture}",
            f"generator: workflow texture (xatlas UV atlas, texture baked from "
            f"{len(views)} captures)")
    mesh_io.write_mtl(out / "mesh.mtl", "texture", "texture.png")
    mesh_io.write_obj(out / "mesh.obj", res["vertices"], res["faces"], comments=head,
                      uv=res["uv"], material=("mesh.mtl", "texture"))
    mesh_io.write_glb(out / "mesh.glb", res["vertices"], res["faces"], uv=res["uv"],
                      texture_png=png, extras={"units": "m (written from mm)", "frame": frame,
                                               "capture": capture})
    buf = io.BytesIO()
    np.savez(buf, vertices=res["vertices"], faces=res["faces"], uv=res["uv"])
    atomic_write_bytes(out / "textured.npz", buf.getvalue())
    times["write_s"] = time.perf_counter() - t
    inside, seen, best = res["inside"], res["seen"], res["best_view"]
    n_in = int(inside.sum())
    info = {
        "units": "mm", "frame": frame, "captures": names,
        "cameras": {n: {"common_from_rect": np.asarray(vw.common_from_rect).tolist(),
                        "f_px": vw.f_px, "cx_px": vw.cx_px, "cy_px": vw.cy_px,
                        "image_size": [int(vw.image.shape[1]), int(vw.image.shape[0])]}
                    for n, vw in zip(names, views)},
        "texel_mm": res["texel_mm"], "texel_mm_footprint": footprint,
        "texel_source": "texel_mm" if p.texel_mm is not None else "pixel footprint",
        "texture_px": list(res["size"]), "faces": int(len(res["faces"])),
        "vertices": int(len(res["vertices"])), "chart_texels": n_in,
        "seen_share": float(seen.sum() / max(n_in, 1)),
        "blended_share": float((res["views_used"][seen] > 1).mean()) if seen.any() else 0.0,
        "best_view_share": {n: float((best[seen] == k).mean()) if seen.any() else 0.0
                            for k, n in enumerate(names)},
        "times_s": {k: round(s, 3) for k, s in times.items()},
    }
    atomic_write_json(out / "texture.json", info)
    ctx.metric("texel_mm", round(res["texel_mm"], 4))
    ctx.metric("texture_px", f"{res['size'][0]}x{res['size'][1]}")
    ctx.metric("faces", int(len(res["faces"])))
    ctx.metric("seen_share", round(info["seen_share"], 4))
    if info["seen_share"] < 0.5:
        ctx.warn(f"only {100 * info['seen_share']:.0f} % of the texture was seen by a capture "
                 "(the rest is filled from the nearest seen texel)")


SPEC = StageSpec(
    name="texture",
    run=run,
    params=TextureOptions,
    inputs=("fuse", "register", "rectify"),
    libraries=("numpy", "open3d", "xatlas", "opencv-contrib-python-headless"),
    applies=applies,
    description="UV atlas of the fused mesh (xatlas) and a texture baked from the captures "
                "(OBJ + MTL + PNG, GLB)",
)
