"""Schema of the ``objects:`` list in project.yaml: the measured objects a model is checked against.

Each entry names an object, its ``type``, its known (measured) dimensions, a tolerance and a
``region`` that selects the object's points. :func:`parse_objects` validates the list and returns
:class:`workflow.stages.project.ObjectConfig` items whose ``spec`` is the type's params dataclass below.

Regions (one key)::

    region: {box_mm: [[x0, y0, z0], [x1, y1, z1]]}   # axis-aligned box, mm, rig frame
    region: {box_px: [u0, v0, u1, v1]}               # box in the rectified left image, pixels
    region: {polygon_px: [[u, v], [u, v], ...]}      # polygon in the rectified left image

The rig frame is the original (unrectified) left camera frame in mm: x right, y down, z forward,
the frame of the synthetic truth. Tolerances: ``tolerance_mm`` and/or ``tolerance_pct`` (percent
of the true value); a quantity passes when ``|error| <= max`` of those given.

Example::

    objects:
      - {name: crate, type: box, edges_mm: [200, 150, 100], tolerance_mm: 0.5, tolerance_pct: 0.5,
         region: {box_px: [100, 80, 400, 300]}}
      - {name: ball, type: sphere, diameter_mm: 50.8, tolerance_pct: 1.0,
         region: {box_mm: [[-60, -60, 500], [60, 60, 700]]}}
"""

from __future__ import annotations

import dataclasses
import math
import re
from dataclasses import dataclass
from typing import Any

import numpy as np

from ..core.errors import ConfigError, did_you_mean
from ..core.options import param, params_from_mapping
from .project import ObjectConfig


@dataclass(frozen=True)
class Region:
    """Where an object's points are: ``kind`` is ``box_mm``, ``box_px`` or ``polygon_px``."""

    kind: str
    values: tuple  # box_mm: ((x0,y0,z0),(x1,y1,z1)); box_px: (u0,v0,u1,v1); polygon_px: ((u,v),...)

    @property
    def in_image(self) -> bool:
        return self.kind != "box_mm"

    def polygon_px(self) -> np.ndarray:
        """Corners (K, 2) of an image region, in pixels."""
        if self.kind == "box_px":
            u0, v0, u1, v1 = self.values
            return np.array([[u0, v0], [u1, v0], [u1, v1], [u0, v1]], dtype=np.float64)
        return np.asarray(self.values, dtype=np.float64)


def _tol(mm: float | None, pct: float | None):
    return (param(mm, "absolute tolerance on each checked quantity, mm", min=0.0, nullable=True),
            param(pct, "relative tolerance, percent of the true value", min=0.0, nullable=True))


_CAPTURE_HELP = "capture the object is in (default: the first capture)"
_MIN_POINTS_HELP = "fewest points a fit may use; fewer is a failed check"


def _max_incidence():
    return param(70.0, "leave out points whose surface normal is farther than this from the line "
                 "of sight, degrees (the silhouette zone, where stereo depth is biased); null: "
                 "use all", min=1.0, max=90.0, nullable=True)


@dataclass(frozen=True)
class BoxSpec:
    """Box: three edge lengths, from the visible faces (2 or 3) of an oriented box."""

    edges_mm: tuple[float, ...] = param((), "true edge lengths, mm (any order)", min=0.0, length=3)
    tolerance_mm: float | None = _tol(0.5, 0.5)[0]
    tolerance_pct: float | None = _tol(0.5, 0.5)[1]
    inlier_mm: float = param(1.0, "RANSAC inlier distance to a face plane, mm", min=0.0)
    capture: str | None = param(None, _CAPTURE_HELP, nullable=True)
    min_points: int = param(200, _MIN_POINTS_HELP, min=3)
    region: Any = None


@dataclass(frozen=True)
class SphereSpec:
    """Sphere: probing error size (fitted minus true diameter) and form (radial residual spread)."""

    diameter_mm: float = param(0.0, "true diameter, mm", min=0.0)
    tolerance_mm: float | None = _tol(None, 1.0)[0]
    tolerance_pct: float | None = _tol(None, 1.0)[1]
    form_tolerance_mm: float | None = param(None, "tolerance on the form error (max - min radial "
                                            "residual), mm; null: reported only", min=0.0,
                                            nullable=True)
    inlier_mm: float = param(1.0, "RANSAC inlier distance to the sphere surface, mm", min=0.0)
    max_incidence_deg: float | None = _max_incidence()
    capture: str | None = param(None, _CAPTURE_HELP, nullable=True)
    min_points: int = param(100, _MIN_POINTS_HELP, min=4)
    region: Any = None


@dataclass(frozen=True)
class BallBarSpec:
    """Ball bar: distance between the centres of two spheres (sphere-spacing error)."""

    distance_mm: float = param(0.0, "true centre-to-centre distance, mm", min=0.0)
    sphere_diameter_mm: float = param(0.0, "nominal diameter of the two spheres, mm", min=0.0)
    tolerance_mm: float | None = _tol(None, 0.3)[0]
    tolerance_pct: float | None = _tol(None, 0.3)[1]
    inlier_mm: float = param(1.0, "RANSAC inlier distance to a sphere surface, mm", min=0.0)
    max_incidence_deg: float | None = _max_incidence()
    capture: str | None = param(None, _CAPTURE_HELP, nullable=True)
    min_points: int = param(100, "fewest points per sphere", min=4)
    region: Any = None


@dataclass(frozen=True)
class PlaneSpec:
    """Plane: flatness = spread (max - min) of the distances to a best-fit plane."""

    flatness_mm: float = param(0.0, "true flatness of the surface, mm (0 for a flat plate)",
                               min=0.0)
    tolerance_mm: float | None = param(None, "tolerance on the flatness error, mm; null: "
                                       "reported only", min=0.0, nullable=True)
    tolerance_pct: float | None = param(None, "unused for flatness (the true value is ~0)",
                                        min=0.0, nullable=True)
    inlier_mm: float = param(2.0, "RANSAC inlier distance to the plane, mm", min=0.0)
    capture: str | None = param(None, _CAPTURE_HELP, nullable=True)
    min_points: int = param(100, _MIN_POINTS_HELP, min=3)
    region: Any = None


@dataclass(frozen=True)
class CheckerboardSpec:
    """Checkerboard: mean and spread of the distances between neighbouring inner corners."""

    inner_corners: tuple[int, ...] = param((), "inner corners per row and per column [cols, rows]",
                                           min=2, length=2)
    square_mm: float = param(0.0, "true square side, mm", min=0.0)
    tolerance_mm: float | None = _tol(None, 0.5)[0]
    tolerance_pct: float | None = _tol(None, 0.5)[1]
    method: str = param("right", "triangulate the corners with the right image's corners "
                        "('right') or with the disparity map ('disparity')",
                        choices=("right", "disparity"))
    capture: str | None = param(None, _CAPTURE_HELP, nullable=True)
    min_points: int = param(4, "fewest corners", min=4)
    region: Any = None


@dataclass(frozen=True)
class DistanceSpec:
    """Distance between two points picked in the rectified left image (seed 002's table)."""

    points_px: tuple[tuple[float, ...], ...] = param((), "the two picked pixels [[u, v], [u, v]]",
                                                     length=2)
    distance_mm: float = param(0.0, "true distance between the two points, mm", min=0.0)
    true_xyz_mm: tuple[tuple[float, ...], ...] | None = param(
        None, "true rig-frame coordinates of the two points [[x, y, z], [x, y, z]], mm; gives the "
        "per-axis error table", length=2, nullable=True)
    window_px: int = param(5, "the point is the median of the valid pixels in this window", min=1,
                           max=63, odd=True)
    tolerance_mm: float | None = _tol(1.0, None)[0]
    tolerance_pct: float | None = _tol(1.0, None)[1]
    capture: str | None = param(None, _CAPTURE_HELP, nullable=True)
    min_points: int = param(1, "fewest valid pixels per window", min=1)
    region: Any = None

    def check(self):
        for name, n in (("points_px", 2), ("true_xyz_mm", 3)):
            pts = getattr(self, name)
            if pts is not None and any(len(p) != n for p in pts):
                form = "[[u, v], [u, v]]" if n == 2 else "[[x, y, z], [x, y, z]]"
                return name, f"each point needs {n} coordinates (got {pts!r})", f"write {form}"
        return None


@dataclass(frozen=True)
class ReferenceSpec:
    """Comparison with a reference mesh or point cloud: signed distances (mean, std, RMS, max)."""

    reference: str = param("", "reference mesh/cloud (.ply/.obj/.stl, mm, rig frame) relative to "
                           "project.yaml, or 'truth' for the synthetic scene's truth mesh")
    tolerance_mm: float | None = param(None, "tolerance on the RMS signed distance, mm; null: "
                                       "reported only", min=0.0, nullable=True)
    tolerance_pct: float | None = param(None, "unused (the true distance is 0)", min=0.0,
                                        nullable=True)
    max_distance_mm: float = param(20.0, "model points farther than this from the reference are "
                                   "counted as outliers, not in the statistics", min=0.0)
    align: str = param("none", "'icp': refine the model-to-reference pose before comparing",
                       choices=("none", "icp"))
    capture: str | None = param(None, _CAPTURE_HELP, nullable=True)
    min_points: int = param(100, _MIN_POINTS_HELP, min=1)
    region: Any = None

    def check(self):
        if not self.reference:
            return "reference", "needs a reference file", "give a path or 'truth'"
        return None


OBJECT_TYPES: dict[str, type] = {
    "box": BoxSpec,
    "sphere": SphereSpec,
    "ball_bar": BallBarSpec,
    "plane": PlaneSpec,
    "checkerboard": CheckerboardSpec,
    "distance": DistanceSpec,
    "reference": ReferenceSpec,
}

# what each type must be given (a default of 0 / empty would be meaningless)
_REQUIRED = {
    "box": ("edges_mm",),
    "sphere": ("diameter_mm",),
    "ball_bar": ("distance_mm", "sphere_diameter_mm"),
    "plane": (),
    "checkerboard": ("inner_corners", "square_mm"),
    "distance": ("points_px", "distance_mm"),
    "reference": ("reference",),
}
# types that can be measured without a region (they pick their own pixels / use the whole model)
_REGION_OPTIONAL = ("checkerboard", "distance", "reference")


def _line_lookup(lines: dict, key: str) -> int | None:
    """Line of a dotted key (list items as ``objects[0].name``), else of its nearest parent."""
    while key not in lines:
        parent = re.sub(r"(\.[^.\[]*|\[\d+\])$", "", key)
        if parent == key:
            return None
        key = parent
    return lines[key]


def _parse_region(raw: Any, *, path, key: str, line_of) -> Region:
    def fail(problem: str, fix: str, k: str = key):
        raise ConfigError(f"{problem} (got {raw!r})", path=path, line=line_of(k), key=k, fix=fix)

    forms = ("box_mm", "box_px", "polygon_px")
    if not isinstance(raw, dict) or len(raw) != 1 or next(iter(raw)) not in forms:
        fail("must be a mapping with one of " + ", ".join(forms),
             "write {box_px: [u0, v0, u1, v1]}, {polygon_px: [[u, v], ...]} or "
             "{box_mm: [[x0, y0, z0], [x1, y1, z1]]}")
    kind, val = next(iter(raw.items()))
    k = f"{key}.{kind}"

    def numbers(seq, n):
        return (isinstance(seq, (list, tuple)) and len(seq) == n
                and all(isinstance(v, (int, float)) and not isinstance(v, bool)
                        and math.isfinite(v) for v in seq))

    if kind == "box_px":
        if not numbers(val, 4) or val[2] <= val[0] or val[3] <= val[1]:
            fail("box_px must be [u0, v0, u1, v1] with u1 > u0 and v1 > v0", "give the left, top, "
                 "right and bottom pixel of the box", k)
        return Region(kind, tuple(float(v) for v in val))
    if kind == "polygon_px":
        if not isinstance(val, (list, tuple)) or len(val) < 3 \
                or not all(numbers(p, 2) for p in val):
            fail("polygon_px must be a list of at least 3 [u, v] pixels",
                 "list the corners in order", k)
        return Region(kind, tuple((float(u), float(v)) for u, v in val))
    if (not isinstance(val, (list, tuple)) or len(val) != 2 or not all(numbers(p, 3) for p in val)
            or any(a >= b for a, b in zip(val[0], val[1]))):
        fail("box_mm must be [[x0, y0, z0], [x1, y1, z1]] with each max > min", "give the two "
             "opposite corners of the box in the rig frame, mm", k)
    return Region(kind, tuple(tuple(float(v) for v in p) for p in val))


def parse_objects(raw_list: Any, *, path: str | None, lines: dict | None = None,
                  key: str = "objects") -> tuple[ObjectConfig, ...]:
    """Validate the ``objects:`` list of project.yaml.

    Parameters
    ----------
    raw_list : the YAML value of ``objects`` (a list of mappings, or ``None`` for none).
    path : project.yaml (for messages).
    lines : ``{dotted_key: line}`` from :func:`workflow.io.yaml_io.load_yaml` (list items as
        ``objects[0].name``).
    key : the key of the list in the file.

    Returns
    -------
    tuple of ObjectConfig; ``spec`` is an instance of the type's class in :data:`OBJECT_TYPES`
    with ``spec.region`` a :class:`Region` (or ``None`` where the type allows it).

    Raises
    ------
    ConfigError : one line with the file, line, key, problem and fix.
    """
    lines = lines or {}
    line_of = lambda k: _line_lookup(lines, k)  # noqa: E731
    if raw_list is None:
        return ()
    if not isinstance(raw_list, list):
        raise ConfigError(f"must be a list of objects (got {raw_list!r})", path=path,
                          line=line_of(key), key=key, fix="write '- {name: ..., type: ...}' items")
    out: list[ObjectConfig] = []
    seen: set[str] = set()
    for i, raw in enumerate(raw_list):
        k = f"{key}[{i}]"
        if not isinstance(raw, dict):
            raise ConfigError(f"must be a mapping (got {raw!r})", path=path, line=line_of(k), key=k,
                              fix="write {name: ..., type: ..., region: ...}")
        data = dict(raw)
        name = data.pop("name", None)
        if not isinstance(name, str) or not name.strip():
            raise ConfigError(f"needs a name (got {name!r})", path=path, line=line_of(f"{k}.name"),
                              key=f"{k}.name", fix="add 'name: <text>'")
        if name in seen:
            raise ConfigError(f"duplicate object name {name!r}", path=path,
                              line=line_of(f"{k}.name"), key=f"{k}.name", fix="give each object "
                              "its own name")
        seen.add(name)
        typ = data.pop("type", None)
        if typ not in OBJECT_TYPES:
            raise ConfigError(f"unknown object type (got {typ!r})", path=path,
                              line=line_of(f"{k}.type"), key=f"{k}.type",
                              fix=did_you_mean(typ, OBJECT_TYPES, listing="use one of "))
        cls = OBJECT_TYPES[typ]
        region_raw = data.pop("region", None)
        spec = params_from_mapping(cls, data, path=path, key=k, lines=lines,
                                   base_line=line_of(k))
        for req in _REQUIRED[typ]:
            if req not in data:
                raise ConfigError(f"a {typ} needs '{req}'", path=path, line=line_of(k), key=k,
                                  fix=f"add '{req}: ...' ({_field_help(cls, req)})")
            value = getattr(spec, req)
            if req.endswith("_mm") and any(v <= 0 for v in
                                           (value if isinstance(value, tuple) else (value,))):
                raise ConfigError(f"a true size must be > 0 (got {data[req]!r})", path=path,
                                  line=line_of(f"{k}.{req}"), key=f"{k}.{req}",
                                  fix=f"give the measured size in mm ({_field_help(cls, req)})")
        if region_raw is None:
            if typ not in _REGION_OPTIONAL:
                raise ConfigError(f"a {typ} needs a region", path=path, line=line_of(k), key=k,
                                  fix="add region: {box_px: [u0, v0, u1, v1]} (left image) or "
                                  "{box_mm: [[x0, y0, z0], [x1, y1, z1]]} (rig frame)")
            region = None
        else:
            region = _parse_region(region_raw, path=path, key=f"{k}.region", line_of=line_of)
        out.append(ObjectConfig(name=name, type=typ, spec=dataclasses.replace(spec, region=region),
                                line=line_of(k)))
    return tuple(out)


def _field_help(cls, name: str) -> str:
    return next(f.metadata.get("help", "") for f in dataclasses.fields(cls) if f.name == name)


def tolerance_for(spec, true_value: float) -> float | None:
    """Effective tolerance of a quantity: the larger of ``tolerance_mm`` and ``tolerance_pct``."""
    tols = []
    if getattr(spec, "tolerance_mm", None) is not None:
        tols.append(spec.tolerance_mm)
    if getattr(spec, "tolerance_pct", None) is not None and true_value:
        tols.append(abs(true_value) * spec.tolerance_pct / 100.0)
    return max(tols) if tols else None
