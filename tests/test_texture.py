"""Textured meshes: UVs at the vertices' pixels, OBJ + MTL + PNG, GLB with an embedded texture.

Truth: the synthetic meshes are built here from their pixels (a vertex is the back-projection
of a known pixel centre), and every pixel of the texture has its own colour (red and green
ramps along x and y, a blue checker), so a colour read back through a reader's UVs names the texel it
came from. Texels are sampled bilinearly, as the GLB's sampler asks and viewers do: a UV at a
texel's centre gives exactly its colour, a UV on a texel corner (the convention without the
half-pixel offset) gives the mean of four and fails.
"""

from __future__ import annotations

import json
import logging
import re
import struct
from pathlib import Path
from types import SimpleNamespace

import cv2
import numpy as np
import pytest

from workflow.core import mesh as M
from workflow.core.camera import RectifiedGeometry
from workflow.core.errors import InputError
from workflow.core.texture import pixel_uv, vertex_pixels
from workflow.io import mesh_io
from workflow.io.images import read_image, write_image, write_pfm
from workflow.io.rectified import write_geometry
from workflow.stages.base import StageContext
from workflow.stages.project import CaptureConfig

W, H = 40, 30
F_PX, B_MM, Z_MM = 800.0, 100.0, 1000.0


def coded_steps(w, h):
    """Red and green levels per pixel step of :func:`coded_rgb` (the largest that fit a byte)."""
    return 255 // (w - 1), 255 // (h - 1)


def coded_rgb(w=W, h=H):
    """(H, W, 3) uint8 RGB, a different colour at every pixel: red and green ramps along x and
    y (:func:`coded_steps` levels a pixel), blue a checker."""
    yy, xx = np.mgrid[0:h, 0:w]
    sx, sy = coded_steps(w, h)
    return np.stack([sx * xx, sy * yy, (xx + yy) % 2 * 255], axis=-1).astype(np.uint8)


def bilinear_v_up(img, uv):
    """Sample an (H, W, C) image at OBJ-convention UVs (v = 0 at the bottom row), bilinearly.

    Texel (c, r) has its centre at u = (c + 0.5) / W and, from the top, (r + 0.5) / H; clamped
    at the edges (the GLB's sampler clamps too).
    """
    h, w = img.shape[:2]
    x = np.asarray(uv[:, 0]) * w - 0.5
    y = (1.0 - np.asarray(uv[:, 1])) * h - 0.5
    x0, y0 = np.floor(x).astype(int), np.floor(y).astype(int)
    fx, fy = (x - x0)[:, None], (y - y0)[:, None]
    img = img.astype(np.float64)

    def at(r, c):
        return img[np.clip(r, 0, h - 1), np.clip(c, 0, w - 1)]

    return ((1 - fy) * ((1 - fx) * at(y0, x0) + fx * at(y0, x0 + 1))
            + fy * ((1 - fx) * at(y0 + 1, x0) + fx * at(y0 + 1, x0 + 1)))


def plane_mesh(g, frame="rectified"):
    """A fronto-parallel plane at Z_MM over every pixel: vertices in pixel order, and pixels."""
    yy, xx = np.mgrid[0:H, 0:W]
    xy = np.stack([xx.ravel(), yy.ravel()], axis=1).astype(np.float64)
    pts = np.stack([(xy[:, 0] - g.cx_px) * Z_MM / g.f_px, (xy[:, 1] - g.cy_px) * Z_MM / g.f_px,
                    np.full(len(xy), Z_MM)], axis=1)
    if frame == "original":
        pts = pts @ np.asarray(g.R1)  # rectified -> original: x_o = R1^T x_r
    idx = np.arange(W * H).reshape(H, W)
    a, b, c, d = idx[:-1, :-1].ravel(), idx[:-1, 1:].ravel(), idx[1:, :-1].ravel(), idx[1:, 1:].ravel()
    faces = np.concatenate([np.stack([a, c, d], 1), np.stack([a, d, b], 1)])
    return pts, faces, xy


def check_glb(path: Path) -> tuple[dict, bytes]:
    """Validate the GLB container and every index in its JSON; return (JSON, binary chunk).

    Checks (glTF 2.0, section "GLB File Format Specification" and the object references):
    magic, version, total length, chunk types, 4-byte chunk alignment; every accessor inside its
    buffer view, every buffer view inside the buffer; images, textures, samplers, materials and
    the primitive's material index in range; an embedded image is a PNG.
    """
    raw = path.read_bytes()
    magic, version, total = struct.unpack_from("<4sII", raw, 0)
    assert (magic, version, total) == (b"glTF", 2, len(raw))
    jlen, jtype = struct.unpack_from("<I4s", raw, 12)
    assert jtype == b"JSON" and jlen % 4 == 0
    doc = json.loads(raw[20:20 + jlen])
    blen, btype = struct.unpack_from("<I4s", raw, 20 + jlen)
    assert btype == b"BIN\0" and blen % 4 == 0 and 28 + jlen + blen == len(raw)
    binary = raw[28 + jlen:]
    assert doc["asset"]["version"] == "2.0"
    assert doc["buffers"] == [{"byteLength": blen}]
    size = {5121: 1, 5125: 4, 5126: 4}
    ncomp = {"SCALAR": 1, "VEC2": 2, "VEC3": 3, "VEC4": 4}
    for v in doc["bufferViews"]:
        assert v["buffer"] == 0 and v["byteOffset"] + v["byteLength"] <= blen
    for a in doc["accessors"]:
        v = doc["bufferViews"][a["bufferView"]]
        assert a.get("byteOffset", 0) + a["count"] * size[a["componentType"]] \
            * ncomp[a["type"]] <= v["byteLength"]
    n_img = len(doc.get("images", []))
    for im in doc.get("images", []):
        v = doc["bufferViews"][im["bufferView"]]
        assert im["mimeType"] == "image/png" and "target" not in v
        assert binary[v["byteOffset"]:v["byteOffset"] + 8] == b"\x89PNG\r\n\x1a\n"
    for t in doc.get("textures", []):
        assert 0 <= t["source"] < n_img and 0 <= t["sampler"] < len(doc["samplers"])
    for m in doc.get("materials", []):
        tex = m["pbrMetallicRoughness"].get("baseColorTexture")
        assert tex is None or 0 <= tex["index"] < len(doc["textures"])
    for prim in doc["meshes"][0]["primitives"]:
        assert all(0 <= i < len(doc["accessors"]) for i in prim["attributes"].values())
        assert "material" not in prim or 0 <= prim["material"] < len(doc["materials"])
        n = doc["accessors"][prim["attributes"]["POSITION"]]["count"]
        assert all(doc["accessors"][i]["count"] == n for i in prim["attributes"].values())
    return doc, binary


def glb_image(doc, binary):
    v = doc["bufferViews"][doc["images"][0]["bufferView"]]
    png = binary[v["byteOffset"]:v["byteOffset"] + v["byteLength"]]
    return cv2.imdecode(np.frombuffer(png, np.uint8), cv2.IMREAD_COLOR)[..., ::-1]


def parse_obj(path: Path) -> dict:
    """The OBJ's lines by tag, its material library and the texture that library names."""
    text = path.read_text()
    rows = [line.split() for line in text.splitlines() if line and not line.startswith("#")]
    out = {tag: [r[1:] for r in rows if r[0] == tag] for tag in ("v", "vt", "f", "mtllib",
                                                                   "usemtl")}
    (mtl_name,), = out["mtllib"]
    mtl = (path.parent / mtl_name).read_text()
    out["newmtl"] = re.findall(r"^newmtl (\S+)$", mtl, re.MULTILINE)
    out["map_Kd"] = re.findall(r"^map_Kd (\S+)$", mtl, re.MULTILINE)
    out["mtl_path"] = path.parent / mtl_name
    return out


# --- UV convention ---------------------------------------------------------------------------

def test_uv_of_a_pixel_centre_is_its_texel_centre():
    uv = pixel_uv(np.array([[0.0, 0.0], [W - 1.0, H - 1.0], [-3.0, 2.0 * H]]), (W, H))
    # first pixel: half a texel from the left and from the top (v up: 1 - half a texel)
    np.testing.assert_allclose(uv[0], [0.5 / W, 1 - 0.5 / H], atol=1e-12)
    np.testing.assert_allclose(uv[1], [1 - 0.5 / W, 0.5 / H], atol=1e-12)
    np.testing.assert_array_equal(uv[2], [0.0, 0.0])  # outside the image: clamped to the edge


@pytest.mark.parametrize("frame", ["rectified", "original"])
def test_vertex_pixels_give_back_the_pixels_the_vertices_came_from(frame):
    R1 = cv2.Rodrigues(np.array([0.04, -0.08, 0.03]))[0]
    g = RectifiedGeometry(F_PX, 19.3, 14.7, 21.0, B_MM, (W, H), R1)
    pts, _, xy = plane_mesh(g, frame)
    # float64 throughout: the round trip is exact to rounding (1e-9 px)
    np.testing.assert_allclose(vertex_pixels(pts, g, frame), xy, atol=1e-9)
    behind = vertex_pixels(np.array([[0.0, 0.0, -5.0]]), g, "rectified")
    assert np.isnan(behind).all()


# --- writers, read back by independent readers -----------------------------------------------

@pytest.fixture(scope="module")
def written(tmp_path_factory):
    """Plane mesh with pixel UVs written as GLB and OBJ + MTL + PNG (the writers alone)."""
    d = tmp_path_factory.mktemp("tex")
    g = RectifiedGeometry(F_PX, W / 2 - 0.5, H / 2 - 0.5, W / 2 - 0.5, B_MM, (W, H))
    pts, faces, xy = plane_mesh(g)
    uv = pixel_uv(vertex_pixels(pts, g, "rectified"), (W, H))
    rgb = coded_rgb()
    png = write_image(d / "texture.png", rgb[..., ::-1]).read_bytes()
    mesh_io.write_glb(d / "m.glb", pts, faces, None, np.ones(len(pts), np.uint8), {}, uv=uv,
                      texture_png=png)
    mesh_io.write_mtl(d / "m.mtl", "texture", "texture.png")
    mesh_io.write_obj(d / "m.obj", pts, faces, rgb[xy[:, 1].astype(int), xy[:, 0].astype(int)],
                      ("units: mm",), uv=uv, material=("m.mtl", "texture"))
    return SimpleNamespace(dir=d, pts=pts, faces=faces, xy=xy, rgb=rgb)


def expected_colours(w, where):
    """Colour of the pixel each vertex was built from."""
    return w.rgb[w.xy[where, 1].astype(int), w.xy[where, 0].astype(int)].astype(np.float64)


def test_glb_structure_and_texture(written):
    doc, binary = check_glb(written.dir / "m.glb")
    prim = doc["meshes"][0]["primitives"][0]
    assert set(prim["attributes"]) == {"POSITION", "TEXCOORD_0", "_SOURCE"}  # no COLOR_0 tint
    mat = doc["materials"][prim["material"]]
    assert mat["pbrMetallicRoughness"]["baseColorTexture"] == {"index": 0, "texCoord": 0}
    np.testing.assert_array_equal(glb_image(doc, binary), written.rgb)
    acc = doc["accessors"][prim["attributes"]["TEXCOORD_0"]]
    assert (acc["componentType"], acc["type"], acc["count"]) == (5126, "VEC2", W * H)
    view = doc["bufferViews"][acc["bufferView"]]
    st = np.frombuffer(binary, "<f4", count=2 * W * H, offset=view["byteOffset"]).reshape(-1, 2)
    # glTF's v runs down the image: the texel centres of the pixels, top row first
    np.testing.assert_allclose(st, (written.xy + 0.5) / [W, H], atol=1e-6)  # float32


def test_glb_texture_read_by_open3d_samples_each_vertex_pixel(written):
    import open3d as o3d

    model = o3d.io.read_triangle_model(str(written.dir / "m.glb"))
    assert len(model.meshes) == 1
    mat = model.materials[model.meshes[0].material_idx]
    img = np.asarray(mat.albedo_img)
    assert img.shape == (H, W, 3)
    np.testing.assert_array_equal(img, written.rgb)
    tm = model.meshes[0].mesh
    tuv = np.asarray(tm.triangle_uvs)  # open3d: one UV per triangle corner, v up
    corners = np.asarray(tm.vertices)[np.asarray(tm.triangles).ravel()]
    # back to camera mm and to the vertex built at that position (exact grid positions)
    cam = corners * np.array([1.0, -1.0, -1.0]) * 1000.0
    from scipy.spatial import cKDTree
    dist, which = cKDTree(written.pts).query(cam)
    assert dist.max() < 1e-3  # float32 metres: ~1e-4 mm
    got = bilinear_v_up(img, tuv)
    # float32 UVs move a sample by < 1e-5 texel: colour error << 1 level
    np.testing.assert_allclose(got, expected_colours(written, which), atol=0.5)


def test_glb_and_obj_read_by_trimesh_sample_each_vertex_pixel(written):
    import trimesh

    for name in ("m.glb", "m.obj"):
        tm = trimesh.load(written.dir / name, process=False, force="mesh")
        assert len(tm.vertices) == W * H and len(tm.faces) == len(written.faces), name
        mat = tm.visual.material
        img = mat.baseColorTexture if name.endswith("glb") else mat.image
        assert img.size == (W, H), name
        img = np.asarray(img.convert("RGB"))
        got = bilinear_v_up(img, tm.visual.uv)  # trimesh keeps UVs v up, in vertex order
        np.testing.assert_allclose(got, expected_colours(written, slice(None)), atol=0.5,
                                   err_msg=name)


def test_obj_names_an_existing_png_and_has_one_uv_per_vertex(written):
    obj = parse_obj(written.dir / "m.obj")
    assert obj["usemtl"] == [["texture"]] and obj["newmtl"] == ["texture"]
    (tex,) = obj["map_Kd"]
    assert not Path(tex).is_absolute()
    png = obj["mtl_path"].parent / tex
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert read_image(png).shape == (H, W, 3)
    assert len(obj["vt"]) == len(obj["v"]) == W * H
    faces = np.array([[c.split("/") for c in f] for f in obj["f"]], np.int64)
    assert faces.shape == (len(written.faces), 3, 2)
    np.testing.assert_array_equal(faces[..., 0], faces[..., 1])  # vertex i has UV i
    np.testing.assert_array_equal(faces[..., 0] - 1, written.faces)


def test_obj_read_by_pyvista_samples_each_vertex_pixel(written):
    import pyvista as pv

    m = pv.read(written.dir / "m.obj")
    tc = np.asarray(m.active_texture_coordinates)
    assert tc.shape == (m.n_points, 2)
    which = np.rint(vertex_pixels(np.asarray(m.points), SimpleNamespace(
        f_px=F_PX, cx_px=W / 2 - 0.5, cy_px=H / 2 - 0.5), "rectified")).astype(int)
    img = np.asarray(pv.read_texture(written.dir / "texture.png").to_image()
                     .point_data.active_scalars).reshape(H, W, -1)[::-1, :, :3]  # VTK: bottom up
    got = bilinear_v_up(img, tc)
    np.testing.assert_allclose(got, written.rgb[which[:, 1], which[:, 0]], atol=0.5)


# --- the stage -------------------------------------------------------------------------------

def capture(tmp_path, frame="rectified", method="grid", **params):
    """Triangulate and mesh a box on a table, with the real stages; the left image coded."""
    from workflow.stages import mesh as mstage
    from workflow.stages import triangulate as tstage

    w, h = 64, 48
    R1 = cv2.Rodrigues(np.array([0.03, -0.05, 0.02]))[0]
    g = RectifiedGeometry(F_PX, w / 2 - 0.5, h / 2 - 0.5, w / 2 - 0.5, B_MM, (w, h), R1)
    z = np.full((h, w), 1200.0)
    z[12:30, 16:44] = 1000.0
    cap = "cap"
    for d in ("rectify", "planefill", "tri", "mesh"):
        (tmp_path / d / cap).mkdir(parents=True)
    write_geometry(tmp_path / "rectify" / cap / "stereo.yaml", g)
    rgb = coded_rgb(w, h)
    write_image(tmp_path / "rectify" / cap / "left.png", rgb[..., ::-1])
    write_pfm(tmp_path / "planefill" / cap / "disparity.pfm",
              (F_PX * B_MM / z - g.doffs_px).astype(np.float32))
    write_image(tmp_path / "planefill" / cap / "source.png", np.ones((h, w), np.uint8))
    project = SimpleNamespace(captures=(CaptureConfig(name=cap),))
    log = logging.getLogger("t")
    tctx = StageContext(tstage.SPEC, project, tstage.SPEC.params(statistical_neighbors=0,
                                                                 frame=frame),
                        {"planefill": tmp_path / "planefill", "rectify": tmp_path / "rectify"},
                        tmp_path / "tri", log, quiet=True)
    tstage.SPEC.run(tctx)
    ctx = StageContext(mstage.SPEC, project, mstage.MeshParams(method=method, **params),
                       {"triangulate": tmp_path / "tri", "rectify": tmp_path / "rectify"},
                       tmp_path / "mesh", log, quiet=True)
    mstage.SPEC.run(ctx)
    return tmp_path / "mesh" / cap, rgb


@pytest.mark.parametrize("frame", ["rectified", "original"])
def test_stage_texture_gives_each_vertex_its_pixel_colour(tmp_path, frame):
    out, rgb = capture(tmp_path, frame)
    v, _, attrs, _ = mesh_io.read_ply(out / "mesh.ply")
    ply_rgb = np.stack([attrs["red"], attrs["green"], attrs["blue"]], 1).astype(np.float64)
    # the texture is the rectified left image, unchanged
    np.testing.assert_array_equal(read_image(out / "texture.png"), rgb[..., ::-1])
    doc, binary = check_glb(out / "mesh.glb")
    np.testing.assert_array_equal(glb_image(doc, binary), rgb)
    obj = parse_obj(out / "mesh.obj")
    assert obj["mtl_path"].name == "mesh.mtl" and obj["map_Kd"] == ["texture.png"]
    assert len(obj["vt"]) == len(obj["v"]) == len(v)
    # triangulate coloured each point from its own pixel: the texture read at the vertex's UV
    # must give that colour, for the GLB and the OBJ alike (vertex order = mesh.ply's)
    st = np.array(obj["vt"], np.float64)
    np.testing.assert_allclose(bilinear_v_up(rgb, st), ply_rgb, atol=0.5)  # 7-decimal UVs
    prim = doc["meshes"][0]["primitives"][0]
    # glTF multiplies COLOR_0 into the base colour: with it the texture would show squared
    assert "COLOR_0" not in prim["attributes"] and "_SOURCE" in prim["attributes"]
    view = doc["bufferViews"][doc["accessors"][prim["attributes"]["TEXCOORD_0"]]["bufferView"]]
    glb_uv = np.frombuffer(binary, "<f4", count=2 * len(v), offset=view["byteOffset"])
    glb_uv = glb_uv.reshape(-1, 2) * [1.0, -1.0] + [0.0, 1.0]  # glTF v down -> v up
    np.testing.assert_allclose(bilinear_v_up(rgb, glb_uv), ply_rgb, atol=0.5)  # float32 UVs


def test_stage_without_texture_writes_vertex_colours_only(tmp_path):
    out, _ = capture(tmp_path, texture=False)
    assert not (out / "texture.png").exists() and not (out / "mesh.mtl").exists()
    doc, _ = check_glb(out / "mesh.glb")
    assert "images" not in doc and "COLOR_0" in doc["meshes"][0]["primitives"][0]["attributes"]
    text = (out / "mesh.obj").read_text()
    assert "\nvt " not in text and "mtllib" not in text


def test_stage_poisson_mesh_is_textured_where_its_vertices_are_seen(tmp_path):
    from scipy.spatial import cKDTree

    from workflow.io.points_io import read_points

    out, rgb = capture(tmp_path, "original", method="poisson", poisson_depth=6,
                       formats=("glb",))
    assert not (out / "mesh.obj").exists() and (out / "texture.png").exists()
    doc, binary = check_glb(out / "mesh.glb")
    attrs = doc["meshes"][0]["primitives"][0]["attributes"]

    def read(name, k):
        acc = doc["accessors"][attrs[name]]
        off = doc["bufferViews"][acc["bufferView"]]["byteOffset"]
        return np.frombuffer(binary, "<f4", count=k * acc["count"], offset=off).reshape(-1, k)

    st = read("TEXCOORD_0", 2)
    assert ((st >= 0) & (st <= 1)).all()
    # the pixel each vertex's UV reads, decoded from the colour ramps (linear between texels)
    got = bilinear_v_up(rgb, st * [1.0, -1.0] + [0.0, 1.0])
    read_xy = got[:, :2] / coded_steps(64, 48)
    # against the pixel of the nearest triangulated point (Poisson makes new vertices)
    cam_mm = read("POSITION", 3) * np.array([1.0, -1.0, -1.0]) * 1000.0
    cloud = read_points(tmp_path / "tri" / "cap" / "points.ply")
    near = cKDTree(cloud.points_mm).query(cam_mm)[1]
    err = np.linalg.norm(read_xy - cloud.pixel_rc[near][:, ::-1], axis=1)
    # A vertex on the surface projects within half a pixel diagonal (0.71 px) of its nearest
    # point; Poisson's vertices lie within about a cell (~1 px here) of the surface. The
    # extrapolated skirt at the box's edge and outside the image is far from any pixel: the
    # median only. A missed R1 (frame original) shifts UVs by ~40 px, a missed v flip by ~20.
    assert np.median(err) < 1.0


def test_stage_left_image_of_another_size_is_one_line(tmp_path):
    _, rgb = capture(tmp_path)
    write_image(tmp_path / "rectify" / "cap" / "left.png", rgb[:20, :30, ::-1])
    with pytest.raises(InputError) as exc:
        capture_again = tmp_path / "again"
        capture_again.mkdir()
        from workflow.stages import mesh as mstage
        ctx = StageContext(mstage.SPEC, SimpleNamespace(captures=(CaptureConfig(name="cap"),)),
                           mstage.MeshParams(), {"triangulate": tmp_path / "tri",
                                                 "rectify": tmp_path / "rectify"},
                           capture_again, logging.getLogger("t"), quiet=True)
        mstage.SPEC.run(ctx)
    msg = str(exc.value)
    assert "\n" not in msg and "30x20" in msg and "left.png" in msg and "rectify" in msg


def test_grid_mesh_vertices_project_to_their_points_row_col(tmp_path):
    """The stage's UVs come from the projection; for the grid mesh it is the stored pixel."""
    from workflow.io.points_io import read_points
    from workflow.io.rectified import read_geometry

    capture(tmp_path, "original")
    cloud = read_points(tmp_path / "tri" / "cap" / "points.ply")
    g = read_geometry(tmp_path / "rectify" / "cap" / "stereo.yaml")
    xy = vertex_pixels(cloud.points_mm, g, cloud.frame)
    # points.ply holds float32 mm: ~1e-7 relative, i.e. < 1e-4 px at 32 px from the centre
    np.testing.assert_allclose(xy[:, ::-1], cloud.pixel_rc, atol=1e-3)
    mesh = M.grid_mesh(cloud, g)
    assert len(mesh.vertices_mm) == len(cloud)
