"""Offscreen pyvista renders of a mesh in the camera frame (x right, y down, z forward, mm).

Views are named by where the eye is relative to the object, as a user standing at the rig sees
it: ``camera`` (from the left camera), ``front-left``/``front-right`` (45 degrees to the side),
``top`` (from above, 60 degrees down) and ``side`` (90 degrees, from the right). Every render is
lit by a light kit, framed on the central 80 % of the vertices and clipped 4 radii before and
behind them (stray far points neither shrink nor clutter the object), on a light gradient
background, with a title on a white box and (for scalar colourings) a labelled colour bar."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

#: view name -> (azimuth about the vertical, elevation above the horizontal) in degrees,
#: measured from the camera's line of sight
VIEWS: dict[str, tuple[float, float]] = {
    "camera": (0.0, 0.0),
    "front-left": (-45.0, 15.0),
    "front-right": (45.0, 15.0),
    "top": (0.0, 60.0),
    "side": (90.0, 0.0),
}

SOURCE_LABELS = {0: "none", 1: "matched", 2: "plane-filled", 3: "interpolated"}
SOURCE_COLOURS = {0: "#9e9e9e", 1: "#2e7d32", 2: "#ef6c00", 3: "#6a1b9a"}


@dataclass(frozen=True)
class Colouring:
    """How to colour a render: ``kind`` is ``shaded``, ``depth``, ``source`` or ``error``."""

    kind: str
    values: np.ndarray | None = None   # per vertex: depth mm, source code, or signed error mm
    title: str = ""
    clim: tuple[float, float] | None = None
    rgb: np.ndarray | None = None      # per-vertex uint8 colours for ``shaded`` (else grey)


def _eye_direction(azimuth_deg: float, elevation_deg: float) -> np.ndarray:
    """Unit vector from the object towards the eye, in the camera frame (y down)."""
    az, el = np.radians(azimuth_deg), np.radians(elevation_deg)
    # azimuth 0, elevation 0: eye at the camera, i.e. towards -z; +azimuth moves it to +x (right)
    return np.array([np.sin(az) * np.cos(el), -np.sin(el), -np.cos(az) * np.cos(el)])


def _boxed(actor) -> None:
    """Give a text actor a translucent white background, legible over any geometry."""
    prop = actor.GetTextProperty()
    prop.SetBackgroundColor(1.0, 1.0, 1.0)
    prop.SetBackgroundOpacity(0.75)


def to_polydata(vertices: np.ndarray, faces: np.ndarray | None):
    """A pyvista PolyData from (N, 3) vertices and (M, 3) triangles (or a point cloud)."""
    import pyvista as pv

    v = np.asarray(vertices, dtype=np.float64)
    if faces is None or len(faces) == 0:
        return pv.PolyData(v)
    f = np.asarray(faces, dtype=np.int64)
    return pv.PolyData(v, np.c_[np.full(len(f), 3), f].ravel())


def render_mesh(vertices: np.ndarray, faces: np.ndarray | None, path: str | Path, *,
                view: str = "camera", colouring: Colouring = Colouring("shaded"),
                title: str = "", size: tuple[int, int] = (960, 720)) -> Path:
    """Render one view of a mesh to a PNG file (offscreen).

    Parameters
    ----------
    vertices, faces : (N, 3) float mm and (M, 3) int triangles (``None``: points are drawn).
    path : the PNG to write (atomically).
    view : a key of :data:`VIEWS`.
    colouring : what the colours mean; scalar colourings get a colour bar titled
        ``colouring.title``.
    title : caption drawn at the top-left.
    size : (width, height) in pixels.
    """
    import pyvista as pv
    import vtk

    from ..io.images import write_image

    vtk.vtkLogger.SetStderrVerbosity(vtk.vtkLogger.VERBOSITY_ERROR)  # no X-server chatter
    if view not in VIEWS:
        raise ValueError(f"unknown view {view!r}; one of {sorted(VIEWS)}")
    mesh = to_polydata(vertices, faces)
    pl = pv.Plotter(off_screen=True, window_size=list(size), lighting="light_kit")
    pl.set_background("#f4f6f8", top="#d5dde5")
    bar = dict(title=colouring.title, vertical=True, position_x=0.86, position_y=0.12,
               width=0.05, height=0.7, title_font_size=20, label_font_size=16, fmt="%.4g",
               color="#202020", n_labels=5)
    common = dict(smooth_shading=True, split_sharp_edges=True, specular=0.25, specular_power=20,
                  point_size=3 if faces is None or len(faces) == 0 else 5)
    if colouring.kind == "shaded":
        if colouring.rgb is not None:
            mesh.point_data["rgb"] = np.asarray(colouring.rgb, np.uint8)
            pl.add_mesh(mesh, scalars="rgb", rgb=True, **common)
        else:
            pl.add_mesh(mesh, color="#c9ced6", **common)
    elif colouring.kind == "source":
        codes = np.asarray(colouring.values, dtype=np.int64)
        present = sorted(set(np.unique(codes).tolist()) & set(SOURCE_LABELS))
        mesh.point_data["source"] = codes
        from matplotlib.colors import ListedColormap
        cmap = ListedColormap([SOURCE_COLOURS[c] for c in range(4)])
        pl.add_mesh(mesh, scalars="source", cmap=cmap, clim=(-0.5, 3.5), show_scalar_bar=False,
                    interpolate_before_map=False, **common)
        share = {c: 100.0 * np.mean(codes == c) for c in present}
        for k, c in enumerate(reversed(present)):   # a legend: one coloured line per source
            _boxed(pl.add_text(f"{SOURCE_LABELS[c]}  {share[c]:.1f} %", font_size=14,
                               position=(int(0.70 * size[0]), 20 + 32 * k),
                               color=SOURCE_COLOURS[c]))
    else:
        vals = np.asarray(colouring.values, dtype=np.float64)
        mesh.point_data[colouring.title or colouring.kind] = vals
        finite = vals[np.isfinite(vals)]
        if colouring.clim is not None:
            clim = colouring.clim
        elif colouring.kind == "error":
            m = float(np.quantile(np.abs(finite), 0.98)) if finite.size else 1.0
            m = float(f"{m:.2g}") or 1.0   # round the symmetric limit for readable labels
            clim = (-m, m)
        else:
            clim = tuple(np.quantile(finite, [0.01, 0.99])) if finite.size else (0.0, 1.0)
        cmap = "RdBu_r" if colouring.kind == "error" else "viridis_r"
        pl.add_mesh(mesh, scalars=colouring.title or colouring.kind, cmap=cmap, clim=clim,
                    nan_color="#bdbdbd", scalar_bar_args=bar, **common)
    if title:
        _boxed(pl.add_text(title, position="upper_left", font_size=12, color="#202020"))
    # frame on the bulk of the vertices: stray far-away points must not shrink the object
    pts = np.asarray(mesh.points)
    lo, hi = np.quantile(pts, [0.1, 0.9], axis=0)
    centre = (lo + hi) / 2
    radius = max(float(np.linalg.norm(hi - lo)) / 2, 1e-3)
    eye = _eye_direction(*VIEWS[view])
    up = (0.0, -1.0, 0.0) if abs(eye[1]) < 0.95 else (0.0, 0.0, 1.0)
    view_angle = 30.0
    fill = 0.8 if colouring.kind in ("shaded", "source") else 0.7   # share of the frame height
    dist = radius / np.tan(np.radians(view_angle / 2)) / fill
    pl.camera_position = [tuple(centre + dist * eye), tuple(centre), up]
    pl.camera.view_angle = view_angle
    # clip what lies far from the framed bulk (long spikes of bad depth), so it cannot clutter
    pl.camera.clipping_range = (max(dist - 4 * radius, 1e-3 * dist), dist + 4 * radius)
    img = pl.screenshot(return_img=True)
    pl.close()
    return write_image(path, np.ascontiguousarray(img[:, :, 2::-1]))
