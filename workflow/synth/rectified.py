"""Ideal rectified stereo pairs with exact disparity, and ready-made test scenes for matchers.

Cameras: no distortion, the same K = [[f, 0, cx], [0, f, cy], [0, 0, 1]], the right camera
translated by the baseline along +x (``x_right = x_left - [B, 0, 0]``). A surface point at depth
Z appears at ``u_right = u_left - f * B / Z``, so the left-view disparity (Middlebury: left x
matches right x - d) is exactly ``d = f * B / Z`` with Z taken at the left pixel centre.

Scenes are given in the left camera frame (x right, y down, z forward, mm).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Sequence

import numpy as np

from .camera import Camera
from .primitives import Light, Rect, Scene
from .render import render_view, to_image
from .textures import Noise, Solid

#: default light for test scenes: from the upper left, towards the camera; no shadows, so a
#: planar solid-colour panel is exactly uniform (only sensor noise varies)
TEST_LIGHT = Light((-0.3, -0.5, -1.0), ambient=0.4, diffuse=0.6, shadows=False)


@dataclass
class RectifiedPair:
    """A rendered ideal rectified pair and its exact truth (arrays are H x W)."""

    left: np.ndarray             # uint8 BGR
    right: np.ndarray            # uint8 BGR
    disparity: np.ndarray        # float32, left view, inf where no surface
    disparity_right: np.ndarray  # float32, right view (right x matches left x + d), inf = none
    depth: np.ndarray            # float32 Z (mm) of the left view, inf where no surface
    object_id: np.ndarray        # int32 primitive index of the left view, -1 = nothing
    f_px: float
    cx: float
    cy: float
    baseline_mm: float


def render_rectified_pair(scene: Scene | Sequence, f_px: float, baseline_mm: float,
                          size: tuple[int, int], *, cx: float | None = None,
                          cy: float | None = None, supersample: int = 4,
                          noise_sigma: float = 0.0, seed: int = 0,
                          gain_right: float = 1.0, blur_sigma: float = 0.0) -> RectifiedPair:
    """Render ``scene`` (a :class:`Scene` or a list of primitives, left camera frame, mm)
    through an ideal rectified pair.

    Parameters
    ----------
    f_px : focal length (px) of both cameras.
    baseline_mm : distance between the optical centres (right camera at +x).
    size : (width, height) in px.
    cx, cy : principal point (px); default the image centre ((w - 1) / 2, (h - 1) / 2).
    supersample : n x n box-filter samples on edge pixels (1 = none).
    noise_sigma : Gaussian sensor noise in grey levels (of 255), independent per image.
    seed : noise seed (the scene's textures have their own seeds).
    gain_right : linear exposure gain of the right image relative to the left.
    blur_sigma : optical blur (Gaussian PSF sigma, px) of both images; 0 = none.
    """
    if not isinstance(scene, Scene):
        scene = Scene(list(scene), TEST_LIGHT)
    w, h = size
    cx = (w - 1) / 2.0 if cx is None else float(cx)
    cy = (h - 1) / 2.0 if cy is None else float(cy)
    K = np.array([[f_px, 0, cx], [0, f_px, cy], [0, 0, 1.0]])
    left = Camera(K, size=size)
    right = Camera(K, size=size, t=np.array([-float(baseline_mm), 0, 0]))
    vl = render_view(scene, left, supersample=supersample)
    vr = render_view(scene, right, supersample=supersample)
    with np.errstate(divide="ignore"):
        dl = (f_px * baseline_mm / vl.depth).astype(np.float32)
        dr = (f_px * baseline_mm / vr.depth).astype(np.float32)
    dl[~np.isfinite(vl.depth)] = np.inf
    dr[~np.isfinite(vr.depth)] = np.inf
    return RectifiedPair(
        to_image(vl.radiance, noise_sigma=noise_sigma, seed=[seed, 0], blur_sigma=blur_sigma),
        to_image(vr.radiance, gain=gain_right, noise_sigma=noise_sigma, seed=[seed, 1],
                 blur_sigma=blur_sigma),
        dl, dr, vl.depth.astype(np.float32), vl.primitive, float(f_px), cx, cy,
        float(baseline_mm))


def _tilted(normal_deg: tuple[float, float]) -> np.ndarray:
    """Unit normal facing the camera (-z), turned by (about y, about x) degrees."""
    ay, ax = np.radians(normal_deg)
    n = np.array([np.sin(ay) * np.cos(ax), -np.sin(ax), -np.cos(ay) * np.cos(ax)])
    return n / np.linalg.norm(n)


def slanted_planes_scene(n: int = 3, depth_mm: tuple = (800.0, 1500.0),
                         max_slant_deg: float = 50.0, seed: int = 0,
                         half_fov: tuple = (0.45, 0.34), scale_mm: float = 6.0) -> Scene:
    """Random-texture planes slanted about random axes, in front of a random-texture backdrop.

    Plane k is a rectangle about 0.35 Z wide centred at a random point of the view
    (``half_fov`` = tan of the half field of view, x and y: 0.45 x 0.34 suits e.g. 640 x 480 at
    f = 710 px), at a depth drawn from ``depth_mm``, slanted by up to ``max_slant_deg``. The
    backdrop is a frontal plane 300 mm behind the farthest depth. Texture: multi-scale value
    noise with coarsest features ``scale_mm``.
    """
    rng = np.random.default_rng([seed, 11])
    zb = depth_mm[1] + 300.0
    prims = [Rect.facing([0, 0, zb], [0, 0, -1], (4 * zb, 4 * zb),
                         Noise((0.1, 0.1, 0.1), (0.85, 0.85, 0.85), 2 * scale_mm, 4, seed * 101),
                         name="backdrop")]
    for k in range(n):
        z = rng.uniform(*depth_mm)
        c = np.array([rng.uniform(-0.6, 0.6) * half_fov[0] * z,
                      rng.uniform(-0.6, 0.6) * half_fov[1] * z, z])
        slant = rng.uniform(0.2, 1.0) * max_slant_deg
        phi = rng.uniform(0, 2 * np.pi)
        normal = _tilted((slant * np.cos(phi), slant * np.sin(phi)))
        lo, hi = rng.uniform(0.0, 0.35, 3), rng.uniform(0.6, 1.0, 3)
        prims.append(Rect.facing(c, normal, (0.35 * z, 0.28 * z),
                                 Noise(tuple(lo), tuple(hi), scale_mm, 4, seed * 101 + k + 1),
                                 name=f"plane{k}"))
    return Scene(prims, TEST_LIGHT)


_MONDRIAN_COLOURS = [(0.7, 0.08, 0.06), (0.08, 0.18, 0.62), (0.78, 0.65, 0.08),
                     (0.1, 0.45, 0.15), (0.85, 0.85, 0.82), (0.5, 0.2, 0.55)]


def mondrian_scene(kind: str = "occluding", seed: int = 0, depth_mm: float = 1000.0,
                   half_fov: tuple = (0.45, 0.34)) -> Scene:
    """Solid-colour untextured panels in front of a grey wall (the 'Mondrian' case).

    kind
        ``"frontal"``: three frontal panels at different depths, side by side.
        ``"slanted"``: three panels slanted by 25-45 deg about vertical/horizontal axes.
        ``"occluding"``: a near panel covering part of a farther, larger panel.
        ``"gap"``: a far panel seen through the gap between two nearer panels.
    Colours are fixed per panel; ``seed`` jitters positions (up to 3 % of the depth).
    The wall is at ``1.5 * depth_mm``.
    """
    rng = np.random.default_rng([seed, 13])
    z0 = float(depth_mm)
    X, Y = half_fov[0] * z0, half_fov[1] * z0

    def jit():
        return rng.uniform(-0.03, 0.03, 3) * z0

    col = [Solid(c) for c in _MONDRIAN_COLOURS]
    wall = Rect.facing([0, 0, 1.5 * z0], [0, 0, -1], (8 * X, 8 * Y), Solid((0.45, 0.45, 0.45)),
                       name="wall")
    if kind == "frontal":
        panels = [Rect.facing(np.array([-0.55 * X, 0, 0.8 * z0]) + jit(), [0, 0, -1],
                              (0.6 * X, 0.9 * Y), col[0], name="panel0"),
                  Rect.facing(np.array([0.05 * X, 0.1 * Y, z0]) + jit(), [0, 0, -1],
                              (0.6 * X, 0.9 * Y), col[1], name="panel1"),
                  Rect.facing(np.array([0.62 * X, -0.1 * Y, 1.2 * z0]) + jit(), [0, 0, -1],
                              (0.6 * X, 0.9 * Y), col[2], name="panel2")]
    elif kind == "slanted":
        panels = [Rect.facing(np.array([-0.55 * X, 0, z0]) + jit(), _tilted((35, 0)),
                              (0.6 * X, 0.9 * Y), col[0], name="panel0"),
                  Rect.facing(np.array([0.05 * X, 0, 1.1 * z0]) + jit(), _tilted((0, 30)),
                              (0.6 * X, 0.9 * Y), col[1], name="panel1"),
                  Rect.facing(np.array([0.6 * X, 0, 0.9 * z0]) + jit(), _tilted((-45, 10)),
                              (0.5 * X, 0.8 * Y), col[2], name="panel2")]
    elif kind == "occluding":
        panels = [Rect.facing(np.array([0.1 * X, 0, 1.2 * z0]) + jit(), [0, 0, -1],
                              (1.2 * X, 1.2 * Y), col[1], name="far"),
                  Rect.facing(np.array([-0.3 * X, 0.15 * Y, 0.8 * z0]) + jit(), _tilted((20, 0)),
                              (0.5 * X, 0.6 * Y), col[0], name="near")]
    elif kind == "gap":
        panels = [Rect.facing(np.array([0, 0, 1.25 * z0]) + jit(), [0, 0, -1],
                              (1.0 * X, 1.0 * Y), col[2], name="far"),
                  Rect.facing(np.array([-0.42 * X, 0, 0.8 * z0]) + jit(), [0, 0, -1],
                              (0.55 * X, 1.1 * Y), col[0], name="left"),
                  Rect.facing(np.array([0.42 * X, 0, 0.85 * z0]) + jit(), [0, 0, -1],
                              (0.55 * X, 1.1 * Y), col[1], name="right")]
    else:
        raise ValueError(f"unknown mondrian kind {kind!r}; use frontal, slanted, occluding, gap")
    return Scene([wall] + panels, TEST_LIGHT)
