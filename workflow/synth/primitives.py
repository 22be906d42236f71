"""Analytic scene primitives for exact ray casting, and their triangle meshes (for truth PLYs).

Each primitive answers two vectorised questions:

* ``hit_t(o, d)``: ray parameter ``t`` of the first intersection with ``t > EPS`` (``inf`` on a
  miss) for rays ``o + t d``; ``o`` and ``d`` are (N, 3) or (1, 3) and broadcast; ``d`` need not
  be unit length (the renderer uses camera rays with ``z_cam = 1`` so that ``t`` is the depth Z).
* ``surface(p, d)``: outward normal (unit), albedo (linear RGB) and a sub-part index (box face)
  at hit points ``p`` (N, 3) seen along ``d``.

``mesh()`` returns ``(vertices (n, 3), faces (m, 3))`` approximating the surface (exact for
planar primitives).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, Sequence

import numpy as np

EPS = 1e-7  # mm; rays start on surfaces for shadows, so hits closer than this are ignored


def _unit(v) -> np.ndarray:
    v = np.asarray(v, dtype=np.float64)
    return v / np.linalg.norm(v)


def _mat(a: np.ndarray, M: np.ndarray) -> np.ndarray:
    """``a @ M`` for (N, 3) x (3, 3) as three matrix-vector products: OpenBLAS's threaded small
    GEMM is ~50x slower than GEMV on a busy machine."""
    a = np.atleast_2d(a)
    return np.stack([a @ M[:, k] for k in range(M.shape[1])], axis=1)


def _dot(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    return np.einsum("ij,ij->i", *np.broadcast_arrays(np.atleast_2d(a), np.atleast_2d(b)))


@dataclass(frozen=True, eq=False)
class Rect:
    """Finite planar rectangle: ``center + a * axis_u + b * axis_v`` for |a| <= w/2, |b| <= h/2.

    Texture coordinates are ``(a, b)`` in mm. Shading is two-sided.
    """

    center: Any
    axis_u: Any
    axis_v: Any
    size: tuple
    texture: Any
    name: str = ""

    def __post_init__(self):
        object.__setattr__(self, "center", np.asarray(self.center, dtype=np.float64))
        object.__setattr__(self, "axis_u", _unit(self.axis_u))
        v = np.asarray(self.axis_v, dtype=np.float64)
        v = _unit(v - (v @ self.axis_u) * self.axis_u)  # make orthonormal
        object.__setattr__(self, "axis_v", v)

    @classmethod
    def facing(cls, center, normal, size, texture, up=(0.0, -1.0, 0.0), name: str = "") -> "Rect":
        """Rectangle with the given normal; its v axis points as close to ``-up`` as possible
        (so that for the default camera-frame ``up`` = -y, texture v runs down the image)."""
        n = _unit(normal)
        v = -np.asarray(up, dtype=np.float64)
        v = v - (v @ n) * n
        if np.linalg.norm(v) < 1e-9:
            v = np.array([0.0, 0.0, 1.0]) - n[2] * n
        v = _unit(v)
        u = np.cross(v, n)
        return cls(center, u, v, tuple(size), texture, name)

    @property
    def normal(self) -> np.ndarray:
        return np.cross(self.axis_u, self.axis_v)

    def hit_t(self, o: np.ndarray, d: np.ndarray) -> np.ndarray:
        frame = np.stack([self.normal, self.axis_u, self.axis_v], axis=1)
        oc = _mat(np.atleast_2d(o) - self.center, frame)   # origin in the rectangle frame
        dl = _mat(d, frame)
        with np.errstate(divide="ignore", invalid="ignore"):
            t = -oc[:, 0] / dl[:, 0]
            a = oc[:, 1] + t * dl[:, 1]
            b = oc[:, 2] + t * dl[:, 2]
        ok = (t > EPS) & (np.abs(a) <= self.size[0] / 2) & (np.abs(b) <= self.size[1] / 2)
        return np.where(ok, t, np.inf)

    def surface(self, p: np.ndarray, d: np.ndarray):
        q = p - self.center
        uv = np.stack([q @ self.axis_u, q @ self.axis_v], axis=1)
        normal = np.broadcast_to(self.normal, p.shape)
        return normal, self.texture.albedo(uv, q), np.zeros(len(p), dtype=np.int64)

    @property
    def bound(self) -> tuple[np.ndarray, float]:
        """Bounding sphere (centre, radius)."""
        return self.center, float(np.hypot(*self.size) / 2)

    def corners(self) -> np.ndarray:
        hu, hv = self.size[0] / 2, self.size[1] / 2
        return np.array([self.center + su * hu * self.axis_u + sv * hv * self.axis_v
                         for su, sv in ((-1, -1), (1, -1), (1, 1), (-1, 1))])

    def mesh(self):
        return self.corners(), np.array([[0, 1, 2], [0, 2, 3]])


@dataclass(frozen=True, eq=False)
class Box:
    """Posed box: ``center``, edge lengths ``size`` = (a, b, c) along the columns of ``R``.

    ``texture`` is one texture for all faces or six, in the face order -x, +x, -y, +y, -z, +z
    of the box frame. Face texture uv: the two other box coordinates (mm from the face centre).
    """

    center: Any
    size: tuple
    texture: Any
    R: Any = field(default_factory=lambda: np.eye(3))
    name: str = ""

    def __post_init__(self):
        object.__setattr__(self, "center", np.asarray(self.center, dtype=np.float64))
        object.__setattr__(self, "R", np.asarray(self.R, dtype=np.float64))
        tex = self.texture
        if not isinstance(tex, (list, tuple)):
            tex = [tex] * 6
        if len(tex) != 6:
            raise ValueError("Box needs one texture or six")
        object.__setattr__(self, "texture", tuple(tex))

    def hit_t(self, o: np.ndarray, d: np.ndarray) -> np.ndarray:
        h = np.asarray(self.size, dtype=np.float64) / 2
        ol = _mat(np.atleast_2d(o) - self.center, self.R)
        dl = _mat(d, self.R)
        with np.errstate(divide="ignore", invalid="ignore"):
            t1 = (-h - ol) / dl
            t2 = (h - ol) / dl
        tmin = np.nanmax(np.minimum(t1, t2), axis=1)
        tmax = np.nanmin(np.maximum(t1, t2), axis=1)
        t = np.where(tmin > EPS, tmin, tmax)
        return np.where((tmax >= tmin) & (t > EPS), t, np.inf)

    def surface(self, p: np.ndarray, d: np.ndarray):
        h = np.asarray(self.size, dtype=np.float64) / 2
        pl = _mat(p - self.center, self.R)
        axis = np.argmax(np.abs(pl) / h, axis=1)
        sign = np.sign(pl[np.arange(len(p)), axis])
        face = 2 * axis + (sign > 0)
        nl = np.zeros_like(pl)
        nl[np.arange(len(p)), axis] = sign
        albedo = np.empty_like(pl)
        for f in np.unique(face):
            sel = face == f
            others = [k for k in range(3) if k != f // 2]
            uv = pl[sel][:, others]
            albedo[sel] = self.texture[f].albedo(uv, pl[sel])
        return _mat(nl, self.R.T), albedo, face.astype(np.int64)

    @property
    def bound(self) -> tuple[np.ndarray, float]:
        return self.center, float(np.linalg.norm(self.size) / 2)

    def corners(self) -> np.ndarray:
        h = np.asarray(self.size, dtype=np.float64) / 2
        signs = np.array([[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)])
        return self.center + (signs * h) @ self.R.T

    def mesh(self):
        faces = np.array([[0, 1, 3], [0, 3, 2], [4, 6, 7], [4, 7, 5], [0, 4, 5], [0, 5, 1],
                          [2, 3, 7], [2, 7, 6], [0, 2, 6], [0, 6, 4], [1, 5, 7], [1, 7, 3]])
        return self.corners(), faces


@dataclass(frozen=True, eq=False)
class Sphere:
    """Sphere; texture uv = (r * longitude, r * latitude) in mm about the local z axis."""

    center: Any
    radius: float
    texture: Any
    name: str = ""

    def __post_init__(self):
        object.__setattr__(self, "center", np.asarray(self.center, dtype=np.float64))

    @property
    def bound(self) -> tuple[np.ndarray, float]:
        return self.center, float(self.radius)

    def hit_t(self, o: np.ndarray, d: np.ndarray) -> np.ndarray:
        oc = np.atleast_2d(o) - self.center
        d = np.atleast_2d(d)
        a = _dot(d, d)
        b = _dot(oc, d)
        c = _dot(oc, oc) - self.radius ** 2
        disc = b * b - a * c
        with np.errstate(invalid="ignore"):
            s = np.sqrt(disc)
            # numerically stable roots of a t^2 + 2 b t + c = 0
            q = -(b + np.copysign(s, b))
            t_a, t_b = q / a, c / q
        t_near, t_far = np.minimum(t_a, t_b), np.maximum(t_a, t_b)
        t = np.where(t_near > EPS, t_near, t_far)
        return np.where((disc >= 0) & (t > EPS), t, np.inf)

    def surface(self, p: np.ndarray, d: np.ndarray):
        q = p - self.center
        n = q / self.radius
        r = self.radius
        uv = np.stack([r * np.arctan2(q[:, 1], q[:, 0]),
                       r * np.arcsin(np.clip(n[:, 2], -1, 1))], axis=1)
        return n, self.texture.albedo(uv, q), np.zeros(len(p), dtype=np.int64)

    def mesh(self, n_lon: int = 64, n_lat: int = 32):
        lat = np.linspace(-np.pi / 2, np.pi / 2, n_lat + 1)[1:-1]
        lon = np.linspace(0, 2 * np.pi, n_lon, endpoint=False)
        la, lo = np.meshgrid(lat, lon, indexing="ij")
        ring = np.stack([np.cos(la) * np.cos(lo), np.cos(la) * np.sin(lo), np.sin(la)], -1)
        v = np.concatenate([[[0, 0, -1.0]], ring.reshape(-1, 3), [[0, 0, 1.0]]])
        idx = 1 + np.arange((n_lat - 1) * n_lon).reshape(n_lat - 1, n_lon)
        nxt = np.roll(idx, -1, axis=1)
        quads_a = np.stack([idx[:-1], nxt[:-1], nxt[1:]], -1).reshape(-1, 3)
        quads_b = np.stack([idx[:-1], nxt[1:], idx[1:]], -1).reshape(-1, 3)
        south = np.stack([np.zeros(n_lon, int), nxt[0], idx[0]], -1)
        north = np.stack([np.full(n_lon, len(v) - 1), idx[-1], nxt[-1]], -1)
        return self.center + self.radius * v, np.concatenate([south, quads_a, quads_b, north])


@dataclass(frozen=True, eq=False)
class Cylinder:
    """Open tube of ``radius`` between ``p0`` and ``p1``; uv = (distance from p0, r * angle)."""

    p0: Any
    p1: Any
    radius: float
    texture: Any
    name: str = ""

    def __post_init__(self):
        object.__setattr__(self, "p0", np.asarray(self.p0, dtype=np.float64))
        object.__setattr__(self, "p1", np.asarray(self.p1, dtype=np.float64))

    @property
    def axis(self) -> np.ndarray:
        return _unit(self.p1 - self.p0)

    @property
    def length(self) -> float:
        return float(np.linalg.norm(self.p1 - self.p0))

    @property
    def bound(self) -> tuple[np.ndarray, float]:
        return (self.p0 + self.p1) / 2, float(np.hypot(self.length / 2, self.radius))

    def hit_t(self, o: np.ndarray, d: np.ndarray) -> np.ndarray:
        ax = self.axis
        oc = np.atleast_2d(o) - self.p0
        d = np.atleast_2d(d)
        dp = d - (d @ ax)[:, None] * ax
        op = oc - (oc @ ax)[:, None] * ax
        op, dp = np.broadcast_arrays(op, dp)
        a = _dot(dp, dp)
        b = _dot(op, dp)
        c = _dot(op, op) - self.radius ** 2
        disc = b * b - a * c
        with np.errstate(invalid="ignore", divide="ignore"):
            s = np.sqrt(disc)
            q = -(b + np.copysign(s, b))
            r0, r1 = q / a, c / q
        best = np.full(len(a), np.inf)
        for t in (np.maximum(r0, r1), np.minimum(r0, r1)):  # the nearer valid root wins
            axial = (oc @ ax) + t * (d @ ax)
            ok = (disc >= 0) & (t > EPS) & (axial >= 0) & (axial <= self.length)
            best = np.where(ok, t, best)
        return best

    def surface(self, p: np.ndarray, d: np.ndarray):
        ax = self.axis
        q = p - self.p0
        s = q @ ax
        radial = q - s[:, None] * ax
        n = radial / self.radius
        ref = np.cross(ax, [1.0, 0, 0] if abs(ax[0]) < 0.9 else [0, 1.0, 0])
        ref /= np.linalg.norm(ref)
        ang = np.arctan2(n @ np.cross(ax, ref), n @ ref)
        uv = np.stack([s, self.radius * ang], 1)
        return n, self.texture.albedo(uv, q), np.zeros(len(p), dtype=np.int64)

    def mesh(self, segments: int = 48):
        ax = self.axis
        ref = np.cross(ax, [1.0, 0, 0] if abs(ax[0]) < 0.9 else [0, 1.0, 0])
        ref /= np.linalg.norm(ref)
        oth = np.cross(ax, ref)
        ang = np.linspace(0, 2 * np.pi, segments, endpoint=False)
        ring = self.radius * (np.cos(ang)[:, None] * ref + np.sin(ang)[:, None] * oth)
        v = np.concatenate([self.p0 + ring, self.p1 + ring])
        i = np.arange(segments)
        j = (i + 1) % segments
        f = np.concatenate([np.stack([i, j, j + segments], 1),
                            np.stack([i, j + segments, i + segments], 1)])
        return v, f


@dataclass(frozen=True)
class Light:
    """Directional light (``direction`` points from the surface towards the light) + ambient."""

    direction: tuple = (0.3, -0.8, -0.5)
    ambient: float = 0.35
    diffuse: float = 0.75
    shadows: bool = True

    @property
    def unit(self) -> np.ndarray:
        return _unit(self.direction)


@dataclass(frozen=True)
class Scene:
    """A list of primitives in one frame, a light and the colour where rays hit nothing."""

    primitives: Sequence[Any]
    light: Light = Light()
    background: tuple = (0.02, 0.02, 0.02)

    def transformed(self, R: np.ndarray, t: np.ndarray) -> "Scene":
        """The same scene with every point mapped ``x' = R @ x + t`` (R a rotation)."""
        return Scene([transform_primitive(p, R, t) for p in self.primitives],
                     Light(tuple(R @ self.light.unit), self.light.ambient, self.light.diffuse,
                           self.light.shadows), self.background)

    def names(self) -> list[str]:
        return [p.name for p in self.primitives]


def transform_primitive(p, R: np.ndarray, t: np.ndarray):
    """Copy of primitive ``p`` under the rigid motion ``x' = R @ x + t``."""
    R = np.asarray(R, dtype=np.float64)
    t = np.asarray(t, dtype=np.float64)
    if isinstance(p, Rect):
        return Rect(R @ p.center + t, R @ p.axis_u, R @ p.axis_v, p.size, p.texture, p.name)
    if isinstance(p, Box):
        return Box(R @ p.center + t, p.size, list(p.texture), R @ p.R, p.name)
    if isinstance(p, Sphere):
        return _RotatedSphere(R @ p.center + t, p.radius, p.texture, p.name,
                              R @ getattr(p, "frame", np.eye(3)))
    if isinstance(p, Cylinder):
        return Cylinder(R @ p.p0 + t, R @ p.p1 + t, p.radius, p.texture, p.name)
    raise TypeError(f"unknown primitive {type(p).__name__}")


@dataclass(frozen=True, eq=False)
class _RotatedSphere(Sphere):
    """A sphere whose texture frame was rotated with the scene (keeps 3D textures attached)."""

    frame: Any = field(default_factory=lambda: np.eye(3))

    def surface(self, p: np.ndarray, d: np.ndarray):
        n, _, sub = super().surface(p, d)
        q = _mat(p - self.center, self.frame)  # back into the sphere's texture frame
        r = self.radius
        uv = np.stack([r * np.arctan2(q[:, 1], q[:, 0]),
                       r * np.arcsin(np.clip(q[:, 2] / r, -1, 1))], 1)
        return n, self.texture.albedo(uv, q), sub


def scene_mesh(scene: Scene):
    """All primitives as one triangle mesh: ``(vertices, faces, primitive index per face)``."""
    vs, fs, ids, off = [], [], [], 0
    for k, p in enumerate(scene.primitives):
        v, f = p.mesh()
        vs.append(v)
        fs.append(f + off)
        ids.append(np.full(len(f), k))
        off += len(v)
    return np.concatenate(vs), np.concatenate(fs), np.concatenate(ids)
