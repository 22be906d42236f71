"""Scene files (``scene.yaml``): objects on a textured floor, seen by the rig from a pose.

World frame: millimetres, z up, the floor is the plane z = 0. See docs/synthetic.md for the
format; :func:`load_scene` validates it and :func:`render_capture` renders one capture with its
ground truth.
"""

from __future__ import annotations

import copy
import json
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from ..core.errors import ConfigError
from . import textures as tx
from .primitives import Box, Cylinder, Light, Rect, Scene, Sphere, scene_mesh
from .rig import Rig, load_rig, rig_true_text

OBJECT_TYPES = ("box", "sphere", "ball_bar", "plate", "panel")
TEXTURE_NAMES = ("wood", "concrete", "cardboard", "brushed", "speckle", "noise", "solid")


@dataclass(frozen=True, eq=False)
class SceneSpec:
    """A loaded scene file: the world scene, the rig, the left camera pose and object truth."""

    path: Path
    rig: Rig
    rig_path: Path
    world: Scene
    R_world: np.ndarray          # x_left = R_world @ x_world + t_world
    t_world: np.ndarray
    objects: list[dict]          # world-frame truth, one dict per object (see _truth)
    seed: int
    files: tuple[Path, ...]      # every file the scene was built from (scene, bases, rig)


def _rz(deg: float) -> np.ndarray:
    c, s = np.cos(np.radians(deg)), np.sin(np.radians(deg))
    return np.array([[c, -s, 0], [s, c, 0], [0, 0, 1.0]])


def _merge(base: dict, over: dict) -> dict:
    """``over`` on top of ``base``: mappings merge key by key, except ``camera``, which is
    replaced whole (a position_mm must not survive under a new orbit); lists are replaced."""
    out = copy.deepcopy(base)
    for k, v in over.items():
        both = isinstance(v, dict) and isinstance(out.get(k), dict) and k != "camera"
        out[k] = _merge(out[k], v) if both else v
    return out


def _read_yaml(path: Path, seen: tuple = ()) -> tuple[dict, list[Path]]:
    """Scene mapping with ``base:`` files merged in (keys here override the base's)."""
    from ..io.yaml_io import load_yaml

    if not path.is_file():
        raise ConfigError("scene file not found", path=str(path), fix="check the path")
    if path in seen:
        raise ConfigError("base: files include each other", path=str(path), fix="remove the loop")
    data = load_yaml(path)[0] or {}
    if not isinstance(data, dict):
        raise ConfigError("must be a mapping", path=str(path), fix="see docs/synthetic.md")
    files = [path]
    if "base" in data:
        base_path = (path.parent / str(data.pop("base"))).resolve()
        base, more = _read_yaml(base_path, seen + (path,))
        # relative paths inside the base are relative to the base file
        if "rig" in base and "rig" not in data:
            data["rig"] = str((base_path.parent / str(base["rig"])).resolve())
        data = _merge(base, data)
        files += more
    return data, files


class _Ctx:
    def __init__(self, path: Path):
        self.path = path

    def fail(self, key: str, problem: str, fix: str):
        raise ConfigError(problem, path=str(self.path), key=key, fix=fix)

    def size(self, d: dict, key: str, n: int, where: str, default=None):
        """A list of ``n`` sizes, each > 0 (mm)."""
        v = self.vec(d, key, n, where, default)
        if (v <= 0).any():
            self.fail(f"{where}.{key}", f"every size must be > 0 (got {d.get(key, default)!r})",
                      "give positive sizes in mm")
        return v

    def vec(self, d: dict, key: str, n: int, where: str, default=None):
        v = d.get(key, default)
        if v is None:
            self.fail(f"{where}.{key}", "missing", f"give {key}: [{', '.join(['0'] * n)}]")
        if (not isinstance(v, (list, tuple)) or len(v) != n
                or not all(isinstance(x, (int, float)) and not isinstance(x, bool)
                           and math.isfinite(x) for x in v)):
            self.fail(f"{where}.{key}", f"must be a list of {n} numbers (got {v!r}; finite ones)",
                      f"write {key}: [{', '.join(['0'] * n)}]")
        return np.array(v, dtype=np.float64)

    def num(self, d: dict, key: str, where: str, default=None, positive=False):
        v = d.get(key, default)
        if (v is None or isinstance(v, bool) or not isinstance(v, (int, float))
                or not math.isfinite(v)):
            self.fail(f"{where}.{key}", f"must be a number (got {v!r}; a finite one)",
                      f"write {key}: 100")
        if positive and v <= 0:
            self.fail(f"{where}.{key}", f"must be > 0 (got {v!r})", "give a positive size in mm")
        return float(v)

    def whole(self, d: dict, key: str, where: str, default: int) -> int:
        """A whole number >= 0 (seeds)."""
        v = d.get(key, default)
        if isinstance(v, bool) or not isinstance(v, int) or v < 0:
            self.fail(f"{where}.{key}" if where else key, f"must be a whole number >= 0 (got "
                      f"{v!r})", f"write {key}: {default}")
        return v

    def mapping(self, d: Any, where: str) -> dict:
        if d is None:
            return {}
        if not isinstance(d, dict):
            self.fail(where, f"must be a mapping (got {d!r})", "see docs/synthetic.md")
        return d


def _texture(spec: Any, seed: int, ctx: _Ctx, where: str, default: str):
    """A texture from a name or ``{type: name, ...}``."""
    if spec is None:
        spec = default
    if isinstance(spec, str):
        spec = {"type": spec}
    if not isinstance(spec, dict) or spec.get("type") not in TEXTURE_NAMES:
        ctx.fail(where, f"unknown texture {spec!r}", "use one of " + ", ".join(TEXTURE_NAMES))
    kind = spec["type"]
    s = ctx.whole(spec, "seed", where, seed)
    if kind == "wood":
        return tx.Wood(seed=s)
    if kind == "concrete":
        return tx.Concrete(seed=s)
    if kind == "cardboard":
        return tx.Cardboard(seed=s)
    if kind == "brushed":
        return tx.Brushed(_colour(ctx, spec, "colour", where, (0.55, 0.57, 0.6)), seed=s)
    if kind == "speckle":
        return tx.Speckle3D(_colour(ctx, spec, "colour_lo", where, (0.15, 0.2, 0.35)),
                            _colour(ctx, spec, "colour_hi", where, (0.55, 0.65, 0.8)),
                            ctx.num(spec, "scale_mm", where, 12.0, positive=True), seed=s)
    if kind == "noise":
        return tx.Noise(_colour(ctx, spec, "colour_lo", where, (0.1, 0.1, 0.1)),
                        _colour(ctx, spec, "colour_hi", where, (0.9, 0.9, 0.9)),
                        ctx.num(spec, "scale_mm", where, 8.0, positive=True), seed=s)
    return tx.Solid(tuple(ctx.vec(spec, "colour", 3, where, (0.6, 0.6, 0.6))))


def _colour(ctx: _Ctx, spec: dict, key: str, where: str, default: tuple) -> tuple:
    """An RGB colour: three finite numbers (as given; the default when absent)."""
    if key not in spec:
        return default
    return tuple(spec[key]) if ctx.vec(spec, key, 3, where) is not None else default


def _object(o: Any, k: int, seed: int, ctx: _Ctx) -> tuple[list, dict]:
    """Primitives and world-frame truth of one entry of ``objects``."""
    where = f"objects[{k}]"
    if not isinstance(o, dict):
        ctx.fail(where, f"must be a mapping (got {o!r})", "write {name: ..., type: ..., ...}")
    kind = o.get("type")
    if kind not in OBJECT_TYPES:
        ctx.fail(f"{where}.type", f"unknown object type {kind!r}",
                 "use one of " + ", ".join(OBJECT_TYPES))
    name = str(o.get("name", f"{kind}{k}"))
    x, y = ctx.vec(o, "at_mm", 2, where)
    yaw = ctx.num(o, "yaw_deg", where, 0.0)
    Rz = _rz(yaw)
    s = seed * 1000 + 17 * (k + 1)
    if kind == "box":
        a, b, c = (float(v) for v in ctx.size(o, "size_mm", 3, where))
        faces = [_texture(o.get("texture"), s + f, ctx, f"{where}.texture", "cardboard")
                 for f in range(6)]
        center = np.array([x, y, c / 2])
        return ([Box(center, (a, b, c), faces, Rz, name)],
                dict(name=name, type="box", edges_mm=[a, b, c], center_mm=center, R=Rz))
    if kind == "sphere":
        r = ctx.num(o, "diameter_mm", where, positive=True) / 2
        center = np.array([x, y, r])
        return ([Sphere(center, r, _texture(o.get("texture"), s, ctx, f"{where}.texture",
                                            "speckle"), name)],
                dict(name=name, type="sphere", diameter_mm=2 * r, center_mm=center))
    if kind == "ball_bar":
        rb = ctx.num(o, "ball_diameter_mm", where, positive=True) / 2
        dist = ctx.num(o, "centre_distance_mm", where, positive=True)
        rbar = ctx.num(o, "bar_diameter_mm", where, 8.0, positive=True) / 2
        if dist <= 2 * rb or rbar >= rb:
            ctx.fail(where, "balls overlap or the bar is thicker than the balls",
                     "use centre_distance_mm > ball_diameter_mm > bar_diameter_mm")
        axis = Rz[:, 0]
        c0 = np.array([x, y, rb]) - axis * dist / 2
        c1 = c0 + axis * dist
        ball_tex = _texture(o.get("texture"), s, ctx, f"{where}.texture", "speckle")
        bar_tex = _texture(o.get("bar_texture", "brushed"), s + 1, ctx, f"{where}.bar_texture",
                           "brushed")
        prims = [Sphere(c0, rb, ball_tex, name), Sphere(c1, rb, ball_tex, name),
                 Cylinder(c0, c1, rbar, bar_tex, name)]
        return prims, dict(name=name, type="ball_bar", centre_distance_mm=dist,
                           ball_diameter_mm=2 * rb, bar_diameter_mm=2 * rbar,
                           centres_mm=[c0, c1])
    if kind == "plate":
        a, b, c = (float(v) for v in ctx.size(o, "size_mm", 3, where))
        tex = _texture(o.get("texture"), s, ctx, f"{where}.texture", "brushed")
        center = np.array([x, y, c / 2])
        return ([Box(center, (a, b, c), tex, Rz, name)],
                dict(name=name, type="plate", size_mm=[a, b, c], center_mm=center, R=Rz))
    # panel: a vertical rectangle standing on the floor (or raised by bottom_mm)
    w, h = (float(v) for v in ctx.size(o, "size_mm", 2, where))
    bottom = ctx.num(o, "bottom_mm", where, 0.0)
    tex = _texture(o.get("texture", {"type": "solid", "colour": o.get("colour", [0.7, 0.1, 0.1])}),
                   s, ctx, f"{where}.texture", "solid")
    center = np.array([x, y, bottom + h / 2])
    rect = Rect(center, Rz[:, 0], [0, 0, -1.0], (w, h), tex, name)
    return [rect], dict(name=name, type="panel", size_mm=[w, h], center_mm=center,
                        normal=rect.normal, corners_mm=rect.corners())


def _camera_pose(cam: dict, ctx: _Ctx) -> tuple[np.ndarray, np.ndarray]:
    """Left-camera pose ``x_left = R @ x_world + t`` from position/look-at or an orbit."""
    look = ctx.vec(cam, "look_at_mm", 3, "camera", (0.0, 0.0, 0.0))
    if "position_mm" in cam:
        pos = ctx.vec(cam, "position_mm", 3, "camera")
    else:
        d = ctx.num(cam, "distance_mm", "camera", 1200.0, positive=True)
        az = np.radians(ctx.num(cam, "azimuth_deg", "camera", 0.0))
        el = np.radians(ctx.num(cam, "elevation_deg", "camera", 35.0))
        pos = look + d * np.array([np.cos(el) * np.sin(az), -np.cos(el) * np.cos(az), np.sin(el)])
    z = look - pos
    if np.linalg.norm(z) < 1e-6:
        ctx.fail("camera", "position equals look_at", "move the camera away from the target")
    z /= np.linalg.norm(z)
    x = np.cross(z, [0, 0, 1.0])
    if np.linalg.norm(x) < 1e-6:
        ctx.fail("camera", "looks straight down or up (no horizon to align to)",
                 "use elevation_deg below 89")
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    roll = np.radians(ctx.num(cam, "roll_deg", "camera", 0.0))
    R = np.stack([x, y, z])
    c, s = np.cos(roll), np.sin(roll)
    R = np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]]) @ R
    return R, -R @ pos


def load_scene(path: str | Path) -> SceneSpec:
    """Read and validate a scene file (ConfigError with file, key and fix on bad content)."""
    path = Path(path).resolve()
    data, files = _read_yaml(path)
    ctx = _Ctx(path)
    known = {"rig", "seed", "camera", "light", "floor", "backdrop", "objects", "background"}
    unknown = sorted(set(data) - known)
    if unknown:
        ctx.fail(unknown[0], "unknown key", "known keys: " + ", ".join(sorted(known | {"base"})))
    if "rig" not in data:
        ctx.fail("rig", "missing", "name the rig file, e.g. rig: ../../calib/demo-rig/rig.yaml")
    rig_path = (path.parent / str(data["rig"])).resolve()
    rig = load_rig(rig_path)
    seed = ctx.whole(data, "seed", "", 0)
    cam = ctx.mapping(data.get("camera"), "camera")
    R, t = _camera_pose(cam, ctx)
    li = ctx.mapping(data.get("light"), "light")
    light = Light(tuple(ctx.vec(li, "direction", 3, "light", (-0.4, -0.7, 1.0))),
                  ctx.num(li, "ambient", "light", 0.35), ctx.num(li, "diffuse", "light", 0.75),
                  bool(li.get("shadows", True)))
    fl = ctx.mapping(data.get("floor"), "floor")
    fw, fh = ctx.size(fl, "size_mm", 2, "floor", (4000.0, 4000.0))
    # grain_deg turns the floor's texture (wood planks run along its u axis) about z; 90 makes
    # the planks run away from a camera on the -y side, across the epipolar lines
    g = np.radians(ctx.num(fl, "grain_deg", "floor", 0.0))
    prims = [Rect([0, 0, 0.0], [np.cos(g), np.sin(g), 0], [-np.sin(g), np.cos(g), 0], (fw, fh),
                  _texture(fl.get("texture"), seed * 1000 + 1, ctx, "floor.texture", "wood"),
                  "floor")]
    bd = data.get("backdrop")
    if bd is not None:  # a vertical wall behind the objects, facing -y, standing on the floor
        if not isinstance(bd, dict):
            ctx.fail("backdrop", "must be a mapping or null", "write backdrop: {y_mm: 700}")
        bw, bh = ctx.size(bd, "size_mm", 2, "backdrop", (3000.0, 1200.0))
        by = ctx.num(bd, "y_mm", "backdrop", 700.0)
        prims.append(Rect([0, by, bh / 2], [1, 0, 0], [0, 0, -1.0], (bw, bh),
                          _texture(bd.get("texture"), seed * 1000 + 2, ctx, "backdrop.texture",
                                   "concrete"), "backdrop"))
    objs = data.get("objects") or []
    if not isinstance(objs, list):
        ctx.fail("objects", "must be a list", "write objects: [- {name: box, type: box, ...}]")
    truth = []
    for k, o in enumerate(objs):
        p, tr = _object(o, k, seed, ctx)
        if tr["name"] in [q["name"] for q in truth] or tr["name"] in ("floor", "backdrop"):
            ctx.fail(f"objects[{k}].name", f"duplicate name {tr['name']!r}", "give unique names")
        prims += p
        truth.append(tr)
    bg = tuple(ctx.vec(data, "background", 3, "scene", (0.05, 0.05, 0.06)))
    return SceneSpec(path, rig, rig_path, Scene(prims, light, bg), R, t, truth, seed,
                     tuple(files) + (rig_path,))


def _frame(obj: dict, R: np.ndarray, t: np.ndarray) -> dict:
    """Object truth mapped from the world into the left camera frame, JSON-ready."""
    out = {}
    for k, v in obj.items():
        if k in ("center_mm",):
            out[k] = (R @ v + t).tolist()
        elif k == "centres_mm":
            out[k] = [(R @ c + t).tolist() for c in v]
        elif k == "corners_mm":
            out[k] = (v @ R.T + t).tolist()
        elif k == "R":
            out["axes_R"] = (R @ v).tolist()  # columns: the object's axes in the camera frame
        elif k == "normal":
            out[k] = (R @ v).tolist()
        else:
            out[k] = v
    return out


def write_ply_mesh(path: Path, vertices: np.ndarray, faces: np.ndarray, labels: np.ndarray) -> None:
    """Binary little-endian PLY: float32 x y z, faces with an int32 ``label`` property."""
    from ..io.atomic import atomic_write_bytes

    header = (f"ply\nformat binary_little_endian 1.0\ncomment units mm, left camera frame\n"
              f"element vertex {len(vertices)}\nproperty float x\nproperty float y\n"
              f"property float z\nelement face {len(faces)}\n"
              f"property list uchar int vertex_indices\nproperty int label\nend_header\n")
    face_dtype = np.dtype([("n", "u1"), ("v", "<i4", (3,)), ("label", "<i4")])
    fr = np.empty(len(faces), dtype=face_dtype)
    fr["n"] = 3
    fr["v"] = faces
    fr["label"] = labels
    atomic_write_bytes(path, header.encode() + vertices.astype("<f4").tobytes() + fr.tobytes())


def _render_side(world: Scene, cam, rig: Rig, gain: float, seed: list, png: Path,
                 pfm: Path) -> np.ndarray:
    """Render one camera of a capture: image and depth files; returns the primitive map."""
    from ..io.images import write_pfm
    from .render import render_view, to_image, write_png

    view = render_view(world, cam, supersample=rig.supersample)
    write_png(png, to_image(view.radiance, gain=gain, noise_sigma=rig.noise_sigma,
                            salt_pepper=rig.salt_pepper, seed=seed, blur_sigma=rig.blur_sigma_px))
    write_pfm(pfm, view.depth.astype(np.float32))
    return view.primitive


def render_capture(scene_path: str | Path, out_dir: str | Path) -> dict:
    """Render one capture of a scene file into ``out_dir``.

    Writes ``left.png``, ``right.png`` (raw, distorted, BGR) and ``truth/``: ``depth_left.pfm``,
    ``depth_right.pfm`` (Z in mm along each camera's axis at pixel centres, inf = no surface),
    ``labels_left.png`` (uint8: 0 nothing, 1 floor, 2 backdrop, 3.. the objects in file
    order),
    ``scene.ply`` (mesh, left camera frame, mm; face property ``label``), ``objects.json``
    (true dimensions, poses in the left camera frame, left-image bounding boxes) and
    ``rig_true.yaml``. Returns the objects.json content.
    """
    from ..io.atomic import atomic_write_json, atomic_write_text
    from .render import parallel_map, prepare, write_png

    spec = load_scene(scene_path)
    out = Path(out_dir)
    truth_dir = out / "truth"
    rig = spec.rig
    cams = rig.cameras(spec.R_world, spec.t_world)
    jobs = [(spec.world, cam, rig, rig.exposure[k], [rig.seed, spec.seed, 1000 + k],
             out / f"{side}.png", truth_dir / f"depth_{side}.pfm")
            for k, (side, cam) in enumerate(zip(("left", "right"), cams))]
    prepare(cams)
    prim = parallel_map(_render_side, jobs)[0]
    # labels: primitive index -> object label (floor = 1, objects from 2, background = 0)
    names = ["floor", "backdrop"] + [o["name"] for o in spec.objects]
    label_of_prim = np.array([names.index(p.name) + 1 for p in spec.world.primitives])
    labels = np.where(prim >= 0, label_of_prim[np.maximum(prim, 0)], 0).astype(np.uint8)
    write_png(truth_dir / "labels_left.png", labels)
    R, t = spec.R_world, spec.t_world
    cam_scene = spec.world.transformed(R, t)
    v, f, fid = scene_mesh(cam_scene)
    write_ply_mesh(truth_dir / "scene.ply", v, f, label_of_prim[fid])
    objects = []
    for lab, obj in enumerate(spec.objects, start=3):
        rec = _frame(obj, R, t)
        ys, xs = np.nonzero(labels == lab)
        rec["label"] = lab
        rec["visible_px"] = int(len(xs))
        rec["bbox_left_px"] = ([int(xs.min()), int(ys.min()), int(xs.max()), int(ys.max())]
                               if len(xs) else None)
        objects.append(rec)
    world_from_left = np.eye(4)
    world_from_left[:3, :3] = R.T
    world_from_left[:3, 3] = -R.T @ t
    n = R @ np.array([0, 0, 1.0])
    meta = {
        "units": "mm",
        "frame": "left camera (x right, y down, z forward), raw (distorted) left image pixels",
        "scene": str(spec.path.name),
        "image_size": list(rig.image_size),
        "baseline_mm": rig.baseline_mm,
        "world_from_left": world_from_left.tolist(),
        "floor_plane": {"normal": n.tolist(), "offset_mm": float(n @ t),
                        "note": "points X on the floor satisfy normal . X = offset_mm"},
        "bbox_convention": "[x_min, y_min, x_max, y_max] inclusive pixel indices of visible "
                           "pixel centres in the left image",
        "labels": {str(i + 1): nm for i, nm in enumerate(names)},
        "objects": objects,
    }
    atomic_write_json(truth_dir / "objects.json", meta)
    atomic_write_text(truth_dir / "rig_true.yaml", rig_true_text(rig))
    return json.loads(json.dumps(meta))
