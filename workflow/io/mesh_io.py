"""Point-cloud and mesh files: PLY (binary, custom vertex properties), OBJ, STL and GLB.

Our own writers, because the libraries drop what we need: open3d writes no custom vertex
properties (``source``, ``confidence``) and no header comments. Every writer states units and
frame in the file where the format has room for it:

========  ===============================  ================================================
format    units / frame recorded as        notes
========  ===============================  ================================================
PLY       ``comment`` header lines          binary little-endian; any numpy-typed properties
OBJ       ``#`` header lines                vertex colours as ``v x y z r g b`` (0..1);
                                            optional ``vt`` per vertex and a material
                                            (``mtllib``/``usemtl``; :func:`write_mtl`)
STL       the 80-byte header text           binary; facet normals computed, no colours
GLB       ``asset.extras``                  **metres** and y up (glTF convention): written
                                            as (x, -y, -z) / 1000 of the camera frame;
                                            COLOR_0 and ``_SOURCE`` vertex attributes, or
                                            TEXCOORD_0 and an embedded PNG base colour
========  ===============================  ================================================

All writes are atomic (:func:`workflow.io.atomic.atomic_write_bytes`).
"""

from __future__ import annotations

import json
import os
import re
import struct
from pathlib import Path

import numpy as np

from ..core.errors import InputError
from .atomic import atomic_write_bytes

_PLY_TYPES = {"char": "i1", "uchar": "u1", "short": "i2", "ushort": "u2", "int": "i4",
              "uint": "u4", "float": "f4", "double": "f8", "int8": "i1", "uint8": "u1",
              "int16": "i2", "uint16": "u2", "int32": "i4", "uint32": "u4", "float32": "f4",
              "float64": "f8"}
_NP_TO_PLY = {"i1": "char", "u1": "uchar", "i2": "short", "u2": "ushort", "i4": "int",
              "u4": "uint", "f4": "float", "f8": "double"}


def _ply_type(arr: np.ndarray) -> str:
    code = arr.dtype.str[1:]
    if code not in _NP_TO_PLY:
        raise ValueError(f"no PLY type for dtype {arr.dtype}")
    return _NP_TO_PLY[code]


def write_ply(path: str | os.PathLike, vertices: np.ndarray, faces: np.ndarray | None = None,
              attributes: dict[str, np.ndarray] | None = None,
              comments: tuple[str, ...] = ()) -> Path:
    """Write a binary little-endian PLY point cloud or triangle mesh.

    Parameters
    ----------
    path : file to write (atomically).
    vertices : (N, 3) float array
        x, y, z; their dtype (float32 or float64) is kept.
    faces : (M, 3) int array, optional
        Triangle vertex indices (``property list uchar int vertex_indices``).
    attributes : dict of (N,) arrays, optional
        Extra vertex properties in order, e.g. ``red``/``green``/``blue`` (uint8), ``source``
        (uint8), ``confidence`` (float32); each keeps its numpy dtype.
    comments : header comment lines (units, frame).
    """
    vertices = np.asarray(vertices)
    if vertices.ndim != 2 or vertices.shape[1] != 3:
        raise ValueError(f"vertices must be (N, 3), got {vertices.shape}")
    n = len(vertices)
    props = [("x", vertices[:, 0]), ("y", vertices[:, 1]), ("z", vertices[:, 2])]
    for name, arr in (attributes or {}).items():
        arr = np.asarray(arr)
        if arr.shape != (n,):
            raise ValueError(f"attribute {name} must be ({n},), got {arr.shape}")
        props.append((name, arr))
    vdtype = np.dtype([(name, "<" + arr.dtype.str[1:]) for name, arr in props])
    vrec = np.empty(n, dtype=vdtype)
    for name, arr in props:
        vrec[name] = arr
    head = ["ply", "format binary_little_endian 1.0"]
    head += [f"comment {c}" for c in comments]
    head.append(f"element vertex {n}")
    head += [f"property {_ply_type(arr)} {name}" for name, arr in props]
    body = [vrec.tobytes()]
    if faces is not None:
        faces = np.asarray(faces)
        if faces.ndim != 2 or faces.shape[1] != 3:
            raise ValueError(f"faces must be (M, 3), got {faces.shape}")
        frec = np.empty(len(faces), dtype=[("n", "u1"), ("v", "<i4", (3,))])
        frec["n"] = 3
        frec["v"] = faces
        head += [f"element face {len(faces)}", "property list uchar int vertex_indices"]
        body.append(frec.tobytes())
    head.append("end_header")
    return atomic_write_bytes(path, ("\n".join(head) + "\n").encode("ascii") + b"".join(body))


def read_ply(path: str | os.PathLike) -> tuple[np.ndarray, np.ndarray | None, dict, list[str]]:
    """Read a PLY file (binary little/big-endian or ASCII; triangle faces).

    Returns
    -------
    vertices : (N, 3) float64
    faces : (M, 3) int64 or None
    attributes : dict of (N,) arrays, every vertex property other than x, y, z (own dtype)
    comments : header comment lines (without ``comment``)

    Raises
    ------
    InputError
        If the file is missing, not a PLY file, or has non-triangle faces.
    """
    path = Path(path)
    if not path.is_file():
        raise InputError("file not found", path=str(path), fix="check the path")
    raw = path.read_bytes()
    end = raw.find(b"end_header")
    if not raw.startswith(b"ply") or end < 0:
        raise InputError("not a PLY file (no 'ply' ... 'end_header' header)", path=str(path),
                         fix="give a PLY file")
    body_start = raw.index(b"\n", end) + 1
    lines = raw[:end].decode("ascii", "replace").splitlines()
    fmt, comments, elements = None, [], []
    for line in lines[1:]:
        words = line.split()
        if not words:
            continue
        if words[0] == "format":
            fmt = words[1]
        elif words[0] == "comment":
            comments.append(line[len("comment "):])
        elif words[0] == "element":
            elements.append((words[1], int(words[2]), []))
        elif words[0] == "property" and elements:
            elements[-1][2].append(words[1:])
    if fmt not in ("binary_little_endian", "binary_big_endian", "ascii"):
        raise InputError(f"unsupported PLY format {fmt!r}", path=str(path),
                         fix="write it as binary_little_endian or ascii")
    order = ">" if fmt == "binary_big_endian" else "<"
    data: dict[str, np.ndarray] = {}
    if fmt == "ascii":
        tokens = raw[body_start:].split()
        pos = 0
    else:
        offset = body_start
    for name, count, props in elements:
        fields = []
        for p in props:
            if p[0] == "list":
                if fmt != "ascii":  # fixed-length (triangle) lists only
                    cnt_t = order + _PLY_TYPES[p[1]]
                    first = np.frombuffer(raw, cnt_t, count=1, offset=offset)[0] if count else 3
                    fields.append(("n_" + p[3], cnt_t))
                    fields.append((p[3], order + _PLY_TYPES[p[2]], (int(first),)))
                else:
                    fields.append((p[3], "list"))
            else:
                fields.append((p[1], order + _PLY_TYPES[p[0]]))
        if fmt == "ascii":
            if any(f[1] == "list" for f in fields):
                width = 1 + int(tokens[pos]) if count else 4
                block = np.array(tokens[pos:pos + count * width], dtype=np.float64)
                rec = {fields[0][0]: block.reshape(count, width)[:, 1:]}
            else:
                width = len(fields)
                block = np.array(tokens[pos:pos + count * width], dtype=np.float64)
                block = block.reshape(count, width)
                rec = {f[0]: block[:, i].astype(f[1]) for i, f in enumerate(fields)}
            pos += count * width
        else:
            dt = np.dtype(fields)
            arr = np.frombuffer(raw, dt, count=count, offset=offset)
            offset += count * dt.itemsize
            rec = {f[0]: arr[f[0]] for f in fields}
            for f in fields:
                if f[0].startswith("n_") and np.any(arr[f[0]] != arr[f[0]][0]):
                    raise InputError("faces with different vertex counts", path=str(path),
                                     fix="triangulate the mesh before reading it")
        data.update({f"{name}.{k}": v for k, v in rec.items()})
    if "vertex.x" not in data:
        raise InputError("PLY file has no vertex x/y/z", path=str(path), fix="give a PLY file")
    vertices = np.stack([data.pop(f"vertex.{c}") for c in "xyz"], axis=1).astype(np.float64)
    faces = None
    for key in ("face.vertex_indices", "face.vertex_index"):
        if key in data:
            faces = np.asarray(data[key], dtype=np.int64)
            if faces.shape[1] != 3:
                raise InputError(f"faces have {faces.shape[1]} vertices, expected 3",
                                 path=str(path), fix="triangulate the mesh before reading it")
    attrs = {k[len("vertex."):]: np.ascontiguousarray(v) for k, v in data.items()
             if k.startswith("vertex.")}
    return vertices, faces, attrs, comments


def write_obj(path: str | os.PathLike, vertices: np.ndarray, faces: np.ndarray,
              colors: np.ndarray | None = None, comments: tuple[str, ...] = (),
              uv: np.ndarray | None = None, material: tuple[str, str] | None = None) -> Path:
    """Write a Wavefront OBJ mesh; vertex colours as the common ``v x y z r g b`` extension.

    Parameters
    ----------
    vertices : (N, 3) float, faces : (M, 3) int (0-based; written 1-based)
    colors : (N, 3) uint8 RGB, optional
    comments : ``#`` header lines (units, frame).
    uv : (N, 2) float, optional
        One texture coordinate per vertex (OBJ convention: v = 0 at the image's bottom row),
        written as ``vt u v`` in vertex order; faces become ``f a/a b/b c/c``.
    material : (mtl file name, material name), optional
        ``mtllib`` (a path relative to the OBJ, e.g. from :func:`write_mtl`) and ``usemtl``.
    """
    v = np.asarray(vertices, dtype=np.float64)
    head = "".join(f"# {c}\n" for c in comments)
    if material is not None:
        head += f"mtllib {material[0]}\nusemtl {material[1]}\n"
    if colors is not None:
        table = np.hstack([v, np.asarray(colors, np.float64) / 255.0])
        vtxt = _format_rows("v", table, "%.6f %.6f %.6f %.4f %.4f %.4f")
    else:
        vtxt = _format_rows("v", v, "%.6f %.6f %.6f")
    f1 = np.asarray(faces, np.int64) + 1
    if uv is not None:
        uv = np.asarray(uv, np.float64)
        if uv.shape != (len(v), 2):
            raise ValueError(f"uv must be ({len(v)}, 2), got {uv.shape}")
        # 7 decimals: a texel of a 10 000 px wide image is 1e-4
        vtxt += _format_rows("vt", uv, "%.7f %.7f")
        ftxt = _format_rows("f", np.repeat(f1, 2, axis=1), "%d/%d %d/%d %d/%d")
    else:
        ftxt = _format_rows("f", f1, "%d %d %d")
    return atomic_write_bytes(path, (head + vtxt + ftxt).encode("ascii"))


def write_mtl(path: str | os.PathLike, name: str, texture_file: str) -> Path:
    """Write a one-material MTL file whose diffuse colour is the image ``texture_file``.

    ``texture_file`` is written as given (``map_Kd``): a path relative to the MTL file, so the
    OBJ, MTL and image can be moved together. ``Kd 1 1 1`` (the texture is not tinted; viewers
    multiply the two), no specular, ``illum 1`` (diffuse only: the photograph has its lighting).
    """
    if any(c.isspace() for c in name + texture_file):
        raise ValueError("material and texture names must not contain white space")
    text = (f"# workflow.io.mesh_io\nnewmtl {name}\nKa 1 1 1\nKd 1 1 1\nKs 0 0 0\nd 1\n"
            f"illum 1\nmap_Kd {texture_file}\n")
    return atomic_write_bytes(path, text.encode("ascii"))


def _format_rows(tag: str, table: np.ndarray, fmt: str) -> str:
    if not len(table):
        return ""
    line = f"{tag} {fmt}\n"
    return (line * len(table)) % tuple(table.ravel().tolist())


def write_stl(path: str | os.PathLike, vertices: np.ndarray, faces: np.ndarray,
              header: str = "") -> Path:
    """Write a binary STL (float32 facets with computed unit normals).

    Parameters
    ----------
    vertices : (N, 3) float, faces : (M, 3) int
    header : ASCII text for the 80-byte header (units, frame); truncated to 80 bytes. It must
        not start with ``solid`` (readers would take the file for ASCII STL).
    """
    tri = np.asarray(vertices, np.float64)[np.asarray(faces)]  # (M, 3 corners, 3)
    n = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    norm = np.linalg.norm(n, axis=1, keepdims=True)
    n = np.divide(n, norm, out=np.zeros_like(n), where=norm > 0)
    rec = np.zeros(len(tri), dtype=[("n", "<f4", (3,)), ("v", "<f4", (9,)), ("a", "<u2")])
    rec["n"] = n
    rec["v"] = tri.reshape(-1, 9)
    text = header.encode("ascii", "replace")[:80]
    if text.lower().startswith(b"solid"):
        raise ValueError("an STL header must not start with 'solid'")
    return atomic_write_bytes(path, text.ljust(80, b" ") + struct.pack("<I", len(rec))
                              + rec.tobytes())


def camera_to_gltf(points_mm: np.ndarray) -> np.ndarray:
    """Camera frame (x right, y down, z forward; mm) -> glTF (y up, metres): (x, -y, -z)/1000."""
    return np.asarray(points_mm, np.float64) * np.array([1.0, -1.0, -1.0]) / 1000.0


def write_glb(path: str | os.PathLike, vertices_mm: np.ndarray, faces: np.ndarray,
              colors: np.ndarray | None = None, source: np.ndarray | None = None,
              extras: dict | None = None, uv: np.ndarray | None = None,
              texture_png: bytes | None = None) -> Path:
    """Write a binary glTF 2.0 (GLB) triangle mesh in glTF conventions (metres, y up).

    Positions are :func:`camera_to_gltf` of ``vertices_mm`` (a proper rotation, so the face
    winding and handedness are kept). ``colors`` (N, 3) uint8 RGB become ``COLOR_0``
    (normalised unsigned bytes, VEC4 with alpha 255 for 4-byte alignment); ``source`` (N,)
    uint8 becomes the application attribute ``_SOURCE`` (stored as float32, since glTF
    vertex attributes need 4-byte-aligned elements). ``extras`` go into ``asset.extras``.

    ``uv`` (N, 2) with ``texture_png`` (the bytes of a PNG file) make a textured mesh: the PNG
    is embedded in the binary chunk as the material's ``pbrMetallicRoughness.baseColorTexture``
    and ``uv`` becomes ``TEXCOORD_0``. ``uv`` is given in the OBJ convention (v = 0 at the
    image's bottom row) and written as glTF's (v = 0 at the top row): ``(u, 1 - v)``. The
    material is non-metallic, fully rough and marked ``KHR_materials_unlit`` (an optional
    extension: the photograph already holds the scene's lighting; viewers without it shade the
    texture as a matte surface); the sampler clamps to the edge. glTF multiplies ``COLOR_0``
    into the base colour, so pass ``colors=None`` with a texture unless a tint is meant.
    """
    if (uv is None) != (texture_png is None):
        raise ValueError("uv and texture_png go together")
    if texture_png is not None and not texture_png.startswith(b"\x89PNG\r\n\x1a\n"):
        raise ValueError("texture_png is not a PNG file")
    pos = camera_to_gltf(vertices_mm).astype("<f4")
    idx = np.asarray(faces, dtype="<u4").ravel()
    blobs, views, accessors = [], [], []

    def view(data: bytes, target: int | None) -> int:
        offset = sum(len(b) for b in blobs)
        blobs.append(data + b"\0" * (-len(data) % 4))
        views.append({"buffer": 0, "byteOffset": offset, "byteLength": len(data)})
        if target is not None:
            views[-1]["target"] = target
        return len(views) - 1

    def add(arr: np.ndarray, comp: int, kind: str, target: int, normalized: bool = False,
            bounds: bool = False) -> int:
        acc = {"bufferView": view(arr.tobytes(), target), "componentType": comp, "type": kind,
               "count": len(arr)}
        if normalized:
            acc["normalized"] = True
        if bounds:
            acc["min"] = arr.min(axis=0).tolist()
            acc["max"] = arr.max(axis=0).tolist()
        accessors.append(acc)
        return len(accessors) - 1

    attrs = {"POSITION": add(pos, 5126, "VEC3", 34962, bounds=len(pos) > 0)}
    if colors is not None:
        rgba = np.full((len(pos), 4), 255, np.uint8)
        rgba[:, :3] = colors
        attrs["COLOR_0"] = add(rgba, 5121, "VEC4", 34962, normalized=True)
    if uv is not None:
        uv = np.asarray(uv, np.float64)
        if uv.shape != (len(pos), 2):
            raise ValueError(f"uv must be ({len(pos)}, 2), got {uv.shape}")
        attrs["TEXCOORD_0"] = add((uv * [1.0, -1.0] + [0.0, 1.0]).astype("<f4"), 5126, "VEC2",
                                  34962)
    if source is not None:
        attrs["_SOURCE"] = add(np.asarray(source, "<f4"), 5126, "SCALAR", 34962)
    ind = add(idx, 5125, "SCALAR", 34963)
    primitive = {"attributes": attrs, "indices": ind, "mode": 4}
    doc = {"asset": {"version": "2.0", "generator": "workflow.io.mesh_io",
                     "extras": extras or {}},
           "scene": 0, "scenes": [{"nodes": [0]}], "nodes": [{"mesh": 0}],
           "meshes": [{"primitives": [primitive]}]}
    if texture_png is not None:
        doc["images"] = [{"bufferView": view(texture_png, None), "mimeType": "image/png"}]
        doc["samplers"] = [{"magFilter": 9729, "minFilter": 9987,  # linear, mipmapped
                            "wrapS": 33071, "wrapT": 33071}]      # clamp to edge
        doc["textures"] = [{"sampler": 0, "source": 0}]
        doc["materials"] = [{"name": "texture",
                             "pbrMetallicRoughness": {"baseColorTexture": {"index": 0,
                                                                           "texCoord": 0},
                                                      "metallicFactor": 0.0,
                                                      "roughnessFactor": 1.0},
                             "doubleSided": True,
                             "extensions": {"KHR_materials_unlit": {}}}]
        doc["extensionsUsed"] = ["KHR_materials_unlit"]
        primitive["material"] = 0
    binary = b"".join(blobs)
    doc.update({"buffers": [{"byteLength": len(binary)}], "bufferViews": views,
                "accessors": accessors})
    js = json.dumps(doc, separators=(",", ":")).encode()
    js += b" " * (-len(js) % 4)
    total = 12 + 8 + len(js) + 8 + len(binary)
    out = (struct.pack("<4sII", b"glTF", 2, total) + struct.pack("<I4s", len(js), b"JSON") + js
           + struct.pack("<I4s", len(binary), b"BIN\0") + binary)
    return atomic_write_bytes(path, out)


def ply_comment_value(comments: list[str], key: str) -> str | None:
    """The value of a ``key: value`` PLY comment line, or None."""
    for c in comments:
        m = re.match(rf"\s*{re.escape(key)}\s*:\s*(.*)$", c)
        if m:
            return m.group(1).strip()
    return None
