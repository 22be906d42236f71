"""Exact synthetic "Mondrian" stereo pairs: solid-coloured planar panels for ideal rectified cameras.

For ideal rectified cameras every plane in space is a plane in disparity space,
``d = c1*x + c2*y + c3`` over left-image pixel coordinates (x right, y down, pixel centres at
integers). A left pixel (x, y) on such a panel appears in the right image at ``x - d``, so a right
pixel x' meets the panel at left ``x = (x' + c2*y + c3) / (1 - c1)``. Both views are ray cast
panel by panel (the front-most, i.e. largest disparity, wins) on a supersampled grid and averaged,
which gives anti-aliased edges; the disparity truth is the front-most panel at each pixel centre.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np


@dataclass(frozen=True)
class Panel:
    """A solid-coloured planar panel.

    Attributes
    ----------
    plane : (c1, c2, c3) of ``d = c1*x + c2*y + c3`` in left-image pixels.
    rect : (x0, y0, x1, y1) extent in left-image pixels; ``None`` = unbounded (a wall).
    colour : BGR in [0, 255].
    holes : rectangles (x0, y0, x1, y1) cut out of the panel (gaps to see through).
    """

    plane: tuple[float, float, float]
    rect: tuple[float, float, float, float] | None
    colour: tuple[int, int, int]
    holes: tuple[tuple[float, float, float, float], ...] = field(default=())


def _inside(panel: Panel, x: np.ndarray, y: np.ndarray) -> np.ndarray:
    inside = np.ones(x.shape, dtype=bool)
    if panel.rect is not None:
        x0, y0, x1, y1 = panel.rect
        inside &= (x >= x0) & (x < x1) & (y >= y0) & (y < y1)
    for x0, y0, x1, y1 in panel.holes:
        inside &= ~((x >= x0) & (x < x1) & (y >= y0) & (y < y1))
    return inside


def _cast(panels, xs: np.ndarray, ys: np.ndarray, right: bool):
    """Front-most panel colour and disparity at sample points of the left or right view."""
    best_d = np.full(xs.shape, -np.inf)
    colour = np.zeros(xs.shape + (3,))
    for k, p in enumerate(panels):
        c1, c2, c3 = p.plane
        xl = (xs + c2 * ys + c3) / (1.0 - c1) if right else xs
        d = c1 * xl + c2 * ys + c3 + 1e-6 * k  # later panels win ties (coplanar decals)
        hit = _inside(p, xl, ys) & (d > best_d)
        best_d[hit] = d[hit]
        colour[hit] = p.colour
    return colour, best_d


def render_pair(panels, size: tuple[int, int], *, supersample: int = 4, noise: float = 0.0,
                seed: int = 0):
    """Render a rectified pair of planar panels with exact disparity.

    Parameters
    ----------
    panels : sequence of :class:`Panel`; the first should be an unbounded wall.
    size : (width, height) in pixels.
    supersample : samples per pixel side for anti-aliased edges.
    noise : standard deviation of added Gaussian noise, grey levels.
    seed : noise seed.

    Returns
    -------
    left, right : uint8 BGR images.
    disp_left, disp_right : float32 disparity of each view (inf where no panel).
    """
    w, h = size
    s = supersample
    off = (np.arange(s) + 0.5) / s - 0.5
    xs = (np.arange(w)[None, :, None, None] + off[None, None, None, :])
    ys = (np.arange(h)[:, None, None, None] + off[None, None, :, None])
    xs, ys = np.broadcast_arrays(xs, ys)
    rng = np.random.default_rng(seed)
    out = []
    for right in (False, True):
        col, _ = _cast(panels, xs, ys, right)
        img = col.reshape(h, w, s * s, 3).mean(axis=2)
        if noise > 0:
            img = img + rng.normal(0.0, noise, img.shape)
        out.append(np.clip(np.rint(img), 0, 255).astype(np.uint8))
    gx, gy = np.meshgrid(np.arange(w, dtype=float), np.arange(h, dtype=float))
    disps = []
    for right in (False, True):
        _, d = _cast(panels, gx, gy, right)
        disps.append(np.where(np.isfinite(d), d, np.inf).astype(np.float32))
    return out[0], out[1], disps[0], disps[1]


def mondrian_scene() -> list[Panel]:
    """The 400 x 300 test scene: a slanted Mondrian wall with coplanar colour blocks, a frontal
    panel, a slanted panel split in two by a bar in front of it (one plane seen through a gap),
    and a frame whose window shows the wall behind. Disparities span about 8-44 px."""
    wall = (0.01, 0.004, 8.0)
    return [
        Panel(wall, None, (200, 205, 210)),
        Panel(wall, (20, 20, 110, 120), (40, 40, 200)),            # red block on the wall
        Panel(wall, (300, 30, 380, 90), (190, 80, 30)),            # blue block
        Panel(wall, (250, 200, 390, 285), (40, 200, 230)),         # yellow block
        Panel((0.0, 0.0, 30.0), (60, 150, 160, 260), (60, 160, 60)),          # frontal green
        Panel((0.03, 0.02, 18.0 - 0.03 * 180 - 0.02 * 40),
              (180, 40, 290, 170), (30, 120, 240)),                # slanted orange
        Panel((0.0, 0.0, 44.0), (225, 10, 245, 190), (70, 40, 90)),           # bar in front of it
        Panel((0.0, 0.0, 36.0), (300, 110, 390, 190), (150, 60, 160),
              holes=((320, 130, 370, 170),)),                      # frame with a window
    ]
