"""What the measurers measure: one capture's data or the fused model, behind one interface.

:class:`Measurable` is what every per-type measurer (:mod:`.measurers`) may ask of a model:
points inside a region, whether it is a complete surface, the incidence limit that applies, the
capture of its synthetic truth, the mesh that gets per-vertex errors. :class:`CaptureData` (one
capture: triangulated points, rectified images, disparity) adds what only a camera view has
(image, floor ring, pinhole view); :class:`FusedModel` (the fuse stage's closed mesh) adds
area-uniform surface samples with normals. Data are loaded lazily, once. :class:`Models` picks
the one an object is measured on.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from ...core.errors import ConfigError, InputError

#: the "capture" of a measurement on the fused model
FUSED = "fused"

#: the floor around a box: this far outside its image region, px
FLOOR_RING_PX = (8, 40)


def region_mask(region, size: tuple[int, int]) -> np.ndarray:
    """Boolean (H, W) mask of an image region (``size`` is (width, height))."""
    import cv2

    w, h = size
    mask = np.zeros((h, w), np.uint8)
    cv2.fillPoly(mask, [np.round(region.polygon_px()).astype(np.int32)], 1)
    return mask.astype(bool)


def _in_box(points: np.ndarray, region) -> np.ndarray:
    lo, hi = (np.asarray(v) for v in region.values)
    return np.all((points >= lo) & (points <= hi), axis=1)


class Measurable:
    """The interface of a measured model (all points in the rig frame, mm).

    Attributes
    ----------
    name : the ``capture`` of its measurement records.
    closed : True for a complete surface (the fused model): its :meth:`surface` samples carry
        outward normals, no single camera saw it (no incidence limit), and it is rough where
        the captures disagree.
    """

    name: str
    closed: bool = False

    def points(self, region) -> np.ndarray:
        """(N, 3) points inside ``region`` (all points for ``None``)."""
        raise NotImplementedError

    def incidence_limit(self, max_incidence_deg: float | None) -> float | None:
        """The grazing-incidence limit a fit may apply (the object's, where a camera saw it)."""
        return max_incidence_deg

    @property
    def truth_capture(self) -> str:
        """The capture whose synthetic truth (``truth/scene.ply``) is in this model's frame."""
        raise NotImplementedError

    def error_mesh(self) -> tuple[np.ndarray, np.ndarray] | None:
        """(vertices, faces) whose per-vertex errors to a reference are written, or None."""
        return None


class CaptureData(Measurable):
    """One capture: geometry, cloud (rig frame), disparity, rectified images, its mesh."""

    def __init__(self, ctx, name: str):
        self.ctx, self.name = ctx, name
        self._cache: dict[str, Any] = {}

    def _get(self, key, make):
        if key not in self._cache:
            self._cache[key] = make()
        return self._cache[key]

    @property
    def truth_capture(self) -> str:
        return self.name

    @property
    def geometry(self):
        from ...io.rectified import read_geometry
        return self._get("geom", lambda: read_geometry(
            self.ctx.input("rectify") / self.name / "stereo.yaml"))

    def image(self, side: str) -> np.ndarray:
        from ...io.images import read_image
        return self._get(side, lambda: read_image(self.ctx.input("rectify") / self.name
                                                  / f"{side}.png"))

    @property
    def disparity(self) -> np.ndarray:
        from ...io.images import load_disparity
        return self._get("disp", lambda: load_disparity(
            self.ctx.input("disparity") / self.name / "disparity.pfm", self.geometry))

    @property
    def cloud(self):
        """(points in the rig frame, PointCloud) of triangulate's points.ply."""
        def load():
            from ...core.triangulate import to_frame, to_rectified
            from ...io.points_io import read_points
            cloud = read_points(self.ctx.input("triangulate") / self.name / "points.ply")
            frame = cloud.frame
            if self.ctx.params.points == "matched":
                cloud = cloud.subset(cloud.source == 1)
            rig = to_frame(to_rectified(cloud.points_mm, self.geometry, frame), self.geometry,
                           "original")
            return rig, cloud
        return self._get("cloud", load)

    def mesh(self):
        """(vertices in the rig frame, faces) of the mesh stage's mesh.ply, or None."""
        def load():
            from ...core.triangulate import FRAMES, to_frame, to_rectified
            from ...io import mesh_io
            mesh_dir = self.ctx.optional("mesh")
            if mesh_dir is None:
                return None
            path = mesh_dir / self.name / "mesh.ply"
            verts, faces, _, comments = mesh_io.read_ply(path)
            frame = mesh_io.ply_comment_value(comments, "frame")
            frame = frame if frame in FRAMES else "rectified"
            rig = to_frame(to_rectified(verts, self.geometry, frame), self.geometry, "original")
            return rig, faces
        return self._get("mesh", load)

    def error_mesh(self):
        return self.mesh()

    def _pixels_in(self, mask: np.ndarray, keep: np.ndarray | None = None) -> np.ndarray:
        """Rig-frame points whose pixel lies in the (H, W) ``mask`` (and ``keep``, if given)."""
        rig, cloud = self.cloud
        r, c = cloud.pixel_rc[:, 0], cloud.pixel_rc[:, 1]
        h, w = mask.shape
        ok = (r >= 0) & (r < h) & (c >= 0) & (c < w)
        if keep is not None:
            ok &= keep
        sel = np.zeros(len(rig), bool)
        sel[ok] = mask[r[ok], c[ok]]
        return rig[sel]

    def points(self, region) -> np.ndarray:
        rig, _ = self.cloud
        if region is None:
            return rig
        if region.in_image:
            return self._pixels_in(region_mask(region, self.geometry.image_size))
        return rig[_in_box(rig, region)]

    def floor_points(self, region) -> np.ndarray | None:
        """Rig-frame matched points in a ring around an image region (the floor a box stands
        on), :data:`FLOOR_RING_PX` outside it.

        Only matched points: on the demo the plane-filled floor around the box was off by tens
        of mm (10-90 % range of distances to the true floor -167..+66 mm; matched ones -5..+7
        mm). ``None`` for regions in mm.
        """
        import cv2
        if region is None or not region.in_image:
            return None
        _, cloud = self.cloud
        mask = region_mask(region, self.geometry.image_size).astype(np.uint8)
        near, far = (cv2.dilate(mask, np.ones((2 * r + 1, 2 * r + 1), np.uint8)) > 0
                     for r in FLOOR_RING_PX)
        return self._pixels_in(far & ~near, keep=cloud.source == 1)

    def outline_view(self):
        """(image, view) for the box outline search: the rectified left image, lightly smoothed
        (the step search samples it bilinearly at 1/4 px), and its camera
        (:class:`~workflow.core.outline.PinholeView`, rig frame -> rectified)."""
        import cv2

        from ...core.outline import PinholeView
        g = self.geometry
        k = np.array([[g.f_px, 0, g.cx_px], [0, g.f_px, g.cy_px], [0, 0, 1.0]])
        img = cv2.GaussianBlur(self.image("left").astype(np.float32), (0, 0), 0.7)
        return img, PinholeView(k, np.asarray(g.R1))


@dataclass(frozen=True)
class SurfaceSamples:
    """Area-uniform samples of a model's outer surface in a region."""

    points: np.ndarray       # (N, 3) mm
    normals: np.ndarray      # (N, 3) unit face normals
    per_mm2: float           # samples drawn per mm^2 of surface (before the outer test)


class FusedModel(Measurable):
    """The fuse stage's closed mesh (common frame), measured through surface samples."""

    name = FUSED
    closed = True

    def __init__(self, ctx):
        self.ctx = ctx
        self._mesh = self._outer = None

    def mesh(self):
        """(vertices, faces) of the fused mesh (one solid piece: fuse cleans its volume)."""
        if self._mesh is None:
            from ...io import mesh_io
            path = self.ctx.input("fuse") / "mesh.ply"
            v, f, _, comments = mesh_io.read_ply(path)
            if mesh_io.ply_comment_value(comments, "frame") != "original":
                raise InputError("the fused mesh is not in the original camera frame", path=str(
                    path), fix="rerun the fuse stage")
            self._mesh = (v, f)
            self._reference = (mesh_io.ply_comment_value(comments, "capture")
                               or self.ctx.project.captures[0].name)
        return self._mesh

    @property
    def truth_capture(self) -> str:
        """The capture whose original left camera frame is the fused model's frame."""
        self.mesh()
        return self._reference

    def incidence_limit(self, max_incidence_deg):
        return None      # its surface is not seen from one camera

    def surface(self, region) -> SurfaceSamples:
        """``surface_samples`` samples (seed ``seed``) uniform by area inside ``region`` (all:
        ``None``), those on the model's outside."""
        from ...core.sampling import sample_surface
        v, f = self.mesh()
        n, seed = self.ctx.params.surface_samples, self.ctx.params.seed
        if region is None:
            density = n / (0.5 * np.linalg.norm(np.cross(v[f[:, 1]] - v[f[:, 0]],
                                                         v[f[:, 2]] - v[f[:, 0]]),
                                                axis=1).sum())
            return self._outside(*sample_surface(v, f, n, seed=seed), density)
        lo, hi = (np.asarray(x) for x in region.values)
        c = (v[f[:, 0]] + v[f[:, 1]] + v[f[:, 2]]) / 3
        span = np.linalg.norm(v[f[:, 0]] - v[f[:, 1]], axis=1)[:, None]
        near = np.all((c >= lo - span) & (c <= hi + span), axis=1)
        area = 0.5 * np.linalg.norm(np.cross(v[f[near, 1]] - v[f[near, 0]],
                                             v[f[near, 2]] - v[f[near, 0]]), axis=1).sum()
        pts, nrm = sample_surface(v, f[near], n, seed=seed)
        inside = _in_box(pts, region)
        return self._outside(pts[inside], nrm[inside], n / area if area > 0 else 0.0)

    def _outside(self, pts, nrm, density) -> SurfaceSamples:
        """The samples on the model's outside (:class:`~workflow.core.sampling.OuterSurface`)."""
        from ...core.sampling import OuterSurface, smooth_normals
        if self._outer is None:
            self._outer = OuterSurface(*self.mesh())
        keep = self._outer.mask(pts, smooth_normals(pts, nrm))
        return SurfaceSamples(pts[keep], nrm[keep], density)

    def points(self, region) -> np.ndarray:
        return self.surface(region).points


#: types measured on the fused model when a project fuses and the object names no capture
ON_FUSED = ("box", "sphere", "ball_bar", "plane", "reference")


class Models:
    """The models of a run: each capture's data (loaded once) and the fused model, if any."""

    def __init__(self, ctx):
        self.ctx = ctx
        self.captures = {c.name: c for c in ctx.project.captures}
        self._loaded: dict[str, CaptureData] = {}
        self.fused = FusedModel(ctx) if ctx.optional("fuse") is not None else None

    def for_object(self, obj) -> Measurable:
        """The model ``obj`` is measured on: the fused one for :data:`ON_FUSED` types without
        ``capture:`` (ConfigError for an image region there), else its capture (default: the
        first; ConfigError for an unknown one)."""
        project = self.ctx.project
        if self.fused is not None and obj.spec.capture is None and obj.type in ON_FUSED:
            region = obj.spec.region
            if region is not None and region.in_image:
                raise ConfigError(f"object {obj.name!r}: an image region ({region.kind}) has no "
                                  "meaning on the fused model", path=str(project.path),
                                  line=obj.line, fix="give region: {box_mm: ...} in the "
                                  "reference capture's camera frame, or capture: NAME")
            return self.fused
        cname = obj.spec.capture or project.captures[0].name
        if cname not in self.captures:
            raise ConfigError(f"object {obj.name!r}: unknown capture {cname!r}",
                              path=str(project.path), line=obj.line,
                              fix="use one of " + ", ".join(self.captures))
        return self._loaded.setdefault(cname, CaptureData(self.ctx, cname))
