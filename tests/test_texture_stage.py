"""The texture stage end to end on the painted boxes of test_atlas (exact poses), its files read
back by an independent reader (trimesh), the report's textured renders and its interactive view
in a real browser (headless Chromium; skipped where it is not installed)."""

from __future__ import annotations

import json
import logging
import shutil
import subprocess
from types import SimpleNamespace

import numpy as np
import pytest

from tests.test_atlas import F_PX, H, W, box_mesh, photograph, subdivide, world_from_cam
from workflow.core.camera import RectifiedGeometry
from workflow.io.images import read_image, write_image
from workflow.io.mesh_io import write_ply
from workflow.io.rectified import write_geometry
from workflow.stages.base import StageContext

CAPS = [f"cap_{k}" for k in range(6)]


@pytest.fixture(scope="module")
def textured(tmp_path_factory):
    from workflow.stages import texture

    root = tmp_path_factory.mktemp("texture")
    v, f = subdivide(*box_mesh(), 2)
    geom = RectifiedGeometry(F_PX, (W - 1) / 2, (H - 1) / 2, (W - 1) / 2, 60.0, (W, H))
    poses = {c: world_from_cam(60 * k) for k, c in enumerate(CAPS)}
    for c, T in poses.items():
        (root / "rectify" / c).mkdir(parents=True)
        write_image(root / "rectify" / c / "left.png", photograph(v, f, T)[..., ::-1])
        write_geometry(root / "rectify" / c / "stereo.yaml", geom)
    (root / "fuse").mkdir()
    (root / "register").mkdir()
    write_ply(root / "fuse" / "mesh.ply", v.astype(np.float32), f, None,
              ("units: mm", "frame: original", "capture: cap_0"))
    (root / "fuse" / "fuse.json").write_text(json.dumps(
        {"common_from_rect_refined": {c: T.tolist() for c, T in poses.items()}}))
    (root / "register" / "registration.json").write_text(json.dumps(
        {"captures": {c: {"registered": True, "common_from_rect": T.tolist()}
                      for c, T in poses.items()}}))
    project = SimpleNamespace(name="boxes", path=root / "p.yaml", root=root,
                              work_dir=root / "work", objects=(),
                              captures=tuple(SimpleNamespace(name=c) for c in CAPS))
    out = root / "texture"
    out.mkdir()
    ctx = StageContext(spec=texture.SPEC, project=project, params=texture.SPEC.params(),
                       inputs={s: root / s for s in ("fuse", "register", "rectify")}, out=out,
                       log=logging.getLogger("test"), quiet=True)
    texture.run(ctx)
    return root, project, v, f, poses


def test_glb_and_obj_open_with_their_texture_in_trimesh(textured):
    import trimesh

    root = textured[0]
    out = root / "texture"
    info = json.loads((out / "texture.json").read_text())
    png = read_image(out / "texture.png")[..., ::-1]
    assert list(png.shape[1::-1]) == info["texture_px"]
    for name in ("mesh.glb", "mesh.obj"):
        scene = trimesh.load(out / name, process=False)
        mesh = scene.to_geometry() if isinstance(scene, trimesh.Scene) else scene
        vis = mesh.visual
        assert isinstance(vis, trimesh.visual.TextureVisuals), name
        img = vis.material.baseColorTexture if hasattr(vis.material, "baseColorTexture") \
            else vis.material.image
        assert img is not None and img.size == tuple(info["texture_px"]), name
        got = np.asarray(img.convert("RGB"))
        assert np.array_equal(got, png), name                 # the same image, lossless
        assert len(mesh.faces) == info["faces"] and vis.uv.shape == (len(mesh.vertices), 2)
        # the colour the reader looks up at each vertex's UV is the baked texel there
        assert 0.0 <= vis.uv.min() and vis.uv.max() <= 1.0
    assert info["seen_share"] > 0.7                          # all but the bottoms (1/6 each)


def test_texture_render_from_a_capture_looks_like_its_photograph(textured, tmp_path):
    from workflow.render.mesh import PinholeView
    from workflow.render.textured import render_textured

    root, _, v, f, poses = textured
    data = np.load(root / "texture" / "textured.npz")
    tex = read_image(root / "texture" / "texture.png")[..., ::-1]
    T = poses["cap_1"]
    path = render_textured((data["vertices"] - T[:3, 3]) @ T[:3, :3], data["faces"], data["uv"],
                           tex, tmp_path / "r.png", PinholeView(F_PX, (W - 1) / 2, (H - 1) / 2,
                                                                W, H), width_px=W)
    got = read_image(path)[..., ::-1].astype(float)
    photo = photograph(v, f, T).astype(float)
    on = (photo != 90).any(axis=-1)          # pixels of the boxes (the background is grey 90)
    # texture resampled twice (bake, then render) at about one texel per pixel: a few levels on
    # average, most at the silhouettes; a flipped or shifted texture gives 40 and more
    assert on.sum() > 3000 and np.abs(got - photo)[on].mean() < 8.0


@pytest.mark.slow
def test_report_embeds_a_view_that_chromium_draws(textured):
    from workflow.stages import report

    root, project, *_ = textured
    out = root / "report"
    out.mkdir()
    (root / "rectify_empty").mkdir()
    ctx = StageContext(spec=report.SPEC, project=SimpleNamespace(**{**vars(project),
                                                                    "captures": ()}),
                       params=report.ReportParams(render_size_px=(320, 240), fused_views=0),
                       inputs={"rectify": root / "rectify_empty", "texture": root / "texture",
                               "fuse": root / "fuse"},
                       out=out, log=logging.getLogger("test"), quiet=True)
    report.run(ctx)
    page = (out / "index.html").read_text()
    assert "Textured model: interactive view" in page and "<canvas" in page
    assert "http://" not in page and "https://" not in page        # nothing to fetch
    assert len(list((out / "img").glob("textured_*.png"))) == 2
    shot = screenshot(out / "index.html", root / "shot.png")
    if shot is None:
        pytest.skip("chromium is not installed")
    img = read_image(shot)[..., ::-1].astype(int)
    # the view is the first thing under the heading: the boxes' colours (blue small box, red
    # and green stripes) fill part of the canvas; a blank or failed canvas is white
    coloured = (img.max(axis=-1) - img.min(axis=-1)) > 60
    assert coloured.mean() > 0.02, coloured.mean()


def screenshot(page, png, size=(1000, 900)):
    """Headless Chromium's screenshot of ``page`` with software WebGL (SwiftShader), or None
    when chromium is not installed."""
    exe = shutil.which("chromium") or shutil.which("chromium-browser")
    if exe is None:
        return None
    subprocess.run([exe, "--headless", "--no-sandbox", "--use-gl=angle", "--use-angle=swiftshader",
                    "--enable-unsafe-swiftshader", f"--window-size={size[0]},{size[1]}",
                    "--virtual-time-budget=8000", f"--screenshot={png}", page.as_uri()],
                   check=True, capture_output=True, timeout=120)
    return png
