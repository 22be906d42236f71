"""Offscreen pyvista renders of a mesh in the camera frame (x right, y down, z forward, mm).

Views are named by where the eye is, as a user standing at the rig sees it:

``camera``
    the left camera itself (:class:`PinholeView`: origin, looking down +z, image y down, the
    vertical view angle ``2 atan(h / 2 f)`` and the principal point of the rectified left image),
    so the render overlays the rectified photograph pixel for pixel. Without a
    :class:`PinholeView` it falls back to ``front``.
``front``, ``front-left``, ``front-right``, ``top``, ``side``
    orbit views about the robust bulk of the model (centre: the median vertex; size: the 5th to
    95th percentiles of the vertices), from the camera's side, 45 degrees to the left or right
    (15 up), 60 degrees above and 90 degrees to the right; the bulk fills about 80 % of the
    frame, and what lies more than 4 bulk radii before or behind it is clipped.

Every render is lit by a light kit on a light gradient background, with a title and a line
saying what it shows (view, colouring, the share of the vertices inside the view) on white boxes
and, for scalar colourings, a labelled colour bar. :func:`render_mesh` returns that share.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

#: view name -> (azimuth about the vertical, elevation above the horizontal) in degrees,
#: measured from the camera's line of sight
VIEWS: dict[str, tuple[float, float]] = {
    "camera": (0.0, 0.0),
    "front": (0.0, 0.0),
    "front-left": (-45.0, 15.0),
    "front-right": (45.0, 15.0),
    "top": (0.0, 60.0),
    "side": (90.0, 0.0),
}

#: what each view shows, for captions
VIEW_TEXT = {
    "camera": "seen from the left camera (its pose and field of view)",
    "front": "from the camera's side, framed on the model's bulk",
    "front-left": "from 45 deg left of the camera, 15 deg up, about the model's bulk",
    "front-right": "from 45 deg right of the camera, 15 deg up, about the model's bulk",
    "top": "from 60 deg above the camera's line of sight, about the model's bulk",
    "side": "from 90 deg to the right of the camera, about the model's bulk",
}

#: vertical view angle of the orbit views, degrees
VIEW_ANGLE_DEG = 30.0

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

    def text(self) -> str:
        """What the colours mean, for captions."""
        if self.kind == "shaded":
            return "image colours" if self.rgb is not None else "shaded grey (shape only)"
        return {"depth": "coloured by depth Z", "source": "coloured by where the depth came from",
                "error": "coloured by signed distance to the reference"}.get(self.kind,
                                                                            self.kind)


@dataclass(frozen=True)
class PinholeView:
    """The left camera as a renderer camera: the rectified (or original) left image's pinhole.

    ``f_px``, ``cx_px``, ``cy_px`` in pixels of an image ``width`` x ``height`` (pixel centres at
    integer coordinates, so the image spans -0.5 .. width - 0.5). The vertices handed to
    :func:`render_mesh` must be in this camera's frame (origin at its optical centre).
    """

    f_px: float
    cx_px: float
    cy_px: float
    width: int
    height: int

    @classmethod
    def from_geometry(cls, geometry) -> "PinholeView":
        """The rectified left camera of a :class:`~workflow.core.camera.RectifiedGeometry`."""
        w, h = geometry.image_size
        return cls(float(geometry.f_px), float(geometry.cx_px), float(geometry.cy_px), int(w),
                   int(h))

    @property
    def view_angle_deg(self) -> float:
        """Vertical view angle ``2 atan(h / 2 f)``, degrees."""
        return float(np.degrees(2 * np.arctan(self.height / 2 / self.f_px)))

    @property
    def window_center(self) -> tuple[float, float]:
        """VTK window centre (normalised, y up) that puts the optical axis at (cx, cy)."""
        return (1 - 2 * (self.cx_px + 0.5) / self.width,
                2 * (self.cy_px + 0.5) / self.height - 1)

    def project(self, points_mm: np.ndarray) -> np.ndarray:
        """(N, 2) pixel (u, v) of camera-frame points: ``u = f X / Z + cx``, ``v = f Y / Z + cy``."""
        p = np.asarray(points_mm, np.float64)
        return np.c_[self.f_px * p[:, 0] / p[:, 2] + self.cx_px,
                     self.f_px * p[:, 1] / p[:, 2] + self.cy_px]


@dataclass(frozen=True)
class Rendered:
    """A written render: its path, the share of the vertices inside the view, and the caption
    text (view, colouring, share)."""

    path: Path
    in_view_share: float
    caption: str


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


def bulk(vertices: np.ndarray) -> tuple[np.ndarray, float]:
    """(centre, radius) of the robust bulk of a model: the median vertex and half the diagonal
    of the box between the 5th and 95th percentiles of each coordinate (mm)."""
    v = np.asarray(vertices, np.float64)
    if not len(v):
        return np.zeros(3), 1.0
    lo, hi = np.quantile(v, [0.05, 0.95], axis=0)
    return np.median(v, axis=0), max(float(np.linalg.norm(hi - lo)) / 2, 1e-3)


def to_ndc(camera, points: np.ndarray, aspect: float) -> tuple[np.ndarray, np.ndarray]:
    """(N, 3) normalised device coordinates of points under a VTK camera (x right, y up, depth;
    inside the view all lie in [-1, 1]) and (N,) whether each is in front of the eye."""
    m = camera.GetCompositeProjectionTransformMatrix(aspect, -1, 1)
    mat = np.array([[m.GetElement(r, c) for c in range(4)] for r in range(4)])
    h = np.c_[np.asarray(points, np.float64).reshape(-1, 3), np.ones(len(points))] @ mat.T
    with np.errstate(divide="ignore", invalid="ignore"):
        return h[:, :3] / h[:, 3:], h[:, 3] > 0


def render_pixels(camera, points: np.ndarray, size: tuple[int, int]) -> np.ndarray:
    """(N, 2) pixel (u right, v down; pixel centres at integers) where a VTK camera puts points
    in a render of ``size`` (width, height)."""
    ndc, _ = to_ndc(camera, points, size[0] / size[1])
    return np.c_[(ndc[:, 0] + 1) / 2 * size[0] - 0.5, (1 - ndc[:, 1]) / 2 * size[1] - 0.5]


def _in_view_share(camera, points: np.ndarray, aspect: float) -> float:
    """Share of ``points`` inside a VTK camera's view frustum (clipping range included)."""
    if not len(points):
        return 0.0
    ndc, front = to_ndc(camera, points, aspect)
    return float((front & np.all(np.abs(ndc) <= 1.0, axis=1)).mean())


def render_size(view: str, size: tuple[int, int], camera: PinholeView | None
                ) -> tuple[int, int]:
    """The (width, height) of a render: ``size``, but the camera image's aspect for the
    ``camera`` view."""
    if view == "camera" and camera is not None:
        return int(size[0]), max(1, int(round(size[0] * camera.height / camera.width)))
    return int(size[0]), int(size[1])


def view_camera(view: str, points: np.ndarray, camera: PinholeView | None = None,
                fill: float = 0.8, aspect: float = 4 / 3):
    """The pyvista camera of a view of a model with vertices ``points`` (mm, camera frame).

    ``camera`` (the left camera's :class:`PinholeView`): origin, +z forward, y down, the
    vertical view angle ``2 atan(h / 2 f)``, the window centre that puts the optical axis at
    (cx, cy), clipping from half the nearest to 1.05 x the farthest depth. Orbit views: about
    the :func:`bulk` (the eye looks along the view's direction through the median vertex),
    aimed at the middle of the 5-95 % box of the vertices across the line of sight and as far
    away as makes that box fill ``fill`` of the frame (``aspect`` = width / height), clipped 4
    bulk radii before and behind the centre (long spikes of bad depth cannot clutter the
    frame).
    """
    import pyvista as pv

    pts = np.asarray(points, np.float64).reshape(-1, 3)
    cam = pv.Camera()
    if view == "camera" and camera is not None:
        cam.position, cam.focal_point, cam.up = (0.0, 0.0, 0.0), (0.0, 0.0, 1000.0), \
            (0.0, -1.0, 0.0)
        cam.view_angle = camera.view_angle_deg
        cam.SetWindowCenter(*camera.window_center)
        z = pts[:, 2][pts[:, 2] > 0]
        near = max(0.5 * float(z.min()), 1.0) if z.size else 1.0
        far = max(1.05 * float(z.max()), 2.0 * near) if z.size else 1e5
        cam.clipping_range = (near, far)
        return cam
    centre, radius = bulk(pts)
    eye = _eye_direction(*VIEWS["front" if view == "camera" else view])
    up = np.array([0.0, -1.0, 0.0]) if abs(eye[1]) < 0.95 else np.array([0.0, 0.0, 1.0])
    right = np.cross(-eye, up)
    right /= np.linalg.norm(right)
    up = np.cross(right, -eye)
    half = np.tan(np.radians(VIEW_ANGLE_DEG / 2))
    focus = centre
    if len(pts):   # frame the 5-95 % box of the vertices across and along the line of sight
        rel = pts - centre
        box = [np.quantile(rel @ axis, [0.05, 0.95]) for axis in (right, up, eye)]
        focus = centre + right * box[0].mean() + up * box[1].mean()   # the box's middle
        dist = max(np.ptp(box[1]) / 2 / half, np.ptp(box[0]) / 2 / (half * aspect)) / fill \
            + box[2][1]
    else:
        dist = radius / half / fill
    dist = max(dist, 1e-3)
    cam.position, cam.focal_point = tuple(focus + dist * eye), tuple(focus)
    cam.up = tuple(up)
    cam.view_angle = VIEW_ANGLE_DEG
    cam.clipping_range = (max(dist - 4 * radius, 1e-3 * dist), dist + 4 * radius)
    return cam


def render_mesh(vertices: np.ndarray, faces: np.ndarray | None, path: str | Path, *,
                view: str = "camera", colouring: Colouring = Colouring("shaded"),
                title: str = "", size: tuple[int, int] = (960, 720),
                camera: PinholeView | None = None,
                backdrop: np.ndarray | None = None) -> Rendered:
    """Render one view of a mesh to a PNG file (offscreen).

    Parameters
    ----------
    vertices, faces : (N, 3) float mm and (M, 3) int triangles (``None``: points are drawn).
    path : the PNG to write (atomically).
    view : a key of :data:`VIEWS`.
    colouring : what the colours mean; scalar colourings get a colour bar titled
        ``colouring.title``.
    title : caption drawn at the top-left; a second line says what the render shows.
    size : (width, height) in pixels; the ``camera`` view keeps the width and takes the
        camera image's aspect ratio.
    camera : the left camera (``view="camera"``); the vertices must be in its frame.
    backdrop : (h, w, 3) uint8 BGR image drawn, greyed and dimmed, behind the model instead of
        the gradient (the rectified left image behind the ``camera`` view: what the mesh
        leaves out shows as the photograph).

    Returns
    -------
    Rendered
        The path, the share of the vertices inside the view and the caption text.
    """
    import pyvista as pv
    import vtk

    from ..io.images import write_image

    vtk.vtkLogger.SetStderrVerbosity(vtk.vtkLogger.VERBOSITY_ERROR)  # no X-server chatter
    if view not in VIEWS:
        raise ValueError(f"unknown view {view!r}; one of {sorted(VIEWS)}")
    if view == "camera" and camera is None:
        view = "front"
    size = render_size(view, size, camera)
    mesh = to_polydata(vertices, faces)
    pl = pv.Plotter(off_screen=True, window_size=list(size), lighting="light_kit")
    if backdrop is None:
        pl.set_background("#f4f6f8", top="#d5dde5")
    else:
        pl.set_background("white")   # transparent in the screenshot, then the backdrop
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
    pts = np.asarray(mesh.points, np.float64)
    cam = view_camera(view, pts, camera, fill=0.8 if colouring.kind in ("shaded", "source")
                      else 0.7, aspect=size[0] / size[1])
    clip = cam.clipping_range
    pl.camera = cam
    pl.camera.clipping_range = clip     # assigning the camera resets it to the actors' bounds
    share = _in_view_share(pl.camera, pts, size[0] / size[1])
    caption = f"{VIEW_TEXT[view]}; {colouring.text()}; {100 * share:.0f} % of the model in view"
    if title:
        _boxed(pl.add_text(title, position="upper_left", font_size=12, color="#202020"))
    _boxed(pl.add_text(caption, position="lower_left", font_size=9, color="#202020"))
    if backdrop is None:
        img = pl.screenshot(return_img=True)
    else:
        img = _over_backdrop(pl.screenshot(transparent_background=True, return_img=True),
                             backdrop)
    pl.close()
    return Rendered(write_image(path, np.ascontiguousarray(img[:, :, 2::-1])), share, caption)


def _over_backdrop(rgba: np.ndarray, backdrop_bgr: np.ndarray) -> np.ndarray:
    """An RGBA render composited over a greyed, dimmed backdrop image resized to it (RGB)."""
    import cv2

    h, w = rgba.shape[:2]
    grey = cv2.cvtColor(np.asarray(backdrop_bgr, np.uint8), cv2.COLOR_BGR2GRAY) \
        if np.ndim(backdrop_bgr) == 3 else np.asarray(backdrop_bgr, np.uint8)
    grey = cv2.resize(grey, (w, h), interpolation=cv2.INTER_AREA).astype(np.float32)
    back = np.repeat((110.0 + 0.45 * grey)[..., None], 3, axis=2)   # light, low contrast
    a = rgba[..., 3:4].astype(np.float32) / 255.0
    return (a * rgba[..., :3] + (1 - a) * back + 0.5).astype(np.uint8)
